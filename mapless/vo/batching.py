"""Batching VO pairs: sample dicts -> the model's (pair, action, egomotion) tensors, and the DataLoaders that read
them (map-style data in a seeded per-epoch order, iterable data as it streams).

Samples are dicts ``{'rgb_t' (H, W, 3) uint8, 'depth_t' (H, W, 1) float32, 'rgb_t1', 'depth_t1', 'action' (env id
1..3), 'egomotion' (4,) float32, ...}`` (numpy or torch), as every dataset of ``mapless.vo.datasets`` yields.
Training (``mapless.vo.train``), evaluation (``mapless.vo.metrics``) and the benchmarks share this code.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

import torch
from torch.utils.data import DataLoader, DistributedSampler, IterableDataset

from mapless.run_control import leave_stop_signals_to_parent
from mapless.vo.model import stack_pair, vo_action

_MODALITY_SENSORS = {"rgbd": ("rgb", "depth"), "depth": ("depth",), "rgb": ("rgb",)}



def collate_pairs(
    samples: Sequence[Mapping[str, Any]], modalities: str, size: tuple[int, int] | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Batch sample dicts into ``(pair, action, egomotion)``.

    ``pair``: (B, C, H, W) float32 from ``stack_pair`` (channels in ``pair_channels(modalities)`` order, resized to
    ``size = (height, width)`` if given); ``action``: (B,) int64 VO index 0..2 (``vo_action`` of the env id);
    ``egomotion``: (B, 4) float32 (dx, dy, dz, dyaw), metres and radians. Depth given as (H, W) gets its channel.
    """
    if not samples:
        raise ValueError("collate_pairs needs at least one sample")
    if modalities not in _MODALITY_SENSORS:
        raise ValueError(f"unknown VO modalities {modalities!r}; expected one of {', '.join(_MODALITY_SENSORS)}")
    frames = []
    for frame in ("t", "t1"):
        obs = {}
        for sensor in _MODALITY_SENSORS[modalities]:
            key = f"{sensor}_{frame}"
            if key not in samples[0]:
                raise ValueError(f"VO sample lacks {key!r} (modalities {modalities!r}); it has {sorted(samples[0])}")
            arrays = [torch.as_tensor(s[key]) for s in samples]
            obs[sensor] = torch.stack([x.unsqueeze(-1) if sensor == "depth" and x.ndim == 2 else x for x in arrays])
        frames.append(obs)
    pair = stack_pair(frames[0], frames[1], modalities, size)
    action = vo_action(torch.as_tensor([int(s["action"]) for s in samples], dtype=torch.int64))
    egomotion = torch.stack([torch.as_tensor(s["egomotion"], dtype=torch.float32) for s in samples])
    if egomotion.shape != (len(samples), 4):
        raise ValueError(f"VO egomotion must be (4,) per sample, got batch shape {tuple(egomotion.shape)}")
    return pair, action, egomotion


def split_pair(pair: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, C, H, W) stacked pair -> frames t and t+1, (B, C/2, H, W) each (frame t fills the first half)."""
    half = pair.shape[1] // 2
    return pair[:, :half], pair[:, half:]


def is_map_style(data: Any) -> bool:
    return not isinstance(data, IterableDataset) and hasattr(data, "__len__") and hasattr(data, "__getitem__")


class _IterableView(IterableDataset):
    """A plain re-iterable of samples as an IterableDataset (DataLoader takes anything else for map-style)."""

    def __init__(self, data: Iterable[Mapping[str, Any]]) -> None:
        self.data = data

    def __iter__(self) -> Iterator[Mapping[str, Any]]:
        return iter(self.data)


def make_loader(data: Any, batch_size: int, collate: Any, num_workers: int, indices: Sequence[int] | None,
            seed: int) -> DataLoader:
    """DataLoader over ``indices`` of map-style ``data`` (or over iterable ``data``), with its own generator so
    that making an iterator never draws from the global torch RNG."""
    generator = torch.Generator().manual_seed(seed)
    # Spawned workers: a worker forked from a process with a GL context hangs (online data renders in workers).
    # They leave Ctrl-C / SIGTERM of the process group to this process (checkpoint first, then shut them down).
    context = ({"multiprocessing_context": "spawn", "worker_init_fn": leave_stop_signals_to_parent}
               if num_workers > 0 else {})
    if is_map_style(data):
        return DataLoader(data, batch_size=batch_size, sampler=indices, collate_fn=collate,
                          num_workers=num_workers, generator=generator, **context)
    dataset = data if isinstance(data, IterableDataset) else _IterableView(data)
    return DataLoader(dataset, batch_size=batch_size, collate_fn=collate, num_workers=num_workers, generator=generator,
                      **context)


def epoch_indices(length: int, seed: int, epoch: int, rank: int, world_size: int) -> list[int]:
    """The map-style sample indices rank ``rank`` trains on in ``epoch``, in order: ``DistributedSampler``'s
    seeded shuffle (same permutation on every rank, disjoint strided shards, the last padded by repeats)."""
    sampler = DistributedSampler(range(length), num_replicas=world_size, rank=rank, shuffle=True, seed=seed)
    sampler.set_epoch(epoch)
    return list(sampler)


def epoch_batches(data: Any, tc: Any, collate: Any, epoch: int, skip: int, rank: int,
                   world_size: int) -> tuple[Iterator, int | None]:
    """Batches of ``epoch`` after the first ``skip`` consumed ones, and the epoch's batch count: known for map-style
    data, and for an iterable with an integer ``num_pairs`` (what it yields per epoch, as ``PairShardDataset``) read
    in this process by one rank (workers batch their own share, and ranks stop an epoch together, so then None)."""
    loader_seed = tc.seed * 1_000_003 + epoch
    if is_map_style(data):
        indices = epoch_indices(len(data), tc.seed, epoch, rank, world_size)
        loader = make_loader(data, tc.batch_size, collate, tc.num_workers, indices[skip * tc.batch_size:], loader_seed)
        return iter(loader), math.ceil(len(indices) / tc.batch_size)
    if not isinstance(data, IterableDataset) and iter(data) is data:
        raise ValueError("VO training data is a one-shot iterator; pass a re-iterable (list, Dataset, IterableDataset)")
    if hasattr(data, "set_epoch"):
        data.set_epoch(epoch)
    batches = iter(make_loader(data, tc.batch_size, collate, tc.num_workers, None, loader_seed))
    for _ in range(skip):
        if next(batches, None) is None:
            break
    count = getattr(data, "num_pairs", None)
    known = isinstance(count, int) and tc.num_workers == 0 and world_size == 1
    return batches, math.ceil(count / tc.batch_size) if known else None
