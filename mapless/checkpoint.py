"""Checkpoint files shared by the training stages (VO, policy): atomic writes, weights-only reads, RNG states and
config comparison.

A checkpoint is a plain dict of tensors and containers with a ``format`` string naming its kind. It is written to
``path.tmp``, fsynced and renamed over ``path``, so a crash leaves the old file or the new one, never a truncated
one; it is read on CPU with ``torch.load(weights_only=True)``, so a file holding pickled objects or code is refused.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import random
import signal
import sys
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from mapless.errors import MaplessError


class CheckpointError(MaplessError):
    """A checkpoint that cannot be read, is not of the expected kind, or does not belong to the run using it."""


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (tmp + fsync + ``os.replace``)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, fmt: str, required: Iterable[str], kind: str,
                    error: type[CheckpointError] = CheckpointError) -> dict[str, Any]:
    """The state dict at ``path``, loaded on CPU with ``weights_only=True``; raises ``error`` naming the file when it
    cannot be read, holds pickled code, is corrupt or truncated, is not of format ``fmt`` or lacks ``required``
    keys. ``kind`` names the checkpoint in messages ('VO', 'policy')."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except OSError as err:
        raise error(f"{path}: cannot read checkpoint: {err.strerror or err}") from err
    except pickle.UnpicklingError as err:
        raise error(
            f"{path}: not a weights-only checkpoint (it holds pickled objects or code, or is corrupt); refusing it"
        ) from err
    except (RuntimeError, EOFError, KeyError, ValueError) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise error(f"{path}: corrupt or truncated checkpoint ({reason})") from err
    if not isinstance(state, dict) or state.get("format") != fmt:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise error(f"{path}: not a mapless {kind} checkpoint (format {found!r}, expected {fmt!r})")
    missing = [key for key in required if key not in state]
    if missing:
        raise error(f"{path}: {kind} checkpoint lacks {', '.join(missing)}")
    return state


def save_weights_only(path: str | Path, state: Mapping[str, Any], fp16: bool = False) -> Path:
    """Write a shippable copy of a training checkpoint ``state`` to ``path`` (folders created, atomically): the same
    entries with the optimizer and RNG states emptied, and with ``fp16`` the model weights stored as float16."""
    small = dict(state)
    small.update(optimizer={}, rng=[])
    if fp16:
        small["model"] = half_weights(small["model"])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, small)
    return path


class StopRequest:
    """SIGINT (Ctrl-C) and SIGTERM (``kill``, a cluster's pre-emption) as a request to stop at the next safe point.

    Inside ``with StopRequest() as stop:`` (or between ``install()`` and ``restore()``) the first of these signals
    only records itself (``stop.signal_name``); the training loop polls ``stop.requested(world)`` after each step,
    writes its checkpoint and returns, so no step is lost. A second signal raises ``KeyboardInterrupt`` at once.
    Under DDP ``requested`` is a collective (a signal on any rank stops every rank at the same step). Outside the
    main thread, where Python cannot take signals, it installs nothing and never requests a stop. The previous
    handlers come back on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> StopRequest:
        """Take over SIGINT and SIGTERM (main thread only); idempotent."""
        if not self._previous and threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def restore(self) -> None:
        """Put the previous handlers back; idempotent."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def __enter__(self) -> StopRequest:
        return self.install()

    def __exit__(self, *exc: object) -> None:
        self.restore()

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        print(f"mapless: {signal.Signals(signum).name} received; checkpointing after this step "
              "(send it again to stop at once)", file=sys.stderr, flush=True)

    @property
    def signal_name(self) -> str | None:
        """'SIGINT' / 'SIGTERM' once one arrived on this process, else None."""
        return None if self.signum is None else signal.Signals(self.signum).name

    def requested(self, world_size: int = 1, device: torch.device | str = "cpu") -> bool:
        """Whether any rank has received a stop signal (a collective when ``world_size`` > 1)."""
        flag = self.signum is not None
        if world_size > 1:
            t = torch.tensor(float(flag), device=device)
            dist.all_reduce(t, op=dist.ReduceOp.MAX)
            flag = bool(t.item())
        return flag


def leave_stop_signals_to_parent(worker_id: int | None = None) -> None:
    """In a worker process (a DataLoader ``worker_init_fn``, a vector-env worker): ignore SIGINT and SIGTERM, which
    Ctrl-C or ``kill`` of the process group also deliver here, so that the parent's ``StopRequest`` finishes its
    step, checkpoints and shuts its workers down itself (a worker dying first would fail the parent's next read).
    A parent that dies instead still takes its workers with it (DataLoader and vector-env workers watch it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def half_weights(weights: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``weights`` with every float32/float64 tensor stored as float16 (half the bytes of a shipped checkpoint).
    ``load_state_dict`` copies them back into the model's float32 parameters; integer tensors are kept."""
    return {k: v.to(torch.float16) if v.is_floating_point() and v.dtype != torch.float16 else v
            for k, v in weights.items()}


def plain(value: Any) -> Any:
    """Tuples as lists, recursively, so configs from ``asdict`` and from ``torch.load`` compare alike."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def config_differences(saved: Mapping[str, Any], current: Mapping[str, Any], ignore: Iterable[str] = ()) -> list[str]:
    """Config entries that differ between a checkpoint and the run using it ('vo.encoder: ...'), skipping the
    dotted names in ``ignore`` and everything under them ('vo_train.epochs', 'policy')."""
    ignore = tuple(ignore)
    out: list[str] = []

    def walk(a: Any, b: Any, prefix: str) -> None:
        if any(prefix == i for i in ignore):
            return
        if isinstance(a, dict) and isinstance(b, dict):
            for key in sorted(set(a) | set(b)):
                walk(a.get(key, "<absent>"), b.get(key, "<absent>"), f"{prefix}.{key}" if prefix else key)
        elif plain(a) != plain(b) and not any(prefix == i or prefix.startswith(i + ".") for i in ignore):
            out.append(f"{prefix}: {a!r} in the checkpoint, {b!r} now")

    walk(dict(saved), dict(current), "")
    return out


def rng_state(generators: Mapping[str, torch.Generator] | None = None) -> dict[str, Any]:
    """This process's global RNG states (torch, CUDA, numpy, python ``random``) and those of ``generators``, in
    weights-only-loadable form."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)],
        "python": [version, list(internal), gauss],
        **{name: g.get_state() for name, g in (generators or {}).items()},
    }


def set_rng_state(state: Mapping[str, Any], generators: Mapping[str, torch.Generator] | None = None) -> None:
    """Restore what ``rng_state`` saved."""
    torch.set_rng_state(state["torch"])
    if torch.cuda.is_available() and state["cuda"]:
        torch.cuda.set_rng_state_all(state["cuda"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    for name, g in (generators or {}).items():
        g.set_state(state[name])


def json_safe(value: Any) -> Any:
    """NaN / inf -> None, recursively, so log lines are strict JSON."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def all_rng_states(world_size: int, generators: Mapping[str, torch.Generator] | None = None) -> list[dict[str, Any]]:
    """Every rank's ``rng_state`` in rank order (a collective when world_size > 1), for a checkpoint."""
    mine = rng_state(generators)
    if world_size == 1:
        return [mine]
    states: list[Any] = [None] * world_size
    dist.all_gather_object(states, mine)
    return states


class RunLog:
    """A training run's logs in ``out_dir``: JSON lines (``log.jsonl``, one strict-JSON object per event with its
    time) and TensorBoard events (``tb/``). ``enabled=False`` (ranks other than 0) writes nothing. ``append`` keeps
    the lines of the run being resumed; TensorBoard drops events past ``purge_step``."""

    def __init__(self, out_dir: Path, *, append: bool, purge_step: int, enabled: bool = True) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.file = self.writer = None
        if enabled:
            out_dir.mkdir(parents=True, exist_ok=True)
            self.file = open(out_dir / "log.jsonl", "a" if append else "w", encoding="utf-8")
            self.writer = SummaryWriter(str(out_dir / "tb"), purge_step=purge_step)

    def event(self, event: str, **fields: Any) -> None:
        """Append one JSON line ``{"event": event, "time": ..., **fields}``."""
        if self.file is not None:
            self.file.write(json.dumps(json_safe({"event": event, "time": time.time(), **fields})) + "\n")
            self.file.flush()

    def scalar(self, tag: str, value: float, step: int) -> None:
        """A TensorBoard scalar (finite values only)."""
        if self.writer is not None and math.isfinite(value):
            self.writer.add_scalar(tag, value, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.file is not None:
            self.file.close()
