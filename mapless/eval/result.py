"""The result of one evaluation (``mapless eval``, ``mapless demo``): one type, written by the runner, completed and
printed by the CLI, read back by the report.

JSON layout (one object): ``agent``, ``preset``, ``seed``, ``num_episodes``, ``aggregate`` (per metric: mean and
95 % interval), ``episodes`` (per-episode metrics: success, spl, soft_spl, distance_to_goal, geodesic_distance,
path_length, steps, collisions, and localization_error_m for agents that estimate their pose), ``figures``,
``config``, ``versions``; then what the CLI knows: ``episodes_source``, ``episodes_family``, ``checkpoints``
(``{"policy": path | null, "vo": path | null}``) and, for agents that have them, ``policy`` / ``vo`` blocks
describing the checkpoints (the attributes the report's tables group by) and ``odometry``.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from mapless.errors import MaplessError
from mapless.names import RESULT_AGENTS
from mapless.plain import write_json

VO_AGENTS = ("vo", "vo-tta")
"""Agent names of the learned-VO agent (the paper's), without and with test-time ensembling."""

AGENTS = RESULT_AGENTS
"""Every agent name ``mapless eval`` writes (``AgentSpec.name``); a result naming another is not one of ours."""

RATE_METRICS = ("success", "spl", "soft_spl")
"""Per-episode metrics in [0, 1] that every episode of a result has."""

NUMBER_METRICS = ("distance_to_goal", "geodesic_distance", "path_length", "steps", "collisions",
                  "localization_error_m")
"""Other per-episode metrics: numbers, or null (NaN as strict JSON writes it) where given."""

REQUIRED_KEYS = ("agent", "aggregate", "episodes")
"""Entries without which a JSON is not an evaluation result."""

SUMMARY_METRICS = ("success", "spl", "soft_spl", "distance_to_goal")
"""The metrics of the one-line summary."""


@dataclass
class EvalResult:
    """One evaluation: see the module docstring for the meaning of each field."""

    agent: str
    preset: str
    seed: int
    num_episodes: int
    aggregate: dict[str, dict[str, float]]
    episodes: list[dict[str, Any]]
    figures: list[str] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    episodes_source: str | None = None
    episodes_family: str | None = None
    checkpoints: dict[str, str | None] | None = None
    policy: dict[str, Any] | None = None
    vo: dict[str, Any] | None = None
    odometry: dict[str, Any] | None = None
    figure_jobs: list[tuple[str, Callable[[], None]]] = field(default_factory=list, repr=False, compare=False)
    """Figures ``figures`` names that are not written yet: (path, writer); ``write_figures`` runs them. Not part of
    the JSON: a finished evaluation is written first, so a figure that fails (a full disk) cannot lose it."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON object; blocks an agent does not have (None) are left out."""
        # not asdict: it would deep-copy the pending figures' writers (navigation grids and trajectories) too
        return {f.name: copy.deepcopy(getattr(self, f.name)) for f in fields(self)
                if f.name != "figure_jobs" and getattr(self, f.name) is not None}

    def write_figures(self) -> list[str]:
        """Write the pending figures, each on its own: a failure is reported as '<path>: <why>' in the returned
        list (empty when all were written) and does not stop the others."""
        failures = []
        for path, job in self.figure_jobs:
            try:
                job()
            except (OSError, ValueError) as err:
                why = getattr(err, "strerror", None) or str(err)
                failures.append(f"{path}: cannot write the figure ({why})")
        self.figure_jobs = []
        return failures

    def write(self, path: str | Path) -> None:
        """Write the JSON atomically (folders created)."""
        write_json(self.to_dict(), path)

    def summary(self) -> str:
        """One line: the agent, the episode count, and success / SPL / SoftSPL / distance with 95 % intervals."""
        parts = [f"{self.agent} on {self.num_episodes} episodes:"]
        for key in SUMMARY_METRICS:
            a = self.aggregate[key]
            parts.append(f"{key} {a['mean']:.3f} [{a['ci95_low']:.3f}, {a['ci95_high']:.3f}]")
        return "  ".join(parts)

    @classmethod
    def from_dict(cls, data: Any, source: str) -> EvalResult:
        """Validate a result object read from ``source`` (named in every error). A missing ``episodes_family``
        (results written before it existed) is taken from ``episodes_source`` when that reads ``procedural
        <family> ...``; unknown extra entries are ignored."""
        if not isinstance(data, dict):
            raise MaplessError(f"{source}: a result JSON must be an object, got {type(data).__name__}")
        missing = [k for k in REQUIRED_KEYS if k not in data]
        if missing:
            raise MaplessError(f"{source}: result JSON lacks {', '.join(repr(k) for k in missing)} "
                               f"(is it a 'mapless eval' result?)")
        if not isinstance(data["aggregate"], dict) or not isinstance(data["episodes"], list):
            raise MaplessError(f"{source}: 'aggregate' must be an object and 'episodes' a list")
        if data["agent"] not in AGENTS:
            raise MaplessError(f"{source}: unknown agent {data['agent']!r}; 'mapless eval' writes one of "
                               f"{', '.join(AGENTS)}")
        _check_numbers(data, source)
        if data["agent"] in VO_AGENTS and not isinstance(data.get("vo"), dict):
            raise MaplessError(f"{source}: agent {data['agent']!r} result has no 'vo' block describing its VO")
        data = dict(data)
        if "episodes_family" not in data:
            words = str(data.get("episodes_source") or "").split()
            data["episodes_family"] = words[1] if len(words) >= 2 and words[0] == "procedural" else None
        data.setdefault("preset", (data.get("config") or {}).get("name", "?"))
        data.setdefault("seed", 0)
        data.setdefault("num_episodes", len(data["episodes"]))
        known = cls.__dataclass_fields__
        return cls(**{k: v for k, v in data.items() if k in known})

    @classmethod
    def load(cls, path: str | Path) -> EvalResult:
        """Read and validate a result JSON; ``MaplessError`` names the file when it cannot be read, is not JSON or
        is not a result."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as err:
            raise MaplessError(f"{path}: cannot read result file ({err.strerror or err})") from err
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise MaplessError(f"{path}: not a valid result JSON ({err})") from err
        return cls.from_dict(data, str(path))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_numbers(data: dict[str, Any], source: str) -> None:
    """MaplessError naming ``source`` and the entry unless the result's numbers are what an evaluation writes: at
    least one episode, each an object whose ``RATE_METRICS`` are numbers in [0, 1] and whose ``NUMBER_METRICS``
    are numbers or null; ``aggregate`` entries objects whose mean and interval ends are numbers or null; a
    ``num_episodes`` (if given) equal to the episode count."""
    episodes, aggregate = data["episodes"], data["aggregate"]
    if not episodes:
        raise MaplessError(f"{source}: 'episodes' is empty (a result of no episodes)")
    for i, e in enumerate(episodes):
        if not isinstance(e, dict):
            raise MaplessError(f"{source}: episode {i} is not an object")
        for metric in RATE_METRICS:
            if not (_is_number(e.get(metric)) and 0.0 <= e[metric] <= 1.0):
                raise MaplessError(f"{source}: episode {i}: {metric!r} must be a number in [0, 1], got "
                                   f"{e.get(metric)!r}")
        for metric in NUMBER_METRICS:
            if e.get(metric) is not None and not _is_number(e[metric]):
                raise MaplessError(f"{source}: episode {i}: {metric!r} must be a number, got {e[metric]!r}")
    for metric, entry in aggregate.items():
        if not isinstance(entry, dict):
            raise MaplessError(f"{source}: aggregate {metric!r} must be an object, got {entry!r}")
        for key in ("mean", "ci95_low", "ci95_high"):
            if entry.get(key) is not None and not _is_number(entry[key]):
                raise MaplessError(f"{source}: aggregate {metric!r}: {key!r} must be a number, got {entry[key]!r}")
    n = data.get("num_episodes")
    if n is not None and n != len(episodes):
        raise MaplessError(f"{source}: 'num_episodes' is {n!r} but 'episodes' holds {len(episodes)}")
