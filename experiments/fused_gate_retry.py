"""What the fused odometry's gate retry (``OdometryConfig.gate_retry``) changes at the steps it applies to.

The heuristic planner (ground truth) drives ``--episodes`` episodes of ``--split`` (default ``val``: the retry was
chosen here, not on ``test``) with sensors and full noise. Every step is estimated by the fused odometry without the
retry (the shipped VO with TTA as its prior); at each step whose ICP is gated (status 'prior:gate'), the step is
estimated again with the retry, and both errors against the true egomotion are kept: the VO's estimate (what the
fused odometry returned before the retry) and the retry's result (or the VO's again where the retry is gated too).
Prints one JSON object: the counts, per gated step the errors (dx, dz cm, dyaw crad), and the medians::

    .venv/bin/python experiments/fused_gate_retry.py --episodes 150
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import replace

import numpy as np

from mapless.actions import STOP
from mapless.agent import same_camera
from mapless.config import get_preset
from mapless.odometry.geometric import PLANAR, FusedOdometry
from mapless.odometry.learned import LearnedOdometry
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes
from mapless.task.oracles import HeuristicPlanner
from mapless.vo.model import load_vo_checkpoint


def _errors(motion: np.ndarray, truth: np.ndarray) -> list[float]:
    e = (np.asarray(motion) - truth)[PLANAR] * 100.0  # cm, cm, crad
    return [round(float(x), 3) for x in e]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=150)
    parser.add_argument("--split", default="val")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--vo-checkpoint", default="mapless/checkpoints/vo_cpu.pt")
    args = parser.parse_args()
    base = get_preset(args.preset)
    without = replace(base, odometry=replace(base.odometry, gate_retry=False))
    with_retry = replace(base, odometry=replace(base.odometry, gate_retry=True))
    episodes = generate_split_episodes(args.split, args.episodes, base)
    vo, trained = load_vo_checkpoint(args.vo_checkpoint)
    same_camera(args.vo_checkpoint, trained, base)
    learned = LearnedOdometry(vo, without, tta=True)
    fused = FusedOdometry(learned, without)
    retrying = FusedOdometry(learned, with_retry, fused.icp.calibration)
    env = PointNavEnv(without, episodes, sensors=True, source="procedural")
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

    def translation(r, key):
        return float(np.hypot(r[key][0], r[key][1]))

    def median(size):  # over the taken retries, of size(row, 'vo_error' | 'retry_error'), both ways
        return {name: round(statistics.median(size(r, f"{name}_error") for r in taken), 3) if taken else None
                for name in ("vo", "retry")}

    print(json.dumps({
        "split": args.split, "episodes": len(episodes), "fused_steps": steps, "statuses": statuses,
        "gated": len(gated), "retry_taken": len(taken),
        "retry_heading_better": sum(abs(r["retry_error"][2]) < abs(r["vo_error"][2]) for r in taken),
        "retry_translation_better": sum(translation(r, "retry_error") < translation(r, "vo_error") for r in taken),
        "median_abs_dyaw_crad": median(lambda r, key: abs(r[key][2])),
        "median_translation_cm": median(translation),
        "steps_gated": gated,
    }, indent=1))


if __name__ == "__main__":
    main()
