"""SIGINT / SIGTERM as a stop request: ``StopRequest`` records the first signal and raises on the second, installs
nothing off the main thread, and restores the handlers; the training CLIs exit 128 + the signal number. (The
training loops' checkpoint-and-resume on a signal is tested in test_vo_train.py and test_policy_train.py.)"""

from __future__ import annotations

import os
import signal
import threading

import pytest

from mapless.run_control import StopRequest
from mapless.cli import _signal_exit


def test_first_signal_is_recorded_second_raises_and_handlers_come_back():
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with StopRequest() as stop:
        assert not stop.requested() and stop.signal_name is None
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested() and stop.signal_name == "SIGTERM"
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_outside_the_main_thread_it_installs_nothing():
    seen = {}

    def worker():
        with StopRequest() as stop:
            seen["handler"] = signal.getsignal(signal.SIGTERM)
            seen["requested"] = stop.requested()

    before = signal.getsignal(signal.SIGTERM)
    thread = threading.Thread(target=worker)
    thread.start()
    thread.join()
    assert seen == {"handler": before, "requested": False}


def test_cli_exit_code_is_128_plus_the_signal(capsys):
    assert _signal_exit("vo train", {"signal": None}) == 0
    assert _signal_exit("vo train", {"signal": "SIGTERM", "last_checkpoint": "out/last.pt"}) == 128 + 15
    assert _signal_exit("policy train", {"signal": "SIGINT", "last_checkpoint": "x"}) == 128 + 2
    assert "out/last.pt" in capsys.readouterr().err


_GROUP_KILL_SCRIPT = r"""
import json, sys
from dataclasses import replace
import numpy as np
from mapless.config import TINY
from mapless.vo.train import train

rng = np.random.default_rng(0)
pairs = []
for i in range(64):
    rgb = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    depth = rng.random((64, 64, 1), dtype=np.float32)
    pairs.append(dict(rgb_t=rgb, depth_t=depth, rgb_t1=rgb, depth_t1=depth, action=1 + i % 3,
                      egomotion=np.zeros(4, np.float32)))
config = replace(TINY, vo_train=replace(TINY.vo_train, batch_size=8, num_workers=1, log_every=1,
                                        checkpoint_every=10_000))
summary = train(config, pairs, pairs[:8], sys.argv[1], epochs=10_000, progress=False)
print(json.dumps({"signal": summary["signal"], "step": summary["step"], "interrupted": summary["interrupted"]}))
"""


@pytest.mark.slow
def test_sigterm_to_the_process_group_checkpoints_despite_dataloader_workers(tmp_path):
    """``kill -TERM -PGID`` (or Ctrl-C in a terminal) reaches the trainer and its spawned DataLoader worker alike:
    the worker must leave it to the trainer, which checkpoints and exits cleanly instead of failing on a dead
    worker."""
    import json
    import subprocess
    import sys
    import time

    from mapless.vo.model import read_vo_checkpoint as read_checkpoint

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", _GROUP_KILL_SCRIPT, str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        log = out / "log.jsonl"
        while not (log.exists() and '"event": "train"' in log.read_text()):
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "training never started"
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["signal"] == "SIGTERM" and summary["interrupted"]
    assert read_checkpoint(out / "last.pt")["step"] == summary["step"] >= 1


_ORPHAN_SCRIPT = r"""
import os, time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from mapless.vo.shards import _init_worker

with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn"), initializer=_init_worker) as pool:
    print(pool.submit(os.getpid).result(), flush=True)
    pool.submit(time.sleep, 120).result()
"""


def _running(pid: int) -> bool:
    """The process exists and is not a zombie waiting to be reaped."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_a_killed_collect_takes_its_workers_with_it():
    """``vo collect``'s pool workers only read their queue between shards, so a parent killed mid-shard (SIGTERM,
    SIGKILL) used to leave them computing on as orphans; ``exit_with_parent`` ends them within its poll."""
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT], stdout=subprocess.PIPE, text=True)
    worker = None
    try:
        worker = int(proc.stdout.readline())
        assert _running(worker)
        proc.kill()
        proc.wait(timeout=30)
        deadline = time.monotonic() + 10
        while _running(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _running(worker), "the worker outlived its killed parent"
    finally:
        if proc.poll() is None:
            proc.kill()
        if worker is not None and _running(worker):
            os.kill(worker, signal.SIGKILL)
