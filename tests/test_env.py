"""PointNavEnv against the Habitat Challenge 2021 task (HABITAT_FACTS sections 4 and 5b): Gymnasium's checks,
seeded replay, the start-relative pointgoal, STOP and the 500-step limit, reward, SPL, path length, egomotion,
collisions without sliding, and exact noiseless motion."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
from gymnasium.utils.env_checker import check_env

from mapless.config import TINY
from mapless.geometry import compose, wrap_angle
from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.sim.renderer import Renderer
from mapless.task.env import PointNavEnv
from mapless.task.episodes import Episode, generate_split_episodes
from mapless.task.oracles import HeuristicPlanner

NOISELESS = replace(TINY, actuation=replace(TINY.actuation, multiplier=0.0))
ROOM_M = 4.0
"""Side of the test room: floor x, z in [0, 4], walls' inner faces on x = 0, x = 4, z = 0, z = 4."""


# ------------------------------------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_split_episodes("test", 3, TINY)


@pytest.fixture(scope="module")
def room_dir(tmp_path_factory) -> Path:
    """A folder holding room.glb: one closed ROOM_M x ROOM_M room, floor at y = 0, 2.5 m walls 0.1 m thick."""
    d = tmp_path_factory.mktemp("room")
    s, h, t = ROOM_M, 2.5, 0.1
    floor = trimesh.Trimesh(vertices=[[0, 0, 0], [s, 0, 0], [s, 0, s], [0, 0, s]], faces=[[0, 2, 1], [0, 3, 2]],
                            process=False)

    def wall(center, extents):
        return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))

    walls = [wall([s / 2, h / 2, -t / 2], [s + 2 * t, h, t]), wall([s / 2, h / 2, s + t / 2], [s + 2 * t, h, t]),
             wall([-t / 2, h / 2, s / 2], [t, h, s]), wall([s + t / 2, h / 2, s / 2], [t, h, s])]
    (d / "room.glb").write_bytes(trimesh.Scene([floor, *walls]).export(file_type="glb"))
    return d


def room_episode(start_xz, yaw, goal_xz=(2.0, 3.0), episode_id="room-0") -> Episode:
    return Episode(episode_id=episode_id, scene_id="room.glb", start_position=(start_xz[0], 0.0, start_xz[1]),
                   start_rotation=(0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)),
                   goal_position=(goal_xz[0], 0.0, goal_xz[1]), geodesic_distance=float("nan"))


def rotate_by_quaternion(q_xyzw, v) -> np.ndarray:
    """Rotate vector v by the unit quaternion q (x, y, z, w): v' = q v q*, written out independently of mapless."""
    u, w = np.array(q_xyzw[:3], dtype=np.float64), float(q_xyzw[3])
    v = np.asarray(v, dtype=np.float64)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def habitat_pointgoal(start, rotation_xyzw, goal) -> np.ndarray:
    """HL PointGoalSensor (POLAR, 2-D): v = R_start^-1 (goal - start); phi = atan2(v_x, -v_z); [rho, -phi]."""
    q = np.array(rotation_xyzw, dtype=np.float64)
    q /= np.linalg.norm(q)
    inv = np.array([-q[0], -q[1], -q[2], q[3]])
    v = rotate_by_quaternion(inv, np.asarray(goal, dtype=np.float64) - np.asarray(start, dtype=np.float64))
    rho = math.hypot(-v[2], v[0])
    phi = math.atan2(v[0], -v[2])
    return np.array([rho, -phi])


def run(env: PointNavEnv, policy, seed: int, index: int = 0):
    """Run one episode; returns (infos including the reset info, rewards, actions, last terminated/truncated)."""
    obs, info = env.reset(seed=seed, options={"episode_index": index})
    infos, rewards, actions = [info], [], []
    while True:
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        infos.append(info)
        rewards.append(reward)
        actions.append(action)
        if terminated or truncated:
            return infos, rewards, actions, terminated, truncated


# ------------------------------------------------------------------------------------- gymnasium checks
def test_gymnasium_check_env_passes_with_sensors(episodes):
    env = PointNavEnv(TINY, episodes)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env)
    finally:
        env.close()
    allowed = ("infinity", "spec")  # the pointgoal Box is unbounded (as Habitat's); no gym.make spec
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in allowed)]
    assert not unexpected


def test_two_seeded_resets_give_identical_observations_info_and_rng_state(episodes):
    env = PointNavEnv(TINY, episodes)
    try:
        obs1, info1 = env.reset(seed=123)
        state1 = env.np_random.bit_generator.state
        env.step(MOVE_FORWARD)  # disturb the state in between
        obs2, info2 = env.reset(seed=123)
        state2 = env.np_random.bit_generator.state
    finally:
        env.close()
    assert obs1.keys() == obs2.keys()
    for key in obs1:
        np.testing.assert_array_equal(obs1[key], obs2[key], err_msg=key)
    assert info1.keys() == info2.keys()
    for key in info1:
        np.testing.assert_array_equal(info1[key], info2[key], err_msg=key)
    assert state1 == state2


def test_fixed_action_sequence_replays_identically_with_the_same_seed(episodes):
    actions = [1, 1, 2, 1, 3, 1, 1, 2, 2, 1, 1, 3, 1, 1, 1, 2, 1, 3, 3, 1]
    env = PointNavEnv(TINY, episodes)

    def trace(seed):
        obs, _ = env.reset(seed=seed)
        out = [(obs, 0.0, None)]
        for a in actions:
            obs, reward, _, _, info = env.step(a)
            out.append((obs, reward, info))
        return out

    try:
        a, b, c = trace(7), trace(7), trace(8)
    finally:
        env.close()
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b):
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key], err_msg=key)
        assert ra == rb
        if ia is not None:
            np.testing.assert_array_equal(ia["pose"], ib["pose"])
            assert ia["distance_to_goal"] == ib["distance_to_goal"]
    # The noise follows the seed: another seed moves the agent differently.
    assert not np.array_equal(a[-1][2]["pose"], c[-1][2]["pose"])


def test_deferred_observations_equal_rendered_ones_and_skip_the_renderer(episodes, monkeypatch):
    """observe=False returns None and renders nothing; observation() later gives the frame observe=True gives at
    that state, whichever earlier states were rendered, and the trajectory is the same."""
    actions = [1, 1, 2, 1, 3, 1, 1, 2, 2, 1, 1, 3]
    shown = {0, 3, 4, 9, 12}  # states (0 = after reset) the deferred run renders
    full, lazy = PointNavEnv(TINY, episodes), PointNavEnv(TINY, episodes)
    try:
        frames = [full.reset(seed=5)[0]]
        poses = []
        for a in actions:
            obs, *_, info = full.step(a)
            frames.append(obs)
            poses.append(info["pose"])
        calls = []
        monkeypatch.setattr(Renderer, "render", _counting(Renderer.render, calls))
        obs, _ = lazy.reset(seed=5, observe=False)
        assert obs is None and not calls
        got = {0: lazy.observation()}
        for t, a in enumerate(actions, start=1):
            obs, *_, info = lazy.step(a, observe=False)
            assert obs is None
            np.testing.assert_array_equal(info["pose"], poses[t - 1])
            if t in shown:
                got[t] = lazy.observation()
        assert len(calls) == len(shown)
        for t, obs in got.items():
            for key in ("rgb", "depth", "pointgoal"):
                np.testing.assert_array_equal(obs[key], frames[t][key], err_msg=f"state {t} {key}")
        np.testing.assert_array_equal(lazy.observation()["rgb"], got[12]["rgb"])  # the same state renders the same
    finally:
        full.close()
        lazy.close()


def _counting(method, calls):
    def wrapped(self, *args, **kwargs):
        calls.append(args)
        return method(self, *args, **kwargs)
    return wrapped


def test_reset_with_seed_rewinds_and_reset_without_seed_cycles_episodes(episodes):
    env = PointNavEnv(TINY, episodes, sensors=False)
    ids = [env.reset(seed=1)[1]["episode_id"]] + [env.reset()[1]["episode_id"] for _ in range(3)]
    assert ids == [episodes[0].episode_id, episodes[1].episode_id, episodes[2].episode_id, episodes[0].episode_id]
    assert env.reset(seed=2)[1]["episode_id"] == episodes[0].episode_id
    assert env.reset(options={"episode_index": 2})[1]["episode_id"] == episodes[2].episode_id


def test_observation_dtypes_shapes_and_ranges(episodes):
    env = PointNavEnv(TINY, episodes)
    try:
        obs, _ = env.reset(seed=0)
        observations = [obs] + [env.step(a)[0] for a in (MOVE_FORWARD, TURN_LEFT, STOP)]
    finally:
        env.close()
    h, w = TINY.camera.height, TINY.camera.width
    for obs in observations:
        assert set(obs) == {"rgb", "depth", "pointgoal"}
        assert obs["rgb"].dtype == np.uint8 and obs["rgb"].shape == (h, w, 3)
        assert obs["depth"].dtype == np.float32 and obs["depth"].shape == (h, w, 1)
        assert obs["pointgoal"].dtype == np.float32 and obs["pointgoal"].shape == (2,)
        assert 0.0 <= obs["depth"].min() and obs["depth"].max() <= 1.0  # normalized depth
        assert obs["depth"].max() > 0 and obs["rgb"].std() > 0  # something was rendered
        assert env.observation_space.contains(obs)


# ------------------------------------------------------------------------------------------- pointgoal
def test_pointgoal_is_habitats_formula_from_the_start_pose_and_constant(episodes):
    env = PointNavEnv(TINY, episodes, sensors=False)
    for i, ep in enumerate(episodes):
        obs, _ = env.reset(seed=i, options={"episode_index": i})
        expected = habitat_pointgoal(ep.start_position, ep.start_rotation, ep.goal_position)
        np.testing.assert_allclose(obs["pointgoal"], expected, atol=1e-5)
        for a in (MOVE_FORWARD, TURN_LEFT, MOVE_FORWARD, TURN_RIGHT, TURN_RIGHT, MOVE_FORWARD):
            obs, _, _, _, info = env.step(a)
            np.testing.assert_allclose(obs["pointgoal"], expected, atol=1e-5)  # not updated by the motion
        assert not np.allclose(info["pose"][[0, 2]], ep.start_position[::2])  # the agent did move


def test_pointgoal_hand_cases(room_dir):
    # Yaw 90 deg: the agent faces -x and its right is -z. Goal 1.5 m ahead -> [1.5, 0]; 1.5 m to -z -> right, -pi/2.
    cases = [((3.0, 2.0), (1.5, 2.0), [1.5, 0.0]), ((2.0, 3.0), (2.0, 1.5), [1.5, -math.pi / 2]),
             ((1.0, 1.0), (1.0, 3.0), [2.0, math.pi / 2])]
    for start, goal, expected in cases:
        env = PointNavEnv(TINY, [room_episode(start, math.pi / 2, goal)], scenes_dir=room_dir, sensors=False)
        obs, _ = env.reset(seed=0)
        np.testing.assert_allclose(obs["pointgoal"], expected, atol=1e-6)


# ---------------------------------------------------------------------------------------- STOP and end
def test_stop_far_from_the_goal_ends_the_episode_without_success_or_motion(episodes):
    env = PointNavEnv(TINY, episodes, sensors=False)
    _, info0 = env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(STOP)
    assert terminated and not truncated
    np.testing.assert_array_equal(info["pose"], info0["pose"])
    np.testing.assert_array_equal(info["egomotion"], np.zeros(4))
    assert not info["collided"]
    assert info["distance_to_goal"] >= 1.0 and info["success"] == 0.0 and info["spl"] == 0.0
    assert info["steps"] == 1  # STOP counts as a step
    assert reward == pytest.approx(TINY.task.slack_reward)  # no motion, no progress, no bonus
    with pytest.raises(RuntimeError):
        env.step(MOVE_FORWARD)


def test_success_iff_geodesic_below_036_at_stop(episodes):
    """The same approach STOPs once with 0.36 <= d < 1 (failure) and, in a replay, only once d < 0.36 (success)."""
    env = PointNavEnv(TINY, episodes, sensors=False)
    planner = HeuristicPlanner(env)

    def early_stop(obs):
        d = env.distance_to_goal()
        return STOP if 0.36 <= d < 1.0 else planner.act(obs)

    results = {}
    for name, policy in (("early", early_stop), ("planner", planner.act)):
        infos, rewards, actions, terminated, truncated = run(env, policy, seed=4)
        results[name] = infos[-1]
        assert actions[-1] == STOP and terminated and not truncated
        np.testing.assert_array_equal(infos[-1]["pose"], infos[-2]["pose"])  # STOP does not move the agent
    assert 0.36 <= results["early"]["distance_to_goal"] < 1.0 and results["early"]["success"] == 0.0
    assert results["planner"]["distance_to_goal"] < 0.36 and results["planner"]["success"] == 1.0


def test_500_step_limit_truncates_without_success(episodes):
    env = PointNavEnv(TINY, episodes, sensors=False)
    env.reset(seed=0)
    assert TINY.task.max_episode_steps == 500
    for step in range(1, 500):
        _, _, terminated, truncated, info = env.step(TURN_LEFT)
        assert not terminated and not truncated, step
    _, _, terminated, truncated, info = env.step(TURN_LEFT)
    assert truncated and not terminated
    assert info["steps"] == 500 and info["success"] == 0.0 and info["spl"] == 0.0
    with pytest.raises(RuntimeError):
        env.step(TURN_LEFT)


def test_stop_on_step_500_near_the_goal_succeeds(episodes):
    # HL: STOP counts as a step and success is measured on it; step 500 being a STOP still succeeds.
    env = PointNavEnv(NOISELESS, episodes, sensors=False)
    planner = HeuristicPlanner(env)
    env.reset(seed=0)
    steps = 0
    while (action := planner.act(None)) != STOP:  # the planner stops only within the success distance
        env.step(action)
        steps += 1
    assert env.distance_to_goal() < 0.36 and steps < 400
    while steps < 499:
        env.step(TURN_LEFT)  # noiseless turns keep the position
        steps += 1
    _, _, terminated, truncated, info = env.step(STOP)
    assert info["steps"] == 500
    assert terminated and not truncated and info["success"] == 1.0


# ------------------------------------------------------------------------------ reward, SPL, path, ego
@pytest.fixture(scope="module")
def planner_run(episodes):
    env = PointNavEnv(TINY, episodes, sensors=False)
    planner = HeuristicPlanner(env)
    infos, rewards, actions, terminated, _ = run(env, planner.act, seed=2, index=1)
    assert terminated and infos[-1]["success"] == 1.0
    return infos, rewards, actions


def test_reward_is_slack_plus_geodesic_progress_plus_success_bonus(planner_run):
    infos, rewards, _ = planner_run
    task = TINY.task
    for prev, info, reward in zip(infos, infos[1:], rewards):
        expected = task.slack_reward + (prev["distance_to_goal"] - info["distance_to_goal"])
        expected += task.success_reward * info["success"]
        assert reward == pytest.approx(expected, abs=1e-12)
    assert task.success_reward == 2.5
    assert rewards[-1] == pytest.approx(task.slack_reward + 2.5)  # the STOP: no motion, the flat bonus
    assert all(info["success"] == 0.0 for info in infos[:-1])


def test_a_step_to_an_unresolved_distance_earns_no_progress_and_the_next_step_all_of_it(episodes, monkeypatch):
    """Where the geometry returns inf for the agent's position, the reward stays finite: no progress for that
    step, and the next resolved step earns the change since the last resolved one (never inf or NaN)."""
    env = PointNavEnv(TINY, episodes, sensors=False)
    env.reset(seed=0, options={"episode_index": 1})
    true_distance = env.scene.navgrid.distance_at
    d_start = env.distance_to_goal()
    monkeypatch.setattr(env.scene.navgrid, "distance_at", lambda field_, point: math.inf)
    _, unresolved, _, _, info = env.step(MOVE_FORWARD)
    assert info["distance_to_goal"] == math.inf and unresolved == TINY.task.slack_reward
    monkeypatch.setattr(env.scene.navgrid, "distance_at", true_distance)
    _, resolved, _, _, info = env.step(MOVE_FORWARD)
    assert resolved == pytest.approx(TINY.task.slack_reward + d_start - info["distance_to_goal"], abs=1e-12)
    env.close()


def test_spl_and_soft_spl_from_info_values(planner_run):
    infos, _, _ = planner_run
    d0 = infos[0]["geodesic_distance"]
    assert d0 == infos[0]["distance_to_goal"]  # d0 is the live geodesic at reset
    last = infos[-1]
    assert last["geodesic_distance"] == d0
    assert last["spl"] == pytest.approx(last["success"] * d0 / max(d0, last["path_length"]))
    progress = max(0.0, 1.0 - last["distance_to_goal"] / d0)
    assert last["soft_spl"] == pytest.approx(progress * d0 / max(d0, last["path_length"]))
    assert 0 < last["spl"] <= 1


def test_path_length_is_the_sum_of_step_displacements(planner_run):
    infos, _, _ = planner_run
    total = 0.0
    for prev, info in zip(infos, infos[1:]):
        total += float(np.linalg.norm(info["pose"][:3] - prev["pose"][:3]))
        assert info["path_length"] == pytest.approx(total, abs=1e-9)
    assert total > 0


def test_egomotion_composed_onto_the_previous_pose_gives_the_new_pose(planner_run):
    infos, _, actions = planner_run
    for prev, info in zip(infos, infos[1:]):
        new = compose(prev["pose"], info["egomotion"])
        np.testing.assert_allclose(new[:3], info["pose"][:3], atol=1e-9)
        assert abs(wrap_angle(new[3] - info["pose"][3])) < 1e-9
    turns = [info["egomotion"][3] for info, a in zip(infos[1:], actions) if a in (TURN_LEFT, TURN_RIGHT)]
    assert turns and all(abs(t) > 0 for t in turns)


# ------------------------------------------------------------------------------------------ collisions
def test_walking_into_a_wall_stops_at_it_without_sliding(room_dir):
    # Yaw 30 deg: forward is (-sin 30, -cos 30) = (-0.5, -0.866) in (x, z), so from (2, 2) the agent hits the
    # z = 0 wall obliquely, far from the x = 0 wall; with sliding it would then slide toward -x along the wall.
    yaw = math.radians(30.0)
    heading = np.array([-math.sin(yaw), -math.cos(yaw)])
    env = PointNavEnv(NOISELESS, [room_episode((2.0, 2.0), yaw)], scenes_dir=room_dir, sensors=False)
    _, info = env.reset(seed=0)
    start = info["pose"][[0, 2]].copy()
    grid = env.scene.navgrid
    collided_at = None
    for step in range(1, 20):
        before = info["pose"][[0, 2]].copy()
        _, _, _, _, info = env.step(MOVE_FORWARD)
        after = info["pose"][[0, 2]]
        moved = after - before
        # Every step moves along the heading only: no sideways component, never backwards.
        assert abs(heading[0] * moved[1] - heading[1] * moved[0]) < 1e-9
        assert heading @ moved >= -1e-9
        if info["collided"]:
            if collided_at is None:
                collided_at = step
                assert np.linalg.norm(moved) < 0.25
                stop_point = after.copy()
            else:
                assert np.linalg.norm(after - stop_point) < 1e-3  # pinned, not sliding along the wall
        else:
            assert collided_at is None  # once at the wall it stays collided
            assert np.linalg.norm(moved) == pytest.approx(0.25, abs=1e-9)
    assert collided_at is not None
    # Straight from the start: 1.8 m to reach z = 0.2 along z means 1.8 / cos 30 = 2.08 m, the 9th step.
    assert collided_at == 9
    assert info["collisions"] == 20 - collided_at
    # It stopped at the edge of the navigable area, the 0.20 m clearance from the wall (pulled back 1e-4 m).
    assert 0.2 <= stop_point[1] <= 0.2 + 1e-4 + 1e-6
    assert stop_point[0] == pytest.approx(start[0] + heading[0] * (2.0 - stop_point[1]) / -heading[1], abs=1e-6)
    ahead = stop_point + 0.02 * heading
    assert not grid.is_navigable(np.array([ahead[0], 0.0, ahead[1]]))


def test_turning_at_the_wall_clears_the_collision_flag(room_dir):
    env = PointNavEnv(NOISELESS, [room_episode((2.0, 0.5), 0.0)], scenes_dir=room_dir, sensors=False)
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, _, info = env.step(MOVE_FORWARD)
    assert info["collided"]
    _, _, _, _, info = env.step(TURN_LEFT)
    assert not info["collided"]
    _, _, _, _, info = env.step(STOP)
    assert not info["collided"]  # the sim's collided flag is False after STOP (HABITAT_FACTS section 4)


# -------------------------------------------------------------------------------------- exact motion
def test_noiseless_forward_is_exactly_025_m_and_turns_exactly_30_deg(room_dir):
    env = PointNavEnv(NOISELESS, [room_episode((2.0, 3.0), 0.0)], scenes_dir=room_dir, sensors=False)
    _, info = env.reset(seed=0)
    pose = info["pose"].copy()
    _, _, _, _, info = env.step(MOVE_FORWARD)  # yaw 0 faces -z
    np.testing.assert_allclose(info["pose"], pose + [0.0, 0.0, -0.25, 0.0], atol=1e-12)
    np.testing.assert_allclose(info["egomotion"], [0.0, 0.0, -0.25, 0.0], atol=1e-12)
    assert info["path_length"] == pytest.approx(0.25, abs=1e-12)
    pose = info["pose"].copy()
    _, _, _, _, info = env.step(TURN_LEFT)
    np.testing.assert_allclose(info["pose"][:3], pose[:3], atol=1e-12)
    assert info["pose"][3] - pose[3] == pytest.approx(math.radians(30.0), abs=1e-12)
    np.testing.assert_allclose(info["egomotion"], [0.0, 0.0, 0.0, math.pi / 6], atol=1e-12)
    pose = info["pose"].copy()
    for _ in range(12):  # twelve right turns: back to the same heading, same place
        _, _, _, _, info = env.step(TURN_RIGHT)
    np.testing.assert_allclose(info["pose"][:3], pose[:3], atol=1e-12)
    assert abs(wrap_angle(info["pose"][3] - pose[3])) < 1e-9
    assert info["path_length"] == pytest.approx(0.25, abs=1e-12)  # turns add no path length


def test_noisy_forward_is_not_exactly_025_m(episodes):
    # The control for the exact-motion test: with the challenge noise (multiplier 0.5) steps vary.
    env = PointNavEnv(TINY, episodes, sensors=False)
    env.reset(seed=0)
    lengths = []
    for _ in range(5):
        _, _, _, _, info = env.step(TURN_LEFT)
    for _ in range(3):
        before = env.pose.copy()
        _, _, _, _, info = env.step(MOVE_FORWARD)
        if not info["collided"]:
            lengths.append(float(np.linalg.norm(info["pose"][:3] - before[:3])))
    assert lengths and all(abs(x - 0.25) > 1e-6 for x in lengths)
