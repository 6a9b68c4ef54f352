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


class _ScriptedOdometry:
    """Egomotion from a script: a MOVE_FORWARD moves ``forwards.pop(0)`` metres, a turn none."""

    def __init__(self, forwards):
        self.forwards = list(forwards)
        self.actions = []

    def reset(self, observations):
        pass

    def estimate(self, before, after, action):
        from mapless.odometry.interface import OdometryEstimate

        self.actions.append(action)
        moved = self.forwards.pop(0) if action == 1 else 0.0
        return OdometryEstimate(np.array([0.0, 0.0, -moved, 0.0]), None, "true")


def _scripted_policy(script):
    """A real policy network whose action scores follow ``script``: one (action, left score, right score) per step
    (the action scored 3, the rest -5 unless given), repeating its last entry."""
    import torch

    model = build_policy(TINY)
    calls = []

    def act(visual, goal, prev_action, masks, state, *, deterministic=False, generator=None):
        action, left, right = script[min(len(calls), len(script) - 1)]
        calls.append(int(prev_action[0]))
        logits = torch.tensor([[-5.0, -5.0, left, right]])
        logits[0, action] = 3.0
        return logits.argmax(-1), torch.zeros(1), torch.zeros(1), logits, state

    model.act = act
    return model


def _drive(env, agent, steps):
    obs, _ = env.reset(seed=0, options={"episode_index": 0})
    agent.reset()
    return [agent.act(obs) for _ in range(steps)]


@pytest.mark.parametrize("left, right, turn", [(1.0, 0.0, 2), (0.0, 1.0, 3)])
def test_unstick_turns_once_per_blocked_forward_after_k_and_stops_when_a_forward_moves(env, left, right, turn):
    """Hand-computed: with unstick_after 2, two blocked forwards are pressed as the policy says, then each blocked
    forward is followed by one turn (the policy's likelier one) and the next forward is tried again; a forward
    that moves (13 cm, above 0.2 x 25 cm) ends the recovery, and the count starts again."""
    config = replace(TINY, decode=replace(TINY.decode, unstick_after=2))
    moves = [0.0, 0.01, 0.0, 0.04, 0.13, 0.0, 0.0, 0.25]  # blocked x4, moved, blocked x2, moved
    odometry = _ScriptedOdometry(moves)
    agent = PolicyAgent(_scripted_policy([(1, left, right)]), config, odometry)
    actions = _drive(env, agent, 13)
    F, T = 1, turn
    #          b  b  ->T  b  ->T  b  ->T  moved  b  b  ->T  moved
    assert actions == [F, F, T, F, T, F, T, F, F, F, T, F, F]
    assert agent.unstuck_steps == 4
    assert agent.blocked_forwards == 0 and not odometry.forwards


def test_unstick_off_keeps_the_argmax_forever(env):
    odometry = _ScriptedOdometry([0.0] * 12)
    agent = PolicyAgent(_scripted_policy([(1, 1.0, 0.0)]), TINY, odometry)  # decode.unstick_after 0: the paper's
    assert _drive(env, agent, 12) == [1] * 12
    assert agent.unstuck_steps == 0 and agent.blocked_forwards == 11


def test_unstick_holds_its_turn_against_the_policy_and_respects_stop(env):
    """Once stuck (unstick_after 1), the recovery turns the way the policy preferred when it began (right) and tries
    a forward after each turn, whatever the policy asks instead (left, then forward); a STOP is the policy's."""
    config = replace(TINY, decode=replace(TINY.decode, unstick_after=1))
    script = [(1, 0.0, 1.0), (1, 0.0, 1.0), (2, 0.0, 1.0), (2, 0.0, 1.0), (1, 1.0, 0.0), (0, 0.0, 0.0)]
    odometry = _ScriptedOdometry([0.0, 0.0, 0.0])
    agent = PolicyAgent(_scripted_policy(script), config, odometry)
    actions = _drive(env, agent, 6)
    # F; blocked -> R (the policy said F); policy L -> F (a forward is tried); blocked, policy L -> R; policy F -> F
    # (a turn came last: the forward is tried); blocked, policy STOP -> STOP
    assert actions == [1, 3, 1, 3, 1, 0]
    assert odometry.actions == [1, 3, 1, 3, 1]
    assert agent.unstuck_steps == 3  # the first R, the forward instead of L, the second R
