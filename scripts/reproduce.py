"""Rebuild what mapless ships, from nothing, in order: every stage of the recipe behind ``mapless/checkpoints``.

    python scripts/reproduce.py --out outputs/reproduce            # the whole cpu recipe (days of 2 cores)
    python scripts/reproduce.py --list                             # the stages and their commands
    python scripts/reproduce.py --preset tiny --until vo-first      # seconds: the first stages at test scale

Each stage is one ``mapless`` command (itself resumable: shards, ``last.pt``); a stage that finished writes
``OUT/stages/NAME.json`` (its command, wall time and CPU-hours: this process's children, ``RUSAGE_CHILDREN``) and is
skipped on the next run, so the recipe may be stopped (Ctrl-C, SIGTERM) and re-run over several sessions; each
stage's CPU-hours are printed as it ends, and the total at the end.

The stages follow how the shipped checkpoints were made (their ``provenance``: ``mapless info``), in one pass per
stage instead of the shipped sessions' several fine-tunes over fresh collections: the learned VO (a de-rotating
first pass on the preset's network, then the refining second pass the shipped VO adds), its error model, the policy
(behaviour cloning and DAgger from the planner, PPO with the Success then the SPL terminal reward), their exports,
and the evaluation of the README's rows on 200 test episodes.
"""

from __future__ import annotations

import argparse
import json
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path

SCALE = {
    "cpu": {"train_pairs": 100_000, "val_pairs": 10_000, "vo_epochs": 9, "refine_steps": 3_000,
            "bc": 200_000, "dagger": 450_000, "ppo": 250_000, "ppo_spl": 1_400_000, "eval_episodes": 200,
            "workers": 2},
    "tiny": {"train_pairs": 40, "val_pairs": 20, "vo_epochs": 1, "refine_steps": 2, "bc": 64, "dagger": 64,
             "ppo": 64, "ppo_spl": 64, "eval_episodes": 2, "workers": 0},
}
"""Per preset: pair counts, epochs and env-step budgets of the stages (cpu: the shipped recipe's)."""


def stages(preset: str, out: Path) -> list[tuple[str, list[str]]]:
    """(name, mapless arguments) of every stage, in order."""
    s, p = SCALE[preset], ["--preset", preset]
    data, vo1, vo2, pol = out / "vo_data", out / "vo_first", out / "vo_refine", out / "policy"
    episodes = pol / "train_episodes.json.gz"
    vo_ckpt, policy_ckpt = out / "vo.pt", out / "policy.pt"
    return [
        ("vo-collect-train", ["vo", "collect", *p, "--split", "train", "--pairs", str(s["train_pairs"]),
                              "--out", str(data), "--workers", str(s["workers"])]),
        ("vo-collect-val", ["vo", "collect", *p, "--split", "val", "--pairs", str(s["val_pairs"]), "--out", str(data),
                            "--workers", str(s["workers"])]),
        ("vo-first", ["vo", "train", *p, "--data", str(data), "--out", str(vo1), "--epochs", str(s["vo_epochs"]),
                      "--derotate"]),
        ("vo-refine", ["vo", "train", *p, "--data", str(data), "--out", str(vo2), "--init", str(vo1 / "best.pt"),
                       "--derotate", "--refine", "--lr", "5e-5", "--max-steps", str(s["refine_steps"])]),
        ("vo-error-model", ["vo", "error-model", str(vo2 / "last.pt"), "--data", str(data), "--out",
                            str(out / "vo_full.pt")]),
        ("vo-export", ["vo", "export", str(out / "vo_full.pt"), str(vo_ckpt), "--fp16"]),
        ("policy-bc", ["policy", "train", *p, "--stage", "bc", "--out", str(pol / "bc"), "--episodes-file",
                       str(episodes), "--steps", str(s["bc"]), "--generate-workers", str(max(1, s["workers"]))]),
        ("policy-dagger", ["policy", "train", *p, "--stage", "dagger", "--init", str(pol / "bc" / "last.pt"),
                           "--out", str(pol / "dagger"), "--episodes-file", str(episodes),
                           "--steps", str(s["dagger"])]),
        ("policy-ppo", ["policy", "train", *p, "--stage", "ppo", "--init", str(pol / "dagger" / "last.pt"),
                        "--out", str(pol / "ppo"), "--episodes-file", str(episodes), "--steps", str(s["ppo"]),
                        "--terminal-reward", "success"]),
        ("policy-ppo-spl", ["policy", "train", *p, "--stage", "ppo", "--init", str(pol / "ppo" / "last.pt"),
                            "--out", str(pol / "ppo_spl"), "--episodes-file", str(episodes), "--steps",
                            str(s["ppo_spl"]), "--terminal-reward", "spl", "--lr", "1e-4", "--linear-lr-decay"]),
        ("policy-export", ["policy", "export", str(pol / "ppo_spl" / "last.pt"), str(policy_ckpt), "--fp16"]),
        ("eval-gt", ["eval", *p, "--agent", "gt-policy", "--policy-checkpoint", str(policy_ckpt), "--episodes",
                     str(s["eval_episodes"]), "--json", str(out / "eval" / "gt.json")]),
        ("eval-fused", ["eval", *p, "--agent", "vo", "--policy-checkpoint", str(policy_ckpt), "--vo-checkpoint",
                        str(vo_ckpt), "--tta", "--episodes", str(s["eval_episodes"]), "--json",
                        str(out / "eval" / "fused.json")]),
    ]


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_stage(name: str, args: list[str], out: Path) -> dict | None:
    """Run one stage unless its record exists; its record, or None when the command failed or was stopped."""
    record_path = out / "stages" / f"{name}.json"
    if record_path.exists():
        return json.loads(record_path.read_text())
    cmd = [sys.executable, "-m", "mapless.cli", *args]
    print(f"reproduce: {name}: {shlex.join(cmd[1:])}", file=sys.stderr, flush=True)
    partial_path = record_path.with_suffix(".partial.json")  # the CPU of earlier, interrupted tries
    before = json.loads(partial_path.read_text()) if partial_path.exists() else {"wall_s": 0.0, "cpu_s": 0.0}
    cpu0, t0 = children_cpu_s(), time.perf_counter()
    code = subprocess.call(cmd, stdout=sys.stderr)  # stdout is the summary JSON alone
    wall = before["wall_s"] + time.perf_counter() - t0
    cpu = before["cpu_s"] + children_cpu_s() - cpu0
    if code != 0:
        record_path.parent.mkdir(parents=True, exist_ok=True)
        partial_path.write_text(json.dumps({"wall_s": wall, "cpu_s": cpu}))
        print(f"reproduce: {name} stopped (exit {code}) after {cpu / 3600:.3f} CPU-hours; re-run to go on",
              file=sys.stderr)
        return None
    partial_path.unlink(missing_ok=True)
    record = {"stage": name, "command": shlex.join(["mapless", *args]), "wall_s": wall, "cpu_hours": cpu / 3600}
    record_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = record_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(record_path)
    print(f"reproduce: {name} done: {cpu / 3600:.3f} CPU-hours ({wall / 60:.1f} min wall)", file=sys.stderr)
    return record


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="cpu", choices=sorted(SCALE))
    parser.add_argument("--out", default="outputs/reproduce")
    parser.add_argument("--until", default=None, help="stop after this stage (see --list)")
    parser.add_argument("--list", action="store_true", help="print the stages and their commands, run nothing")
    args = parser.parse_args()
    out = Path(args.out)
    plan = stages(args.preset, out)
    names = [name for name, _ in plan]
    if args.until is not None and args.until not in names:
        parser.error(f"--until {args.until!r}: the stages are {', '.join(names)}")
    if args.list:
        for name, stage_args in plan:
            print(f"{name}: mapless {shlex.join(stage_args)}")
        return 0
    records = []
    for name, stage_args in plan:
        record = run_stage(name, stage_args, out)
        if record is None:
            return 1
        records.append(record)
        if name == args.until:
            break
    total = sum(r["cpu_hours"] for r in records)
    print(json.dumps({"stages": records, "cpu_hours": total}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
