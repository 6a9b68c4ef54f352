"""The checkpoints shipped with mapless, trained at the ``cpu`` preset: ``shipped(kind)`` finds them from anywhere.

    from mapless.checkpoints import shipped
    spec = AgentSpec("vo", CPU, policy_checkpoint=shipped("policy"), vo_checkpoint=shipped("vo"), tta=True)

``demo_checkpoints`` is the choice ``mapless demo`` makes: the given pair, else the shipped one when the preset is
theirs, else none (the demo then runs the heuristic planner), with the reason.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from mapless.errors import MaplessError

SHIPPED = {"vo": "vo_cpu.pt", "policy": "policy_cpu.pt"}
"""The shipped file of each kind."""

SHIPPED_PRESET = "cpu"
"""The preset the shipped checkpoints were trained at (their camera and networks)."""


def shipped_path(kind: str) -> Path | None:
    """The shipped checkpoint of ``kind`` ('vo' or 'policy'), or None if this install has none."""
    if kind not in SHIPPED:
        raise MaplessError(f"unknown checkpoint kind {kind!r}; expected one of {', '.join(SHIPPED)}")
    path = Path(str(files("mapless.checkpoints") / SHIPPED[kind]))
    return path if path.is_file() else None


def shipped(kind: str) -> Path:
    """The path of the shipped checkpoint of ``kind`` ('vo' or 'policy'); MaplessError if this install has none."""
    path = shipped_path(kind)
    if path is None:
        raise MaplessError(f"this install of mapless ships no {kind} checkpoint ({SHIPPED[kind]})")
    return path


def demo_checkpoints(preset: str, vo: str | Path | None = None,
                     policy: str | Path | None = None) -> tuple[Path | None, Path | None, str]:
    """(VO, policy, why) for the demo: both given, or both shipped for their preset, else (None, None, the reason
    there are none). One without the other is MaplessError."""
    if (vo is None) != (policy is None):
        raise MaplessError("mapless demo needs both --vo-checkpoint and --policy-checkpoint, or neither")
    if vo is not None:
        return Path(vo), Path(policy), "given"
    if shipped_path("vo") is None or shipped_path("policy") is None:
        return None, None, "no trained checkpoints in this install (mapless/checkpoints/)"
    if preset != SHIPPED_PRESET:
        return None, None, f"the shipped checkpoints are for preset {SHIPPED_PRESET!r}, not {preset!r}"
    return shipped("vo"), shipped("policy"), "shipped"
