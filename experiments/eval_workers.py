"""``mapless eval --workers``: the same evaluation in one process and in N, side by side in one run.

Evaluates one agent on the same episodes with ``workers=1`` and ``workers=N`` (default: the CPU count), one after
the other, and prints one JSON object: each run's wall-clock seconds, the speed-up, the agent's Success / SPL with
95 % intervals, and whether the two results are identical episode for episode (they must be: the run fails
otherwise). The default agent is the shipped policy with ground-truth localization, sampling its actions
(``--sample``: each episode's draws seeded by the seed + its index), so the run also measures that variant on val
against the argmax (every choice of a shipped variant is made on val).

    .venv/bin/python experiments/eval_workers.py --split val --episodes 200 --sample
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch

from mapless.agent import AgentSpec
from mapless.checkpoints import shipped_path
from mapless.config import get_preset
from mapless.eval.runner import evaluate_agent
from mapless.task.episodes import generate_split_episodes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--split", default="val")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--policy", default=str(shipped_path("policy")))
    parser.add_argument("--sample", action="store_true", help="sample the policy's actions instead of the argmax")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)  # as ``mapless eval`` (--threads 1): each worker gets the same one thread
    config = get_preset(args.preset)
    episodes = generate_split_episodes(args.split, args.episodes, config)
    spec = AgentSpec("gt-policy", config, policy_checkpoint=args.policy, deterministic=not args.sample,
                     seed=args.seed)
    runs = {}
    for workers in (1, args.workers):
        start = time.perf_counter()
        result = evaluate_agent(spec, episodes, source=f"procedural apartment {args.split}", seed=args.seed,
                                progress=False, workers=workers)
        runs[workers] = (time.perf_counter() - start, result)
    (t1, one), (tn, many) = runs[1], runs[args.workers]
    same = many.episodes == one.episodes
    print(json.dumps({
        "benchmark": "eval_workers", "preset": args.preset, "split": args.split, "episodes": len(episodes),
        "agent": spec.name, "sample": args.sample, "cpu_count": os.cpu_count(),
        "wall_s": {"1": round(t1, 1), str(args.workers): round(tn, 1)}, "speedup": round(t1 / tn, 2),
        "identical": same, "success": one.aggregate["success"], "spl": one.aggregate["spl"],
    }, indent=1))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
