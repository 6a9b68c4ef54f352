"""VO training pairs: collected along oracle trajectories into checksummed tar shards, streamed back, or rendered
online (PAPER.md section 2.5, DESIGN.md "Visual odometry -> Data").

**Pairs.** An oracle (``VODataConfig.oracle``, the heuristic planner by default) runs PointNav-v2 episodes with the
full actuation and sensor noise. Every non-STOP step t (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, collisions included)
gives the pair (RGB-D at t, RGB-D at t+1, action at t, ``info["egomotion"]`` of that step) and is kept with
probability ``VODataConfig.fraction(split)`` (0.2 train, 0.75 val/test), drawn from a Generator seeded per
episode. A *pair stream* runs house after house: house block b draws a house uniformly from the first
``num_scenes(split)`` houses of the split and a family from ``families``, generates ``episodes_per_house``
episodes there with Habitat's generator rules and runs them; everything is seeded from (stream key, b), so a
stream is a pure function of its key and the config.

**Shards.** Shard k of split s with seed S is the first ``pairs_per_shard`` pairs of the stream keyed
(S, 0, s, k) (the last shard of a collection holds the remainder, a prefix of the same stream): self-contained,
deterministic, byte-identical on every rerun. A shard is an uncompressed POSIX (ustar) tar, WebDataset-style,
five members per pair, in order::

    {key}.rgb_t.npy     (H, W, 3) uint8, frame t
    {key}.depth_t.npy   (H, W, 1) uint16 = round(65535 d / d_max) ('uint16' encoding) or float32 d ('float32')
    {key}.rgb_t1.npy    frame t+1
    {key}.depth_t1.npy
    {key}.json          {"action": env id, "egomotion": [dx, dy, dz, dyaw] float64, "scene_id", "episode_id",
                         "step": t}

with ``key = {split}-s{k:05d}-{i:06d}``. Depth d is the observation (normalized to [0, 1] when the camera
normalizes, d_max = 1, else metres, d_max = max_depth_m); uint16 storage errs by at most d_max / 131070 (0.076 mm
over the 9.9 m normalized range, far below the Redwood noise). Shards are not compressed: zlib level 6 would
shrink a cpu shard to 68 % (measured; the camera noise is incompressible) for a decompression in every reader.
Shards are written as ``shard-{k:05d}.tar.tmp``, fsynced, then renamed (``os.replace``): a shard file is
complete or absent.

**Manifest** ``{root}/{split}/manifest.json``, rewritten atomically after every shard: format and version, split,
seed, requested ``num_pairs``, ``pairs_per_shard``, the whole ``Config.to_dict()``, the layout (shapes, dtypes,
depth scale), software versions, one entry per finished shard (name, index, pairs, counts per action, sha256,
bytes, episodes and non-STOP steps run, houses used) and totals (pairs, counts, bytes, bytes per pair). A dataset
matches a config when the ``DATA_FIELDS`` of both agree (the fields that change what a pair is; the VO model,
training and preset name may differ).

**Collection** (``collect``) is resumable: a listed shard whose file has the listed size and sha256 is kept; any
other shard (unlisted, a left-over ``.tmp``, a file without entry because the process died between rename and
manifest update, a damaged file) is regenerated from scratch, which by determinism gives the bytes an
uninterrupted run would have written: no pair is lost or duplicated. Whole shards go to ``workers`` spawned
processes (no GL context is created in the parent); ``workers=0`` runs in this process.

**Reading.** ``PairShardDataset`` streams the shards: shard k belongs to rank ``k % world_size``; each epoch a
rank permutes its shards (seed, epoch) and deals them to its DataLoader workers, so an epoch yields every pair
exactly once across ranks and workers (ranks differ by at most one shard). Each shard's size and sha256 are
checked against the manifest before its first pair is used; a missing, truncated or corrupt shard, a manifest of
another config or an unfinished collection raises ``PairDataError`` naming the file; nothing is skipped. Pairs pass
a seeded shuffle buffer (``shuffle_buffer``). ``InMemoryPairs`` loads a whole split into tensors (map-style; the
in-memory baseline of benchmarks). ``OnlinePairDataset`` renders fresh pairs in each DataLoader worker instead
(workers must be spawned: ``online_loader``).

**Samples** (dicts; ``torch.utils.data.default_collate`` batches them into the layout ``mapless.vo.model.stack_pair``
takes: ``stack_pair({"rgb": b["rgb_t"], "depth": b["depth_t"]}, {"rgb": b["rgb_t1"], "depth": b["depth_t1"]}, m)``):

* ``rgb_t``, ``rgb_t1``: (H, W, 3) uint8; ``depth_t``, ``depth_t1``: (H, W, 1) float32 as observed (decoded);
* ``action``: () int64 env id (1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT; ``vo_action`` maps it to the model's);
* ``egomotion``: (4,) float32 (dx, dy, dz, dyaw), metres and radians, the frame of ``mapless.geometry``;
* ``key``, ``scene_id``, ``episode_id``: str; ``step``: int, t within the episode.

**Storage** (``bytes_per_pair``, exact for procedural scene ids; ``storage_table``), uint16 depth at camera size:

==========  ========  ===============  ================  =============
preset      frames    bytes per pair   GB per 1M pairs   shard
==========  ========  ===============  ================  =============
tiny        64x64     46,080           46.1              20 pairs, 0.9 MB
cpu         160x90    148,480          148.5             1000 pairs, 148 MB
paper       640x360   2,309,120        2,309             250 pairs, 577 MB
==========  ========  ===============  ================  =============

The paper's code stored 1.63M pairs in 592 GB (363 KB per pair); 1.63M pairs here take 242 GB at cpu size and
3.76 TB at paper size (camera resolution, not the VO input's 180x320, which would be a quarter).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import io
import itertools
import json
import math
import os
import sys
import tarfile
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, IterableDataset, get_worker_info
from tqdm import tqdm

from mapless import __version__
from mapless.checkpoint import leave_stop_signals_to_parent
from mapless.config import CPU, PAPER, SPLITS, TINY, Config
from mapless.errors import MaplessError
from mapless.scenes.catalog import load_scene
from mapless.scenes.procedural import scene_id
from mapless.sim import renderer
from mapless.sim.actuation_noise import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.task.env import PointNavEnv
from mapless.task.episodes import Episode, EpisodeError, generate_scene_episodes
from mapless.task.oracles import HeuristicPlanner, ShortestPathFollower

FORMAT = "mapless-vo-pairs"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"

DATA_FIELDS = ("agent", "motion", "actuation", "camera", "sensor_noise", "navgrid", "task", "episodes", "houses",
               "vo_data")
"""The ``Config`` fields that determine what a pair is; a dataset and a config match when these agree."""

ACTION_NAMES = {MOVE_FORWARD: "MOVE_FORWARD", TURN_LEFT: "TURN_LEFT", TURN_RIGHT: "TURN_RIGHT"}
"""Env ids of the actions that make pairs, and their names in manifest counts."""

FRAME_MEMBERS = ("rgb_t", "depth_t", "rgb_t1", "depth_t1")
"""The .npy members of a pair, in tar order; the .json member follows."""

TAR_BLOCK = 512
TAR_RECORD = 20 * TAR_BLOCK
"""Tar block and record sizes: a member is a header block plus its data padded to blocks; an archive ends with two
zero blocks, padded to a whole record."""

_OFFLINE, _ONLINE = 0, 1
"""Stream-key tags, so online streams never replay a shard."""

_ORACLES = {"planner": HeuristicPlanner, "follower": ShortestPathFollower}

T = TypeVar("T")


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
    config: Config, split: str, stream: tuple[int, ...], block: int, name: str
) -> tuple[str, list[Episode], list[int]]:
    """(scene id, episodes, env reset seeds) of house block ``block`` of a stream: a pure function of its arguments.
    The episode list is empty when the house admits no episode (EpisodeError from the generator)."""
    data = config.vo_data
    rng = np.random.default_rng([*stream, block])
    start, _ = config.houses.seed_range(split)
    house = start + int(rng.integers(data.num_scenes(split)))
    family = data.families[int(rng.integers(len(data.families)))]
    sid = scene_id(family, house)
    scene = load_scene(sid, config)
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
    oracle_cls = _ORACLES[config.vo_data.oracle]
    count = 0
    for block in itertools.count():
        sid, episodes, seeds = house_block(config, split, stream, block, name)
        if not episodes:
            stats.skipped_houses.append(sid)
            continue
        stats.houses.append(sid)
        env = PointNavEnv(config, episodes, sensors=True, source=f"{name} house block {block}")
        try:
            oracle = oracle_cls(env)
            for i, env_seed in enumerate(seeds):
                keep = np.random.default_rng([*stream, block, i])
                obs, _ = env.reset(seed=env_seed, options={"episode_index": i})
                oracle.reset()
                stats.episodes += 1
                done, t = False, 0
                while not done:
                    action = oracle.act(obs)
                    after, _, terminated, truncated, info = env.step(action)
                    done = terminated or truncated
                    if action != STOP:
                        stats.steps += 1
                        if keep.random() < fraction:
                            yield PairRecord(
                                key=f"{name}-{count:06d}", rgb_t=obs["rgb"], depth_t=obs["depth"],
                                rgb_t1=after["rgb"], depth_t1=after["depth"], action=int(action),
                                egomotion=np.asarray(info["egomotion"], dtype=np.float64).copy(),
                                scene_id=info["scene_id"], episode_id=info["episode_id"], step=t,
                            )
                            count += 1
                    obs = after
                    t += 1
        finally:
            env.close()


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


# ---------------------------------------------------------------------------------------------- sizes
def _npy_bytes(shape: tuple[int, ...], dtype: type) -> int:
    buf = io.BytesIO()
    np.save(buf, np.zeros(shape, dtype=dtype))
    return buf.tell()


def _member_bytes(size: int) -> int:
    return TAR_BLOCK + math.ceil(size / TAR_BLOCK) * TAR_BLOCK


def bytes_per_pair(config: Config) -> int:
    """Bytes one pair takes in a shard at the config's camera size and depth encoding (tar headers and padding
    included; exact while the JSON metadata fits one 512-byte block, as it does for procedural scene ids)."""
    h, w = config.camera.height, config.camera.width
    depth_dtype = np.uint16 if config.vo_data.depth_encoding == "uint16" else np.float32
    rgb = _member_bytes(_npy_bytes((h, w, 3), np.uint8))
    depth = _member_bytes(_npy_bytes((h, w, 1), depth_dtype))
    return 2 * (rgb + depth) + _member_bytes(TAR_BLOCK)


def shard_bytes(config: Config, pairs: int) -> int:
    """Size of a shard of ``pairs`` pairs: the members, two zero blocks, padded to a 10240-byte record."""
    return math.ceil((pairs * bytes_per_pair(config) + 2 * TAR_BLOCK) / TAR_RECORD) * TAR_RECORD


def storage_table(presets: Iterable[Config] = (TINY, CPU, PAPER)) -> list[dict[str, Any]]:
    """Per preset: frame size, bytes per pair, GB (1e9 bytes) per million pairs, pairs and MB per shard."""
    rows = []
    for config in presets:
        per = bytes_per_pair(config)
        pps = config.vo_data.pairs_per_shard
        rows.append({
            "preset": config.name, "height": config.camera.height, "width": config.camera.width,
            "depth_encoding": config.vo_data.depth_encoding, "bytes_per_pair": per,
            "gb_per_million_pairs": per * 1e6 / 1e9, "pairs_per_shard": pps,
            "shard_mb": shard_bytes(config, pps) / 1e6,
        })
    return rows


# --------------------------------------------------------------------------------------------- shard files
def shard_name(index: int) -> str:
    return f"shard-{index:05d}.tar"


def _tar_member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mode = 0o644
    info.mtime = 0
    tar.addfile(info, io.BytesIO(data))


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _record_members(record: PairRecord, encoding: str, scale: float) -> list[tuple[str, bytes]]:
    frames = {
        "rgb_t": record.rgb_t, "depth_t": encode_depth(record.depth_t, encoding, scale),
        "rgb_t1": record.rgb_t1, "depth_t1": encode_depth(record.depth_t1, encoding, scale),
    }
    meta = {"action": record.action, "egomotion": [float(v) for v in record.egomotion],
            "scene_id": record.scene_id, "episode_id": record.episode_id, "step": record.step}
    members = [(f"{record.key}.{part}.npy", _npy(frames[part])) for part in FRAME_MEMBERS]
    members.append((f"{record.key}.json", json.dumps(meta, sort_keys=True).encode()))
    return members


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_shard(
    directory: str | Path, config: Config, split: str, seed: int, index: int, pairs: int
) -> dict[str, Any]:
    """Generate shard ``index`` (its first ``pairs`` pairs) into ``directory`` atomically; its manifest entry."""
    directory = Path(directory)
    stream, name = offline_stream(seed, split, index)
    path = directory / shard_name(index)
    tmp = path.with_name(path.name + ".tmp")
    encoding, scale = config.vo_data.depth_encoding, depth_scale(config)
    stats = StreamStats()
    counts = {n: 0 for n in ACTION_NAMES.values()}
    with contextlib.closing(pair_stream(config, split, stream, name, stats)) as records, open(tmp, "wb") as f:
        with tarfile.open(fileobj=f, mode="w", format=tarfile.USTAR_FORMAT) as tar:
            for record in itertools.islice(records, pairs):
                for member, data in _record_members(record, encoding, scale):
                    _tar_member(tar, member, data)
                counts[ACTION_NAMES[record.action]] += 1
        f.flush()
        os.fsync(f.fileno())
    entry = {
        "name": path.name, "index": index, "pairs": pairs, "counts": counts, "sha256": _sha256(tmp),
        "bytes": tmp.stat().st_size, "episodes": stats.episodes, "steps": stats.steps, "houses": stats.houses,
        "skipped_houses": stats.skipped_houses,
    }
    os.replace(tmp, path)
    _fsync_dir(directory)
    return entry


# ------------------------------------------------------------------------------------------------ manifest
def _plain(value: Any) -> Any:
    """JSON-normalized copy (tuples become lists), so stored and fresh configs compare equal."""
    return json.loads(json.dumps(value))


def data_config(config: Config | dict[str, Any]) -> dict[str, Any]:
    """The ``DATA_FIELDS`` of a config (or of a ``Config.to_dict()``), JSON-normalized."""
    full = config.to_dict() if isinstance(config, Config) else config
    return _plain({k: full.get(k) for k in DATA_FIELDS})


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]}: {a!r} in the manifest, {b!r} requested"]


def _layout(config: Config) -> dict[str, Any]:
    h, w = config.camera.height, config.camera.width
    depth_dtype = "uint16" if config.vo_data.depth_encoding == "uint16" else "float32"
    return {"rgb": {"shape": [h, w, 3], "dtype": "uint8"}, "depth": {"shape": [h, w, 1], "dtype": depth_dtype},
            "depth_scale": depth_scale(config), "members": [*FRAME_MEMBERS, "json"],
            "bytes_per_pair": bytes_per_pair(config)}


def _versions() -> dict[str, str]:
    return {"mapless": __version__, "numpy": np.__version__, "torch": torch.__version__,
            "python": sys.version.split()[0]}


def _new_manifest(split: str, num_pairs: int, config: Config, seed: int) -> dict[str, Any]:
    return {"format": FORMAT, "version": FORMAT_VERSION, "split": split, "seed": seed, "num_pairs": num_pairs,
            "pairs_per_shard": config.vo_data.pairs_per_shard, "config": _plain(config.to_dict()),
            "layout": _layout(config), "software": _versions(), "shards": [], "totals": {}, "complete": False}


def _with_totals(manifest: dict[str, Any]) -> dict[str, Any]:
    shards = sorted(manifest["shards"], key=lambda e: e["index"])
    pairs = sum(e["pairs"] for e in shards)
    nbytes = sum(e["bytes"] for e in shards)
    manifest["shards"] = shards
    manifest["totals"] = {
        "shards": len(shards), "pairs": pairs, "bytes": nbytes,
        "counts": {n: sum(e["counts"][n] for e in shards) for n in ACTION_NAMES.values()},
        "episodes": sum(e["episodes"] for e in shards), "steps": sum(e["steps"] for e in shards),
        "bytes_per_pair": nbytes / pairs if pairs else None,
    }
    manifest["complete"] = pairs == manifest["num_pairs"]
    return manifest


def _write_manifest(directory: Path, manifest: dict[str, Any]) -> None:
    path = directory / MANIFEST
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(_with_totals(manifest), f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_manifest(directory: str | Path) -> dict[str, Any]:
    """The manifest of a split directory; PairDataError naming the file if it is missing or malformed."""
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise PairDataError(f"{path}: no such manifest (collect the pairs first)")
    try:
        with open(path, encoding="utf-8") as f:
            manifest = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise PairDataError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise PairDataError(f"{path}: not a {FORMAT} manifest")
    if manifest.get("version") != FORMAT_VERSION:
        raise PairDataError(f"{path}: format version {manifest.get('version')!r}, this mapless reads {FORMAT_VERSION}")
    for key in ("split", "seed", "num_pairs", "config", "layout", "shards"):
        if key not in manifest:
            raise PairDataError(f"{path}: no {key!r}")
    for i, entry in enumerate(manifest["shards"]):
        if not isinstance(entry, dict) or any(k not in entry for k in ("name", "index", "pairs", "sha256", "bytes")):
            raise PairDataError(f"{path}: shard entry {i} lacks name, index, pairs, sha256 or bytes")
    return manifest


def check_config(manifest: dict[str, Any], config: Config, path: str | Path) -> None:
    """PairDataError naming ``path`` and the differing fields unless the manifest's ``DATA_FIELDS`` match."""
    diffs = _diff(data_config(manifest["config"]), data_config(config))
    if diffs:
        shown = "; ".join(diffs[:5]) + (f"; and {len(diffs) - 5} more" if len(diffs) > 5 else "")
        raise PairDataError(f"{path}: pairs were collected with another config ({shown})")


# ---------------------------------------------------------------------------------------------- collection
@contextlib.contextmanager
def _exclusive(directory: Path) -> Iterator[None]:
    with open(directory / ".lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            raise PairDataError(f"{directory}: another collect is writing here") from err
        yield


def _shard_intact(path: Path, entry: dict[str, Any]) -> str | None:
    """None if the file has the entry's size and sha256, else why not."""
    if not path.is_file():
        return "missing"
    if path.stat().st_size != entry["bytes"]:
        return f"{path.stat().st_size} bytes, manifest says {entry['bytes']}"
    if _sha256(path) != entry["sha256"]:
        return "sha256 differs from the manifest"
    return None


def _init_worker() -> None:
    os.environ.setdefault("LP_NUM_THREADS", "0")  # one single-threaded rasterizer per worker process


def _run_shards(directory: Path, config: Config, split: str, seed: int, jobs: list[tuple[int, int]],
                workers: int) -> Iterator[dict[str, Any]]:
    """Manifest entries of the generated shards ``jobs`` = [(index, pairs)], in completion order."""
    if not jobs:
        return
    if workers == 0:
        for index, pairs in jobs:
            yield write_shard(directory, config, split, seed, index, pairs)
        return
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=get_context("spawn"),
                               initializer=_init_worker)
    try:
        futures = [pool.submit(write_shard, directory, config, split, seed, index, pairs) for index, pairs in jobs]
        for future in as_completed(futures):
            yield future.result()
    except BrokenProcessPool as err:
        raise RuntimeError(f"{directory}: a collection worker died ({err}); rerun collect to resume") from err
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def collect(
    out_dir: str | Path,
    split: str,
    num_pairs: int,
    config: Config,
    seed: int = 0,
    workers: int = 1,
    *,
    progress: bool = True,
) -> dict[str, Any]:
    """Collect (or resume collecting) ``num_pairs`` pairs of ``split`` into ``out_dir/split``; the manifest.

    Shards are ``ceil(num_pairs / pairs_per_shard)``, each generated whole by one of ``workers`` spawned processes
    (0: in this process). Intact listed shards are kept, everything else is regenerated (module docstring). A
    directory collected with another seed, split or data config, or holding more pairs than asked, raises
    PairDataError naming its manifest. Progress goes to stderr.
    """
    if split not in SPLITS:
        raise MaplessError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    if num_pairs < 1 or seed < 0 or workers < 0:
        raise MaplessError(f"collect needs num_pairs >= 1, seed >= 0 and workers >= 0 (got {num_pairs}, {seed}, "
                           f"{workers})")
    directory = Path(out_dir) / split
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / MANIFEST
    with _exclusive(directory):
        if path.exists():
            manifest = load_manifest(directory)
            if manifest["split"] != split or manifest["seed"] != seed:
                raise PairDataError(f"{path}: split {manifest['split']!r} seed {manifest['seed']}, asked for "
                                    f"split {split!r} seed {seed}; collect into another directory")
            check_config(manifest, config, path)
            if num_pairs < manifest["num_pairs"]:
                raise PairDataError(f"{path}: holds a collection of {manifest['num_pairs']} pairs, asked for "
                                    f"{num_pairs}; collect into another directory")
            manifest["num_pairs"] = num_pairs
        else:
            manifest = _new_manifest(split, num_pairs, config, seed)
        for stale in directory.glob("shard-*.tar.tmp"):
            stale.unlink()
        pps = config.vo_data.pairs_per_shard
        wanted = {k: min(pps, num_pairs - k * pps) for k in range(math.ceil(num_pairs / pps))}
        kept = []
        for entry in manifest["shards"]:
            problem = ("a partial shard" if entry["pairs"] != wanted.get(entry["index"])
                       else _shard_intact(directory / entry["name"], entry))
            if problem is None:
                kept.append(entry)
            else:
                print(f"{directory / entry['name']}: {problem}; regenerating", file=sys.stderr)
        manifest["shards"] = kept
        _write_manifest(directory, manifest)
        done = {e["index"] for e in kept}
        jobs = [(k, pairs) for k, pairs in wanted.items() if k not in done]
        with tqdm(total=num_pairs, initial=sum(e["pairs"] for e in kept), unit="pair", desc=f"collect {split}",
                  file=sys.stderr, disable=not progress) as bar:
            for entry in _run_shards(directory, config, split, seed, jobs, workers):
                manifest["shards"].append(entry)
                _write_manifest(directory, manifest)
                bar.update(entry["pairs"])
    return manifest


# --------------------------------------------------------------------------------------------------- reading
def _split_manifest(root: str | Path, split: str, config: Config | None) -> tuple[Path, dict[str, Any]]:
    directory = Path(root) / split
    manifest = load_manifest(directory)
    path = directory / MANIFEST
    if manifest["split"] != split:
        raise PairDataError(f"{path}: holds split {manifest['split']!r}, not {split!r}")
    if config is not None:
        check_config(manifest, config, path)
    pairs = sum(e["pairs"] for e in manifest["shards"])
    if pairs != manifest["num_pairs"]:
        raise PairDataError(f"{path}: unfinished collection ({pairs} of {manifest['num_pairs']} pairs); rerun "
                            "collect to finish it")
    return directory, manifest


def _check_shard_size(directory: Path, entry: dict[str, Any]) -> Path:
    path = directory / entry["name"]
    if not path.is_file():
        raise PairDataError(f"{path}: no such shard (listed in {directory / MANIFEST})")
    size = path.stat().st_size
    if size != entry["bytes"]:
        raise PairDataError(f"{path}: {size} bytes, the manifest says {entry['bytes']} (truncated or overwritten)")
    return path


@functools.lru_cache(maxsize=16)
def _npy_header(shape: tuple[int, ...], dtype: str) -> bytes:
    """The bytes ``np.save`` writes before the data of an array of ``shape`` and ``dtype``."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": np.dtype(dtype).str, "fortran_order": False,
                                                  "shape": shape})
    return buffer.getvalue()


def _load_array(data: bytes, path: Path, member: str, spec: dict[str, Any]) -> np.ndarray:
    """The array of one .npy member, checked against the manifest's ``spec``. A member that starts with exactly
    the header ``np.save`` writes for that shape and dtype is read without parsing it (the common case, ~4x
    faster per member); anything else goes through ``np.load`` and is checked."""
    shape, dtype = tuple(spec["shape"]), np.dtype(spec["dtype"])
    header = _npy_header(shape, dtype.str)
    if len(data) == len(header) + math.prod(shape) * dtype.itemsize and data.startswith(header):
        return np.frombuffer(data, dtype=dtype, offset=len(header)).reshape(shape).copy()
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise PairDataError(f"{path}: member {member} is not a .npy array ({err})") from err
    if list(array.shape) != spec["shape"] or array.dtype != np.dtype(spec["dtype"]):
        raise PairDataError(f"{path}: member {member} is {array.dtype}{list(array.shape)}, the manifest says "
                            f"{spec['dtype']}{spec['shape']}")
    return array


def _decode_pair(key: str, parts: dict[str, bytes], path: Path, layout: dict[str, Any]) -> PairRecord:
    expected = {f"{p}.npy" for p in FRAME_MEMBERS} | {"json"}
    if set(parts) != expected:
        raise PairDataError(f"{path}: pair {key} has members {sorted(parts)}, expected {sorted(expected)}")
    frames = {}
    for part in FRAME_MEMBERS:
        spec = layout["rgb"] if part.startswith("rgb") else layout["depth"]
        frames[part] = _load_array(parts[f"{part}.npy"], path, f"{key}.{part}.npy", spec)
    try:
        meta = json.loads(parts["json"])
        action = int(meta["action"])
        egomotion = np.array(meta["egomotion"], dtype=np.float64)
        scene, episode, step = str(meta["scene_id"]), str(meta["episode_id"]), int(meta["step"])
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as err:
        raise PairDataError(f"{path}: member {key}.json is malformed ({err})") from err
    if action not in ACTION_NAMES or egomotion.shape != (4,) or not np.isfinite(egomotion).all():
        raise PairDataError(f"{path}: member {key}.json has action {action} / egomotion {meta['egomotion']}")
    scale = float(layout["depth_scale"])
    return PairRecord(key=key, rgb_t=frames["rgb_t"], depth_t=decode_depth(frames["depth_t"], scale),
                      rgb_t1=frames["rgb_t1"], depth_t1=decode_depth(frames["depth_t1"], scale), action=action,
                      egomotion=egomotion, scene_id=scene, episode_id=episode, step=step)


def read_shard(directory: str | Path, entry: dict[str, Any], layout: dict[str, Any],
               verify: str = "sha256") -> Iterator[PairRecord]:
    """The pairs of one shard in stored order, after checking its size and (``verify='sha256'``) checksum
    against its manifest ``entry``; PairDataError naming the file on any mismatch or malformed content.
    ``verify='size'`` skips the checksum (a fast re-read of data already verified)."""
    if verify not in ("sha256", "size"):
        raise ValueError(f"verify={verify!r}; expected 'sha256' or 'size'")
    directory = Path(directory)
    path = _check_shard_size(directory, entry)
    if verify == "sha256" and _sha256(path) != entry["sha256"]:
        raise PairDataError(f"{path}: sha256 differs from {directory / MANIFEST} (corrupt shard)")
    count = 0
    key, parts = None, {}
    try:
        with tarfile.open(path, mode="r|") as tar:
            for member in tar:
                if not member.isfile() or "." not in member.name:
                    raise PairDataError(f"{path}: unexpected tar member {member.name!r}")
                name, part = member.name.split(".", 1)
                if name != key and key is not None:
                    yield _decode_pair(key, parts, path, layout)
                    count += 1
                    parts = {}
                key = name
                parts[part] = tar.extractfile(member).read()
    except tarfile.TarError as err:
        raise PairDataError(f"{path}: not a readable tar ({err})") from err
    if key is not None:
        yield _decode_pair(key, parts, path, layout)
        count += 1
    if count != entry["pairs"]:
        raise PairDataError(f"{path}: {count} pairs, the manifest says {entry['pairs']}")


def _sample(record: PairRecord) -> dict[str, Any]:
    """The torch sample of a pair (module docstring)."""
    return {
        "rgb_t": torch.from_numpy(np.ascontiguousarray(record.rgb_t)),
        "depth_t": torch.from_numpy(np.ascontiguousarray(record.depth_t, dtype=np.float32)),
        "rgb_t1": torch.from_numpy(np.ascontiguousarray(record.rgb_t1)),
        "depth_t1": torch.from_numpy(np.ascontiguousarray(record.depth_t1, dtype=np.float32)),
        "action": torch.tensor(record.action, dtype=torch.int64),
        "egomotion": torch.from_numpy(record.egomotion.astype(np.float32)),
        "key": record.key,
        "scene_id": record.scene_id,
        "episode_id": record.episode_id,
        "step": record.step,
    }


def shuffle_buffer(items: Iterable[T], size: int, rng: np.random.Generator) -> Iterator[T]:
    """``items`` in a shuffled order: a buffer of ``size`` items, each new item replacing a uniformly drawn one that
    is yielded; the rest in random order at the end. Every item comes out exactly once; size <= 1 keeps order."""
    buffer: list[T] = []
    for item in items:
        if len(buffer) < max(size, 1):
            buffer.append(item)
            continue
        i = int(rng.integers(len(buffer)))
        yield buffer[i]
        buffer[i] = item
    if size <= 1:
        yield from buffer
        return
    for i in rng.permutation(len(buffer)):
        yield buffer[i]


def rank_and_world(rank: int | None = None, world_size: int | None = None) -> tuple[int, int]:
    """(rank, world size): the arguments, else torchrun's RANK / WORLD_SIZE, else (0, 1)."""
    rank = int(os.environ.get("RANK", 0)) if rank is None else rank
    world = int(os.environ.get("WORLD_SIZE", 1)) if world_size is None else world_size
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"rank {rank} outside [0, world_size={world})")
    return rank, world


def _worker() -> tuple[int, int]:
    info = get_worker_info()
    return (0, 1) if info is None else (info.id, info.num_workers)


class PairShardDataset(IterableDataset):
    """The pairs of ``root/split`` streamed from their shards (module docstring: assignment to ranks and workers,
    verification, samples). ``config`` (optional) must match the manifest's ``DATA_FIELDS``; ``set_epoch`` changes
    the shard order and the shuffle; ``num_pairs`` is what this rank yields per epoch."""

    def __init__(
        self,
        root: str | Path,
        split: str,
        *,
        config: Config | None = None,
        shuffle_buffer: int = 1000,
        seed: int = 0,
        rank: int | None = None,
        world_size: int | None = None,
        verify: str = "sha256",
    ) -> None:
        if verify not in ("sha256", "size"):
            raise ValueError(f"verify={verify!r}; expected 'sha256' or 'size'")
        self.directory, self.manifest = _split_manifest(root, split, config)
        self.rank, self.world_size = rank_and_world(rank, world_size)
        shards = sorted(self.manifest["shards"], key=lambda e: e["index"])
        if len(shards) < self.world_size:
            raise PairDataError(f"{self.directory / MANIFEST}: {len(shards)} shards cannot feed {self.world_size} "
                                "ranks; collect with smaller pairs_per_shard")
        self.shards = shards[self.rank :: self.world_size]
        for entry in self.shards:
            _check_shard_size(self.directory, entry)
        self.shuffle_buffer = shuffle_buffer
        self.seed = seed
        self.verify = verify
        self.epoch = 0

    @property
    def num_pairs(self) -> int:
        """Pairs this rank yields per epoch (over all its DataLoader workers)."""
        return sum(e["pairs"] for e in self.shards)

    @property
    def total_pairs(self) -> int:
        """Pairs of the whole split (all ranks)."""
        return sum(e["pairs"] for e in self.manifest["shards"])

    def set_epoch(self, epoch: int) -> None:
        """Use ``epoch``'s shard order and shuffle from the next iteration on (call before making the iterator)."""
        self.epoch = epoch

    def __iter__(self) -> Iterator[dict[str, Any]]:
        worker, workers = _worker()
        order = np.random.default_rng([self.seed, self.epoch, self.rank]).permutation(len(self.shards))
        mine = [self.shards[i] for i in order[worker::workers]]
        layout = self.manifest["layout"]
        records = (r for entry in mine for r in read_shard(self.directory, entry, layout, self.verify))
        rng = np.random.default_rng([self.seed, self.epoch, self.rank, worker, 1])
        for record in shuffle_buffer(records, self.shuffle_buffer, rng):
            yield _sample(record)


class InMemoryPairs(Dataset):
    """Every pair of ``root/split`` loaded (verified) into tensors, in shard order; map-style.

    Attributes ``rgb_t``, ``rgb_t1`` (N, H, W, 3) uint8, ``depth_t``, ``depth_t1`` (N, H, W, 1) float32,
    ``action`` (N,) int64 env ids, ``egomotion`` (N, 4) float32, and lists ``keys``, ``scene_ids``,
    ``episode_ids``, ``steps``; ``dataset[i]`` is the sample dict of the module docstring.
    """

    def __init__(self, root: str | Path, split: str, *, config: Config | None = None, verify: str = "sha256") -> None:
        directory, manifest = _split_manifest(root, split, config)
        layout = manifest["layout"]
        n = manifest["num_pairs"]
        rgb_shape, depth_shape = layout["rgb"]["shape"], layout["depth"]["shape"]
        self.rgb_t = torch.empty((n, *rgb_shape), dtype=torch.uint8)
        self.rgb_t1 = torch.empty_like(self.rgb_t)
        self.depth_t = torch.empty((n, *depth_shape), dtype=torch.float32)
        self.depth_t1 = torch.empty_like(self.depth_t)
        self.action = torch.empty(n, dtype=torch.int64)
        self.egomotion = torch.empty((n, 4), dtype=torch.float32)
        self.keys: list[str] = []
        self.scene_ids: list[str] = []
        self.episode_ids: list[str] = []
        self.steps: list[int] = []
        i = 0
        for entry in sorted(manifest["shards"], key=lambda e: e["index"]):
            for record in read_shard(directory, entry, layout, verify):
                self.rgb_t[i] = torch.from_numpy(record.rgb_t)
                self.rgb_t1[i] = torch.from_numpy(record.rgb_t1)
                self.depth_t[i] = torch.from_numpy(record.depth_t)
                self.depth_t1[i] = torch.from_numpy(record.depth_t1)
                self.action[i] = record.action
                self.egomotion[i] = torch.from_numpy(record.egomotion.astype(np.float32))
                self.keys.append(record.key)
                self.scene_ids.append(record.scene_id)
                self.episode_ids.append(record.episode_id)
                self.steps.append(record.step)
                i += 1

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return {"rgb_t": self.rgb_t[i], "depth_t": self.depth_t[i], "rgb_t1": self.rgb_t1[i],
                "depth_t1": self.depth_t1[i], "action": self.action[i], "egomotion": self.egomotion[i],
                "key": self.keys[i], "scene_id": self.scene_ids[i], "episode_id": self.episode_ids[i],
                "step": self.steps[i]}


# ---------------------------------------------------------------------------------------------------- online
_ONLINE_PIDS: set[int] = set()
"""Processes where an OnlinePairDataset iterator has started (a GL context found in any other worker was
inherited through fork)."""


class OnlinePairDataset(IterableDataset):
    """Fresh pairs rendered during training, no disk: each DataLoader worker (global index rank x workers + id) runs
    the pair stream ``online_stream(seed, split, epoch, worker)`` in its own env and oracle, through a seeded
    shuffle buffer (consecutive pairs of a trajectory are correlated). Samples as in the module docstring, depth
    exact (not quantized). ``num_pairs`` (None: endless) is what this rank yields per iteration, split over its
    workers. Workers must be spawned, not forked (``online_loader``); with ``num_workers=0`` the env lives in the
    calling process."""

    def __init__(
        self,
        config: Config,
        split: str,
        seed: int = 0,
        shuffle_buffer: int = 256,
        *,
        num_pairs: int | None = None,
        rank: int | None = None,
        world_size: int | None = None,
    ) -> None:
        if split not in SPLITS:
            raise MaplessError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        if seed < 0 or (num_pairs is not None and num_pairs < 0):
            raise ValueError(f"OnlinePairDataset needs seed >= 0 and num_pairs >= 0 (got {seed}, {num_pairs})")
        self.config = config
        self.split = split
        self.seed = seed
        self.shuffle_buffer = shuffle_buffer
        self.num_pairs = num_pairs
        self.rank, self.world_size = rank_and_world(rank, world_size)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Render ``epoch``'s streams from the next iteration on."""
        self.epoch = epoch

    def __iter__(self) -> Iterator[dict[str, Any]]:
        worker, workers = _worker()
        if get_worker_info() is not None:
            if os.getpid() not in _ONLINE_PIDS and renderer.has_gl_context():
                raise RuntimeError("OnlinePairDataset: this DataLoader worker inherited an OpenGL context from a "
                                   "forked parent and would hang; use multiprocessing_context='spawn' "
                                   "(mapless.vo.data.online_loader does)")
            os.environ.setdefault("LP_NUM_THREADS", "0")
        _ONLINE_PIDS.add(os.getpid())
        g = self.rank * workers + worker
        stream, name = online_stream(self.seed, self.split, self.epoch, g)
        records = pair_stream(self.config, self.split, stream, name)
        mine: Iterable[PairRecord] = records
        if self.num_pairs is not None:
            mine = itertools.islice(records, self.num_pairs // workers + int(worker < self.num_pairs % workers))
        rng = np.random.default_rng([*stream, 0, 0, 0])  # longer than any house or keep key of a stream
        try:
            for record in shuffle_buffer(mine, self.shuffle_buffer, rng):
                yield _sample(record)
        finally:
            records.close()


def online_loader(dataset: OnlinePairDataset, batch_size: int, num_workers: int, **kwargs: Any) -> DataLoader:
    """A DataLoader over an online dataset with spawned workers (a forked GL context hangs) that leave SIGINT /
    SIGTERM of the process group to the trainer (``leave_stop_signals_to_parent``); ``kwargs`` go to DataLoader."""
    if num_workers > 0:
        kwargs.setdefault("multiprocessing_context", "spawn")
        kwargs.setdefault("worker_init_fn", leave_stop_signals_to_parent)
    return DataLoader(dataset, batch_size=batch_size, num_workers=num_workers, **kwargs)
