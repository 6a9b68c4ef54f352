"""Suite-wide settings: prepared scenes are cached in one temporary folder for the session (the library's default
is the user's cache folder, which tests must not write to), so houses several tests load are prepared once."""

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
