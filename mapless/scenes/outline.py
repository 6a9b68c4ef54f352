"""The obstacle outline of one floor level: the scene's geometry in the body's height band as x-z polygons.

Every triangle of the mesh is clipped exactly to the band (``lo``, ``hi``] of heights (``clip_to_band``) and
projected to x-z; the footprints are unioned into polygons by GEOS (shapely). A footprint with no area (a
vertical wall face projects to a segment) enters as that segment thickened by ``SLIVER_M`` towards the face's back
(away from its normal, the side it is seen from), so the visible surface stays exact and a scan's single-sided
walls bound the free space as a box's walls do. The union's boundary is simplified within
``NavGridConfig.outline_tolerance_m`` (vertices move at most that far, so the clearance from a surface is exact to
that tolerance), and holes that cannot hold the agent (no point ``clearance`` from their edge) are filled. The
result's edges are the obstacle *segments* of ``navgrid``: their count, and so the cost of the clearance tests and
of the corner graph, follows the outline of the free space (hundreds to a few thousand vertices for a house), not
the mesh's triangle count (10^5 to 10^6 for a furnished mesh or a scan).
"""

from __future__ import annotations

import numpy as np
import shapely

SLIVER_M = 1e-4
"""Width of the strip, behind the face, that stands in for a footprint with no area (a vertical face seen from
above)."""
SLIVER_AREA_M = 1e-9
"""Footprints whose area per metre of length is below this are slivers (vertical or nearly so)."""


def clip_to_band(tris: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The parts of triangles (N, 3, 3) between heights ``lo`` and ``hi`` (on y), exactly: Sutherland-Hodgman
    against the two planes, vectorized. Returns (polygons (M, 5, 3) float64, counts (M,), source (M,) int64):
    each row's first ``counts`` vertices are the clipped polygon (3 to 5 of them) of triangle ``source``;
    triangles with no part strictly inside the band are dropped, and rows are padded with their last vertex."""
    ylo, yhi = tris[:, :, 1].min(axis=1), tris[:, :, 1].max(axis=1)
    source = np.nonzero((yhi > lo) & (ylo < hi))[0]
    tris = tris[source]
    poly = np.concatenate([tris, np.repeat(tris[:, -1:], 2, axis=1)], axis=1)
    count = np.full(len(tris), 3, np.int64)
    for sign, level in ((1.0, lo), (-1.0, hi)):
        poly, count = _clip_plane(poly, count, sign, level)
        keep = count >= 3
        poly, count, source = poly[keep], count[keep], source[keep]
    return poly, count, source


def _clip_plane(poly: np.ndarray, count: np.ndarray, sign: float, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Keep the part of each polygon where sign * (y - level) >= 0 (one Sutherland-Hodgman pass); (M, 5, 3)."""
    n, width = poly.shape[:2]
    out = np.zeros((n, width + 1, 3))
    out_count = np.zeros(n, np.int64)
    rows = np.arange(n)
    side = sign * (poly[:, :, 1] - level)
    for k in range(width):
        active = k < count
        nxt = np.where(k + 1 < count, k + 1, 0)
        a, b = poly[:, k], poly[rows, nxt]
        sa, sb = side[:, k], side[rows, nxt]
        emit = active & (sa >= 0)
        out[rows[emit], out_count[emit]] = a[emit]
        out_count += emit
        cross = active & ((sa >= 0) != (sb >= 0))
        t = sa[cross] / (sa[cross] - sb[cross])
        out[rows[cross], out_count[cross]] = a[cross] + t[:, None] * (b[cross] - a[cross])
        out_count += cross
    out = out[:, :width]  # a convex polygon cut by one plane gains at most one vertex: 3 -> 4 -> 5
    last = out[rows, np.maximum(out_count - 1, 0)]
    pad = np.arange(width)[None, :] >= out_count[:, None]
    out[pad] = np.repeat(last[:, None], width, axis=1)[pad]
    return out, np.minimum(out_count, width)


def footprints(poly: np.ndarray, count: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shapely geometries of the x-z footprints of clipped band polygons (``clip_to_band``) whose faces have the
    3-D ``normals`` (M, 3): a polygon where the footprint has area, else its x-z extent as a strip of width
    ``SLIVER_M`` behind the face (a face whose normal has no horizontal part: a square of that side). Returns
    (geometries, the slivers' face segments (S, 4) ax, az, bx, bz)."""
    xz = poly[:, :, [0, 2]]
    x, z = xz[:, :, 0], xz[:, :, 1]
    area = 0.5 * np.abs((x * np.roll(z, -1, axis=1) - np.roll(x, -1, axis=1) * z).sum(axis=1))
    span = np.ptp(xz, axis=1)
    extent = np.hypot(span[:, 0], span[:, 1])
    sliver = area <= SLIVER_AREA_M * np.maximum(extent, 1e-3)
    parts = []
    solid = np.nonzero(~sliver)[0]
    if len(solid):
        parts.append(shapely.polygons(np.concatenate([xz[solid], xz[solid, :1]], axis=1)))
    thin = np.nonzero(sliver)[0]
    if len(thin):
        p = xz[thin]
        d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1).reshape(len(p), -1)
        k = np.argmax(d, axis=1)  # the two footprint points farthest apart: the sliver's ends
        a, b = p[np.arange(len(p)), k // p.shape[1]], p[np.arange(len(p)), k % p.shape[1]]
        e = b - a
        length = np.hypot(e[:, 0], e[:, 1])
        side = np.stack([-e[:, 1], e[:, 0]], axis=1) / np.maximum(length, 1e-300)[:, None]
        nxz = normals[thin][:, [0, 2]]
        side *= np.where((side * nxz).sum(axis=1) > 0, -1.0, 1.0)[:, None]  # towards the back of the face
        back = side * SLIVER_M
        ok = length > SLIVER_M
        quads = np.stack([a, b, b + back, a + back, a], axis=1)[ok]
        parts.append(shapely.polygons(quads))
        if (~ok).any():
            c = (a[~ok] + b[~ok]) / 2
            parts.append(shapely.box(c[:, 0] - SLIVER_M / 2, c[:, 1] - SLIVER_M / 2, c[:, 0] + SLIVER_M / 2,
                                     c[:, 1] + SLIVER_M / 2))
        faces = np.concatenate([a, b], axis=1)[ok]
    else:
        faces = np.zeros((0, 4))
    return (np.concatenate(parts) if parts else np.zeros(0, object)), faces


def obstacle_outline(geoms: np.ndarray, tolerance_m: float, clearance_m: float, faces: np.ndarray | None = None):
    """The union of footprint geometries, its notches narrower than ``SLIVER_M`` closed, simplified within
    ``tolerance_m``: a shapely (Multi)Polygon, or an empty one. Holes are filled where they hold no point
    ``clearance_m`` from their edge, and where they are the inside of a closed surface: a hole whose edge runs
    ``SLIVER_M`` behind the sliver ``faces`` (S, 4) (the strips of a box's walls, seen from inside) rather than
    along them (a room, seen from its walls)."""
    if len(geoms) == 0:
        return shapely.Polygon()
    union = shapely.union_all(geoms)
    # Close notches narrower than the slivers (where two faces' strips meet at a corner they leave a step of
    # SLIVER_M, which would become a corner of its own); mitred joins keep every real corner where it is.
    union = shapely.buffer(shapely.buffer(union, SLIVER_M, join_style="mitre", mitre_limit=10.0), -SLIVER_M,
                           join_style="mitre", mitre_limit=10.0)
    polys = [g for g in shapely.get_parts(union) if isinstance(g, shapely.Polygon) and not g.is_empty]
    tree = shapely.STRtree(shapely.linestrings(faces.reshape(-1, 2, 2))) if faces is not None and len(faces) else None
    kept = []
    for p in polys:
        holes = []
        for ring in p.interiors:
            if shapely.Polygon(ring).buffer(-clearance_m, quad_segs=2).is_empty:
                continue
            if tree is not None:
                pts = shapely.points(shapely.get_coordinates(ring)[:-1])
                _, dist = tree.query_nearest(pts, return_distance=True, all_matches=False)
                if np.median(dist) > 0.5 * SLIVER_M:
                    continue  # the inside of a closed surface
            holes.append(ring)
        kept.append(shapely.Polygon(p.exterior, holes))
    out = shapely.MultiPolygon(kept) if kept else shapely.Polygon()
    if tolerance_m > 0 and kept:
        out = shapely.simplify(out, tolerance_m, preserve_topology=True)
    return out


def band_outline(tris: np.ndarray, normals: np.ndarray, lo: float, hi: float, tolerance_m: float,
                 clearance_m: float) -> tuple[np.ndarray, np.ndarray, object]:
    """The whole construction for triangles (N, 3, 3) with face ``normals`` (N, 3): ``clip_to_band``, their
    ``footprints``, ``obstacle_outline``. Returns (clipped polygons (M, 5, 3), their vertex counts (M,), outline)."""
    solid = np.nonzero(np.linalg.norm(normals, axis=1) > 0)[0]
    poly, count, source = clip_to_band(tris[solid], lo, hi)
    geoms, faces = footprints(poly, count, normals[solid[source]])
    return poly, count, obstacle_outline(geoms, tolerance_m, clearance_m, faces)


def outline_segments(outline) -> tuple[np.ndarray, np.ndarray]:
    """The edges of every ring of ``obstacle_outline``'s polygons, oriented with the obstacle on their left
    (exteriors counter-clockwise, holes clockwise): ((K, 4) float64 ax, az, bx, bz; (K,) int64 ring index, each
    ring's edges consecutive and in order)."""
    if outline.is_empty:
        return np.zeros((0, 4)), np.zeros(0, np.int64)
    rings = shapely.get_rings(shapely.get_parts(shapely.orient_polygons(outline)))
    segs, ring_of = [], []
    for k, ring in enumerate(rings):
        c = shapely.get_coordinates(ring)
        if len(c) >= 2:
            segs.append(np.concatenate([c[:-1], c[1:]], axis=1))
            ring_of.append(np.full(len(c) - 1, k, np.int64))
    if not segs:
        return np.zeros((0, 4)), np.zeros(0, np.int64)
    return np.concatenate(segs), np.concatenate(ring_of)


def outline_vertex_count(outline) -> int:
    """Distinct vertices of the outline's rings (each ring's closing point counted once)."""
    if outline.is_empty:
        return 0
    return int(sum(len(shapely.get_coordinates(r)) - 1 for r in shapely.get_rings(shapely.get_parts(outline))))
