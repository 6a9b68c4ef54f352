"""VO pairs: what one is, and the deterministic pair streams they come from (PAPER.md section 2.5, DESIGN.md
"Visual odometry -> Data").

**Pairs.** An oracle (``VODataConfig.oracle``, the heuristic planner by default) runs PointNav-v2 episodes with the
full actuation and sensor noise. Every non-STOP step t (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, collisions included)
gives the pair (RGB-D at t, RGB-D at t+1, action at t, ``info["egomotion"]`` of that step) and is kept with
probability ``VODataConfig.fraction(split)`` (0.2 train, 0.75 val/test), drawn from a Generator seeded per
episode. A *pair stream* runs house after house: house block b draws a house uniformly from the first
``num_scenes(split)`` houses of the split and a family from ``families``, generates ``episodes_per_house``
episodes there with Habitat's generator rules and runs them; everything is seeded from (stream key, b), so a
stream is a pure function of its key and the config.

**Rendering only what is kept.** The oracles act on ground-truth state (pose, distance field), never on images,
and the env draws actuation noise from its own generator and one frame noise seed per state whether it renders or
not (``PointNavEnv`` "Deferred observations"). So the keep decision of step t is drawn before the step, and a frame
is rendered only when a kept pair needs it: frame t for a kept step t (unless step t-1 was kept and rendered it),
frame t+1 after it. Trajectories, keep decisions and every kept frame are the same as when each step was rendered
(pair stream version 1; this is version 2, ``mapless.vo.shards.STREAM_VERSION``); at a keep fraction p about
1 - (1 - p)^2 of the frames are rendered (36 % for train, 94 % for val).

Depth is stored (``encode_depth``) as uint16 = round(65535 d / d_max) or float32; see ``mapless.vo.shards``.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mapless.actions import ACTION_NAMES as NAMES
from mapless.actions import MOTION_ACTIONS, STOP
from mapless.config import Config
from mapless.names import SPLITS
from mapless.errors import MaplessError
from mapless.scenes.catalog import SceneCache, load_scene
from mapless.scenes.procedural import scene_id
from mapless.task.env import PointNavEnv
from mapless.task.episodes import Episode, EpisodeError, generate_scene_episodes
from mapless.task.oracles import HeuristicPlanner, ShortestPathFollower

ACTION_NAMES = {action: NAMES[action] for action in MOTION_ACTIONS}
"""Env ids of the actions that make pairs, and their names in manifest counts."""

_OFFLINE, _ONLINE = 0, 1
"""Stream-key tags, so online streams never replay a shard."""

_ORACLES = {"planner": HeuristicPlanner, "follower": ShortestPathFollower}


class PairDataError(MaplessError):
    """A pair dataset file (manifest or shard) that is missing, corrupt, truncated, unfinished or made with another
    config; the message names the file."""


@dataclass(frozen=True)
class PairRecord:
    """One pair as collected (numpy; ``_sample`` turns it into the torch sample of the module docstring)."""

    key: str
    rgb_t: np.ndarray
    """(H, W, 3) uint8."""
    depth_t: np.ndarray
    """(H, W, 1) float32, as observed."""
    rgb_t1: np.ndarray
    depth_t1: np.ndarray
    action: int
    """Env id, 1..3."""
    egomotion: np.ndarray
    """(4,) float64 (dx, dy, dz, dyaw), ``info["egomotion"]`` of the step."""
    scene_id: str
    episode_id: str
    step: int
    """t: steps taken in the episode before frame t."""


@dataclass
class StreamStats:
    """What a pair stream has run so far (recorded per shard in the manifest)."""

    episodes: int = 0
    """Episodes started."""
    steps: int = 0
    """Non-STOP steps taken, i.e. candidate pairs."""
    houses: list[str] = field(default_factory=list)
    """Scene ids of the house blocks run (a house drawn twice appears twice)."""
    skipped_houses: list[str] = field(default_factory=list)
    """Houses where no episode could be generated (deterministic; the stream moves to its next block)."""


# ------------------------------------------------------------------------------------------------ pair stream
def offline_stream(seed: int, split: str, shard: int) -> tuple[tuple[int, ...], str]:
    """(stream key, name) of shard ``shard``; the name prefixes its keys and episode ids."""
    return (seed, _OFFLINE, SPLITS.index(split), shard), f"{split}-s{shard:05d}"


def online_stream(seed: int, split: str, epoch: int, worker: int) -> tuple[tuple[int, ...], str]:
    """(stream key, name) of global DataLoader worker ``worker`` of an online dataset in ``epoch``."""
    return (seed, _ONLINE, SPLITS.index(split), epoch, worker), f"{split}-online-e{epoch}-w{worker}"


def house_block(
    config: Config, split: str, stream: tuple[int, ...], block: int, name: str, scenes: SceneCache | None = None
) -> tuple[str, list[Episode], list[int]]:
    """(scene id, episodes, env reset seeds) of house block ``block`` of a stream: a pure function of its arguments.
    The episode list is empty when the house admits no episode (EpisodeError from the generator). The house comes
    from ``scenes`` where given (so that the env running the episodes reuses it and its distance fields)."""
    data = config.vo_data
    rng = np.random.default_rng([*stream, block])
    start, _ = config.houses.seed_range(split)
    house = start + int(rng.integers(data.num_scenes(split)))
    family = data.families[int(rng.integers(len(data.families)))]
    sid = scene_id(family, house)
    scene = scenes.get(sid) if scenes is not None else load_scene(sid, config)
    try:
        episodes = generate_scene_episodes(scene, data.episodes_per_house, config.episodes,
                                           config.navgrid.island_radius_min_m, rng, id_prefix=f"{name}-h{block}-e")
    except EpisodeError:
        return sid, [], []
    seeds = [int(s) for s in rng.integers(0, 2**31, size=len(episodes))]
    return sid, episodes, seeds


def pair_stream(
    config: Config, split: str, stream: tuple[int, ...], name: str, stats: StreamStats | None = None
) -> Iterator[PairRecord]:
    """Pairs along oracle trajectories of house blocks 0, 1, ... of ``stream``, forever (see the module docstring).

    Each episode i of block b is reset with its seed from ``house_block`` and draws its keep decisions from
    ``default_rng([*stream, b, i])``, one uniform per non-STOP step. The env (and its renderer) lives in this
    process; close the generator to release it.
    """
    stats = stats if stats is not None else StreamStats()
    fraction = config.vo_data.fraction(split)
    count = 0
    scenes = SceneCache(config)
    for block in itertools.count():
        sid, episodes, seeds = house_block(config, split, stream, block, name, scenes)
        if not episodes:
            stats.skipped_houses.append(sid)
            continue
        stats.houses.append(sid)
        env = PointNavEnv(config, episodes, sensors=True, source=f"{name} house block {block}", scenes=scenes)
        try:
            oracle = _ORACLES[config.vo_data.oracle](env)
            for i, env_seed in enumerate(seeds):
                keep = np.random.default_rng([*stream, block, i])
                for obs, after, action, info, t in _kept_steps(env, oracle, i, env_seed, keep, fraction, stats):
                    yield PairRecord(
                        key=f"{name}-{count:06d}", rgb_t=obs["rgb"], depth_t=obs["depth"], rgb_t1=after["rgb"],
                        depth_t1=after["depth"], action=int(action),
                        egomotion=np.asarray(info["egomotion"], dtype=np.float64).copy(),
                        scene_id=info["scene_id"], episode_id=info["episode_id"], step=t,
                    )
                    count += 1
        finally:
            env.close()


def _kept_steps(env: PointNavEnv, oracle: Any, index: int, seed: int, keep: np.random.Generator, fraction: float,
                stats: StreamStats) -> Iterator[tuple[dict, dict, int, dict, int]]:
    """The kept non-STOP steps ``(obs before, obs after, action, info, t)`` of episode ``index`` driven by
    ``oracle`` from ``reset(seed=seed)``, each non-STOP step kept when ``keep.random() < fraction`` (drawn before
    the step); only the frames of kept steps are rendered (module docstring). Counts the episode and its non-STOP
    steps in ``stats``."""
    env.reset(seed=seed, options={"episode_index": index}, observe=False)
    oracle.reset()
    stats.episodes += 1
    done, t = False, 0
    frame = None  # the current state's observation, if rendered
    while not done:
        action = oracle.act(None)  # ground truth only: the oracle reads the env's pose, not observations
        kept = action != STOP and keep.random() < fraction
        if kept and frame is None:
            frame = env.observation()
        after, _, terminated, truncated, info = env.step(action, observe=kept)
        done = terminated or truncated
        if action != STOP:
            stats.steps += 1
        if kept:
            yield frame, after, action, info, t
        frame = after
        t += 1


# -------------------------------------------------------------------------------------------- depth encoding
def depth_scale(config: Config) -> float:
    """d_max of the uint16 depth encoding: 1 for normalized depth, else max_depth_m."""
    return 1.0 if config.camera.normalize_depth else float(config.camera.max_depth_m)


def encode_depth(depth: np.ndarray, encoding: str, scale: float) -> np.ndarray:
    """Stored form of (H, W, 1) float32 depth: uint16 round(65535 d / scale) (error <= scale / 131070) or float32."""
    if encoding == "float32":
        return np.ascontiguousarray(depth, dtype=np.float32)
    return np.round(np.clip(depth / scale, 0.0, 1.0) * 65535.0).astype(np.uint16)


def decode_depth(stored: np.ndarray, scale: float) -> np.ndarray:
    """(H, W, 1) float32 depth from its stored form."""
    if stored.dtype == np.uint16:
        return stored.astype(np.float32) * np.float32(scale / 65535.0)
    return stored.astype(np.float32, copy=False)
