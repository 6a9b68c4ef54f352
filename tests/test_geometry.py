"""Frames, poses, egomotion, quaternions, the point goal and the camera model of mapless.geometry.

Every reference here is written out independently of the module (explicit matrices, scipy rotations, Habitat's
pointgoal formula), so a sign or axis error in geometry.py shows up as a failure. Tolerances are float64
round-off (1e-9 and below) unless stated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapless.geometry import (
    camera_intrinsics,
    camera_to_world,
    cartesian_to_polar,
    compose,
    forward_vector,
    inverse,
    make_pose,
    move_goal,
    pixel_rays,
    polar_goal,
    polar_to_cartesian,
    quaternion_to_yaw,
    relative,
    right_vector,
    to_agent_frame,
    wrap_angle,
    yaw_to_quaternion,
)

ATOL = 1e-9
TURN = math.radians(30.0)


def _angle_diff(a, b):
    """Smallest signed difference of two angles (radians), elementwise."""
    return np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))


def _random_poses(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    pos = rng.uniform(-10.0, 10.0, size=(*shape, 3))
    yaw = rng.uniform(-math.pi, math.pi, size=shape)
    return np.concatenate([pos, yaw[..., None]], axis=-1)


def _assert_pose_close(a: np.ndarray, b: np.ndarray, atol: float = ATOL) -> None:
    np.testing.assert_allclose(a[..., :3], b[..., :3], atol=atol, rtol=0)
    np.testing.assert_allclose(_angle_diff(a[..., 3], b[..., 3]), 0.0, atol=atol)


def _world_from_agent(pose: np.ndarray) -> np.ndarray:
    """4x4 world-from-agent matrix written from the docstring: rotation about +y by yaw, then translation."""
    c, s = math.cos(pose[3]), math.sin(pose[3])
    m = np.eye(4)
    m[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    m[:3, 3] = pose[:3]
    return m


# ------------------------------------------------------------------------------------------- poses
def test_compose_with_inverse_is_identity():
    rng = np.random.default_rng(0)
    for pose in _random_poses(rng, (200,)):
        _assert_pose_close(compose(pose, inverse(pose)), np.zeros(4))
        _assert_pose_close(compose(inverse(pose), pose), np.zeros(4))


def test_compose_matches_matrix_product():
    """compose(p, m) is the rigid-motion product T(p) @ T(m) (the egomotion is in p's agent frame)."""
    rng = np.random.default_rng(1)
    poses, motions = _random_poses(rng, (100,)), _random_poses(rng, (100,))
    for p, m in zip(poses, motions):
        t = _world_from_agent(p) @ _world_from_agent(m)
        out = compose(p, m)
        np.testing.assert_allclose(out[:3], t[:3, 3], atol=ATOL)
        np.testing.assert_allclose(_world_from_agent(out)[:3, :3], t[:3, :3], atol=ATOL)


def test_relative_round_trips():
    rng = np.random.default_rng(2)
    a, b, m = _random_poses(rng, (300,)), _random_poses(rng, (300,)), _random_poses(rng, (300,))
    for p, q, mo in zip(a, b, m):
        _assert_pose_close(compose(p, relative(p, q)), q)
        _assert_pose_close(relative(p, compose(p, mo)), mo)


@pytest.mark.parametrize("shape", [(7,), (3, 5), (2, 3, 4)])
def test_vectorized_shapes_match_elementwise(shape):
    rng = np.random.default_rng(3)
    a, b = _random_poses(rng, shape), _random_poses(rng, shape)
    comp, inv, rel = compose(a, b), inverse(a), relative(a, b)
    assert comp.shape == inv.shape == rel.shape == (*shape, 4)
    for idx in np.ndindex(*shape):
        np.testing.assert_allclose(comp[idx], compose(a[idx], b[idx]), atol=1e-12)
        np.testing.assert_allclose(inv[idx], inverse(a[idx]), atol=1e-12)
        np.testing.assert_allclose(rel[idx], relative(a[idx], b[idx]), atol=1e-12)
    _assert_pose_close(compose(a, inverse(a)), np.zeros((*shape, 4)))
    _assert_pose_close(compose(a, rel), b)


def test_compose_broadcasts_one_motion_over_many_poses():
    rng = np.random.default_rng(4)
    poses = _random_poses(rng, (4, 6))
    motion = np.array([0.1, 0.0, -0.25, 0.3])
    out = compose(poses, motion)
    assert out.shape == (4, 6, 4)
    for idx in np.ndindex(4, 6):
        np.testing.assert_allclose(out[idx], compose(poses[idx], motion), atol=1e-12)


@pytest.mark.parametrize("direction", [+1, -1])
def test_twelve_turns_restore_heading(direction):
    start = make_pose([1.5, 0.2, -3.0], 0.7)
    pose = start
    headings = []
    for _ in range(12):
        pose = compose(pose, np.array([0.0, 0.0, 0.0, direction * TURN]))
        headings.append(pose[3])
    _assert_pose_close(pose, start, atol=1e-12)
    # The intermediate headings are the 12 distinct multiples of 30 deg (no turn is lost or doubled).
    steps = np.round(_angle_diff(np.array(headings), start[3]) / TURN).astype(int) % 12
    assert sorted(steps.tolist()) == list(range(12))
    # TURN_LEFT (+) turns counter-clockwise seen from above: forward rotates from -z toward -x.
    first = compose(make_pose([0, 0, 0], 0.0), np.array([0.0, 0.0, 0.0, direction * TURN]))
    assert np.sign(forward_vector(first[3])[0]) == -direction


def test_forward_step_directions():
    step = np.array([0.0, 0.0, -0.25, 0.0])
    np.testing.assert_allclose(compose(make_pose([0, 0, 0], 0.0), step), [0.0, 0.0, -0.25, 0.0], atol=1e-12)
    np.testing.assert_allclose(compose(make_pose([0, 0, 0], math.pi / 2), step)[:3], [-0.25, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(compose(make_pose([0, 0, 0], -math.pi / 2), step)[:3], [0.25, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(compose(make_pose([0, 0, 0], math.pi), step)[:3], [0.0, 0.0, 0.25], atol=1e-12)
    # A step to the agent's right (+x in its frame) at yaw +90 deg goes to world -z.
    np.testing.assert_allclose(compose(make_pose([0, 0, 0], math.pi / 2), np.array([0.25, 0, 0, 0]))[:3],
                               [0.0, 0.0, -0.25], atol=1e-12)
    rng = np.random.default_rng(5)
    for yaw in rng.uniform(-math.pi, math.pi, 20):
        pose = make_pose(rng.uniform(-5, 5, 3), yaw)
        np.testing.assert_allclose(compose(pose, step)[:3] - pose[:3], 0.25 * forward_vector(yaw), atol=1e-12)
        np.testing.assert_allclose(compose(pose, np.array([0.1, 0, 0, 0]))[:3] - pose[:3],
                                   0.1 * right_vector(yaw), atol=1e-12)
        # right = forward x up (right-handed, y up).
        np.testing.assert_allclose(np.cross(forward_vector(yaw), [0, 1, 0]), right_vector(yaw), atol=1e-12)


def test_wrap_angle_range():
    a = np.linspace(-20.0, 20.0, 4001)
    w = wrap_angle(a)
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    np.testing.assert_allclose(_angle_diff(w, a), 0.0, atol=1e-12)
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert isinstance(wrap_angle(3.0), float)


# ------------------------------------------------------------------------------------------- quaternions
def test_quaternion_round_trip():
    for yaw in np.linspace(-math.pi + 1e-6, math.pi - 1e-6, 97):
        q = yaw_to_quaternion(yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        assert quaternion_to_yaw(q) == pytest.approx(yaw, abs=1e-12)
        assert quaternion_to_yaw(-q) == pytest.approx(yaw, abs=1e-12)  # q and -q are one rotation
        assert quaternion_to_yaw(3.0 * q) == pytest.approx(yaw, abs=1e-12)  # not normalized


def test_quaternion_matches_scipy_rotation_about_y():
    rng = np.random.default_rng(6)
    for yaw in rng.uniform(-math.pi, math.pi, 50):
        q_ref = Rotation.from_euler("y", yaw).as_quat()  # scipy is (x, y, z, w), scalar last, as Habitat files
        q = yaw_to_quaternion(yaw)
        assert min(np.abs(q - q_ref).max(), np.abs(q + q_ref).max()) < 1e-12
        # The rotated -z axis is the forward vector of the yaw.
        np.testing.assert_allclose(Rotation.from_quat(q).apply([0, 0, -1]), forward_vector(yaw), atol=1e-12)


def test_known_habitat_quaternions():
    # Habitat episode files store start_rotation as (x, y, z, w).
    assert quaternion_to_yaw([0.0, 0.0, 0.0, 1.0]) == pytest.approx(0.0, abs=1e-12)
    s = math.sqrt(0.5)
    assert quaternion_to_yaw([0.0, s, 0.0, s]) == pytest.approx(math.pi / 2, abs=1e-12)  # faces -x
    assert quaternion_to_yaw([0.0, -s, 0.0, s]) == pytest.approx(-math.pi / 2, abs=1e-12)  # faces +x
    assert abs(_angle_diff(quaternion_to_yaw([0.0, 1.0, 0.0, 0.0]), math.pi)) < 1e-12  # faces +z
    # A Gibson-style episode quaternion, rotation about +y by 2 * atan2(0.9659, 0.2588) = 150 deg.
    assert quaternion_to_yaw([0.0, 0.9659258262890683, 0.0, 0.25881904510252074]) == pytest.approx(
        math.radians(150.0), abs=1e-9)
    # A rotation with a small tilt: the heading is that of the rotated -z axis projected on the floor.
    rot = Rotation.from_euler("y", 1.1) * Rotation.from_euler("x", 0.05)
    fwd = rot.apply([0.0, 0.0, -1.0])
    assert quaternion_to_yaw(rot.as_quat()) == pytest.approx(math.atan2(-fwd[0], -fwd[2]), abs=1e-12)
    assert quaternion_to_yaw(rot.as_quat()) == pytest.approx(1.1, abs=1e-12)
    with pytest.raises(ValueError):
        quaternion_to_yaw([0.0, 0.0, 0.0, 0.0])


# ------------------------------------------------------------------------------------------- point goal
def _habitat_pointgoal(position: np.ndarray, yaw: float, goal: np.ndarray) -> np.ndarray:
    """HL PointGoalSensor (HABITAT_FACTS section 4): v = R^-1 (goal - position), phi = atan2(v_x, -v_z),
    observation [rho, -phi]; R from an (x, y, z, w) quaternion via scipy."""
    rot = Rotation.from_quat(Rotation.from_euler("y", yaw).as_quat())
    v = rot.inv().apply(np.asarray(goal, dtype=np.float64) - np.asarray(position, dtype=np.float64))
    rho = math.hypot(v[0], v[2])
    phi = math.atan2(v[0], -v[2])
    return np.array([rho, -phi])


def test_polar_goal_cardinal_directions():
    pose = make_pose([1.0, 0.0, 2.0], 0.0)
    np.testing.assert_allclose(polar_goal(pose, np.array([1.0, 0.0, -1.0])), [3.0, 0.0], atol=1e-12)  # ahead
    np.testing.assert_allclose(polar_goal(pose, np.array([-1.0, 0.0, 2.0])), [2.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(polar_goal(pose, np.array([3.0, 0.0, 2.0])), [2.0, -math.pi / 2], atol=1e-12)
    behind = polar_goal(pose, np.array([1.0, 0.0, 4.0]))
    assert behind[0] == pytest.approx(2.0) and abs(abs(behind[1]) - math.pi) < 1e-12
    # After turning left by 90 deg the agent faces -x, so the former left goal is straight ahead.
    turned = make_pose([1.0, 0.0, 2.0], math.pi / 2)
    np.testing.assert_allclose(polar_goal(turned, np.array([-1.0, 0.0, 2.0])), [2.0, 0.0], atol=1e-12)
    # The height difference is dropped.
    np.testing.assert_allclose(polar_goal(pose, np.array([1.0, 5.0, -1.0])), [3.0, 0.0], atol=1e-12)


def test_polar_goal_matches_habitat_pointgoal_formula():
    rng = np.random.default_rng(7)
    for _ in range(300):
        pose = _random_poses(rng, ())
        goal = rng.uniform(-10.0, 10.0, 3)
        ours = polar_goal(pose, goal)
        ref = _habitat_pointgoal(pose[:3], pose[3], goal)
        assert ours[0] == pytest.approx(ref[0], abs=1e-9)
        assert abs(_angle_diff(ours[1], ref[1])) < 1e-9
        # polar <-> cartesian round trip of the agent-frame vector
        xz = to_agent_frame(pose, goal)
        np.testing.assert_allclose(polar_to_cartesian(cartesian_to_polar(xz)), xz, atol=1e-9)


def test_move_goal_tracks_world_goal_over_random_walk():
    rng = np.random.default_rng(8)
    pose = make_pose([0.5, 0.0, -1.0], 0.3)
    goal = np.array([4.0, 0.0, -7.0])
    goal_xz = to_agent_frame(pose, goal)
    for step in range(2000):
        kind = rng.integers(3)
        if kind == 0:
            motion = np.array([rng.normal(0.0, 0.04), 0.0, -0.25 + rng.normal(0.0, 0.04), rng.normal(0.0, 0.08)])
        else:
            motion = np.array([rng.normal(0.0, 0.02), 0.0, rng.normal(0.0, 0.03),
                               (1 if kind == 1 else -1) * TURN + rng.normal(0.0, 0.06)])
        pose = compose(pose, motion)
        goal_xz = move_goal(goal_xz, motion)
        true = polar_goal(pose, goal)
        tracked = cartesian_to_polar(goal_xz)
        assert tracked[0] == pytest.approx(true[0], abs=1e-9), step
        assert abs(_angle_diff(tracked[1], true[1])) < 1e-9 or true[0] < 1e-9, step


# ------------------------------------------------------------------------------------------- camera
def test_intrinsics_of_the_challenge_camera():
    fx, fy, cx, cy = camera_intrinsics(640, 360, 70.0)
    assert fx == pytest.approx(457.0, abs=0.05)
    assert fx == pytest.approx(320.0 / math.tan(math.radians(35.0)), rel=1e-12)
    assert fy == fx
    assert (cx, cy) == (320.0, 180.0)
    # The image edge column's outer border lies at half the HFOV.
    assert math.degrees(math.atan((640 - cx) / fx)) == pytest.approx(35.0, abs=1e-9)


def _project(pose: np.ndarray, mount_h: float, pitch_deg: float, w: int, h: int, hfov: float,
             point_w: np.ndarray) -> tuple[float, float, float]:
    """(u, v, z-depth) of a world point: u right, v down, measured in pixels from the image's top-left corner."""
    cam = np.linalg.inv(camera_to_world(pose, mount_h, pitch_deg)) @ np.append(point_w, 1.0)
    fx, fy, cx, cy = camera_intrinsics(w, h, hfov)
    z = -cam[2]
    return cx + fx * cam[0] / z, cy - fy * cam[1] / z, z


def test_point_on_optical_axis_hits_principal_point():
    rng = np.random.default_rng(9)
    for _ in range(20):
        pose = _random_poses(rng, ())
        pitch = float(rng.uniform(-30.0, 10.0))
        m = camera_to_world(pose, 0.88, pitch)
        dist = float(rng.uniform(0.5, 8.0))
        point = (m @ np.array([0.0, 0.0, -dist, 1.0]))[:3]
        u, v, z = _project(pose, 0.88, pitch, 640, 360, 70.0, point)
        assert (u, v) == (pytest.approx(320.0, abs=1e-9), pytest.approx(180.0, abs=1e-9))
        assert z == pytest.approx(dist, abs=1e-12)


def test_camera_mount_and_pitch():
    pose = make_pose([1.0, 0.5, 2.0], 0.0)
    m = camera_to_world(pose, 0.88, -20.0)
    np.testing.assert_allclose(m[:3, 3], [1.0, 1.38, 2.0], atol=1e-12)
    axis = m[:3, :3] @ np.array([0.0, 0.0, -1.0])  # optical axis: forward and 20 deg down
    np.testing.assert_allclose(axis, [0.0, -math.sin(math.radians(20)), -math.cos(math.radians(20))], atol=1e-12)
    # At yaw +90 deg the camera looks toward -x (and down); its image right is world -z.
    m = camera_to_world(make_pose([0, 0, 0], math.pi / 2), 0.88, -20.0)
    axis = m[:3, :3] @ np.array([0.0, 0.0, -1.0])
    assert axis[0] < -0.9 and axis[1] < 0 and abs(axis[2]) < 1e-12
    np.testing.assert_allclose(m[:3, :3] @ np.array([1.0, 0.0, 0.0]), [0.0, 0.0, -1.0], atol=1e-12)


def test_pixel_rays_pass_through_pixel_centres():
    w, h, hfov = 65, 37, 70.0
    rays = pixel_rays(w, h, hfov)
    assert rays.shape == (h, w, 3)
    np.testing.assert_array_equal(rays[..., 2], -1.0)
    np.testing.assert_allclose(rays[h // 2, w // 2], [0.0, 0.0, -1.0], atol=1e-12)  # odd size: centre pixel
    pose = make_pose([0.3, 0.0, -0.2], 0.4)
    m = camera_to_world(pose, 0.88, -20.0)
    for row, col in [(0, 0), (0, w - 1), (h - 1, 0), (10, 40), (h - 1, w - 1)]:
        point = (m @ np.append(3.0 * rays[row, col], 1.0))[:3]
        u, v, z = _project(pose, 0.88, -20.0, w, h, hfov, point)
        assert u == pytest.approx(col + 0.5, abs=1e-9) and v == pytest.approx(row + 0.5, abs=1e-9)
        assert z == pytest.approx(3.0, abs=1e-12)
    # row 0 is the top of the image: its rays point up in the camera frame; col 0 points left.
    assert rays[0, w // 2, 1] > 0 and rays[-1, w // 2, 1] < 0 and rays[h // 2, 0, 0] < 0
