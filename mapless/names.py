"""The names the library accepts where a string picks a variant, each list declared once here (torch-free, so the
config and the CLI import it without the models)."""

from __future__ import annotations

TEACHERS = ("none", "oracle", "planner")
"""PPO's privileged teacher (``PolicyTrainConfig.teacher``): none, the shortest-path follower, the heuristic planner."""

AUX_TASKS = ("inverse_dynamics", "temporal_distance", "cpc_a")
"""The policy's auxiliary losses (``PolicyTrainConfig.aux_tasks``, ``mapless.policy.auxiliary``), in the order their
losses are computed."""


def check_aux_tasks(tasks: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """``tasks`` as a tuple, or ValueError naming an unknown or repeated one."""
    unknown = [t for t in tasks if t not in AUX_TASKS]
    if unknown:
        raise ValueError(f"unknown auxiliary task {unknown[0]!r}; expected some of {', '.join(AUX_TASKS)}")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"auxiliary tasks {', '.join(tasks)} name one twice")
    return tuple(tasks)
