"""Run control shared by the training stages and their worker processes: stop requests on SIGINT / SIGTERM,
signal handling in workers, and a run's logs (JSON lines + TensorBoard).

Kept apart from checkpoint I/O (``mapless.checkpoint``) so that worker code (vector-env workers, DataLoader
workers) can import it without the checkpoint machinery, and without torch (imported where a collective or
TensorBoard needs it: an env worker that steps houses never loads it, ~1.4 s less per spawned worker).
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mapless.plain import json_safe

if TYPE_CHECKING:
    import torch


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
            import torch
            import torch.distributed as dist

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


def exit_with_parent(poll_s: float = 0.5) -> threading.Thread:
    """In a worker process whose pool does not watch its parent (a ``ProcessPoolExecutor`` worker works through
    its job before it next reads the queue): a daemon thread that ends this process (exit status 1) within
    ``poll_s`` of the parent's death, so a parent stopped by SIGTERM or SIGKILL leaves no orphan computing on.
    Whatever the worker was writing atomically is left unwritten; a temporary file may stay behind."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    thread = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    thread.start()
    return thread


class RunLog:
    """A training run's logs in ``out_dir``: JSON lines (``log.jsonl``, one strict-JSON object per event with its
    time) and TensorBoard events (``tb/``). ``enabled=False`` (ranks other than 0) writes nothing. ``append`` keeps
    the lines of the run being resumed, except those past its checkpoint: lines whose ``purge_key`` field ('update',
    'step') exceeds ``purge_step`` (logged after the checkpoint by a run killed before the next one; the resumed
    run logs them again) and a torn last line; TensorBoard drops its events past ``purge_step`` likewise."""

    def __init__(self, out_dir: Path, *, append: bool, purge_step: int, enabled: bool = True,
                 purge_key: str | None = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.file = self.writer = None
        if enabled:
            out_dir.mkdir(parents=True, exist_ok=True)
            if append and purge_key is not None:
                _purge_lines(out_dir / "log.jsonl", purge_key, purge_step)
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


def _purge_lines(path: Path, key: str, last: int) -> None:
    """Rewrite the JSON-lines log ``path`` (atomically) without the lines past ``last`` in ``key`` and without
    lines that do not parse (a write cut short by SIGKILL)."""
    from mapless.atomic import atomic_write_text

    if not path.exists():
        return
    kept = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            value = json.loads(line).get(key)
        except (ValueError, AttributeError):
            continue
        if not (isinstance(value, int | float) and value > last):
            kept.append(line)
    atomic_write_text(path, "".join(f"{line}\n" for line in kept))
