"""The paper's Table 1 at cpu scale: VO variants x seeds, each trained on a fixed budget and driven by the same
policy through the test episodes, with and without test-time ensembling; then ``mapless report``.

Rows (PAPER.md Table 1; all R18 half width unless named): ``r1`` no embedding, ``r2`` embedding into FC1,
``r3`` into both FCs, ``r4`` + Swap at train time, ``r6`` + Flip, ``r8`` + Flip + Swap, ``r12`` = r3 on the 3x data
(``--data-3x``), ``r50`` = r6 with ResNet-50. Every row is evaluated without TTA and with TTA (Flip + Swap).
Resumable: a VO run continues from its ``last.pt``, a finished VO run (``done.json``) is not retrained and an
existing result JSON is not re-evaluated. Prints the report summary as JSON.

    .venv/bin/python experiments/ablation.py --policy-checkpoint P --data outputs/vo_data --steps 3000 \\
        --seeds 0,1,2 --episodes 200 --rows r1,r3,r6 --out outputs/ablation
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from mapless.agent import AgentSpec
from mapless.config import get_preset
from mapless.eval.report import write_report
from mapless.eval.runner import evaluate_agent
from mapless.task.episodes import generate_split_episodes
from mapless.vo.datasets import PairShardDataset
from mapless.vo.train import train

ROWS = {
    "r1": {"embedding": "none", "flip_p": 0.0, "swap_p": 0.0},
    "r2": {"embedding": "fc1", "flip_p": 0.0, "swap_p": 0.0},
    "r3": {"embedding": "fc2", "flip_p": 0.0, "swap_p": 0.0},
    "r4": {"embedding": "fc2", "flip_p": 0.0, "swap_p": 0.5},
    "r6": {"embedding": "fc2", "flip_p": 0.5, "swap_p": 0.0},
    "r8": {"embedding": "fc2", "flip_p": 0.5, "swap_p": 0.5},
    "r12": {"embedding": "fc2", "flip_p": 0.0, "swap_p": 0.0, "data": "3x"},
    "r50": {"embedding": "fc2", "flip_p": 0.5, "swap_p": 0.0, "encoder": "resnet50"},
}


def run(args: argparse.Namespace) -> dict:
    base = get_preset(args.preset)
    out = Path(args.out)
    episodes = generate_split_episodes("test", args.episodes, base)
    results = []
    for row in args.rows:
        spec = ROWS[row]
        data = args.data_3x if spec.get("data") == "3x" else args.data
        if data is None:
            print(f"ablation: row {row} needs --data-3x; skipped", file=sys.stderr)
            continue
        vo_cfg = replace(base.vo, embedding=spec["embedding"], encoder=spec.get("encoder", base.vo.encoder))
        config = replace(base, vo=vo_cfg, vo_train=replace(base.vo_train, flip_p=spec["flip_p"],
                                                           swap_p=spec["swap_p"]))
        for seed in args.seeds:
            run_dir = out / f"{row}_s{seed}"
            if not (run_dir / "done.json").exists():
                print(f"ablation: training {row} seed {seed}", file=sys.stderr)
                summary = train(config, PairShardDataset(data, "train", config=config, seed=seed),
                                PairShardDataset(data, "val", config=config, shuffle_buffer=1), run_dir,
                                seed=seed, max_steps=args.steps, progress=not args.quiet)
                (run_dir / "done.json").write_text(json.dumps(summary))
            for tta in (False, True):
                path = run_dir / f"eval_{'tta' if tta else 'plain'}.json"
                if not path.exists():
                    spec = AgentSpec("vo", base, policy_checkpoint=args.policy_checkpoint,
                                     vo_checkpoint=run_dir / "last.pt", tta=tta)
                    evaluate_agent(spec, episodes, source="procedural apartment test", family="apartment",
                                   progress=not args.quiet).write(path)
                results.append(path)
    return write_report([*results, *args.reference], out / "report")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--policy-checkpoint", required=True)
    parser.add_argument("--data", default="outputs/vo_data")
    parser.add_argument("--data-3x", default=None, help="pairs 3x the size of --data (row r12)")
    parser.add_argument("--out", default="outputs/ablation")
    parser.add_argument("--steps", type=int, default=3000, help="VO optimizer steps per run (the fixed budget)")
    parser.add_argument("--seeds", type=lambda s: [int(x) for x in s.split(",")], default=[0, 1, 2])
    parser.add_argument("--rows", type=lambda s: s.split(","), default=list(ROWS))
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--reference", nargs="*", default=[], help="result JSONs of reference agents (planner, GT)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    unknown = [r for r in args.rows if r not in ROWS]
    if unknown:
        parser.error(f"unknown rows {unknown}; expected some of {', '.join(ROWS)}")
    print(json.dumps(run(args), indent=2, default=str))


if __name__ == "__main__":
    main()
