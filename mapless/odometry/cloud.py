"""One depth observation -> the wall points the planar ICP matches: body-frame points, horizontal normals, noise.

Steps (``frame_cloud``):

1. metres: ``d = min + obs * (max - min)`` for normalized depth; the clip ends (obs 0, i.e. Redwood's invalid
   zeros, and obs 1, beyond range) are invalid;
2. undistortion per pixel with the calibration (``DepthCalibration.undistort``);
3. one value per 2x2 block: the sensor model renders each block from its even row/column pixel's depth, so the
   block's (up to four) undistorted readings are four noisy draws of the depth on *that* pixel's ray; they are
   reduced to their median in disparity (1 / depth, where the noise is additive);
4. back-projection through the camera (``mapless.geometry``: pitch about x, mount height) into the agent's body
   frame at its floor point (x right, y up, z backward);
5. normals from long-baseline tangents over ``normal_window`` x ``normal_window`` blocks (``grid_planes``);
   blocks with a depth edge (neighbours differing by ``edge_fraction`` of the depth) or a hole in that window are
   dropped, as are near-horizontal surfaces (floor, ceiling, table tops: |n_y| > ``max_normal_y``), points below
   ``min_height_m`` and windows that are not planar (corners, clutter: rms off the plane above
   ``max_plane_rms_sigmas`` point sds); the rest keep their normal projected on the floor plane;
6. noise: the block's depth sd, from the disparity noise (sd 0.027778 per reading, four readings) and the 1/8
   quantization (shared by the block's readings), grows as d^2; its component along the normal, with a floor of
   ``point_sd_m`` in quadrature (calibration, shape and normal errors), is the point's sd.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from mapless.config import CameraConfig, OdometryConfig, SensorNoiseConfig
from mapless.devices import REDWOOD_DISPARITY_CONSTANT, REDWOOD_DISPARITY_NOISE, REDWOOD_DISPARITY_STEPS
from mapless.geometry import pitch_rotation, pixel_rays
from mapless.odometry.calibration import DepthCalibration


def block_disparity_sd(noise: SensorNoiseConfig) -> float:
    """Sd of a block's median disparity (disparity units): the Redwood noise (sd 0.027778 x multiplier) of four
    readings averaged, plus the uniform 1/8-unit rounding they mostly share (their cells, hence multipliers, are
    nearly equal); 0 without the Redwood model."""
    if not noise.redwood_enabled:
        return 0.0
    jitter = REDWOOD_DISPARITY_NOISE * noise.redwood_multiplier
    return math.sqrt(jitter**2 / 4.0 + 1.0 / (12.0 * REDWOOD_DISPARITY_STEPS**2))


@dataclass(frozen=True, eq=False)
class PlanarCloud:
    """A frame's wall points in its body frame.

    ``points``: (N, 3) float64 metres (x right, y up, z backward, origin at the floor point); ``normals``: (N, 2)
    float64 unit (x, z) normals facing the camera; ``sigma``: (N,) float64 metres, sd along the normal.
    """

    points: np.ndarray
    normals: np.ndarray
    sigma: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def observation_depth_m(depth: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """(H, W) float64 metres, 0 = invalid, of a depth observation (H, W) or (H, W, 1) float32 as the env gives it
    (normalized to [0, 1] if ``camera.normalize_depth``); values at either clip end are invalid."""
    obs = np.asarray(depth, dtype=np.float64).reshape(depth.shape[0], depth.shape[1])
    lo, hi = camera.min_depth_m, camera.max_depth_m
    d = lo + obs * (hi - lo) if camera.normalize_depth else obs
    eps = 1e-6 * (hi - lo)
    return np.where((d > lo + eps) & (d < hi - eps), d, 0.0)


def block_depth(depth_m: np.ndarray) -> np.ndarray:
    """(ceil(H/2), ceil(W/2)) float64 metres, 0 = invalid: per 2x2 block the median disparity of its valid
    readings, as a depth. ``depth_m``: (H, W) metres, 0 = invalid."""
    height, width = depth_m.shape
    padded = np.zeros((height + height % 2, width + width % 2))
    padded[:height, :width] = depth_m
    hb, wb = padded.shape[0] // 2, padded.shape[1] // 2
    blocks = padded.reshape(hb, 2, wb, 2).transpose(0, 2, 1, 3).reshape(hb, wb, 4)
    disparity = np.sort(np.divide(1.0, blocks, out=np.full_like(blocks, np.inf), where=blocks > 0), axis=-1)
    count = np.sum(blocks > 0, axis=-1)[..., None]
    lo = np.take_along_axis(disparity, np.maximum(count - 1, 0) // 2, axis=-1)
    hi = np.take_along_axis(disparity, count // 2, axis=-1)
    return 2.0 / (lo + hi)[..., 0]  # no valid reading: 2 / inf = 0


@functools.lru_cache(maxsize=8)
def block_rays(camera: CameraConfig, height: int, width: int) -> np.ndarray:
    """(ceil(H/2), ceil(W/2), 3) float64 body-frame directions of each block's even row/column pixel, scaled to
    z-depth 1: the point of a block at z-depth d is ``(0, mount_height_m, 0) + d * ray``. Cached, read-only."""
    rays = pixel_rays(width, height, camera.hfov_deg)[::2, ::2] @ pitch_rotation(math.radians(camera.pitch_deg)).T
    rays.setflags(write=False)
    return rays


def _box_sum(values: np.ndarray, rows: tuple[int, int], cols: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """(*shape, C) sums of ``values`` (h, w, C) over the window [a + rows[0], a + rows[1]) x [b + cols[0],
    b + cols[1]) of each (a, b) of ``shape`` (integral image); 0 where the window does not fit inside ``values``."""
    h, w = values.shape[:2]
    integral = np.zeros((h + 1, w + 1, values.shape[2]))
    np.cumsum(np.cumsum(values, axis=0), axis=1, out=integral[1:, 1:])
    (r0, r1), (c0, c1) = rows, cols
    a0, a1 = max(0, -r0), min(shape[0], h - r1 + 1)
    b0, b1 = max(0, -c0), min(shape[1], w - c1 + 1)
    out = np.zeros((*shape, values.shape[2]))
    if a1 > a0 and b1 > b0:
        top, bottom = slice(a0 + r0, a1 + r0), slice(a0 + r1, a1 + r1)
        left, right = slice(b0 + c0, b1 + c0), slice(b0 + c1, b1 + c1)
        out[a0:a1, b0:b1] = (integral[bottom, right] - integral[top, right]
                             - integral[bottom, left] + integral[top, left])
    return out


def grid_planes(points: np.ndarray, d: np.ndarray, edge_fraction: float,
                window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planes through each block's ``window`` x ``window`` neighbourhood (``window`` odd) of a block grid of points
    (Hb, Wb, 3) float64 metres with depths ``d`` (Hb, Wb), 0 = invalid.

    The normal is the cross product of the neighbourhood's summed right-going and up-going neighbour differences
    (long-baseline tangents); the planarity is the rms distance of the neighbourhood's points from the plane with
    that normal through their mean (from their second moments). Returns unit normals (Hb, Wb, 3) float64 (sign
    arbitrary), the rms (Hb, Wb) float64 metres, and where both are defined (Hb, Wb) bool: every difference in
    the neighbourhood joins two valid blocks whose depths differ by less than ``edge_fraction`` of the nearer one
    (no depth edge or hole nearby).
    """
    k = window // 2
    shape = d.shape
    valid = d > 0
    left, right, up, down = d[:, :-1], d[:, 1:], d[:-1], d[1:]
    ok_h = valid[:, 1:] & valid[:, :-1] & (np.abs(right - left) < edge_fraction * np.minimum(left, right))
    ok_v = valid[1:] & valid[:-1] & (np.abs(down - up) < edge_fraction * np.minimum(up, down))
    horizontal = np.concatenate([ok_h[..., None], (points[:, 1:] - points[:, :-1]) * ok_h[..., None]], axis=-1)
    vertical = np.concatenate([ok_v[..., None], (points[:-1] - points[1:]) * ok_v[..., None]], axis=-1)
    sum_h = _box_sum(horizontal, (-k, k + 1), (-k, k), shape)
    sum_v = _box_sum(vertical, (-k, k), (-k, k + 1), shape)
    normal = np.cross(sum_h[..., 1:], sum_v[..., 1:])
    norm = np.linalg.norm(normal, axis=-1)
    full = window * 2 * k
    defined = valid & (sum_h[..., 0] == full) & (sum_v[..., 0] == full) & (norm > 0)
    normal /= np.where(defined, norm, 1.0)[..., None]
    p = np.where(valid[..., None], points, 0.0)
    pairs = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
    moments = np.concatenate([p] + [p[..., i : i + 1] * p[..., j : j + 1] for i, j in pairs], axis=-1)
    sums = _box_sum(moments, (-k, k + 1), (-k, k + 1), shape) / window**2
    n = normal
    variance = -np.sum(n * sums[..., :3], axis=-1) ** 2  # n^T (E[p p^T] - E[p] E[p]^T) n
    for c, (i, j) in enumerate(pairs):
        variance += (1.0 if i == j else 2.0) * n[..., i] * n[..., j] * sums[..., 3 + c]
    return normal, np.sqrt(np.maximum(variance, 0.0)), defined


def frame_cloud(depth: np.ndarray, camera: CameraConfig, noise: SensorNoiseConfig, calibration: DepthCalibration,
                config: OdometryConfig) -> PlanarCloud:
    """The wall points of one depth observation (module docstring); ``depth`` as ``observation_depth_m`` takes;
    ``noise`` sets the depth noise model."""
    depth_m = calibration.undistort(observation_depth_m(depth, camera))
    d = block_depth(depth_m)
    rays = block_rays(camera, depth_m.shape[0], depth_m.shape[1])
    points = d[..., None] * rays
    points[..., 1] += camera.mount_height_m
    normal, plane_rms, keep = grid_planes(points, d, config.edge_fraction, config.normal_window)
    eye = np.array([0.0, camera.mount_height_m, 0.0])
    normal = np.where((np.sum(normal * (eye - points), axis=-1) < 0)[..., None], -normal, normal)
    keep &= (np.abs(normal[..., 1]) <= config.max_normal_y) & (points[..., 1] >= config.min_height_m)
    depth_sd = d**2 / REDWOOD_DISPARITY_CONSTANT * block_disparity_sd(noise)
    sigma = np.sqrt(config.point_sd_m**2 + (np.abs(np.sum(normal * rays, axis=-1)) * depth_sd) ** 2)
    keep &= plane_rms <= config.max_plane_rms_sigmas * sigma
    keep = _subsample(keep, config.max_points)
    n2 = normal[keep][:, [0, 2]]
    n2 /= np.hypot(n2[:, 0], n2[:, 1])[:, None]
    return PlanarCloud(points=points[keep], normals=n2, sigma=sigma[keep])


def _subsample(keep: np.ndarray, max_points: int) -> np.ndarray:
    """``keep`` with every k-th True kept (in raster order), k the smallest giving at most ``max_points``."""
    count = int(keep.sum())
    if count <= max_points:
        return keep
    step = math.ceil(count / max_points)
    flat = keep.reshape(-1).copy()
    index = np.flatnonzero(flat)
    flat[index] = False
    flat[index[::step]] = True
    return flat.reshape(keep.shape)
