"""A learned VO's error model: the covariance of its per-step estimate, measured on held-out pairs and stored in its
checkpoint (the top-level ``error_model`` entry), so the fused odometry weighs each VO by its own error.

The model is the second moment E[e e^T] of the (dx, dz, dyaw) error per VO action (MOVE_FORWARD, TURN_LEFT,
TURN_RIGHT), 3x3 row-major in m^2 / m rad / rad^2, without (``no_tta``) and with (``tta``) test-time ensembling,
and what it was measured on (``measured_on``: split, pairs, families, training step; or the command that measured
it). ``vo train`` measures it on its val pairs at every validation (``no_tta``; ``tta`` with ``val_tta``) and, once
training ends, with TTA for ``best.pt`` and ``last.pt``; ``mapless vo error-model`` measures it for an older
checkpoint. A VO checkpoint without one gets ``CONSERVATIVE_ERROR_MODEL`` with a warning: never another
checkpoint's numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mapless.actions import MOVE_FORWARD, TURN_RIGHT
from mapless.checkpoint import CheckpointError
from mapless.names import VO_ACTIONS

ERROR_MODEL_FORMAT = "mapless.vo.error_model/1"
"""The ``format`` of a checkpoint's ``error_model`` entry."""

ACTION_KEYS = VO_ACTIONS
"""The error model's per-action entries, for env actions 1, 2, 3 (``evaluate_vo``'s groups)."""

CONSERVATIVE_SD = (0.05, 0.05, 0.05)
"""Standard deviations (dx m, dz m, dyaw rad) of the error model a VO without one gets: 5 cm and 2.9 deg per step,
about three times the shipped cpu VO's measured error, so the fused odometry leans on the ICP for such a VO."""

CONSERVATIVE_ERROR_MODEL: dict[str, Any] = {
    "format": ERROR_MODEL_FORMAT,
    "no_tta": {k: np.diag(np.square(CONSERVATIVE_SD)).reshape(-1).tolist() for k in ACTION_KEYS},
    "tta": None,
    "measured_on": {"default": "mapless.vo.error_model.CONSERVATIVE_ERROR_MODEL (not measured)"},
}
"""The error model of a VO checkpoint that stores none."""


def from_metrics(no_tta: Mapping[str, Any], tta: Mapping[str, Any] | None,
                 measured_on: Mapping[str, Any]) -> dict[str, Any]:
    """An error model from ``evaluate_vo`` results without and (optionally) with TTA on the same pairs. An action
    the pairs hold none of keeps the conservative default, listed in ``measured_on['unmeasured']``."""
    unmeasured: list[str] = []

    def moments(metrics: Mapping[str, Any]) -> dict[str, list[float]]:
        out = {}
        for k in ACTION_KEYS:
            values = [float(v) for v in metrics[k]["second_moment"]]
            if metrics[k]["count"] == 0 or not all(math.isfinite(v) for v in values):
                values = list(CONSERVATIVE_ERROR_MODEL["no_tta"][k])
                if k not in unmeasured:
                    unmeasured.append(k)
            out[k] = values
        return out

    model = {"format": ERROR_MODEL_FORMAT, "no_tta": moments(no_tta), "tta": moments(tta) if tta else None,
             "measured_on": dict(measured_on)}
    if unmeasured:
        model["measured_on"]["unmeasured"] = unmeasured
    return model


def check_error_model(model: Any, source: str | Path) -> dict[str, Any]:
    """``model`` if it is a valid error model (format, 3 actions x 9 finite values, each matrix symmetric with a
    non-negative diagonal), else CheckpointError naming ``source``."""
    if not isinstance(model, Mapping) or model.get("format") != ERROR_MODEL_FORMAT:
        raise CheckpointError(f"{source}: its error_model is not one (expected format {ERROR_MODEL_FORMAT!r})")
    for variant in ("no_tta", "tta"):
        block = model.get(variant)
        if block is None and variant == "tta":
            continue
        if not isinstance(block, Mapping) or set(block) != set(ACTION_KEYS):
            raise CheckpointError(f"{source}: error_model.{variant} needs {', '.join(ACTION_KEYS)}")
        for key in ACTION_KEYS:
            values = block[key]
            ok = isinstance(values, list | tuple) and len(values) == 9 and all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values)
            m = np.array(values, dtype=np.float64).reshape(3, 3) if ok else None
            if m is None or not np.allclose(m, m.T, rtol=1e-6, atol=1e-12) or (np.diag(m) < 0).any():
                raise CheckpointError(f"{source}: error_model.{variant}.{key} must be 9 finite values of a symmetric "
                                      "3x3 matrix with a non-negative diagonal")
    return dict(model)


def stored_error_model(state: Mapping[str, Any], source: str | Path) -> dict[str, Any] | None:
    """The checked error model of a VO checkpoint's ``state``, or None when it has none."""
    model = state.get("error_model")
    return None if model is None else check_error_model(model, source)


def covariance(model: Mapping[str, Any], action: int, tta: bool) -> np.ndarray:
    """(3, 3) float64 over (dx, dz, dyaw) of env action 1..3 for a VO run with or without ``tta`` (a model without
    a TTA measurement answers with its no-TTA one: TTA only lowers the error)."""
    if not MOVE_FORWARD <= action <= TURN_RIGHT:
        raise ValueError(f"action {action} has no VO error model (1..3)")
    block = model["tta"] if tta and model.get("tta") is not None else model["no_tta"]
    return np.array(block[ACTION_KEYS[action - MOVE_FORWARD]], dtype=np.float64).reshape(3, 3)


def describe(model: Mapping[str, Any]) -> dict[str, Any]:
    """Standard deviations (cm, cm, crad) per action and variant, and what it was measured on: for ``mapless info``
    and results."""
    out: dict[str, Any] = {"measured_on": model.get("measured_on")}
    for variant in ("no_tta", "tta"):
        block = model.get(variant)
        if block is not None:
            out[variant] = {k: [round(100 * math.sqrt(max(0.0, block[k][i])), 3) for i in (0, 4, 8)]
                            for k in ACTION_KEYS}
    return out
