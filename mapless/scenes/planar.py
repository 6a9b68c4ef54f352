"""Planar (x-z) geometry of obstacle segments: distances, capsule hits along rays, line angles.

The navigation geometry (``navgrid``) reduces the scene's obstacles to 2-D segments: a point is clear of
them when its distance to every segment is at least the clearance, i.e. outside every *capsule* (the segment
dilated by the clearance). These are the vectorized kernels for that test; all arrays are float64 metres, a
segment is a row (ax, az, bx, bz), a point a row (x, z).
"""

from __future__ import annotations

import math

import numpy as np


def segment_distances(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(N, K) Euclidean distance from each of ``points`` (N, 2) to each of ``segs`` (K, 4)."""
    a, b = segs[None, :, 0:2], segs[None, :, 2:4]
    p = points[:, None, :]
    e = b - a
    ee = (e * e).sum(axis=2)
    t = ((p - a) * e).sum(axis=2) / np.where(ee > 0, ee, 1.0)
    t = np.clip(t, 0.0, 1.0)
    q = a + t[:, :, None] * e
    return np.hypot(p[:, :, 0] - q[:, :, 0], p[:, :, 1] - q[:, :, 1])


def min_segment_distance(points: np.ndarray, segs: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    """(N,) distance from each point (N, 2) to the nearest of ``segs`` (K, 4); inf when K is 0. Chunked so that
    no temporary exceeds about ``chunk`` elements."""
    out = np.full(len(points), np.inf)
    if len(segs) == 0 or len(points) == 0:
        return out
    step = max(1, chunk // len(segs))
    for i in range(0, len(points), step):
        out[i : i + step] = segment_distances(points[i : i + step], segs).min(axis=1)
    return out


def capsule_hits(origins: np.ndarray, deltas: np.ndarray, segs: np.ndarray, radius: float) -> np.ndarray:
    """(M,) for each ray ``origins[m] + t * deltas[m]`` (both (M, 2)), the smallest t >= 0 at which it is within
    ``radius`` of any of ``segs`` (K, 4) (0 when it starts inside one), inf when it never is."""
    if len(segs) == 0:
        return np.full(len(origins), np.inf)
    o, d = origins[:, None, :], deltas[:, None, :]
    return pair_hits(o[..., 0], o[..., 1], d[..., 0], d[..., 1], segs[None, :, 0], segs[None, :, 1],
                     segs[None, :, 2], segs[None, :, 3], radius).min(axis=1)


def capsule_hit(sx: float, sz: float, dx: float, dz: float, segs: list, radius: float) -> float:
    """``capsule_hits`` for one ray and a few segments (a list of (ax, az, bx, bz)) in plain Python: a step's
    collision test, where numpy's per-call overhead would exceed the arithmetic. Same rules, same result."""
    best = math.inf
    qa = dx * dx + dz * dz
    r2 = radius * radius
    for ax, az, bx, bz in segs:
        for cx, cz in ((ax, az), (bx, bz)):
            rx, rz = sx - cx, sz - cz
            qb = dx * rx + dz * rz
            qc = rx * rx + rz * rz - r2
            if qa == 0:
                if qc < 0:
                    return 0.0
                continue
            disc = qb * qb - qa * qc
            if disc > 0:
                root = math.sqrt(disc)
                if root - qb > 0:
                    best = min(best, max((-qb - root) / qa, 0.0))
        ex, ez = bx - ax, bz - az
        length = math.hypot(ex, ez)
        if length == 0:
            continue
        ux, uz = ex / length, ez / length
        rx, rz = sx - ax, sz - az
        lo, hi = 0.0, math.inf
        for x0, v, a, b in ((rx * ux + rz * uz, dx * ux + dz * uz, 0.0, length),
                            (rz * ux - rx * uz, dz * ux - dx * uz, -radius, radius)):
            if v != 0:
                ta, tb = (a - x0) / v, (b - x0) / v
                lo, hi = max(lo, min(ta, tb)), min(hi, max(ta, tb))
            elif not a < x0 < b:
                lo, hi = math.inf, -math.inf
        if hi > lo:
            best = min(best, lo)
    return best


def pair_hits(ox, oz, dx, dz, ax, az, bx, bz, radius: float) -> np.ndarray:
    """Elementwise over broadcast coordinate arrays: the smallest t >= 0 at which the ray (ox, oz) + t (dx, dz)
    is within ``radius`` of the segment (ax, az)-(bx, bz) (0 when it starts inside), inf when never.

    A capsule is the union of two discs (at the ends) and a rectangle (the segment swept sideways by
    ``radius``), all convex, so the first time inside the capsule is the smallest of their entry times.
    """
    qa = dx * dx + dz * dz
    first = np.minimum(_disc_entry(ox - ax, oz - az, dx, dz, qa, radius),
                       _disc_entry(ox - bx, oz - bz, dx, dz, qa, radius))
    ex, ez = bx - ax, bz - az
    length = np.hypot(ex, ez)
    ok = length > 0
    safe = np.where(ok, length, 1.0)
    ux, uz = ex / safe, ez / safe
    rx, rz = ox - ax, oz - az
    lo_s, hi_s = _slab(rx * ux + rz * uz, dx * ux + dz * uz, 0.0, length)
    lo_w, hi_w = _slab(rz * ux - rx * uz, dz * ux - dx * uz, -radius, radius)
    lo = np.maximum(np.maximum(lo_s, lo_w), 0.0)
    hi = np.minimum(hi_s, hi_w)
    return np.minimum(first, np.where(ok & (hi > lo), lo, np.inf))


def _disc_entry(rx, rz, dx, dz, qa, radius: float) -> np.ndarray:
    """Entry time t >= 0 of rays (rx, rz) + t (dx, dz), relative to a disc's centre, into the open disc of
    ``radius`` (``qa`` = dx^2 + dz^2); inf if none."""
    qb = dx * rx + dz * rz
    qc = rx * rx + rz * rz - radius * radius
    disc = qb * qb - qa * qc
    root = np.sqrt(np.maximum(disc, 0.0))
    safe = np.where(qa > 0, qa, 1.0)
    hit = (disc > 0) & (qa > 0) & (root - qb > 0)
    return np.where(hit, np.maximum((-qb - root) / safe, 0.0), np.where((qa == 0) & (qc < 0), 0.0, np.inf))


def _slab(x0: np.ndarray, dx: np.ndarray, lo, hi):
    """The open interval of t where lo < x0 + t dx < hi, as (start, end); empty as (inf, -inf)."""
    moving = dx != 0
    safe = np.where(moving, dx, 1.0)
    ta, tb = (lo - x0) / safe, (hi - x0) / safe
    inside = (x0 > lo) & (x0 < hi)
    start = np.where(moving, np.minimum(ta, tb), np.where(inside, -np.inf, np.inf))
    end = np.where(moving, np.maximum(ta, tb), np.where(inside, np.inf, -np.inf))
    return start, end


def wrap_half_turn(angle: np.ndarray) -> np.ndarray:
    """Angles (radians) wrapped to [-pi/2, pi/2): the angle of a line, which has no direction."""
    return (angle + np.pi / 2) % np.pi - np.pi / 2
