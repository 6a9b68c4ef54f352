"""Write ``docs/API.md``, the public Python API, from the code: signatures (``inspect.signature``) and docstrings
(``inspect.getdoc``) of the objects listed in ``SECTIONS``, each section with a short prose intro and a runnable
example. The output depends only on the code (no addresses, no dates), so ``tests/test_api_docs.py`` can require
the committed page to equal it: a changed signature or docstring fails the test until the page is regenerated.

    python scripts/api_docs.py            # rewrite docs/API.md
    python scripts/api_docs.py --check    # exit 1 if docs/API.md is out of date
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "API.md"
WIDTH = 100
"""Signatures longer than this are written one parameter per line."""


@dataclass(frozen=True)
class Section:
    title: str
    intro: str
    example: str
    objects: tuple[str, ...]
    """Dotted paths; a class is followed by its public methods and properties defined on it."""


SECTIONS = (
    Section(
        "Configuration: presets and variants",
        "Every number lives in one frozen dataclass tree, `Config` (`mapless/config.py`, a docstring under each "
        "field). Presets are named instances: `tiny` (seconds-long tests), `cpu` (the shipped checkpoints' "
        "size), `paper` (the paper's sizes, for GPUs). Variants are made with `dataclasses.replace`, never by "
        "editing a config in place; invalid values raise `ValueError` in `__post_init__`.",
        '''from dataclasses import replace

from mapless.config import get_preset

config = get_preset("cpu")
noiseless = replace(config, actuation=replace(config.actuation, multiplier=0.0))
print(noiseless.name, noiseless.actuation.multiplier, config.actuation.multiplier)  # cpu 0.0 0.5''',
        ("mapless.config.get_preset", "mapless.config.Config"),
    ),
    Section(
        "The environment: `mapless/PointNav-v2` and `PointNavEnv`",
        "`import mapless` registers the Gymnasium id `mapless/PointNav-v2`; `gymnasium.make` passes its keyword "
        "arguments to `make_pointnav_env`. `PointNavEnv` is the environment itself (observation and action "
        "spaces, reward and episode end in its docstring), built from a config and a list of episodes.",
        '''import gymnasium

import mapless  # noqa: F401  (registers mapless/PointNav-v2)
from mapless.config import get_preset
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes

env = gymnasium.make("mapless/PointNav-v2", preset="tiny", split="val", episodes=2)
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(1)  # MOVE_FORWARD
print(obs["rgb"].shape, obs["depth"].shape, obs["pointgoal"], info["distance_to_goal"])
env.close()

config = get_preset("tiny")
env = PointNavEnv(config, generate_split_episodes("val", 2, config), sensors=False)  # no rendering
obs, info = env.reset(seed=0)
print(info["episode_id"], info["geodesic_distance"])
env.close()''',
        ("mapless.task.registration.make_pointnav_env", "mapless.task.env.PointNavEnv"),
    ),
    Section(
        "Episodes",
        "Episodes are Habitat PointNav-v1 `.json.gz` files, or generated over the procedural houses of a split by "
        "Habitat's generator rules.",
        '''import tempfile
from pathlib import Path

from mapless.config import get_preset
from mapless.task.episodes import generate_split_episodes, load_episodes, save_episodes

config = get_preset("tiny")
episodes = generate_split_episodes("val", 4, config, seed=0)
path = Path(tempfile.mkdtemp()) / "val.json.gz"
save_episodes(episodes, path)
assert load_episodes(path, limit=2) == episodes[:2]''',
        ("mapless.task.episodes.Episode", "mapless.task.episodes.generate_split_episodes",
         "mapless.task.episodes.load_episodes", "mapless.task.episodes.save_episodes"),
    ),
    Section(
        "Loading checkpoints",
        "Checkpoints are read with `torch.load(weights_only=True)` and carry the config they were trained with; "
        "the loaders return the model (in eval mode) and that config. The install ships two, trained at the "
        "`cpu` preset, in `mapless/checkpoints/`.",
        '''from importlib.resources import files
from pathlib import Path

from mapless.policy.model import load_policy_checkpoint
from mapless.vo.model import load_vo_checkpoint

shipped = Path(str(files("mapless") / "checkpoints"))
policy, policy_config = load_policy_checkpoint(shipped / "policy_cpu.pt")
vo, vo_config = load_vo_checkpoint(shipped / "vo_cpu.pt")
print(policy_config.name, vo_config.vo.encoder, sum(p.numel() for p in vo.parameters()))''',
        ("mapless.policy.model.load_policy_checkpoint", "mapless.vo.model.load_vo_checkpoint"),
    ),
    Section(
        "Agents: `AgentSpec` and `build_agent`",
        "An `AgentSpec` names an agent (`oracle`, `planner`, `gt-policy`, `vo`) and what it needs; it loads and "
        "checks its checkpoints when made. `build_agent` makes a fresh agent for an env: `reset()` at an "
        "episode's start, `act(observations) -> action` at every step (the shape of `habitat.Agent`).",
        '''from importlib.resources import files
from pathlib import Path

from mapless.agent import AgentSpec, build_agent
from mapless.config import get_preset
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes

shipped = Path(str(files("mapless") / "checkpoints"))
config = get_preset("cpu")
spec = AgentSpec("vo", config, policy_checkpoint=shipped / "policy_cpu.pt", vo_checkpoint=shipped / "vo_cpu.pt",
                 tta=True, odometry="learned")  # the paper's agent
env = PointNavEnv(config, generate_split_episodes("test", 1, config), sensors=spec.needs_sensors)
agent = build_agent(spec, env)
obs, info = env.reset(seed=0)
agent.reset()
print(spec.name, agent.act(obs))
env.close()''',
        ("mapless.agent.AgentSpec", "mapless.agent.build_agent"),
    ),
    Section(
        "Evaluation: `evaluate_agent` and `run_episode`",
        "`evaluate_agent` is what `mapless eval` runs: it builds the env and the agent and returns an `EvalResult` "
        "(per-episode metrics, their means with 95 % intervals, the config and versions). `run_episode` runs one "
        "episode and returns its metrics and trajectories.",
        '''from mapless.agent import AgentSpec, build_agent
from mapless.config import get_preset
from mapless.eval.runner import evaluate_agent, run_episode
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes

config = get_preset("tiny")
spec = AgentSpec("planner", config)
episodes = generate_split_episodes("test", 2, config)
result = evaluate_agent(spec, episodes, source="procedural apartment test", family="apartment", progress=False)
print(result.summary())

env = PointNavEnv(config, episodes, sensors=spec.needs_sensors)
record = run_episode(env, build_agent(spec, env), index=0, seed=0)
print(record.metrics["success"], record.metrics["spl"], len(record.actions))
env.close()''',
        ("mapless.eval.runner.evaluate_agent", "mapless.eval.runner.run_episode", "mapless.eval.runner.EpisodeRecord",
         "mapless.eval.result.EvalResult"),
    ),
    Section(
        "Odometry",
        "The agent localizes through an `Odometry`: `reset(observations)` at the start, then "
        "`estimate(before, after, action)` per step, returning an `OdometryEstimate` (planar motion, covariance, "
        "how it was made). Implementations: `TrueOdometry` (ground truth), `LearnedOdometry` (the VO network), "
        "`GeometricOdometry` (calibrated depth ICP) and `FusedOdometry` (ICP started from another odometry).",
        '''from importlib.resources import files
from pathlib import Path

from mapless.config import get_preset
from mapless.odometry.geometric import FusedOdometry, GeometricOdometry
from mapless.odometry.ground_truth import TrueOdometry
from mapless.odometry.learned import LearnedOdometry
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes
from mapless.vo.model import load_vo_checkpoint

config = get_preset("cpu")
vo, _ = load_vo_checkpoint(Path(str(files("mapless") / "checkpoints")) / "vo_cpu.pt")
env = PointNavEnv(config, generate_split_episodes("val", 1, config))
odometries = {"true": TrueOdometry(env), "learned": LearnedOdometry(vo, config, tta=True),
              "geometric": GeometricOdometry(config), "fused": FusedOdometry(LearnedOdometry(vo, config), config)}
before, info = env.reset(seed=0)
for odometry in odometries.values():
    odometry.reset(before)
after, *_ = env.step(1)  # MOVE_FORWARD
for name, odometry in odometries.items():
    estimate = odometry.estimate(before, after, 1)
    print(name, estimate.status, estimate.motion.round(3))  # (dx, dy, dz, dyaw), metres and radians
env.close()''',
        ("mapless.odometry.interface.Odometry", "mapless.odometry.interface.OdometryEstimate",
         "mapless.odometry.ground_truth.TrueOdometry", "mapless.odometry.learned.LearnedOdometry",
         "mapless.odometry.geometric.GeometricOdometry", "mapless.odometry.geometric.FusedOdometry"),
    ),
    Section(
        "Visual odometry: collecting pairs and training",
        "`collect` renders frame pairs along oracle trajectories into tar shards with a manifest (resumable); "
        "`PairShardDataset` streams them; `train` trains `VOModel(config.vo)` with `config.vo_train`, writing "
        "`last.pt` / `best.pt` (resumable); `evaluate_vo_checkpoint` is `mapless vo eval`.",
        '''import tempfile
from pathlib import Path

from mapless.config import get_preset
from mapless.eval.vo_eval import evaluate_vo_checkpoint
from mapless.vo.datasets import PairShardDataset
from mapless.vo.shards import collect
from mapless.vo.train import train

config = get_preset("tiny")
root = Path(tempfile.mkdtemp())
collect(root / "data", "train", 40, config, workers=0, progress=False)
collect(root / "data", "val", 20, config, workers=0, progress=False)
summary = train(config, PairShardDataset(root / "data", "train", config=config),
                PairShardDataset(root / "data", "val", config=config, shuffle_buffer=1), root / "run", epochs=1,
                progress=False)
print(summary["val"]["loss"])
print(evaluate_vo_checkpoint(root / "run" / "last.pt", root / "data", "val")["no_tta"]["total"])''',
        ("mapless.vo.shards.collect", "mapless.vo.datasets.PairShardDataset", "mapless.vo.train.train",
         "mapless.eval.vo_eval.evaluate_vo_checkpoint"),
    ),
    Section(
        "Policy training",
        "`train_policy` runs one stage (`bc`, `dagger`, `ppo`) of the policy's training on a list of training "
        "episodes, writing `last.pt`, `log.jsonl` and TensorBoard logs (resumable; torchrun-able). A stage starts "
        "from the previous one's weights with `init`.",
        '''import tempfile
from pathlib import Path

from mapless.config import get_preset
from mapless.policy.train import train_policy
from mapless.task.episodes import generate_split_episodes

config = get_preset("tiny")
root = Path(tempfile.mkdtemp())
episodes = generate_split_episodes("train", config.policy_train.train_episodes, config)
train_policy(config, "bc", episodes, root / "bc", max_updates=1, progress=False)
summary = train_policy(config, "ppo", episodes, root / "ppo", init=root / "bc" / "last.pt", max_updates=1,
                       progress=False)
print(sorted(summary))''',
        ("mapless.policy.train.train_policy",),
    ),
)


# ------------------------------------------------------------------------------------------------ rendering
def resolve(dotted: str) -> object:
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module), name)


def signature(name: str, obj: object, prefix: str = "def ") -> str:
    """``def name(params) -> ret`` (``class Name(params)`` for classes), one parameter per line when long;
    annotations as written in the source (string annotations unquoted), dataclass factories as ``Type()``."""
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return f"{prefix}{name}"
    factories = {}
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        factories = {f.name: f.default_factory for f in dataclasses.fields(obj)
                     if f.default_factory is not dataclasses.MISSING}
    params = [p for p in sig.parameters.values() if p.name not in ("self", "cls")]
    parts: list[str] = []
    for i, p in enumerate(params):
        if p.kind is inspect.Parameter.KEYWORD_ONLY and (i == 0 or params[i - 1].kind not in (
                inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.VAR_POSITIONAL)):
            parts.append("*")
        text = {inspect.Parameter.VAR_POSITIONAL: "*", inspect.Parameter.VAR_KEYWORD: "**"}.get(p.kind, "") + p.name
        if p.annotation is not inspect.Parameter.empty:
            text += f": {_annotation(p.annotation)}"
        if p.default is not inspect.Parameter.empty:
            default = f"{factories[p.name].__name__}()" if p.name in factories else repr(p.default)
            text += f" = {default}" if p.annotation is not inspect.Parameter.empty else f"={default}"
        parts.append(text)
        if p.kind is inspect.Parameter.POSITIONAL_ONLY and (
                i + 1 == len(params) or params[i + 1].kind is not inspect.Parameter.POSITIONAL_ONLY):
            parts.append("/")
    ret = ""
    if prefix != "class " and sig.return_annotation is not inspect.Signature.empty:
        ret = f" -> {_annotation(sig.return_annotation)}"
    one_line = f"{prefix}{name}({', '.join(parts)}){ret}"
    if len(one_line) <= WIDTH or not parts:
        return one_line
    return f"{prefix}{name}(\n" + "".join(f"    {p},\n" for p in parts) + f"){ret}"


def _annotation(value: object) -> str:
    return value if isinstance(value, str) else inspect.formatannotation(value)


def members(cls: type) -> list[tuple[str, object]]:
    """Public methods and properties defined on ``cls`` itself, in source order."""
    out = []
    for name, value in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(value, (staticmethod, classmethod)):
            value = value.__func__
        if inspect.isfunction(value) or isinstance(value, property):
            out.append((name, value))
    return out


def render_object(dotted: str) -> list[str]:
    obj = resolve(dotted)
    module, _, name = dotted.rpartition(".")
    lines = [f"### `{name}`", "", f"`{module}.{name}`", ""]
    if inspect.isclass(obj):
        lines += ["```python", signature(name, obj, "class "), "```", ""]
    else:
        lines += ["```python", signature(name, obj), "```", ""]
    doc = inspect.getdoc(obj)
    if doc:
        lines += [doc, ""]
    if inspect.isclass(obj):
        for member, value in members(obj):
            if isinstance(value, property):
                head = f"{name}.{member}  # property"
                doc = inspect.getdoc(value)
            else:
                head = signature(f"{name}.{member}", value)
                doc = inspect.getdoc(value)
            lines += [f"#### `{name}.{member}`", "", "```python", head, "```", ""]
            if doc:
                lines += [doc, ""]
    return lines


def render() -> str:
    """The whole page."""
    lines = [
        "# mapless Python API",
        "",
        ("<!-- Generated by scripts/api_docs.py from the code's signatures and docstrings; do not edit by hand: run "
         "`python scripts/api_docs.py` (tests/test_api_docs.py checks this page is up to date). -->"),
        "",
        ("What a researcher uses from Python: configs, the environment, episodes, checkpoints, agents, evaluation, "
         "odometry and training. The command line (`mapless --help`) is a thin layer over these: each subcommand "
         "parses its flags into a config and calls one of them. Every example runs as it is, from any folder, "
         "after the install (examples on the `cpu` preset use the shipped checkpoints)."),
        "",
        "Contents:",
        "",
    ]
    lines += [f"{i}. [{s.title}](#{_anchor(s.title)})" for i, s in enumerate(SECTIONS, 1)]
    lines.append("")
    for section in SECTIONS:
        lines += [f"## {section.title}", "", section.intro, "", "```python", section.example, "```", ""]
        for dotted in section.objects:
            lines += render_object(dotted)
    return "\n".join(lines).rstrip() + "\n"


def _anchor(title: str) -> str:
    """GitHub's heading anchor: lower case, punctuation dropped, spaces to hyphens."""
    kept = "".join(c for c in title.lower() if c.isalnum() or c in " -_")
    return kept.replace(" ", "-")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page differs from the code's")
    parser.add_argument("--out", type=Path, default=OUT, help=f"output (default: {OUT.relative_to(ROOT)})")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if not args.out.is_file() or args.out.read_text(encoding="utf-8") != text:
            print(f"{args.out}: out of date; run python scripts/api_docs.py", file=sys.stderr)
            return 1
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
