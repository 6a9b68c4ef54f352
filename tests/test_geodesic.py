"""The corner visibility graph: node placement, the per-cell served lists against exact visibility tests (the
naive reference), and shortest paths whose vertices add up to the geodesic distance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapless.config import Config
from mapless.scenes import geodesic
from mapless.scenes.catalog import load_scene


@pytest.fixture(scope="module")
def house():
    return load_scene("procedural/apartment/1100001", Config()).navgrid


def test_corner_nodes_circumscribe_the_corners_of_a_box():
    """A 1 x 0.5 m box: four 90 deg corners, each a polygon of 6 steps of 15 deg (7 nodes) at r / cos(7.5 deg)
    (+0.1 mm) from its corner, on the outside, with cones that tile the quadrant of normals."""
    x0, z0, x1, z1 = 0.0, 0.0, 1.0, 0.5
    segs = np.array([[x0, z0, x1, z0], [x1, z0, x1, z1], [x1, z1, x0, z1], [x0, z1, x0, z0]])
    r, step = 0.2, math.radians(15.0)
    nodes, mid, half = geodesic.corner_nodes(segs, r, step)
    assert len(nodes) == 28
    corners = np.array([[x0, z0], [x1, z0], [x1, z1], [x0, z1]])
    d = np.hypot(*(nodes[:, None] - corners[None]).transpose(2, 0, 1))
    nearest = d.argmin(axis=1)
    np.testing.assert_allclose(d.min(axis=1), r / math.cos(step / 2) + geodesic.NODE_MARGIN_M)
    assert (np.bincount(nearest) == 7).all()
    for k, corner in enumerate(corners):
        out = nodes[nearest == k] - corner
        outward = np.sign(corner - corners.mean(axis=0))
        assert ((out * outward) >= -1e-12).all()  # in the corner's exterior quadrant
        lo, hi = np.sort(mid[nearest == k] - half[nearest == k]), np.sort(mid[nearest == k] + half[nearest == k])
        np.testing.assert_allclose(lo[1:], hi[:-1], atol=1e-12)  # cones meet edge to edge
        assert hi[-1] - lo[0] == pytest.approx(math.pi / 2)


def test_served_cells_match_exact_visibility(house):
    """The precomputed per-cell candidates (the optimization) give the distance that exact visibility tests
    from the point to every node give, to 1 mm, and they never leave a navigable cell unserved here."""
    grid = house
    graph = grid.corner_graph()
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(4):
        goal = grid.sample_navigable(rng)
        field = grid.distance_field(goal)
        for _ in range(60):
            p = grid.sample_navigable(rng, grid.island_of(goal))
            row, col = grid.cell_of(p)
            xz = p[[0, 2]]
            fast = geodesic.first_vertex(graph, field, xz, row * grid.shape[1] + col)
            exact = geodesic.exact_first_vertex(graph, field, xz, grid.segments, grid.clearance_m)
            assert fast[1] != -2 and math.isfinite(exact[0])
            worst = max(worst, abs(fast[0] - exact[0]))
    assert worst < 1e-3, worst


def _wall_points(grid, rng, island, n, navigable_centre):
    """n points where an agent walking straight at a wall stops (about 1e-4 m inside the clearance), in cells
    whose centre is (or is not) navigable."""
    out = []
    while len(out) < n:
        s = grid.sample_navigable(rng, island)
        a = rng.uniform(0, 2 * math.pi)
        p = grid.try_step(s, s + 10 * np.array([math.cos(a), 0.0, math.sin(a)]))
        r, c = grid.cell_of(p)
        if bool(grid.navigable[r, c]) == navigable_centre and grid.island_of(p) == island:
            out.append(p)
    return out


@pytest.mark.parametrize("navigable_centre", [False, True])
def test_agents_standing_at_a_wall_get_the_exact_geodesic(house, navigable_centre):
    """At a wall the agent's view differs from its cell centre's: a centre within the clearance sees nothing,
    and near a convex corner the point lies between the corner's arc and its circumscribed polygon, where the
    adjacent node is not tangent. Distances there match exact visibility tests from the point: equal where the
    centre is within the clearance, within 2 mm and never shorter elsewhere (the cell's candidates, first leg
    checked)."""
    grid = house
    graph = grid.corner_graph()
    rng = np.random.default_rng(6)
    errors = []
    for _ in range(4):
        goal = grid.sample_navigable(rng)
        field = grid.distance_field(goal)
        for p in _wall_points(grid, rng, grid.island_of(goal), 40, navigable_centre):
            exact = geodesic.exact_first_vertex(graph, field, p[[0, 2]], grid.segments, grid.clearance_m)
            errors.append(grid.distance_at(field, p) - exact[0])
    worst = 1e-9 if not navigable_centre else 2e-3
    assert min(errors) >= -1e-9 and max(errors) < worst, (min(errors), max(errors))


def test_shortest_path_vertices_add_up_to_the_geodesic(house):
    grid = house
    rng = np.random.default_rng(4)
    bends = 0
    for _ in range(30):
        goal = grid.sample_navigable(rng)
        start = grid.sample_navigable(rng, grid.island_of(goal))
        field = grid.distance_field(goal)
        path = grid.shortest_path(field, start)
        np.testing.assert_allclose(path[-1], [goal[0], grid.floor_y, goal[2]])
        pts = np.vstack([start[[0, 2]], path[:, [0, 2]]])
        length = np.hypot(*np.diff(pts, axis=0).T).sum()
        assert length == pytest.approx(grid.geodesic_distance(start, goal), abs=1e-9)
        # Every leg between two vertices is a clear straight line.
        assert all(grid.line_of_sight(path[k], path[k + 1]) for k in range(len(path) - 1))
        bends += len(path) > 1
    assert bends > 5


def test_goal_field_of_an_unreachable_goal_is_infinite(house):
    grid = house
    field = grid.distance_field(np.array([1e3, 0.0, 1e3]))
    assert np.isinf(field.node_dist).all() and not field.goal_visible.any()
    assert grid.distance_at(field, grid.sample_navigable(np.random.default_rng(5))) == math.inf


def _octile_grid_geodesic(nav, a: np.ndarray, b: np.ndarray) -> float:
    """The naive reference: Dijkstra over the navigable cell centres, 8-connected (a diagonal only between two
    navigable sides), from a's cell to b's; it overestimates a straight stretch by at most 1 / cos(22.5 deg)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    nv = nav.navigable
    rows, cols = nv.shape
    index = -np.ones(nv.shape, int)
    index[nv] = np.arange(int(nv.sum()))
    src, dst, weight = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, r1, c0, c1 = max(0, -dr), rows - max(0, dr), max(0, -dc), cols - max(0, dc)
        ok = nv[r0:r1, c0:c1] & nv[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
        if dr and dc:
            ok &= nv[r0 + dr:r1 + dr, c0:c1] & nv[r0:r1, c0 + dc:c1 + dc]
        rr, cc = np.nonzero(ok)
        src.append(index[rr + r0, cc + c0])
        dst.append(index[rr + r0 + dr, cc + c0 + dc])
        weight.append(np.full(len(rr), nav.cell_m * math.hypot(dr, dc)))
    n = int(nv.sum())
    graph = coo_matrix((np.concatenate(weight), (np.concatenate(src), np.concatenate(dst))), shape=(n, n)).tocsr()
    (ra, ca), (rb, cb) = nav.cell_of(a), nav.cell_of(b)
    return float(dijkstra(graph, directed=False, indices=index[ra, ca])[index[rb, cb]])


NECK_M = 0.4015
"""Width of the pocket's neck: wider than the body needs (2 x 0.20 m), narrower than a corner polygon's radius plus
the clearance (0.2018 + 0.20 m), so the agent's exact motion passes and the graph cannot; the 1.5 mm strip the
agent's centre may use holds the column of cell centres at x = 1.725, which joins the two halves' islands."""
NECK_X = 1.5245


@pytest.fixture(scope="module")
def pocket():
    """A 4 x 3 m room split at z = 1.5 by a wall with one 0.4015 m neck (x in [1.5245, 1.926]): the south half is
    a pocket behind a neck the corner graph cannot pass. (navgrid, a point in the pocket, a goal north of it)."""
    from mapless.config import AgentConfig, NavGridConfig
    from mapless.scenes.navgrid import build_navgrid
    from mapless.scenes.shapes import Material, box, quad, with_textures

    mat = Material(layer=-1)
    t = 0.1
    parts = [quad(np.array([(0, 0, 3.0), (4.0, 0, 3.0), (4.0, 0, 0), (0, 0, 0)]), mat)]
    for x0, z0, x1, z1 in ((-t, -t, 0, 3 + t), (4, -t, 4 + t, 3 + t), (0, -t, 4, 0), (0, 3, 4, 3 + t),
                           (0, 1.45, NECK_X, 1.55), (NECK_X + NECK_M, 1.45, 4, 1.55)):
        parts.append(box((x0, 0.0, z0), (x1, 2.5, z1), mat, skip=("-y",)))
    nav = build_navgrid(with_textures(parts, np.zeros((0, 1, 1, 3), np.uint8)), AgentConfig(), NavGridConfig())
    return nav, np.array([0.9, 0.0, 0.7]), np.array([3.1, 0.0, 2.4])


def test_a_pocket_behind_a_neck_the_graph_cannot_pass_still_gets_a_finite_geodesic(pocket):
    """An agent slid through a neck of free space narrower than the corner polygons' approximation: the nodes it
    then saw had no graph path to the goal, its distance read inf and the progress reward NaN (seen in a random
    walk in a train house). The cell fallback (``NavGrid._via_cells``) gives the way out through the cells:
    finite, and between the octile grid geodesic (the naive reference) and that divided by its worst
    overestimate, up to half a cell at either end."""
    nav, point, goal = pocket
    assert nav.is_navigable(point) and nav.island_of(point) == nav.island_of(goal)
    field_ = nav.distance_field(goal)
    graph = nav.corner_graph()
    p = point[[0, 2]]
    sees = geodesic.segments_clear(np.repeat(p[None], len(graph.nodes), axis=0), graph.nodes, nav.segments,
                                   nav.clearance_m - 2e-9)
    assert sees.any() and not np.isfinite(field_.node_dist[sees]).any()  # the pocket: seen nodes lead nowhere
    d = nav.distance_at(field_, point)
    reference = _octile_grid_geodesic(nav, point, goal)
    assert math.isfinite(d) and d >= math.hypot(*(p - goal[[0, 2]]))
    assert reference / (1 / math.cos(math.pi / 8)) - nav.cell_m <= d <= reference + nav.cell_m


def _naive_via_cells(nav, field_, p: np.ndarray, row: int, col: int) -> tuple[float, int]:
    """The naive reference for ``geodesic.pocket_field``: one Dijkstra over the navigable cell centres per query,
    from the point's cell, each popped centre asking ``first_vertex`` (the fallback before the field existed)."""
    import heapq

    graph, ok = nav.corner_graph(), nav.navigable
    rows, cols = ok.shape
    heap = [(float(np.hypot(*(nav.cell_center(row, col)[[0, 2]] - p))), row, col)]
    done = np.zeros(ok.shape, bool)
    best, best_vertex = math.inf, -2
    while heap:
        g, r, c = heapq.heappop(heap)
        if done[r, c]:
            continue
        if g >= best:
            break
        done[r, c] = True
        d, v = geodesic.first_vertex(graph, field_, nav.cell_center(r, c)[[0, 2]], r * cols + c)
        if g + d < best:
            best, best_vertex = g + d, v
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < rows and 0 <= cc < cols and ok[rr, cc] and not done[rr, cc] \
                        and (not (dr and dc) or (ok[r + dr, c] and ok[r, c + dc])):
                    heapq.heappush(heap, (g + math.hypot(dr, dc) * nav.cell_m, rr, cc))
    return best, best_vertex


def test_the_pocket_field_matches_a_dijkstra_per_query_and_first_vertex_per_cell(pocket):
    """The cell fallback is one multi-source Dijkstra per goal (an agent in a pocket asked a ~20k-cell search at
    every step: 0.2-0.5 s a step, seen stalling PPO's env workers for minutes). Its answer at sampled navigable
    points equals the per-query search it replaced, and its vectorised ``first_vertex`` equals the scalar one at
    every navigable centre (to the ulp: np.hypot against math.hypot), ties included."""
    nav, _, goal = pocket
    field_ = nav.distance_field(goal)
    graph, cols = nav.corner_graph(), nav.shape[1]
    flat = np.flatnonzero(nav.navigable.ravel())
    r, c = np.divmod(flat, cols)
    centres = np.stack([nav.origin[0] + (c + 0.5) * nav.cell_m, nav.origin[1] + (r + 0.5) * nav.cell_m], axis=1)
    d, v = geodesic.cell_first_vertices(graph, field_, flat, centres)
    scalar = [geodesic.first_vertex(graph, field_, centres[i], int(flat[i])) for i in range(len(flat))]
    assert np.array_equal(v, [s[1] for s in scalar])
    np.testing.assert_allclose(d, [s[0] for s in scalar], rtol=1e-14, atol=0)  # np.hypot vs math.hypot: ulps
    assert not np.isfinite(d).all()  # the pocket's centres are there to test

    rng = np.random.default_rng(0)
    goal_island = nav.islands.ravel()[flat] == nav.island_of(field_.goal)
    pocket, flat = flat[~np.isfinite(d) & goal_island], flat[goal_island]
    picks = np.concatenate([rng.choice(pocket, 12, replace=False), rng.choice(flat, 12, replace=False)])
    for cell in picks:
        row, col = divmod(int(cell), cols)
        p = nav.cell_center(row, col)[[0, 2]] + rng.uniform(-0.5, 0.5, 2) * nav.cell_m
        got = nav._via_cells(field_, p, row, col)
        want = _naive_via_cells(nav, field_, p, row, col)
        assert got[1] == want[1] and got[0] == pytest.approx(want[0], abs=1e-9)
        assert math.isfinite(got[0])  # on the goal's island


def test_scene_cache_reads_back_the_built_graph_and_rebuilds_what_it_cannot_trust(tmp_path, monkeypatch):
    from dataclasses import fields, replace

    from mapless.config import TINY

    sid = "procedural/apartment/1100001"
    built = load_scene(sid, TINY, scene_cache=tmp_path).navgrid.corner_graph()
    files = list(tmp_path.glob("graph-*.npz"))
    assert len(files) == 1
    reference = load_scene(sid, TINY, scene_cache=False).navgrid.corner_graph()
    for graph in (built, geodesic.load_corner_graph(files[0])):
        for f in fields(geodesic.CornerGraph):
            got, want = getattr(graph, f.name), getattr(reference, f.name)
            assert got.dtype == want.dtype and np.array_equal(got, want), f.name

    real_build = geodesic.build_corner_graph

    def must_not_build(*args, **kwargs):
        raise AssertionError("built although the cache holds the graph")

    plain = load_scene(sid, TINY, scene_cache=False).navgrid
    goal, start = plain.sample_navigable(np.random.default_rng(0)), plain.sample_navigable(np.random.default_rng(1))
    want = plain.geodesic_distance(start, goal)
    assert math.isfinite(want)
    monkeypatch.setattr(geodesic, "build_corner_graph", must_not_build)
    assert load_scene(sid, TINY, scene_cache=tmp_path).navgrid.geodesic_distance(start, goal) == want

    monkeypatch.setattr(geodesic, "build_corner_graph", real_build)
    files[0].write_bytes(files[0].read_bytes()[:1000])  # a torn file (the writes are atomic; a disk may still fail)
    assert geodesic.load_corner_graph(files[0]) is None
    rebuilt = load_scene(sid, TINY, scene_cache=tmp_path).navgrid.corner_graph()
    assert np.array_equal(rebuilt.served_idx, reference.served_idx)
    assert geodesic.load_corner_graph(files[0]) is not None  # rewritten whole

    other = replace(TINY, navgrid=replace(TINY.navgrid, clearance_m=0.25))  # other geometry: its own entry
    load_scene(sid, other, scene_cache=tmp_path).navgrid.corner_graph()
    assert len(list(tmp_path.glob("graph-*.npz"))) == 2


def test_scene_cache_reads_back_the_navigation_grid_of_the_same_mesh_only(tmp_path, monkeypatch):
    """The navigation grid is read back (not rebuilt) for the same mesh and settings, equal to a fresh build in
    every field; a start height a few mm off the floor picks the same entry; another mesh, floor level or setting
    gets its own; a torn entry is rebuilt; an unwritable cache folder only warns."""
    from dataclasses import replace

    from mapless.config import TINY
    from mapless.scenes import navgrid as navgrid_mod
    from mapless.scenes.procedural import generate_house

    mesh = generate_house(1100001, TINY.houses).mesh
    fresh = navgrid_mod.build_navgrid(mesh, TINY.agent, TINY.navgrid, scene_cache=False)
    navgrid_mod.build_navgrid(mesh, TINY.agent, TINY.navgrid, scene_cache=tmp_path)
    (entry,) = tmp_path.glob("navgrid-*.npz")
    real = navgrid_mod._build_navgrid
    monkeypatch.setattr(navgrid_mod, "_build_navgrid", lambda *a, **k: pytest.fail("rebuilt a cached grid"))
    for floor_y in (None, 0.004):
        cached = navgrid_mod.build_navgrid(mesh, TINY.agent, TINY.navgrid, floor_y=floor_y, scene_cache=tmp_path)
        for name in ("floor", "obstacles", "segments", "navigable", "islands", "_cell_class"):
            assert np.array_equal(getattr(cached, name), getattr(fresh, name)), name
        assert (cached.origin, cached.floor_y, cached.outline_vertices) == (fresh.origin, fresh.floor_y,
                                                                             fresh.outline_vertices)
    monkeypatch.setattr(navgrid_mod, "_build_navgrid", real)
    moved = replace(mesh, vertices=mesh.vertices + np.float32([0.01, 0.0, 0.0]))
    navgrid_mod.build_navgrid(moved, TINY.agent, TINY.navgrid, scene_cache=tmp_path)
    navgrid_mod.build_navgrid(mesh, TINY.agent, replace(TINY.navgrid, clearance_m=0.25), scene_cache=tmp_path)
    assert len(list(tmp_path.glob("navgrid-*.npz"))) == 3
    entry.write_bytes(entry.read_bytes()[:500])
    again = navgrid_mod.build_navgrid(mesh, TINY.agent, TINY.navgrid, scene_cache=tmp_path)
    assert np.array_equal(again.segments, fresh.segments) and len(entry.read_bytes()) > 500
    blocked = tmp_path / "a_file"
    blocked.write_text("not a folder")
    navgrid_mod.build_navgrid(mesh, TINY.agent, TINY.navgrid, scene_cache=blocked / "cache")  # warns, builds


def test_ring_corner_nodes_match_the_segment_rule_on_a_box_and_skip_reflex_corners():
    """On a box's counter-clockwise ring the ring rule gives the segment rule's nodes and cones; on an L-shaped
    ring its reflex corner gets none; a U of 0.1 mm thick walls gets arcs at its six outer corners only, where the
    segment rule also puts arcs at the two inner corners, pointing through the 0.1 mm wall."""
    r, step = 0.2, math.radians(15.0)
    rho = r / math.cos(step / 2) + geodesic.NODE_MARGIN_M

    def ring_segs(points):
        p = np.asarray(points, float)
        return np.concatenate([p, np.roll(p, -1, axis=0)], axis=1)

    def owners(nodes, corners):
        d = np.hypot(*(nodes[:, None] - np.asarray(corners, float)[None]).transpose(2, 0, 1))
        return np.nonzero(np.abs(d - rho) < 1e-9)

    box = ring_segs([(0, 0), (1, 0), (1, 0.5), (0, 0.5)])
    a = geodesic.ring_corner_nodes(box, np.zeros(4, np.int64), r, step)
    b = geodesic.corner_nodes(box, r, step)
    match = np.hypot(*(a[0][:, None] - b[0][None]).transpose(2, 0, 1)).argmin(axis=1)
    assert len(a[0]) == len(b[0]) == 28 and len(set(match)) == 28
    np.testing.assert_allclose(a[0], b[0][match], atol=1e-12)
    np.testing.assert_allclose(np.cos(a[1]), np.cos(b[1][match]), atol=1e-12)
    np.testing.assert_allclose(a[2], b[2][match], atol=1e-12)

    ell = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]  # reflex at (1, 1)
    nodes, _, _ = geodesic.ring_corner_nodes(ring_segs(ell), np.zeros(6, np.int64), r, step)
    assert len(nodes) == 5 * 7 and 3 not in set(owners(nodes, ell)[1])

    t = 1e-4
    u = [(0, 0), (t, 0), (t, 1 - t), (1 - t, 1 - t), (1 - t, 0), (1, 0), (1, 1), (0, 1)]
    nodes, _, _ = geodesic.ring_corner_nodes(ring_segs(u), np.zeros(8, np.int64), r, step)
    assert len(nodes) == 6 * 7 and not {2, 3} & set(owners(nodes, u)[1])
    naive, _, _ = geodesic.corner_nodes(ring_segs(u), r, step)
    assert {2, 3} <= set(owners(naive, u)[1])
