"""SIGINT / SIGTERM as a stop request: ``StopRequest`` records the first signal and raises on the second, installs
nothing off the main thread, and restores the handlers; the training CLIs exit 128 + the signal number. (The
training loops' checkpoint-and-resume on a signal is tested in test_vo_train.py and test_policy_train.py.)"""

from __future__ import annotations

import os
import signal
import threading

import pytest

from mapless.checkpoint import StopRequest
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
