"""Near-exact geodesic distance in the navigable area: a visibility graph over its corners.

The navigable area (``navgrid``) is the floor minus the capsules of radius ``r`` (the clearance) around the
obstacle segments. Its boundary is made of straight pieces and circular arcs of radius r around convex obstacle
corners, so a shortest path is straight between arcs and wraps around them. Each arc is replaced by a
circumscribed polygon with steps of at most ``step`` radians (its vertices, the graph *nodes*, sit at
r / cos(step / 2) + 0.1 mm from the corner, so every chord keeps the clearance): a path around a corner is then
longer than the exact arc by at most tan(step/2)/(step/2) - 1 of the arc's length.

* Edges join nodes that see each other along a line that is *tangent* to both corner polygons (the reduced
  visibility graph: a shortest path never leaves a node in any other direction). Visibility is exact: the
  segment misses every capsule.
* Per goal (``goal_field``): the goal sees some nodes (exact) and a set of cells; Dijkstra over the graph gives
  each node's distance to the goal.
* Per query point p: the distance is |p - goal| when p's cell sees the goal, else the smallest
  ``dist(v) + |p - v|`` over the nodes v its cell is *served* by: nodes whose view of the cell centre is clear
  and tangent to their corner (precomputed per scene by casting rays from every node, 0.5 deg apart, within its
  tangent directions; a cell centre counts as seen when both neighbouring rays reach past it, and is tested
  exactly when only one does). Visibility is decided at cell centres, so near the edge of a shadow a point may
  use a path that is off by a second-order amount (under 1 mm in the tests).
* Where a point's view may differ from its cell centre's (``navgrid.NavGrid._first_vertex``): in a cell whose
  centre lies within the clearance of a wall (an agent standing at it; no node sees that centre), in a cell
  with no candidates, or in a boundary cell whose first leg proves blocked from the point, exact visibility
  tests from p decide (``best_first_vertex``: the goal, then nodes in increasing ``dist(v) + |p - v|``, stopping
  at the first visible one). A point near a convex corner can lie between the corner's arc and its
  circumscribed polygon, where the way on via the adjacent node is not tangent; the exact tests take it.
  ``exact_first_vertex`` (every node tested) is the naive reference in tests.

Angles are in the x-z plane, ``atan2(z, x)``; a node's *cone* is the range of normal directions of the lines that
support its corner polygon there, given as a centre and half-width (radians).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from mapless.scenes.planar import pair_hits, wrap_half_turn
from mapless.scenes.scene_cache import load_arrays, save_arrays

NODE_MARGIN_M = 1e-4
"""Nodes sit this much beyond the circumscribed polygon's radius, so that chords keep the clearance robustly."""
RAY_STEP_RAD = math.radians(0.5)
"""Angular spacing of the rays a node casts to find the cells it serves."""
GOAL_RAY_STEP_RAD = math.radians(0.25)
"""Angular spacing of the rays a goal casts to find the cells that see it."""
WIDEN_RAD = math.radians(5.0)
"""Cells near a node are served when their cell (not only its centre) may lie in the tangent directions: the cone
is widened by the cell's angular half-size, up to this much."""
CONE_TOL_RAD = 1e-6
"""Tolerance of the tangency test for edges (a chord between neighbouring nodes lies on both cones' edges)."""


@dataclass
class CornerGraph:
    """The corner nodes of one navigable area, their tangent visibility edges and the cells each node serves."""

    nodes: np.ndarray
    """(n, 2) float64 x-z node positions, metres."""
    cone_mid: np.ndarray
    """(n,) float64 centre of each node's cone of supporting-line normals, radians."""
    cone_half: np.ndarray
    """(n,) float64 half-width of that cone, radians."""
    edges: np.ndarray
    """(E, 2) int64 node index pairs (i < j) that see each other along a tangent line."""
    lengths: np.ndarray
    """(E,) float64 edge lengths, metres."""
    served_ptr: np.ndarray
    """(cells + 1,) int64 CSR offsets over flattened (row, col) cells into ``served_idx``."""
    served_idx: np.ndarray
    """(P,) int32 the nodes serving each cell."""


@dataclass
class GoalField:
    """Geodesic distances to one goal: per node, plus which cells see the goal directly."""

    goal: np.ndarray
    """(3,) float64 world goal position."""
    node_dist: np.ndarray
    """(n,) float64 geodesic distance from each node to the goal, metres (inf: unreachable)."""
    node_next: np.ndarray
    """(n,) int64 the next node on each node's shortest path to the goal; -1 when it is the goal itself."""
    goal_visible: np.ndarray
    """(cells,) bool: the cell's centre sees the goal along a clear straight line."""
    pocket: tuple[np.ndarray, np.ndarray] | None = None
    """``pocket_field``'s (distance, first vertex) per flat cell, built on the first query that needs it."""


@dataclass(frozen=True)
class Lattice:
    """The cells that geodesic queries may start in: ``usable[row, col]``, row along +z, col along +x, cell (r, c)
    spanning [x0 + c h, x0 + (c + 1) h) x [z0 + r h, z0 + (r + 1) h) with ``origin = (x0, z0)``."""

    origin: tuple[float, float]
    cell_m: float
    usable: np.ndarray
    """(rows, cols) bool: cells that may hold navigable points."""


# ------------------------------------------------------------------------------------------------- nodes
def corner_nodes(segs: np.ndarray, radius: float, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Polygon vertices standing in for the circular corners of the free space around ``segs`` (K, 4).

    A segment end q bounds the free space with an arc where q is the nearest obstacle point: the directions u
    with u . e <= 0 for every segment leaving q along e (a half-circle at a free end, 90 deg at a box corner,
    nothing where segments continue straight). Returns (positions (n, 2), cone_mid (n,), cone_half (n,)); nodes
    are not yet checked against other obstacles.
    """
    ends = np.concatenate([segs[:, 0:2], segs[:, 2:4]])
    away = np.concatenate([segs[:, 2:4] - segs[:, 0:2], segs[:, 0:2] - segs[:, 2:4]])
    if len(ends) == 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    _, vertex = np.unique(np.round(ends * 1e6).astype(np.int64), axis=0, return_inverse=True)
    vertex = vertex.ravel()
    n_vert = int(vertex.max()) + 1
    count = np.bincount(vertex, minlength=n_vert)
    pos = np.stack([np.bincount(vertex, ends[:, k], n_vert) for k in (0, 1)], axis=1) / count[:, None]
    moving = np.hypot(away[:, 0], away[:, 1]) > 0
    alpha = np.arctan2(-away[:, 1], -away[:, 0])  # the arc's directions lie within 90 deg of -e
    ref = np.full(n_vert, np.nan)
    ref[vertex[moving]] = alpha[moving]  # any one of each vertex's directions, as the origin of its angles
    rel = np.where(moving, (alpha - ref[vertex] + np.pi) % (2 * np.pi) - np.pi, np.nan)
    lo = np.full(n_vert, -np.inf)
    hi = np.full(n_vert, np.inf)
    np.maximum.at(lo, vertex[moving], rel[moving] - np.pi / 2)
    np.minimum.at(hi, vertex[moving], rel[moving] + np.pi / 2)
    full = np.isnan(ref)  # an isolated point: the whole circle
    lo = np.where(full, 0.0, lo + np.nan_to_num(ref))
    hi = np.where(full, 2 * np.pi, hi + np.nan_to_num(ref))
    return _arc_nodes(pos, lo, hi, full, radius, step)


def ring_corner_nodes(segs: np.ndarray, ring: np.ndarray, radius: float, step: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``corner_nodes`` for the edges of oriented polygon rings (obstacle on the left of each edge, as
    ``outline.outline_segments`` gives them; ``ring`` (K,) the ring of each edge, a ring's edges consecutive):
    arcs only at the convex corners of the obstacles, from the outward normal of the edge into the corner to that
    of the edge out of it. Unlike the segment rule, a thin polygon (a scan's single-sided wall, 0.1 mm deep) gets
    no arcs at its inner side's corners, which the capsules alone cannot tell from outer ones."""
    if len(segs) == 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    k = np.arange(len(segs))
    first = np.r_[0, np.flatnonzero(np.diff(ring)) + 1]
    start_of = np.repeat(first, np.diff(np.r_[first, len(segs)]))
    nxt = np.where((k + 1 < len(segs)) & (np.r_[ring[1:], -1] == ring), k + 1, start_of)
    d_in = segs[:, 2:4] - segs[:, 0:2]
    d_out = d_in[nxt]
    turn = np.arctan2(d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0], (d_in * d_out).sum(axis=1))
    convex = turn > 1e-9
    lo = np.arctan2(d_in[convex, 1], d_in[convex, 0]) - np.pi / 2  # the right-hand (outward) normal
    return _arc_nodes(segs[convex, 2:4], lo, lo + turn[convex], np.zeros(int(convex.sum()), bool), radius, step)


def _arc_nodes(pos: np.ndarray, lo: np.ndarray, hi: np.ndarray, full: np.ndarray, radius: float, step: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The circumscribed polygon of the arcs [lo, hi] (radians; ``full``: the whole circle) around the corners
    ``pos``: (positions (n, 2), cone_mid (n,), cone_half (n,))."""
    keep = hi - lo > 1e-9
    pos, lo, hi, full = pos[keep], lo[keep], hi[keep], full[keep]
    m = np.maximum(1, np.ceil((hi - lo) / step - 1e-9)).astype(np.int64)
    n_nodes = np.where(full, m, m + 1)
    arc = np.repeat(np.arange(len(lo)), n_nodes)
    j = np.arange(len(arc)) - np.repeat(np.cumsum(n_nodes) - n_nodes, n_nodes)
    delta = (hi - lo)[arc] / m[arc]
    phi = lo[arc] + j * delta
    # One radius for every node (that of the coarsest step): the chord from the last node of one corner to the
    # first of the next runs parallel to the straight side between them, so it supports both corner polygons
    # whatever their angles (with a radius per corner, it would tilt and fail the tangency test of both).
    rho = radius / math.cos(step / 2) + NODE_MARGIN_M
    nodes = pos[arc] + rho * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    before = np.where(full[arc] | (j > 0), delta / 2, 0.0)  # normals of the polygon edges meeting at the node
    after = np.where(full[arc] | (j < m[arc]), delta / 2, 0.0)
    return nodes, phi + (after - before) / 2, (after + before) / 2


def tangent(cone_mid: np.ndarray, cone_half: np.ndarray, theta: np.ndarray, tol: float = CONE_TOL_RAD) -> np.ndarray:
    """Whether the line through a node with direction ``theta`` supports its corner polygon (broadcast)."""
    return np.abs(wrap_half_turn(theta - np.pi / 2 - cone_mid)) <= cone_half + tol


def segments_clear(a: np.ndarray, b: np.ndarray, segs: np.ndarray, radius: float, chunk: int = 1 << 20) -> np.ndarray:
    """(P,) bool: the straight segment a[p] -> b[p] (both (P, 2)) stays farther than ``radius`` from every one of
    ``segs`` (K, 4). Pairs whose bounding boxes (the obstacle's grown by ``radius``) are apart are skipped."""
    out = np.ones(len(a), bool)
    if len(segs) == 0 or len(a) == 0:
        return out
    smin = np.minimum(segs[:, 0:2], segs[:, 2:4]) - radius
    smax = np.maximum(segs[:, 0:2], segs[:, 2:4]) + radius
    step = max(1, chunk // len(segs))
    for i in range(0, len(a), step):
        pa, pb = a[i : i + step], b[i : i + step]
        pmin, pmax = np.minimum(pa, pb), np.maximum(pa, pb)
        near = (pmin[:, None, 0] <= smax[None, :, 0]) & (pmax[:, None, 0] >= smin[None, :, 0])
        near &= (pmin[:, None, 1] <= smax[None, :, 1]) & (pmax[:, None, 1] >= smin[None, :, 1])
        p, k = np.nonzero(near)
        d = pb[p] - pa[p]
        t = pair_hits(pa[p, 0], pa[p, 1], d[:, 0], d[:, 1], segs[k, 0], segs[k, 1], segs[k, 2], segs[k, 3], radius)
        blocked = np.zeros(len(pa), bool)
        blocked[p[t <= 1.0]] = True
        out[i : i + step] = ~blocked
    return out


# ------------------------------------------------------------------------------------------------- graph
def graph_edges(nodes: np.ndarray, mid: np.ndarray, half: np.ndarray, segs: np.ndarray, radius: float,
                chunk: int = 1 << 22) -> tuple[np.ndarray, np.ndarray]:
    """Tangent, clear node pairs: ((E, 2) int64 with i < j, (E,) lengths)."""
    n = len(nodes)
    pairs = []
    rows = max(1, chunk // max(n, 1))
    for i0 in range(0, n, rows):
        i = np.arange(i0, min(n, i0 + rows))[:, None]
        j = np.arange(n)[None, :]
        d = nodes[None, :, :] - nodes[i[:, 0], None, :]
        theta = np.arctan2(d[..., 1], d[..., 0])
        ok = (j > i) & tangent(mid[i], half[i], theta) & tangent(mid[j], half[j], theta)
        ii, jj = np.nonzero(ok)
        pairs.append(np.stack([ii + i0, jj], axis=1))
    edges = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
    clear = segments_clear(nodes[edges[:, 0]], nodes[edges[:, 1]], segs, radius)
    edges = edges[clear]
    return edges, np.hypot(*(nodes[edges[:, 1]] - nodes[edges[:, 0]]).T)


def wedge_cells(apexes: np.ndarray, starts: np.ndarray, span: np.ndarray, n_rays: int, segs: np.ndarray,
                radius: float, lattice: Lattice, cones: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The usable cells whose centre each of W wedges' apex sees: (flat cell indices, wedge indices).

    Wedge w spans the directions [starts[w], starts[w] + span[w]] from ``apexes[w]`` (all (W,), radians,
    apexes (W, 2)); ``n_rays`` rays are cast at even angles in each; a cell centre counts when both rays around
    it reach past it, or, when only one does (a shadow's edge passes between them), by an exact test. With
    ``cones`` ((W, 2): mid, half), only cells whose line from the apex supports
    that node's corner count (the cone widened by the cell's angular half-size, at most WIDEN_RAD).
    """
    w_n = len(apexes)
    angles = starts[:, None] + span[:, None] * np.linspace(0.0, 1.0, n_rays)[None, :]
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=-1).reshape(-1, 2)
    views = [np.nonzero(row)[0] for row in in_view(apexes, starts, span, segs, radius)]
    hits = _first_hits(np.repeat(apexes, n_rays, axis=0), dirs, np.repeat(np.arange(w_n), n_rays), views, segs,
                       radius).reshape(w_n, n_rays)
    usable, h, (x0, z0) = lattice.usable, lattice.cell_m, lattice.origin
    rows, cols = usable.shape
    reach = np.minimum(hits, h * math.hypot(rows, cols))
    fan_x = np.concatenate([apexes[:, :1], apexes[:, :1] + reach * np.cos(angles)], axis=1)
    fan_z = np.concatenate([apexes[:, 1:], apexes[:, 1:] + reach * np.sin(angles)], axis=1)
    c0 = np.clip(np.floor((fan_x.min(axis=1) - x0) / h), 0, cols - 1).astype(np.int64)
    c1 = np.clip(np.floor((fan_x.max(axis=1) - x0) / h), 0, cols - 1).astype(np.int64)
    r0 = np.clip(np.floor((fan_z.min(axis=1) - z0) / h), 0, rows - 1).astype(np.int64)
    r1 = np.clip(np.floor((fan_z.max(axis=1) - z0) / h), 0, rows - 1).astype(np.int64)
    width, count = c1 - c0 + 1, (c1 - c0 + 1) * (r1 - r0 + 1)
    wedge = np.repeat(np.arange(w_n), count)
    k = np.arange(len(wedge)) - np.repeat(np.cumsum(count) - count, count)
    rr, cc = r0[wedge] + k // width[wedge], c0[wedge] + k % width[wedge]
    ok = usable[rr, cc]
    wedge, rr, cc = wedge[ok], rr[ok], cc[ok]
    dx, dz = x0 + (cc + 0.5) * h - apexes[wedge, 0], z0 + (rr + 0.5) * h - apexes[wedge, 1]
    dist = np.hypot(dx, dz)
    theta = np.arctan2(dz, dx)
    rel = (theta - starts[wedge]) % (2 * np.pi)
    rel = np.where(span[wedge] >= 2 * np.pi - 1e-12, np.minimum(rel, span[wedge]), rel)
    j = np.clip(np.floor(rel / span[wedge] * (n_rays - 1)).astype(np.int64), 0, n_rays - 2)
    inside = rel <= span[wedge]
    if cones is not None:
        widen = np.minimum(WIDEN_RAD, np.arcsin(np.minimum(1.0, 0.75 * h / np.maximum(dist, 1e-9))))
        inside &= tangent(cones[wedge, 0], cones[wedge, 1] + widen, theta, tol=1e-3)
    near, far = np.minimum(hits[wedge, j], hits[wedge, j + 1]), np.maximum(hits[wedge, j], hits[wedge, j + 1])
    seen = inside & (dist < near)
    check = np.nonzero(inside & (dist >= near) & (dist < far))[0]  # a shadow's edge passes between the rays
    centres = np.stack([x0 + (cc[check] + 0.5) * h, z0 + (rr[check] + 0.5) * h], axis=1)
    origins = apexes[wedge[check]]
    seen[check] = _first_hits(origins, centres - origins, wedge[check], views, segs, radius) > 1.0
    return rr[seen] * cols + cc[seen], wedge[seen]


def _first_hits(origins: np.ndarray, deltas: np.ndarray, group: np.ndarray, views: list[np.ndarray],
                segs: np.ndarray, radius: float) -> np.ndarray:
    """(M,) first capsule hit parameter t of each ray ``origins + t deltas`` (both (M, 2)), testing ray m only
    against the segments ``views[group[m]]``; all (ray, segment) pairs in one vectorized pass."""
    per_ray = np.array([len(views[g]) for g in group], np.int64) if len(group) else np.zeros(0, np.int64)
    hits = np.full(len(origins), np.inf)
    if per_ray.sum() == 0:
        return hits
    seg = np.concatenate([views[g] for g in group])
    ray = np.repeat(np.arange(len(origins)), per_ray)
    o, d = origins[ray], deltas[ray]
    t = pair_hits(o[:, 0], o[:, 1], d[:, 0], d[:, 1], segs[seg, 0], segs[seg, 1], segs[seg, 2], segs[seg, 3], radius)
    has = per_ray > 0
    hits[has] = np.minimum.reduceat(t, (np.cumsum(per_ray) - per_ray)[has])
    return hits


def in_view(apexes: np.ndarray, starts: np.ndarray, span: np.ndarray, segs: np.ndarray, radius: float) -> np.ndarray:
    """(W, K) bool: the capsules of ``segs`` that some direction of wedge w ([starts[w], starts[w] + span[w]]
    from ``apexes[w]``) meets. A superset: a capsule's directions are bounded by the bisector of its ends'
    directions, widened by half the angle between them and by its angular radius at its nearest point."""
    ax, az = segs[None, :, 0] - apexes[:, :1], segs[None, :, 1] - apexes[:, 1:]
    bx, bz = segs[None, :, 2] - apexes[:, :1], segs[None, :, 3] - apexes[:, 1:]
    la, lb = np.maximum(np.hypot(ax, az), 1e-12), np.maximum(np.hypot(bx, bz), 1e-12)
    ex, ez = bx - ax, bz - az
    line = np.abs(ax * ez - az * ex) / np.maximum(np.hypot(ex, ez), 1e-12)
    along = -(ax * ex + az * ez)  # the foot of the perpendicular lies inside the segment when 0 < along < |e|^2
    inner = (along > 0) & (along < ex * ex + ez * ez)
    near = np.where(inner, line, np.minimum(la, lb))
    cx, cz = ax / la + bx / lb, az / la + bz / lb
    spread = np.arccos(np.clip((ax * bx + az * bz) / (la * lb), -1.0, 1.0)) / 2
    widen = np.arcsin(np.clip(radius / np.maximum(near, 1e-12), 0.0, 1.0))
    centre = (starts + span / 2)[:, None]
    gap = np.abs((np.arctan2(cz, cx) - centre + np.pi) % (2 * np.pi) - np.pi)
    wide = (span >= np.pi)[:, None]
    return (wide | (gap <= spread + widen + span[:, None] / 2 + 1e-9) | (near <= radius * 1.001)
            | (np.hypot(cx, cz) < 1e-9))


def served_cells(nodes: np.ndarray, mid: np.ndarray, half: np.ndarray, segs: np.ndarray, radius: float,
                 lattice: Lattice, batch: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """CSR (ptr (cells + 1,), idx (P,) int32) of the nodes serving each cell: for each node, the cells it sees
    along its tangent directions (two opposite wedges of rays around the tangent line), ``batch`` nodes at a
    time (neighbours on one corner see nearly the same obstacles)."""
    width = 2 * (half + WIDEN_RAD)
    n_rays = math.ceil(float(width.max(initial=0.0)) / RAY_STEP_RAD) + 1
    cell_ids, node_ids = [], []
    for v0 in range(0, len(nodes), batch):
        v = np.repeat(np.arange(v0, min(v0 + batch, len(nodes))), 2)
        side = np.tile([0.5, -0.5], len(v) // 2) * np.pi
        cones = np.stack([mid[v], half[v]], axis=1)
        cells, wedge = wedge_cells(nodes[v], mid[v] + side - width[v] / 2, width[v], n_rays, segs, radius, lattice,
                                   cones=cones)
        cell_ids.append(cells)
        node_ids.append(v[wedge].astype(np.int32))
    n_cells = lattice.usable.size
    cells = np.concatenate(cell_ids) if cell_ids else np.zeros(0, np.int64)
    owners = np.concatenate(node_ids) if node_ids else np.zeros(0, np.int32)
    order = np.argsort(cells, kind="stable")
    ptr = np.zeros(n_cells + 1, np.int64)
    np.cumsum(np.bincount(cells, minlength=n_cells), out=ptr[1:])
    return ptr, owners[order]


def build_corner_graph(segs: np.ndarray, radius: float, step: float, lattice: Lattice,
                       is_clear, ring: np.ndarray | None = None) -> CornerGraph:
    """The corner graph of the free space around ``segs`` at clearance ``radius``; ``is_clear`` maps (n, 2)
    points to a bool array (navigable), which drops nodes that other obstacles crowd. ``ring`` (K,): for the
    segments that are edges of oriented polygon rings, their ring (``ring_corner_nodes``), -1 for free segments
    (``corner_nodes``); None: all free."""
    if ring is None:
        nodes, mid, half = corner_nodes(segs, radius, step)
    else:
        on_ring = ring >= 0
        parts = [ring_corner_nodes(segs[on_ring], ring[on_ring], radius, step),
                 corner_nodes(segs[~on_ring], radius, step)]
        nodes, mid, half = (np.concatenate(a) for a in zip(*parts))
    keep = is_clear(nodes) if len(nodes) else np.zeros(0, bool)
    nodes, mid, half = nodes[keep], mid[keep], half[keep]
    shrunk = radius - 2e-9  # the navigable test allows 1e-9 m; rays must not start inside a capsule
    edges, lengths = graph_edges(nodes, mid, half, segs, shrunk)
    ptr, idx = served_cells(nodes, mid, half, segs, shrunk, lattice)
    return CornerGraph(nodes=nodes, cone_mid=mid, cone_half=half, edges=edges, lengths=lengths,
                       served_ptr=ptr, served_idx=idx)


# ------------------------------------------------------------------------------------------------ disk cache
def save_corner_graph(graph: CornerGraph, path: str | Path) -> None:
    """Write ``graph`` to ``path`` (``scene_cache.save_arrays``: an uncompressed ``.npz``, atomically)."""
    save_arrays(Path(path), {f.name: getattr(graph, f.name) for f in fields(CornerGraph)})


def load_corner_graph(path: str | Path) -> CornerGraph | None:
    """The graph ``save_corner_graph`` wrote to ``path``; None when the file is missing or unreadable (a cache
    entry is rebuilt, never trusted half-written)."""
    arrays = load_arrays(Path(path), tuple(f.name for f in fields(CornerGraph)))
    return None if arrays is None else CornerGraph(**arrays)


# ------------------------------------------------------------------------------------------------ per goal
def goal_field(graph: CornerGraph, goal: np.ndarray, segs: np.ndarray, radius: float, lattice: Lattice) -> GoalField:
    """Distances from every node to ``goal`` (world (3,)) and the cells that see it."""
    g = np.array([float(goal[0]), float(goal[2])])
    shrunk = radius - 2e-9
    n = len(graph.nodes)
    sectors = 16  # the circle in sectors, each ray tested only against the capsules in its sector's view
    n_rays = round(2 * np.pi / sectors / GOAL_RAY_STEP_RAD) + 1
    starts = np.arange(sectors) * (2 * np.pi / sectors)
    visible = np.zeros(lattice.usable.size, bool)
    visible[wedge_cells(np.repeat(g[None], sectors, axis=0), starts, np.full(sectors, 2 * np.pi / sectors), n_rays,
                        segs, shrunk, lattice)[0]] = True
    d = graph.nodes - g
    theta = np.arctan2(d[:, 1], d[:, 0])
    cand = np.nonzero(tangent(graph.cone_mid, graph.cone_half, theta))[0]
    cand = cand[segments_clear(np.repeat(g[None], len(cand), axis=0), graph.nodes[cand], segs, shrunk)]
    rows = np.concatenate([graph.edges[:, 0], np.full(len(cand), n)])
    cols = np.concatenate([graph.edges[:, 1], cand])
    w = np.concatenate([graph.lengths, np.hypot(d[cand, 0], d[cand, 1])]) + 1e-12  # csgraph drops zeros
    adj = csr_matrix((w, (rows, cols)), shape=(n + 1, n + 1))
    dist, pred = dijkstra(adj, directed=False, indices=n, return_predecessors=True)
    nxt = np.where(pred[:n] == n, -1, pred[:n]).astype(np.int64)
    return GoalField(goal=np.asarray(goal, np.float64).copy(), node_dist=dist[:n], node_next=nxt,
                     goal_visible=visible)


def cell_first_vertices(graph: CornerGraph, field: GoalField, cells: np.ndarray, centres: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``first_vertex`` at many points at once: (distances (k,), first vertices (k,)) from the x-z ``centres``
    (k, 2) in the flat ``cells`` (k,), with the same ties (the first of a cell's candidates)."""
    k = len(cells)
    dist, vertex = np.full(k, np.inf), np.full(k, -2, np.int64)
    seen = field.goal_visible[cells]
    dist[seen] = np.hypot(centres[seen, 0] - field.goal[0], centres[seen, 1] - field.goal[2])
    vertex[seen] = -1
    rest = np.nonzero(~seen)[0]
    lo, hi = graph.served_ptr[cells[rest]], graph.served_ptr[cells[rest] + 1]
    counts = hi - lo
    owner = np.repeat(np.arange(len(rest)), counts)
    cand = graph.served_idx[np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())]
    vals = field.node_dist[cand] + np.hypot(graph.nodes[cand, 0] - centres[rest[owner], 0],
                                            graph.nodes[cand, 1] - centres[rest[owner], 1])
    order = np.lexsort((vals, owner))  # stable: equal values keep the candidates' order, as argmin does
    first = order[np.r_[0, np.flatnonzero(np.diff(owner[order])) + 1]] if len(order) else order
    best = first[np.isfinite(vals[first])]
    dist[rest[owner[best]]] = vals[best]
    vertex[rest[owner[best]]] = cand[best]
    return dist, vertex


def pocket_field(graph: CornerGraph, field: GoalField, navigable: np.ndarray, origin: tuple[float, float],
                 cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per flat cell: the shortest way to the goal that starts along the navigable cell centres (8-connected, a
    diagonal only between two navigable sides) and goes on from a centre by its ``first_vertex``, i.e. the
    minimum over the centres t reachable through the cells of (cell path length to t + first_vertex(t)), with
    that t's first vertex; (inf, -2) off the navigable cells or where no centre reaches the goal. One Dijkstra
    from a source joined to every centre by its graph distance (exact multi-source, no cap), for the points the
    graph cannot place (``navgrid.NavGrid._via_cells``)."""
    rows, cols = navigable.shape
    flat = np.flatnonzero(navigable.ravel())
    n = len(flat)
    index = np.full(navigable.shape, -1, np.int64)
    index.ravel()[flat] = np.arange(n)
    r, c = np.divmod(flat, cols)
    centres = np.stack([origin[0] + (c + 0.5) * cell_m, origin[1] + (r + 0.5) * cell_m], axis=1)
    d0, v0 = cell_first_vertices(graph, field, flat, centres)
    src, dst, weight = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, r1 = 0, rows - dr
        c0, c1 = max(0, -dc), cols - max(0, dc)
        ok = navigable[r0:r1, c0:c1] & navigable[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
        if dr and dc:
            ok &= navigable[r0 + dr:r1 + dr, c0:c1] & navigable[r0:r1, c0 + dc:c1 + dc]
        rr, cc = np.nonzero(ok)
        a, b = index[rr + r0, cc + c0], index[rr + r0 + dr, cc + c0 + dc]
        src += [a, b]
        dst += [b, a]
        weight += [np.full(len(a), cell_m * math.hypot(dr, dc))] * 2
    reach = np.flatnonzero(np.isfinite(d0))
    src.append(np.full(len(reach), n))
    dst.append(reach)
    weight.append(d0[reach] + 1e-12)  # csgraph drops zeros
    adj = csr_matrix((np.concatenate(weight), (np.concatenate(src), np.concatenate(dst))), shape=(n + 1, n + 1))
    dist, pred = dijkstra(adj, directed=True, indices=n, return_predecessors=True)
    root = np.where((pred[:n] == n) | (pred[:n] < 0), np.arange(n), pred[:n])
    while True:  # pointer doubling to each centre's source centre t
        up = root[root]
        if np.array_equal(up, root):
            break
        root = up
    out_d, out_v = np.full(navigable.size, np.inf), np.full(navigable.size, -2, np.int64)
    finite = np.isfinite(dist[:n])
    out_d[flat[finite]] = dist[:n][finite] - 1e-12
    out_v[flat[finite]] = v0[root[finite]]
    return out_d, out_v


def first_vertex(graph: CornerGraph, field: GoalField, p: np.ndarray, cell: int) -> tuple[float, int]:
    """(geodesic distance, first path vertex: -1 = the goal, else a node index) from the x-z point ``p`` in the
    flat cell ``cell``, from the cell's precomputed visibility; (inf, -2) when the cell is served by no node
    that reaches the goal."""
    if field.goal_visible[cell]:
        return math.hypot(p[0] - field.goal[0], p[1] - field.goal[2]), -1
    cand = graph.served_idx[graph.served_ptr[cell] : graph.served_ptr[cell + 1]]
    if len(cand) == 0:
        return math.inf, -2
    vals = field.node_dist[cand] + np.hypot(graph.nodes[cand, 0] - p[0], graph.nodes[cand, 1] - p[1])
    k = int(np.argmin(vals))
    return (float(vals[k]), int(cand[k])) if vals[k] < math.inf else (math.inf, -2)


def exact_first_vertex(graph: CornerGraph, field: GoalField, p: np.ndarray, segs: np.ndarray, radius: float,
                       nodes: np.ndarray | None = None) -> tuple[float, int]:
    """``first_vertex`` by exact visibility tests from ``p`` to the goal and to every node that reaches it (or
    to those of ``nodes``): the naive reference for ``first_vertex`` and ``best_first_vertex``."""
    g = field.goal[[0, 2]]
    shrunk = radius - 2e-9
    if segments_clear(p[None], g[None], segs, shrunk)[0]:
        return float(np.hypot(*(p - g))), -1
    cand = np.nonzero(np.isfinite(field.node_dist))[0] if nodes is None else nodes[np.isfinite(field.node_dist[nodes])]
    cand = cand[segments_clear(np.repeat(p[None], len(cand), axis=0), graph.nodes[cand], segs, shrunk)]
    if len(cand) == 0:
        return math.inf, -2
    vals = field.node_dist[cand] + np.hypot(graph.nodes[cand, 0] - p[0], graph.nodes[cand, 1] - p[1])
    k = int(np.argmin(vals))
    return float(vals[k]), int(cand[k])


def best_first_vertex(graph: CornerGraph, field: GoalField, p: np.ndarray, segs: np.ndarray, radius: float,
                      batch: int = 32) -> tuple[float, int]:
    """``exact_first_vertex``'s answer with few visibility tests: the goal (no path via a node is shorter than
    a clear straight line) and the nodes in increasing order of ``dist(v) + |p - v|``, ``batch`` at a time
    (doubling), stopping at the first visible one, which no later node can beat. For points whose cell's
    precomputed candidates do not hold (see ``navgrid.NavGrid._first_vertex``)."""
    g = field.goal[[0, 2]]
    shrunk = radius - 2e-9
    cand = np.nonzero(np.isfinite(field.node_dist))[0]
    vals = field.node_dist[cand] + np.hypot(graph.nodes[cand, 0] - p[0], graph.nodes[cand, 1] - p[1])
    order = cand[np.argsort(vals, kind="stable")]
    targets = np.concatenate([g[None], graph.nodes[order]])  # target 0 is the goal, target k > 0 node order[k - 1]
    start = 0
    while start < len(targets):
        ok = segments_clear(np.repeat(p[None], len(targets[start : start + batch]), axis=0),
                            targets[start : start + batch], segs, shrunk)
        if ok.any():
            k = start + int(np.argmax(ok))
            if k == 0:
                return float(np.hypot(*(p - g))), -1
            v = int(order[k - 1])
            return float(field.node_dist[v] + np.hypot(*(graph.nodes[v] - p))), v
        start += batch
        batch *= 2
    return math.inf, -2
