"""VO pair shards on disk: the tar + manifest format, resumable collection, and reading shards back.

**Shards.** Shard k of split s with seed S is the first ``pairs_per_shard`` pairs of the stream keyed
(S, 0, s, k) (the last shard of a collection holds the remainder, a prefix of the same stream): self-contained,
deterministic, byte-identical on every rerun (for one zlib build, recorded in the manifest). A shard is a POSIX
(ustar) tar, WebDataset-style, five members per pair, in order::

    {key}.rgb_t.npy       (H, W, 3) uint8, frame t
    {key}.depth_t.npy.gz  (H, W, 1) uint16 = round(65535 d / d_max) ('uint16' encoding) or float32 d ('float32')
    {key}.rgb_t1.npy      frame t+1
    {key}.depth_t1.npy.gz
    {key}.json            {"action": env id, "egomotion": [dx, dy, dz, dyaw] float64, "scene_id", "episode_id",
                           "step": t}

with ``key = {split}-s{k:05d}-{i:06d}``. Depth d is the observation (normalized to [0, 1] when the camera
normalizes, d_max = 1, else metres, d_max = max_depth_m); uint16 storage errs by at most d_max / 131070 (0.076 mm
over the 9.9 m normalized range, far below the Redwood noise).

**Compression** (``VODataConfig.compression``, lossless): a ``.npy.gz`` member is the ``.npy`` gzipped at level
``GZIP_LEVEL`` (WebDataset decoders gunzip ``.gz`` members). 'depth' (the default) gzips the depth frames,
'all' the RGB frames too, 'none' neither (format version 1's members). Measured on cpu train pairs (seed 0): a
depth frame shrinks from 28.9 KB to 9.2 KB (32 %: the Redwood model quantizes disparity, so a frame holds a few
hundred distinct values), an RGB frame only to 92 % (the per-pixel Gaussian noise is incompressible; PNG,
sub-filters and lzma do no better than 89 %), so a pair takes 109.1 KB with 'depth' (2000 pairs collected),
102.0 KB with 'all' and 148.5 KB with 'none'. Gunzipping costs ~0.2 ms per depth frame and ~0.5 ms per RGB frame
on one core: reading a 'depth' shard takes ~1.3 ms of CPU per pair instead of ~0.85 ms (~500 instead of ~800
pairs/s on the 2 loaded cores here, against the ~150 pairs/s cpu training consumes; ``mapless bench vo`` reports
the read rate). Read in the training process (the cpu preset's ``num_workers=0``) those 0.45 ms are ~7 % of a
training step's time per pair; 'none' avoids them. Storing a frame shared by consecutive kept pairs once would
save another ~7 % at the train fraction (15 % of train pairs share their first frame with the pair before) and
is not done: a pair would no longer be a self-contained group of members.

Shards are written to a unique temporary file (``mapless.atomic``), fsynced, then renamed to ``shard-{k:05d}.tar``:
a shard file is complete or absent.

**Manifest** ``{root}/{split}/manifest.json``, rewritten atomically after every shard: format and version, the pair
stream version (``STREAM_VERSION``), split, seed, requested ``num_pairs``, ``pairs_per_shard``, the whole
``Config.to_dict()``, the layout (shapes, dtypes, depth scale, compression, member names), software versions, one
entry per finished shard (name, index, pairs, counts per action, sha256, bytes, episodes and non-STOP steps run,
houses used) and totals (pairs, counts, bytes, bytes per pair). A dataset matches a config when the
``DATA_FIELDS`` of both agree apart from ``STORAGE_FIELDS`` (the fields that change what a pair is; the VO model,
training, preset name and compression may differ). Format version 1 manifests (no compression, no stream version:
stream version 1) are read as they are: their pairs are the pairs of stream version 2.

**Collection** (``collect``) is resumable: a listed shard whose file has the listed size and sha256 is kept; any
other shard (unlisted, a left-over temporary file, a file without entry because the process died between rename and
manifest update, a damaged file) is regenerated from scratch, which by determinism gives the bytes an
uninterrupted run would have written: no pair is lost or duplicated. A collection that would need new shards is
refused (PairDataError naming the folder and both values) when its manifest has another stream version or
compression than this code and config would write, rather than mixed; a complete one is left as it is. Whole
shards go to ``workers`` spawned processes (no GL context is created in the parent); ``workers=0`` runs in this
process.

**Storage** without compression (``bytes_per_pair``, exact for procedural scene ids; ``storage_table``), uint16
depth at camera size (with the default depth compression a cpu pair takes 109 KB, measured, above):

==========  ========  ===============  ================  =============
preset      frames    bytes per pair   GB per 1M pairs   shard
==========  ========  ===============  ================  =============
tiny        64x64     46,080           46.1              20 pairs, 0.9 MB
cpu         160x90    148,480          148.5             1000 pairs, 148 MB
paper       640x360   2,309,120        2,309             250 pairs, 577 MB
==========  ========  ===============  ================  =============

The paper's code stored 1.63M pairs in 592 GB (363 KB per pair); 1.63M pairs here take 242 GB at cpu size
uncompressed (178 GB with depth compression) and 3.76 TB at paper size (camera resolution, not the VO input's
180x320, which would be a quarter).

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
import zlib
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from mapless import __version__
from mapless.atomic import TEMP_PREFIX, atomic_file, atomic_write_text, fsync_dir
from mapless.config import CPU, PAPER, TINY, Config
from mapless.names import SPLITS
from mapless.errors import MaplessError
from mapless.plain import config_differences, plain
from mapless.run_control import exit_with_parent
from mapless.vo.pairs import (
    ACTION_NAMES,
    PairDataError,
    PairRecord,
    StreamStats,
    decode_depth,
    depth_scale,
    encode_depth,
    offline_stream,
    pair_stream,
)

FORMAT = "mapless-vo-pairs"
FORMAT_VERSION = 2
"""2: layout names its compression and member names (1: plain .npy members, read as compression 'none')."""
READABLE_VERSIONS = (1, 2)
MANIFEST = "manifest.json"

STREAM_VERSION = 2
"""Version of the pair streams (``mapless.vo.pairs``) a manifest's shards were cut from: 1 rendered every step
(manifests without the field), 2 renders only the frames of kept steps and yields the same pairs as 1 for a seed
(tests/test_vo_data.py). Bump it when trajectories, keep draws or frame noise change: ``collect`` refuses to add
shards to a collection of another stream version."""

GZIP_LEVEL = 6
"""zlib level of ``.npy.gz`` members (1 makes depth members 10 % larger, 9 is no smaller)."""

DATA_FIELDS = ("agent", "motion", "actuation", "camera", "sensor_noise", "navgrid", "task", "episodes", "houses",
               "vo_data")
"""The ``Config`` fields that determine what a pair is; a dataset and a config match when these agree."""

STORAGE_FIELDS = ("vo_data.compression",)
"""Dotted fields under ``DATA_FIELDS`` that change how pairs are stored, not what they are (ignored by
``check_config``; a resumed collection must keep them)."""

FRAME_MEMBERS = ("rgb_t", "depth_t", "rgb_t1", "depth_t1")
"""The .npy members of a pair, in tar order; the .json member follows."""

COMPRESSED = {"none": (), "depth": ("depth_t", "depth_t1"), "all": FRAME_MEMBERS}
"""The frame members each ``VODataConfig.compression`` gzips."""

TAR_BLOCK = 512
TAR_RECORD = 20 * TAR_BLOCK
"""Tar block and record sizes: a member is a header block plus its data padded to blocks; an archive ends with two
zero blocks, padded to a whole record."""


# ---------------------------------------------------------------------------------------------- sizes
def _npy_bytes(shape: tuple[int, ...], dtype: type) -> int:
    buf = io.BytesIO()
    np.save(buf, np.zeros(shape, dtype=dtype))
    return buf.tell()


def _member_bytes(size: int) -> int:
    return TAR_BLOCK + math.ceil(size / TAR_BLOCK) * TAR_BLOCK


def bytes_per_pair(config: Config) -> int:
    """Bytes one uncompressed pair (compression 'none') takes in a shard at the config's camera size and depth
    encoding (tar headers and padding included; exact while the JSON metadata fits one 512-byte block, as it does
    for procedural scene ids). Compressed pairs take a data-dependent amount less (module docstring)."""
    h, w = config.camera.height, config.camera.width
    depth_dtype = np.uint16 if config.vo_data.depth_encoding == "uint16" else np.float32
    rgb = _member_bytes(_npy_bytes((h, w, 3), np.uint8))
    depth = _member_bytes(_npy_bytes((h, w, 1), depth_dtype))
    return 2 * (rgb + depth) + _member_bytes(TAR_BLOCK)


def shard_bytes(config: Config, pairs: int) -> int:
    """Size of an uncompressed shard of ``pairs`` pairs: the members, two zero blocks, padded to a 10240-byte
    record."""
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


def member_names(compression: str) -> list[str]:
    """The member suffixes of a pair in tar order (``{key}.{suffix}``): '.npy' frames, '.npy.gz' where
    ``compression`` gzips them, then 'json'."""
    return [f"{part}.npy.gz" if part in COMPRESSED[compression] else f"{part}.npy" for part in FRAME_MEMBERS] + ["json"]


def _layout_compression(layout: dict[str, Any], path: Path) -> str:
    """The compression of a manifest layout ('none' for format version 1, which has none)."""
    compression = layout.get("compression", "none")
    if compression not in COMPRESSED:
        raise PairDataError(f"{path}: unknown compression {compression!r} in the layout")
    return compression


def _record_members(record: PairRecord, encoding: str, scale: float, compression: str) -> list[tuple[str, bytes]]:
    frames = {
        "rgb_t": record.rgb_t, "depth_t": encode_depth(record.depth_t, encoding, scale),
        "rgb_t1": record.rgb_t1, "depth_t1": encode_depth(record.depth_t1, encoding, scale),
    }
    meta = {"action": record.action, "egomotion": [float(v) for v in record.egomotion],
            "scene_id": record.scene_id, "episode_id": record.episode_id, "step": record.step}
    gzipped = COMPRESSED[compression]
    members = [(f"{record.key}.{name}", zlib.compress(_npy(frames[part]), GZIP_LEVEL, wbits=31) if part in gzipped
                else _npy(frames[part])) for part, name in zip(FRAME_MEMBERS, member_names(compression))]
    members.append((f"{record.key}.json", json.dumps(meta, sort_keys=True).encode()))
    return members


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def write_shard(
    directory: str | Path, config: Config, split: str, seed: int, index: int, pairs: int
) -> dict[str, Any]:
    """Generate shard ``index`` (its first ``pairs`` pairs) into ``directory`` atomically; its manifest entry."""
    directory = Path(directory)
    stream, name = offline_stream(seed, split, index)
    path = directory / shard_name(index)
    encoding, scale, compression = config.vo_data.depth_encoding, depth_scale(config), config.vo_data.compression
    stats = StreamStats()
    counts = {n: 0 for n in ACTION_NAMES.values()}
    with contextlib.closing(pair_stream(config, split, stream, name, stats)) as records, atomic_file(path) as f:
        with tarfile.open(fileobj=f, mode="w", format=tarfile.USTAR_FORMAT) as tar:
            for record in itertools.islice(records, pairs):
                for member, data in _record_members(record, encoding, scale, compression):
                    _tar_member(tar, member, data)
                counts[ACTION_NAMES[record.action]] += 1
    fsync_dir(directory)
    return {
        "name": path.name, "index": index, "pairs": pairs, "counts": counts, "sha256": _sha256(path),
        "bytes": path.stat().st_size, "episodes": stats.episodes, "steps": stats.steps, "houses": stats.houses,
        "skipped_houses": stats.skipped_houses,
    }


# ------------------------------------------------------------------------------------------------ manifest
def data_config(config: Config | dict[str, Any]) -> dict[str, Any]:
    """The ``DATA_FIELDS`` of a config (or of a ``Config.to_dict()``), JSON-normalized."""
    full = config.to_dict() if isinstance(config, Config) else config
    return plain({k: full.get(k) for k in DATA_FIELDS})


def _layout(config: Config) -> dict[str, Any]:
    h, w = config.camera.height, config.camera.width
    depth_dtype = "uint16" if config.vo_data.depth_encoding == "uint16" else "float32"
    return {"rgb": {"shape": [h, w, 3], "dtype": "uint8"}, "depth": {"shape": [h, w, 1], "dtype": depth_dtype},
            "depth_scale": depth_scale(config), "compression": config.vo_data.compression,
            "members": member_names(config.vo_data.compression), "uncompressed_bytes_per_pair": bytes_per_pair(config)}


def _versions() -> dict[str, str]:
    import torch  # here, not at the top: a spawned collection worker never needs it (~1.4 s less per worker)

    return {"mapless": __version__, "numpy": np.__version__, "torch": torch.__version__,
            "python": sys.version.split()[0], "zlib": zlib.ZLIB_RUNTIME_VERSION}


def _new_manifest(split: str, num_pairs: int, config: Config, seed: int) -> dict[str, Any]:
    return {"format": FORMAT, "version": FORMAT_VERSION, "stream_version": STREAM_VERSION, "split": split,
            "seed": seed, "num_pairs": num_pairs,
            "pairs_per_shard": config.vo_data.pairs_per_shard, "config": plain(config.to_dict()),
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
    atomic_write_text(directory / MANIFEST, json.dumps(_with_totals(manifest), indent=1))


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
    if manifest.get("version") not in READABLE_VERSIONS:
        raise PairDataError(f"{path}: format version {manifest.get('version')!r}, this mapless reads "
                            f"{' and '.join(map(str, READABLE_VERSIONS))}")
    for key in ("split", "seed", "num_pairs", "config", "layout", "shards"):
        if key not in manifest:
            raise PairDataError(f"{path}: no {key!r}")
    for i, entry in enumerate(manifest["shards"]):
        if not isinstance(entry, dict) or any(k not in entry for k in ("name", "index", "pairs", "sha256", "bytes")):
            raise PairDataError(f"{path}: shard entry {i} lacks name, index, pairs, sha256 or bytes")
    _layout_compression(manifest["layout"], path)
    return manifest


def stream_version(manifest: dict[str, Any]) -> int:
    """The pair stream version a manifest's shards come from (1 where the manifest predates the field)."""
    return manifest.get("stream_version", 1)


def check_config(manifest: dict[str, Any], config: Config, path: str | Path) -> None:
    """PairDataError naming ``path`` and the differing fields unless the manifest's ``DATA_FIELDS`` match."""
    diffs = config_differences(data_config(manifest["config"]), data_config(config), STORAGE_FIELDS,
                               saved_name="in the manifest", current_name="requested")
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


def _check_appendable(directory: Path, manifest: dict[str, Any], config: Config) -> None:
    """PairDataError naming ``directory`` unless shards this code writes with ``config`` may join the collection
    of ``manifest``: the same pair stream version and compression (a mixed collection would hold two streams or two
    member layouts)."""
    found = stream_version(manifest)
    if found != STREAM_VERSION:
        raise PairDataError(f"{directory}: a collection of pair stream version {found} (written by an older mapless); "
                            f"this mapless writes stream version {STREAM_VERSION} and does not mix them: collect "
                            "into another directory")
    compression = _layout_compression(manifest["layout"], directory / MANIFEST)
    if compression != config.vo_data.compression:
        raise PairDataError(f"{directory}: shards stored with compression {compression!r}, asked for "
                            f"{config.vo_data.compression!r}; resume with compression {compression!r} or collect "
                            "into another directory")


def _init_worker() -> None:
    os.environ.setdefault("LP_NUM_THREADS", "0")  # one single-threaded rasterizer per worker process
    exit_with_parent()  # a collect killed mid-shard takes its workers with it (they would finish and hang)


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
    PairDataError naming its manifest; one that needs new shards but was written with another stream version or
    compression raises PairDataError naming the folder, before anything is written. Progress goes to stderr.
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
        for stale in directory.glob(f"{TEMP_PREFIX}*"):  # left by a killed writer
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
        done = {e["index"] for e in kept}
        jobs = [(k, pairs) for k, pairs in wanted.items() if k not in done]
        if jobs:
            _check_appendable(directory, manifest, config)
        manifest["shards"] = kept
        _write_manifest(directory, manifest)
        with tqdm(total=num_pairs, initial=sum(e["pairs"] for e in kept), unit="pair", desc=f"collect {split}",
                  file=sys.stderr, disable=not progress) as bar:
            for entry in _run_shards(directory, config, split, seed, jobs, workers):
                manifest["shards"].append(entry)
                _write_manifest(directory, manifest)
                bar.update(entry["pairs"])
    return manifest


# --------------------------------------------------------------------------------------------------- reading
def split_manifest(root: str | Path, split: str, config: Config | None,
                   unfinished: bool = False) -> tuple[Path, dict[str, Any]]:
    """The folder and manifest of ``root/split``, checked against ``config``; PairDataError naming the manifest for
    another split or data config, or (unless ``unfinished``) a collection still short of its pairs."""
    directory = Path(root) / split
    manifest = load_manifest(directory)
    path = directory / MANIFEST
    if manifest["split"] != split:
        raise PairDataError(f"{path}: holds split {manifest['split']!r}, not {split!r}")
    if config is not None:
        check_config(manifest, config, path)
    pairs = sum(e["pairs"] for e in manifest["shards"])
    if pairs != manifest["num_pairs"] and not unfinished:
        raise PairDataError(f"{path}: unfinished collection ({pairs} of {manifest['num_pairs']} pairs); rerun "
                            "collect to finish it")
    return directory, manifest


def check_shard_size(directory: Path, entry: dict[str, Any]) -> Path:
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


def _gunzip(data: bytes, path: Path, member: str) -> bytes:
    try:
        return zlib.decompress(data, wbits=31)
    except zlib.error as err:
        raise PairDataError(f"{path}: member {member} is not valid gzip ({err})") from err


def _decode_pair(key: str, parts: dict[str, bytes], path: Path, layout: dict[str, Any]) -> PairRecord:
    names = member_names(_layout_compression(layout, path))
    if set(parts) != set(names):
        raise PairDataError(f"{path}: pair {key} has members {sorted(parts)}, expected {sorted(names)}")
    frames = {}
    for part, name in zip(FRAME_MEMBERS, names):
        spec = layout["rgb"] if part.startswith("rgb") else layout["depth"]
        data = _gunzip(parts[name], path, f"{key}.{name}") if name.endswith(".gz") else parts[name]
        frames[part] = _load_array(data, path, f"{key}.{name}", spec)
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
    path = check_shard_size(directory, entry)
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
