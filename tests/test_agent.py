"""The navigating agent: goal tracking with the true egomotion equals the ground-truth goal over a long noisy
episode; observations of the wrong shape are refused."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mapless.agent import PolicyAgent
from mapless.odometry.ground_truth import TrueOdometry
from mapless.config import TINY
from mapless.geometry import cartesian_to_polar, polar_goal
from mapless.policy.model import build_policy
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes


@pytest.fixture(scope="module")
def env():
    e = PointNavEnv(TINY, generate_split_episodes("test", 2, TINY))
    yield e
    e.close()


@pytest.mark.slow
def test_gt_tracked_goal_equals_the_true_goal_over_a_long_noisy_episode(env):
    agent = PolicyAgent(build_policy(TINY), TINY, TrueOdometry(env), deterministic=False, seed=3)
    obs, _ = env.reset(seed=1, options={"episode_index": 0})
    agent.reset()
    worst, steps, done = 0.0, 0, False
    rng = np.random.default_rng(0)
    while not done:
        action = agent.act(obs)
        truth = polar_goal(env.pose, env.goal_position)
        tracked = cartesian_to_polar(agent.goal_xz)
        worst = max(worst, abs(tracked[0] - truth[0]), abs(np.angle(np.exp(1j * (tracked[1] - truth[1])))))
        action = action if action != 0 else int(rng.integers(1, 4))  # keep moving: a long episode
        obs, _, terminated, truncated, _ = env.step(action)
        steps += 1
        done = terminated or truncated
    assert steps == TINY.task.max_episode_steps
    # The goal is read once from the float32 pointgoal observation (~1e-7 m / rad of rounding); 500 steps of
    # float64 tracking add nothing visible on top of that.
    assert worst < 1e-6
    est = np.array(agent.estimated_trajectory_xz)
    assert est.shape == (steps, 2)


def test_wrong_observations_are_refused(env):
    agent = PolicyAgent(build_policy(TINY), TINY, TrueOdometry(env))
    obs, _ = env.reset(seed=0, options={"episode_index": 0})
    with pytest.raises(ValueError, match="depth"):
        agent.act({**obs, "depth": obs["depth"][:-1]})
    with pytest.raises(ValueError, match="rgb"):
        agent.act({**obs, "rgb": obs["rgb"].astype(np.float32)})
    with pytest.raises(ValueError, match="pointgoal"):
        agent.act({k: v for k, v in obs.items() if k != "pointgoal"})


def test_training_and_the_agent_track_the_same_goal_on_the_same_trajectory(env):
    """The agent moves its goal by the egomotion it measures from the env's pose, training by ``info["egomotion"]``;
    both go through one ``GoalTracker`` and must see the same goal at every step."""
    from mapless.policy.goal import GoalTracker

    agent = PolicyAgent(build_policy(TINY), TINY, TrueOdometry(env), deterministic=False, seed=5)
    training = GoalTracker(1)
    obs, _ = env.reset(seed=4, options={"episode_index": 1})
    agent.reset()
    training.start(0, obs["pointgoal"])
    rng = np.random.default_rng(1)
    steps = 0
    for _ in range(80):
        action = agent.act(obs)  # moves the agent's goal by the last step's egomotion
        assert np.array_equal(agent.goals.polar(), training.polar()), steps
        action = action if action != 0 else int(rng.integers(1, 4))
        obs, _, terminated, truncated, info = env.step(action)
        training.move(0, info["egomotion"])
        steps += 1
        if terminated or truncated:
            break
    assert steps > 20


def test_a_policy_of_another_input_size_or_modality_is_fed_its_own_input(env):
    """The agent preprocesses observations with the policy's own PolicyModelConfig (from its checkpoint), not the
    preset's: a smaller-input or RGB-D policy acts in the preset's env, its visual input of its own shape."""
    for change in ({"resize_shortest_edge": 24}, {"modalities": "rgbd"}):
        config = replace(TINY, policy=replace(TINY.policy, **change))
        model = build_policy(config)
        seen = []
        model.register_forward_pre_hook(lambda _m, args, seen=seen: seen.append(tuple(args[0].shape)))
        agent = PolicyAgent(model, TINY, TrueOdometry(env))
        obs, _ = env.reset(seed=0, options={"episode_index": 0})
        agent.reset()
        assert agent.act(obs) in (0, 1, 2, 3)
        assert seen == [(1, 1, config.policy.in_channels, *model.input_hw)]
        assert model.input_hw != build_policy(TINY).input_hw or change.get("modalities") == "rgbd"
