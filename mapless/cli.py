"""The ``mapless`` command line: each subcommand parses its arguments, builds the config, calls one library
function and prints. Subcommands are declared once, in ``COMMANDS``; flags that set a config field name it
(``config_arg``), so no command copies arguments into a config by hand.

Errors in inputs (files, scenes, episodes, presets, arguments) print one line ``mapless: error: ...`` and exit with
status 2. Results go to stdout or the named files; progress bars and logs go to stderr.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import os
import signal
import sys
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from mapless import __version__
from mapless.config import PRESETS, Config, EpisodeGenConfig, get_preset
from mapless.checkpoints import shipped_path
from mapless.errors import MaplessError
from mapless.names import (
    AGENT_KINDS,
    AUX_TASKS,
    COMPRESSIONS,
    FAMILIES,
    ODOMETRIES,
    SPLITS,
    STAGES,
    TEACHERS,
    TERMINAL_REWARDS,
    check_aux_tasks,
)


DESCRIPTION = ("Realistic PointGoal navigation without a map (Partsey et al., CVPR 2022) on one CPU: an embedded "
               "PointNav-v2 simulator, visual odometry, a DD-PPO policy and their evaluation.")
EPILOG = ("Start with 'mapless demo' (the shipped VO agent on test houses). Every command takes --help; "
          "'--preset tiny|cpu|paper' picks the scale (default cpu).")


# ------------------------------------------------------------------------------------------------ arguments
def _int_at_least(low: int, high: int | None = None, why: str = "") -> Callable[[str], int]:
    """An integer >= ``low`` (and <= ``high``, ``why`` saying where that bound comes from)."""
    def parse(text: str) -> int:
        if len(text.strip().lstrip("+-")) > 30:  # far beyond any bound; int() of 5000 digits is a ValueError
            raise argparse.ArgumentTypeError(f"expected an integer of at most 30 digits, got {len(text)} characters")
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be <= {high}{why}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


positive_int = _int_at_least(1)
non_negative_int = _int_at_least(0)

MAX_PAIRS = 10**8
"""The most frame pairs ``vo collect --pairs`` asks for: ~10 TB of shards at the cpu preset, over 60 times the
paper preset's 1.5M pairs; a larger count is a typo, refused before the manifest is built."""

MAX_DRIFT_EPISODES = 100_000
"""The most planner episodes ``vo eval --drift-episodes`` runs (days of simulation), refused before any VO
evaluation; the split must hold them as well (``generate_split_episodes``)."""

MAX_DEMO_HOUSES = min(p.houses.seed_range("test")[1] - p.houses.seed_range("test")[0] for p in PRESETS.values())
"""Houses of the test split (``HouseConfig.split_seeds``), the most ``demo --houses`` can run."""

MAX_THREADS = os.cpu_count() or 1
"""The most torch threads ``--threads`` sets: this machine's CPU count (``os.cpu_count()``); more only slows
inference, and torch crashes on absurd counts (a million threads)."""

thread_count = _int_at_least(1, MAX_THREADS, " (this machine's CPU count)")
demo_houses = _int_at_least(1, MAX_DEMO_HOUSES, " (the test split's houses)")


def finite_float(text: str) -> float:
    """A finite number (``float`` accepts 'nan' and 'inf', which no option means)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def learning_rate(text: str) -> float:
    """An Adam learning rate in (0, 1]: a larger one moves every weight by about its size at the first step."""
    value = positive_float(text)
    if value > 1.0:
        raise argparse.ArgumentTypeError(f"must be at most 1 (an Adam learning rate; training diverges above it), "
                                         f"got {text}")
    return value


def unit_float(text: str) -> float:
    value = finite_float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def family_list(text: str) -> tuple[str, ...]:
    families = tuple(f.strip() for f in text.split(",") if f.strip())
    bad = [f for f in families if f not in FAMILIES]
    if not families or bad:
        raise argparse.ArgumentTypeError(f"unknown house family {', '.join(bad) or text!r}; expected a comma-separated "
                                         f"list of {', '.join(FAMILIES)}")
    return families


def aux_task_list(text: str) -> tuple[str, ...]:
    tasks = tuple(t.strip() for t in text.split(",") if t.strip())
    try:
        return check_aux_tasks(tasks) if tasks else ()
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{err} (comma-separated)") from None


def non_negative_float(text: str) -> float:
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is negative")
    return value


Arg = tuple[tuple[str, ...], dict[str, Any]]


def arg(*flags: str, **kwargs: Any) -> Arg:
    """One ``add_argument`` call, as data."""
    return flags, kwargs


def config_arg(flag: str, field: str, help: str, **kwargs: Any) -> Arg:
    """A flag that overrides config field ``field`` ('vo_train.lr') of the preset (or of a checkpoint's config);
    unset, the config keeps its value."""
    if kwargs.get("action") not in ("store_const", "store_true", argparse.BooleanOptionalAction):
        kwargs.setdefault("metavar", field.split(".")[-1].upper())
    return arg(flag, dest=f"config:{field}", default=None, help=help, **kwargs)


def apply_overrides(config: Config, args: argparse.Namespace) -> Config:
    """``config`` with every ``config_arg`` the user gave; an invalid value is one MaplessError naming the field."""
    sections: dict[str, dict[str, Any]] = {}
    for dest, value in vars(args).items():
        if dest.startswith("config:") and value is not None:
            section, name = dest[len("config:"):].split(".")
            sections.setdefault(section, {})[name] = value
    try:
        return replace(config, **{s: replace(getattr(config, s), **fields) for s, fields in sections.items()})
    except ValueError as err:
        raise MaplessError(f"{args.command}: {err}") from err


PRESET = arg("--preset", default="cpu", choices=tuple(PRESETS), help="scale: tiny | cpu | paper (default: cpu)")
SPLIT = arg("--split", default="test", choices=SPLITS, help="procedural split (default: test)")
FAMILY = arg("--family", default="apartment", choices=FAMILIES, help="procedural house family (default: apartment)")
PER_HOUSE = EpisodeGenConfig.episodes_per_scene
EPISODES = [
    SPLIT, FAMILY,
    arg("--episodes", type=positive_int, default=None,
        help=f"how many episodes: the split's first N in seed order, {PER_HOUSE} per house, so ceil(N/{PER_HOUSE}) "
             f"houses (--episodes 20: the first 2 houses, not one episode in each of 20; default: 200, the first "
             f"{math.ceil(200 / PER_HOUSE)} houses); with --episodes-file, its first N (default: all)"),
    arg("--episodes-file", default=None, help="Habitat PointNav .json.gz instead of a procedural split"),
    arg("--scenes-dir", default=None, help="root that mesh scene ids in the episodes file are relative to"),
    arg("--allow-outside-scenes-dir", action="store_true",
        help="read mesh scene ids that are absolute or climb out of --scenes-dir with '..' (refused by default)"),
    arg("--episode-seed", type=non_negative_int, default=0, help="seed of episode generation (default: 0)"),
]
MAX_EPISODE_STEPS = config_arg("--max-episode-steps", "task.max_episode_steps",
                               "end an episode after this many steps (default: the task's 500, PointNav's; fewer "
                               "for a quick look, which changes Success and SPL)", type=positive_int)
MESH = [arg("--floor-y", type=finite_float, default=None, help="floor height for meshes (default: the largest floor)"),
        arg("--z-up", action="store_true", help="the mesh is z-up (rotate it to Habitat's y-up)")]
SCENE_CACHE = [
    arg("--scene-cache", default=None, metavar="DIR",
        help="folder of prepared scenes (navigation grid + geodesic graph, content-keyed, safe to share; default: "
             "$MAPLESS_SCENE_CACHE, else ~/.cache/mapless/scenes)"),
    arg("--no-scene-cache", action="store_true", help="prepare every scene anew, writing nothing to the cache"),
]
ODOMETRY = arg("--odometry", default=None, choices=ODOMETRIES,
               help="--agent vo: how it localizes: 'learned' (the paper's VO), 'geometric' (calibrated depth ICP, no "
                    "training), 'fused' (ICP started from and regularised by the VO; beyond the paper). Default: fused "
                    "with --vo-checkpoint, geometric without")
CALIBRATION = arg("--depth-calibration", default=None, metavar="sensor|fit|none|PATH",
                  help="depth-distortion table the ICP undoes: 'sensor' (the one the camera renders with, default), "
                       "'fit' (the package's), 'none' (raw depth) or an (80, 80, 5) .npy table")
REDWOOD_TABLE = config_arg("--redwood-table", "sensor_noise.redwood_table_path",
                           "render depth with this Redwood distortion table (e.g. habitat's official "
                           "redwood-depth-dist-model.npy) instead of the package's fit", metavar="PATH")
EXPORT = [arg("checkpoint", help="a training checkpoint (last.pt / best.pt)"), arg("out", help="output .pt"),
          arg("--fp16", action="store_true", help="store the weights as float16 (half the bytes)")]
VO_EXPORT = [arg("checkpoint", nargs="+", help="a training checkpoint (last.pt / best.pt), or several of one network "
                 "to average their weights (e.g. a run's epoch-end copies)"), *EXPORT[1:]]


@dataclass(frozen=True)
class Command:
    """A subcommand: its words ('vo', 'train'), one-line help, arguments and the function it runs."""

    words: tuple[str, ...]
    help: str
    args: list[Arg]
    run: Callable[[argparse.Namespace], int]


# ------------------------------------------------------------------------------------------------ helpers
def _config(args: argparse.Namespace) -> Config:
    return apply_overrides(get_preset(args.preset), args)


def _episodes(args: argparse.Namespace, config: Config) -> tuple[list, str, str | None]:
    """(episodes, source description, procedural family or None) of an ``EPISODES`` argument group."""
    from mapless.task.episodes import generate_split_episodes, load_episodes

    if args.episodes_file:
        episodes = load_episodes(args.episodes_file, limit=args.episodes,
                                 allow_outside_scenes_dir=args.allow_outside_scenes_dir, progress=True)
        if args.episodes is not None and len(episodes) < args.episodes:
            warnings.warn(f"{args.episodes_file}: holds {len(episodes)} episodes, fewer than --episodes "
                          f"{args.episodes}; running all {len(episodes)}", stacklevel=2)
        return episodes, str(args.episodes_file), None
    count = args.episodes if args.episodes is not None else 200
    episodes = generate_split_episodes(args.split, count, config, family=args.family, seed=args.episode_seed)
    return episodes, f"procedural {args.family} {args.split}", args.family


def _check_output(path: str | Path | None, inputs: dict[str, Any] | None = None) -> None:
    """Fail before any work when an output file cannot be written (a folder in its place, a file where its folder
    should be, a read-only folder) or is one of the command's ``inputs`` ({what: path or list of paths})."""
    from mapless.atomic import check_distinct, check_writable

    if path is not None and str(path) != "-":
        check_writable(path)
        flat = {}
        for what, given in (inputs or {}).items():
            for k, one in enumerate(given if isinstance(given, list | tuple) else [given]):
                flat[f"{what} {k + 1}" if isinstance(given, list | tuple) and len(given) > 1 else what] = one
        check_distinct(path, flat)


def _figures_next_to(json_path: str | None, figures: str | None) -> str | None:
    """``--figures``, else a folder beside a JSON written to a regular file (none beside stdout, a device or a
    FIFO: ``--json /dev/null`` makes no ``/dev/null_figures``)."""
    if figures:
        return figures
    if not json_path or json_path == "-":
        return None
    path = Path(json_path)
    if path.exists() and not path.is_file():
        return None
    return str(path.with_suffix("")) + "_figures"


def _print_json(value: Any) -> None:
    from mapless.plain import json_safe

    print(json.dumps(json_safe(value)))


def _print_run_summary(summary: dict) -> None:
    """A training run's summary JSON, printed by rank 0 only under torchrun: every rank returns the same summary,
    and two ranks printing into one pipe can interleave their lines."""
    from mapless.distributed import rank_and_world

    if rank_and_world()[0] == 0:
        _print_json(summary)


def _signal_exit(command: str, summary: dict) -> int:
    """0, or 128 + the signal number (the shell's convention) when a stop signal ended the run, after saying where
    its checkpoint is and how to resume."""
    if not summary.get("signal"):
        return 0
    print(f"mapless {command}: stopped by {summary['signal']}, checkpointed in {summary.get('last_checkpoint')}; "
          "run the same command again to resume", file=sys.stderr)
    return 128 + signal.Signals[summary["signal"]].value


def _set_threads(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


# ------------------------------------------------------------------------------------------------ commands
def cmd_eval(args: argparse.Namespace) -> int:
    from mapless.agent import AgentSpec
    from mapless.eval.runner import evaluate_agent

    config = _config(args)
    _check_output(args.json, {"episodes file": args.episodes_file, "policy checkpoint": args.policy_checkpoint,
                              "VO checkpoint": args.vo_checkpoint})
    _set_threads(args.threads)
    spec = AgentSpec(args.agent, config, policy_checkpoint=args.policy_checkpoint, vo_checkpoint=args.vo_checkpoint,
                     tta=args.tta, odometry=args.odometry, depth_calibration=args.depth_calibration,
                     deterministic=not args.sample, seed=args.seed)
    episodes, source, family = _episodes(args, config)
    figures_dir = _figures_next_to(args.json, args.figures)
    result = evaluate_agent(spec, episodes, source=source, family=family, scenes_dir=args.scenes_dir,
                            seed=args.seed, figures_dir=figures_dir, workers=args.workers)
    # After the run: an input error found while the envs start stays the only line (see the module docstring).
    print(f"mapless eval: ran {_taken(episodes, source, args, config.episodes.episodes_per_scene)}", file=sys.stderr)
    if args.json and args.json != "-":
        _write_keeping(result.to_dict(), args.json)
        print(result.summary(), file=sys.stderr)
    else:
        _print_json(result.to_dict())
    failures = result.write_figures()  # after the result: a figure that fails cannot lose it
    for failure in failures:
        print(f"mapless: error: {failure}", file=sys.stderr)
    json_to = f"wrote the result JSON {args.json}" if args.json and args.json != "-" else \
        "printed the result JSON on stdout"
    if figures_dir is None:
        figures = "figures skipped (none beside stdout or a device: pass --figures DIR)"
    else:
        figures = f"{len(result.figures) - len(failures)} figures in {figures_dir}"
        figures += f" ({len(failures)} failed, see above)" if failures else ""
    print(f"mapless eval: {json_to}; {figures}", file=sys.stderr)
    if failures:
        return 2
    return 0


def _taken(episodes: list, source: str, args: argparse.Namespace, per_house: int) -> str:
    """Which episodes ``eval`` runs, in words: the first N of the split (``generate_split_episodes``: ``per_house``
    in each house in seed order) or of the file."""
    houses = list(dict.fromkeys(e.scene_id for e in episodes))
    n, h = len(episodes), len(houses)
    if args.episodes_file:
        return (f"{n} episodes of {source} ({'its first ' + str(n) if args.episodes else 'all'}; {h} "
                f"scene{'s' if h > 1 else ''})")
    last = sum(e.scene_id == houses[-1] for e in episodes)
    where = houses[0] if h == 1 else f"{houses[0]} ... {houses[-1]}"
    short = "" if last == per_house else f", {last} of its {per_house}" if h == 1 else f", the last with {last}"
    return (f"{n} episodes of {source}: the first {n} in seed order, {per_house} per house, so {h} "
            f"house{'s' if h > 1 else ''} ({where}){short}")


def _write_keeping(value: dict[str, Any], path: str) -> None:
    """Write a finished result to ``path``; if that fails (a full disk, the folder gone), keep it in the temporary
    folder and say where, so hours of evaluation are not lost."""
    import os
    import tempfile

    from mapless.plain import write_json

    try:
        write_json(value, path)
    except OSError as err:
        fallback = Path(tempfile.gettempdir()) / f"mapless-result-{os.getpid()}.json"
        try:
            write_json(value, fallback)
        except OSError:
            raise MaplessError(f"{path}: cannot write the result ({err.strerror or err}), nor a copy in "
                               f"{fallback.parent}") from err
        raise MaplessError(f"{path}: cannot write the result ({err.strerror or err}); it is kept in "
                           f"{fallback}") from err


def cmd_demo(args: argparse.Namespace) -> int:
    from mapless.agent import AgentSpec
    from mapless.eval.demo import run_demo

    config = _config(args)
    _set_threads(1)
    from mapless.checkpoints import demo_checkpoints

    vo_path, policy_path, why = demo_checkpoints(config.name, args.vo_checkpoint, args.policy_checkpoint)
    if vo_path is not None:
        spec = AgentSpec("vo", config, policy_checkpoint=policy_path, vo_checkpoint=vo_path, tta=True,
                         odometry=args.odometry)
        print(f"mapless demo: the policy {policy_path} localized by {spec.odometry} odometry (VO {vo_path} with "
              f"test-time ensembling{', fused with calibrated depth ICP' if spec.odometry == 'fused' else ''}; no "
              f"map, no GPS+Compass), preset {config.name}", file=sys.stderr)
    else:
        spec = AgentSpec("planner", config)
        print(f"mapless demo: {why}; running the heuristic planner (ground-truth localization) instead, preset "
              f"{config.name}", file=sys.stderr)
    run_demo(spec, args.houses, Path(args.out))
    return 0


def cmd_policy_train(args: argparse.Namespace) -> int:
    from mapless.policy.train import check_policy_run, train_policy
    from mapless.task.episodes import generate_split_episodes, load_episodes, save_episodes

    config = _config(args)
    if args.steps is not None:  # the budget of the stage being trained
        config = replace(config, policy_train=replace(config.policy_train, **{f"{args.stage}_steps": args.steps}))
    check_policy_run(config, args.stage, args.out, resume=not args.restart, init=args.init)
    path = Path(args.episodes_file) if args.episodes_file else None
    if path is not None and path.exists():
        episodes = load_episodes(path, allow_outside_scenes_dir=args.allow_outside_scenes_dir, progress=True)
        _check_envs_fed(config, len(episodes), str(path))
    else:
        _check_envs_fed(config, config.policy_train.train_episodes, "policy train")
        print(f"mapless policy train: generating {config.policy_train.train_episodes} train episodes (once: "
              f"{'saved to ' + str(path) + ' for the next run' if path else 'pass --episodes-file to keep them'})",
              file=sys.stderr)
        episodes = generate_split_episodes("train", config.policy_train.train_episodes, config, progress=True,
                                           workers=args.generate_workers)
        if path is not None:
            save_episodes(episodes, path)
    summary = train_policy(config, args.stage, episodes, args.out, init=args.init, resume=not args.restart,
                           max_updates=args.max_updates, scenes_dir=args.scenes_dir)
    _print_run_summary(summary)
    return _signal_exit("policy train", summary)


def _check_envs_fed(config: Config, episodes: int, source: str) -> None:
    """MaplessError naming ``source`` before any env starts if ``episodes`` cannot give every environment of every
    rank (``--num-envs`` x torchrun's world size) an episode of its own (``shard_episodes``)."""
    from mapless.distributed import rank_and_world

    world = rank_and_world()[1]
    envs = config.policy_train.num_envs * world
    if episodes < envs:
        ranks = f" x {world} ranks" if world > 1 else ""
        raise MaplessError(f"{source}: {episodes} training episodes cannot feed {envs} environments (--num-envs "
                           f"{config.policy_train.num_envs}{ranks}); give more episodes or fewer environments")


def cmd_vo_train(args: argparse.Namespace) -> int:
    from mapless.vo.datasets import OnlinePairDataset, PairShardDataset
    from mapless.vo.train import train

    config = _config(args)
    seed = config.vo_train.seed
    if args.online and args.train_pairs is not None:
        raise MaplessError("vo train: --train-pairs selects shards of --data; it does not apply to --online")
    if args.online:
        train_data = OnlinePairDataset(config, "train", seed, num_pairs=args.online_pairs)
    else:
        train_data = PairShardDataset(args.data, "train", config=config, seed=seed, max_pairs=args.train_pairs)
    val_data = PairShardDataset(args.data, "val", config=config, seed=seed, shuffle_buffer=1)
    summary = train(config, train_data, val_data, args.out, epochs=args.epochs, resume=not args.restart,
                    max_steps=args.max_steps, init=args.init)
    _print_run_summary(summary)
    return _signal_exit("vo train", summary)


def _odometry_sections(odometry: str | None) -> tuple[str, ...]:
    """The odometry sections ``vo eval --odometry`` adds: fused brings geometric beside it."""
    return {None: (), "learned": (), "geometric": ("geometric",), "fused": ("geometric", "fused")}[odometry]


def cmd_vo_eval(args: argparse.Namespace) -> int:
    from mapless.eval.vo_eval import evaluate_vo_checkpoint

    _check_output(args.json, {"checkpoint": args.checkpoint})
    if args.checkpoint is None and args.odometry != "geometric":
        raise MaplessError("vo eval needs --checkpoint (a VO checkpoint) unless --odometry geometric")
    result = evaluate_vo_checkpoint(args.checkpoint, args.data, args.split, tta=args.tta,
                                    odometry=_odometry_sections(args.odometry),
                                    depth_calibration=args.depth_calibration,
                                    config=get_preset(args.preset), families=args.families,
                                    redwood_table=args.redwood_table,
                                    drift_episodes=args.drift_episodes, drift_max_steps=args.drift_max_steps,
                                    seed=args.seed, figures_dir=_figures_next_to(args.json, args.figures),
                                    progress=True)
    if args.json and args.json != "-":
        _write_keeping(result, args.json)
    _print_json(result)
    return 0


def cmd_vo_error_model(args: argparse.Namespace) -> int:
    from mapless.eval.vo_eval import measure_error_model
    from mapless.vo.error_model import describe

    _check_output(args.out, {"checkpoint": args.checkpoint})
    model = measure_error_model(args.checkpoint, args.data, args.out, split=args.split, max_pairs=args.pairs,
                                progress=True)
    print(f"mapless vo error-model: {args.checkpoint} + its error model on {model['measured_on']['pairs']} "
          f"{args.split} pairs -> {args.out}", file=sys.stderr)
    _print_json({"out": str(args.out), "error_model": model, "sd_cm_cm_crad": describe(model)})
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from mapless.info import checkpoint_info

    from mapless.plain import json_safe

    infos = [checkpoint_info(path) for path in args.checkpoints]
    print(json.dumps(json_safe(infos[0] if len(infos) == 1 else infos), indent=1))
    return 0


def cmd_vo_collect(args: argparse.Namespace) -> int:
    from mapless.vo.shards import collect

    manifest = collect(args.out, args.split, args.pairs, _config(args), seed=args.seed, workers=args.workers)
    _print_json({"out": str(Path(args.out) / args.split), "split": args.split, "totals": manifest.get("totals", {})})
    return 0


def cmd_vo_export(args: argparse.Namespace) -> int:
    from mapless.vo.train import export_vo_weights

    _check_output(args.out, {"checkpoint": args.checkpoint})
    out = export_vo_weights(args.checkpoint, args.out, fp16=args.fp16)
    _print_json({"out": str(out), "bytes": out.stat().st_size})
    return 0


def cmd_policy_export(args: argparse.Namespace) -> int:
    from mapless.policy.train import export_weights

    _check_output(args.out, {"checkpoint": args.checkpoint})
    out = export_weights(args.checkpoint, args.out, fp16=args.fp16)
    _print_json({"out": str(out), "bytes": out.stat().st_size})
    return 0


def cmd_scenes_show(args: argparse.Namespace) -> int:
    from mapless.eval.figures import plot_topdown
    from mapless.scenes.catalog import load_scene

    _check_output(args.out)
    scene = load_scene(args.scene, _config(args), floor_y=args.floor_y, z_up=args.z_up)
    plot_topdown(scene.navgrid, args.out, title=args.scene, house=scene.house)
    grid = scene.navgrid
    _print_json({"scene": args.scene, "png": args.out, "triangles": int(len(scene.mesh.faces)),
                 "navigable_m2": float(grid.navigable.sum() * grid.cell_m**2), "islands": int(grid.islands.max()),
                 "floor_y": grid.floor_y})
    return 0


def cmd_scenes_bench(args: argparse.Namespace) -> int:
    from mapless.bench.scenes import bench_mesh

    config = _config(args)
    rows = []
    for mesh in args.meshes:
        print(f"mapless scenes bench: {mesh} ...", file=sys.stderr)
        row = bench_mesh(mesh, config, floor_y=args.floor_y, z_up=args.z_up, reference_episodes=args.reference)
        sec = row["seconds"]
        print(f"  {row['triangles']:,} triangles ({row['band_triangles']:,} in the band) -> outline of "
              f"{row['outline_vertices']:,} vertices, graph {row['graph_nodes']:,} nodes / {row['graph_edges']:,} "
              f"edges; load {sec['load']:.1f} s, navgrid {sec['navgrid']:.1f} s, graph {sec['graph']:.1f} s, "
              f"total {sec['total']:.1f} s (cached reload {sec['cached_reload']:.1f} s); peak RSS "
              f"{row['peak_rss_mb']:.0f} MB", file=sys.stderr)
        if "reference" in row:
            ref = row["reference"]
            print(f"  geodesics of {ref['episodes']} episodes against the naive reference: max |error| "
                  f"{100 * ref['max_abs_error_m']:.2f} cm ({100 * ref['max_rel_error']:.2f} %), median "
                  f"{100 * ref['median_error_m']:+.2f} cm; {ref['within_max_2cm_1pct']} within max(2 cm, 1 %)",
                  file=sys.stderr)
        rows.append(row)
    if args.json:
        _print_json({"scenes": rows, "preset": args.preset, "navgrid": asdict(config.navgrid)})
    return 0


def cmd_scenes_generate(args: argparse.Namespace) -> int:
    from mapless.scenes.catalog import load_scene, split_scene_ids
    from mapless.scenes.mesh_io import save_mesh_glb

    config = _config(args)
    written = []
    try:
        scene_ids = split_scene_ids(args.split, args.count, config, args.family)
    except ValueError as err:
        raise MaplessError(f"scenes generate: {err}") from err
    for sid in scene_ids:
        path = Path(args.out) / (sid.replace("/", "_") + ".glb")
        save_mesh_glb(load_scene(sid, config).mesh, path)
        written.append(str(path))
        print(f"wrote {path}", file=sys.stderr)
    _print_json({"scenes": written})
    return 0


def cmd_episodes_generate(args: argparse.Namespace) -> int:
    import numpy as np

    from mapless.scenes.catalog import load_scene, outside_scenes_dir
    from mapless.task.episodes import generate_scene_episodes, generate_split_episodes, save_episodes

    config = _config(args)
    _check_output(args.out, {"scene": args.scene})
    if args.scene:
        scene = load_scene(args.scene, config, scenes_dir=args.scenes_dir, floor_y=args.floor_y, z_up=args.z_up)
        why = outside_scenes_dir(args.scene)
        if why is not None:
            print(f"mapless episodes generate: the scene id {args.scene!r} {why}; reading these episodes needs "
                  "--allow-outside-scenes-dir (or give --scenes-dir and --scene relative to it)", file=sys.stderr)
        episodes = generate_scene_episodes(scene, args.count, config.episodes, config.navgrid.island_radius_min_m,
                                           np.random.default_rng(args.episode_seed))
    else:
        episodes = generate_split_episodes(args.split, args.count, config, family=args.family,
                                           seed=args.episode_seed)
    save_episodes(episodes, args.out)
    geo = [e.geodesic_distance for e in episodes]
    _print_json({"episodes": len(episodes), "file": args.out, "geodesic_mean_m": float(np.mean(geo)),
                 "geodesic_min_m": float(np.min(geo)), "geodesic_max_m": float(np.max(geo))})
    return 0


def _flat_numbers(value: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted key, number) for every scalar number in nested dicts, skipping configs and lists of runs."""
    if isinstance(value, dict):
        return [item for k, v in value.items() if k != "config" for item in _flat_numbers(v, f"{prefix}{k}.")]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [(prefix[:-1], value)]
    return []


def _bench_output(result: dict[str, Any], args: argparse.Namespace) -> int:
    """``--json``: the whole result as one JSON object on stdout; else its numbers, one ``key: value`` per line."""
    if args.json:
        _print_json(result)
        return 0
    for key, value in _flat_numbers(result):
        print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    print("(--json prints one JSON object with every run, the machine and the config)")
    return 0


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from mapless.bench.sim import bench_sim

    result = bench_sim(preset_names=tuple(args.presets.split(",")), steps=args.steps, repeats=args.repeats,
                       n_envs=args.processes, envs_per_worker=args.envs_per_worker)
    return _bench_output(result, args)


def cmd_bench_vo(args: argparse.Namespace) -> int:
    from mapless.bench.vo import bench_vo

    result = bench_vo(preset=args.preset, data_dir=args.data, steps=args.steps, repeats=args.repeats,
                      num_workers=args.workers)
    return _bench_output(result, args)


def cmd_bench_ppo(args: argparse.Namespace) -> int:
    from mapless.bench.ppo import bench_ppo

    result = bench_ppo(preset=args.preset, updates=args.updates, repeats=args.repeats, teacher=args.teacher,
                       aux_tasks=args.aux)
    return _bench_output(result, args)


def cmd_policy_curves(args: argparse.Namespace) -> int:
    from mapless.eval.curves import plot_learning_curves

    _check_output(args.out, {"training log": args.logs})
    summary = plot_learning_curves(args.logs, args.out, start_steps=args.start_steps, until=args.until)
    print(f"mapless policy curves: {len(args.logs)} training logs -> {args.out}", file=sys.stderr)
    _print_json(summary)
    return 0


def cmd_bench_odometry(args: argparse.Namespace) -> int:
    from mapless.bench.odometry import bench_odometry

    checkpoint = args.checkpoint or shipped_path("vo")
    if checkpoint is None:
        raise MaplessError("bench odometry needs --checkpoint (this install ships no VO checkpoint)")
    result = bench_odometry(checkpoint, args.data, split=args.split, pairs=args.pairs, warmup=args.warmup,
                            threads=args.threads)
    return _bench_output(result, args)


def cmd_report(args: argparse.Namespace) -> int:
    from mapless.eval.report import write_report

    summary = write_report(args.results, args.out)
    skipped = f" ({len(summary['skipped'])} left out: see report.md's notes)" if summary["skipped"] else ""
    print(f"mapless report: {len(args.results)} result files{skipped} -> {args.out}/report.md, table1/table2/beyond "
          ".md + .png", file=sys.stderr)
    for s in summary["skipped"]:
        print(f"mapless report: left out {s['file']}: {', '.join(s['reasons'])}", file=sys.stderr)
    if args.json:
        _print_json(summary)
    return 0


TRAIN_COMMON = [PRESET, arg("--restart", action="store_true", help="ignore an existing checkpoint in --out")]

COMMANDS = [
    Command(("demo",), "the VO agent (shipped checkpoints) on test houses: result JSON, maps and a GIF", [
        PRESET, arg("--odometry", default="fused", choices=ODOMETRIES,
                    help="how the agent localizes (default: fused; learned = the paper's agent)"),
        arg("--houses", "--episodes", dest="houses", type=demo_houses, default=8,
            help=f"test houses to run, one episode each (default: 8, at most {MAX_DEMO_HOUSES})"),
        arg("--out", default="outputs/demo", help="output folder (default: outputs/demo)"),
        arg("--vo-checkpoint", default=None, help="VO checkpoint (default: the shipped one)"),
        arg("--policy-checkpoint", default=None, help="policy checkpoint (default: the shipped one)"),
        MAX_EPISODE_STEPS, *SCENE_CACHE,
    ], cmd_demo),
    Command(("eval",), "evaluate an agent on an episode set", [
        PRESET, *EPISODES,
        arg("--agent", required=True, choices=AGENT_KINDS,
            help="oracle: shortest-path follower; planner: the paper's heuristic planner (both GT); gt-policy: a "
                 "trained policy with ground-truth egomotion; vo: the policy with VO egomotion"),
        arg("--policy-checkpoint", "--checkpoint", dest="policy_checkpoint", default=None,
            help="policy checkpoint (--agent gt-policy / vo)"),
        arg("--vo-checkpoint", default=None, help="VO checkpoint (--agent vo)"),
        arg("--tta", action="store_true", help="VO test-time ensembling (Flip + Swap)"),
        ODOMETRY, CALIBRATION, REDWOOD_TABLE,
        arg("--threads", type=thread_count, default=1,
            help="torch threads (default: 1, batch-1 inference; at most the CPU count)"),
        arg("--workers", type=thread_count, default=1,
            help="processes the episodes are spread over, each with its own env and agent and --threads threads "
                 "(default: 1; at most the CPU count); the same result, episode for episode"),
        arg("--sample", action="store_true", help="sample the policy's actions instead of the argmax (each "
            "episode's draws seeded by --seed + its index)"),
        config_arg("--unstick-after", "decode.unstick_after", "after this many MOVE_FORWARDs the agent's odometry "
                   "says were blocked, turn instead of an argmax forward until a forward moves (default: the "
                   "preset's; 0: off)", type=non_negative_int),
        arg("--json", default="-", help="result JSON path (default: '-', stdout)"),
        arg("--figures", default=None, help="folder for top-down maps (default: next to --json)"),
        arg("--seed", type=non_negative_int, default=0, help="episode i runs with seed + i (default: 0)"),
        MAX_EPISODE_STEPS, *SCENE_CACHE,
    ], cmd_eval),
    Command(("policy", "train"), "bc / dagger / ppo stage of the policy (resumable, torchrun-able)", [
        *TRAIN_COMMON,
        arg("--stage", required=True, choices=STAGES),
        arg("--out", required=True, help="folder of this stage's last.pt, log.jsonl, tb/"),
        arg("--init", default=None, help="start from this policy checkpoint's weights (a previous stage)"),
        arg("--steps", type=positive_int, default=None, help="env steps of the stage (default: the preset's)"),
        arg("--episodes-file", default=None,
            help="training episodes .json.gz (read if it exists, else generated and written there)"),
        arg("--scenes-dir", default=None, help="root of mesh scene ids in the episodes file"),
        arg("--allow-outside-scenes-dir", action="store_true",
            help="read mesh scene ids that are absolute or climb out of --scenes-dir with '..' (refused by default)"),
        arg("--max-updates", type=positive_int, default=None, help="stop (checkpointed) after this many updates"),
        arg("--generate-workers", type=positive_int, default=1,
            help="processes that prepare the houses when the training episodes are generated (the same episodes "
                 "whatever the number; the cpu preset's 10,000 episodes prepare 1000 houses)"),
        *SCENE_CACHE,
        config_arg("--checkpoint-every", "policy_train.checkpoint_every", "updates between checkpoints",
                   type=positive_int),
        config_arg("--beta-start", "policy_train.dagger_beta_start", "dagger: expert probability at the start",
                   type=unit_float),
        config_arg("--beta-end", "policy_train.dagger_beta_end", "dagger: expert probability at the end",
                   type=unit_float),
        config_arg("--terminal-reward", "task.terminal_reward_measure",
                   "terminal reward 2.5 x Success (default) or 2.5 x SPL (the paper's last stage)",
                   choices=TERMINAL_REWARDS),
        config_arg("--linear-lr-decay", "policy_train.linear_lr_decay",
                   "ppo: decay the lr linearly to 0 over the stage (habitat's use_linear_lr_decay); also switches "
                   "it on when resuming a run", action="store_const", const=True),
        config_arg("--lr", "policy_train.lr", "PPO Adam learning rate in (0, 1] (default: habitat's 2.5e-4)",
                   type=learning_rate),
        config_arg("--num-envs", "policy_train.num_envs",
                   "environments per rank (default: the preset's; more envs is a larger PPO batch)",
                   type=positive_int),
        config_arg("--envs-per-worker", "policy_train.envs_per_worker",
                   "environments hosted by each vector-env worker process (default: the preset's)", type=positive_int),
        config_arg("--entropy-coef", "policy_train.entropy_coef",
                   "PPO entropy bonus weight (default: habitat's 0.01; lower brings the sampled training behaviour "
                   "closer to the argmax the agent acts with)", type=unit_float),
        config_arg("--seed", "policy_train.seed", "training seed (default: the preset's)", type=non_negative_int),
        config_arg("--goal-noise-fraction", "policy_train.goal_noise_fraction",
                   "share of episodes whose goal is tracked with a noisy egomotion (robustness to odometry error; "
                   "default 0: true egomotion, the paper's policy)", type=unit_float),
        config_arg("--teacher", "policy_train.teacher",
                   "ppo: a privileged teacher acting on the true state at the policy's own states, whose action the "
                   "loss pulls the policy towards (cross-entropy): oracle (shortest-path follower), planner "
                   "(heuristic planner) or none (default)", choices=TEACHERS),
        config_arg("--teacher-coef", "policy_train.teacher_coef", "teacher term's weight at the start (default 1)",
                   type=non_negative_float),
        config_arg("--teacher-coef-end", "policy_train.teacher_coef_end",
                   "teacher term's weight after the anneal (default 0)", type=non_negative_float),
        config_arg("--teacher-anneal-steps", "policy_train.teacher_anneal_steps",
                   "env steps over which the weight moves linearly from --teacher-coef to --teacher-coef-end "
                   "(default 0: constant)", type=non_negative_int),
        config_arg("--teacher-margin", "policy_train.teacher_margin_m",
                   "set-valued teacher: it also accepts every motion whose best 'turns, then forward' primitive ends "
                   "within this many metres of the best one, and the loss is -log of the policy's probability of "
                   "that set (default 0: its one action)", type=non_negative_float),
        config_arg("--aux", "policy_train.aux_tasks",
                   f"auxiliary losses on the belief, comma-separated: {', '.join(AUX_TASKS)} (default: none)",
                   type=aux_task_list),
        config_arg("--aux-coef", "policy_train.aux_coef", "weight of each auxiliary loss (default 0.1)",
                   type=non_negative_float),
        config_arg("--blind", "policy.blind", "zero the visual input, in training and in every evaluation of the "
                   "checkpoint (the blind baseline)",
                   action="store_const", const=True),
    ], cmd_policy_train),
    Command(("policy", "curves"), "learning curves (Success, SPL, collisions vs env steps) from training logs", [
        arg("logs", nargs="+", help="log.jsonl files of 'mapless policy train', stages in order"),
        arg("--out", default="outputs/policy/learning_curves.png", help="output PNG"),
        arg("--start-steps", type=non_negative_int, default=0,
            help="env steps the first log's --init policy had already trained (x axis offset)"),
        arg("--until", type=positive_int, default=None,
            help="end the last log at this many of its env steps (where a shipped checkpoint was taken)"),
    ], cmd_policy_curves),
    Command(("policy", "export"), "write a weights-only copy of a policy checkpoint (to ship)", EXPORT,
            cmd_policy_export),
    Command(("scenes", "show"), "write a top-down PNG of a scene's navigation grid", [
        PRESET, arg("scene", help="procedural/<family>/<seed> or a mesh path (.glb .gltf .obj .ply)"),
        arg("--out", default="scene.png", help="output PNG (default: scene.png)"), *MESH, *SCENE_CACHE,
    ], cmd_scenes_show),
    Command(("scenes", "bench"), "time each mesh's preparation cold (load, navigation grid, geodesic graph)", [
        PRESET, arg("meshes", nargs="+", help="mesh files (.glb .gltf .obj .ply)"), *MESH,
        arg("--reference", type=non_negative_int, default=0, metavar="N",
            help="also generate N episodes in each mesh and check their geodesics against a naive visibility "
                 "graph over the unsimplified outline (default: 0)"),
        arg("--json", action="store_true", help="print one JSON object ({'scenes': [...]}) on stdout"),
    ], cmd_scenes_bench),
    Command(("scenes", "generate"), "export procedural houses of a split as .glb meshes", [
        PRESET, SPLIT, FAMILY, arg("--count", type=positive_int, default=1, help="houses (default: 1)"),
        arg("--out", default="outputs/scenes", help="output folder (default: outputs/scenes)"),
    ], cmd_scenes_generate),
    Command(("episodes", "generate"), "write Habitat-format episodes for a split or a mesh scene", [
        PRESET, SPLIT, FAMILY, *MESH,
        arg("--scene", default=None, help="a mesh file (or scene id) instead of a procedural split; written as "
            "the episodes' scene_id, so give it relative to --scenes-dir as Habitat's are"),
        arg("--scenes-dir", default=None, help="root that --scene is relative to"),
        arg("--count", type=positive_int, default=100, help="episodes (default: 100)"),
        arg("--episode-seed", type=non_negative_int, default=0, help="seed of episode generation (default: 0)"),
        arg("--out", required=True, help="output .json.gz"), *SCENE_CACHE,
    ], cmd_episodes_generate),
    Command(("vo", "collect"), "frame pairs along oracle trajectories, as tar shards + manifest (resumable)", [
        PRESET, arg("--split", default="train", choices=SPLITS, help="split (default: train)"),
        arg("--pairs", type=_int_at_least(1, MAX_PAIRS), required=True,
            help=f"number of pairs to have in the end (at most {MAX_PAIRS:.0e})"),
        arg("--out", default="outputs/vo_data", help="dataset root (default: outputs/vo_data)"),
        arg("--workers", type=non_negative_int, default=1, help="worker processes (0: in this process)"),
        config_arg("--families", "vo_data.families", "house families, comma-separated (default: apartment)",
                   type=family_list),
        REDWOOD_TABLE,
        config_arg("--compression", "vo_data.compression", "gzip shard members losslessly: depth (default, 108 KB "
                   "a cpu pair), all (RGB too, 101 KB), none (148 KB)", choices=COMPRESSIONS),
        arg("--seed", type=non_negative_int, default=0, help="collection seed (default: 0)"), *SCENE_CACHE,
    ], cmd_vo_collect),
    Command(("vo", "train"), "train the VO model on collected pairs (resumes from OUT/last.pt)", [
        *TRAIN_COMMON,
        arg("--data", default="outputs/vo_data", help="folder with train/ and val/ pair shards"),
        arg("--out", default="outputs/vo_train", help="run folder (default: outputs/vo_train)"),
        arg("--epochs", type=positive_int, default=None, help="epochs (default: the preset's)"),
        arg("--max-steps", type=positive_int, default=None, help="stop (checkpointed) after this many steps"),
        arg("--online", action="store_true", help="render fresh training pairs instead of reading shards"),
        arg("--online-pairs", type=positive_int, default=100_000, help="online pairs per epoch"),
        arg("--train-pairs", type=positive_int, default=None,
            help="train on the first this many pairs of the train shards (whole shards, also of a collection "
                 "still unfinished; default: all)"),
        arg("--init", default=None, help="start from this VO checkpoint's weights (fine-tuning)"),
        config_arg("--families", "vo_data.families", "house families of the data, comma-separated",
                   type=family_list),
        config_arg("--bf16", "vo_train.bf16", "bfloat16 autocast forward (faster only on CPUs with AMX or AVX512-BF16; "
                   "emulated and ~14x slower on AVX2-only ones)",
                   action="store_const", const=True),
        config_arg("--lr", "vo_train.lr", "Adam learning rate (default: the paper's 1e-4); resuming with a lower "
                   "one continues at it (a step decay by hand)", type=learning_rate),
        config_arg("--workers", "vo_train.num_workers", "DataLoader worker processes (default: the preset's; 0 = "
                   "in this process)", type=non_negative_int),
        config_arg("--derotate", "vo.derotate", "de-rotate frame t+1 of turn pairs by the commanded yaw before the "
                   "encoder (beyond the paper; on in the cpu preset, as in the shipped VO; may differ from --init's)",
                   action=argparse.BooleanOptionalAction),
        config_arg("--refine", "vo.refine", "add a refining pass: re-project frame t by a frozen first pass's "
                   "estimate (--init's network) and estimate the motion left (beyond the paper)",
                   action="store_const", const=True),
        config_arg("--rotation-weight", "vo_train.rotation_weight", "weight of the dyaw term in the MSE (default: "
                   "1, the paper's plain MSE)", type=positive_float),
        config_arg("--seed", "vo_train.seed", "training seed (default: 0)", type=non_negative_int),
    ], cmd_vo_train),
    Command(("vo", "export"), "write a weights-only copy of a VO checkpoint, or the average of several (to ship)",
            VO_EXPORT, cmd_vo_export),
    Command(("vo", "eval"), "per-action translation / rotation error of a VO checkpoint (and the odometries)", [
        arg("--checkpoint", default=None, help="VO checkpoint (required unless --odometry geometric)"),
        arg("--odometry", default=None, choices=ODOMETRIES,
            help="also evaluate 'geometric' (ICP), or 'fused' (geometric and fused sections) on the same pairs"),
        CALIBRATION,
        arg("--redwood-table", default=None, metavar="PATH",
            help="the Redwood table the pairs were rendered with, if not the package's fit (see vo collect)"),
        arg("--preset", default="cpu", choices=tuple(PRESETS), help="preset without --checkpoint (default: cpu)"),
        arg("--data", default="outputs/vo_data", help="dataset root (default: outputs/vo_data)"),
        arg("--split", default="val", choices=SPLITS, help="split (default: val)"),
        arg("--families", default=None, type=family_list,
            help="house families of the data (default: the checkpoint's; others = transfer)"),
        arg("--tta", action="store_true", help="also with the paper's test-time ensembling"),
        arg("--json", default=None, help="also write the result JSON here"),
        arg("--drift-episodes", type=_int_at_least(0, MAX_DRIFT_EPISODES), default=0,
            help=f"also measure pose drift along this many planner episodes of --split (0 = off; at most "
                 f"{MAX_DRIFT_EPISODES})"),
        arg("--drift-max-steps", type=positive_int, default=None, help="cap on env steps per drift episode"),
        arg("--seed", type=non_negative_int, default=0, help="seed of drift episodes (generation and env resets)"),
        arg("--figures", default=None, help="folder for drift plots (default: next to --json)"),
    ], cmd_vo_eval),
    Command(("info",), "what a VO or policy checkpoint is: network, training, provenance, error model (JSON)", [
        arg("checkpoints", nargs="+", help="checkpoint files"),
    ], cmd_info),
    Command(("vo", "error-model"), "measure a VO checkpoint's error model on collected pairs; write a copy with it", [
        arg("checkpoint", help="VO checkpoint"),
        arg("--data", default="outputs/vo_data", help="dataset root (default: outputs/vo_data)"),
        arg("--split", default="val", choices=SPLITS, help="split (default: val; not the VO's training pairs)"),
        arg("--pairs", type=positive_int, default=None, help="the first this many pairs, whole shards (default: all)"),
        arg("--out", required=True, help="the copy of the checkpoint holding the error model"),
    ], cmd_vo_error_model),
    Command(("bench", "sim"), "raw render FPS, env steps/s, 2-process vector env steps/s", [
        arg("--json", action="store_true", help="print every run as one JSON object (default: the medians)"),
        arg("--presets", default="cpu,paper", help="comma-separated presets (default: cpu,paper)"),
        arg("--steps", type=positive_int, default=1000), arg("--repeats", type=positive_int, default=3),
        arg("--processes", type=positive_int, default=2, help="vector env worker processes"),
        arg("--envs-per-worker", type=positive_int, default=2),
    ], cmd_bench_sim),
    Command(("bench", "vo"), "VO training samples/s: static shards and online pipelines vs in-memory tensors", [
        PRESET, arg("--json", action="store_true", help="print every run as one JSON object (default: the medians)"),
        arg("--data", default=None, help="folder with a collected train/ split (default: collect a temporary one)"),
        arg("--steps", type=positive_int, default=20, help="training steps per timed run"),
        arg("--repeats", type=positive_int, default=3),
        arg("--workers", type=non_negative_int, default=2, help="DataLoader workers of the online mode and of the "
            "second static mode (the first reads as vo train does, with the preset's workers)"),
    ], cmd_bench_vo),
    Command(("bench", "ppo"), "PPO training env-steps/s vs the bare vector env's", [
        PRESET, arg("--json", action="store_true", help="print every run as one JSON object (default: the medians)"),
        arg("--updates", type=_int_at_least(2), default=6, help="timed PPO updates (the first is excluded)"),
        arg("--repeats", type=positive_int, default=3, help="timed vector-env runs"),
        arg("--teacher", default="none", choices=TEACHERS,
            help="also time PPO with this teacher (and with --aux, both together)"),
        arg("--aux", type=aux_task_list, default=(),
            help="also time PPO with these auxiliary losses (comma-separated)"),
    ], cmd_bench_ppo),
    Command(("bench", "odometry"), "milliseconds per step of the learned, geometric and fused odometries", [
        arg("--json", action="store_true", help="print every figure as one JSON object (default: key: value lines)"),
        arg("--checkpoint", default=None, help="VO checkpoint (default: the shipped one)"),
        arg("--data", default=None, help="dataset root with collected pairs (default: collect a temporary one)"),
        arg("--split", default="val", choices=SPLITS, help="split (default: val)"),
        arg("--pairs", type=positive_int, default=300, help="pairs timed (default: 300)"),
        arg("--warmup", type=non_negative_int, default=10, help="untimed pairs first (default: 10)"),
        arg("--threads", type=thread_count, default=1,
            help="torch threads (default: 1, one core; at most the CPU count)"),
    ], cmd_bench_odometry),
    Command(("report",), "paper-style Table 1 / Table 2 (markdown + PNG) from 'mapless eval' JSONs", [
        arg("results", nargs="+", help="result JSONs written by 'mapless eval --json'"),
        arg("--out", default="outputs/report", help="folder for table1/table2 .md + .png and report.md"),
        arg("--json", action="store_true", help="also print the numbers of every row as one JSON object"),
    ], cmd_report),
]


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line, like every other input error; an unrecognized option is reported by its
    subcommand with the closest of that subcommand's options ('did you mean --max-updates?')."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.commands: dict[str, tuple[argparse.ArgumentParser, list[str]]] = {}
        """Each subcommand's parser and option strings by its name ('vo train'), filled by ``build_parser``."""

    def parse_args(self, args: Any = None, namespace: Any = None) -> argparse.Namespace:
        """argparse's, but unrecognized arguments are the subcommand's error, naming its closest options."""
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            parser, options = self.commands.get(getattr(parsed, "command", ""), (self, []))
            unknown = [extra.split("=", 1)[0] for extra in extras if extra.startswith("-")]
            hints = [(name, " or ".join(close)) for name in unknown
                     if (close := difflib.get_close_matches(name, options))]
            said = [close if len(unknown) == 1 else f"{close} (for {name})" for name, close in hints]
            hint = f"; did you mean {', '.join(said)}?" if said else ""
            parser.error(f"unrecognized arguments: {' '.join(extras)}{hint}")
        return parsed

    def error(self, message: str) -> None:
        command = self.prog.removeprefix("mapless").strip()
        where = f" (see 'mapless {command} --help')" if command else ""
        print(f"mapless: error: {command + ': ' if command else ''}{message}{where}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every ``COMMANDS`` entry; ``args.run`` is the command's function."""
    parser = _Parser(prog="mapless", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"mapless {__version__}")
    groups: dict[tuple[str, ...], Any] = {(): parser.add_subparsers(dest="command", required=True, metavar="COMMAND")}
    group_help = {"policy": "navigation policy (GT localization)", "scenes": "procedural houses and mesh scenes",
                  "episodes": "PointNav episodes", "vo": "visual odometry: pair data, training, evaluation",
                  "bench": "throughput benchmarks"}
    for command in COMMANDS:
        for depth in range(1, len(command.words)):
            prefix = command.words[:depth]
            if prefix not in groups:
                p = groups[prefix[:-1]].add_parser(prefix[-1], help=group_help[prefix[-1]])
                groups[prefix] = p.add_subparsers(dest=f"{'_'.join(prefix)}_command", required=True,
                                                  metavar="COMMAND")
        p = groups[command.words[:-1]].add_parser(command.words[-1], help=command.help, description=command.help)
        for flags, kwargs in command.args:
            p.add_argument(*flags, **kwargs)
        p.set_defaults(run=command.run, command=" ".join(command.words))
        parser.commands[" ".join(command.words)] = (p, [f for flags, _ in command.args for f in flags
                                                        if f.startswith("-")])
    return parser


def _one_line_warnings(show: Callable[..., None]) -> Callable[..., None]:
    """``warnings.showwarning`` printing mapless's own warnings (which name their file and episode) as one line
    ``mapless: warning: ...``; other packages' warnings go to ``show`` as before."""
    package = str(Path(__file__).resolve().parent)

    def showwarning(message, category, filename, lineno, file=None, line=None) -> None:
        if str(Path(filename).resolve()).startswith(package):
            print(f"mapless: warning: {message}", file=sys.stderr)
        else:
            show(message, category, filename, lineno, file, line)

    return showwarning


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    with warnings.catch_warnings():
        warnings.showwarning = _one_line_warnings(warnings.showwarning)
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    if getattr(args, "no_scene_cache", False):  # through the environment: env worker processes inherit it
        os.environ["MAPLESS_SCENE_CACHE"] = "off"
    elif getattr(args, "scene_cache", None):
        os.environ["MAPLESS_SCENE_CACHE"] = str(Path(args.scene_cache).expanduser().resolve())
    try:
        return args.run(args)
    except MaplessError as err:
        print(f"mapless: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # an output that cannot be written: read-only folder, full disk, a folder in the way
        print(f"mapless: error: {err.filename or 'output'}: {_why(err)}", file=sys.stderr)
        return 2


def _why(err: OSError) -> str:
    """What a failed write means for the user."""
    import errno

    return {errno.EEXIST: "a file is in the way of a folder", errno.ENOTDIR: "a file is in the way of a folder",
            errno.EISDIR: "is a folder, expected a file", errno.ENOSPC: "no space left on the device",
            errno.EACCES: "not writable (permission denied)", errno.EROFS: "not writable (read-only file system)",
            }.get(err.errno, err.strerror or str(err))


if __name__ == "__main__":
    sys.exit(main())
