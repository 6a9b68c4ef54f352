"""Suite-wide settings: prepared scenes are cached in one temporary folder for the session (the library's default
is the user's cache folder, which tests must not write to), so houses several tests load are prepared once; the
``one_thread`` fixture runs a test on one torch thread."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _session_scene_cache(tmp_path_factory):
    previous = os.environ.get("MAPLESS_SCENE_CACHE")
    os.environ["MAPLESS_SCENE_CACHE"] = str(tmp_path_factory.mktemp("scene_cache"))
    yield
    if previous is None:
        os.environ.pop("MAPLESS_SCENE_CACHE", None)
    else:
        os.environ["MAPLESS_SCENE_CACHE"] = previous


@pytest.fixture
def one_thread():
    """One torch thread for the test (as ``mapless eval`` runs, and each of 2 eval workers on 2 cores: float sums,
    hence recorded values, differ across thread counts); the suite's own thread count is restored after."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
