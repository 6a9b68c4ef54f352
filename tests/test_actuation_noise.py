"""PyRobot noisy actuation: moments against the HS tables, truncation, multiplier 0, reproducibility."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy import stats

from mapless.config import ActuationNoiseConfig, MotionConfig
from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.devices import PYROBOT_NOISE_MODELS, noiseless_egomotion
from mapless.sim.actuation_noise import sample_egomotion, sample_truncated_normal

N_STEPS = 20_000
MOTION = MotionConfig()


def _noise_samples(action: int, noise: ActuationNoiseConfig, seed: int = 0) -> np.ndarray:
    """(N, 3) scaled samples (t0, t1, r) recovered from N noisy egomotions of ``action``."""
    rng = np.random.default_rng(seed)
    ego = np.array([sample_egomotion(action, MOTION, noise, rng) for _ in range(N_STEPS)])
    assert np.all(ego[:, 1] == 0.0)
    delta = ego - noiseless_egomotion(action, MOTION)
    r_sign = -1.0 if action == TURN_RIGHT else 1.0
    return np.stack([-delta[:, 2], delta[:, 0], r_sign * delta[:, 3]], axis=1)


def _table(action: int, noise: ActuationNoiseConfig):
    controller = PYROBOT_NOISE_MODELS[noise.robot][noise.controller]
    model = controller.linear_motion if action == MOVE_FORWARD else controller.rotational_motion
    mean = np.array([*model.linear_mean, model.rotation_mean])
    var = np.array([*model.linear_var, model.rotation_var])
    return mean, var


@pytest.mark.parametrize("multiplier", [0.5, 1.0])
@pytest.mark.parametrize("action", [MOVE_FORWARD, TURN_LEFT, TURN_RIGHT])
def test_moments_match_table(action: int, multiplier: float) -> None:
    """20k steps of the challenge LoCoBot/Proportional model: mean ~ table mean * m, variance ~ table var * m^2.

    Variance: within 5 % of the table (the 3-sigma truncation alone makes it 2.7 % lower; the sampling sd of a
    variance from 20k draws is 1 %), and within 4 sampling sd of the exact truncated variance. Mean: within
    max(5 % of the value, 4 standard errors); 5 % alone is too tight for the tiny turn translation means (e.g.
    0.001 * m m with sd 0.032 * m m: 5 % is 5e-5 * m, one standard error is 2.2e-4 * m), so there the sampling
    error sets the tolerance.
    """
    noise = ActuationNoiseConfig(robot="LoCoBot", controller="Proportional", multiplier=multiplier)
    samples = _noise_samples(action, noise, seed=10 * action + int(2 * multiplier))
    mean, var = _table(action, noise)
    emp_mean = samples.mean(axis=0)
    emp_var = samples.var(axis=0, ddof=1)
    np.testing.assert_allclose(emp_var, var * multiplier**2, rtol=0.05)
    truncated_var = var * multiplier**2 * stats.truncnorm.var(-3.0, 3.0)
    assert np.all(np.abs(emp_var - truncated_var) <= 4.0 * truncated_var * math.sqrt(2.0 / N_STEPS))
    std_err = np.sqrt(emp_var / N_STEPS)
    tol = np.maximum(0.05 * np.abs(mean * multiplier), 4.0 * std_err)
    assert np.all(np.abs(emp_mean - mean * multiplier) <= tol), (emp_mean, mean * multiplier, tol)


@pytest.mark.parametrize("robot", ["LoCoBot", "LoCoBot-Lite"])
@pytest.mark.parametrize("controller", ["ILQR", "Proportional", "Movebase"])
def test_samples_within_truncation_bounds(robot: str, controller: str) -> None:
    """Every scaled sample lies in m * [mean - 3 sd, mean + 3 sd], and raw forward t0 >= -0.95 * forward_m."""
    multiplier = 0.5
    noise = ActuationNoiseConfig(robot=robot, controller=controller, multiplier=multiplier)
    for action in (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT):
        rng = np.random.default_rng(1)
        delta = np.array([sample_egomotion(action, MOTION, noise, rng) for _ in range(2000)])
        delta -= noiseless_egomotion(action, MOTION)
        r_sign = -1.0 if action == TURN_RIGHT else 1.0
        samples = np.stack([-delta[:, 2], delta[:, 0], r_sign * delta[:, 3]], axis=1)
        mean, var = _table(action, noise)
        sd = np.sqrt(var)
        eps = 1e-12
        assert np.all(samples >= multiplier * (mean - 3 * sd) - eps)
        assert np.all(samples <= multiplier * (mean + 3 * sd) + eps)
        if action == MOVE_FORWARD:
            assert np.all(samples[:, 0] / multiplier >= -0.95 * MOTION.forward_m - eps)
        else:
            assert np.all(samples[:, 2] / multiplier >= -0.95 * math.radians(MOTION.turn_deg) - eps)


def test_binding_lower_bound_matches_scipy_truncnorm() -> None:
    """LoCoBot-Lite/Movebase forward: lo = -0.95 * 0.25 binds at -1.83 sd; moments equal scipy's truncnorm.

    Tolerance: 4 standard errors of the mean, 5 % on the variance (sampling sd 1 % at 20k).
    """
    noise = ActuationNoiseConfig(robot="LoCoBot-Lite", controller="Movebase", multiplier=1.0)
    t0 = _noise_samples(MOVE_FORWARD, noise)[:, 0]
    model = PYROBOT_NOISE_MODELS["LoCoBot-Lite"]["Movebase"].linear_motion
    mean, sd = model.linear_mean[0], math.sqrt(model.linear_var[0])
    a = (-0.95 * MOTION.forward_m - mean) / sd
    assert a > -3.0
    ref = stats.truncnorm(a, 3.0, loc=mean, scale=sd)
    assert t0.min() >= -0.95 * MOTION.forward_m
    assert abs(t0.mean() - ref.mean()) <= 4.0 * ref.std() / math.sqrt(N_STEPS)
    assert t0.var(ddof=1) == pytest.approx(ref.var(), rel=0.05)


def test_standard_truncated_normal_std() -> None:
    """200k draws of N(0, 1) truncated at +-3: sd within 0.5 % of scipy's analytic 0.98658 (sampling sd 0.16 %)."""
    rng = np.random.default_rng(7)
    z = np.array([sample_truncated_normal(0.0, 1.0, rng) for _ in range(200_000)])
    assert np.abs(z).max() <= 3.0
    analytic = stats.truncnorm.std(-3.0, 3.0)
    assert z.std(ddof=1) == pytest.approx(analytic, rel=0.005)
    assert abs(z.std(ddof=1) - 1.0) > 0.005  # the truncation is visible: an untruncated sampler fails this


def test_zero_variance_returns_mean_without_drawing() -> None:
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    assert sample_truncated_normal(0.25, 0.0, rng) == 0.25
    assert rng.bit_generator.state == state


@pytest.mark.parametrize("action", [STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT])
def test_multiplier_zero_is_exact_and_deterministic(action: int) -> None:
    noise = ActuationNoiseConfig(multiplier=0.0)
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    expected = {
        STOP: [0.0, 0.0, 0.0, 0.0],
        MOVE_FORWARD: [0.0, 0.0, -0.25, 0.0],
        TURN_LEFT: [0.0, 0.0, 0.0, math.pi / 6],
        TURN_RIGHT: [0.0, 0.0, 0.0, -math.pi / 6],
    }[action]
    for _ in range(3):
        ego = sample_egomotion(action, MOTION, noise, rng)
        assert ego.dtype == np.float64
        assert ego.tolist() == expected
    assert rng.bit_generator.state == state


def test_stop_is_zero_with_noise() -> None:
    rng = np.random.default_rng(5)
    assert sample_egomotion(STOP, MOTION, ActuationNoiseConfig(), rng).tolist() == [0.0] * 4


def test_reproducible_with_same_seed() -> None:
    noise = ActuationNoiseConfig()
    actions = [1, 2, 3, 1, 0, 1, 3, 2] * 10
    runs = []
    for seed in (11, 11, 12):
        rng = np.random.default_rng(seed)
        runs.append(np.array([sample_egomotion(a, MOTION, noise, rng) for a in actions]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_turn_sign_and_mean_overshoot() -> None:
    """Turns overshoot on average in their own direction; forward moves drift left (+yaw) on average."""
    noise = ActuationNoiseConfig()
    rng = np.random.default_rng(2)
    left = np.array([sample_egomotion(TURN_LEFT, MOTION, noise, rng) for _ in range(2000)])
    right = np.array([sample_egomotion(TURN_RIGHT, MOTION, noise, rng) for _ in range(2000)])
    fwd = np.array([sample_egomotion(MOVE_FORWARD, MOTION, noise, rng) for _ in range(2000)])
    turn = math.radians(MOTION.turn_deg)
    assert left[:, 3].mean() > turn and right[:, 3].mean() < -turn
    assert fwd[:, 3].mean() > 0 and fwd[:, 2].mean() < -MOTION.forward_m


def test_unknown_action_rejected() -> None:
    with pytest.raises(ValueError, match="unknown action"):
        sample_egomotion(4, MOTION, ActuationNoiseConfig(), np.random.default_rng(0))


def test_sample_egomotion_is_fast() -> None:
    """Runs every env step: under 15 us per call (typically about 2.5 us); the best of 3 timed batches."""
    rng = np.random.default_rng(0)
    noise = ActuationNoiseConfig()
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(5000):
            sample_egomotion(MOVE_FORWARD, MOTION, noise, rng)
        best = min(best, (time.perf_counter() - start) / 5000)
    assert best < 15e-6
