"""The band outline: exact clipping of triangles to the height band, footprints (slivers behind their face),
the union with small holes filled, its simplification tolerance, and the edges it hands to the navigation grid."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from mapless.scenes import outline


def _area(poly: np.ndarray, count: int, axes=(0, 2)) -> float:
    p = poly[:count][:, list(axes)]
    x, z = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(z, -1)) - np.dot(np.roll(x, -1), z)))


def test_clip_to_band_against_analytic_pieces():
    """A sloped triangle over y in [0, 1] clipped to (0.2, 0.8): the part between two level lines, its x-z area
    from the analytic trapezoid; inside triangles are kept whole, outside ones dropped, one crossing both planes
    becomes a pentagon."""
    # right triangle (0,0,0) (1,1,0) (0,1,1): y = x + z... use a plane y = x over the unit right triangle in x-z
    tri = np.array([[[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])  # y = x on the x-z triangle x + z <= 1
    poly, count, source = outline.clip_to_band(tri, 0.2, 0.8)
    assert list(source) == [0] and 3 <= count[0] <= 5
    # the x-z part with 0.2 <= x <= 0.8 of the triangle x, z >= 0, x + z <= 1: integral of (1 - x) dx over it
    expected = (0.8 - 0.8 ** 2 / 2) - (0.2 - 0.2 ** 2 / 2)
    assert _area(poly[0], count[0]) == pytest.approx(expected, abs=1e-12)
    assert (poly[0, :count[0], 1] >= 0.2 - 1e-12).all() and (poly[0, :count[0], 1] <= 0.8 + 1e-12).all()

    inside = np.array([[[0.0, 0.3, 0.0], [1.0, 0.5, 0.0], [0.0, 0.7, 1.0]]])
    poly, count, _ = outline.clip_to_band(inside, 0.2, 0.8)
    assert count[0] == 3 and np.allclose(poly[0, :3], inside[0])
    below = np.array([[[0.0, 0.0, 0.0], [1.0, 0.1, 0.0], [0.0, 0.2, 1.0]]])  # touches lo, never above it
    assert len(outline.clip_to_band(below, 0.2, 0.8)[0]) == 0
    # a vertical-ish triangle from y = 0 to 1 at one corner and spanning x: crossing both planes gives 5 corners
    steep = np.array([[[0.0, 0.0, 0.0], [1.0, 0.5, 0.0], [0.0, 1.0, 1.0]]])
    poly, count, _ = outline.clip_to_band(steep, 0.2, 0.8)
    assert count[0] == 5


def test_a_vertical_face_becomes_a_strip_behind_it():
    """A wall face at z = 0 seen from +z (normal +z): the strip lies at z in [-SLIVER_M, 0], so the visible
    surface is exactly where the face is; with the normal flipped, the strip is on the other side."""
    face = np.array([[[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 1.0, 0.0]]])
    poly, count, source = outline.clip_to_band(face, 0.2, 0.8)
    for normal, side in ((np.array([[0.0, 0.0, 1.0]]), -1.0), (np.array([[0.0, 0.0, -1.0]]), 1.0)):
        (geom,), faces = outline.footprints(poly, count, normal)
        np.testing.assert_allclose(faces[:, [1, 3]], 0.0, atol=1e-15)  # the face itself, at z = 0
        lo, hi = sorted((0.0, side * outline.SLIVER_M))
        minx, minz, maxx, maxz = geom.bounds
        assert minz == pytest.approx(lo, abs=1e-15) and maxz == pytest.approx(hi, abs=1e-15)
        assert 0.39 < minx < 0.41 and 1.99 < maxx <= 2.0 + 1e-12  # the band's part: x from 0.4 (y = 0.2 x 2) to 2


def test_union_fills_holes_that_cannot_hold_the_agent_and_keeps_rooms():
    """Two rings of walls: a 0.3 m box (a wall's hollow inside: filled) and a 3 m room (kept as a hole)."""
    r = 0.2
    small = shapely.Polygon([(0, 0), (0.3, 0), (0.3, 0.3), (0, 0.3)]).buffer(0.01, join_style="mitre").difference(
        shapely.Polygon([(0, 0), (0.3, 0), (0.3, 0.3), (0, 0.3)]))
    room = shapely.Polygon([(5, 0), (8, 0), (8, 3), (5, 3)])
    walls = room.buffer(0.1, join_style="mitre").difference(room)
    out = outline.obstacle_outline(np.array([small, walls], dtype=object), 0.0, r)
    parts = list(shapely.get_parts(out))
    assert len(parts) == 2
    holes = sorted(len(p.interiors) for p in parts)
    assert holes == [0, 1]  # the small box is solid now, the room is still free space
    room_hole = shapely.Polygon([p for p in parts if p.interiors][0].interiors[0])
    assert room_hole.area == pytest.approx(9.0, rel=1e-9)


def test_simplification_stays_within_its_tolerance():
    """A noisy circle of 2,000 vertices (1 mm noise): simplified at 5 mm it keeps few vertices, and every point
    of either boundary lies within 5 mm (+ float) of the other."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 2 * math.pi, 2000, endpoint=False)
    rad = 0.5 + rng.normal(0, 0.001, len(t))
    disc = shapely.Polygon(np.stack([rad * np.cos(t), rad * np.sin(t)], axis=1))
    out = outline.obstacle_outline(np.array([disc], dtype=object), 0.005, 0.2)
    assert outline.outline_vertex_count(out) < 120
    assert shapely.hausdorff_distance(out.boundary, disc.boundary) <= 0.005 + 1e-9


def test_outline_segments_are_the_rings_edges():
    """Every ring edge once, exterior and holes: a square with a square hole gives 8 edges whose lengths sum to
    both perimeters."""
    square = shapely.Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [[(1, 1), (3, 1), (3, 3), (1, 3)]])
    segs, ring = outline.outline_segments(shapely.MultiPolygon([square]))
    assert segs.shape == (8, 4) and list(ring) == [0] * 4 + [1] * 4
    d = segs[:, 2:4] - segs[:, 0:2]
    mid = (segs[:, 0:2] + segs[:, 2:4]) / 2
    left = mid + 1e-3 * np.stack([-d[:, 1], d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    assert shapely.contains(square, shapely.points(left)).all()  # the obstacle lies on each edge's left
    assert np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]).sum() == pytest.approx(16 + 8)
    assert outline.outline_vertex_count(shapely.MultiPolygon([square])) == 8
    assert outline.outline_segments(shapely.Polygon())[0].shape == (0, 4)
