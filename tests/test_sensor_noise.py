"""Sensor noise references: Redwood vs a per-pixel loop, Redwood and RGB statistics, depth clipping."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from mapless.devices import flat_lookup_table, load_redwood_table, redwood_lookup_stride
from mapless.sim.sensor_noise import (
    clip_and_normalize_depth,
    gaussian_rgb_noise,
    redwood_noise,
    sample_gaussian_rgb_noise,
    sample_redwood_noise,
)


def _redwood_loop(depth: np.ndarray, normals: np.ndarray, flat: np.ndarray, stride: int, m: float) -> np.ndarray:
    """HABITAT_FACTS 3b, one pixel at a time, in the words of HS ``_simulate`` / ``_undistort``."""
    height, width = depth.shape
    ymax, xmax = height - 1.0, width - 1.0
    table = flat.reshape(-1)
    out = np.empty_like(depth)
    for j in range(height):
        for i in range(width):
            r0, r1, r2 = (float(v) for v in normals[j, i])
            y = int(min(max(j + r0 * 0.25 * m, 0.0), ymax) + 0.5)
            x = int(min(max(i + r1 * 0.25 * m, 0.0), xmax) + 0.5)
            d = float(depth[y - y % 2, x - x % 2])
            if d >= 10.0:
                out[j, i] = 0.0
                continue
            xb = int(x / xmax * 639.0 + 0.5) // 8
            yb = int(y / ymax * 479.0 + 0.5) // 6
            i2 = int((d + 1) / 2)
            i1 = i2 - 1
            a = (d - (i1 * 2.0 + 1.0)) / 2.0
            t1 = float(table[yb * 400 + xb * stride + min(max(i1, 0), 4)])
            t2 = float(table[yb * 400 + xb * stride + min(i2, 4)])
            f = (1.0 - a) * t1 + a * t2
            ud = 0.0 if f < 1e-5 else d / f
            if ud == 0.0:
                out[j, i] = 0.0
                continue
            denom = round((35.130 / ud + r2 * 0.027778 * m) * 8.0)  # Python round: half to even, like numba
            out[j, i] = 0.0 if denom <= 1e-5 else 35.130 * 8.0 / denom
    return out


@pytest.mark.parametrize("multiplier", [0.0, 1.0, 50.0])
@pytest.mark.parametrize("layout", ["v0.1.7", "80x80x5"])
def test_redwood_matches_per_pixel_loop(layout: str, multiplier: float) -> None:
    """Exact equality on 24x32 with depths 0.05-12 m, zeros, and the table's invalid border cells.

    Multiplier 50 jitters by ~12 px (both clip ends) and gives negative disparities (denom <= 1e-5).
    """
    rng = np.random.default_rng(0)
    depth = np.exp(rng.uniform(np.log(0.05), np.log(12.0), size=(24, 32))).astype(np.float32)
    depth[3, 5] = depth[10, 20] = 0.0
    depth[4, 6:10] = 10.0
    normals = rng.standard_normal((24, 32, 3), dtype=np.float32)
    flat = flat_lookup_table(load_redwood_table(None), layout)
    stride = redwood_lookup_stride(layout)
    fast = redwood_noise(depth, normals, flat, stride, multiplier)
    slow = _redwood_loop(depth, normals, flat, stride, multiplier)
    assert fast.dtype == np.float32 and fast.shape == depth.shape
    np.testing.assert_array_equal(fast, slow)
    assert np.any(fast == 0) and np.any(fast > 0)


def _wall_moments(depth_m: float, multiplier: float) -> tuple[float, float]:
    """Exact mean and sd of the Redwood output for a flat wall with a table of ones: 281.04 / rint(N(mu, s))."""
    mu = 35.130 / depth_m * 8.0
    sd = 0.027778 * multiplier * 8.0
    n = np.arange(math.floor(mu - 10 * sd) - 1, math.ceil(mu + 10 * sd) + 2)
    p = stats.norm.cdf((n + 0.5 - mu) / sd) - stats.norm.cdf((n - 0.5 - mu) / sd)
    values = 35.130 * 8.0 / n
    mean = float(np.sum(p * values) / p.sum())
    return mean, float(np.sqrt(np.sum(p * (values - mean) ** 2) / p.sum()))


@pytest.mark.parametrize("depth_m, multiplier", [(2.0, 1.0), (5.0, 1.0), (2.0, 3.0)])
def test_redwood_flat_wall_matches_disparity_model(depth_m: float, multiplier: float) -> None:
    """A fronto-parallel wall (jitter is then irrelevant) through a table of ones: 16 frames of 60x80 pixels.

    Mean within 4 standard errors and sd within 3 % of the exact discrete disparity model (the sampling sd of the
    sd is at most 0.5 % here: the output is nearly two-valued); at 2 m the quantization step (0.014 m) exceeds the
    disparity noise, so sd ~ 7 mm.
    """
    rng = np.random.default_rng(4)
    depth = np.full((60, 80), depth_m, dtype=np.float32)
    flat = np.ones((80, 400), dtype=np.float32)
    out = np.concatenate([sample_redwood_noise(depth, flat, 4, multiplier, rng).ravel() for _ in range(16)])
    mean, sd = _wall_moments(depth_m, multiplier)
    assert abs(out.mean() - mean) <= 4.0 * sd / math.sqrt(out.size)
    assert out.std() == pytest.approx(sd, rel=0.03)


def test_redwood_invalid_and_noise_free_cases() -> None:
    """Multiplier 0: deterministic quantized d / f; >= 10 m and 0 m read 0."""
    flat = np.full((80, 400), 0.5, dtype=np.float32)
    depth = np.full((4, 4), 2.0, dtype=np.float32)
    depth[0, 0] = 10.0
    depth[2, 2] = 0.0
    normals = np.random.default_rng(0).standard_normal((4, 4, 3), dtype=np.float32)
    out = redwood_noise(depth, normals, flat, 5, 0.0)
    assert out[0, 0] == out[1, 1] == 0.0  # the 2x2 block of (0, 0)
    assert out[2, 2] == out[3, 3] == 0.0
    expected = np.float32(35.130 * 8.0 / round(35.130 / 4.0 * 8.0))  # ud = 2 / 0.5 = 4 m
    assert out[0, 2] == expected and out[2, 0] == expected


def test_redwood_disparity_rounds_half_to_even() -> None:
    """An exact tie, (35.130 / 2 - 0.027778 m) * 8 == 140.5, rounds to 140 (numba's rint), not 141."""
    m = 0.08999928000580322
    assert (35.130 / 2.0 + -1.0 * 0.027778 * m) * 8.0 == 140.5
    normals = np.zeros((2, 2, 3), dtype=np.float32)
    normals[..., 2] = -1.0
    out = redwood_noise(np.full((2, 2), 2.0, np.float32), normals, np.ones((80, 400), np.float32), 4, m)
    assert np.all(out == np.float32(35.130 * 8.0 / 140.0))


def test_rgb_noise_sd_on_mid_grey() -> None:
    """128x128 mid-grey, intensity 0.1: per-channel sd within 2.5 % of 0.1 * 255 (sampling sd 0.55 %), mean
    within 4 standard errors of 128 - 0.5 (the truncating cast lowers it by half a level on average)."""
    rgb = np.full((128, 128, 3), 128, dtype=np.uint8)
    out = sample_gaussian_rgb_noise(rgb, 0.1, np.random.default_rng(9)).astype(np.float64)
    for c in range(3):
        channel = out[..., c]
        assert channel.std() == pytest.approx(25.5, rel=0.025)
        assert abs(channel.mean() - 127.5) <= 4.0 * 25.5 / math.sqrt(channel.size)


def test_rgb_noise_truncates_and_clips() -> None:
    rgb = np.array([[[100, 100, 100], [250, 5, 128]]], dtype=np.uint8)
    normals = np.array([[[0.5, 0.3, -0.5], [1.0, -1.0, 0.0]]], dtype=np.float32)
    out = gaussian_rgb_noise(rgb, 0.1, normals)
    assert out.dtype == np.uint8
    # 100 + 12.75 -> 112 (rounding: 113); 100 + 7.65 -> 107 (rounding: 108); 100 - 12.75 -> 87; clip to 255, 0.
    assert out.tolist() == [[[112, 107, 87], [255, 0, 128]]]


def test_rgb_zero_intensity_is_identity() -> None:
    rgb = np.random.default_rng(1).integers(0, 256, size=(8, 8, 3), dtype=np.uint8)
    np.testing.assert_array_equal(sample_gaussian_rgb_noise(rgb, 0.0, np.random.default_rng(2)), rgb)


def test_clip_and_normalize_depth() -> None:
    depth = np.array([[0.0, 0.05, 0.1, 5.05], [9.9, 10.0, 12.0, 2.575]], dtype=np.float32)
    norm = clip_and_normalize_depth(depth, 0.1, 10.0, normalize=True)
    assert norm.shape == (2, 4, 1) and norm.dtype == np.float32
    np.testing.assert_allclose(norm[..., 0], [[0.0, 0.0, 0.0, 0.5], [0.98989898, 1.0, 1.0, 0.25]], atol=1e-6)
    assert norm[0, 0, 0] == 0.0 and norm[1, 1, 0] == 1.0
    metric = clip_and_normalize_depth(depth, 0.1, 10.0, normalize=False)
    assert metric.dtype == np.float32
    np.testing.assert_array_equal(metric[..., 0], np.clip(depth, np.float32(0.1), np.float32(10.0)))


def test_redwood_rejects_bad_shapes() -> None:
    flat = np.ones((80, 400), np.float32)
    with pytest.raises(ValueError, match="normals"):
        redwood_noise(np.ones((4, 4), np.float32), np.zeros((4, 5, 3), np.float32), flat, 4, 1.0)
    with pytest.raises(ValueError, match="stride"):
        redwood_noise(np.ones((4, 4), np.float32), np.zeros((4, 4, 3), np.float32), flat, 3, 1.0)
