"""Where a checkpoint comes from: its ``provenance`` entry, kept by every VO and policy training run.

``{"format": PROVENANCE_FORMAT, "code": {"mapless": version, "git": commit or None, "dirty": bool or None},
"stages": [stage, ...]}``, the stages in training order: those of the ``init`` checkpoint a run started from
(copied from it), then the run's own. A stage is ``{"kind": "vo train" | "policy bc" | "policy dagger" |
"policy ppo", "preset", "seed", "steps" (optimizer steps for the VO, env steps for the policy), "data" (what it
trained on: house families, split, pair or episode counts, a digest of the episodes), "init" (the checkpoint it
started from by file name and the sha256 of its weights, never a path; None for a fresh network), "options" (the
settings that set the stage apart, e.g. a teacher), "code"}``. ``mapless info CKPT`` prints it.
Checkpoints written before provenance existed have none (``stages_of`` answers []).
"""

from __future__ import annotations

import subprocess
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

from mapless import __version__

PROVENANCE_FORMAT = "mapless.provenance/1"
"""The ``format`` of a checkpoint's ``provenance`` entry."""


@lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """The package version and, when it runs from a git checkout, the commit and whether the tree had changes."""
    root = Path(__file__).resolve().parent.parent
    commit = dirty = None
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            commit = out.stdout.strip()
            status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, timeout=5)
            dirty = bool(status.stdout.strip()) if status.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return {"mapless": __version__, "git": commit, "dirty": dirty}


def init_reference(path: str | Path | None, state: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """How a stage names the checkpoint it started from: its file name and the sha256 of its weights."""
    if path is None or state is None:
        return None
    from mapless.checkpoint import weights_digest

    digest = state.get("model_sha256") or weights_digest(state["model"])
    return {"file": Path(path).name, "model_sha256": digest}


def stages_of(state: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    """The stages of a checkpoint's provenance ([] without one)."""
    prov = state.get("provenance") if state is not None else None
    if isinstance(prov, Mapping) and prov.get("format") == PROVENANCE_FORMAT and isinstance(prov.get("stages"), list):
        return [dict(s) for s in prov["stages"]]
    return []


def stage(kind: str, *, preset: str, seed: int, data: Mapping[str, Any], init: Mapping[str, Any] | None,
          options: Mapping[str, Any] | None = None, steps: int = 0) -> dict[str, Any]:
    """One stage record (see the module docstring)."""
    return {"kind": kind, "preset": preset, "seed": seed, "steps": steps, "data": dict(data),
            "init": None if init is None else dict(init), "options": dict(options or {}), "code": code_version()}


def provenance(earlier: list[dict[str, Any]], current: Mapping[str, Any], steps: int) -> dict[str, Any]:
    """The entry of a checkpoint whose run is at ``steps`` of its stage ``current``, after the ``earlier`` stages."""
    return {"format": PROVENANCE_FORMAT, "code": code_version(),
            "stages": [*earlier, {**current, "steps": int(steps)}]}
