"""Which PPO recipe learns most per env step, on val: PPO vs + auxiliary losses vs + teacher vs both, from one start.

Every run starts from the same policy (default: the shipped ``mapless/checkpoints/policy_cpu.pt``) with the same
PPO settings (the shipped policy's last stage: lr 1e-4, terminal reward 2.5 x SPL) and the same training episodes,
for ``--steps`` env steps; the recipes differ only in the added terms:

* ``ppo``: nothing added;
* ``aux``: ``--aux inverse_dynamics,temporal_distance,cpc_a`` (weight 0.1 each);
* ``teacher``: ``--teacher planner``, weight 0.5 annealed linearly to 0 over the first two thirds of the steps;
* ``both``: the two together;
* ``blind``: plain PPO with the depth input zeroed (how much the encoder contributes; not in the default grid);
* ``teacher_light`` / ``teacher_oracle``: the teacher at a tenth of the weight (0.05), the planner's or the
  shortest-path follower's (not in the default grid: the follow-up once the 0.5-weight planner teacher pulled val
  SPL from 0.67 to 0.47 in 50k steps, its argmax agreeing with the planner on 45 % of the student's states);
* ``teacher_set``: the planner teacher at 0.5 with the same anneal, set-valued (``--teacher-margin 0.05``): it
  accepts every motion within 5 cm of its best primitive, so near-ties are not pushed apart (at the shipped
  policy's own states on 30 val episodes its argmax is the planner's action on 47 % of the steps and inside the
  5 cm set on 62 %; the set holds 1.47 actions on average; not in the default grid);
* ``teacher_floor``: ``teacher_set`` whose weight anneals to 0.1 and stays there instead of 0 (not in the default
  grid: the follow-up once all three 0-ending teacher recipes peaked on val at the anneal's end, 200k steps, SPL
  0.674-0.675, and fell back towards plain PPO after it).

Every ``--snapshot-steps`` env steps a run stops (checkpointed: the resume continues bit for bit), its weights are
exported and evaluated with ground-truth localization on ``--val-episodes`` ``val`` episodes (``mapless eval
--agent gt-policy``); the start policy is evaluated once the same way. Everything is resumable: re-running the
command skips finished snapshots and evaluations, so the grid may be spread over sessions (SIGTERM stops it after
the current step). ``--summary`` prints the curves as JSON (val Success / SPL with 95 % intervals per snapshot,
and each recipe's SPL paired on the same episodes against plain PPO at equal steps and against the start:
``paired_spl``) and ``--plot`` draws them.

    nohup nice -n 19 .venv/bin/python experiments/policy_recipes.py --out outputs/recipes \
        --record experiments/results/policy_recipes.json > outputs/recipes.log 2>&1 &
    .venv/bin/python experiments/policy_recipes.py --out outputs/recipes \
        --record experiments/results/policy_recipes.json --summary --plot outputs/recipes/curves.png

``--record`` keeps every val evaluation's per-episode Success and SPL in one small JSON outside ``outputs/``
(commit it): the curves and their paired intervals are recomputed from it when the run directories are gone.

The winning recipe's long run is the same loop on one recipe with its own ``--out``, a longer
``--steps``, its own rate (``--lr``, ``--linear-lr-decay``) and ``--keep-best PATH``: snapshots are exported as
float16 and the one with the best val SPL above the start's is kept at PATH (what gets shipped is what was
measured on val; ``test`` is evaluated once, for the shipped one, outside this script).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

from mapless.atomic import atomic_write_bytes, atomic_write_text
from mapless.task.metrics import mean_ci95, paired_difference, wilson_ci95

RECIPES = {
    "ppo": [],
    "aux": ["--aux", "inverse_dynamics,temporal_distance,cpc_a"],
    "teacher": ["--teacher", "planner", "--teacher-coef", "0.5"],
    "both": ["--aux", "inverse_dynamics,temporal_distance,cpc_a", "--teacher", "planner", "--teacher-coef", "0.5"],
    "blind": ["--blind"],
    "teacher_light": ["--teacher", "planner", "--teacher-coef", "0.05"],
    "teacher_oracle": ["--teacher", "oracle", "--teacher-coef", "0.05"],
    "teacher_set": ["--teacher", "planner", "--teacher-coef", "0.5", "--teacher-margin", "0.05"],
    "teacher_floor": ["--teacher", "planner", "--teacher-coef", "0.5", "--teacher-coef-end", "0.1",
                      "--teacher-margin", "0.05"],
}


def common(args: argparse.Namespace) -> list[str]:
    """The PPO options every recipe shares: the shipped policy's last stage (lr 1e-4 constant, SPL terminal reward)
    unless ``--lr`` / ``--linear-lr-decay`` say otherwise (the winner's long run)."""
    decay = ["--linear-lr-decay"] if args.linear_lr_decay else []
    return ["--stage", "ppo", "--lr", str(args.lr), *decay, "--terminal-reward", "spl", "--checkpoint-every", "10"]


STEPS_PER_UPDATE = 6 * 64
"""The cpu preset's env steps per update (6 envs x 64 steps)."""

stopping = False
current: subprocess.Popen | None = None


def _on_term(signum, frame):
    """Stop after the current step: the running command gets the signal too (training checkpoints and exits)."""
    global stopping
    stopping = True
    if current is not None and current.poll() is None:
        current.send_signal(signum)


def run(cmd: list[str]) -> int:
    global current
    print("+", " ".join(cmd), flush=True)
    proc = current = subprocess.Popen(cmd)
    while True:
        try:
            return proc.wait()
        except KeyboardInterrupt:
            proc.send_signal(signal.SIGINT)


def mapless(*args: str) -> list[str]:
    return [sys.executable, "-m", "mapless.cli", *args]


EVAL_WORKERS = min(2, os.cpu_count() or 1)
"""Processes of each val evaluation (``mapless eval --workers``; the same result as one, in about half the time on
2 cores, while no training runs beside it)."""


def evaluate(checkpoint: Path, episodes: int) -> Path | None:
    out = checkpoint.with_suffix(".val.json")
    if out.exists():
        return out
    code = run(mapless("eval", "--agent", "gt-policy", "--policy-checkpoint", str(checkpoint), "--split", "val",
                       "--episodes", str(episodes), "--workers", str(EVAL_WORKERS), "--json", str(out),
                       "--figures", str(out.parent / "figures")))
    return out if code == 0 else None


def blind_copy(checkpoint: Path, out: Path) -> Path:
    """``checkpoint``'s weights with ``policy.blind`` set (written once, atomically): the start policy evaluated
    blind, before any blind training."""
    if not out.exists():
        from mapless.checkpoint import save_weights_only
        from mapless.policy.model import read_policy_checkpoint

        state = dict(read_policy_checkpoint(checkpoint))
        state["config"] = {**state["config"], "policy": {**state["config"]["policy"], "blind": True}}
        save_weights_only(out, state)
    return out


def snapshot_marks(args: argparse.Namespace) -> list[int]:
    """The updates at which a run is snapshotted and evaluated: every ``--snapshot-steps``, and the budget's end."""
    total_updates = math.ceil(args.steps / STEPS_PER_UPDATE)
    every = max(1, args.snapshot_steps // STEPS_PER_UPDATE)
    return [m for m in range(every, total_updates, every) if total_updates - m >= every // 2] + [total_updates]


def train_grid(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    episodes_file = Path(args.episodes_file)
    evaluate_start = out / "start.pt"
    if not evaluate_start.exists():
        run(mapless("policy", "export", args.init, str(evaluate_start)))
    evaluate(evaluate_start, args.val_episodes)
    marks = snapshot_marks(args)
    keep_record(args, out, marks)
    for seed in args.seeds:
        for recipe in args.recipes:
            if recipe == "blind" and not stopping:  # the blind curve's step 0: the start with its depth zeroed
                evaluate(blind_copy(evaluate_start, out / "start-blind.pt"), args.val_episodes)
                keep_record(args, out, marks)
            run_dir = out / f"{recipe}-s{seed}"
            for mark in marks:
                if stopping:
                    return 0
                snap = run_dir / f"snap-u{mark:05d}.pt"
                if not snap.exists():
                    extra = list(RECIPES[recipe])
                    if "--teacher" in extra:  # kickstarting: the teacher's weight anneals to 0 by 2/3 of the run
                        extra += ["--teacher-anneal-steps", str(args.steps * 2 // 3)]
                    code = run(mapless("policy", "train", *common(args), *extra, "--out", str(run_dir),
                                       "--init", args.init, "--episodes-file", str(episodes_file),
                                       "--generate-workers", str(EVAL_WORKERS), "--steps",
                                       str(args.steps), "--seed", str(seed), "--max-updates", str(mark)))
                    if code != 0 or stopping:
                        return code
                    fp16 = ["--fp16"] if args.keep_best else []  # what is kept is what was measured
                    if run(mapless("policy", "export", str(run_dir / "last.pt"), str(snap), *fp16)) != 0:
                        return 1
                if stopping:
                    return 0
                evaluate(snap, args.val_episodes)
                keep_record(args, out, marks)
                if args.keep_best:
                    keep_best(out, set(marks), Path(args.keep_best))
    return 0


def keep_record(args: argparse.Namespace, out: Path, marks: list[int]) -> None:
    if args.record:
        write_record(Path(args.record), out, set(marks))


def keep_best(out: Path, marks: set[int], path: Path) -> dict | None:
    """Copy the snapshot with the highest val SPL under ``out`` (ties: the earliest) to ``path``, atomically, with
    ``<path>.json`` naming it and its val point, when it beats the start's val SPL and is not there already;
    returns that record (None while no snapshot beats the start). The selection is on val only."""
    start = out / "start.val.json"
    best_spl = _point(start)["spl"] if start.exists() else -1.0
    best = None
    for name, by_update in snapshots(out, marks).items():
        for update, val in sorted(by_update.items()):
            point = _point(val)
            if point["spl"] > best_spl:
                best_spl, best = point["spl"], {"snapshot": str(val.with_suffix("").with_suffix(".pt")),
                                                "run": name, "env_steps": update * STEPS_PER_UPDATE,
                                                "val": point}
    if best is None:
        return None
    record = path.parent / (path.name + ".json")
    if record.exists() and json.loads(record.read_text()) == json.loads(json.dumps(best)):
        return best
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, Path(best["snapshot"]).read_bytes())
    atomic_write_text(record, json.dumps(best, indent=1) + "\n")
    print(f"policy_recipes: kept {best['snapshot']} (val SPL {best_spl:.3f}) as {path}", flush=True)
    return best


def _point(path: Path) -> dict:
    return _point_of(_episodes(path))


def _episodes(path: Path) -> dict[str, list]:
    """``{episode id: [success, SPL]}`` of one ``mapless eval --json`` file."""
    return {str(e["episode_id"]): [int(bool(e["success"])), float(e["spl"])]
            for e in json.loads(path.read_text())["episodes"]}


def _point_of(episodes: dict[str, list]) -> dict:
    spl = mean_ci95([v[1] for v in episodes.values()], upper=1.0)
    success = sum(v[0] for v in episodes.values())
    return {"episodes": spl["n"], "success": success / spl["n"], "success_ci": wilson_ci95(success, spl["n"]),
            "spl": spl["mean"], "spl_ci": (spl["ci95_low"], spl["ci95_high"])}


def snapshots(out: Path, marks: set[int]) -> dict[str, dict[int, Path]]:
    """``{run name: {update: its val json}}`` of every ``<recipe>-s<seed>`` run under ``out``, only the updates in
    ``marks`` (snapshots of another --steps / --snapshot-steps schedule are left out), runs without any left out."""
    found: dict[str, dict[int, Path]] = {}
    for run_dir in sorted(p for p in out.iterdir() if p.is_dir() and "-s" in p.name):
        for val in sorted(run_dir.glob("snap-u*.val.json")):
            update = int(val.name[len("snap-u"):].split(".")[0])
            if update in marks:
                found.setdefault(run_dir.name, {})[update] = val
    return found


def paired_spl(runs: dict[int, dict[str, float]], baseline: dict[int, dict[str, float]]) -> dict:
    """SPL of ``runs`` minus ``baseline`` on the same episodes (``{seed: {episode id: SPL}}`` each; a baseline with
    one entry under seed -1, the start, serves every seed): per seed and averaged over the seeds (each episode's
    difference averaged first), each with its 95 % Student-t interval over the episodes; ``holds_every_seed``: the
    mean has the same sign, not 0, on every seed. The interval covers which episodes were drawn, not the training
    seed."""
    def base(seed: int) -> dict[str, float]:
        return baseline[seed] if seed in baseline else baseline[-1]

    seeds = sorted(runs)
    ids = sorted(set.intersection(*(set(runs[s]) & set(base(s)) for s in seeds)))
    if not ids:
        raise ValueError("paired_spl: no episode in common")
    got = paired_difference({s: [runs[s][i] for i in ids] for s in seeds},
                            {s: [base(s)[i] for i in ids] for s in seeds})
    return {"episodes": len(ids), "seeds": seeds, "per_seed": got["per_seed"],
            "mean_over_seeds": got["mean_over_seeds"], "holds_every_seed": got["sign_every_seed"] != 0}


def collect(out: Path, marks: set[int]) -> dict:
    """Every val evaluation under ``out``, per episode (the record ``--record`` keeps):
    ``{"start": {episode id: [success, SPL]} or None, "start_blind": ..., "runs": {run name: {update: {...}}}}``."""
    def maybe(path: Path) -> dict | None:
        return _episodes(path) if path.exists() else None

    if not out.is_dir():
        return empty_record()
    return {"start": maybe(out / "start.val.json"), "start_blind": maybe(out / "start-blind.val.json"),
            "runs": {name: {u: _episodes(val) for u, val in sorted(by_update.items())}
                     for name, by_update in snapshots(out, marks).items()}}


def empty_record() -> dict:
    return {"start": None, "start_blind": None, "runs": {}}


def read_record(path: Path) -> dict:
    """A record written by ``write_record`` (update keys back to ints); one error naming the file when it is not."""
    try:
        raw = json.loads(path.read_text())
        runs = {name: {int(u): eps for u, eps in by_update.items()} for name, by_update in raw["runs"].items()}
        return {"start": raw["start"], "start_blind": raw["start_blind"], "runs": runs}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise SystemExit(f"policy_recipes: {path}: not a recipe record ({type(err).__name__}: {err})") from None


def merge(record: dict, live: dict) -> dict:
    """``record`` with everything ``live`` holds on top (an evaluation under ``--out`` replaces the recorded one of
    the same run and update; runs and updates only the record holds are kept: they outlive a lost ``outputs/``)."""
    runs = {name: dict(by_update) for name, by_update in record["runs"].items()}
    for name, by_update in live["runs"].items():
        runs.setdefault(name, {}).update(by_update)
    return {"start": live["start"] or record["start"], "start_blind": live["start_blind"] or record["start_blind"],
            "runs": {name: dict(sorted(runs[name].items())) for name in sorted(runs)}}


def write_record(path: Path, out: Path, marks: set[int]) -> dict:
    """Merge what is under ``out`` into the record at ``path`` (created if absent) and write it back atomically: the
    per-episode val results, small enough to commit, from which ``--summary`` and ``--plot`` are recomputed."""
    record = merge(read_record(path) if path.exists() else empty_record(), collect(out, marks))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(record, separators=(",", ":")) + "\n")
    return record


def comparisons(record: dict) -> dict:
    """Every recipe against plain PPO at each snapshot both reached (on the seeds both have) and against the start
    policy: ``{"<recipe> - ppo": {env steps: paired_spl}, "<recipe> - start": ...}``."""
    def spl_of(episodes: dict[str, list]) -> dict[str, float]:
        return {k: v[1] for k, v in episodes.items()}

    spl: dict[str, dict[int, dict[int, dict[str, float]]]] = {}  # recipe -> update -> seed -> {episode: SPL}
    for name, by_update in record["runs"].items():
        recipe, seed = name.rsplit("-s", 1)
        for update, episodes in by_update.items():
            spl.setdefault(recipe, {}).setdefault(update, {})[int(seed)] = spl_of(episodes)
    start = {-1: spl_of(record["start"])} if record["start"] else None
    result: dict = {}
    for recipe, by_update in sorted(spl.items()):
        for update, mine in sorted(by_update.items()):
            steps = update * STEPS_PER_UPDATE
            if start:
                result.setdefault(f"{recipe} - start", {})[steps] = paired_spl(mine, start)
            ppo = spl.get("ppo", {}).get(update, {})
            common = sorted(set(mine) & set(ppo))
            if recipe != "ppo" and common:
                result.setdefault(f"{recipe} - ppo", {})[steps] = paired_spl(
                    {s: mine[s] for s in common}, {s: ppo[s] for s in common})
    return result


def summary(record: dict) -> dict:
    def point(episodes: dict | None) -> dict | None:
        return _point_of(episodes) if episodes else None

    return {"start": point(record["start"]), "start_blind": point(record["start_blind"]),
            "runs": {name: [{"update": u, "env_steps": u * STEPS_PER_UPDATE, **_point_of(eps)}
                            for u, eps in sorted(by_update.items())]
                     for name, by_update in record["runs"].items()},
            "paired_spl": comparisons(record)}


def plot(result: dict, path: str) -> None:
    """Two or three panels: the sighted recipes' val SPL per seed; each recipe's SPL paired against plain PPO at equal
    steps (mean over the seeds, 95 % band), with PPO's own against the start; the blind row, evaluated blind (when a
    blind run is there)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    colours = {"ppo": "tab:gray", "aux": "tab:blue", "teacher": "tab:orange", "both": "tab:green", "blind": "black",
               "teacher_light": "tab:red", "teacher_oracle": "tab:purple", "teacher_set": "tab:brown",
               "teacher_floor": "tab:pink"}
    start, start_blind = result["start"], result.get("start_blind")
    if any(name.rsplit("-s", 1)[0] == "blind" for name in result["runs"]):
        fig, (curves, paired, blind) = plt.subplots(1, 3, figsize=(16, 4.6), gridspec_kw={"width_ratios": [4, 4, 3]})
    else:  # no blind run yet: no blind panel
        (fig, (curves, paired)), blind = plt.subplots(1, 2, figsize=(12, 4.6)), None
    for name, points in result["runs"].items():
        recipe, seed = name.rsplit("-s", 1)
        first = start_blind if recipe == "blind" else start
        head = [first] if first else []
        xs = [0] * len(head) + [p["env_steps"] for p in points]
        style = {"color": colours.get(recipe, "black"), "linestyle": "-" if seed == "0" else "--", "marker": "o",
                 "markersize": 3, "label": f"{recipe} (seed {seed})"}
        if recipe == "blind":
            for key, marker in (("spl", "o"), ("success", "s")):
                blind.plot(xs, [p[key] for p in head + points], **{**style, "marker": marker,
                                                                    "label": f"{key} (seed {seed})"})
        else:
            curves.plot(xs, [p["spl"] for p in head + points], **style)
    if start:
        curves.errorbar([0], [start["spl"]], yerr=[[start["spl"] - start["spl_ci"][0]],
                                                    [start["spl_ci"][1] - start["spl"]]],
                        color="black", capsize=4, zorder=5, label="start (95 % interval)")
        if blind is not None:
            blind.axhline(start["spl"], color="tab:gray", linewidth=0.8, linestyle=":", label="start SPL, sighted")
    paired.axhline(0.0, color="black", linewidth=0.8)
    for key, by_steps in sorted(result["paired_spl"].items()):
        recipe, against = key.split(" - ")
        if recipe == "blind" or (against == "start") != (recipe == "ppo"):
            continue  # each recipe against PPO; PPO against the start
        steps = sorted(by_steps, key=int)
        mean = [by_steps[k]["mean_over_seeds"] for k in steps]
        xs = [0] + [int(k) for k in steps]
        colour = colours.get(recipe, "black")
        seeds = by_steps[steps[-1]]["seeds"]
        paired.plot(xs, [0.0] + [m["mean"] for m in mean], color=colour, marker="o", markersize=3,
                    linestyle=":" if recipe == "ppo" else "-",
                    label=f"{key} ({len(seeds)} seed{'s' if len(seeds) > 1 else ''})")
        paired.fill_between(xs, [0.0] + [m["ci95_low"] for m in mean], [0.0] + [m["ci95_high"] for m in mean],
                            color=colour, alpha=0.12, linewidth=0)
    panels = [(curves, "sighted recipes", "val SPL"), (paired, "paired on the same episodes", "val SPL difference")]
    if blind is not None:
        blind.set_xlim(curves.get_xlim())
        panels.append((blind, "blind (depth zeroed), evaluated blind", "val SPL / Success"))
    n = start["episodes"] if start else "?"
    for ax, title, ylabel in panels:
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("PPO env steps from the shipped policy")
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"PPO recipes on {n} val episodes, ground-truth localization")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="outputs/recipes")
    parser.add_argument("--init", default="mapless/checkpoints/policy_cpu.pt")
    parser.add_argument("--episodes-file", default="outputs/policy/train_episodes.json.gz")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--snapshot-steps", type=int, default=50_000)
    parser.add_argument("--val-episodes", type=int, default=200)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--recipes", nargs="+", default=["ppo", "aux", "teacher", "both"], choices=list(RECIPES))
    parser.add_argument("--lr", type=float, default=1e-4, help="PPO learning rate (default: the grid's 1e-4)")
    parser.add_argument("--linear-lr-decay", action="store_true", help="decay the rate linearly to 0 over --steps")
    parser.add_argument("--keep-best", default=None, metavar="PATH",
                        help="export snapshots as float16 and keep the one with the best val SPL (above the start's) "
                             "at PATH, with PATH.json naming it (the winner's long run)")
    parser.add_argument("--record", default=None, metavar="PATH",
                        help="a small JSON of every val evaluation, per episode, kept outside --out (e.g. "
                             "experiments/results/policy_recipes.json, committed): training merges each new "
                             "evaluation into it; --summary and --plot read it together with --out, so they survive "
                             "a lost outputs/")
    parser.add_argument("--summary", action="store_true", help="print the curves as JSON instead of training")
    parser.add_argument("--plot", default=None, help="with --summary: write the curves PNG here")
    args = parser.parse_args()
    if args.summary:
        out, marks = Path(args.out), set(snapshot_marks(args))
        record = write_record(Path(args.record), out, marks) if args.record else collect(out, marks)
        result = summary(record)
        print(json.dumps(result, indent=1))
        if args.plot:
            plot(result, args.plot)
        return 0
    signal.signal(signal.SIGTERM, _on_term)
    return train_grid(args)


if __name__ == "__main__":
    raise SystemExit(main())
