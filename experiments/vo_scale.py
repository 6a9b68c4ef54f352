"""Table 1's data-size and encoder rows at cpu scale: the same step budget and seeds for every row.

Rows (each trained from scratch with every seed, the cpu VO's recipe otherwise: RGB-D, action embedding in both
FCs, Flip, Adam at a constant lr, early stopping on the ``--data`` val pairs):

* ``r18_40k``: the cpu encoder (ResNet-18, half width) on the first ``--small-pairs`` train pairs (whole shards of
  the same collection, so the smaller set is a prefix of the larger one: the paper's data-size rows);
* ``r18_all``: the same on every train pair of ``--data``;
* ``r50_all``: the paper's deeper encoder (ResNet-50, half width, bottleneck blocks) on every train pair;
* ``r18w_all``: a wider ResNet-18 (full width, ``base_planes`` 64) on every train pair.

Each run is evaluated at the end of its budget (``last.pt``) and at its early-stopping choice (``best.pt``, the
lowest loss on ``--data``'s val pairs, when an epoch ended inside the budget) on ``--eval-data``'s val pairs, with
and without test-time ensembling; give a collection the runs did not validate on (another ``vo collect`` seed) so
that the model selection does not touch the reported numbers. Rows are compared at their early-stopping choice
(``last`` where none): differences (per seed and averaged over the seeds, each with a 95 % interval over the
evaluation pairs, paired: every model is measured on the same pairs) ``data`` = r18_40k - r18_all, ``depth`` =
r18_all - r50_all, ``width`` = r18_all - r18w_all, on forward-step translation MAE (cm) and turn rotation MAE
(centi-rad), with TTA; positive = more data / the bigger encoder lowers the error (the paper's direction).
Then the paper's agent (``--policy``, the shipped one by default, with each run's chosen VO as its only
localization, TTA: Table 1's Success and SPL columns) drives ``--agent-episodes`` episodes of ``--agent-split``
(default 200 ``val``), and the same differences are taken on Success and SPL, paired on the episodes (positive = the
paper's direction). Resumable: each run lives in ``OUT/<row>_s<seed>`` (training resumes from its
last.pt) and a run with an ``eval.json`` is skipped. Prints one JSON object.

    .venv/bin/python experiments/vo_scale.py --data outputs/vo_data300k --eval-data outputs/vo_val_fresh \\
        --out outputs/vo_scale --steps 10000 --seeds 0,1 --rows r18_40k,r18_all,r50_all --bf16
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

from vo_ablation import (  # this folder's sibling script
    pooled_turns,
    seed_list,
)

from mapless.agent import AgentSpec
from mapless.checkpoints import shipped_path
from mapless.config import get_preset
from mapless.eval.runner import evaluate_agent
from mapless.plain import write_json
from mapless.task.episodes import generate_split_episodes
from mapless.task.metrics import mean_ci95, paired_difference as paired_difference_items
from mapless.vo.datasets import PairShardDataset
from mapless.vo.metrics import evaluate_vo
from mapless.vo.model import load_vo_checkpoint
from mapless.vo.train import train

ROWS = {
    "r18_40k": {"encoder": "resnet18", "base_planes": 32, "small": True},
    "r18_all": {"encoder": "resnet18", "base_planes": 32, "small": False},
    "r50_all": {"encoder": "resnet50", "base_planes": 32, "small": False},
    "r18w_all": {"encoder": "resnet18", "base_planes": 64, "small": False},
}
DIFFERENCES = {"data": ("r18_40k", "r18_all"), "depth": ("r18_all", "r50_all"), "width": ("r18_all", "r18w_all")}


def _errors(metrics: dict) -> dict[str, float]:
    return {"forward_translation_cm": metrics["forward"]["translation_cm"],
            "forward_rotation_crad": metrics["forward"]["rotation_crad"],
            "turn_translation_cm": pooled_turns(metrics, "translation_cm"),
            "turn_rotation_crad": pooled_turns(metrics, "rotation_crad")}


HEADLINE = {"forward_translation_cm": (0, "translation_cm"), "turn_rotation_crad": ((1, 2), "rotation_crad")}
"""The two errors Table 1's rows are compared on: (VO action indices of its pairs, per-pair error key)."""


def _headline_pairs(pairs: dict) -> dict[str, list[float]]:
    """Per-pair errors of the headline metrics: forward pairs' translation, turn pairs' rotation (data order)."""
    out = {}
    for name, (actions, key) in HEADLINE.items():
        wanted = {actions} if isinstance(actions, int) else set(actions)
        out[name] = [round(e, 4) for a, e in zip(pairs["action"], pairs[key]) if a in wanted]
    return out


def _interval(got: dict[str, float]) -> dict[str, float]:
    """``mean_ci95``'s result in this benchmark's form: ``{"mean", "ci": [low, high], "n"}``."""
    return {"mean": got["mean"], "ci": [got["ci95_low"], got["ci95_high"]], "n": got["n"]}


def mean_interval(values: list[float]) -> dict[str, float]:
    """Mean and its 95 % interval over ``values`` (evaluation pairs or episodes, ``n`` of them):
    ``mapless.task.metrics.mean_ci95`` without bounds (Wilson for success rates, Student-t otherwise)."""
    return _interval(mean_ci95(values, lower=None))


def paired_difference(worse: dict[int, dict], better: dict[int, dict], keys: tuple[str, ...] = tuple(HEADLINE)) -> dict:
    """``worse - better`` of each of ``keys`` (default: the headline errors) on the same evaluation items (pairs or
    episodes), by ``mapless.task.metrics.paired_difference``: per seed and averaged over the seeds, each with a
    95 % interval over the items. ``holds_every_seed``: the difference is positive (the paper's direction) on every
    seed."""
    out: dict = {"per_seed": {seed: {} for seed in sorted(worse)}, "mean_over_seeds": {}, "holds_every_seed": {}}
    for k in keys:
        got = paired_difference_items({s: w[k] for s, w in worse.items()}, {s: b[k] for s, b in better.items()})
        for seed, interval in got["per_seed"].items():
            out["per_seed"][seed][k] = _interval(interval)
        out["mean_over_seeds"][k] = _interval(got["mean_over_seeds"])
        out["holds_every_seed"][k] = got["sign_every_seed"] == 1
    return out


def _measure(model, data) -> dict:
    """Errors with and without TTA, the headline errors' intervals and their per-pair values (with TTA)."""
    plain = evaluate_vo(model, data, tta=False)
    tta = evaluate_vo(model, data, tta=True, per_pair=True)
    pairs = _headline_pairs(tta["pairs"])
    return {"no_tta": _errors(plain), "tta": _errors(tta),
            "tta_interval": {k: mean_interval(v) for k, v in pairs.items()}, "tta_pairs": pairs}


AGENT_METRICS = ("success", "spl")
"""What the agent evaluation compares (Table 1's first two columns)."""


def _agent_items(path: Path) -> dict[str, list[float]]:
    episodes = json.loads(path.read_text())["episodes"]
    return {k: [float(e[k]) for e in episodes] for k in AGENT_METRICS}


def evaluate_agents(args: argparse.Namespace, runs: dict) -> dict:
    """The paper's agent (the policy with each run's VO as its only localization, TTA) on ``--agent-episodes``
    episodes of ``--agent-split``, with each run's early-stopping choice (``last.pt`` where none); resumable (an
    existing result is kept). Returns ``{(row, seed): result path}``."""
    config = get_preset(args.preset)
    episodes = generate_split_episodes(args.agent_split, args.agent_episodes, config)
    paths = {}
    for (name, seed), result in runs.items():
        run_dir = Path(args.out) / f"{name}_s{seed}"
        path = run_dir / f"agent_{args.agent_split}{args.agent_episodes}.json"
        if not path.exists():
            print(f"vo_scale: agent with {name} seed {seed} on {len(episodes)} {args.agent_split} episodes",
                  file=sys.stderr)
            checkpoint = run_dir / ("best.pt" if result.get("best") else "last.pt")
            spec = AgentSpec("vo", config, policy_checkpoint=args.policy, vo_checkpoint=checkpoint, tta=True,
                             odometry="learned")
            evaluate_agent(spec, episodes, source=f"procedural apartment {args.agent_split}", family="apartment",
                           progress=not args.quiet, workers=args.agent_workers).write(path)
        paths[(name, seed)] = path
    return paths


def agent_summary(args: argparse.Namespace, paths: dict) -> dict:
    """Per row and seed Success / SPL with 95 % intervals over the episodes, and Table 1's differences paired on
    the episodes (``better - worse``: positive = more data / the bigger encoder navigates better)."""
    items = {key: _agent_items(path) for key, path in paths.items()}
    rows = {name: {str(seed): {k: mean_interval(items[(name, seed)][k]) for k in AGENT_METRICS}
                   for seed in args.seeds} for name in args.rows}
    differences = {k: paired_difference({s: items[(better, s)] for s in args.seeds},
                                        {s: items[(worse, s)] for s in args.seeds}, AGENT_METRICS)
                   for k, (worse, better) in DIFFERENCES.items() if worse in args.rows and better in args.rows}
    return {"split": args.agent_split, "episodes": args.agent_episodes, "policy": str(args.policy),
            "rows": rows, "differences": differences}


def _without_pairs(result: dict) -> dict:
    """A run's eval.json without its per-pair errors (the printed summary)."""
    return {**result, **{w: {k: v for k, v in result[w].items() if k != "tta_pairs"}
                         for w in ("last", "best") if result.get(w)}}


def _rows(text: str) -> list[str]:
    names = [r for r in text.split(",") if r]
    unknown = [r for r in names if r not in ROWS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown rows {unknown}; expected a comma-separated subset of "
                                         f"{', '.join(ROWS)}")
    return names


def run(args: argparse.Namespace) -> dict:
    base = get_preset(args.preset)
    out = Path(args.out)
    val = PairShardDataset(args.data, "val", config=base, shuffle_buffer=1)
    reported = PairShardDataset(args.eval_data or args.data, "val", config=base, shuffle_buffer=1)
    runs = {}
    for name in args.rows:
        row = ROWS[name]
        for seed in args.seeds:
            run_dir = out / f"{name}_s{seed}"
            result_path = run_dir / "eval.json"
            if result_path.exists():
                runs[(name, seed)] = json.loads(result_path.read_text())
                continue
            config = replace(base, vo=replace(base.vo, encoder=row["encoder"], base_planes=row["base_planes"]),
                             vo_train=replace(base.vo_train, bf16=args.bf16, lr=args.lr))
            train_data = PairShardDataset(args.data, "train", config=config, seed=seed,
                                          max_pairs=args.small_pairs if row["small"] else None)
            print(f"vo_scale: {name} seed {seed} on {train_data.total_pairs} pairs", file=sys.stderr)
            start = time.perf_counter()
            summary = train(config, train_data, val, run_dir, seed=seed, max_steps=args.steps,
                            progress=not args.quiet)
            seconds = time.perf_counter() - start
            if summary.get("signal"):  # stopped (checkpointed) before its budget: nothing to evaluate yet
                print(f"vo_scale: {name} seed {seed} stopped by {summary['signal']} at step {summary.get('step')}, "
                      f"checkpointed in {run_dir}; run the same command again to resume", file=sys.stderr)
                raise SystemExit(0)
            result = {"row": name, "seed": seed, "steps": args.steps, "train_pairs": train_data.total_pairs,
                      "encoder": row["encoder"], "base_planes": row["base_planes"],
                      "stopped_early": bool(summary.get("stopped_early")), "best_epoch": summary.get("best_epoch"),
                      "val_history": [{"epoch": h.get("epoch"), "step": h.get("step"), "val_loss": h.get("val", {})
                                       .get("loss")} for h in summary.get("history", [])],
                      "train_seconds_this_call": round(seconds, 1), "eval_pairs": reported.total_pairs}
            best_steps = [h["step"] for h in summary.get("history", []) if h.get("best")]
            steps = {"last": summary.get("step"), "best": best_steps[-1] if best_steps else None}
            for which in ("last", "best"):
                path = run_dir / f"{which}.pt"
                if not path.exists():
                    continue
                if which == "best" and steps["best"] == steps["last"] and "last" in result:
                    result["best"] = result["last"]  # the same weights (the choice is the last step): measured once
                    continue
                model, _ = load_vo_checkpoint(path)
                result["parameters"] = sum(p.numel() for p in model.parameters())
                result[which] = {"step": steps[which], **_measure(model, reported)}
            write_json(result, result_path)
            runs[(name, seed)] = result

    def chosen(result: dict) -> dict:  # the early-stopping choice on --data's val pairs, else the budget's end
        return result.get("best") or result["last"]

    def difference(worse: str, better: str) -> dict:
        return paired_difference({seed: chosen(runs[(worse, seed)])["tta_pairs"] for seed in args.seeds},
                                 {seed: chosen(runs[(better, seed)])["tta_pairs"] for seed in args.seeds})

    rows = {}
    for name in args.rows:
        results = [chosen(runs[(name, s)]) for s in args.seeds]
        rows[name] = {"steps": [r["step"] for r in results],
                      **{mode: {k: statistics.mean(r[mode][k] for r in results) for k in results[0][mode]}
                         for mode in ("no_tta", "tta")},
                      "tta_interval_per_seed": [{k: mean_interval(v) for k, v in r["tta_pairs"].items()}
                                                for r in results]}  # from the pairs: the formula of this code
    agents = agent_summary(args, evaluate_agents(args, runs)) if args.agent_episodes > 0 else None
    return {
        "benchmark": "vo_scale", "preset": args.preset, "steps": args.steps, "seeds": args.seeds, "bf16": args.bf16,
        "lr": args.lr, "data": str(args.data), "eval_data": str(args.eval_data or args.data),
        "runs": [_without_pairs(r) for r in runs.values()],
        "rows_mean_over_seeds": rows,
        "differences_tta": {k: difference(*pair) for k, pair in DIFFERENCES.items()
                            if pair[0] in args.rows and pair[1] in args.rows},
        "agent": agents,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--data", default="outputs/vo_data", help="collected train/ and val/ pairs")
    parser.add_argument("--eval-data", default=None, help="val pairs the results are measured on (default: --data)")
    parser.add_argument("--out", default="outputs/vo_scale")
    parser.add_argument("--rows", type=_rows, default=list(ROWS), help=f"subset of {', '.join(ROWS)}")
    parser.add_argument("--small-pairs", type=int, default=40_000, help="train pairs of the r18_40k row")
    parser.add_argument("--steps", type=int, default=10_000, help="optimizer steps per run (the fixed budget)")
    parser.add_argument("--lr", type=float, default=1e-4, help="Adam lr, constant (the paper's)")
    parser.add_argument("--seeds", type=seed_list, default=[0, 1])
    parser.add_argument("--bf16", action="store_true", help="bfloat16 autocast training forward (every row)")
    parser.add_argument("--agent-episodes", type=int, default=200,
                        help="episodes the paper's agent (the policy + each VO, TTA) is evaluated on (0: none)")
    parser.add_argument("--agent-split", default="val")
    parser.add_argument("--agent-workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="processes of each agent evaluation (default: 2 where there are 2 cores; the same result)")
    parser.add_argument("--policy", default=str(shipped_path("policy")), help="the agent's policy checkpoint")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    print(json.dumps(run(args), indent=2))


if __name__ == "__main__":
    main()
