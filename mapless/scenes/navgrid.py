"""Navigation geometry: a 2-D occupancy grid sliced from a scene mesh, geodesic distance, sampling and stepping.

This replaces Habitat's Recast navmesh (HABITAT_FACTS section 1): a cell of ``cell_m`` is walkable when a floor
triangle (slope below ``max_slope_deg``) lies within ``max_climb_m`` of the floor height under its centre and no
geometry occupies the body's height band (``max_climb_m``, ``height_m``] above the floor there. The walkable mask
is eroded so that the agent's centre keeps ``radius_m`` from every obstacle surface (a cell centre is kept when
its distance to the nearest blocked cell centre is at least the radius; walls are marked conservatively (every
cell whose centre is within half a cell of a surface), so the navigable area ends 0.20 m from a wall at the
defaults, as with the 4-cell, 0.20 m erosion of Habitat's rebuilt navmesh). Connected components (4-connected) are islands.

Grid layout: ``navigable[row, col]``; row follows +z, col follows +x; cell (r, c) spans
[x0 + c*h, x0 + (c+1)*h) x [z0 + r*h, z0 + (r+1)*h) with ``origin = (x0, z0)``.

Geodesic distance to a goal is computed by second-order fast marching (scikit-fmm) over the navigable cells of
the goal's island, and cached per goal. ``try_step`` is Habitat's ``try_step_no_sliding``: the agent moves along
the straight segment and stops where it first leaves the navigable area, with no motion along the wall.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import skfmm
from scipy import ndimage

from mapless.config import AgentConfig, NavGridConfig
from mapless.errors import MaplessError
from mapless.scenes.mesh import SceneMesh


class NavGridError(MaplessError):
    """A mesh from which no usable navigation grid can be built."""


@dataclass
class NavGrid:
    """Eroded navigable cells of one floor level, with islands and geodesic queries."""

    navigable: np.ndarray
    """(rows, cols) bool: the agent's centre may be in this cell."""
    origin: tuple[float, float]
    """World (x, z) of the corner of cell (0, 0)."""
    cell_m: float
    """Cell side, metres."""
    floor_y: float
    """World height of this floor level."""
    obstacles: np.ndarray
    """(rows, cols) bool: cells blocked by geometry in the body's height band (before erosion), for drawing."""
    floor: np.ndarray
    """(rows, cols) bool: cells with walkable floor (before erosion), for drawing."""
    fmm_upsample: int = 2
    """Fast marching runs on a grid this many times finer than the cells (each cell split into u x u), which
    halves its error around obstacle corners (2-4 cm per corner at u = 1)."""
    islands: np.ndarray = field(init=False)
    """(rows, cols) int32 island label, 0 where not navigable."""
    island_radius: np.ndarray = field(init=False)
    """(n_islands + 1,) float64: per label, the largest distance from the island's centroid to its cells."""

    def __post_init__(self) -> None:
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
        self._fields: OrderedDict[tuple[int, int, int], np.ndarray] = OrderedDict()
        self._nearest: np.ndarray | None = None

    # ----------------------------------------------------------------------------------------------- cells
    @property
    def shape(self) -> tuple[int, int]:
        return self.navigable.shape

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
        return 0 <= row < self.navigable.shape[0] and 0 <= col < self.navigable.shape[1]

    def is_navigable(self, point: np.ndarray) -> bool:
        """Whether a world point lies in a navigable cell."""
        row, col = self.cell_of(point)
        return self._inside(row, col) and bool(self.navigable[row, col])

    def island_of(self, point: np.ndarray) -> int:
        """Island label of a world point, 0 if not navigable."""
        row, col = self.cell_of(point)
        return int(self.islands[row, col]) if self._inside(row, col) else 0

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
        """A uniformly random navigable point (uniform within a uniformly chosen cell) of ``island`` (or any)."""
        mask = self.navigable if island is None else self.islands == island
        rows, cols = np.nonzero(mask)
        if len(rows) == 0:
            raise NavGridError("no navigable cell to sample from")
        i = int(rng.integers(len(rows)))
        u, v = rng.random(2)
        return np.array(
            [self.origin[0] + (cols[i] + u) * self.cell_m, self.floor_y, self.origin[1] + (rows[i] + v) * self.cell_m]
        )

    # -------------------------------------------------------------------------------------------- geodesics
    def distance_field(self, goal: np.ndarray) -> np.ndarray:
        """(rows, cols) float64 geodesic distance from every cell centre to ``goal`` (inf off its island)."""
        key = (round(float(goal[0]) * 1e4), round(float(goal[1]) * 1e4), round(float(goal[2]) * 1e4))
        cached = self._fields.get(key)
        if cached is not None:
            self._fields.move_to_end(key)
            return cached
        field_ = self._compute_field(goal)
        self._fields[key] = field_
        if len(self._fields) > 16:
            self._fields.popitem(last=False)
        return field_

    def _compute_field(self, goal: np.ndarray) -> np.ndarray:
        out = np.full(self.navigable.shape, np.inf)
        island = self.island_of(goal)
        if island == 0:
            return out
        mask = self.islands == island
        rows, cols = np.nonzero(mask)
        r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        u = self.fmm_upsample
        sub = np.kron(mask[r0:r1, c0:c1], np.ones((u, u), dtype=bool))
        h = self.cell_m / u
        xs = self.origin[0] + c0 * self.cell_m + (np.arange(sub.shape[1]) + 0.5) * h
        zs = self.origin[1] + r0 * self.cell_m + (np.arange(sub.shape[0]) + 0.5) * h
        dist = np.hypot(xs[None, :] - float(goal[0]), zs[:, None] - float(goal[2]))
        # Zero level set: a circle of 3 cells around the goal (exact Euclidean values inside it). A larger seed
        # than one cell keeps second-order FMM within 1 % of the Euclidean distance in open space.
        seed_r = max(3 * self.cell_m, float(dist[sub].min()) + 1e-6)
        phi = np.ma.MaskedArray(dist - seed_r, mask=~sub)
        d = skfmm.distance(phi, dx=h, order=2)
        values = np.where(sub, np.ma.filled(d, np.inf) + seed_r, np.inf)
        inside = sub & (dist <= seed_r)
        values[inside] = dist[inside]
        # Back to cell centres: the mean of each cell's u x u sub-cells (symmetric about the centre).
        coarse = values.reshape(r1 - r0, u, c1 - c0, u).mean(axis=(1, 3))
        out[r0:r1, c0:c1] = np.where(mask[r0:r1, c0:c1], coarse, np.inf)
        return out

    def geodesic_distance(self, start: np.ndarray, goal: np.ndarray) -> float:
        """Geodesic distance between two world points, inf when not on one island."""
        if self.island_of(start) == 0 or self.island_of(start) != self.island_of(goal):
            return math.inf
        return self.distance_to(self.distance_field(goal), start, goal)

    def distance_to(
        self, field_: np.ndarray, point: np.ndarray, goal: np.ndarray, exact_within_m: float = 2.0
    ) -> float:
        """Geodesic distance from ``point`` to ``goal`` given the goal's distance field: the straight distance when
        the goal is within ``exact_within_m`` and in a straight navigable line (the shortest path is then that
        segment, as Habitat's string-pulled path is), else the field read at ``point``. Near the goal this
        removes the fast-marching error (about 1 cm), which matters for the 0.36 m success threshold."""
        value = self.distance_at(field_, point)
        if value <= exact_within_m and self.line_of_sight(point, goal):
            return math.hypot(float(point[0]) - float(goal[0]), float(point[2]) - float(goal[2]))
        return value

    def distance_at(self, field_: np.ndarray, point: np.ndarray) -> float:
        """A distance field read at a world point: bilinear between the four surrounding cell centres when all
        are finite, else the smallest (centre value + straight distance) over the finite ones (3x3 block)."""
        h = self.cell_m
        fx = (float(point[0]) - self.origin[0]) / h - 0.5
        fz = (float(point[2]) - self.origin[1]) / h - 0.5
        c0, r0 = math.floor(fx), math.floor(fz)
        rows, cols = field_.shape
        if 0 <= r0 and r0 + 1 < rows and 0 <= c0 and c0 + 1 < cols:
            a, b = field_[r0, c0], field_[r0, c0 + 1]
            c, d = field_[r0 + 1, c0], field_[r0 + 1, c0 + 1]
            if a < math.inf and b < math.inf and c < math.inf and d < math.inf:
                tx, tz = fx - c0, fz - r0
                return float((a * (1 - tx) + b * tx) * (1 - tz) + (c * (1 - tx) + d * tx) * tz)
        best = math.inf
        rc, cc = math.floor(fz + 0.5), math.floor(fx + 0.5)
        for r in range(rc - 1, rc + 2):
            for cl in range(cc - 1, cc + 2):
                if 0 <= r < rows and 0 <= cl < cols and field_[r, cl] < math.inf:
                    best = min(best, float(field_[r, cl]) + math.hypot((cl - fx) * h, (r - fz) * h))
        return best

    # ------------------------------------------------------------------------------------------- stepping
    def try_step(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """Habitat's try_step_no_sliding on the grid: ``end`` if the straight x-z segment stays navigable, else
        the point where it first leaves the navigable cells (pulled back 1e-4 m toward ``start``). A start
        outside the navigable area returns ``start``. Heights are set to the floor."""
        sx, sz = float(start[0]), float(start[2])
        ex, ez = float(end[0]), float(end[2])
        if not self.is_navigable(start):
            return np.array([sx, self.floor_y, sz])
        t = self._first_exit(sx, sz, ex, ez)
        if t >= 1.0:
            return np.array([ex, self.floor_y, ez])
        length = math.hypot(ex - sx, ez - sz)
        t = max(0.0, t - 1e-4 / length) if length > 0 else 0.0
        return np.array([sx + t * (ex - sx), self.floor_y, sz + t * (ez - sz)])

    def line_of_sight(self, start: np.ndarray, end: np.ndarray) -> bool:
        """Whether the straight x-z segment between two navigable points stays in navigable cells."""
        return self.is_navigable(start) and self._first_exit(
            float(start[0]), float(start[2]), float(end[0]), float(end[2])
        ) > 1.0

    def _first_exit(self, sx: float, sz: float, ex: float, ez: float) -> float:
        """Segment parameter t in [0, 1] where the segment first enters a non-navigable cell (>= 1: never).
        Amanatides-Woo traversal of the cells the segment crosses."""
        h = self.cell_m
        gx, gz = (sx - self.origin[0]) / h, (sz - self.origin[1]) / h
        dx, dz = (ex - sx) / h, (ez - sz) / h
        col, row = math.floor(gx), math.floor(gz)
        end_col, end_row = math.floor(gx + dx), math.floor(gz + dz)
        step_c = 1 if dx > 0 else -1
        step_r = 1 if dz > 0 else -1
        t_max_c = ((col + (dx > 0)) - gx) / dx if dx != 0 else math.inf
        t_max_r = ((row + (dz > 0)) - gz) / dz if dz != 0 else math.inf
        t_delta_c = abs(1.0 / dx) if dx != 0 else math.inf
        t_delta_r = abs(1.0 / dz) if dz != 0 else math.inf
        nav = self.navigable
        rows, cols = nav.shape
        while (row, col) != (end_row, end_col):
            if t_max_c < t_max_r:
                t, col, t_max_c = t_max_c, col + step_c, t_max_c + t_delta_c
            else:
                t, row, t_max_r = t_max_r, row + step_r, t_max_r + t_delta_r
            if t > 1.0:
                break
            if not (0 <= row < rows and 0 <= col < cols) or not nav[row, col]:
                return t
        return math.inf


# ----------------------------------------------------------------------------------------------- building
def build_navgrid(
    mesh: SceneMesh,
    agent: AgentConfig,
    cfg: NavGridConfig,
    floor_y: float | None = None,
    source: str = "mesh",
) -> NavGrid:
    """Slice ``mesh`` into the eroded navigation grid of one floor level.

    ``floor_y`` picks the level (e.g. an episode's start height); None takes the level with the largest walkable
    floor area. ``source`` names the mesh in errors. Raises NavGridError if there is no walkable floor.
    """
    tris = mesh.triangles
    if len(tris) == 0:
        raise NavGridError(f"{source}: mesh has no triangles")
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    area = 0.5 * norm
    ny = np.abs(normal[:, 1]) / np.maximum(norm, 1e-12)
    is_floor = (ny >= math.cos(math.radians(cfg.max_slope_deg))) & (area > 0)
    if not is_floor.any():
        raise NavGridError(f"{source}: mesh has no walkable floor (no triangle flatter than {cfg.max_slope_deg} deg)")
    ymean = tris[:, :, 1].mean(axis=1)
    if floor_y is None:
        floor_y = _dominant_floor_height(ymean[is_floor], area[is_floor])
    climb = cfg.max_climb_m
    floor_tris = tris[is_floor & (np.abs(ymean - floor_y) <= climb)]
    if len(floor_tris) == 0:
        raise NavGridError(f"{source}: no walkable floor within {climb} m of height {floor_y:.2f}")

    h = cfg.cell_m
    fmin = floor_tris[:, :, [0, 2]].reshape(-1, 2).min(axis=0)
    fmax = floor_tris[:, :, [0, 2]].reshape(-1, 2).max(axis=0)
    origin = (math.floor(fmin[0] / h) * h - 2 * h, math.floor(fmin[1] / h) * h - 2 * h)
    shape = (int(math.ceil((fmax[1] - origin[1]) / h)) + 2, int(math.ceil((fmax[0] - origin[0]) / h)) + 2)
    if shape[0] * shape[1] > 4000 * 4000:
        raise NavGridError(f"{source}: floor spans {fmax - fmin} m, too large for a {h} m grid")

    floor = rasterize_triangles(floor_tris[:, :, [0, 2]], origin, h, shape, margin=0.0)
    lo, hi = floor_y + climb, floor_y + agent.height_m
    ylo, yhi = tris[:, :, 1].min(axis=1), tris[:, :, 1].max(axis=1)
    in_band = (yhi > lo) & (ylo < hi) & (area > 0)
    band = _split_to_band(tris[in_band], ny[in_band], lo, hi)
    obstacles = rasterize_triangles(band[:, :, [0, 2]], origin, h, shape, margin=0.5 * h)

    free = floor & ~obstacles
    clearance = ndimage.distance_transform_edt(free) * h
    navigable = clearance >= agent.radius_m
    if not navigable.any():
        raise NavGridError(f"{source}: no floor area wide enough for an agent of radius {agent.radius_m} m")
    return NavGrid(navigable=navigable, origin=origin, cell_m=h, floor_y=float(floor_y), obstacles=obstacles,
                   floor=floor)


def _dominant_floor_height(heights: np.ndarray, areas: np.ndarray) -> float:
    """Height of the floor level with the largest area (0.1 m bins, area-weighted mean within the best bin)."""
    bins = np.floor(heights / 0.1).astype(np.int64)
    uniq, inv = np.unique(bins, return_inverse=True)
    total = np.bincount(inv, weights=areas)
    best = int(np.argmax(total))
    sel = inv == best
    return float(np.average(heights[sel], weights=areas[sel]))


def _split_to_band(tris: np.ndarray, ny: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Triangles overlapping the height band [lo, hi]: non-vertical ones are split (4-way, by edge midpoints) until
    each piece lies within 0.1 m of height or inside the band; pieces outside the band are dropped. Near-vertical
    triangles (walls) project to a sliver in x-z and are kept whole."""
    keep = [tris[ny < 0.1]]
    work = tris[ny >= 0.1]
    for _ in range(8):
        if len(work) == 0:
            break
        ylo, yhi = work[:, :, 1].min(axis=1), work[:, :, 1].max(axis=1)
        overlap = (yhi > lo) & (ylo < hi)
        work = work[overlap]
        ylo, yhi = ylo[overlap], yhi[overlap]
        done = ((ylo >= lo) & (yhi <= hi)) | (yhi - ylo <= 0.1)
        keep.append(work[done])
        work = _subdivide(work[~done])
    keep.append(work)
    return np.concatenate(keep) if keep else np.zeros((0, 3, 3))


def _subdivide(tris: np.ndarray) -> np.ndarray:
    """Split each triangle into four by its edge midpoints; (K, 3, D) -> (4K, 3, D)."""
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
    return np.concatenate(
        [np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
    )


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
