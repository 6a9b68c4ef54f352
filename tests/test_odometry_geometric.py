"""Geometric and fused odometry on rendered scenes with known motion: exact recovery, the flat-wall degeneracy held
by the prior, collisions, a far-off prior, frames without walls; plus the frame-to-points steps against loops.

Frames come from the package's renderer at the cpu preset's 160 x 90. "Noise-free" frames are the clean render
downsampled as the Redwood model does (each 2x2 block reads its even row / column pixel) and normalized, used with
the identity calibration and a config without the Redwood model (``CLEAN``); "noisy" frames are the full sensor
model (distortion, disparity noise, quantization) with the sensor's calibration.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mapless.config import CPU, SensorNoiseConfig, config_from_dict
from mapless.geometry import compose
from mapless.odometry.calibration import DepthCalibration
from mapless.odometry.cloud import block_depth, frame_cloud
from mapless.odometry.geometric import FusedOdometry, GeometricOdometry, action_prior
from mapless.odometry.interface import OdometryEstimate
from mapless.scenes.shapes import with_textures
from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.sim.actuation_noise import sample_egomotion
from mapless.sim.renderer import Renderer
from mapless.sim.sensor_noise import clip_and_normalize_depth
from mapless.plain import config_differences
from mapless.vo.train import resume_ignores
from rendered_rooms import NO_TEXTURES, START, floor, room, wall

CAMERA = CPU.camera
IDENTITY = DepthCalibration.identity()
CLEAN = replace(CPU, sensor_noise=SensorNoiseConfig(rgb_intensity=0.0, redwood_enabled=False))
"""The config of noise-free frames: no Redwood model, so the points' noise model is only ``point_sd_m``."""


def _flat_wall():
    """One wall across the view 3 m ahead of START (normal along START's heading) and the floor."""
    forward = np.array([-math.sin(START[3]), -math.cos(START[3])])
    right = np.array([math.cos(START[3]), -math.sin(START[3])])
    centre = START[[0, 2]] + 3.0 * forward
    return with_textures([floor(), wall(centre - 20 * right, centre + 20 * right)], NO_TEXTURES)


@pytest.fixture(scope="module")
def clean_renderer():
    r = Renderer(CAMERA)
    yield r
    r.release()


def _noise_free_obs(renderer, scene, pose) -> dict[str, np.ndarray]:
    renderer.set_scene(scene)
    _, depth = renderer.render_clean(pose)
    blocks = np.repeat(np.repeat(depth[::2, ::2], 2, 0), 2, 1)[: depth.shape[0], : depth.shape[1]]
    obs = clip_and_normalize_depth(blocks, CAMERA.min_depth_m, CAMERA.max_depth_m, True)
    return {"depth": obs, "rgb": np.zeros((*depth.shape, 3), np.uint8)}


def _pair(renderer, scene, motion, start=START):
    return _noise_free_obs(renderer, scene, start), _noise_free_obs(renderer, scene, compose(start, motion))


class _FixedPrior:
    """An odometry that always answers ``motion`` with ``covariance``."""

    def __init__(self, motion, covariance):
        self.motion, self.covariance = np.asarray(motion, float), np.asarray(covariance, float)

    def reset(self, observations):
        pass

    def estimate(self, before, after, action):
        covariance = None if self.covariance is None else self.covariance.copy()
        return OdometryEstimate(self.motion.copy(), covariance, "prior")


MOTIONS = [
    (MOVE_FORWARD, np.array([0.02, 0.0, -0.24, math.radians(2.0)])),
    (TURN_LEFT, np.array([0.03, 0.0, -0.01, math.radians(33.0)])),
    (TURN_RIGHT, np.array([-0.02, 0.0, 0.015, -math.radians(27.0)])),
]


@pytest.mark.parametrize("action,motion", MOTIONS)
def test_noise_free_room_is_recovered_exactly(clean_renderer, action, motion):
    """Started 3 cm and 1.5 deg off under a broad prior (10 cm, 6 deg), the ICP lands within 1.5 mm and 0.02 deg;
    the geometric odometry (action-mean prior, up to 4 cm and 2 deg off, whose 3 cm sideways sd for turns the room
    constrains less well) within 5 mm and 0.1 deg."""
    before, after = _pair(clean_renderer, room(), motion)
    start = motion + np.array([0.03, 0.0, -0.03, math.radians(1.5)])
    broad = FusedOdometry(_FixedPrior(start, np.diag([0.1**2, 0.1**2, 0.1**2])), CLEAN, IDENTITY)
    est = broad.estimate(before, after, action)
    assert est.status == "icp"
    assert est.motion.shape == (4,) and est.motion.dtype == np.float64 and est.motion[1] == 0.0
    np.testing.assert_allclose(est.motion[[0, 2]], motion[[0, 2]], atol=1.5e-3)
    assert abs(est.motion[3] - motion[3]) < math.radians(0.02)
    assert est.covariance.shape == (3, 3) and np.all(np.linalg.eigvalsh(est.covariance) > 0)
    odometry = GeometricOdometry(CLEAN, IDENTITY)
    odometry.reset(before)
    est = odometry.estimate(before, after, action)
    assert est.status == "icp"
    np.testing.assert_allclose(est.motion[[0, 2]], motion[[0, 2]], atol=5e-3)
    assert abs(est.motion[3] - motion[3]) < math.radians(0.1)


def test_flat_wall_keeps_the_prior_along_the_wall(clean_renderer):
    """Facing one flat wall, sliding along it changes nothing the depth sees: the fused estimate takes the depth
    (normal distance, yaw) and keeps the prior's sideways value and variance."""
    motion = np.array([0.05, 0.0, -0.22, math.radians(3.0)])
    before, after = _pair(clean_renderer, _flat_wall(), motion)
    prior_motion = np.array([0.02, 0.0, -0.25, math.radians(1.0)])
    prior_cov = np.diag([0.03**2, 0.03**2, 0.02**2])
    est = FusedOdometry(_FixedPrior(prior_motion, prior_cov), CLEAN, IDENTITY).estimate(before, after, MOVE_FORWARD)
    assert est.status == "icp"
    # The wall's normal is START's heading: express both in START's frame (x along the wall, z along the normal).
    assert abs(est.motion[2] - motion[2]) < 2e-3
    assert abs(est.motion[3] - motion[3]) < math.radians(0.05)
    # Yaw and normal distance are known; along the wall (x, given yaw) the estimate stays at the prior's value
    # carried by the yaw correction: the prior's x, within 5 mm, and its variance.
    assert abs(est.motion[0] - prior_motion[0]) < 5e-3
    assert est.covariance[0, 0] > 0.5 * prior_cov[0, 0]
    assert est.covariance[1, 1] < 1e-3 * prior_cov[1, 1]


@pytest.mark.parametrize("moved_m", [0.0, 0.1])
@pytest.mark.parametrize("actuation_multiplier", [0.5, 0.0])
def test_collision_comes_out_as_no_or_truncated_motion(clean_renderer, moved_m, actuation_multiplier):
    """A forward step stopped by a collision after 0 or 0.1 m: the action-mean prior says 0.26 m (0.25 m, with
    no other uncertainty than the collision allowance, under noiseless actuation); the depth says what happened."""
    config = replace(CLEAN, actuation=replace(CLEAN.actuation, multiplier=actuation_multiplier))
    motion = np.array([0.0, 0.0, -moved_m, 0.0])
    before, after = _pair(clean_renderer, room(), motion)
    est = GeometricOdometry(config, IDENTITY).estimate(before, after, MOVE_FORWARD)
    assert est.status == "icp"
    np.testing.assert_allclose(est.motion, motion, atol=2e-3)


def test_noisy_collision_pair_is_about_zero():
    """Same pose, two frames of the full sensor noise (distortion, disparity noise, quantization), the sensor's
    calibration and the learned prior's covariance centred on a 25 cm step: the estimate is within 1 cm and
    0.1 deg of no motion."""
    noise = SensorNoiseConfig(rgb_intensity=0.0)
    renderer = Renderer(CAMERA, noise)
    renderer.set_scene(room())
    frames = [{"depth": renderer.render(START, seed)[1][..., None]} for seed in (1, 2)]
    renderer.release()
    prior = _FixedPrior([0.0, 0.0, -0.25, 0.0], np.diag([0.03**2, 0.03**2, 0.02**2]))
    est = FusedOdometry(prior, replace(CPU, sensor_noise=noise)).estimate(frames[0], frames[1], MOVE_FORWARD)
    assert est.status == "icp"
    assert math.hypot(est.motion[0], est.motion[2]) < 0.01 and abs(est.motion[3]) < math.radians(0.1)


def _no_retry(config):
    return replace(config, odometry=replace(config.odometry, gate_retry=False))


def test_a_far_off_prior_does_not_jump(clean_renderer):
    """A prior 10 cm and 3 deg off converges to the truth. One 1.3 m and 40 deg off lies where the depth has only
    wrong matches: whatever the ICP finds from it, the estimate never leaves the gate (8 prior sds, the forward
    step's collision allowance included), or, where a gate was met, the retry with the widened prior found the truth."""
    action, motion = MOTIONS[0]
    before, after = _pair(clean_renderer, room(), motion)
    near = motion + np.array([0.08, 0.0, -0.06, math.radians(3.0)])
    est = FusedOdometry(_FixedPrior(near, np.diag([0.05**2, 0.05**2, 0.03**2])), CLEAN, IDENTITY).estimate(
        before, after, action)
    assert est.status == "icp"
    np.testing.assert_allclose(est.motion, motion, atol=2e-3)
    far = motion + np.array([1.0, 0.0, 0.8, math.radians(40.0)])
    for config in (_no_retry(CLEAN), CLEAN):
        for sd in (0.01, 0.05, 0.2):
            covariance = np.eye(3) * sd**2
            est = FusedOdometry(_FixedPrior(far, covariance), config, IDENTITY).estimate(before, after, action)
            assert np.all(np.isfinite(est.motion))
            if est.status == "retry:icp":
                assert config.odometry.gate_retry
                np.testing.assert_allclose(est.motion, motion, atol=2e-3)
                continue
            gate = covariance + np.diag([0.0, CPU.odometry.collision_sd_m**2, 0.0])
            delta = (est.motion - far)[[0, 2, 3]]
            assert delta @ np.linalg.solve(gate, delta) <= CPU.odometry.gate_sigmas**2


def test_a_confident_prior_far_from_the_depth_is_gated(clean_renderer):
    """A prior 15 cm off with 1 cm sd: the depth moves the estimate over 10 sd away, beyond the gate (8). Without
    the retry the prior comes back as it was (status 'prior:gate'); with it (the default) the ICP from the same
    prior widened by the actuation noise passes its gate and is taken ('retry:icp'), the truth. The same prior with
    5 cm sd is corrected at once."""
    action, motion = MOTIONS[0]
    before, after = _pair(clean_renderer, room(), motion)
    prior_motion = motion + np.array([0.15, 0.0, 0.0, 0.0])
    tight = FusedOdometry(_FixedPrior(prior_motion, np.eye(3) * 0.01**2), _no_retry(CLEAN), IDENTITY)
    est = tight.estimate(before, after, action)
    assert est.status == "prior:gate"
    np.testing.assert_array_equal(est.motion, prior_motion)
    est = FusedOdometry(_FixedPrior(prior_motion, np.eye(3) * 0.01**2), CLEAN, IDENTITY).estimate(
        before, after, action)
    assert est.status == "retry:icp"
    np.testing.assert_allclose(est.motion, motion, atol=2e-3)
    loose = FusedOdometry(_FixedPrior(prior_motion, np.eye(3) * 0.05**2), CLEAN, IDENTITY)
    est = loose.estimate(before, after, action)
    assert est.status == "icp"
    np.testing.assert_allclose(est.motion, motion, atol=2e-3)


def test_a_gated_step_is_retried_once_with_the_prior_widened_by_the_actuation_noise(monkeypatch):
    """The retry starts at the VO's estimate (dy set to 0) with its covariance plus the actuation noise's, gates with
    that plus the collision allowance, and is taken only when it passes; otherwise the VO's estimate comes back with
    'prior:gate'. With ``gate_retry`` off there is no second ICP."""
    from mapless.odometry.geometric import IcpRefiner, collision_allowance

    vo_motion, vo_cov = np.array([0.01, 0.2, -0.24, 0.05]), np.diag([0.02**2, 0.015**2, 0.01**2])
    calls = []

    def fake_refine(outcomes):
        def refine(self, before, after, prior, gate_covariance):
            calls.append((prior.motion.copy(), prior.covariance.copy(), gate_covariance.copy()))
            status = outcomes[len(calls) - 1]
            if status == "icp":
                return OdometryEstimate(np.array([0.0, 0.0, -0.25, 0.001]), np.eye(3) * 1e-6, "icp")
            return OdometryEstimate(prior.motion, prior.covariance, status)
        return refine

    action = MOVE_FORWARD
    actuation = action_prior(action, CPU.motion, CPU.actuation, CPU.odometry.collision_sd_m)
    for outcomes, status in ((["prior:gate", "icp"], "retry:icp"), (["prior:gate", "prior:gate"], "prior:gate"),
                             (["icp"], "icp")):
        calls.clear()
        monkeypatch.setattr(IcpRefiner, "refine", fake_refine(outcomes))
        est = FusedOdometry(_FixedPrior(vo_motion, vo_cov), CPU, IDENTITY).estimate({}, {}, action)
        assert est.status == status and len(calls) == len(outcomes)
        if status == "prior:gate":
            np.testing.assert_array_equal(est.motion, [0.01, 0.0, -0.24, 0.05])
        if len(calls) == 2:
            start, prior_cov, gate = calls[1]
            np.testing.assert_array_equal(start, [0.01, 0.0, -0.24, 0.05])
            np.testing.assert_allclose(prior_cov, vo_cov + actuation.covariance)
            np.testing.assert_allclose(gate, prior_cov + collision_allowance(action, CPU.odometry.collision_sd_m))
    calls.clear()
    monkeypatch.setattr(IcpRefiner, "refine", fake_refine(["prior:gate"]))
    est = FusedOdometry(_FixedPrior(vo_motion, vo_cov), _no_retry(CPU), IDENTITY).estimate({}, {}, action)
    assert est.status == "prior:gate" and len(calls) == 1


def test_unusable_priors(clean_renderer):
    """A prior that is NaN gives way to the action prior; one with zero covariance (certain) is kept; one without
    covariance gets the actuation noise's and is corrected."""
    action, motion = MOTIONS[0]
    before, after = _pair(clean_renderer, room(), motion)
    nan = FusedOdometry(_FixedPrior(np.full(4, np.nan), np.eye(3)), CLEAN, IDENTITY).estimate(before, after, action)
    assert nan.status == "action:icp"
    np.testing.assert_allclose(nan.motion, motion, atol=2e-3)
    certain_motion = motion + np.array([0.03, 0.0, 0.0, 0.0])
    certain = FusedOdometry(_FixedPrior(certain_motion, np.zeros((3, 3))), CLEAN, IDENTITY)
    np.testing.assert_allclose(certain.estimate(before, after, action).motion, certain_motion, atol=1e-6)
    unknown = _FixedPrior(motion + np.array([0.02, 0.0, 0.01, 0.01]), np.eye(3))
    unknown.covariance = None
    est = FusedOdometry(unknown, CLEAN, IDENTITY).estimate(before, after, action)
    assert est.status == "icp"
    np.testing.assert_allclose(est.motion, motion, atol=2e-3)


def test_odometry_config_round_trips_and_validates():
    """Round trip; checkpoints written before the odometry section still resume; bad values are refused."""
    assert config_from_dict(CPU.to_dict()) == CPU
    saved = {key: value for key, value in CPU.to_dict().items() if key != "odometry"}
    assert config_from_dict(saved) == CPU
    assert config_differences(saved, CPU.to_dict(), resume_ignores()) == []
    for bad in ({"normal_window": 4}, {"min_correspondence_m": 0.5}, {"calibration_layout": "80x100x4"},
                {"gate_sigmas": 0.0}):
        with pytest.raises(ValueError):
            replace(CPU.odometry, **bad)


def test_frames_without_walls_fall_back_to_the_prior(clean_renderer):
    """All-invalid depth (a wall nearer than the minimum depth reads 0), all beyond range, NaN, and a view of the
    bare floor: the action prior (geometric) or the given prior (fused), finite, status 'prior:few_points'."""
    shape = (CAMERA.height, CAMERA.width, 1)
    floor_only = _noise_free_obs(clean_renderer, with_textures([floor()], NO_TEXTURES), START)
    good = _noise_free_obs(clean_renderer, room(), START)
    frames = [np.zeros(shape, np.float32), np.ones(shape, np.float32), np.full(shape, np.nan, np.float32),
              floor_only["depth"]]
    prior_motion = np.array([0.01, 0.0, -0.2, 0.01])
    for depth in frames:
        bad = {"depth": depth}
        for before, after in ((good, bad), (bad, good)):
            geometric = GeometricOdometry(CLEAN, IDENTITY).estimate(before, after, MOVE_FORWARD)
            mean = action_prior(MOVE_FORWARD, CPU.motion, CPU.actuation, CPU.odometry.collision_sd_m)
            assert geometric.status == "prior:few_points"
            np.testing.assert_array_equal(geometric.motion, mean.motion)
            fused = FusedOdometry(_FixedPrior(prior_motion, np.eye(3) * 1e-3), CLEAN, IDENTITY).estimate(
                before, after, MOVE_FORWARD)
            assert fused.status == "prior:few_points" and np.all(np.isfinite(fused.motion))
            np.testing.assert_array_equal(fused.motion, prior_motion)
    stop = GeometricOdometry(CLEAN, IDENTITY).estimate(good, good, STOP)
    np.testing.assert_array_equal(stop.motion, np.zeros(4))


def test_action_prior_matches_the_actuation_noise():
    """Mean within 4 standard errors and sd within 5 % of 4000 draws of the actuation model, per action."""
    rng = np.random.default_rng(0)
    for action in (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT):
        prior = action_prior(action, CPU.motion, CPU.actuation)
        draws = np.array([sample_egomotion(action, CPU.motion, CPU.actuation, rng) for _ in range(4000)])
        planar = draws[:, [0, 2, 3]]
        sd = planar.std(0)
        assert np.all(np.abs(planar.mean(0) - prior.motion[[0, 2, 3]]) < 4 * sd / math.sqrt(len(draws)))
        np.testing.assert_allclose(np.sqrt(np.diag(prior.covariance)), sd, rtol=0.05)


def test_block_depth_is_the_median_disparity_of_valid_readings():
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.5, 8.0, (9, 13))
    depth[rng.random(depth.shape) < 0.3] = 0.0
    got = block_depth(depth)
    assert got.shape == (5, 7)
    for a in range(5):
        for b in range(7):
            readings = depth[2 * a : 2 * a + 2, 2 * b : 2 * b + 2]
            readings = readings[readings > 0]
            want = 1.0 / np.median(1.0 / readings) if readings.size else 0.0
            assert got[a, b] == pytest.approx(want, rel=1e-12, abs=0.0)


def test_cloud_points_lie_on_the_walls(clean_renderer):
    """Noise-free room: every kept point is within 1 mm of a wall, box or pillar face; its normal is that face's to
    within 2.6 deg for 90 % of the points and within 30 deg for 95 % (normals are fitted over 3 x 3 blocks: points
    next to a corner see some of the other face, and the planarity test, at 1.5 x the 1 cm point sd, keeps some)."""
    obs = _noise_free_obs(clean_renderer, room(), np.array([0.0, 0.0, 0.0, 0.0]))
    cloud = frame_cloud(obs["depth"], CAMERA, CLEAN.sensor_noise, IDENTITY, CLEAN.odometry)
    assert len(cloud) > 500
    root = math.sqrt(0.5)
    faces = [((1, 0), -2.5), ((1, 0), 3.0), ((0, 1), -4.0), ((0, 1), 2.0),  # walls: n . (x, z) = c
             ((1, 0), 0.5), ((1, 0), 1.1), ((0, 1), -2.5), ((0, 1), -1.9),  # boxes
             ((1, 0), -1.2), ((1, 0), -0.7), ((0, 1), -2.2), ((0, 1), -1.7)]
    faces += [((sx * root, sz * root), root * (sx * 0.1 + sz * -3.3 + 0.35)) for sx in (-1, 1) for sz in (-1, 1)]
    normals = np.array([n for n, _ in faces], dtype=float)
    offsets = np.array([c for _, c in faces])
    distance = np.abs(cloud.points[:, [0, 2]] @ normals.T - offsets)
    nearest = distance.argmin(1)
    assert np.all(distance.min(1) < 1e-3)
    agreement = np.abs(np.sum(cloud.normals * normals[nearest], axis=1))
    assert np.mean(agreement > 0.999) > 0.9 and np.mean(agreement > math.cos(math.radians(30.0))) > 0.95
