"""Navigation geometry: the navigable area sliced from a scene mesh, geodesic distance, sampling and stepping.

This replaces Habitat's Recast navmesh (HABITAT_FACTS section 1). Obstacles are the scene's geometry in the
body's height band (``max_climb_m``, ``height_m``] above the floor: every triangle is clipped exactly to the band,
projected to x-z, and the footprints are unioned into polygons and simplified within ``outline_tolerance_m``
(``mapless.scenes.outline``); the edges of that outline are the 2-D obstacle *segments*, so their number follows
the free space's shape (hundreds to a few thousand for a furnished house or a scan), not the mesh's triangles. A
point is navigable when it lies in a cell of ``cell_m`` with walkable floor (a triangle flatter than
``max_slope_deg`` within ``max_climb_m`` of the floor height under the cell centre) that no obstacle covers, and
its exact distance to every segment is at least ``clearance_m`` (0.20 m by default: the 4-cell, 0.20 m erosion of
Habitat's rebuilt navmesh for the 0.18 m body). The clearance from an obstacle surface is therefore exact, to the
outline's tolerance, at any wall angle and grid alignment. Floor edges with no wall next to them (a ledge, a hole
in a scan) enter as the cell edges between floor and non-floor cells, so there the clearance is exact from the
5 cm floor raster (within half a cell of the true edge); in procedural houses every floor edge is a wall.
Preparation is cached on disk (``mapless.scenes.scene_cache``).

Grid layout: ``navigable[row, col]`` (the cell centre is navigable); row follows +z, col follows +x; cell (r, c)
spans [x0 + c*h, x0 + (c+1)*h) x [z0 + r*h, z0 + (r+1)*h) with ``origin = (x0, z0)``. Cells are classified
once: *clear* (every point navigable), *blocked* (none) or *boundary* (tested exactly against the segments
near it, kept per 1 m tile). Islands are the 4-connected components of the navigable cell centres.

``try_step`` is Habitat's ``try_step_no_sliding``: the agent moves along the straight segment and stops where it
first comes within the clearance of a segment (its exact entry into that capsule, pulled back 1e-4 m), with no
motion along the wall. Geodesic distance is near-exact (``mapless.scenes.geodesic``): a visibility graph over
the corners of the navigable area, Dijkstra per goal (cached), exact straight lines from the query point.
"""

from __future__ import annotations

import math
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

from mapless.config import AgentConfig, NavGridConfig
from mapless.errors import MaplessError
from mapless.scenes import geodesic, outline
from mapless.scenes import scene_cache as scene_cache_mod
from mapless.scenes.mesh import SceneMesh
from mapless.scenes.planar import capsule_hit, min_segment_distance, segment_distances

BLOCKED, CLEAR, BOUNDARY = 0, 1, 2
TILE_CELLS = 20
"""Side of the tiles that list nearby segments, in cells (1 m at 0.05 m cells)."""
TOLERANCE_M = 1e-9
"""A point is navigable at distance >= clearance - TOLERANCE_M; motion stops at clearance - 2 TOLERANCE_M, so a
point pulled back from a stop is navigable again."""


class NavGridError(MaplessError):
    """A mesh from which no usable navigation grid can be built."""


@dataclass
class NavGrid:
    """The navigable area of one floor level: cells, obstacle segments, islands and geodesic queries."""

    origin: tuple[float, float]
    """World (x, z) of the corner of cell (0, 0)."""
    cell_m: float
    """Cell side, metres."""
    floor_y: float
    """World height of this floor level."""
    floor: np.ndarray
    """(rows, cols) bool: cells with walkable floor under their centre."""
    obstacles: np.ndarray
    """(rows, cols) bool: cells within half a cell of geometry in the body's height band, for drawing and for
    the inside of large obstacles (a table top) that no segment's clearance covers."""
    segments: np.ndarray
    """(K, 4) float64 x-z obstacle segments (ax, az, bx, bz), metres: the band outline's edges and bare floor
    edges."""
    clearance_m: float = 0.20
    """Distance the agent's centre keeps from every segment, metres."""
    corner_step_deg: float = 15.0
    """Angular step of the corner polygons of the geodesic graph (``NavGridConfig.corner_step_deg``)."""
    scene_cache: str | Path | None = None
    """Folder of built corner graphs (``geodesic.save_corner_graph``), found by a content key of this grid's
    geometry and the building code (``mapless.scenes.scene_cache``); None builds the graph in memory only."""
    outline_vertices: int = 0
    """Vertices of the simplified obstacle outline the segments come from (``mapless.scenes.outline``)."""
    band_triangles: int = 0
    """Mesh triangles with a part in the body's height band (the outline's input)."""
    segment_ring: np.ndarray | None = None
    """(K,) int64 per segment: the outline ring it is an edge of (rings oriented with the obstacle on the left,
    their edges consecutive), -1 for a bare floor edge; None: every segment free (``geodesic.corner_nodes``)."""
    navigable: np.ndarray = field(init=False)
    """(rows, cols) bool: the cell centre is navigable."""
    islands: np.ndarray = field(init=False)
    """(rows, cols) int32 island label of each navigable cell centre, 0 elsewhere."""
    island_radius: np.ndarray = field(init=False)
    """(n_islands + 1,) float64: per label, the largest distance from the island's centroid to its cells."""

    def __post_init__(self) -> None:
        self.segments = np.asarray(self.segments, np.float64).reshape(-1, 4)
        self._tile_ptr, self._tile_idx = self._tile_segments()
        self._cell_class, self.navigable = self._classify_cells()
        self.islands, n = ndimage.label(self.navigable)
        self.islands = self.islands.astype(np.int32)
        self.island_radius = np.zeros(n + 1)
        if n:
            rows, cols = np.nonzero(self.islands)
            labels = self.islands[rows, cols]
            count = np.bincount(labels, minlength=n + 1).astype(np.float64)
            count[0] = 1.0
            mr = np.bincount(labels, weights=rows, minlength=n + 1) / count
            mc = np.bincount(labels, weights=cols, minlength=n + 1) / count
            dist = np.hypot(rows - mr[labels], cols - mc[labels]) * self.cell_m
            np.maximum.at(self.island_radius, labels, dist)
        self._fields: OrderedDict[tuple[int, int, int], geodesic.GoalField] = OrderedDict()
        self._nearest: np.ndarray | None = None
        self._graph: geodesic.CornerGraph | None = None

    # ------------------------------------------------------------------------------------------- segments
    def _tile_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """CSR (ptr, idx) over flattened tiles of the segments that come within clearance + one cell of the tile
        (by bounding box, so a superset): every segment that matters for a point, or a cell, in the tile."""
        rows, cols = self.floor.shape
        t = TILE_CELLS * self.cell_m
        n_tr, n_tc = -(-rows // TILE_CELLS), -(-cols // TILE_CELLS)
        reach = self.clearance_m + self.cell_m
        s = self.segments
        lo = (np.minimum(s[:, 0:2], s[:, 2:4]) - reach - self.origin) / t
        hi = (np.maximum(s[:, 0:2], s[:, 2:4]) + reach - self.origin) / t
        c0, r0 = np.clip(np.floor(lo), 0, [n_tc - 1, n_tr - 1]).astype(np.int64).T
        c1, r1 = np.clip(np.floor(hi), 0, [n_tc - 1, n_tr - 1]).astype(np.int64).T
        span_c, span_r = c1 - c0 + 1, r1 - r0 + 1
        per = np.where((hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < n_tc) & (lo[:, 1] < n_tr), span_c * span_r, 0)
        seg = np.repeat(np.arange(len(s)), per)
        k = np.arange(len(seg)) - np.repeat(np.cumsum(per) - per, per)
        tile = (r0[seg] + k // span_c[seg]) * n_tc + c0[seg] + k % span_c[seg]
        order = np.argsort(tile, kind="stable")
        ptr = np.zeros(n_tr * n_tc + 1, np.int64)
        np.cumsum(np.bincount(tile, minlength=n_tr * n_tc), out=ptr[1:])
        return ptr, seg[order].astype(np.int64)

    def _segments_near(self, x0: float, z0: float, x1: float, z1: float) -> np.ndarray:
        """(k, 4) the segments that may come within the clearance of the x-z box [x0, x1] x [z0, z1]."""
        t = TILE_CELLS * self.cell_m
        n_tr = -(-self.floor.shape[0] // TILE_CELLS)
        n_tc = -(-self.floor.shape[1] // TILE_CELLS)
        tc0 = min(max(math.floor((x0 - self.origin[0]) / t), 0), n_tc - 1)
        tc1 = min(max(math.floor((x1 - self.origin[0]) / t), 0), n_tc - 1)
        tr0 = min(max(math.floor((z0 - self.origin[1]) / t), 0), n_tr - 1)
        tr1 = min(max(math.floor((z1 - self.origin[1]) / t), 0), n_tr - 1)
        ptr = self._tile_ptr
        if tc0 == tc1 and tr0 == tr1:
            k = tr0 * n_tc + tc0
            return self.segments[self._tile_idx[ptr[k] : ptr[k + 1]]]
        parts = [self._tile_idx[ptr[r * n_tc + tc0] : ptr[r * n_tc + tc1 + 1]] for r in range(tr0, tr1 + 1)]
        return self.segments[np.unique(np.concatenate(parts))]

    def _classify_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """((rows, cols) int8 class, (rows, cols) bool navigable centre) from the exact distance of each cell
        centre to the segments of its tile (exact up to clearance + one cell, which is all the classes need)."""
        rows, cols = self.floor.shape
        h, r = self.cell_m, self.clearance_m
        usable = self.floor & ~self.obstacles
        dist = np.full(self.floor.shape, np.inf)
        n_tc = -(-cols // TILE_CELLS)
        for tr in range(0, rows, TILE_CELLS):
            for tc in range(0, cols, TILE_CELLS):
                k = (tr // TILE_CELLS) * n_tc + tc // TILE_CELLS
                idx = self._tile_idx[self._tile_ptr[k] : self._tile_ptr[k + 1]]
                rr, cc = np.nonzero(usable[tr : tr + TILE_CELLS, tc : tc + TILE_CELLS])
                if len(idx) == 0 or len(rr) == 0:
                    continue
                rr, cc = rr + tr, cc + tc
                centres = np.stack([self.origin[0] + (cc + 0.5) * h, self.origin[1] + (rr + 0.5) * h], axis=1)
                dist[rr, cc] = min_segment_distance(centres, self.segments[idx])
        half_diagonal = h * math.sqrt(0.5)
        cls = np.full(self.floor.shape, BOUNDARY, np.int8)
        cls[dist - half_diagonal >= r] = CLEAR
        cls[~usable | (dist + half_diagonal < r - TOLERANCE_M)] = BLOCKED
        return cls, usable & (dist >= r - TOLERANCE_M)

    def _clear(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: whether each x-z point (n, 2) is navigable (vectorized ``is_navigable``)."""
        col = np.floor((points[:, 0] - self.origin[0]) / self.cell_m).astype(np.int64)
        row = np.floor((points[:, 1] - self.origin[1]) / self.cell_m).astype(np.int64)
        rows, cols = self.floor.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        cls = np.where(inside, self._cell_class[np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)], BLOCKED)
        out = cls == CLEAR
        check = np.nonzero(cls == BOUNDARY)[0]
        if len(check):
            out[check] = min_segment_distance(points[check], self.segments) >= self.clearance_m - TOLERANCE_M
        return out

    # ----------------------------------------------------------------------------------------------- cells
    @property
    def shape(self) -> tuple[int, int]:
        return self.floor.shape

    def cell_of(self, point: np.ndarray) -> tuple[int, int]:
        """(row, col) of the cell containing a world point (x, y, z); may lie outside the grid."""
        col = math.floor((float(point[0]) - self.origin[0]) / self.cell_m)
        row = math.floor((float(point[2]) - self.origin[1]) / self.cell_m)
        return row, col

    def cell_center(self, row: int, col: int) -> np.ndarray:
        """World position (x, floor_y, z) of a cell centre."""
        return np.array(
            [self.origin[0] + (col + 0.5) * self.cell_m, self.floor_y, self.origin[1] + (row + 0.5) * self.cell_m]
        )

    def _inside(self, row: int, col: int) -> bool:
        return 0 <= row < self.floor.shape[0] and 0 <= col < self.floor.shape[1]

    def is_navigable(self, point: np.ndarray) -> bool:
        """Whether a world point is navigable: on usable floor and at least ``clearance_m`` (exactly) from every
        obstacle segment."""
        row, col = self.cell_of(point)
        if not self._inside(row, col):
            return False
        cls = self._cell_class[row, col]
        if cls != BOUNDARY:
            return bool(cls == CLEAR)
        x, z = float(point[0]), float(point[2])
        near = self._segments_near(x, z, x, z)
        return bool(segment_distances(np.array([[x, z]]), near).min(initial=np.inf) >= self.clearance_m - TOLERANCE_M)

    def island_of(self, point: np.ndarray) -> int:
        """Island label of a world point: its cell's, or for a navigable point in a cell whose centre is not,
        that of the nearest navigable centre among the 3 x 3 cells around it; 0 if not navigable."""
        row, col = self.cell_of(point)
        if not self._inside(row, col):
            return 0
        label = int(self.islands[row, col])
        if label or not self.is_navigable(point):
            return label
        best, best_d = 0, math.inf
        for r in range(max(row - 1, 0), min(row + 2, self.shape[0])):
            for c in range(max(col - 1, 0), min(col + 2, self.shape[1])):
                if self.islands[r, c]:
                    p = self.cell_center(r, c)
                    d = math.hypot(p[0] - float(point[0]), p[2] - float(point[2]))
                    if d < best_d:
                        best, best_d = int(self.islands[r, c]), d
        return best

    def snap(self, point: np.ndarray, max_distance_m: float = 2.0) -> np.ndarray | None:
        """Nearest navigable point (the point itself if navigable, else the nearest navigable cell centre)
        within ``max_distance_m`` in x-z, at floor height; None if there is none."""
        if self.is_navigable(point):
            return np.array([float(point[0]), self.floor_y, float(point[2])])
        if self._nearest is None:
            if not self.navigable.any():
                return None
            _, self._nearest = ndimage.distance_transform_edt(~self.navigable, return_indices=True)
        row, col = self.cell_of(point)
        rows, cols = self.navigable.shape
        rc, cc = min(max(row, 0), rows - 1), min(max(col, 0), cols - 1)
        nr, nc = int(self._nearest[0, rc, cc]), int(self._nearest[1, rc, cc])
        snapped = self.cell_center(nr, nc)
        if math.hypot(snapped[0] - float(point[0]), snapped[2] - float(point[2])) > max_distance_m:
            return None
        return snapped

    def sample_navigable(self, rng: np.random.Generator, island: int | None = None) -> np.ndarray:
        """A uniformly random navigable point of ``island`` (or any): a uniformly chosen cell with a navigable
        centre, a uniform point in it, drawn again (cell and point) until the point is navigable."""
        mask = self.navigable if island is None else self.islands == island
        rows, cols = np.nonzero(mask)
        if len(rows) == 0:
            raise NavGridError("no navigable cell to sample from")
        for _ in range(100):
            i = int(rng.integers(len(rows)))
            u, v = rng.random(2)
            p = np.array([self.origin[0] + (cols[i] + u) * self.cell_m, self.floor_y,
                          self.origin[1] + (rows[i] + v) * self.cell_m])
            if self.is_navigable(p):
                return p
        return self.cell_center(int(rows[i]), int(cols[i]))

    # ------------------------------------------------------------------------------------------- stepping
    def try_step(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """Habitat's try_step_no_sliding: ``end`` if the straight x-z segment stays navigable, else the point
        where it first comes within the clearance of an obstacle (pulled back 1e-4 m toward ``start``). A start
        outside the navigable area returns ``start``. Heights are set to the floor."""
        sx, sz = float(start[0]), float(start[2])
        ex, ez = float(end[0]), float(end[2])
        if not self.is_navigable(start):
            return np.array([sx, self.floor_y, sz])
        t = self._first_hit(sx, sz, ex, ez)
        if t > 1.0:
            return np.array([ex, self.floor_y, ez])
        length = math.hypot(ex - sx, ez - sz)
        t = max(0.0, t - 1e-4 / length) if length > 0 else 0.0
        return np.array([sx + t * (ex - sx), self.floor_y, sz + t * (ez - sz)])

    def line_of_sight(self, start: np.ndarray, end: np.ndarray) -> bool:
        """Whether the straight x-z segment from a navigable ``start`` to ``end`` stays navigable."""
        return self.is_navigable(start) and self._first_hit(
            float(start[0]), float(start[2]), float(end[0]), float(end[2])
        ) > 1.0

    def _first_hit(self, sx: float, sz: float, ex: float, ez: float) -> float:
        """Segment parameter t >= 0 where the segment from a navigable start first comes within the clearance
        (less 2 TOLERANCE_M) of an obstacle segment, inf if never. Every blocked cell lies within the clearance of
        some segment, so from a navigable start this is also where the segment leaves the navigable area. A
        segment whose cells are all clear returns inf without a test."""
        h = self.cell_m
        c0, c1 = sorted((math.floor((sx - self.origin[0]) / h), math.floor((ex - self.origin[0]) / h)))
        r0, r1 = sorted((math.floor((sz - self.origin[1]) / h), math.floor((ez - self.origin[1]) / h)))
        if (self._inside(r0, c0) and self._inside(r1, c1)
                and (self._cell_class[r0 : r1 + 1, c0 : c1 + 1] == CLEAR).all()):
            return math.inf
        x0, z0, x1, z1 = min(sx, ex), min(sz, ez), max(sx, ex), max(sz, ez)
        near = self._segments_near(x0, z0, x1, z1)
        r = self.clearance_m
        near = near[(np.minimum(near[:, 0], near[:, 2]) <= x1 + r) & (np.maximum(near[:, 0], near[:, 2]) >= x0 - r)
                    & (np.minimum(near[:, 1], near[:, 3]) <= z1 + r) & (np.maximum(near[:, 1], near[:, 3]) >= z0 - r)]
        return capsule_hit(sx, sz, ex - sx, ez - sz, near.tolist(), r - 2 * TOLERANCE_M)

    # -------------------------------------------------------------------------------------------- geodesics
    def _lattice(self) -> geodesic.Lattice:
        return geodesic.Lattice(origin=self.origin, cell_m=self.cell_m, usable=self._cell_class != BLOCKED)

    def corner_graph(self) -> geodesic.CornerGraph:
        """The visibility graph over the navigable area's corners (built on first use, then kept; with
        ``scene_cache``, read from there when a previous build of the same geometry and code left it)."""
        if self._graph is not None:
            return self._graph
        path = None
        if self.scene_cache is not None:
            # exactly what the build reads: the segments, the cell classes (``_lattice``, ``_clear``), the grid
            ring = self.segment_ring if self.segment_ring is not None else np.zeros(0, np.int64)
            key = scene_cache_mod.content_key("graph", self.segments, ring, self._cell_class,
                                          values=(self.clearance_m, self.corner_step_deg, self.cell_m, *self.origin))
            path = Path(self.scene_cache) / f"graph-{key}.npz"
            self._graph = geodesic.load_corner_graph(path)
        if self._graph is None:
            t0 = time.perf_counter()
            big = len(self.segments) >= PROGRESS_SEGMENTS
            if big:
                print(f"mapless: geodesic graph over an outline of {len(self.segments):,} segments ...",
                      file=sys.stderr)
            self._graph = geodesic.build_corner_graph(self.segments, self.clearance_m,
                                                      math.radians(self.corner_step_deg), self._lattice(), self._clear,
                                                      ring=self.segment_ring)
            if big:
                print(f"mapless: geodesic graph of {len(self._graph.nodes):,} nodes, {len(self._graph.edges):,} edges "
                      f"in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
            if path is not None:
                geodesic.save_corner_graph(self._graph, path)
        return self._graph

    def distance_field(self, goal: np.ndarray) -> geodesic.GoalField:
        """Geodesic distances to ``goal`` (per corner node, and which cells see it), cached per goal (16 kept)."""
        key = (round(float(goal[0]) * 1e4), round(float(goal[1]) * 1e4), round(float(goal[2]) * 1e4))
        cached = self._fields.get(key)
        if cached is not None:
            self._fields.move_to_end(key)
            return cached
        field_ = geodesic.goal_field(self.corner_graph(), goal, self.segments, self.clearance_m, self._lattice())
        self._fields[key] = field_
        if len(self._fields) > 16:
            self._fields.popitem(last=False)
        return field_

    def geodesic_distance(self, start: np.ndarray, goal: np.ndarray) -> float:
        """Geodesic distance between two world points, inf when not on one island."""
        if self.island_of(start) == 0 or self.island_of(start) != self.island_of(goal):
            return math.inf
        return self.distance_at(self.distance_field(goal), start)

    def distance_at(self, field_: geodesic.GoalField, point: np.ndarray) -> float:
        """Geodesic distance from a world point to the goal of ``field_``, metres: exact straight distance where
        the point's cell sees the goal, else the best corner node's distance plus the straight line to it; inf
        outside the grid or when unreachable."""
        return self._first_vertex(field_, point)[0]

    def shortest_path(self, field_: geodesic.GoalField, point: np.ndarray) -> np.ndarray:
        """(k, 3) world vertices of the shortest path from ``point`` to the goal of ``field_`` (the point itself
        excluded, the goal last); empty when unreachable."""
        d, v = self._first_vertex(field_, point)
        if not math.isfinite(d):
            return np.zeros((0, 3))
        graph = self.corner_graph()
        xz = []
        while v >= 0:
            xz.append(graph.nodes[v])
            v = int(field_.node_next[v])
        xz.append(field_.goal[[0, 2]])
        xz = np.array(xz)
        return np.stack([xz[:, 0], np.full(len(xz), self.floor_y), xz[:, 1]], axis=1)

    def _first_vertex(self, field_: geodesic.GoalField, point: np.ndarray) -> tuple[float, int]:
        """(distance, first path vertex: -1 goal, else node), or (inf, -2) when unreachable or off the grid.

        From the candidates precomputed for the point's cell centre; in a boundary cell (within a cell of the
        navigable area's edge) the point may not see what the centre sees, so the first leg is checked exactly.
        Where that leg is blocked, the cell has no candidates, or its centre is not navigable (an agent standing
        at a wall: no node sees that centre), by exact visibility tests from the point
        (``geodesic.best_first_vertex``)."""
        row, col = self.cell_of(point)
        if not self._inside(row, col):
            return math.inf, -2
        p = np.array([float(point[0]), float(point[2])])
        graph = self.corner_graph()
        if self.navigable[row, col]:
            found = geodesic.first_vertex(graph, field_, p, row * self.shape[1] + col)
            if found[1] != -2:
                if self._cell_class[row, col] == CLEAR:
                    return found
                target = field_.goal[[0, 2]] if found[1] == -1 else graph.nodes[found[1]]
                if self._first_hit(p[0], p[1], float(target[0]), float(target[1])) > 1.0:
                    return found
        found = geodesic.best_first_vertex(graph, field_, p, self.segments, self.clearance_m)
        return found if math.isfinite(found[0]) else self._via_cells(field_, p, row, col)

    def _via_cells(self, field_: geodesic.GoalField, p: np.ndarray, row: int, col: int) -> tuple[float, int]:
        """The fallback for a navigable point that sees no node reaching the goal: a pocket behind a neck of free
        space narrower than the corner polygons' approximation (a few mm), which the agent's exact motion can pass
        but the graph cannot. The way out of the pocket goes along the navigable cell centres, from the point's
        cell (or the navigable centres around it) to the nearest centre with a graph distance
        (``geodesic.pocket_field``, built once per goal field: an agent inside a pocket asks at every step); the
        cell path is an overestimate of at most ~8 % of that short leg. (distance, first vertex of the centre's
        path), or (inf, -2) when no centre around reaches the goal."""
        if field_.pocket is None:
            field_.pocket = geodesic.pocket_field(self.corner_graph(), field_, self.navigable, self.origin,
                                                  self.cell_m)
        dist, vertex = field_.pocket
        nav, (rows, cols) = self.navigable, self.navigable.shape
        around = [(row, col)] if nav[row, col] else [(row + dr, col + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)]
        best, best_vertex = math.inf, -2
        for r, c in around:
            if not (0 <= r < rows and 0 <= c < cols and nav[r, c] and math.isfinite(dist[r * cols + c])):
                continue
            g = float(np.hypot(*(self.cell_center(r, c)[[0, 2]] - p))) + float(dist[r * cols + c])
            if g < best:
                best, best_vertex = g, int(vertex[r * cols + c])
        return best, best_vertex


# ----------------------------------------------------------------------------------------------- building
def build_navgrid(
    mesh: SceneMesh,
    agent: AgentConfig,
    cfg: NavGridConfig,
    floor_y: float | None = None,
    source: str = "mesh",
    scene_cache: str | Path | bool | None = None,
) -> NavGrid:
    """Slice ``mesh`` into the navigation grid of one floor level (``cfg.clearance_m`` from every obstacle).

    ``floor_y`` picks the level (e.g. an episode's start height); None takes the level with the largest walkable
    floor area. ``source`` names the mesh in errors and progress lines. ``scene_cache``: a folder, True for the
    default one, False / None for none (``mapless.scenes.scene_cache``): the grid is read from there when a
    previous build of the same mesh, settings and code left it, and its corner graph is kept there too. Raises
    NavGridError, naming ``source`` and what to change, for a mesh with no usable floor or obstacles, or one too
    large to prepare (``cfg.max_triangles``).
    """
    if len(mesh.faces) > cfg.max_triangles:
        raise NavGridError(
            f"{source}: {len(mesh.faces):,} triangles, more than NavGridConfig.max_triangles ({cfg.max_triangles:,}):"
            " preparing it would take tens of minutes and several GB; decimate the mesh first (e.g. Blender's"
            " Decimate modifier or trimesh's simplify_quadric_decimation) or raise max_triangles")
    tris = mesh.triangles
    if len(tris) == 0:
        raise NavGridError(f"{source}: mesh has no triangles")
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    walkable = _walkable(tris, normal, cfg)
    floor_y = _floor_level(walkable, normal, cfg, floor_y, source)
    cache = scene_cache_mod.resolve_scene_cache(scene_cache)
    path = None
    if cache is not None:
        key = scene_cache_mod.navgrid_key(mesh.vertices, mesh.faces, floor_y, agent.height_m, cfg)
        path = cache / f"navgrid-{key}.npz"
        arrays = scene_cache_mod.load_arrays(path, _CACHED_FIELDS)
        if arrays is not None:
            return NavGrid(origin=tuple(float(v) for v in arrays["origin"]), cell_m=float(arrays["cell_m"]),
                           floor_y=float(arrays["floor_y"]), floor=arrays["floor"], obstacles=arrays["obstacles"],
                           segments=arrays["segments"], clearance_m=float(arrays["clearance_m"]),
                           corner_step_deg=float(arrays["corner_step_deg"]), scene_cache=cache,
                           outline_vertices=int(arrays["outline_vertices"]),
                           band_triangles=int(arrays["band_triangles"]), segment_ring=arrays["segment_ring"])
    t0 = time.perf_counter()
    big = len(mesh.faces) >= PROGRESS_TRIANGLES
    if big:
        print(f"mapless: preparing {source} ({len(mesh.faces):,} triangles): band outline ...", file=sys.stderr)
    grid = _build_navgrid(tris, normal, walkable, agent, cfg, floor_y, source)
    grid.scene_cache = cache
    if big:
        print(f"mapless: {source}: outline of {grid.outline_vertices:,} vertices, navigation grid in "
              f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if path is not None:
        scene_cache_mod.save_arrays(path, {name: np.asarray(getattr(grid, name)) for name in _CACHED_FIELDS})
    return grid


PROGRESS_TRIANGLES = 100_000
"""Meshes with at least this many triangles print a progress line per preparation stage on stderr."""
PROGRESS_SEGMENTS = 1_000
"""Outlines with at least this many segments print a line before and after their graph is built."""
_CACHED_FIELDS = ("origin", "cell_m", "floor_y", "floor", "obstacles", "segments", "clearance_m", "corner_step_deg",
                  "outline_vertices", "band_triangles", "segment_ring")


def _walkable(tris: np.ndarray, normal: np.ndarray, cfg: NavGridConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(is_floor (F,) bool: flatter than ``max_slope_deg`` with area, mean heights (F,), areas (F,)) of triangles."""
    norm = np.linalg.norm(normal, axis=1)
    ny = np.abs(normal[:, 1]) / np.maximum(norm, 1e-12)
    return (ny >= math.cos(math.radians(cfg.max_slope_deg))) & (norm > 0), tris[:, :, 1].mean(axis=1), 0.5 * norm


def _floor_level(walkable: tuple[np.ndarray, np.ndarray, np.ndarray], normal: np.ndarray, cfg: NavGridConfig,
                 floor_y: float | None, source: str) -> float:
    """The height of the floor level to slice: the walkable level with the largest area, among all (``floor_y``
    None) or among the walkable triangles within ``max_climb_m`` of ``floor_y`` (an episode's start height picks
    the level; the level's height is the mesh's own, so a start 3 mm above the floor slices the same grid)."""
    is_floor, ymean, area = walkable
    if not is_floor.any():
        raise NavGridError(f"{source}: mesh has no walkable floor (no triangle flatter than {cfg.max_slope_deg} deg;"
                           " if the file is z-up, load it with --z-up)")
    if floor_y is not None:
        is_floor = is_floor & (np.abs(ymean - floor_y) <= cfg.max_climb_m)
        if not is_floor.any():
            raise NavGridError(f"{source}: no walkable floor within {cfg.max_climb_m} m of height {floor_y:.2f}")
    # Levels are weighed by their upward-facing area (a ceiling faces down; a scan's as large as its floor), the
    # faces of either side where none faces up (a mesh with flipped winding).
    up = is_floor & (normal[:, 1] > 0)
    pick = up if up.any() else is_floor
    return _dominant_floor_height(ymean[pick], area[pick])


def _build_navgrid(tris: np.ndarray, normal: np.ndarray, walkable: tuple[np.ndarray, np.ndarray, np.ndarray],
                   agent: AgentConfig, cfg: NavGridConfig, floor_y: float, source: str) -> NavGrid:
    """``build_navgrid`` without the cache, for the floor level at height ``floor_y`` (``_walkable``'s triangles)."""
    is_floor, ymean, _ = walkable
    climb = cfg.max_climb_m
    floor_tris = tris[is_floor & (np.abs(ymean - floor_y) <= climb)]

    h = cfg.cell_m
    fmin = floor_tris[:, :, [0, 2]].reshape(-1, 2).min(axis=0)
    fmax = floor_tris[:, :, [0, 2]].reshape(-1, 2).max(axis=0)
    origin = (math.floor(fmin[0] / h) * h - 2 * h, math.floor(fmin[1] / h) * h - 2 * h)
    shape = (math.ceil((fmax[1] - origin[1]) / h) + 2, math.ceil((fmax[0] - origin[0]) / h) + 2)
    if shape[0] * shape[1] > 4000 * 4000:
        raise NavGridError(f"{source}: floor spans {fmax - fmin} m, too large for a {h} m grid")

    floor = rasterize_triangles(floor_tris[:, :, [0, 2]], origin, h, shape, margin=0.0)
    lo, hi = floor_y + climb, floor_y + agent.height_m
    poly, count, shape_ = outline.band_outline(tris, normal, lo, hi, cfg.outline_tolerance_m, cfg.clearance_m)
    if len(poly) == 0:
        raise NavGridError(
            f"{source}: nothing stands in the body's height band ({lo:.2f} to {hi:.2f} m, floor at {floor_y:.2f} m):"
            " a floor with no walls or furniture is not a scene to navigate; if the file is z-up (a raw scan, a"
            " CAD or Blender export) load it with --z-up, or pick another level with --floor-y")
    fan = poly[:, [0, 1, 2, 0, 2, 3, 0, 3, 4]].reshape(-1, 3, 3)[:, :, [0, 2]]  # rows pad with their last vertex
    obstacles = rasterize_triangles(fan, origin, h, shape, margin=0.5 * h)
    walls, ring = outline.outline_segments(shape_)
    edges = _floor_edge_segments(floor, origin, h, walls)
    segments = np.concatenate([walls, edges])
    segment_ring = np.concatenate([ring, np.full(len(edges), -1, np.int64)])
    grid = NavGrid(origin=origin, cell_m=h, floor_y=float(floor_y), floor=floor, obstacles=obstacles,
                   segments=segments, clearance_m=cfg.clearance_m, corner_step_deg=cfg.corner_step_deg,
                   outline_vertices=outline.outline_vertex_count(shape_), band_triangles=len(poly),
                   segment_ring=segment_ring)
    if not grid.navigable.any():
        raise NavGridError(
            f"{source}: no floor area wide enough to keep {cfg.clearance_m} m from every obstacle (the free space is"
            f" nowhere {2 * cfg.clearance_m:.2f} m wide); check that the mesh is in metres, y up (else --z-up),"
            " and the floor level (--floor-y)")
    return grid


def _floor_edge_segments(floor: np.ndarray, origin: tuple[float, float], h: float, walls: np.ndarray) -> np.ndarray:
    """(F, 4) the cell edges between floor and non-floor cells that are more than one cell from every wall
    segment: a floor edge with nothing standing on it (a ledge, a hole) bounds the navigable area too, while one
    along a wall (the usual case) is left to the wall's exact segment."""
    x0, z0 = origin
    r, c = np.nonzero(floor[:, :-1] != floor[:, 1:])  # between (r, c) and (r, c + 1): the line x = x0 + (c + 1) h
    vertical = np.stack([x0 + (c + 1) * h, z0 + r * h, x0 + (c + 1) * h, z0 + (r + 1) * h], axis=1)
    r, c = np.nonzero(floor[:-1, :] != floor[1:, :])  # between (r, c) and (r + 1, c): the line z = z0 + (r + 1) h
    horizontal = np.stack([x0 + c * h, z0 + (r + 1) * h, x0 + (c + 1) * h, z0 + (r + 1) * h], axis=1)
    edges = np.concatenate([vertical, horizontal]).astype(np.float64)
    mid = (edges[:, 0:2] + edges[:, 2:4]) / 2
    return edges[min_segment_distance(mid, walls) > h]


def _dominant_floor_height(heights: np.ndarray, areas: np.ndarray) -> float:
    """Height of the floor level with the largest area (0.1 m bins, area-weighted mean within the best bin)."""
    bins = np.floor(heights / 0.1).astype(np.int64)
    _, inv = np.unique(bins, return_inverse=True)
    total = np.bincount(inv, weights=areas)
    best = int(np.argmax(total))
    sel = inv == best
    return float(np.average(heights[sel], weights=areas[sel]))


def rasterize_triangles(
    tri_xz: np.ndarray, origin: tuple[float, float], h: float, shape: tuple[int, int], margin: float
) -> np.ndarray:
    """(rows, cols) bool mask of the cells a set of 2-D triangles covers.

    ``tri_xz``: (K, 3, 2) float64 x-z corners. A cell is marked when its centre lies within the triangle's x-extent
    inside the horizontal strip of half-height ``margin`` around the centre's row, widened by ``margin`` in x.
    margin 0 is plain centre sampling (plus the cell of each triangle's centroid, so sub-cell triangles are not
    lost); margin h/2 is a conservative rasterization that also marks degenerate, edge-on triangles (walls).
    Scanline spans per (triangle, row), accumulated with a difference array; chunked to bound memory.
    """
    rows, cols = shape
    diff = np.zeros((rows, cols + 1), dtype=np.int32)
    mask = np.zeros(shape, dtype=bool)
    m = margin / h
    for start in range(0, len(tri_xz), 100_000):
        g = (tri_xz[start : start + 100_000] - np.asarray(origin)) / h - 0.5  # centre of cell c sits at c
        cen = np.floor(g.mean(axis=1) + 0.5).astype(np.int64)
        ok = (cen[:, 0] >= 0) & (cen[:, 0] < cols) & (cen[:, 1] >= 0) & (cen[:, 1] < rows)
        mask[cen[ok, 1], cen[ok, 0]] = True
        r0 = np.clip(np.ceil(g[:, :, 1].min(axis=1) - m), 0, rows).astype(np.int64)
        r1 = np.clip(np.floor(g[:, :, 1].max(axis=1) + m), -1, rows - 1).astype(np.int64)
        counts = np.maximum(r1 - r0 + 1, 0)
        tri = np.repeat(np.arange(len(g)), counts)
        row = r0[tri] + np.arange(len(tri)) - np.repeat(np.cumsum(counts) - counts, counts)
        p = g[tri]  # (N, 3, 2)
        lo, hi = (row - m)[:, None], (row + m)[:, None]
        px, pz = p[:, :, 0], p[:, :, 1]
        inside = (pz >= lo) & (pz <= hi)
        xmin = np.where(inside, px, np.inf).min(axis=1)
        xmax = np.where(inside, px, -np.inf).max(axis=1)
        qx, qz = np.roll(px, -1, axis=1), np.roll(pz, -1, axis=1)
        dz = qz - pz
        safe = np.where(dz != 0, dz, 1.0)
        for b in (lo, hi):
            t = (b - pz) / safe
            hit = (dz != 0) & (t >= 0) & (t <= 1)
            x = px + t * (qx - px)
            xmin = np.minimum(xmin, np.where(hit, x, np.inf).min(axis=1))
            xmax = np.maximum(xmax, np.where(hit, x, -np.inf).max(axis=1))
        valid = np.isfinite(xmin)
        c0 = np.clip(np.ceil(np.where(valid, xmin, 0.0) - m), 0, cols).astype(np.int64)
        c1 = np.clip(np.floor(np.where(valid, xmax, -1.0) + m), -1, cols - 1).astype(np.int64)
        valid &= c1 >= c0
        np.add.at(diff, (row[valid], c0[valid]), 1)
        np.add.at(diff, (row[valid], c1[valid] + 1), -1)
    return mask | (np.cumsum(diff, axis=1)[:, :cols] > 0)
