"""What a smaller cpu policy network saves in the PPO loop and what it costs in SPL on a short run.

For each network variant (``PolicyModelConfig`` overrides of the cpu preset; ``cpu`` is the shipped shape):

1. **Loop** (``--bench``; stop background jobs first, these are wall-clock rates): ``mapless.bench.ppo.bench_ppo``
   with the variant's network, PPO env-steps/s against the bare vector env in the same call, and the ratio.
2. **Short run**: the first stage of the recipe, behaviour cloning of the planner (``--steps`` env steps, the same
   training episodes, seed and hyper-parameters for every variant), from scratch; its wall time is recorded.
3. **SPL**: that checkpoint as the ground-truth-localization agent on the first ``--episodes`` test episodes,
   full noise, argmax actions (what ``mapless eval --agent gt-policy`` runs), Success / SPL with 95 % intervals.

Resumable: each variant trains in ``OUT/<variant>`` (resumes from its last.pt) and a variant with an
``eval.json`` is not evaluated again. Prints one JSON object::

    .venv/bin/python experiments/policy_small.py --episodes-file outputs/policy/train_episodes_v2.json.gz \\
        --out outputs/policy_small --steps 200000 --episodes 200
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from mapless.agent import AgentSpec
from mapless.bench.ppo import bench_ppo
from mapless.config import get_preset
from mapless.eval.runner import evaluate_agent
from mapless.plain import write_json
from mapless.policy.model import build_policy
from mapless.policy.train import train_policy
from mapless.task.episodes import generate_split_episodes, load_episodes

VARIANTS = {
    "cpu": {},
    "input32": {"resize_shortest_edge": 32},
    "input32_width128": {"resize_shortest_edge": 32, "hidden_size": 128, "rnn_hidden": 128},
}
"""``cpu``: depth at 113x64, ResNet-tiny (base 8), visual FC 256, LSTM 2x256. ``input32``: depth at 56x32.
``input32_width128``: that and a visual FC and LSTM of 128 (2 layers)."""


def _variants(text: str) -> list[str]:
    names = [v for v in text.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown variants {unknown}; expected a subset of {', '.join(VARIANTS)}")
    return names


def run(args: argparse.Namespace) -> dict:
    base = get_preset("cpu")
    out = Path(args.out)
    train_episodes = None
    test_episodes = generate_split_episodes("test", args.episodes, base)
    results = {}
    for name in args.variants:
        config = replace(base, policy=replace(base.policy, **VARIANTS[name]),
                         policy_train=replace(base.policy_train, bc_steps=args.steps))
        model = build_policy(config)
        entry: dict = {"variant": name, "model_overrides": VARIANTS[name], "input_hw": list(model.input_hw),
                       "parameters": sum(p.numel() for p in model.parameters())}
        if args.bench:
            loop = bench_ppo("cpu", updates=args.updates, model_overrides=VARIANTS[name])
            entry["loop"] = {k: loop[k] for k in ("vector_env_steps_per_s", "ppo_env_steps_per_s", "ratio",
                                                  "ppo_collect_s_median", "ppo_update_s_median")}
        run_dir = out / name
        result_path = run_dir / "eval.json"
        if result_path.exists():
            entry.update({k: v for k, v in json.loads(result_path.read_text()).items() if k not in entry})
        elif args.steps > 0:
            if train_episodes is None:
                train_episodes = load_episodes(args.episodes_file, progress=not args.quiet)
            print(f"policy_small: {name}: bc {args.steps} steps", file=sys.stderr)
            start = time.perf_counter()
            summary = train_policy(config, "bc", train_episodes, run_dir, progress=not args.quiet)
            if summary.get("signal"):
                raise SystemExit(f"policy_small: stopped by {summary['signal']}; run again to resume")
            torch.set_num_threads(1)
            spec = AgentSpec("gt-policy", base, policy_checkpoint=run_dir / "last.pt")
            result = evaluate_agent(spec, test_episodes, source="procedural test split", family="apartment",
                                    progress=not args.quiet)
            short = {"bc_steps": args.steps, "train_seconds_last_call": round(time.perf_counter() - start, 1),
                     "test_episodes": args.episodes,
                     "test": {k: result.aggregate[k] for k in ("success", "spl", "soft_spl", "collisions")}}
            write_json(short, result_path)
            entry.update(short)
        results[name] = entry
    return {"benchmark": "policy_small", "steps": args.steps, "episodes": args.episodes, "variants": results}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", type=_variants, default=list(VARIANTS), help=f"subset of {', '.join(VARIANTS)}")
    parser.add_argument("--episodes-file", default="outputs/policy/train_episodes_v2.json.gz",
                        help="training episodes (.json.gz, as `mapless policy train --episodes-file` writes)")
    parser.add_argument("--out", default="outputs/policy_small")
    parser.add_argument("--steps", type=int, default=200_000, help="bc env steps per variant (0: loop only)")
    parser.add_argument("--episodes", type=int, default=200, help="test episodes of the SPL measurement")
    parser.add_argument("--bench", action="store_true", help="also time the PPO loop of each variant")
    parser.add_argument("--updates", type=int, default=6, help="PPO updates of the loop timing")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    print(json.dumps(run(args), indent=2))


if __name__ == "__main__":
    main()
