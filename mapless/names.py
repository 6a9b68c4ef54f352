"""The names the library accepts where a string picks a variant, each list declared once here (torch-free, so the
config, the library and the CLI import it without the models). ``tests/test_structure.py`` fails when a list is
declared again elsewhere."""

from __future__ import annotations

SPLITS = ("train", "val", "test")
"""Procedural house splits (disjoint seed ranges, ``HouseConfig.seed_range``)."""

FAMILIES = ("apartment", "office")
"""Procedural house families (``mapless.scenes.procedural``)."""

AGENT_KINDS = ("oracle", "planner", "gt-policy", "vo")
"""Agents ``mapless eval --agent`` builds (``mapless.agent.AgentSpec``)."""

ODOMETRIES = ("learned", "geometric", "fused")
"""How the ``vo`` agent localizes: the learned VO (the paper's), depth ICP, or ICP started from and regularised by
the VO."""

RESULT_AGENTS = ("oracle", "planner", "gt-policy", "vo", "vo-tta", "vo-geometric", "vo-fused", "vo-fused-tta")
"""Every agent name ``mapless eval`` writes in a result (``AgentSpec.name``)."""

STAGES = ("bc", "dagger", "ppo")
"""Policy training stages, in order: behaviour cloning, DAgger, PPO."""

TERMINAL_REWARDS = ("success", "spl")
"""The measure the terminal reward multiplies (``TaskConfig.terminal_reward_measure``)."""

COMPRESSIONS = ("none", "depth", "all")
"""What VO pair shards gzip (``VODataConfig.compression``)."""

VO_ACTIONS = ("forward", "left", "right")
"""The VO's per-action groups, for env actions 1, 2, 3 (metrics, error models)."""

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
