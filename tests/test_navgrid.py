"""The navigation grid: exact clearance, islands, geodesics against analytic paths, try_step, snapping, the
rasterizer.

Scenes are built from ``shapes.quad`` / ``shapes.box`` at the defaults (0.05 m cells, 0.20 m clearance, agent
height 0.88 m). Walls are placed off the cell lattice (offset 0.013 m) unless a test says otherwise, so that no
wall face lies exactly half a cell from a cell centre (the conservative obstacle marking would then be a
floating-point tie).

Reference shortest paths: the obstacle of the free space is the wall block dilated by r = 0.20 m (the clearance,
HABITAT_FACTS section 1), a rounded rectangle; the shortest path from s to g around one convex obstacle is the
shorter valid chain of the convex hull of the obstacle and {s, g} (the taut string), computed with scipy.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from mapless.config import AgentConfig, NavGridConfig
from mapless.scenes.mesh import SceneMesh
from mapless.scenes.navgrid import NavGridError, build_navgrid, rasterize_triangles
from mapless.scenes.shapes import Material, box, quad, with_textures

MAT = Material(-1)
NO_TEXTURES = np.zeros((0, 1, 1, 3), np.uint8)
AGENT = AgentConfig()
CFG = NavGridConfig()
H = CFG.cell_m
EROSION_M = 0.20
WALL_T = 0.1
OFF = 0.013


def _floor(x0, z0, x1, z1):
    return quad(np.array([(x0, 0, z1), (x1, 0, z1), (x1, 0, z0), (x0, 0, z0)]), MAT)


def _wall(x0, z0, x1, z1, height=2.5):
    return box((x0, 0.0, z0), (x1, height, z1), MAT, skip=("-y",))


def _room_parts(x0, z0, x1, z1, t=WALL_T):
    """Floor [x0, x1] x [z0, z1] and four walls of thickness t just outside it."""
    return [
        _floor(x0, z0, x1, z1),
        _wall(x0 - t, z0 - t, x0, z1 + t),
        _wall(x1, z0 - t, x1 + t, z1 + t),
        _wall(x0, z0 - t, x1, z0),
        _wall(x0, z1, x1, z1 + t),
    ]


def _grid(parts, cfg=CFG):
    return build_navgrid(with_textures(parts, NO_TEXTURES), AGENT, cfg)


def _navigable_centres(grid) -> np.ndarray:
    rows, cols = np.nonzero(grid.navigable)
    return np.stack([grid.origin[0] + (cols + 0.5) * H, grid.origin[1] + (rows + 0.5) * H], axis=1)


def _rounded_rect(x0, z0, x1, z1, r, n=90) -> np.ndarray:
    """Polygon (x, z) of the rectangle [x0, x1] x [z0, z1] dilated by r (circular corners, n points each)."""
    pts = []
    for cx, cz, a0 in [(x1, z0, -90.0), (x1, z1, 0.0), (x0, z1, 90.0), (x0, z0, 180.0)]:
        a = np.radians(a0 + np.linspace(0.0, 90.0, n))
        pts.append(np.stack([cx + r * np.cos(a), cz + r * np.sin(a)], axis=1))
    return np.concatenate(pts)


def _taut_path(s, g, obstacle, valid=None) -> float:
    """Length of the shortest s-g path around a convex obstacle polygon: the hull chain from s to g that
    ``valid`` (a predicate on the chain's (n, 2) points) accepts; exactly one chain must be valid. Without
    ``valid`` (a free-standing obstacle), the shorter chain."""
    pts = np.vstack([s, g, obstacle])
    order = list(ConvexHull(pts).vertices)
    assert 0 in order and 1 in order, "s and g must lie outside the obstacle's hull"
    i, j, n = order.index(0), order.index(1), len(order)
    chains = [[order[(i + k) % n] for k in range((j - i) % n + 1)],
              [order[(j + k) % n] for k in range((i - j) % n + 1)]]
    lengths = [float(sum(np.linalg.norm(pts[c[k + 1]] - pts[c[k]]) for k in range(len(c) - 1))) for c in chains]
    if valid is None:
        return min(lengths)
    ok = [n for c, n in zip(chains, lengths) if valid(pts[c])]
    assert len(ok) == 1
    return ok[0]


# ------------------------------------------------------------------------------------------------ scenes
@pytest.fixture(scope="module")
def room():
    """Empty 5 x 4 m room, walls off the cell lattice."""
    return _grid(_room_parts(OFF, OFF, 5.0 + OFF, 4.0 + OFF))


def _l_corridor_parts():
    """L-shaped corridor 1 m wide: leg A = [0, 4] x [0, 1], leg B = [3, 4] x [1, 4] (shifted by OFF); the inner
    corner is at (3, 1) + OFF, with the solid block [0, 3] x [1, 4 + t] inside the L."""
    o, t = OFF, WALL_T
    return [
        _floor(o, o, 4 + o, 1 + o), _floor(3 + o, 1 + o, 4 + o, 4 + o),
        _wall(-t + o, -t + o, o, 1 + t + o), _wall(o, -t + o, 4 + t + o, o), _wall(4 + o, o, 4 + t + o, 4 + t + o),
        _wall(o, 1 + o, 3 + o, 1 + t + o), _wall(3 - t + o, 1 + t + o, 3 + o, 4 + t + o),
        _wall(3 + o, 4 + o, 4 + o, 4 + t + o),
    ]


@pytest.fixture(scope="module")
def l_corridor():
    return _grid(_l_corridor_parts())


def _door_parts():
    """5 x 4 m room split by a wall at z = 2 (thickness 0.1) with a 1 m doorway x in [2, 3] (shifted by OFF)."""
    o, t = OFF, WALL_T
    return _room_parts(o, o, 5 + o, 4 + o) + [
        _wall(o, 1.95 + o, 2 + o, 1.95 + t + o), _wall(3 + o, 1.95 + o, 5 + o, 1.95 + t + o)]


@pytest.fixture(scope="module")
def door_room():
    return _grid(_door_parts())


# ------------------------------------------------------------------------------------------------ empty room
def test_empty_room_geodesic_is_euclidean(room):
    """Pairs at least 1 m apart: |geodesic / euclidean - 1| < 1 % (the straight line: it is exact here)."""
    rng = np.random.default_rng(0)
    ratios = []
    for _ in range(40):
        goal = room.sample_navigable(rng)
        for _ in range(6):
            start = room.sample_navigable(rng)
            euclid = math.hypot(start[0] - goal[0], start[2] - goal[2])
            if euclid < 1.0:
                continue
            ratios.append(room.geodesic_distance(start, goal) / euclid)
    ratios = np.array(ratios)
    assert len(ratios) > 150
    assert np.all(np.abs(ratios - 1.0) < 0.01), (ratios.min(), ratios.max())


def test_geodesic_is_symmetric(room):
    rng = np.random.default_rng(1)
    for _ in range(10):
        a, b = room.sample_navigable(rng), room.sample_navigable(rng)
        assert room.geodesic_distance(a, b) == pytest.approx(room.geodesic_distance(b, a), rel=0.01, abs=0.01)


def _short_visible_pairs(grid, n, seed):
    """(start, goal, euclidean) with 0.1-0.6 m between them, both navigable, in the open room."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        goal = grid.sample_navigable(rng)
        ang, dist = rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 0.6)
        start = goal + dist * np.array([math.cos(ang), 0.0, math.sin(ang)])
        if grid.is_navigable(start):
            out.append((start, goal, dist))
    return out


def test_short_visible_geodesic_within_one_percent(room):
    """Near the goal, where Success is decided at 0.36 m, the geodesic of a visible pair is its straight-line
    distance within 1 % + 1 mm (Habitat's string-pulled path is exact there)."""
    for start, goal, dist in _short_visible_pairs(room, 120, 11):
        assert abs(room.geodesic_distance(start, goal) - dist) <= 0.01 * dist + 0.001, (start, goal, dist)


def test_geodesic_from_a_point_to_itself_is_zero(room):
    """HS returns 0 for equal snapped ends; a bilinear read of the distance cone alone would give 2-3.5 cm."""
    rng = np.random.default_rng(12)
    for _ in range(10):
        a = room.sample_navigable(rng)
        assert room.geodesic_distance(a, a) < 1e-3


@pytest.mark.parametrize("offset", [0.0, 0.013, 0.029, 0.041])
def test_empty_room_erosion_is_twenty_centimetres(offset):
    """The navigable area ends 0.20 m from each wall, within one cell; every navigable cell centre keeps at
    least radius - h/2 from the walls (the wall marking is within half a cell of the surface)."""
    x0, z0, x1, z1 = offset, offset, 5.0 + offset, 4.0 + offset
    grid = _grid(_room_parts(x0, z0, x1, z1))
    rows, cols = np.nonzero(grid.navigable)
    gaps = {
        "-x": grid.origin[0] + cols.min() * H - x0,
        "+x": x1 - (grid.origin[0] + (cols.max() + 1) * H),
        "-z": grid.origin[1] + rows.min() * H - z0,
        "+z": z1 - (grid.origin[1] + (rows.max() + 1) * H),
    }
    for side, gap in gaps.items():
        assert abs(gap - EROSION_M) <= H + 1e-9, (side, gap)
    centres = _navigable_centres(grid)
    clearance = np.minimum.reduce([centres[:, 0] - x0, x1 - centres[:, 0], centres[:, 1] - z0, z1 - centres[:, 1]])
    assert clearance.min() >= AGENT.radius_m - H / 2 - 1e-9
    # The interior is fully navigable: one island, a rectangle (no holes).
    assert grid.islands.max() == 1
    assert grid.navigable[rows.min():rows.max() + 1, cols.min():cols.max() + 1].all()


# ------------------------------------------------------------------------------------------------ corners, doors
def _sample_pairs(grid, n, seed, start_box, goal_box, keep=None):
    """``n`` (start, goal) pairs drawn uniformly from two x-z boxes ((x_lo, x_hi), (z_lo, z_hi), shifted by OFF),
    each point navigable and the pair passing ``keep`` if given."""
    rng = np.random.default_rng(seed)

    def draw(box):
        (x_lo, x_hi), (z_lo, z_hi) = box
        return np.array([rng.uniform(x_lo, x_hi) + OFF, 0.0, rng.uniform(z_lo, z_hi) + OFF])

    pairs = []
    while len(pairs) < n:
        s, g = draw(start_box), draw(goal_box)
        if grid.is_navigable(s) and grid.is_navigable(g) and (keep is None or keep(s, g)):
            pairs.append((s, g))
    return pairs


def _l_pairs(grid, n, seed):
    return _sample_pairs(grid, n, seed, ((0.4, 2.6), (0.3, 0.7)), ((3.3, 3.7), (1.4, 3.7)))


def _l_reference(s, g):
    block = _rounded_rect(OFF, 1 + OFF, 3 + OFF, 4 + WALL_T + OFF, EROSION_M)
    return _taut_path(s[[0, 2]], g[[0, 2]], block, lambda p: p[:, 1].max() < 4.0 + OFF)  # around the inner corner


def _door_pairs(grid, n, seed):
    return _sample_pairs(grid, n, seed, ((0.5, 1.8), (0.4, 1.5)), ((0.5, 1.8), (2.5, 3.6)))


def _door_reference(s, g):
    jamb = _rounded_rect(-WALL_T + OFF, 1.95 + OFF, 2 + OFF, 2.05 + OFF, EROSION_M)
    return _taut_path(s[[0, 2]], g[[0, 2]], jamb, lambda p: p[:, 0].min() > OFF)  # through the doorway


def test_corner_and_door_paths_never_cut_through_walls(l_corridor, door_room):
    """Lower bound: the geodesic is never shorter than the taut path around the dilated corner / jamb, and the
    straight line through the wall is shorter."""
    for grid, pairs, ref in ((l_corridor, _l_pairs(l_corridor, 25, 2), _l_reference),
                             (door_room, _door_pairs(door_room, 25, 3), _door_reference)):
        for s, g in pairs:
            analytic = ref(s, g)
            geo = grid.geodesic_distance(s, g)
            assert math.hypot(*(s - g)[[0, 2]]) < analytic - 0.02
            assert geo >= 0.99 * analytic, (s, g, geo, analytic)
            assert geo <= 1.02 * analytic + 0.10, (s, g, geo, analytic)  # never cuts through walls


def _corner_parts():
    """A 6 x 6 m room whose top-left quarter [0, 3] x [3, 6] (shifted by OFF) is a solid block: one convex corner
    at (3, 3) + OFF."""
    o = OFF
    return _room_parts(o, o, 6 + o, 6 + o) + [_wall(o, 3 + o, 3 + o, 6 + o)]


def _corner_pairs(grid, n, seed):
    """Start below the block, goal right of it, the straight line between them through the block."""
    block = _rounded_rect(OFF, 3 + OFF, 3 + OFF, 6 + OFF, EROSION_M)

    def blocked(s, g):
        around = _taut_path(s[[0, 2]], g[[0, 2]], block, lambda p: p[:, 1].max() < 6.0)
        return around > math.hypot(*(s - g)[[0, 2]]) + 0.01

    return _sample_pairs(grid, n, seed, ((0.4, 2.0), (1.5, 2.6)), ((3.4, 4.5), (4.0, 5.6)), blocked)


def _corner_reference(s, g):
    block = _rounded_rect(OFF, 3 + OFF, 3 + OFF, 6 + OFF, EROSION_M)
    return _taut_path(s[[0, 2]], g[[0, 2]], block, lambda p: p[:, 1].max() < 6.0 + OFF)  # around (3, 3)


PILLAR = (2.8 + OFF, 2.3 + OFF, 3.2 + OFF, 2.7 + OFF)


def _pillar_pairs(grid, n, seed):
    """Start left of a 0.4 m square pillar, goal right of it, the straight line between them through it."""
    return _sample_pairs(grid, n, seed, ((0.8, 2.2), (2.25, 2.75)), ((3.8, 5.2), (2.25, 2.75)))


def _pillar_reference(s, g):
    return _taut_path(s[[0, 2]], g[[0, 2]], _rounded_rect(*PILLAR, EROSION_M))  # the shorter way round


@pytest.mark.parametrize("case", ["one corner", "L corridor", "doorway", "pillar"])
def test_geodesic_within_half_a_percent_of_analytic(case, l_corridor, door_room):
    """Against the exact shortest path in the eroded free space (taut string around the obstacle dilated by
    0.20 m, circular corners): within 0.5 %, and never shorter (the corner polygons are circumscribed)."""
    if case == "one corner":
        grid = _grid(_corner_parts())
        pairs, ref = _corner_pairs(grid, 20, 8), _corner_reference
    elif case == "L corridor":
        grid, pairs, ref = l_corridor, _l_pairs(l_corridor, 20, 2), _l_reference
    elif case == "doorway":
        grid, pairs, ref = door_room, _door_pairs(door_room, 20, 3), _door_reference
    else:
        grid = _grid(_room_parts(OFF, OFF, 6 + OFF, 5 + OFF) + [_wall(*PILLAR)])
        pairs, ref = _pillar_pairs(grid, 20, 9), _pillar_reference
    errors = []
    for s, g in pairs:
        analytic = ref(s, g)
        assert math.hypot(*(s - g)[[0, 2]]) < analytic - 0.01  # the straight line is blocked
        errors.append(grid.geodesic_distance(s, g) / analytic - 1.0)
        errors.append(grid.geodesic_distance(g, s) / analytic - 1.0)
    assert -1e-4 < min(errors) and max(errors) < 0.005, (case, min(errors), max(errors))


def test_door_connects_rooms_and_has_eroded_width(door_room):
    above, below = np.array([1.0, 0, 3.0]) + OFF, np.array([1.0, 0, 1.0]) + OFF
    assert door_room.island_of(above) == door_room.island_of(below) != 0
    # The doorway [2, 3] is navigable only where x is 0.20 m (+- one cell) from each jamb.
    row, _ = door_room.cell_of(np.array([0.0, 0.0, 2.0 + OFF]))
    cols = np.nonzero(door_room.navigable[row])[0]
    x_lo = door_room.origin[0] + cols.min() * H - OFF
    x_hi = door_room.origin[0] + (cols.max() + 1) * H - OFF
    assert abs(x_lo - (2.0 + EROSION_M)) <= H + 1e-9 and abs(x_hi - (3.0 - EROSION_M)) <= H + 1e-9


def test_narrow_door_blocks_the_agent():
    """A 0.30 m doorway is narrower than the 0.36 m body: the two halves are different islands."""
    o = OFF
    parts = _room_parts(o, o, 5 + o, 4 + o) + [
        _wall(o, 1.95 + o, 2 + o, 2.05 + o), _wall(2.3 + o, 1.95 + o, 5 + o, 2.05 + o)]
    grid = _grid(parts)
    a, b = np.array([1.0, 0, 1.0]) + o, np.array([1.0, 0, 3.0]) + o
    assert grid.island_of(a) != 0 and grid.island_of(b) != 0 and grid.island_of(a) != grid.island_of(b)
    assert grid.geodesic_distance(a, b) == math.inf


def test_closed_rooms_are_unreachable():
    parts = _room_parts(OFF, OFF, 3 + OFF, 3 + OFF) + _room_parts(5 + OFF, OFF, 8 + OFF, 3 + OFF)
    grid = _grid(parts)
    a, b = np.array([1.5, 0, 1.5]) + OFF, np.array([6.5, 0, 1.5]) + OFF
    ia, ib = grid.island_of(a), grid.island_of(b)
    assert ia != 0 and ib != 0 and ia != ib
    assert grid.islands.max() == 2
    assert grid.geodesic_distance(a, b) == math.inf
    assert grid.geodesic_distance(b, a) == math.inf
    field, rng = grid.distance_field(a), np.random.default_rng(13)
    assert all(grid.distance_at(field, grid.sample_navigable(rng, ib)) == math.inf for _ in range(20))
    assert grid.geodesic_distance(a, a + np.array([1.0, 0, 0])) == pytest.approx(1.0, rel=0.01)
    # A point in the wall between them is off the grid's navigable area.
    assert grid.geodesic_distance(np.array([4.0, 0, 1.5]), b) == math.inf


# ------------------------------------------------------------------------------------------------ try_step
def _on_segment(p, a, b, tol=1e-9):
    d = b[[0, 2]] - a[[0, 2]]
    v = p[[0, 2]] - a[[0, 2]]
    cross = d[0] * v[1] - d[1] * v[0]
    t = float(v @ d) / float(d @ d)
    return abs(cross) <= tol * max(1.0, float(np.linalg.norm(d))) and -tol <= t <= 1 + tol, t


def test_try_step_free_move_returns_end(room):
    rng = np.random.default_rng(4)
    for _ in range(50):
        start = np.array([rng.uniform(1.0, 4.0), 0.0, rng.uniform(1.0, 3.0)])
        yaw = rng.uniform(-math.pi, math.pi)
        end = start + 0.25 * np.array([-math.sin(yaw), 0.0, -math.cos(yaw)])
        np.testing.assert_array_equal(room.try_step(start, end), [end[0], room.floor_y, end[2]])
    p = np.array([2.0, 0.0, 2.0])
    np.testing.assert_array_equal(room.try_step(p, p), p)


def test_try_step_into_wall_stops_at_boundary_without_sliding(room):
    x_boundary = OFF + EROSION_M  # left edge of the navigable area: exactly the clearance from the wall at x = OFF
    rng = np.random.default_rng(5)
    for _ in range(40):
        start = np.array([x_boundary + rng.uniform(0.02, 0.08), 0.0, rng.uniform(1.0, 3.0)])
        angle = rng.uniform(-1.2, 1.2)  # up to ~69 deg from the wall normal
        end = start + 0.25 * np.array([-math.cos(angle), 0.0, math.sin(angle)])
        out = room.try_step(start, end)
        assert room.is_navigable(out)
        on, t = _on_segment(out, start, end)
        assert on and t < 1.0  # no motion along the wall: the result lies on start -> end, short of the end
        # It stops at the boundary, pulled back by 1e-4 m along the segment.
        assert x_boundary - 1e-9 <= out[0] <= x_boundary + 1e-4 + 1e-9
    # Straight into the wall: the lateral coordinate does not change at all.
    start = np.array([x_boundary + 0.1, 0.0, 2.1234])
    out = room.try_step(start, start - np.array([0.25, 0.0, 0.0]))
    assert out[2] == start[2]
    assert out[0] == pytest.approx(x_boundary + 1e-4, abs=5e-9)  # the stop is 2e-9 m inside the clearance


def test_try_step_stops_at_first_wall_even_if_end_is_navigable(door_room):
    """A step from one room through the dividing wall into the other room stops before the wall."""
    start = np.array([1.0 + OFF, 0.0, 1.85 + OFF - EROSION_M])
    end = start + np.array([0.0, 0.0, 0.75])
    assert door_room.is_navigable(start) and door_room.is_navigable(end)
    out = door_room.try_step(start, end)
    assert out[0] == start[0] and out[2] < 1.95 + OFF - 0.1
    assert door_room.is_navigable(out)


def test_try_step_off_grid_start_returns_start(room):
    for start in (np.array([0.05, 0.3, 2.0]), np.array([-7.0, 0.0, 2.0]), np.array([2.0, 0.0, 40.0])):
        assert not room.is_navigable(start)
        out = room.try_step(start, start + np.array([0.25, 0.0, 0.0]))
        np.testing.assert_array_equal(out, [start[0], room.floor_y, start[2]])
    # An end far outside the grid stops at the boundary (no indexing past the array).
    out = room.try_step(np.array([2.5, 0.0, 2.0]), np.array([50.0, 0.0, 2.0]))
    assert room.is_navigable(out) and out[0] < 5.0 + OFF - 0.1


# ------------------------------------------------------------------------------------------------ snap, sample
def test_snap_and_sample_give_navigable_points(room, door_room):
    rng = np.random.default_rng(6)
    for grid in (room, door_room):
        pts = np.array([grid.sample_navigable(rng) for _ in range(500)])
        assert all(grid.is_navigable(p) for p in pts)
        np.testing.assert_array_equal(pts[:, 1], grid.floor_y)
        island = grid.island_of(pts[0])
        assert all(grid.island_of(grid.sample_navigable(rng, island=island)) == island for _ in range(50))
        for _ in range(100):
            p = np.array([rng.uniform(-0.5, 5.5), 0.37, rng.uniform(-0.5, 4.5)])
            snapped = grid.snap(p)
            assert snapped is not None and grid.is_navigable(snapped)
            if grid.is_navigable(p):
                np.testing.assert_array_equal(snapped, [p[0], grid.floor_y, p[2]])
            else:
                # the nearest navigable cell centre: no navigable centre is closer by more than half a cell
                d = math.hypot(snapped[0] - p[0], snapped[2] - p[2])
                centres = _navigable_centres(grid)
                assert d <= np.hypot(*(centres - p[[0, 2]]).T).min() + H * 0.71
        assert grid.snap(np.array([20.0, 0.0, 20.0])) is None
        assert grid.snap(np.array([20.0, 0.0, 20.0]), max_distance_m=100.0) is not None
    # The sampled points cover the room uniformly: the mean is the centre within 4 standard errors.
    pts = np.array([room.sample_navigable(rng) for _ in range(4000)])
    se = np.array([4.6, 3.6]) / math.sqrt(12 * 4000)
    np.testing.assert_array_less(np.abs(pts[:, [0, 2]].mean(axis=0) - [2.5 + OFF, 2.0 + OFF]), 4 * se + 0.01)


# ------------------------------------------------------------------------------------------------ rasterizer
def _point_segment_dist(p, a, b):
    ab = b - a
    denom = float(ab @ ab)
    t = 0.0 if denom == 0 else min(1.0, max(0.0, float((p - a) @ ab) / denom))
    return float(np.linalg.norm(p - (a + t * ab)))


def _edge_sides(p, tri):
    out = []
    for k in range(3):
        a, b = tri[k], tri[(k + 1) % 3]
        out.append((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]))
    return out


def _inside(p, tri):
    s = _edge_sides(p, tri)
    return (min(s) >= 0 or max(s) <= 0) and any(v != 0 for v in s) if abs(_area2(tri)) > 0 else False


def _area2(tri):
    return (tri[1][0] - tri[0][0]) * (tri[2][1] - tri[0][1]) - (tri[1][1] - tri[0][1]) * (tri[2][0] - tri[0][0])


def _dist_to_triangle(p, tri, inside):
    if inside:
        return 0.0
    return min(_point_segment_dist(p, tri[k], tri[(k + 1) % 3]) for k in range(3))


def _square_meets_triangle(p, half, tri):
    """Whether the axis-aligned square of half-side ``half`` centred at p meets a (possibly degenerate)
    triangle: separating-axis test over the square's axes and the triangle's edge normals."""
    axes = [np.array([1.0, 0.0]), np.array([0.0, 1.0])]
    for k in range(3):
        e = tri[(k + 1) % 3] - tri[k]
        if float(e @ e) > 0:
            axes.append(np.array([-e[1], e[0]]) / math.sqrt(float(e @ e)))
    for n in axes:
        proj = tri @ n
        centre, radius = float(p @ n), half * (abs(n[0]) + abs(n[1]))
        if proj.max() < centre - radius or proj.min() > centre + radius:
            return False
    return True


def _reference_raster(tris, origin, h, shape, margin):
    """Plain loop over cells and triangles. Returns (must, may): cells the rasterizer must mark and cells it may
    mark. margin 0: centres inside the closed triangle, 1e-6 from its edges (must) or within 1e-6 (may). margin >
    0: the docstring's rule is a square window, L-infinity distance <= margin (must: window shrunk by 1e-6,
    may: grown by 1e-6); the Euclidean distance <= margin is a subset, checked separately. The cell of each
    triangle's centroid is always marked."""
    rows, cols = shape
    must = np.zeros(shape, bool)
    may = np.zeros(shape, bool)
    euclid = np.zeros(shape, bool)
    for tri in tris:
        cen = tri.mean(axis=0)
        cc = math.floor((cen[0] - origin[0]) / h)
        cr = math.floor((cen[1] - origin[1]) / h)
        if 0 <= cr < rows and 0 <= cc < cols:
            must[cr, cc] = may[cr, cc] = True
        xmin, zmin = tri.min(axis=0) - margin - h
        xmax, zmax = tri.max(axis=0) + margin + h
        for r in range(max(0, math.floor((zmin - origin[1]) / h)), min(rows, math.ceil((zmax - origin[1]) / h))):
            for c in range(max(0, math.floor((xmin - origin[0]) / h)), min(cols, math.ceil((xmax - origin[0]) / h))):
                p = np.array([origin[0] + (c + 0.5) * h, origin[1] + (r + 0.5) * h])
                inside = _inside(p, tri)
                if margin == 0:
                    edge = min(_point_segment_dist(p, tri[k], tri[(k + 1) % 3]) for k in range(3))
                    if inside and edge > 1e-6:
                        must[r, c] = True
                    if inside or edge <= 1e-6:
                        may[r, c] = True
                else:
                    if _square_meets_triangle(p, margin - 1e-6, tri):
                        must[r, c] = True
                    if _square_meets_triangle(p, margin + 1e-6, tri):
                        may[r, c] = True
                    if _dist_to_triangle(p, tri, inside) <= margin - 1e-6:
                        euclid[r, c] = True
    return must, may, euclid


def _random_triangles(rng, n, lo, hi):
    tris = [rng.uniform(lo, hi, size=(3, 2)) for _ in range(n)]
    # small, thin and degenerate (edge-on wall) triangles too
    for _ in range(n // 3):
        c = rng.uniform(lo + 0.3, hi - 0.3, 2)
        tris.append(c + rng.uniform(-0.04, 0.04, size=(3, 2)))
        a, b = rng.uniform(lo, hi, 2), rng.uniform(lo, hi, 2)
        tris.append(np.array([a, b, a + 0.5 * (b - a)]))  # collinear
        tris.append(np.array([a, b, a + 0.5 * (b - a) + 1e-3 * rng.standard_normal(2)]))
    return np.array(tris)


@pytest.mark.parametrize("margin_cells", [0.0, 0.5, 1.3])
def test_rasterizer_matches_naive_reference(margin_cells):
    rng = np.random.default_rng(int(10 * margin_cells) + 7)
    h, origin, shape = 0.1, (-0.23, 0.41), (30, 34)
    # corners reach beyond the grid on all sides, so clipping is exercised
    tris = _random_triangles(rng, 18, -0.6, 3.6)
    tris[:, :, 1] += 0.2
    margin = margin_cells * h
    got = rasterize_triangles(tris, origin, h, shape, margin=margin)
    must, may, euclid = _reference_raster(tris, origin, h, shape, margin)
    assert must.sum() > 100
    assert not (euclid & ~got).any()  # conservative: every cell within the margin (Euclidean) is marked
    missing = must & ~got
    extra = got & ~may
    assert not missing.any(), np.argwhere(missing)[:10]
    assert not extra.any(), np.argwhere(extra)[:10]


def test_rasterizer_marks_edge_on_walls_conservatively():
    """A vertical wall face projects to a segment; margin h/2 marks every cell whose centre is within half a
    cell of it (square window), and nothing else."""
    h, origin, shape = 0.05, (0.0, 0.0), (40, 40)
    a, b = np.array([-0.1, 0.207]), np.array([2.1, 1.733])  # crosses the whole grid
    tris = np.array([[a, b, b], [a, a, b]])
    got = rasterize_triangles(tris, origin, h, shape, margin=h / 2)
    rr, cc = np.meshgrid(np.arange(40), np.arange(40), indexing="ij")
    centres = np.stack([(cc + 0.5) * h, (rr + 0.5) * h], axis=-1)
    d = np.array([[_point_segment_dist(centres[r, c], a, b) for c in range(40)] for r in range(40)])
    assert got[d <= h / 2 - 1e-9].all()  # every cell the wall passes within half a cell of
    assert not got[d > h / math.sqrt(2) + 1e-9].any()  # square window of half-side h/2
    # The marked band is one connected line: no gaps a 4-connected flood could pass.
    from scipy import ndimage
    assert ndimage.label(~got)[1] == 2


# ------------------------------------------------------------------------------------------------ errors
def test_build_navgrid_errors_name_the_source():
    walls = with_textures([_wall(0, 0, 0.1, 3.0)], NO_TEXTURES)
    tri = walls.triangles
    vertical = np.abs(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 1]) < 1e-9  # drop the top face
    walls_only = SceneMesh(vertices=walls.vertices, faces=walls.faces[vertical], uvs=walls.uvs, colors=walls.colors,
                           layers=walls.layers, textures=walls.textures)
    with pytest.raises(NavGridError, match="scenes/walls.glb"):
        build_navgrid(walls_only, AGENT, CFG, source="scenes/walls.glb")
    empty = SceneMesh(vertices=np.zeros((0, 3), np.float32), faces=np.zeros((0, 3), np.uint32),
                      uvs=np.zeros((0, 2), np.float32), colors=np.zeros((0, 3), np.float32),
                      layers=np.zeros((0,), np.float32), textures=NO_TEXTURES)
    with pytest.raises(NavGridError, match="empty.obj"):
        build_navgrid(empty, AGENT, CFG, source="empty.obj")
    # a floor too narrow for the body
    corridor = with_textures(_room_parts(0.0, 0.0, 3.0, 0.3), NO_TEXTURES)
    with pytest.raises(NavGridError, match="narrow.glb"):
        build_navgrid(corridor, AGENT, CFG, source="narrow.glb")
    # a floor level with no floor near the requested height
    with pytest.raises(NavGridError, match="room.glb"):
        build_navgrid(with_textures(_room_parts(0, 0, 3, 3), NO_TEXTURES), AGENT, CFG, floor_y=1.5, source="room.glb")


# ------------------------------------------------------------------------------------------------ exact clearance
CLEARANCE_ANGLES_DEG = (0.0, 15.0, 30.0, 37.3, 45.0)
CLEARANCE_OFFSETS = [(k * H / 20, (7 * k % 20) * H / 20) for k in range(20)]


def _rotated_room(angle_deg, shift, side=3.0, t=WALL_T, cfg=CFG):
    """A side x side room (floor up to the walls' inner faces, walls of thickness t outside it) rotated by
    ``angle_deg`` about its centre (2.5, 2.5) and moved by ``shift``; returns (grid, wall frames) where each
    frame is (a point on the wall's inner face, its inward unit normal, the unit direction along it), in x-z."""
    lo, hi = 2.5 - side / 2, 2.5 + side / 2
    parts = _room_parts(lo, lo, hi, hi, t)
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    centre = np.array([2.5, 2.5])
    for part in parts:
        xz = part.vertices[:, [0, 2]].astype(np.float64) - centre
        part.vertices[:, [0, 2]] = xz @ rot.T + centre + np.asarray(shift)
    frames = []
    for p, n in (((lo, 2.5), (1.0, 0.0)), ((hi, 2.5), (-1.0, 0.0)), ((2.5, lo), (0.0, 1.0)), ((2.5, hi), (0.0, -1.0))):
        q = rot @ (np.array(p) - centre) + centre + np.asarray(shift)
        nn = rot @ np.array(n)
        frames.append((q, nn, np.array([-nn[1], nn[0]])))
    return _grid(parts, cfg), frames


def _boundary_distance(grid, q, n):
    """Distance from the wall point q along the inward normal n at which the area becomes navigable (bisection
    to 1e-9 m between 0.1 m, not navigable, and 0.4 m, navigable)."""
    lo, hi = 0.1, 0.4
    def at(d):
        return np.array([q[0] + d * n[0], 0.0, q[1] + d * n[1]])

    assert not grid.is_navigable(at(lo)) and grid.is_navigable(at(hi))
    while hi - lo > 1e-9:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if grid.is_navigable(at(mid)) else (mid, hi)
    return hi


def clearance_table(cfg=CFG):
    """{angle: (min, max)} over the 20 offsets, 4 walls and 5 points along each wall of the distance from the
    wall surface to the navigable boundary, metres."""
    out = {}
    for angle in CLEARANCE_ANGLES_DEG:
        ds = []
        for shift in CLEARANCE_OFFSETS:
            grid, frames = _rotated_room(angle, shift, cfg=cfg)
            for q, n, u in frames:
                for s in np.linspace(-0.9, 0.9, 5):
                    ds.append(_boundary_distance(grid, q + s * u, n))
        out[angle] = (min(ds), max(ds))
    return out


def test_clearance_is_exact_at_every_grid_offset_and_wall_angle():
    """The navigable area ends 0.20 m from the wall surface (to 1 mm; the brief asks +-1 cm) for 20 offsets of
    the room against the 5 cm grid and walls at 0, 15, 30, 37.3 and 45 deg (the cell-counting erosion this
    replaces gave 0.1525-0.200 m)."""
    for angle, (lo, hi) in clearance_table().items():
        assert EROSION_M - 1e-3 <= lo <= hi <= EROSION_M + 1e-3, (angle, lo, hi)


def test_clearance_follows_the_configured_value():
    """``NavGridConfig.clearance_m`` sets the distance exactly: 0.30 m over the same offsets and wall angles."""
    cfg = dataclasses.replace(CFG, clearance_m=0.30)
    for angle, (lo, hi) in clearance_table(cfg).items():
        assert 0.30 - 1e-3 <= lo <= hi <= 0.30 + 1e-3, (angle, lo, hi)


@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0])
def test_try_step_and_line_of_sight_stop_at_the_exact_clearance(angle):
    grid, frames = _rotated_room(angle, CLEARANCE_OFFSETS[7])
    for q, n, u in frames:
        for s in (-0.6, 0.1, 0.7):
            start, end = q + s * u + 0.6 * n, q + s * u + 0.1 * n  # 0.6 m from the wall, straight at it
            out = grid.try_step(np.array([start[0], 0, start[1]]), np.array([end[0], 0, end[1]]))
            d = float((out[[0, 2]] - q) @ n)
            assert EROSION_M <= d <= EROSION_M + 1e-4 + 1e-6, (angle, d)
            assert grid.is_navigable(out)
        # Parallel to the wall, 1 mm inside the boundary it sees along the wall; 1 mm outside is not navigable.
        a, b = q - 0.8 * u + (EROSION_M + 1e-3) * n, q + 0.8 * u + (EROSION_M + 1e-3) * n
        assert grid.line_of_sight(np.array([a[0], 0, a[1]]), np.array([b[0], 0, b[1]]))
        c = q + (EROSION_M - 1e-3) * n
        assert not grid.is_navigable(np.array([c[0], 0, c[1]]))


def test_is_navigable_matches_a_brute_force_reference(door_room):
    """Cell classes and per-tile segment lists (the optimization) give the same answer as the definition: a
    usable floor cell and the distance to every segment >= the clearance."""
    grid = door_room
    rng = np.random.default_rng(21)
    pts = np.concatenate([rng.uniform([-0.3, -0.3], [5.3, 4.3], size=(1200, 2)),
                          rng.uniform([1.8, 1.6], [3.2, 2.5], size=(400, 2))])  # and the doorway's boundary cells
    for x, z in pts:
        r, c = grid.cell_of(np.array([x, 0, z]))
        usable = grid._inside(r, c) and grid.floor[r, c] and not grid.obstacles[r, c]
        d = min(_point_segment_dist(np.array([x, z]), s[:2], s[2:]) for s in grid.segments)
        assert grid.is_navigable(np.array([x, 0.0, z])) == (usable and d >= grid.clearance_m - 1e-9), (x, z, d)
