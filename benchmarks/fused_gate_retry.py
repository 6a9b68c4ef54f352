"""What the fused odometry's gate retry (``OdometryConfig.gate_retry``) changes at the steps it applies to.

The heuristic planner (ground truth) drives ``--episodes`` episodes of ``--split`` (default ``val``: the retry was
chosen here, not on ``test``) with sensors and full noise. Every step is estimated by the fused odometry without the
retry (the shipped VO with TTA as its prior); at each step whose ICP is gated (status 'prior:gate'), the step is
estimated again with the retry, and both errors against the true egomotion are kept: the VO's estimate (what the
fused odometry returned before the retry) and the retry's result (or the VO's again where the retry is gated too).
Prints one JSON object: the counts, per gated step the errors (dx, dz cm, dyaw crad), and the medians::

    .venv/bin/python benchmarks/fused_gate_retry.py --episodes 150
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import replace

import numpy as np

from mapless.actions import STOP
from mapless.agent import AgentSpec
from mapless.config import get_preset
from mapless.odometry.geometric import FusedOdometry
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes
from mapless.task.oracles import HeuristicPlanner

PLANAR = [0, 2, 3]


def _errors(motion: np.ndarray, truth: np.ndarray) -> list[float]:
    e = (np.asarray(motion) - truth)[PLANAR] * 100.0  # cm, cm, crad
    return [round(float(x), 3) for x in e]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=150)
    parser.add_argument("--split", default="val")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--policy-checkpoint", default="mapless/checkpoints/policy_cpu.pt")
    parser.add_argument("--vo-checkpoint", default="mapless/checkpoints/vo_cpu.pt")
    args = parser.parse_args()
    base = get_preset(args.preset)
    without = replace(base, odometry=replace(base.odometry, gate_retry=False))
    with_retry = replace(base, odometry=replace(base.odometry, gate_retry=True))
    episodes = generate_split_episodes(args.split, args.episodes, base)
    spec = AgentSpec("vo", without, policy_checkpoint=args.policy_checkpoint, vo_checkpoint=args.vo_checkpoint,
                     tta=True)
    env = PointNavEnv(without, episodes, sensors=True, source="procedural")
    fused = spec.make_odometry(env)
    retrying = FusedOdometry(fused.prior, with_retry, fused.icp.calibration)
    planner = HeuristicPlanner(env)
    steps, statuses, gated = 0, {}, []
    try:
        for i in range(len(episodes)):
            obs, info = env.reset(seed=i, options={"episode_index": i})
            planner.reset()
            fused.reset(obs)
            done = False
            while not done:
                action = planner.act()
                if action == STOP:
                    break
                after, _, terminated, truncated, info = env.step(action)
                est = fused.estimate(obs, after, action)
                statuses[est.status] = statuses.get(est.status, 0) + 1
                steps += 1
                if est.status == "prior:gate":
                    retry = retrying.estimate(obs, after, action)
                    gated.append({"episode": i, "action": int(action), "collided": bool(info["collided"]),
                                  "retry_status": retry.status, "vo_error": _errors(est.motion, info["egomotion"]),
                                  "retry_error": _errors(retry.motion, info["egomotion"])})
                obs = after
                done = terminated or truncated
    finally:
        env.close()
    taken = [g for g in gated if g["retry_status"] == "retry:icp"]

    def median(rows, key, index):
        return round(statistics.median(abs(r[key][index]) for r in rows), 3) if rows else None

    def translation(r, key):
        return float(np.hypot(r[key][0], r[key][1]))

    print(json.dumps({
        "split": args.split, "episodes": len(episodes), "fused_steps": steps, "statuses": statuses,
        "gated": len(gated), "retry_taken": len(taken),
        "retry_heading_better": sum(abs(r["retry_error"][2]) < abs(r["vo_error"][2]) for r in taken),
        "retry_translation_better": sum(translation(r, "retry_error") < translation(r, "vo_error") for r in taken),
        "median_abs_dyaw_crad": {"vo": median(taken, "vo_error", 2), "retry": median(taken, "retry_error", 2)},
        "median_translation_cm": {
            "vo": round(statistics.median(translation(r, "vo_error") for r in taken), 3) if taken else None,
            "retry": round(statistics.median(translation(r, "retry_error") for r in taken), 3) if taken else None},
        "steps_gated": gated,
    }, indent=1))


if __name__ == "__main__":
    main()
