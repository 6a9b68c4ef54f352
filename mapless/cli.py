"""``mapless`` command line: parse arguments, build the config, call one library function, print.

Errors in inputs (files, scenes, episodes, presets) print one line ``mapless: error: ...`` and exit with status 2.
Results go to stdout or the named files; progress bars and logs go to stderr.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mapless.config import Config, get_preset
from mapless.errors import MaplessError


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or a positive integer, got {value}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _config(args: argparse.Namespace) -> Config:
    return get_preset(args.preset)


def _episodes(args: argparse.Namespace, config: Config) -> tuple[list, str]:
    from mapless.task.episodes import generate_split_episodes, load_episodes

    if getattr(args, "episodes_file", None):
        episodes = load_episodes(args.episodes_file)
        if args.episodes is not None:
            episodes = episodes[: args.episodes]
        return episodes, str(args.episodes_file)
    count = args.episodes if args.episodes is not None else 200
    return generate_split_episodes(args.split, count, config, family=args.family, seed=args.episode_seed), (
        f"procedural {args.family} {args.split}"
    )


def _summary(result: dict[str, Any]) -> str:
    agg = result["aggregate"]
    parts = [f"{result['agent']} on {result['num_episodes']} episodes:"]
    for key in ("success", "spl", "soft_spl", "distance_to_goal"):
        a = agg[key]
        parts.append(f"{key} {a['mean']:.3f} [{a['ci95_low']:.3f}, {a['ci95_high']:.3f}]")
    return "  ".join(parts)


def _set_threads(threads: int) -> None:
    """Torch intra-op threads of an evaluation (batch 1: one thread is fastest on a busy CPU)."""
    import torch

    torch.set_num_threads(threads)


def _describe_policy(path: str) -> dict[str, Any]:
    """What a result JSON records of its policy checkpoint (for reports)."""
    from mapless.policy.train import read_policy_checkpoint

    state = read_policy_checkpoint(path)
    return {"checkpoint": path, "stage": state["stage"], "env_steps": state["env_steps"],
            "encoder": state["config"]["policy"]["encoder"], "seed": state["config"]["policy_train"]["seed"]}


def _describe_vo(path: str, tta: bool) -> dict[str, Any]:
    """What a result JSON records of its VO checkpoint: the Table 1 / Table 2 row attributes."""
    from mapless.vo.train import read_checkpoint

    state = read_checkpoint(path)
    vo, vo_train, vo_data = (state["config"].get(k, {}) for k in ("vo", "vo_train", "vo_data"))
    return {"checkpoint": path, "encoder": vo.get("encoder"), "modalities": vo.get("modalities"),
            "embedding": vo.get("embedding"), "fc_layers": vo.get("fc_layers"), "flip_p": vo_train.get("flip_p"),
            "swap_p": vo_train.get("swap_p"), "tta": tta, "train_pairs": state.get("train_pairs"),
            "families": list(vo_data.get("families", [])), "init": state.get("init"),
            "init_families": state.get("init_families"), "seed": vo_train.get("seed"), "step": state.get("step")}


def _same_camera(path: str, trained: Config, config: Config) -> None:
    """A checkpoint must have been trained on the camera it is evaluated with (same preset resolution)."""
    if trained.camera != config.camera:
        raise MaplessError(f"{path}: trained for preset {trained.name!r} ({trained.camera.width}x"
                           f"{trained.camera.height}), evaluating {config.name!r} ({config.camera.width}x"
                           f"{config.camera.height}); pass --preset {trained.name}")


def cmd_eval(args: argparse.Namespace) -> int:
    from mapless.eval.runner import evaluate, write_json
    from mapless.task.env import PointNavEnv
    from mapless.task.oracles import HeuristicPlanner, ShortestPathFollower

    config = _config(args)
    episodes, source = _episodes(args, config)
    oracle = args.agent in ("oracle", "planner")
    _set_threads(args.threads)
    policy = vo = None
    if args.agent in ("gt-policy", "vo"):
        from mapless.policy.train import load_policy_checkpoint

        if not args.policy_checkpoint:
            raise MaplessError(f"--agent {args.agent} needs --policy-checkpoint (a policy checkpoint)")
        policy, policy_config = load_policy_checkpoint(args.policy_checkpoint)
        _same_camera(args.policy_checkpoint, policy_config, config)
    if args.agent == "vo":
        from mapless.vo.train import load_vo_checkpoint

        if not args.vo_checkpoint:
            raise MaplessError("--agent vo needs --vo-checkpoint (a VO checkpoint)")
        vo, vo_config = load_vo_checkpoint(args.vo_checkpoint)
        _same_camera(args.vo_checkpoint, vo_config, config)
    env = PointNavEnv(config, episodes, scenes_dir=args.scenes_dir, sensors=not oracle, source=source)
    name = args.agent
    if args.agent == "oracle":
        agent = ShortestPathFollower(env)
    elif args.agent == "planner":
        agent = HeuristicPlanner(env)
    else:
        from mapless.agent import GroundTruthEgomotion, PolicyAgent, VOEgomotion

        egomotion = GroundTruthEgomotion(env) if vo is None else VOEgomotion(vo, tta=args.tta)
        agent = PolicyAgent(policy, config, egomotion, deterministic=not args.sample, seed=args.seed)
        if vo is not None and args.tta:
            name = "vo-tta"
    figures = args.figures if args.figures else (str(Path(args.json).with_suffix("")) + "_figures" if args.json
                                                 and args.json != "-" else None)
    result = evaluate(env, agent, agent_name=name, seed=args.seed, figures_dir=figures)
    result["episodes_source"] = source
    result["checkpoints"] = {"policy": args.policy_checkpoint, "vo": args.vo_checkpoint}
    result["episodes_family"] = args.family if not args.episodes_file else None
    if policy is not None:
        result["policy"] = _describe_policy(args.policy_checkpoint)
    if vo is not None:
        result["vo"] = _describe_vo(args.vo_checkpoint, args.tta)
    env.close()
    if args.json and args.json != "-":
        write_json(result, args.json)
        print(_summary(result), file=sys.stderr)
    else:
        print(json.dumps(result, default=float))
    return 0


SHIPPED = {"vo": "vo_cpu.pt", "policy": "policy_cpu.pt"}
"""Checkpoints shipped in ``mapless/checkpoints/`` (trained at the cpu preset) that ``mapless demo`` uses."""


def shipped_checkpoint(kind: str) -> Path | None:
    """The shipped checkpoint of ``kind`` ('vo' or 'policy'), or None if this install has none."""
    path = Path(__file__).resolve().parent / "checkpoints" / SHIPPED[kind]
    return path if path.is_file() else None


def cmd_demo(args: argparse.Namespace) -> int:
    from mapless.eval.figures import map_frames, write_episode_gif
    from mapless.eval.runner import evaluate, write_json
    from mapless.task.env import PointNavEnv
    from mapless.task.episodes import generate_split_episodes
    from mapless.task.oracles import HeuristicPlanner

    config = _config(args)
    _set_threads(1)
    out = Path(args.out)
    vo_path, policy_path = args.vo_checkpoint, args.policy_checkpoint
    why = "no trained checkpoints in this install (mapless/checkpoints/)"
    if vo_path is None and policy_path is None and shipped_checkpoint("vo") and shipped_checkpoint("policy"):
        if config.name == "cpu":
            vo_path, policy_path = shipped_checkpoint("vo"), shipped_checkpoint("policy")
        else:
            why = f"the shipped checkpoints are for preset 'cpu', not {config.name!r}"
    elif (vo_path is None) != (policy_path is None):
        raise MaplessError("mapless demo needs both --vo-checkpoint and --policy-checkpoint, or neither")
    episodes = generate_split_episodes("test", args.episodes, config)
    if vo_path is not None and policy_path is not None:
        from mapless.agent import PolicyAgent, VOEgomotion
        from mapless.policy.train import load_policy_checkpoint
        from mapless.vo.train import load_vo_checkpoint

        policy, policy_config = load_policy_checkpoint(policy_path)
        vo, vo_config = load_vo_checkpoint(vo_path)
        _same_camera(str(policy_path), policy_config, config)
        _same_camera(str(vo_path), vo_config, config)
        print(f"mapless demo: the VO agent (policy {policy_path}, VO {vo_path} with test-time ensembling; no map, "
              f"no GPS+Compass) on {args.episodes} test episodes of the embedded procedural houses, preset "
              f"{config.name}", file=sys.stderr)
        env = PointNavEnv(config, episodes, source="procedural test")

        def make_agent() -> PolicyAgent:
            return PolicyAgent(policy, config, VOEgomotion(vo, tta=True))

        name = "vo-tta"
    else:
        print(f"mapless demo: {why}; running the heuristic planner (ground-truth localization) on "
              f"{args.episodes} test episodes instead, preset {config.name}", file=sys.stderr)
        env = PointNavEnv(config, episodes, source="procedural test")

        def make_agent() -> HeuristicPlanner:
            return HeuristicPlanner(env)

        name = "planner"
    result = evaluate(env, make_agent(), agent_name=name, figures_dir=out / "figures")
    write_json(result, out / "result.json")
    print(_summary(result), file=sys.stderr)
    # Episode 0 again (same seed, so the same run) recording what the agent saw, for the GIF.
    agent = make_agent()
    obs, info = env.reset(seed=0, options={"episode_index": 0})
    agent.reset()
    rgb, depth, true_xz, done = [obs["rgb"]], [obs["depth"]], [info["pose"][[0, 2]]], False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        rgb.append(obs["rgb"])
        depth.append(obs["depth"])
        true_xz.append(info["pose"][[0, 2]])
        done = terminated or truncated
    estimated = None
    if getattr(agent, "estimated_trajectory_xz", None) is not None:
        from mapless.geometry import compose

        start = np.array([true_xz[0][0], 0.0, true_xz[0][1], float(env.episodes[0].start_yaw)])
        estimated = np.array([compose(start, [p[0], 0.0, p[1], 0.0])[[0, 2]] for p in agent.estimated_trajectory_xz])
    maps = map_frames(env.scene.navgrid, np.array(true_xz), config.camera.height, estimated_xz=estimated,
                      goal_xz=env.goal_position[[0, 2]])
    env.close()
    gif = out / "episode_000.gif"
    write_episode_gif(rgb, depth, gif, maps=maps)
    print(f"wrote {out / 'result.json'}, {len(result['figures'])} figures in {out / 'figures'} and {gif} "
          "(noisy RGB | depth | map: true path blue, estimate orange)", file=sys.stderr)
    return 0


def cmd_policy_train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from mapless.policy.train import train_policy
    from mapless.task.episodes import generate_split_episodes, load_episodes, save_episodes

    config = _config(args)
    overrides = {f"{args.stage}_steps": args.steps, "seed": args.seed, "checkpoint_every": args.checkpoint_every,
                 "dagger_beta_start": args.beta_start, "dagger_beta_end": args.beta_end,
                 "linear_lr_decay": True if args.linear_lr_decay else None}
    try:
        config = replace(config, policy_train=replace(config.policy_train,
                                                      **{k: v for k, v in overrides.items() if v is not None}))
    except ValueError as err:
        raise MaplessError(f"policy train: {err}") from err
    if args.terminal_reward:
        config = replace(config, task=replace(config.task, terminal_reward_measure=args.terminal_reward))
    path = Path(args.episodes_file) if args.episodes_file else None
    if path is not None and path.exists():
        episodes = load_episodes(path)
    else:
        print(f"mapless policy train: generating {config.policy_train.train_episodes} train episodes", file=sys.stderr)
        episodes = generate_split_episodes("train", config.policy_train.train_episodes, config)
        if path is not None:
            save_episodes(episodes, path)
    summary = train_policy(config, args.stage, episodes, args.out, init=args.init, resume=not args.restart,
                           max_updates=args.max_updates, scenes_dir=args.scenes_dir)
    print(json.dumps(summary, default=str))
    return _signal_exit("policy train", summary)


def _signal_exit(command: str, summary: dict) -> int:
    """0, or 128 + the signal number (the shell's convention) when a stop signal ended the run, after saying where
    its checkpoint is and how to resume."""
    if not summary.get("signal"):
        return 0
    print(f"mapless {command}: stopped by {summary['signal']}, checkpointed in {summary.get('last_checkpoint')}; "
          "run the same command again to resume", file=sys.stderr)
    return 128 + signal.Signals[summary["signal"]].value


def cmd_vo_export(args: argparse.Namespace) -> int:
    from mapless.vo.train import export_vo_weights

    out = export_vo_weights(args.checkpoint, args.out, fp16=args.fp16)
    print(json.dumps({"out": str(out), "bytes": out.stat().st_size}))
    return 0


def cmd_policy_export(args: argparse.Namespace) -> int:
    from mapless.policy.train import export_weights

    out = export_weights(args.checkpoint, args.out, fp16=args.fp16)
    print(json.dumps({"out": str(out), "bytes": out.stat().st_size}))
    return 0


def cmd_scenes_show(args: argparse.Namespace) -> int:
    from mapless.eval.figures import plot_topdown
    from mapless.scenes.catalog import load_scene

    config = _config(args)
    scene = load_scene(args.scene, config, floor_y=args.floor_y, z_up=args.z_up)
    plot_topdown(scene.navgrid, args.out, title=args.scene)
    grid = scene.navgrid
    info = {"scene": args.scene, "png": args.out, "triangles": int(len(scene.mesh.faces)),
            "navigable_m2": float(grid.navigable.sum() * grid.cell_m**2), "islands": int(grid.islands.max()),
            "floor_y": grid.floor_y}
    print(json.dumps(info))
    return 0


def cmd_scenes_generate(args: argparse.Namespace) -> int:
    from mapless.scenes.catalog import load_scene, split_scene_ids
    from mapless.scenes.mesh_io import save_mesh_glb

    config = _config(args)
    out = Path(args.out)
    written = []
    for sid in split_scene_ids(args.split, args.count, config, args.family):
        scene = load_scene(sid, config)
        path = out / (sid.replace("/", "_") + ".glb")
        save_mesh_glb(scene.mesh, path)
        written.append(str(path))
        print(f"wrote {path}", file=sys.stderr)
    print(json.dumps({"scenes": written}))
    return 0


def cmd_episodes_generate(args: argparse.Namespace) -> int:
    import numpy as np

    from mapless.scenes.catalog import load_scene
    from mapless.task.episodes import generate_scene_episodes, generate_split_episodes, save_episodes

    config = _config(args)
    if args.scene:
        scene = load_scene(args.scene, config, floor_y=args.floor_y, z_up=args.z_up)
        episodes = generate_scene_episodes(scene, args.count, config.episodes, config.navgrid.island_radius_min_m,
                                           np.random.default_rng(args.episode_seed))
    else:
        episodes = generate_split_episodes(args.split, args.count, config, family=args.family,
                                           seed=args.episode_seed)
    save_episodes(episodes, args.out)
    geo = [e.geodesic_distance for e in episodes]
    print(json.dumps({"episodes": len(episodes), "file": args.out, "geodesic_mean_m": float(np.mean(geo)),
                      "geodesic_min_m": float(np.min(geo)), "geodesic_max_m": float(np.max(geo))}))
    return 0


def cmd_vo_collect(args: argparse.Namespace) -> int:
    from mapless.vo.data import collect

    config = _with_families(_config(args), args.families)
    manifest = collect(args.out, args.split, args.pairs, config, seed=args.seed, workers=args.workers)
    totals = manifest.get("totals", {})
    print(json.dumps({"out": str(Path(args.out) / args.split), "split": args.split, "totals": totals}))
    return 0


def _with_families(config: Config, families: str | None) -> Config:
    """``config`` with the VO data's house families replaced by a comma-separated list (None keeps them)."""
    if not families:
        return config
    from dataclasses import replace

    return replace(config, vo_data=replace(config.vo_data, families=tuple(families.split(","))))


def cmd_vo_train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from mapless.vo.data import OnlinePairDataset, PairShardDataset
    from mapless.vo.train import train

    config = _with_families(_config(args), args.families)
    overrides = {"bf16": True if args.bf16 else None, "lr": args.lr, "num_workers": args.workers}
    config = replace(config, vo_train=replace(config.vo_train, **{k: v for k, v in overrides.items() if v is not None}))
    if args.online:
        train_data = OnlinePairDataset(config, "train", args.seed, num_pairs=args.online_pairs)
    else:
        train_data = PairShardDataset(args.data, "train", config=config, seed=args.seed)
    val_data = PairShardDataset(args.data, "val", config=config, seed=args.seed, shuffle_buffer=1)
    summary = train(config, train_data, val_data, args.out, epochs=args.epochs, resume=not args.restart,
                    seed=args.seed, max_steps=args.max_steps, init=args.init)
    print(json.dumps(summary, default=str))
    return _signal_exit("vo train", summary)


def cmd_vo_eval(args: argparse.Namespace) -> int:
    from mapless.eval.runner import write_json
    from mapless.vo.data import PairShardDataset
    from mapless.vo.train import evaluate_vo, load_vo_checkpoint

    model, config = load_vo_checkpoint(args.checkpoint)
    config = _with_families(config, args.families)  # the data's (and drift episodes') houses: transfer evaluation
    data = PairShardDataset(args.data, args.split, config=config, shuffle_buffer=1)
    result = {"checkpoint": args.checkpoint, "split": args.split, "preset": config.name,
              "families": list(config.vo_data.families), "no_tta": evaluate_vo(model, data, tta=False)}
    if args.tta:
        result["tta"] = evaluate_vo(model, data, tta=True)
    if args.drift_episodes:
        from mapless.task.episodes import generate_split_episodes
        from mapless.eval.figures import plot_drift
        from mapless.vo.drift import vo_drift

        episodes = generate_split_episodes(args.split, args.drift_episodes, config, family=config.vo_data.families[0],
                                           seed=args.seed)
        result["drift"] = {"no_tta": vo_drift(model, config, episodes, seed=args.seed, max_steps=args.drift_max_steps)}
        if args.tta:
            result["drift"]["tta"] = vo_drift(model, config, episodes, tta=True, seed=args.seed,
                                              max_steps=args.drift_max_steps)
        figures = args.figures if args.figures else (str(Path(args.json).with_suffix("")) + "_figures"
                                                     if args.json and args.json != "-" else None)
        if figures:
            for name, drift in result["drift"].items():
                plot_drift(drift, Path(figures) / f"vo_drift_{name}.png")
    if args.json and args.json != "-":
        write_json(result, args.json)
    print(json.dumps(result, default=float))
    return 0


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from mapless.eval.bench_sim import bench_sim

    result = bench_sim(preset_names=tuple(args.presets.split(",")), steps=args.steps, repeats=args.repeats,
                       n_envs=args.processes, envs_per_worker=args.envs_per_worker)
    print(json.dumps(result))
    return 0


def cmd_bench_vo(args: argparse.Namespace) -> int:
    from mapless.eval.bench_vo import bench_vo

    result = bench_vo(preset=args.preset, data_dir=args.data, steps=args.steps, repeats=args.repeats,
                      num_workers=args.workers)
    print(json.dumps(result))
    return 0


def cmd_bench_ppo(args: argparse.Namespace) -> int:
    from mapless.eval.bench_ppo import bench_ppo

    print(json.dumps(bench_ppo(preset=args.preset, updates=args.updates, repeats=args.repeats)))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from mapless.eval.report import write_report

    summary = write_report(args.results, args.out)
    print(json.dumps(summary))
    return 0


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line, like every other input error."""

    def error(self, message: str) -> None:
        print(f"mapless: error: {self.prog}: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mapless", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--preset", default="cpu", help="tiny | cpu | paper (default cpu)")

    def episode_source(p: argparse.ArgumentParser) -> None:
        p.add_argument("--split", default="test", choices=("train", "val", "test"))
        p.add_argument("--family", default="apartment", choices=("apartment", "office"))
        p.add_argument("--episodes", type=_positive_int, default=None, help="number of episodes (default 200)")
        p.add_argument("--episodes-file", default=None, help="Habitat PointNav .json.gz instead of a split")
        p.add_argument("--scenes-dir", default=None, help="root that mesh scene ids in the episodes file are under")
        p.add_argument("--episode-seed", type=int, default=0, help="seed of episode generation")

    p = sub.add_parser("demo", help="run the main job on the embedded default and write results and figures")
    common(p)
    p.add_argument("--episodes", type=_positive_int, default=5)
    p.add_argument("--out", default="outputs/demo")
    p.add_argument("--vo-checkpoint", default=None, help="VO checkpoint (default: the shipped one)")
    p.add_argument("--policy-checkpoint", default=None, help="policy checkpoint (default: the shipped one)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("eval", help="evaluate an agent on an episode set")
    common(p)
    episode_source(p)
    p.add_argument("--agent", required=True, choices=("oracle", "planner", "gt-policy", "vo"),
                   help="oracle: shortest-path follower; planner: the paper's heuristic planner (both GT); "
                        "gt-policy: a trained policy with ground-truth egomotion; vo: the policy with VO egomotion")
    p.add_argument("--policy-checkpoint", "--checkpoint", dest="policy_checkpoint", default=None,
                   help="policy checkpoint (--agent gt-policy / vo)")
    p.add_argument("--vo-checkpoint", default=None, help="VO checkpoint (--agent vo)")
    p.add_argument("--tta", action="store_true", help="VO test-time ensembling (Flip + Swap)")
    p.add_argument("--threads", type=_positive_int, default=1, help="torch threads (default 1: batch-1 inference)")
    p.add_argument("--sample", action="store_true", help="sample the policy's actions instead of the argmax")
    p.add_argument("--json", default="-", help="result JSON path ('-' = stdout)")
    p.add_argument("--figures", default=None, help="folder for top-down maps (default: next to --json)")
    p.add_argument("--seed", type=int, default=0, help="episode i runs with seed + i")
    p.set_defaults(func=cmd_eval)

    policy = sub.add_parser("policy", help="navigation policy (GT localization)").add_subparsers(
        dest="policy_command", required=True)
    p = policy.add_parser("train", help="bc / dagger / ppo stage of the policy (resumable, torchrun-able)")
    common(p)
    p.add_argument("--stage", required=True, choices=("bc", "dagger", "ppo"))
    p.add_argument("--out", required=True, help="folder of this stage's last.pt, log.jsonl, tb/")
    p.add_argument("--init", default=None, help="start from this policy checkpoint's weights (a previous stage)")
    p.add_argument("--steps", type=_positive_int, default=None, help="env steps of the stage (default: preset)")
    p.add_argument("--episodes-file", default=None,
                   help="training episodes .json.gz (read if it exists, else generated and written there)")
    p.add_argument("--scenes-dir", default=None, help="root of mesh scene ids in the episodes file")
    p.add_argument("--max-updates", type=_positive_int, default=None, help="stop (checkpointed) after this many")
    p.add_argument("--checkpoint-every", type=_positive_int, default=None, help="updates between checkpoints")
    p.add_argument("--beta-start", type=float, default=None, help="dagger: expert probability at the stage start")
    p.add_argument("--beta-end", type=float, default=None, help="dagger: expert probability at the stage end")
    p.add_argument("--terminal-reward", choices=("success", "spl"), default=None,
                   help="terminal reward 2.5 x Success (default) or 2.5 x SPL (the paper's last stage)")
    p.add_argument("--linear-lr-decay", action="store_true",
                   help="ppo: decay the lr linearly to 0 over the stage's steps (habitat's use_linear_lr_decay); "
                   "also switches it on when resuming a run")
    p.add_argument("--restart", action="store_true", help="ignore an existing checkpoint in --out")
    p.add_argument("--seed", type=int, default=None)
    p.set_defaults(func=cmd_policy_train)
    p = policy.add_parser("export", help="write a weights-only copy of a policy checkpoint (to ship)")
    p.add_argument("checkpoint")
    p.add_argument("out")
    p.add_argument("--fp16", action="store_true", help="store the weights as float16 (half the bytes)")
    p.set_defaults(func=cmd_policy_export)

    scenes = sub.add_parser("scenes", help="procedural houses and mesh scenes").add_subparsers(
        dest="scenes_command", required=True)
    p = scenes.add_parser("show", help="write a top-down PNG of a scene's navigation grid")
    common(p)
    p.add_argument("scene", help="procedural/<family>/<seed> or a mesh path (.glb .gltf .obj .ply)")
    p.add_argument("--out", default="scene.png")
    p.add_argument("--floor-y", type=float, default=None, help="floor height for meshes (default: largest floor)")
    p.add_argument("--z-up", action="store_true", help="the mesh is z-up (rotate to Habitat's y-up)")
    p.set_defaults(func=cmd_scenes_show)
    p = scenes.add_parser("generate", help="export procedural houses of a split as .glb meshes")
    common(p)
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--family", default="apartment", choices=("apartment", "office"))
    p.add_argument("--count", type=_positive_int, default=1)
    p.add_argument("--out", default="outputs/scenes")
    p.set_defaults(func=cmd_scenes_generate)

    episodes = sub.add_parser("episodes", help="PointNav episodes").add_subparsers(dest="episodes_command",
                                                                                   required=True)
    p = episodes.add_parser("generate", help="write Habitat-format episodes for a split or a mesh scene")
    common(p)
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--family", default="apartment", choices=("apartment", "office"))
    p.add_argument("--scene", default=None, help="a mesh file (or scene id) instead of a procedural split")
    p.add_argument("--floor-y", type=float, default=None)
    p.add_argument("--z-up", action="store_true")
    p.add_argument("--count", type=_positive_int, default=100)
    p.add_argument("--episode-seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output .json.gz")
    p.set_defaults(func=cmd_episodes_generate)

    vo = sub.add_parser("vo", help="visual odometry: pair data, training, evaluation").add_subparsers(
        dest="vo_command", required=True)
    p = vo.add_parser("collect", help="frame pairs along oracle trajectories, as tar shards + manifest (resumable)")
    common(p)
    p.add_argument("--split", default="train", choices=("train", "val", "test"))
    p.add_argument("--pairs", type=_positive_int, required=True, help="number of pairs to have in the end")
    p.add_argument("--out", default="outputs/vo_data")
    p.add_argument("--workers", type=int, default=1, help="worker processes (0: in this process)")
    p.add_argument("--families", default=None, help="house families, comma-separated (default: apartment)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_vo_collect)
    p = vo.add_parser("train", help="train the VO model on collected pairs (resumes from OUT/last.pt)")
    common(p)
    p.add_argument("--data", default="outputs/vo_data", help="folder with train/ and val/ pair shards")
    p.add_argument("--out", default="outputs/vo_train")
    p.add_argument("--epochs", type=_positive_int, default=None)
    p.add_argument("--max-steps", type=_positive_int, default=None, help="stop (checkpointed) after this many steps")
    p.add_argument("--online", action="store_true", help="render fresh training pairs instead of reading shards")
    p.add_argument("--online-pairs", type=_positive_int, default=100_000, help="online pairs per epoch")
    p.add_argument("--families", default=None, help="house families of the data, comma-separated (default: preset)")
    p.add_argument("--init", default=None, help="start from this VO checkpoint's weights (fine-tuning)")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast forward (2x faster on AMX CPUs)")
    p.add_argument("--lr", type=_positive_float, help="Adam learning rate (default: preset, the paper's 1e-4); "
                   "resuming with a lower one continues at it (a step decay by hand)")
    p.add_argument("--workers", type=_non_negative_int, default=None,
                   help="DataLoader worker processes reading / rendering pairs (default: preset, 0 = in this process)")
    p.add_argument("--restart", action="store_true", help="ignore an existing checkpoint in --out")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_vo_train)
    p = vo.add_parser("export", help="write a weights-only copy of a VO checkpoint (to ship)")
    p.add_argument("checkpoint")
    p.add_argument("out")
    p.add_argument("--fp16", action="store_true", help="store the weights as float16 (half the bytes)")
    p.set_defaults(func=cmd_vo_export)
    p = vo.add_parser("eval", help="per-action translation / rotation MAE of a VO checkpoint")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", default="outputs/vo_data")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--families", default=None,
                   help="house families of the data, comma-separated (default: the checkpoint's; others = transfer)")
    p.add_argument("--tta", action="store_true", help="also with the paper's test-time ensembling")
    p.add_argument("--json", default="-")
    p.add_argument("--drift-episodes", type=int, default=0,
                   help="also measure pose drift along this many planner episodes of --split (0 = off)")
    p.add_argument("--drift-max-steps", type=_positive_int, default=None, help="cap on env steps per drift episode")
    p.add_argument("--seed", type=int, default=0, help="seed of drift episodes (generation and env resets)")
    p.add_argument("--figures", default=None, help="folder for drift plots (default: next to --json)")
    p.set_defaults(func=cmd_vo_eval)

    bench = sub.add_parser("bench", help="throughput benchmarks (JSON on stdout)").add_subparsers(
        dest="bench_command", required=True)
    p = bench.add_parser("sim", help="raw render FPS, env steps/s, 2-process vector env steps/s")
    p.add_argument("--json", action="store_true", help="print the JSON result (always on; kept for scripts)")
    p.add_argument("--presets", default="cpu,paper")
    p.add_argument("--steps", type=_positive_int, default=1000)
    p.add_argument("--repeats", type=_positive_int, default=3)
    p.add_argument("--processes", type=_positive_int, default=2, help="vector env worker processes")
    p.add_argument("--envs-per-worker", type=_positive_int, default=2)
    p.set_defaults(func=cmd_bench_sim)
    p = bench.add_parser("vo", help="VO training samples/s: static shards and online pipelines vs in-memory tensors")
    common(p)
    p.add_argument("--json", action="store_true", help="print the JSON result (always on; kept for scripts)")
    p.add_argument("--data", default=None, help="folder with a collected train/ split (default: collect a temp one)")
    p.add_argument("--steps", type=_positive_int, default=20, help="training steps per timed run")
    p.add_argument("--repeats", type=_positive_int, default=3)
    p.add_argument("--workers", type=_non_negative_int, default=2,
                   help="DataLoader workers of the online mode and of the second static mode (the first reads as "
                   "vo train does, with the preset's workers)")
    p.set_defaults(func=cmd_bench_vo)
    p = bench.add_parser("ppo", help="PPO training env-steps/s vs the bare vector env's")
    common(p)
    p.add_argument("--json", action="store_true", help="print the JSON result (always on; kept for scripts)")
    p.add_argument("--updates", type=_positive_int, default=6, help="timed PPO updates (the first is excluded)")
    p.add_argument("--repeats", type=_positive_int, default=3, help="timed vector-env runs")
    p.set_defaults(func=cmd_bench_ppo)

    p = sub.add_parser("report", help="paper-style Table 1 / Table 2 (markdown + PNG) from 'mapless eval' JSONs")
    p.add_argument("results", nargs="+", help="result JSONs written by 'mapless eval --json'")
    p.add_argument("--out", default="outputs/report", help="folder for table1/table2 .md + .png and report.md")
    p.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    try:
        return args.func(args)
    except MaplessError as err:
        print(f"mapless: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
