"""VO pair datasets for training and evaluation: shards streamed from disk, a whole split in memory, and pairs
rendered online.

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
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, IterableDataset, get_worker_info

from mapless.config import Config
from mapless.names import SPLITS
from mapless.distributed import rank_and_world
from mapless.errors import MaplessError
from mapless.run_control import leave_stop_signals_to_parent
from mapless.sim import renderer
from mapless.vo.pairs import PairRecord, online_stream, pair_stream
from mapless.vo.shards import MANIFEST, PairDataError, check_shard_size, read_shard, split_manifest

T = TypeVar("T")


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


def first_shards(shards: list[dict[str, Any]], max_pairs: int, manifest: Path,
                 collected_of: int | None = None) -> list[dict[str, Any]]:
    """The first of ``shards`` (sorted by index) that hold exactly ``max_pairs`` pairs; PairDataError naming
    ``manifest`` when that is not a whole number of shards or more than the split has. ``collected_of``: the
    collection is unfinished (its target is this many pairs) and only its leading run of shards 0, 1, 2, ... counts,
    so the selection is the same whatever the collection writes later."""
    if collected_of is not None:
        leading = []
        for index, entry in enumerate(shards):
            if entry["index"] != index:
                break
            leading.append(entry)
        collected = sum(e["pairs"] for e in leading)
        if max_pairs > collected:
            raise PairDataError(f"{manifest}: unfinished collection ({collected_of} pairs asked); its first "
                                f"{max_pairs} pairs are not all collected yet (shards 0-{len(leading) - 1}, "
                                f"{collected} pairs, are): rerun collect, or take fewer")
        shards = leading
    total = sum(e["pairs"] for e in shards)
    if max_pairs < 1 or max_pairs > total:
        raise PairDataError(f"{manifest}: cannot take the first {max_pairs} pairs of a split of {total}")
    kept, count = [], 0
    for entry in shards:
        if count >= max_pairs:
            break
        kept.append(entry)
        count += entry["pairs"]
    if count != max_pairs:
        below = count - kept[-1]["pairs"]
        hint = f"{below} or {count}" if below else str(count)
        raise PairDataError(f"{manifest}: the first {max_pairs} pairs end inside shard {kept[-1]['index']}; "
                            f"take whole shards ({hint} pairs)")
    return kept


def _worker() -> tuple[int, int]:
    info = get_worker_info()
    return (0, 1) if info is None else (info.id, info.num_workers)


class PairShardDataset(IterableDataset):
    """The pairs of ``root/split`` streamed from their shards (module docstring: assignment to ranks and workers,
    verification, samples). ``config`` (optional) must match the manifest's ``DATA_FIELDS``; ``set_epoch`` changes
    the shard order and the shuffle; ``num_pairs`` is what this rank yields per epoch. ``max_pairs`` keeps only the
    first shards (by index) holding that many pairs, a whole number of shards: a smaller dataset drawn from the
    same collection (the data-size rows of Table 1), also from a collection still being written (or stopped) once
    those shards are all there; without ``max_pairs`` an unfinished collection is refused."""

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
        max_pairs: int | None = None,
    ) -> None:
        if verify not in ("sha256", "size"):
            raise ValueError(f"verify={verify!r}; expected 'sha256' or 'size'")
        self.directory, self.manifest = split_manifest(root, split, config, unfinished=max_pairs is not None)
        self.rank, self.world_size = rank_and_world(rank, world_size)
        shards = sorted(self.manifest["shards"], key=lambda e: e["index"])
        if max_pairs is not None:
            unfinished = sum(e["pairs"] for e in shards) != self.manifest["num_pairs"]
            shards = first_shards(shards, max_pairs, self.directory / MANIFEST,
                                  self.manifest["num_pairs"] if unfinished else None)
        self.selected_pairs = sum(e["pairs"] for e in shards)
        if len(shards) < self.world_size:
            raise PairDataError(f"{self.directory / MANIFEST}: {len(shards)} shards cannot feed {self.world_size} "
                                "ranks; collect with smaller pairs_per_shard")
        self.shards = shards[self.rank :: self.world_size]
        for entry in self.shards:
            check_shard_size(self.directory, entry)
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
        """Pairs of the split (all ranks), or of its first ``max_pairs``."""
        return self.selected_pairs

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
        directory, manifest = split_manifest(root, split, config)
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
                                   "(mapless.vo.datasets.online_loader does)")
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
