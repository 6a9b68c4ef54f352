"""VO training throughput: the real data pipelines (static shards, online rendering) against the same model on
in-memory tensors, in one run.

For one preset, ``VOModel(config.vo)`` and Adam (``config.vo_train.lr``) run ``steps`` training steps per timed run
(forward, MSE loss, backward, optimizer step; batch ``config.vo_train.batch_size``; no augmentation, the same step
in every mode) fed by:

* ``in_memory``: batches already collated by ``collate_pairs`` and held in RAM (the upper bound: no loading, no
  decoding, no collation in the timed loop);
* ``static``: a DataLoader over ``PairShardDataset`` (sha256-verified shards) and ``collate_pairs``, as
  ``mapless.vo.train.make_loader`` builds it, with the preset's ``vo_train.num_workers`` (what ``mapless vo train``
  runs; 0 for ``cpu``: read in the training process); ``static_workers``: the same with ``num_workers`` spawned
  workers. On 2 cores a worker process costs more than it saves: it preempts one of the two threads of every
  parallel op of the step, which then waits for it. Without ``data_dir`` a train split of ``batch_size x
  (WARMUP_STEPS + steps x repeats)`` pairs is collected into a temporary directory first (the pairs the in-memory
  mode also uses), so no timed run crosses an epoch boundary;
* ``online``: ``OnlinePairDataset`` (endless) through ``online_loader`` with ``num_workers`` spawned workers;
* ``read``: the ``static`` loader alone, no model: samples/s of reading, verifying, decoding (gunzipping the
  ``.npy.gz`` members of a compressed split, ``layout.compression`` in the result) and collating, the rate the
  shards can feed training at. Where it is far above ``in_memory`` the decoding costs training little.

Each mode gets its own loader, built and warmed up by ``WARMUP_STEPS`` untimed steps (worker start-up, GL context,
first shuffle-buffer fill and first-use allocations are **excluded**), then its ``repeats`` timed runs back to back;
the loader's workers are shut down before the next mode starts, so no mode's workers compete with another's timing.
Both pipelines use a shuffle buffer of ``shuffle_buffer`` pairs (default: one batch; the training defaults of
1000 / 256 would, on a benchmark-sized split, read everything during warm-up and time only the buffer's drain).
Figures are samples (pairs) per second, medians of the runs, all runs reported, and the ratios pipeline /
in-memory (target: >= 0.9 for static and online).

``bench_vo`` is the single entry point (the CLI prints ``json.dumps`` of its result); progress goes to stderr.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from mapless import __version__
from mapless.config import Config, get_preset
from mapless.vo.batching import collate_pairs, make_loader
from mapless.vo.datasets import InMemoryPairs, OnlinePairDataset, PairShardDataset, online_loader
from mapless.vo.model import VOModel
from mapless.vo.shards import collect

WARMUP_STEPS = 2
"""Untimed training steps per mode before its timed runs."""


def bench_vo(
    preset: str = "cpu",
    data_dir: str | Path | None = None,
    steps: int = 20,
    repeats: int = 3,
    num_workers: int = 2,
    *,
    shuffle_buffer: int | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Benchmark VO training throughput of ``preset`` per data source (module docstring) and return one
    JSON-serialisable dict: machine and version facts, arguments, batch size, torch threads, per mode the samples/s
    median and all runs, the ratios static / in-memory and online / in-memory, and the config. ``data_dir`` holds a
    collected ``train`` split (of this preset's data config) with at least ``batch_size x (WARMUP_STEPS + steps x
    repeats)`` pairs; None collects one into a temporary directory. Raises ValueError on a count < 1 (workers < 0)."""
    if steps < 1 or repeats < 1 or num_workers < 0:
        raise ValueError(f"steps={steps}, repeats={repeats}, num_workers={num_workers}: steps and repeats must be "
                         ">= 1, num_workers >= 0")
    config = get_preset(preset)
    batch = config.vo_train.batch_size
    buffer = batch if shuffle_buffer is None else shuffle_buffer
    needed = batch * (WARMUP_STEPS + steps * repeats)
    collate = partial(collate_pairs, modalities=config.vo.modalities,
                      size=(config.vo.input_height, config.vo.input_width))
    with tempfile.TemporaryDirectory(prefix="bench_vo-") as tmp:
        root = Path(data_dir) if data_dir is not None else Path(tmp)
        if data_dir is None:
            _log(f"[bench_vo] {preset}: collecting {needed} train pairs into {root}")
            collect(root, "train", needed, config, seed=seed, workers=max(num_workers, 1), progress=False)
        shards = PairShardDataset(root, "train", config=config, shuffle_buffer=buffer, seed=seed)
        if shards.num_pairs < needed:
            raise ValueError(f"{root}/train holds {shards.num_pairs} pairs; {needed} needed "
                             f"(batch {batch} x ({WARMUP_STEPS} + {steps} x {repeats}))")

        _log(f"[bench_vo] {preset}: in-memory ({repeats} x {steps} steps, batch {batch})")
        memory = InMemoryPairs(root, "train", config=config)
        batches = [collate([memory[j] for j in range(i, i + batch)]) for i in range(0, needed, batch)]
        del memory
        in_memory = _measure(config, iter(batches), steps, repeats, seed)
        del batches

        static_workers = config.vo_train.num_workers
        _log(f"[bench_vo] {preset}: static shards as vo train reads them, {static_workers} workers "
             f"({repeats} x {steps} steps)")
        static = _measure(config, iter(make_loader(shards, batch, collate, static_workers, None, seed)), steps,
                          repeats, seed)
        _log(f"[bench_vo] {preset}: static shards, {num_workers} workers ({repeats} x {steps} steps)")
        static_n = _measure(config, iter(make_loader(shards, batch, collate, num_workers, None, seed)), steps,
                            repeats, seed)
        _log(f"[bench_vo] {preset}: reading the shards alone, {static_workers} workers ({repeats} x {steps} batches)")
        read = _measure_reading(iter(make_loader(shards, batch, collate, static_workers, None, seed)), steps, repeats)
        compression = shards.manifest["layout"].get("compression", "none")

    _log(f"[bench_vo] {preset}: online, {num_workers} spawned workers ({repeats} x {steps} steps)")
    online_data = OnlinePairDataset(config, "train", seed, shuffle_buffer=buffer)
    online = _measure(config, iter(online_loader(online_data, batch, num_workers, collate_fn=collate)), steps,
                      repeats, seed)

    return {
        "mapless_version": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)),
        "torch_threads": torch.get_num_threads(),
        "preset": preset,
        "batch_size": batch,
        "steps": steps,
        "repeats": repeats,
        "warmup_steps": WARMUP_STEPS,
        "warmup_excluded": True,
        "num_workers": num_workers,
        "shuffle_buffer": buffer,
        "data_dir": str(data_dir) if data_dir is not None else None,
        "seed": seed,
        "in_memory_samples_per_s": in_memory,
        "static_num_workers": static_workers,
        "static_samples_per_s": static,
        "static_workers_samples_per_s": static_n,
        "online_samples_per_s": online,
        "read_samples_per_s": read,
        "compression": compression,
        "ratio_static_to_in_memory": static["median"] / in_memory["median"],
        "ratio_static_workers_to_in_memory": static_n["median"] / in_memory["median"],
        "ratio_online_to_in_memory": online["median"] / in_memory["median"],
        "target_ratio": 0.9,
        "config": config.to_dict(),
    }


def _measure(config: Config, batches: Iterator, steps: int, repeats: int, seed: int) -> dict[str, Any]:
    """Warm-up then ``repeats`` timed runs of ``steps`` training steps on a fresh model fed from ``batches``; the
    iterator (and its workers) is dropped at the end."""
    torch.manual_seed(seed)
    model = VOModel.from_config(config)
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.vo_train.lr)

    def run(n: int) -> float:
        samples = 0
        start = time.perf_counter()
        for _ in range(n):
            pair, action, egomotion = next(batches)
            loss = F.mse_loss(model(pair, action), egomotion)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            samples += pair.shape[0]
        return samples / (time.perf_counter() - start)

    run(WARMUP_STEPS)
    runs = [run(steps) for _ in range(repeats)]
    del batches  # shuts a DataLoader iterator's workers down
    return {"median": statistics.median(runs), "runs": runs}


def _measure_reading(batches: Iterator, steps: int, repeats: int) -> dict[str, Any]:
    """Samples/s of drawing batches alone (no model): ``WARMUP_STEPS`` untimed, then ``repeats`` timed runs of
    ``steps`` batches; median and all runs."""
    def run(n: int) -> float:
        samples = 0
        start = time.perf_counter()
        for _ in range(n):
            samples += next(batches)[0].shape[0]
        return samples / (time.perf_counter() - start)

    run(WARMUP_STEPS)
    runs = [run(steps) for _ in range(repeats)]
    return {"median": statistics.median(runs), "runs": runs}


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)
