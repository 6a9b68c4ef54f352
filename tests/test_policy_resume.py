"""A policy training run interrupted (SIGTERM: checkpoint at the signalled update; SIGKILL: killed between
checkpoints) and resumed ends with bitwise the weights of the uninterrupted run, and its log holds each update once
with the uninterrupted run's numbers. The env and vector-env states it rests on continue bit for bit."""

from __future__ import annotations

import json
import os
import shutil
import signal
from dataclasses import replace

import numpy as np
import pytest
import torch

from mapless.config import TINY
from mapless.policy import train as policy_train
from mapless.policy.model import read_policy_checkpoint
from mapless.policy.train import train_policy
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes
from mapless.task.vector_env import VectorPointNavEnv

TIMING = {"time", "env_steps_per_s", "collect_s", "update_s", "collect_cpu_s", "update_cpu_s", "env_busy_cpu_s",
          "env_cpu_s", "expert_cpu_s"}
"""Log fields that measure time: they differ between any two runs."""


@pytest.fixture(scope="module")
def episodes():
    return generate_split_episodes("train", 8, TINY)


def _trajectory(env, actions):
    out = []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


def _same_steps(a, b):
    assert len(a) == len(b)
    for (obs_a, *rest_a), (obs_b, *rest_b) in zip(a, b):
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
        assert rest_a[:3] == rest_b[:3]
        info_a, info_b = rest_a[3], rest_b[3]
        assert info_a.keys() == info_b.keys()
        for key in info_a:
            np.testing.assert_array_equal(info_a[key], info_b[key])


def test_env_state_continues_bit_for_bit_with_sensors_and_noise(episodes):
    rng = np.random.default_rng(3)
    env = PointNavEnv(TINY, episodes[:3])
    env.reset(seed=11)
    for action in rng.integers(1, 4, 7):
        env.step(int(action))
    state = env.get_state()
    json.dumps(state)  # plain Python: a weights-only checkpoint takes it
    current = env.observation()
    actions = [int(a) for a in rng.integers(1, 4, 9)]
    expected = _trajectory(env, actions)
    other = PointNavEnv(TINY, episodes[:3])  # a fresh env, never reset
    other.set_state(state)
    for key, value in other.observation().items():
        np.testing.assert_array_equal(value, current[key])
    _same_steps(_trajectory(other, actions), expected)
    with pytest.raises(ValueError, match="another episode list"):
        PointNavEnv(TINY, episodes[3:6]).set_state(state)
    env.close()
    other.close()


@pytest.mark.slow
def test_vector_env_state_continues_bit_for_bit_with_autoreset_and_experts(episodes):
    shards = [episodes[:4], episodes[4:]]
    with VectorPointNavEnv(TINY, shards, seed=3, expert="planner") as envs:
        envs.reset()
        rng = np.random.default_rng(0)
        for _ in range(25):  # tiny episodes end within this: states past an autoreset
            envs.step(rng.integers(0, 4, 2))
        state = envs.get_state()
        current = envs._observations()
        actions = rng.integers(0, 4, (30, 2))
        expected = [envs.step(a) for a in actions]
    with VectorPointNavEnv(TINY, shards, seed=99, expert="planner") as again:
        obs, infos = again.set_state(state)
        for key in obs:
            np.testing.assert_array_equal(obs[key], current[key])
        assert all("expert_action" in info for info in infos)
        got = [again.step(a) for a in actions]
    for (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) in zip(expected, got):
        for key in o1:
            np.testing.assert_array_equal(o1[key], o2[key])
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(te1, te2)
        np.testing.assert_array_equal(tr1, tr2)
        assert [i["expert_action"] for i in i1] == [i["expert_action"] for i in i2]
        assert [i["steps"] for i in i1] == [i["steps"] for i in i2]


VARIANTS = {"ppo": "ppo", "dagger": "dagger", "taught": "ppo"}
"""Runs resumed: plain PPO, DAgger (its imitation buffer), PPO with a teacher and the auxiliary heads."""


def _config(variant):
    # 6 updates of 2 envs x 16 steps; noisy goals so the collector's own generator draws are part of the state
    tc = replace(TINY.policy_train, ppo_steps=192, dagger_steps=192, checkpoint_every=2, goal_noise_fraction=0.5)
    if variant == "taught":
        tc = replace(tc, teacher="planner", teacher_anneal_steps=128, aux_tasks=("inverse_dynamics",
                                                                                 "temporal_distance", "cpc_a"))
    return replace(TINY, policy_train=tc)


def _updates(out):
    lines = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    return [{k: v for k, v in e.items() if k not in TIMING} for e in lines if e["event"] == "update"]


def _same_weights(a, b):
    wa, wb = read_policy_checkpoint(a)["model"], read_policy_checkpoint(b)["model"]
    assert wa.keys() == wb.keys()
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name


@pytest.fixture(scope="module")
def uninterrupted(episodes, tmp_path_factory):
    runs = {}
    for variant, stage in VARIANTS.items():
        out = tmp_path_factory.mktemp(f"whole-{variant}")
        summary = train_policy(_config(variant), stage, episodes, out, progress=False)
        assert summary["finished"] and summary["update"] == 6
        runs[variant] = out
    return runs


@pytest.mark.slow
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_sigterm_then_resume_is_bitwise_the_uninterrupted_run(episodes, uninterrupted, tmp_path, monkeypatch,
                                                              variant):
    stage = VARIANTS[variant]
    original = policy_train.Collector.collect
    calls = []

    def collect(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # during update 3: checkpointed at 3, off the every-2 schedule
        return original(self, *args, **kwargs)

    monkeypatch.setattr(policy_train.Collector, "collect", collect)
    first = train_policy(_config(variant), stage, episodes, tmp_path, progress=False)
    assert first["signal"] == "SIGTERM" and first["update"] == 3
    monkeypatch.setattr(policy_train.Collector, "collect", original)
    resumed = train_policy(_config(variant), stage, episodes, tmp_path, progress=False)
    assert resumed["finished"] and resumed["update"] == 6
    _same_weights(tmp_path / "last.pt", uninterrupted[variant] / "last.pt")
    if variant == "taught":  # the auxiliary heads resume too
        ours, theirs = (torch.load(p / "last.pt", weights_only=True)["aux"] for p in (tmp_path, uninterrupted[variant]))
        assert all(torch.equal(ours[k], theirs[k]) for k in theirs)
    assert _updates(tmp_path) == _updates(uninterrupted[variant])  # each update once, the same losses and episodes
    events = [json.loads(line)["event"] for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert "inexact_resume" not in events and events.count("resume") == 1


@pytest.mark.slow
def test_sigkill_between_checkpoints_then_resume_is_bitwise_the_uninterrupted_run(episodes, uninterrupted, tmp_path):
    """SIGKILL after update 3 (the last checkpoint: update 2, the log already at 3): the state a kill leaves is
    the checkpoint of update 2 beside a log that ran one update past it."""
    config = _config("ppo")
    train_policy(config, "ppo", episodes, tmp_path, progress=False, max_updates=2)
    shutil.copy(tmp_path / "last.pt", tmp_path / "at2.pt")
    train_policy(config, "ppo", episodes, tmp_path, progress=False, max_updates=3)
    with open(tmp_path / "log.jsonl", "a") as log:
        log.write('{"event": "update", "upd')  # torn by the kill
    os.replace(tmp_path / "at2.pt", tmp_path / "last.pt")
    resumed = train_policy(config, "ppo", episodes, tmp_path, progress=False)
    assert resumed["finished"] and resumed["update"] == 6
    _same_weights(tmp_path / "last.pt", uninterrupted["ppo"] / "last.pt")
    assert [e["update"] for e in _updates(tmp_path)] == [1, 2, 3, 4, 5, 6]
    assert _updates(tmp_path) == _updates(uninterrupted["ppo"])


@pytest.mark.slow
def test_a_checkpoint_without_env_state_resumes_inexactly_and_says_so(episodes, tmp_path):
    config = _config("ppo")
    train_policy(config, "ppo", episodes, tmp_path, progress=False, max_updates=2)
    state = torch.load(tmp_path / "last.pt", weights_only=True)
    del state["collection"]  # as written before the environment state was kept
    policy_train.save_checkpoint(tmp_path / "last.pt", state)
    resumed = train_policy(config, "ppo", episodes, tmp_path, progress=False, max_updates=3)
    assert resumed["update"] == 3
    events = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    inexact = [e for e in events if e["event"] == "inexact_resume"]
    assert len(inexact) == 1 and "no environment state" in inexact[0]["reason"]
