"""Odometry drift: the pose error that integrating an odometry's estimates builds up along whole trajectories.

For each episode the heuristic planner (``mapless.task.oracles.HeuristicPlanner``, ground truth) drives a
``PointNavEnv`` with sensors on and the config's full actuation and sensor noise. At each non-STOP step the
odometry's estimate of the step's egomotion (from the observations before and after it and the action) is
integrated with ``mapless.geometry.compose`` from the true start pose, with dy set to 0 (the estimate stays at the
start height).
After the k-th such step (k = 1, 2, ...) the error is recorded against the true pose:

* position error: x-z distance between estimated and true position, metres;
* heading error: estimated yaw - true yaw wrapped to [-pi, pi), radians (signed per episode, absolute in curves).

Episode i runs with ``reset(seed=seed + i)``, so a seed replays the trajectories, frames and noise exactly.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn
from tqdm import tqdm

from mapless.actions import STOP
from mapless.config import Config
from mapless.geometry import compose, wrap_angle
from mapless.odometry.interface import Odometry
from mapless.odometry.learned import LearnedOdometry
from mapless.task.env import PointNavEnv
from mapless.task.episodes import Episode
from mapless.task.oracles import HeuristicPlanner


def _curve(errors: list[np.ndarray]) -> dict[str, list[float]]:
    """Per step count 1..T: statistics over the episodes that ran at least that many VO steps."""
    length = max((len(e) for e in errors), default=0)
    out: dict[str, list] = {k: [] for k in ("step", "count", "mean", "median", "p25", "p75")}
    for k in range(length):
        values = np.array([e[k] for e in errors if len(e) > k])
        out["step"].append(k + 1)
        out["count"].append(int(len(values)))
        out["mean"].append(float(values.mean()))
        out["median"].append(float(np.median(values)))
        out["p25"].append(float(np.percentile(values, 25)))
        out["p75"].append(float(np.percentile(values, 75)))
    return out


def vo_drift(model: nn.Module, config: Config, episodes: Sequence[Episode], *, tta: bool = False, seed: int = 0,
             max_steps: int | None = None, scenes_dir: str | Path | None = None,
             progress: bool = False) -> dict[str, Any]:
    """``odometry_drift`` of a VO model's learned odometry (``tta``: with the paper's test-time ensembling)."""
    was_training = model.training
    try:
        result = odometry_drift(lambda env: LearnedOdometry(model, config, tta=tta), config, episodes, seed=seed,
                                max_steps=max_steps, scenes_dir=scenes_dir, progress=progress,
                                desc=f"drift {'vo-tta' if tta else 'vo'}")
    finally:
        model.train(was_training)
    result["tta"] = tta
    return result


def odometry_drift(
    make_odometry: Callable[[PointNavEnv], Odometry],
    config: Config,
    episodes: Sequence[Episode],
    *,
    seed: int = 0,
    max_steps: int | None = None,
    scenes_dir: str | Path | None = None,
    progress: bool = False,
    desc: str = "drift",
) -> dict[str, Any]:
    """Accumulated pose error of an odometry vs steps along planner trajectories (module docstring).

    ``make_odometry(env)`` builds the odometry for the env the episodes run in; ``max_steps`` caps the env steps
    of each episode; ``progress`` shows a bar of episodes (``desc``) on stderr. Returns ``{'seed', 'tta' (None here;
    ``vo_drift`` sets it), 'num_episodes', 'episodes':
    [{'episode_id', 'steps' (non-STOP steps), 'path_length_m' (true), 'position_error_m' [per step],
    'heading_error_rad' [per step, signed], 'final_position_error_m', 'final_heading_error_rad'}],
    'position_error_m' / 'heading_error_rad': {'step', 'count', 'mean', 'median', 'p25', 'p75'} over episodes
    still running at each step (heading: absolute error), 'summary': {'mean_final_position_error_m',
    'median_final_position_error_m', 'mean_final_heading_error_rad' (absolute), 'error_per_m' (sum of final
    position errors / sum of true path lengths), 'vo_steps'}}``.
    """
    env = PointNavEnv(config, list(episodes), scenes_dir=scenes_dir, sensors=True)
    planner = HeuristicPlanner(env)
    odometry = make_odometry(env)
    per_episode = []
    try:
        for i in tqdm(range(len(env.episodes)), desc=desc, unit="episode", file=sys.stderr, disable=not progress):
            obs, info = env.reset(seed=seed + i, options={"episode_index": i})
            planner.reset()
            odometry.reset(obs)
            true_pose = info["pose"].copy()
            est = true_pose.copy()
            pos_err, yaw_err = [], []
            done, steps = False, 0
            while not done and (max_steps is None or steps < max_steps):
                action = int(planner.act(obs))
                obs_next, _, terminated, truncated, info = env.step(action)
                steps += 1
                done = terminated or truncated
                if action != STOP:
                    ego = odometry.estimate(obs, obs_next, action).motion
                    est = compose(est, np.array([ego[0], 0.0, ego[2], ego[3]]))
                    true_pose = info["pose"]
                    pos_err.append(math.hypot(est[0] - true_pose[0], est[2] - true_pose[2]))
                    yaw_err.append(wrap_angle(float(est[3] - true_pose[3])))
                obs = obs_next
            per_episode.append({
                "episode_id": info["episode_id"],
                "steps": len(pos_err),
                "path_length_m": float(info["path_length"]),
                "position_error_m": pos_err,
                "heading_error_rad": yaw_err,
                "final_position_error_m": pos_err[-1] if pos_err else 0.0,
                "final_heading_error_rad": yaw_err[-1] if yaw_err else 0.0,
            })
    finally:
        env.close()
    finals = np.array([e["final_position_error_m"] for e in per_episode])
    path_total = sum(e["path_length_m"] for e in per_episode)
    return {
        "seed": seed,
        "tta": None,
        "num_episodes": len(per_episode),
        "episodes": per_episode,
        "position_error_m": _curve([np.array(e["position_error_m"]) for e in per_episode]),
        "heading_error_rad": _curve([np.abs(e["heading_error_rad"]) for e in per_episode]),
        "summary": {
            "mean_final_position_error_m": float(finals.mean()),
            "median_final_position_error_m": float(np.median(finals)),
            "mean_final_heading_error_rad": float(np.mean([abs(e["final_heading_error_rad"]) for e in per_episode])),
            "error_per_m": float(finals.sum() / path_total) if path_total > 0 else math.nan,
            "vo_steps": int(sum(e["steps"] for e in per_episode)),
        },
    }

