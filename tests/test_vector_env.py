"""VectorPointNavEnv: equals in-process envs step for step (autoreset included), surfaces worker failures, and
leaves no processes or shared memory behind."""

from __future__ import annotations

import gc
import time
from dataclasses import replace
from multiprocessing.shared_memory import SharedMemory

import numpy as np
import pytest

from mapless.config import TINY
from mapless.scenes.catalog import SceneError
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes
from mapless.task.vector_env import VectorPointNavEnv

MAX_STEPS = 4
CONFIG = replace(TINY, task=replace(TINY.task, max_episode_steps=MAX_STEPS))
"""Short episodes so truncation autoresets within a few steps."""
SEED = 11


@pytest.fixture(scope="module")
def shards():
    episodes = generate_split_episodes("test", 4, CONFIG)
    return [episodes[:2], episodes[2:]]


def _resources(venv: VectorPointNavEnv) -> tuple[list, list[str]]:
    """The worker processes and shared-memory names of a live vector env."""
    return list(venv._processes), [shm.name for shm in venv._shms]


def _assert_released(processes: list, shm_names: list[str]) -> None:
    assert processes and shm_names
    assert not any(p.is_alive() for p in processes)
    for name in shm_names:
        with pytest.raises(FileNotFoundError):
            SharedMemory(name=name)


def _assert_obs_equal(batch: dict[str, np.ndarray], i: int, obs: dict[str, np.ndarray]) -> None:
    assert batch.keys() == obs.keys()
    for key in obs:
        assert batch[key][i].dtype == obs[key].dtype
        np.testing.assert_array_equal(batch[key][i], obs[key], err_msg=key)


def test_matches_in_process_envs_with_autoreset(shards):
    # STOP (0) ends env 0's episode at step 3 (terminated); env 1 is truncated at MAX_STEPS; both autoreset.
    actions = np.array([[1, 2], [3, 1], [0, 1], [1, 3], [2, 1], [1, 1], [3, 2], [1, 1], [2, 3]])
    venv = VectorPointNavEnv(CONFIG, shards, seed=SEED)
    processes, shm_names = _resources(venv)
    singles = [PointNavEnv(CONFIG, shard) for shard in shards]
    try:
        batch, infos = venv.reset()
        assert venv.observation_space.contains(batch)
        for i, env in enumerate(singles):
            obs, info = env.reset(seed=SEED + i)
            _assert_obs_equal(batch, i, obs)
            assert infos[i]["episode_id"] == info["episode_id"] == shards[i][0].episode_id
        ends = {0: 0, 1: 0}
        for t, step_actions in enumerate(actions):
            batch, rewards, terminated, truncated, infos = venv.step(step_actions)
            for i, env in enumerate(singles):
                obs, reward, term, trunc, info = env.step(step_actions[i])
                assert (rewards[i], terminated[i], truncated[i]) == (reward, term, trunc), (t, i)
                if term or trunc:
                    ends[i] += 1
                    final = infos[i]["final_info"]
                    assert final["steps"] == info["steps"] and final["episode_id"] == info["episode_id"]
                    np.testing.assert_array_equal(final["pose"], info["pose"])
                    assert final["spl"] == info["spl"]
                    obs, info = env.reset()
                    assert infos[i]["steps"] == 0
                    assert infos[i]["episode_id"] == shards[i][ends[i] % len(shards[i])].episode_id
                else:
                    assert "final_info" not in infos[i]
                    np.testing.assert_array_equal(infos[i]["pose"], info["pose"])
                _assert_obs_equal(batch, i, obs)
        assert ends[0] >= 2 and ends[1] >= 2
        assert terminated.dtype == truncated.dtype == bool and rewards.dtype == np.float64
    finally:
        for env in singles:
            env.close()
        venv.close()
    _assert_released(processes, shm_names)
    with pytest.raises(RuntimeError, match="closed"):
        venv.step(np.array([1, 1]))


def test_cpu_seconds_count_the_workers_stepping_not_their_idling(shards):
    with VectorPointNavEnv(CONFIG, shards, seed=SEED, spin_wait_s=0.0) as venv:
        venv.reset()
        busy0, total0 = venv.cpu_seconds()
        for _ in range(20):
            venv.step(np.array([1, 2]))
        busy1, total1 = venv.cpu_seconds()
        time.sleep(0.2)  # idle workers block on their pipes: no busy time, almost no time at all
        busy2, total2 = venv.cpu_seconds()
    assert 0 < busy0 <= total0 and busy1 > busy0 and total1 - total0 >= busy1 - busy0
    assert busy2 == busy1 and total2 - total1 < 0.05


def test_worker_error_surfaces_and_cleans_up(shards, tmp_path):
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"not a glTF binary at all")
    bad = [replace(shards[1][0], scene_id=str(garbage))]
    venv = VectorPointNavEnv(CONFIG, [shards[0], bad], sensors=False, timeout_s=60)
    processes, shm_names = _resources(venv)
    with pytest.raises(RuntimeError, match=r"worker 1: SceneError: .*garbage\.glb"):
        venv.reset()
    assert venv.closed
    _assert_released(processes, shm_names)


def test_a_missing_scene_file_fails_before_any_worker_starts(shards):
    bad = [replace(shards[1][0], scene_id="missing/no_such_scene.glb")]
    with pytest.raises(SceneError, match=r"episode shard 1: scene 'missing/no_such_scene\.glb': .*no such scene file"):
        VectorPointNavEnv(CONFIG, [shards[0], bad], sensors=False, timeout_s=60)


def test_dead_worker_surfaces_and_garbage_collection_cleans_up(shards):
    venv = VectorPointNavEnv(CONFIG, shards, sensors=False)
    processes, shm_names = _resources(venv)
    venv.reset()
    processes[0].kill()
    processes[0].join()
    with pytest.raises(RuntimeError, match="worker 0: .*exited with code -9"):
        venv.step(np.array([1, 1]))
    _assert_released(processes, shm_names)

    venv = VectorPointNavEnv(CONFIG, shards[:1], sensors=False)
    processes, shm_names = _resources(venv)
    venv.reset()
    del venv
    gc.collect()
    _assert_released(processes, shm_names)


def test_rejects_bad_arguments(shards):
    with pytest.raises(ValueError, match="shard 1 is empty"):
        VectorPointNavEnv(CONFIG, [shards[0], []])
    with pytest.raises(ValueError, match="at least one"):
        VectorPointNavEnv(CONFIG, [])


_STOPPED_GROUP_SCRIPT = r"""
import sys, time
from dataclasses import replace
import numpy as np
from mapless.config import TINY
from mapless.task.episodes import generate_split_episodes
from mapless.task.vector_env import VectorPointNavEnv

config = replace(TINY, task=replace(TINY.task, max_episode_steps=4))
episodes = generate_split_episodes("test", 4, config)
with VectorPointNavEnv(config, [episodes[:2], episodes[2:]], sensors=False) as venv:
    venv.reset(seed=0)
    venv.timeout_s = 2.0  # after the workers' start-up (imports, scenes), which takes longer
    print("ready", flush=True)
    end = time.monotonic() + 6.0  # the test stops the group from 0.5 s to 4.5 s: 1.5 s of stepping after
    steps = 0
    while time.monotonic() < end:
        venv.step(np.array([1, 2]))
        steps += 1
print("done", steps, flush=True)
"""


@pytest.mark.slow
def test_a_stopped_and_continued_process_group_is_no_timeout():
    """Ctrl-Z then ``fg`` (SIGSTOP / SIGCONT of the whole group) for longer than ``timeout_s``: the parent must not
    count the stopped time as its worker's silence."""
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-c", _STOPPED_GROUP_SCRIPT], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        time.sleep(0.5)  # mid-loop: the parent is waiting on a worker's answer most of the time
        os.killpg(proc.pid, signal.SIGSTOP)
        time.sleep(4.0)  # twice timeout_s
        os.killpg(proc.pid, signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stderr
    assert stdout.split()[0] == "done" and int(stdout.split()[1]) > 0
