"""Reference sensor noise: habitat-sim's Gaussian RGB noise and Redwood depth noise, and HL's depth clipping.

Pure NumPy (arrays and normals, or a Generator, in; arrays out), the per-pixel algorithms of HABITAT_FACTS
section 3 vectorized. They are the truth the renderer's shader is tested against statistically.

- ``gaussian_rgb_noise``: HS ``GaussianNoiseModel`` (``gaussian_noise_model.py``):
  ``uint8(clip(rgb / 255 + intensity * n, 0, 1) * 255)`` with n ~ N(0, 1) per pixel and channel; the cast
  truncates, it does not round.
- ``redwood_noise``: HS ``RedwoodDepthNoiseModel`` CPU path (``redwood_depth_noise_model.py``, after the Redwood /
  CLAMS simulator of Choi, Zhou and Koltun, CVPR 2015): pixel-position jitter, 2x2 downsampling, the 10 m range
  limit, undistortion by the 80 x 80 x 5 table and disparity noise plus quantization to 1/8 of a disparity unit,
  rounding half to even as numba's ``round``; the table, its layouts and the constants are in ``mapless.devices``.
- ``clip_and_normalize_depth``: what HL's ``HabitatSimDepthSensor`` does to the noisy metric depth.

As in HS, the normals are float32 and the arithmetic float64 (numba promotes float32 times a float literal).
"""

from __future__ import annotations

import numpy as np

from mapless.devices import (
    FLAT_WIDTH,
    LAYOUT_STRIDES,
    REDWOOD_CELL_H_PX,
    REDWOOD_CELL_W_PX,
    REDWOOD_DISPARITY_CONSTANT,
    REDWOOD_DISPARITY_NOISE,
    REDWOOD_DISPARITY_STEPS,
    REDWOOD_JITTER_PX,
    REDWOOD_MAX_DEPTH_M,
    REDWOOD_MODEL_HEIGHT_PX,
    REDWOOD_MODEL_WIDTH_PX,
    TABLE_ROWS,
)


def gaussian_rgb_noise(rgb_u8: np.ndarray, intensity: float, normals: np.ndarray) -> np.ndarray:
    """Noisy RGB (H, W, 3) uint8 = uint8(clip(rgb / 255 + intensity * normals, 0, 1) * 255), truncating.

    ``rgb_u8``: (H, W, 3) uint8; ``normals``: (H, W, 3) float32 standard normal draws; ``intensity``: noise sd
    on [0, 1] intensities (the challenge's 0.1 is 25.5 levels).
    """
    if rgb_u8.dtype != np.uint8 or rgb_u8.ndim != 3 or rgb_u8.shape[-1] != 3:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb_u8.shape} {rgb_u8.dtype}")
    if normals.shape != rgb_u8.shape:
        raise ValueError(f"normals shape {normals.shape} differs from rgb shape {rgb_u8.shape}")
    noisy = rgb_u8 / 255.0 + intensity * normals.astype(np.float64)
    return (np.clip(noisy, 0.0, 1.0) * 255.0).astype(np.uint8)


def sample_gaussian_rgb_noise(rgb_u8: np.ndarray, intensity: float, rng: np.random.Generator) -> np.ndarray:
    """``gaussian_rgb_noise`` with float32 normals drawn from ``rng``."""
    return gaussian_rgb_noise(rgb_u8, intensity, rng.standard_normal(rgb_u8.shape, dtype=np.float32))


def redwood_noise(
    depth_m: np.ndarray, normals: np.ndarray, flat_table: np.ndarray, stride: int, multiplier: float
) -> np.ndarray:
    """Redwood noisy depth (H, W) float32 metres, 0 = invalid, from a clean (H, W) float32 depth (0 = no hit).

    ``normals``: (H, W, 3) float32 standard normals (r0, r1, r2) per pixel: row jitter, column jitter, disparity
    noise. ``flat_table``: (80, 400) float32 from ``flat_lookup_table``; ``stride``: its lookup stride (4 for
    HS v0.1.7, 5 for the 80x80x5 layout). ``multiplier`` scales every Gaussian draw; 0 leaves only the
    downsampling, the undistortion and the quantization. Per pixel (row j, column i):

    1. jitter: y = int(clip(j + 0.25 m r0, 0, H-1) + 0.5), x likewise with r1 and W-1;
    2. d = depth[y - y % 2, x - x % 2]; d >= 10 gives 0;
    3. cell (yb, xb) = (int(y / (H-1) * 479 + 0.5) // 6, int(x / (W-1) * 639 + 0.5) // 8), depth bins
       i2 = int((d + 1) / 2), i1 = i2 - 1, a = (d - (2 i1 + 1)) / 2, f = (1 - a) T[k = clamp(i1, 0, 4)] +
       a T[k = min(i2, 4)] with T[k] = flat[yb * 400 + xb * stride + k]; f < 1e-5 gives 0, else ud = d / f;
       ud == 0 gives 0;
    4. denom = rint((35.130 / ud + 0.027778 m r2) * 8); denom <= 1e-5 gives 0, else 35.130 * 8 / denom.
    """
    if depth_m.ndim != 2 or depth_m.shape[0] < 2 or depth_m.shape[1] < 2:
        raise ValueError(f"depth must be (H, W) with H, W >= 2, got {depth_m.shape}")
    height, width = depth_m.shape
    if normals.shape != (height, width, 3):
        raise ValueError(f"normals shape {normals.shape} is not {(height, width, 3)}")
    if flat_table.shape != (TABLE_ROWS, FLAT_WIDTH):
        raise ValueError(f"flat redwood table has shape {flat_table.shape}; expected (80, 400)")
    if stride not in LAYOUT_STRIDES.values():
        raise ValueError(f"redwood lookup stride {stride} is not one of {sorted(LAYOUT_STRIDES.values())}")
    ymax, xmax = height - 1.0, width - 1.0
    r = normals.astype(np.float64)
    rows = np.arange(height, dtype=np.float64)[:, None]
    cols = np.arange(width, dtype=np.float64)[None, :]
    # Jitter and round to a pixel (int() of a non-negative value is floor, as astype truncates).
    y = (np.clip(rows + r[..., 0] * REDWOOD_JITTER_PX * multiplier, 0.0, ymax) + 0.5).astype(np.intp)
    x = (np.clip(cols + r[..., 1] * REDWOOD_JITTER_PX * multiplier, 0.0, xmax) + 0.5).astype(np.intp)
    # 2x2 downsample.
    d_raw = depth_m[y - y % 2, x - x % 2]
    in_range = d_raw < REDWOOD_MAX_DEPTH_M
    d = np.where(in_range, d_raw, 0.0).astype(np.float64)
    # Undistort with the table, remapped to the 640x480 sensor it was made for.
    model_x = (x / xmax * (REDWOOD_MODEL_WIDTH_PX - 1.0) + 0.5).astype(np.intp)
    model_y = (y / ymax * (REDWOOD_MODEL_HEIGHT_PX - 1.0) + 0.5).astype(np.intp)
    base = (model_y // REDWOOD_CELL_H_PX) * FLAT_WIDTH + (model_x // REDWOOD_CELL_W_PX) * stride
    i2 = ((d + 1.0) / 2.0).astype(np.intp)
    i1 = i2 - 1
    a = (d - (i1 * 2.0 + 1.0)) / 2.0
    flat = flat_table.reshape(-1)
    f = (1.0 - a) * flat[base + np.clip(i1, 0, 4)] + a * flat[base + np.minimum(i2, 4)]
    valid = in_range & (f >= 1e-5)
    ud = np.divide(d, f, out=np.zeros_like(d), where=valid)
    valid &= ud != 0.0
    # Disparity noise and quantization to 1/8 unit, rounding half to even.
    disparity = np.divide(REDWOOD_DISPARITY_CONSTANT, ud, out=np.zeros_like(d), where=valid)
    denom = np.rint((disparity + r[..., 2] * REDWOOD_DISPARITY_NOISE * multiplier) * REDWOOD_DISPARITY_STEPS)
    valid &= denom > 1e-5
    out = np.divide(
        REDWOOD_DISPARITY_CONSTANT * REDWOOD_DISPARITY_STEPS, denom, out=np.zeros_like(d), where=valid
    )
    return out.astype(np.float32)


def sample_redwood_noise(
    depth_m: np.ndarray, flat_table: np.ndarray, stride: int, multiplier: float, rng: np.random.Generator
) -> np.ndarray:
    """``redwood_noise`` with (H, W, 3) float32 normals drawn from ``rng`` (HS ``randn(H, W, 3)``)."""
    normals = rng.standard_normal((*depth_m.shape, 3), dtype=np.float32)
    return redwood_noise(depth_m, normals, flat_table, stride, multiplier)


def clip_and_normalize_depth(depth_m: np.ndarray, min_depth: float, max_depth: float, normalize: bool) -> np.ndarray:
    """HL's depth observation (H, W, 1) float32: clip to [min, max] m, then (d - min) / (max - min) if normalize.

    Invalid zeros become ``min_depth`` after clipping, i.e. 0.0 after normalizing.
    """
    if not 0.0 <= min_depth < max_depth:
        raise ValueError(f"depth range [{min_depth}, {max_depth}] is empty")
    lo, hi = float(min_depth), float(max_depth)
    obs = np.clip(depth_m.astype(np.float32, copy=False), lo, hi)[..., None]
    if normalize:
        obs = (obs - lo) / (hi - lo)
    return obs.astype(np.float32, copy=False)
