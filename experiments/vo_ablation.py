"""Table 1 directions on VO error at a fixed small budget, same data: action embedding, Flip and TTA each lower MAE.

Trains the cpu VO model in three variants with every seed, on the same collected pairs and the same number of
optimizer steps, then evaluates each on the val pairs with and without test-time ensembling:

* ``full``: embedding into both FCs (the paper's 1FC + 2FC columns) and Flip at train time (Table 1 row 6);
* ``no_embedding``: the same without the action embedding;
* ``no_flip``: the same without Flip (row 3).

Directions (each per seed, and the mean): embedding = no_embedding - full, flip = no_flip - full, tta = full -
full+TTA, on forward-step translation MAE (cm) and turn rotation MAE (centi-rad); positive = the component lowers
the error. Resumable: each run lives in ``OUT/<variant>_s<seed>`` (training resumes from its last.pt) and a run with
an ``eval.json`` is skipped. Prints one JSON object.

    .venv/bin/python experiments/vo_ablation.py --data outputs/vo_data --out outputs/vo_ablation --steps 1500 \\
        --seeds 0,1 --bf16
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import replace
from pathlib import Path

from mapless.config import get_preset
from mapless.plain import write_json
from mapless.vo.datasets import PairShardDataset
from mapless.vo.metrics import evaluate_vo
from mapless.vo.model import load_vo_checkpoint
from mapless.vo.train import train

VARIANTS = {
    "full": {"embedding": "fc2", "flip_p": 0.5},
    "no_embedding": {"embedding": "none", "flip_p": 0.5},
    "no_flip": {"embedding": "fc2", "flip_p": 0.0},
}


def pooled_turns(metrics: dict, key: str) -> float:
    """``key`` ('translation_cm' or 'rotation_crad') over the left and right turns of ``evaluate_vo``'s metrics,
    weighted by their pair counts."""
    turns = [metrics[a] for a in ("left", "right")]
    return sum(t[key] * t["count"] for t in turns) / sum(t["count"] for t in turns)


def seed_differences(worse: dict[int, dict[str, float]], better: dict[int, dict[str, float]]) -> dict:
    """Per seed ``worse - better`` of each error, their mean, and whether each is positive on every seed."""
    per_seed = {seed: {k: worse[seed][k] - better[seed][k] for k in worse[seed]} for seed in worse}
    keys = next(iter(per_seed.values())).keys()
    return {"per_seed": per_seed, "mean": {k: statistics.mean(d[k] for d in per_seed.values()) for k in keys},
            "holds_every_seed": {k: all(d[k] > 0 for d in per_seed.values()) for k in keys}}


def seed_list(text: str) -> list[int]:
    """``--seeds 0,1`` as a list of ints."""
    return [int(x) for x in text.split(",")]


def _errors(metrics: dict) -> dict[str, float]:
    return {"forward_translation_cm": metrics["forward"]["translation_cm"],
            "turn_rotation_crad": pooled_turns(metrics, "rotation_crad")}


def run(args: argparse.Namespace) -> dict:
    base = get_preset(args.preset)
    out = Path(args.out)
    val = PairShardDataset(args.data, "val", config=base, shuffle_buffer=1)
    runs = {}
    for name, change in VARIANTS.items():
        for seed in args.seeds:
            run_dir = out / f"{name}_s{seed}"
            result_path = run_dir / "eval.json"
            if result_path.exists():
                runs[(name, seed)] = json.loads(result_path.read_text())
                continue
            config = replace(base, vo=replace(base.vo, embedding=change["embedding"]),
                             vo_train=replace(base.vo_train, flip_p=change["flip_p"], bf16=args.bf16))
            print(f"vo_ablation: {name} seed {seed}", file=sys.stderr)
            train_data = PairShardDataset(args.data, "train", config=config, seed=seed)
            train(config, train_data, val, run_dir, seed=seed, max_steps=args.steps, progress=not args.quiet)
            model, _ = load_vo_checkpoint(run_dir / "last.pt")
            result = {"variant": name, "seed": seed, "steps": args.steps,
                      "no_tta": _errors(evaluate_vo(model, val, tta=False)),
                      "tta": _errors(evaluate_vo(model, val, tta=True))}
            write_json(result, result_path)
            runs[(name, seed)] = result

    def direction(worse: tuple[str, str], better: tuple[str, str]) -> dict:
        return seed_differences({seed: runs[(worse[0], seed)][worse[1]] for seed in args.seeds},
                                {seed: runs[(better[0], seed)][better[1]] for seed in args.seeds})

    return {
        "benchmark": "vo_ablation", "preset": args.preset, "steps": args.steps, "seeds": args.seeds, "bf16": args.bf16,
        "runs": [r for r in runs.values()],
        "directions": {
            "embedding": direction(("no_embedding", "no_tta"), ("full", "no_tta")),
            "flip": direction(("no_flip", "no_tta"), ("full", "no_tta")),
            "tta": direction(("full", "no_tta"), ("full", "tta")),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--data", default="outputs/vo_data", help="collected train/ and val/ pairs")
    parser.add_argument("--out", default="outputs/vo_ablation")
    parser.add_argument("--steps", type=int, default=1500, help="optimizer steps per run (the fixed budget)")
    parser.add_argument("--seeds", type=seed_list, default=[0, 1])
    parser.add_argument("--bf16", action="store_true", help="bfloat16 autocast training forward (every variant)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    print(json.dumps(run(args), indent=2))


if __name__ == "__main__":
    main()
