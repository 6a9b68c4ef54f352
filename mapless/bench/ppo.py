"""PPO training throughput against the bare vector env it steps, in one run.

For one preset, the same ``VectorPointNavEnv`` layout (``policy_train.num_envs`` envs, ``envs_per_worker`` per
worker) is timed twice:

* ``vector_env``: random non-STOP actions, nothing else (the upper bound of the loop's env-step rate);
* ``ppo``: ``mapless.policy.train.train_policy`` on the ppo stage for ``updates`` updates (rollout with the policy
  acting, GAE, ``ppo_epochs`` x ``num_mini_batches`` PPO steps, logging; checkpoints only at the end). Its env steps
  per second are read per update from the training log; the first update (env start-up, first allocations) is
  excluded.

With a teacher or auxiliary losses asked for, the PPO run is repeated in the same process for each addition
(``variants``: plain PPO, + auxiliary losses, + teacher, + both, from the same initial weights and episodes), each
with its CPU per env step by part (``env``: the workers stepping and rendering, ``teacher``: the workers' teacher
``act`` calls, ``inference``: this process collecting, ``learn``: GAE and the gradient steps, auxiliary heads
included); ``added_cpu_ms_per_env_step`` is what each addition costs over plain PPO.

Figures are medians of the per-repeat / per-update rates, every value reported, and the ratio ppo / vector_env
(target >= 0.5). CPU time is accounted too (``cpu_ms_per_env_step``: the workers', and this process's while
collecting and while learning), with ``cpu_bound_ratio``, the ratio that the two runs' CPU per env step allows when
every core is busy (see ``_cpu_accounting``). ``bench_ppo`` is the entry point; the CLI prints its JSON.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mapless import __version__
from mapless.config import get_preset
from mapless.policy.train import train_policy
from mapless.task.episodes import generate_split_episodes
from mapless.task.vector_env import VectorPointNavEnv


def bench_ppo(preset: str = "cpu", updates: int = 6, repeats: int = 3, *, progress: bool = False,
              overrides: Mapping[str, Any] | None = None,
              model_overrides: Mapping[str, Any] | None = None, teacher: str = "none",
              aux_tasks: tuple[str, ...] = ()) -> dict[str, Any]:
    """Env steps/s of the PPO loop and of the bare vector env for ``preset``; see the module docstring.
    ``overrides``: ``PolicyTrainConfig`` fields to change (e.g. ``{"num_envs": 12, "envs_per_worker": 6}``);
    ``model_overrides``: ``PolicyModelConfig`` fields (a smaller network, e.g. ``{"resize_shortest_edge": 32}``);
    ``teacher`` / ``aux_tasks``: also time PPO with them (``variants``)."""
    config = get_preset(preset)
    config = replace(config, policy_train=replace(config.policy_train, **dict(overrides or {})),
                     policy=replace(config.policy, **dict(model_overrides or {})))
    tc = config.policy_train
    episodes = generate_split_episodes("train", max(2 * tc.num_envs, 20), config)
    shards = [episodes[i::tc.num_envs] for i in range(tc.num_envs)]
    steps = tc.rollout_steps * updates
    rng = np.random.default_rng(0)

    env_rates, env_cpu = [], []
    with VectorPointNavEnv(config, shards, envs_per_worker=tc.envs_per_worker, seed=0) as envs:
        envs.reset()
        for _ in range(10):
            envs.step(rng.integers(1, 4, tc.num_envs))
        steps_per_repeat = steps // repeats or 1
        n = steps_per_repeat * tc.num_envs
        for _ in range(repeats):
            t0, cpu0, (busy0, _) = time.perf_counter(), time.process_time(), envs.cpu_seconds()
            for _ in range(steps_per_repeat):
                envs.step(rng.integers(1, 4, tc.num_envs))
            wall, busy = time.perf_counter() - t0, envs.cpu_seconds()[0] - busy0
            env_rates.append(n / wall)
            env_cpu.append({"worker_ms": 1e3 * busy / n, "main_ms": 1e3 * (time.process_time() - cpu0) / n,
                            "core_use": (busy + time.process_time() - cpu0) / (wall * (os.cpu_count() or 1))})

    budget = (updates + 1) * tc.rollout_steps * tc.num_envs
    variants = {"ppo": {}}
    if aux_tasks:
        variants["aux"] = {"aux_tasks": tuple(aux_tasks)}
    if teacher != "none":
        variants["teacher"] = {"teacher": teacher}
    if aux_tasks and teacher != "none":
        variants["both"] = {"aux_tasks": tuple(aux_tasks), "teacher": teacher}
    logs = {}
    for name, fields in variants.items():
        run_config = replace(config, policy_train=replace(tc, ppo_steps=budget, checkpoint_every=updates + 1,
                                                          **fields))
        with tempfile.TemporaryDirectory(prefix="mapless-bench-ppo-") as tmp:
            train_policy(run_config, "ppo", episodes, Path(tmp), resume=False, progress=progress)
            lines = [json.loads(line) for line in (Path(tmp) / "log.jsonl").read_text().splitlines()]
        logs[name] = [e for e in lines if e["event"] == "update"][1:]
    per_update = logs["ppo"]
    ppo_rates = [e["env_steps_per_s"] for e in per_update]
    collect_s = [e["collect_s"] for e in per_update]
    update_s = [e["update_s"] for e in per_update]
    env_median, ppo_median = statistics.median(env_rates), statistics.median(ppo_rates)
    cpu = _cpu_accounting(env_cpu, per_update, tc.rollout_steps * tc.num_envs)
    by_variant = {name: {"env_steps_per_s": statistics.median(e["env_steps_per_s"] for e in log),
                         "env_steps_per_s_updates": [e["env_steps_per_s"] for e in log],
                         "cpu_ms_per_env_step": _cpu_accounting(env_cpu, log, tc.rollout_steps * tc.num_envs)["ppo"],
                         "options": {k: list(v) if isinstance(v, tuple) else v for k, v in variants[name].items()}}
                  for name, log in logs.items()}
    added = {}
    if "aux" in by_variant:
        added["aux"] = {part: by_variant["aux"]["cpu_ms_per_env_step"][part] - cpu["ppo"][part]
                        for part in ("inference", "learn", "total")}
    if "teacher" in by_variant:
        added["teacher"] = {"teacher": by_variant["teacher"]["cpu_ms_per_env_step"]["teacher"],
                            "learn": by_variant["teacher"]["cpu_ms_per_env_step"]["learn"] - cpu["ppo"]["learn"],
                            "total": by_variant["teacher"]["cpu_ms_per_env_step"]["total"] - cpu["ppo"]["total"]}
    return {
        "benchmark": "ppo",
        "preset": preset,
        "num_envs": tc.num_envs,
        "envs_per_worker": tc.envs_per_worker,
        "rollout_steps": tc.rollout_steps,
        "ppo_epochs": tc.ppo_epochs,
        "num_mini_batches": tc.num_mini_batches,
        "vector_env_steps_per_s": env_median,
        "vector_env_runs": env_rates,
        "ppo_env_steps_per_s": ppo_median,
        "ppo_updates": ppo_rates,
        "ppo_collect_s_median": statistics.median(collect_s),
        "ppo_update_s_median": statistics.median(update_s),
        "update_threads": tc.update_threads or tc.torch_threads,
        "overrides": dict(overrides or {}),
        "model_overrides": dict(model_overrides or {}),
        "ratio": ppo_median / env_median,
        "target_ratio": 0.5,
        "cpu_ms_per_env_step": cpu,
        "cpu_bound_ratio": cpu["vector_env"]["total"] / cpu["ppo"]["total"],
        "variants": by_variant,
        "added_cpu_ms_per_env_step": added,
        "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "mapless": __version__,
    }


def _cpu_accounting(env_runs: list[dict[str, float]], updates: list[dict[str, Any]],
                    steps_per_update: int) -> dict[str, dict[str, float]]:
    """Median CPU milliseconds per env step, by where they go, in the bare vector env and in the PPO loop.

    ``vector_env``: the workers' stepping (``worker``) and this process sending actions / copying observations
    (``main``); ``ppo``: the workers' stepping (``env``, polling and the teacher excluded), the teacher's ``act``
    calls in the workers (``teacher``, 0 without one), this process while collecting
    (``inference``: the policy's forward, preprocessing, goal tracking, bookkeeping) and while learning
    (``learn``: GAE and the gradient steps). The ratio of the two totals (``cpu_bound_ratio``) is what PPO / vector
    env would be if both runs kept every core busy: the loop can beat it only by filling cores the bare env leaves
    idle (``vector_env.core_use`` < 1), so on a saturated machine it bounds the loop whatever the pipelining."""
    env = {part: statistics.median(r[key] for r in env_runs)
           for part, key in (("worker", "worker_ms"), ("main", "main_ms"), ("core_use", "core_use"))}
    env["total"] = env["worker"] + env["main"]
    ms = 1e3 / steps_per_update
    ppo = {part: statistics.median(u[key] for u in updates) * ms
           for part, key in (("env", "env_busy_cpu_s"), ("inference", "collect_cpu_s"), ("learn", "update_cpu_s"))}
    ppo["teacher"] = statistics.median(u.get("expert_cpu_s", 0.0) for u in updates) * ms
    ppo["env"] -= ppo["teacher"]
    ppo["total"] = ppo["env"] + ppo["teacher"] + ppo["inference"] + ppo["learn"]
    return {"vector_env": env, "ppo": ppo}
