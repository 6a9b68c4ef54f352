"""``gymnasium.make("mapless/PointNav-v2")``: registered by ``import mapless`` without loading torch or GL, builds
the preset's env from an episode source, passes Gymnasium's checker, and rejects bad arguments by name."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mapless  # noqa: F401  (registers the id)
from mapless.errors import MaplessError
from mapless.task.episodes import generate_split_episodes, save_episodes
from mapless.task.registration import ENV_ID


def test_import_mapless_registers_the_id_without_importing_torch_or_the_renderer():
    code = ("import sys, gymnasium, mapless; "
            "print(gymnasium.spec('mapless/PointNav-v2').entry_point); "
            "print(sorted(m for m in ('torch', 'moderngl', 'matplotlib', 'mapless.task.env') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "mapless.task.registration:make_pointnav_env"
    assert out[1] == "[]"
    assert ENV_ID == "mapless/PointNav-v2"


def test_make_reset_and_check_env_on_the_tiny_preset():
    env = gymnasium.make(ENV_ID, preset="tiny", split="val", episodes=3, family="office")
    try:
        inner = env.unwrapped
        assert inner.config.name == "tiny" and len(inner.episodes) == 3
        assert all(e.scene_id.startswith("procedural/office/") for e in inner.episodes)
        assert inner.episodes[0].episode_id.startswith("val-")
        obs, info = env.reset(seed=0)
        assert obs["rgb"].shape == (64, 64, 3) and obs["depth"].shape == (64, 64, 1)
        assert info["episode_id"] == inner.episodes[0].episode_id
        obs2, _, _, _, _ = env.step(1)
        assert obs2["rgb"].dtype == np.uint8
        assert env.spec.max_episode_steps is None  # the env truncates itself at the task's step limit
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(inner)
        unexpected = [str(w.message) for w in caught if "infinity" not in str(w.message)]
        assert not unexpected, unexpected  # the pointgoal Box is unbounded, as Habitat's
    finally:
        env.close()


def test_same_arguments_give_the_same_episodes_and_episode_seed_changes_them():
    a = gymnasium.make(ENV_ID, preset="tiny", episodes=2, sensors=False)
    b = gymnasium.make(ENV_ID, preset="tiny", episodes=2, sensors=False)
    c = gymnasium.make(ENV_ID, preset="tiny", episodes=2, sensors=False, episode_seed=1)
    try:
        assert a.unwrapped.episodes == b.unwrapped.episodes
        assert a.unwrapped.episodes != c.unwrapped.episodes
        assert not a.unwrapped.sensors
    finally:
        for env in (a, b, c):
            env.close()


def test_episodes_file_is_read_and_cut_to_the_count(tmp_path):
    from mapless.config import TINY

    path = tmp_path / "eps.json.gz"
    episodes = generate_split_episodes("test", 3, TINY)
    save_episodes(episodes, path)
    env = gymnasium.make(ENV_ID, preset="tiny", episodes_file=str(path), episodes=2, sensors=False)
    try:
        assert [e.episode_id for e in env.unwrapped.episodes] == [e.episode_id for e in episodes[:2]]
        assert env.unwrapped.source == str(path)
    finally:
        env.close()


def test_an_absolute_scene_id_in_the_episodes_file_needs_allow_outside_scenes_dir(tmp_path):
    from dataclasses import replace

    from mapless.config import TINY

    path = tmp_path / "abs.json.gz"
    ghost = str(tmp_path / "ghost.glb")
    save_episodes([replace(generate_split_episodes("test", 1, TINY)[0], scene_id=ghost)], path)
    with pytest.raises(MaplessError, match=r"scene_id '.*ghost.glb' is an absolute path"):
        gymnasium.make(ENV_ID, preset="tiny", episodes_file=str(path), sensors=False)
    with pytest.raises(MaplessError, match="no such scene file"):  # allowed: it gets as far as the mesh
        gymnasium.make(ENV_ID, preset="tiny", episodes_file=str(path), sensors=False, allow_outside_scenes_dir=True)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"preset": "huge"}, r"mapless/PointNav-v2: unknown preset 'huge'; expected one of tiny, cpu, paper"),
        ({"preset": "tiny", "split": "dev"}, r"unknown split 'dev'; expected one of train, val, test"),
        ({"preset": "tiny", "family": "castle"}, r"unknown house family 'castle'; expected one of apartment, office"),
        ({"preset": "tiny", "episodes": 0}, r"episodes must be a positive integer, got 0"),
        ({"preset": "tiny", "render_mode": "human"}, r"render_mode 'human'"),
    ],
)
def test_bad_arguments_raise_a_clear_error(kwargs, message):
    with pytest.raises(MaplessError, match=message):
        gymnasium.make(ENV_ID, **kwargs)
