"""Planar segment kernels against naive references: distances by dense sampling, capsule hits by marching."""

from __future__ import annotations

import numpy as np

from mapless.scenes.planar import (
    capsule_hit,
    capsule_hits,
    min_segment_distance,
    segment_distances,
    wrap_half_turn,
)


def _segments(rng, n):
    a = rng.uniform(-1.0, 1.0, size=(n, 2))
    b = a + rng.uniform(-0.8, 0.8, size=(n, 2))
    segs = np.concatenate([a, b], axis=1)
    segs[:3, 2:] = segs[:3, :2]  # zero-length segments (points) too
    segs[3, 3] = segs[3, 1]  # axis-aligned
    return segs


def _sampled_distance(p, seg, n=20001):
    t = np.linspace(0.0, 1.0, n)[:, None]
    q = seg[:2] + t * (seg[2:] - seg[:2])
    return np.hypot(*(q - p).T).min()


def test_segment_distances_match_dense_sampling():
    rng = np.random.default_rng(0)
    segs = _segments(rng, 12)
    pts = rng.uniform(-1.5, 1.5, size=(40, 2))
    got = segment_distances(pts, segs)
    ref = np.array([[_sampled_distance(p, s) for s in segs] for p in pts])
    np.testing.assert_allclose(got, ref, atol=1e-4)  # sampling resolution 0.8 * sqrt(2) / 20000
    np.testing.assert_allclose(min_segment_distance(pts, segs, chunk=50), got.min(axis=1))
    assert np.isinf(min_segment_distance(pts, segs[:0])).all()


def test_capsule_hits_match_marching_along_the_ray():
    """The first t where the ray comes within the radius of a segment, against 4000 steps of the distance."""
    rng = np.random.default_rng(1)
    segs = _segments(rng, 6)
    radius = 0.2
    origins = rng.uniform(-2.0, 2.0, size=(60, 2))
    deltas = rng.uniform(-3.0, 3.0, size=(60, 2))
    deltas[0] = 0.0  # a ray that does not move
    got = capsule_hits(origins, deltas, segs, radius)
    t = np.linspace(0.0, 1.0, 4001)
    for o, d, hit in zip(origins, deltas, got):
        dist = min_segment_distance(o + t[:, None] * d, segs)
        inside = np.nonzero(dist < radius)[0]
        if len(inside) == 0:
            assert hit > 1.0 - 1e-3, (o, d, hit)
        elif inside[0] == 0:
            assert hit == 0.0
        else:
            assert t[inside[0] - 1] - 1e-9 <= hit <= t[inside[0]] + 1e-9, (o, d, hit, t[inside[0]])
    assert np.isinf(capsule_hits(origins, deltas, segs[:0], radius)).all()


def test_scalar_capsule_hit_matches_the_vectorized_kernel():
    rng = np.random.default_rng(2)
    segs = _segments(rng, 8)
    origins = rng.uniform(-2.0, 2.0, size=(300, 2))
    deltas = rng.uniform(-3.0, 3.0, size=(300, 2))
    deltas[:3] = 0.0
    want = capsule_hits(origins, deltas, segs, 0.2)
    got = [capsule_hit(o[0], o[1], d[0], d[1], segs.tolist(), 0.2) for o, d in zip(origins, deltas)]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert np.isfinite(want).sum() > 50 and (want == 0).sum() > 10  # hits, misses and starts inside


def test_wrap_half_turn_gives_line_angles():
    a = np.array([0.0, np.pi, -np.pi / 2, 3 * np.pi / 4, 5.0])
    w = wrap_half_turn(a)
    assert ((w >= -np.pi / 2) & (w < np.pi / 2)).all()
    np.testing.assert_allclose(np.cos(2 * w), np.cos(2 * a), atol=1e-12)  # same line
