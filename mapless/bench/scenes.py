"""Scene preparation cost on real-looking meshes: ``mapless scenes bench`` and the meshes it is measured on.

Procedural houses are boxes; real scans and modelled houses are not. The test and benchmark scenes here are
built from real catalog furniture (``FurniturePack``: Sweet Home 3D's CC0 models, ``scripts/furniture_pack.py``)
placed in a procedural house's rooms (``furnished_house``), and a *scan-like* version of such a house
(``scan_like``): large faces subdivided to a scan's density, a few millimetres of vertex noise, small holes,
duplicate and degenerate faces. ``bench_mesh`` times one mesh's preparation cold (an empty cache) in a fresh
process: load, navigation grid (band outline, clearance classes) and corner graph, with the process's peak RSS,
then its reload from that cache in another; ``reference_geodesics`` checks the geodesics independently.
"""

from __future__ import annotations

import math
import multiprocessing
import resource
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mapless.config import Config, HouseConfig
from mapless.errors import MaplessError
from mapless.scenes.mesh import SceneMesh
from mapless.scenes.procedural import Rect, door_zone, generate_house, place_footprint, rects_overlap


@dataclass
class FurniturePack:
    """Catalog furniture: per piece its name, category, size (width x, height y, depth z, metres), colour and
    triangles (vertices as fractions of the piece's box)."""

    names: list[str]
    categories: list[str]
    sizes_m: np.ndarray
    colours: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    vert_ptr: np.ndarray
    face_ptr: np.ndarray

    @classmethod
    def load(cls, path: str | Path) -> FurniturePack:
        with np.load(path, allow_pickle=False) as d:
            return cls(names=[str(n) for n in d["names"]], categories=[str(c) for c in d["categories"]],
                       sizes_m=d["sizes_m"].astype(np.float64), colours=d["colours"], vertices=d["vertices"],
                       faces=d["faces"], vert_ptr=d["vert_ptr"], face_ptr=d["face_ptr"])

    def triangles(self, i: int) -> int:
        return int(self.face_ptr[i + 1] - self.face_ptr[i])

    def piece(self, i: int, footprint: Rect, quarter_turns: int) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (n, 3) float32 world metres, faces (f, 3) uint32) of piece ``i`` standing on the floor in
        ``footprint``, turned by ``quarter_turns`` x 90 degrees about y (its width then lies along z when odd)."""
        frac = self.vertices[self.vert_ptr[i] : self.vert_ptr[i + 1]].astype(np.float64) / 65535.0
        w, h, d = self.sizes_m[i]
        local = (frac - [0.5, 0.0, 0.5]) * [w, h, d]
        for _ in range(quarter_turns % 4):
            local = np.stack([local[:, 2], local[:, 1], -local[:, 0]], axis=1)
        centre = [(footprint.x0 + footprint.x1) / 2, 0.0, (footprint.z0 + footprint.z1) / 2]
        faces = self.faces[self.face_ptr[i] : self.face_ptr[i + 1]]
        return (local + centre).astype(np.float32), faces.astype(np.uint32)


def _concat(meshes: list[tuple[np.ndarray, np.ndarray, np.ndarray]], base: SceneMesh) -> SceneMesh:
    """``base`` plus untextured (vertices, faces, colour) parts."""
    verts, faces, uvs, colors, layers = [base.vertices], [base.faces], [base.uvs], [base.colors], [base.layers]
    offset = len(base.vertices)
    for v, f, c in meshes:
        verts.append(v)
        faces.append(f + offset)
        uvs.append(np.zeros((len(v), 2), np.float32))
        colors.append(np.repeat(np.asarray(c, np.float32)[None], len(v), axis=0))
        layers.append(np.full(len(v), -1, np.float32))
        offset += len(v)
    return SceneMesh(vertices=np.concatenate(verts).astype(np.float32), faces=np.concatenate(faces).astype(np.uint32),
                     uvs=np.concatenate(uvs), colors=np.concatenate(colors), layers=np.concatenate(layers),
                     textures=base.textures)


def furnished_house(seed: int, pack: FurniturePack, pieces: int = 25, min_area_m2: float = 90.0,
                    max_area_m2: float = 140.0, family: str = "apartment", houses: HouseConfig | None = None,
                    min_triangles: int = 0) -> SceneMesh:
    """A procedural house of ``family`` (its walls, doorways and pictures, no box furniture) furnished with
    ``pieces`` catalog pieces (more while the mesh has fewer than ``min_triangles``) placed like the generator's
    furniture (against walls or free-standing, doorway approaches kept clear, 0.35 m apart). The house is the
    first seed from ``seed`` on whose floor area lies in [``min_area_m2``, ``max_area_m2``]; deterministic per
    arguments."""
    cfg = replace(houses or HouseConfig(), furniture_per_m2=0.0, clutter_per_m2=0.0)
    for s in range(seed, seed + 10_000):
        house = generate_house(s, cfg, family)
        if min_area_m2 <= house.bounds.area <= max_area_m2:
            break
    else:
        raise ValueError(f"no {family} house of {min_area_m2}-{max_area_m2} m^2 in seeds {seed}..{seed + 9999}")
    rng = np.random.default_rng([seed, 7])
    t = cfg.wall_thickness_m
    rooms = [r for r in house.rooms if r.kind != "corridor"] or house.rooms
    area = np.array([r.rect.area for r in rooms])
    placed: dict[int, list[Rect]] = {k: [] for k in range(len(rooms))}
    parts = []
    triangles = len(house.mesh.faces)
    for _ in range(pieces * 40):
        if len(parts) >= pieces and triangles >= min_triangles:
            break
        k = int(rng.choice(len(rooms), p=area / area.sum()))
        room = rooms[k]
        i = int(rng.integers(len(pack.names)))
        w, _, d = pack.sizes_m[i]
        turns = int(rng.integers(4))
        fw, fd = (d, w) if turns % 2 else (w, d)
        r = room.rect
        inner = Rect(r.x0 + t / 2, r.z0 + t / 2, r.x1 - t / 2, r.z1 - t / 2)
        fp = place_footprint(inner, fw, fd, bool(rng.random() < 0.6), rng)
        if fp is None or abs((fp.x1 - fp.x0) - fw) > 1e-9:
            continue  # the free placement may swap the sides; keep the piece's turned footprint exact
        if any(rects_overlap(fp, door_zone(dr, t), 0.0) for dr in room.doors):
            continue
        if any(rects_overlap(fp, q, 0.35) for q in placed[k]):
            continue
        placed[k].append(fp)
        v, f = pack.piece(i, fp, turns)
        parts.append((v, f, pack.colours[i]))
        triangles += len(f)
    return _concat(parts, house.mesh)


def scan_like(mesh: SceneMesh, target_triangles: int = 1_000_000, noise_m: float = 0.003, holes: int = 40,
              duplicate_fraction: float = 0.02, degenerate_fraction: float = 0.01, seed: int = 0) -> SceneMesh:
    """A scan-like copy of ``mesh``: its largest faces split (4 ways, by edge midpoints, neighbours not split, so
    T-junctions open small cracks) until about ``target_triangles``; every distinct vertex position moved by
    Gaussian noise of ``noise_m`` per axis; ``holes`` small holes (faces within 3-10 cm of a random surface
    point removed); ``duplicate_fraction`` of the faces repeated and ``degenerate_fraction`` added with a
    repeated corner (zero area). Colours are kept per vertex; textures are dropped (layer -1)."""
    rng = np.random.default_rng(seed)
    v = mesh.vertices.astype(np.float64)
    col = mesh.colors.astype(np.float64)
    f = mesh.faces.astype(np.int64)
    while len(f) < target_triangles:
        tri = v[f]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        n_split = min(len(f), (target_triangles - len(f)) // 3 + 1)
        split = np.argsort(-area, kind="stable")[:n_split]
        fs = f[split]
        edges = np.sort(np.concatenate([fs[:, [0, 1]], fs[:, [1, 2]], fs[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = len(v) + inv.reshape(3, -1).T  # (n_split, 3): midpoints of edges 01, 12, 20
        v = np.concatenate([v, (v[uniq[:, 0]] + v[uniq[:, 1]]) / 2])
        col = np.concatenate([col, (col[uniq[:, 0]] + col[uniq[:, 1]]) / 2])
        a, b, c = fs[:, 0], fs[:, 1], fs[:, 2]
        ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
        new = np.concatenate([np.stack(q, axis=1) for q in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
        f = np.concatenate([np.delete(f, split, axis=0), new])
    _, where = np.unique(np.round(v * 1e5).astype(np.int64), axis=0, return_inverse=True)
    v = v + rng.normal(0.0, noise_m, (int(where.max()) + 1, 3))[where.ravel()]
    centroid = v[f].mean(axis=1)
    for _ in range(holes):
        p = centroid[int(rng.integers(len(f)))]
        f = f[np.linalg.norm(v[f].mean(axis=1) - p, axis=1) > rng.uniform(0.03, 0.10)]
    dup = f[rng.choice(len(f), int(duplicate_fraction * len(f)), replace=False)]
    deg = f[rng.choice(len(f), int(degenerate_fraction * len(f)), replace=False)].copy()
    deg[:, 2] = deg[:, 1]
    f = np.concatenate([f, dup, deg])
    f = f[rng.permutation(len(f))]
    return SceneMesh(vertices=v.astype(np.float32), faces=f.astype(np.uint32), uvs=np.zeros((len(v), 2), np.float32),
                     colors=col.astype(np.float32), layers=np.full(len(v), -1, np.float32),
                     textures=np.zeros((0, 1, 1, 3), np.uint8))


# ------------------------------------------------------------------------------------------------ bench
def _bench_child(path: str, config: Config, floor_y: float | None, z_up: bool, cache: str, reference: int,
                 conn) -> None:
    from mapless.errors import MaplessError
    from mapless.scenes.catalog import Scene
    from mapless.scenes.mesh_io import load_mesh
    from mapless.scenes.navgrid import build_navgrid
    from mapless.task.episodes import generate_scene_episodes

    try:
        t0 = time.perf_counter()
        mesh = load_mesh(path, z_up=z_up)
        t1 = time.perf_counter()
        grid = build_navgrid(mesh, config.agent, config.navgrid, floor_y=floor_y, source=path, scene_cache=cache)
        t2 = time.perf_counter()
        graph = grid.corner_graph()
        t3 = time.perf_counter()
        out = {"seconds": {"load": t1 - t0, "navgrid": t2 - t1, "graph": t3 - t2, "total": t3 - t0}}
        if reference:
            episodes = generate_scene_episodes(Scene(scene_id=path, mesh=mesh, navgrid=grid), reference,
                                               config.episodes, config.navgrid.island_radius_min_m,
                                               np.random.default_rng(0))
            pairs = np.array([[[e.start_position[0], e.start_position[2]], [e.goal_position[0], e.goal_position[2]]]
                              for e in episodes])
            t4 = time.perf_counter()
            ref = reference_geodesics(reference_free_space(mesh, config, grid.floor_y, quad_segs=8), pairs)
            ours = np.array([e.geodesic_distance for e in episodes])
            err = ours - ref
            allowed = np.maximum(0.02, 0.01 * ref)
            out["reference"] = {"episodes": len(episodes), "max_abs_error_m": float(np.max(np.abs(err))),
                                "median_error_m": float(np.median(err)),
                                "max_rel_error": float(np.max(np.abs(err) / ref)),
                                "within_max_2cm_1pct": int((np.isfinite(ref) & (np.abs(err) <= allowed)).sum()),
                                "seconds": time.perf_counter() - t4}
    except MaplessError as err:
        conn.send({"error": str(err)})
        return
    out.update({
        "mesh": path,
        "triangles": int(len(mesh.faces)),
        "band_triangles": grid.band_triangles,
        "outline_vertices": grid.outline_vertices,
        "segments": int(len(grid.segments)),
        "graph_nodes": int(len(graph.nodes)),
        "graph_edges": int(len(graph.edges)),
        "navigable_m2": round(float(grid.navigable.sum() * grid.cell_m ** 2), 2),
        "islands": int(grid.islands.max()),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
    })
    conn.send(out)


def _in_child(*args) -> dict:
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_bench_child, args=(*args, child))
    proc.start()
    child.close()
    try:
        out = parent.recv()
    except EOFError:
        out = {"error": f"{args[0]}: the benchmark process died (exit code {proc.exitcode}; out of memory?)"}
    finally:
        proc.join()
    if "error" in out:
        raise SceneBenchError(out["error"])
    return out


def bench_mesh(path: str | Path, config: Config, floor_y: float | None = None, z_up: bool = False,
               reference_episodes: int = 0) -> dict:
    """One mesh's preparation timed cold in a fresh process (an empty scene cache; the process's own imports),
    then read back from that cache in another: a dict with ``triangles``, ``band_triangles``,
    ``outline_vertices``, ``segments``, ``graph_nodes``, ``graph_edges``, ``navigable_m2``, ``islands``,
    ``seconds`` {load, navgrid, graph, total, cached_reload} and ``peak_rss_mb`` (the cold process's peak
    resident memory). With ``reference_episodes``, that many episodes are generated in the mesh and their
    geodesics checked against ``reference_geodesics`` over the unsimplified outline (``reference``). A mesh that
    cannot be prepared raises its message as a ``SceneBenchError``."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="mapless-scenes-bench-") as cache:
        out = _in_child(str(path), config, floor_y, z_up, cache, reference_episodes)
        again = _in_child(str(path), config, floor_y, z_up, cache, 0)
    out["seconds"]["cached_reload"] = again["seconds"]["total"]
    out["seconds"] = {k: round(v, 3) for k, v in out["seconds"].items()}
    if "reference" in out:
        out["reference"] = {k: (round(v, 5) if isinstance(v, float) else v) for k, v in out["reference"].items()}
    return out


class SceneBenchError(MaplessError):
    """A mesh the scene benchmark could not prepare; the message names it and the problem."""


# -------------------------------------------------------------------------------------------- reference
def reference_free_space(mesh: SceneMesh, config: Config, floor_y: float, quad_segs: int = 16):
    """An independent construction of the navigable area, for checking ``navgrid``'s geodesics: the mesh's floor
    (the union of its walkable triangles' footprints near ``floor_y``, gaps under half a cell closed) shrunk by
    the clearance, minus the *unsimplified* band outline grown by it, with shapely's buffer (arcs as inscribed
    polygons of ``quad_segs`` segments per quarter turn). A shapely (Multi)Polygon."""
    import shapely

    from mapless.scenes import outline

    cfg = config.navgrid
    tris = mesh.triangles
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    flat = (np.abs(normal[:, 1]) >= math.cos(math.radians(cfg.max_slope_deg)) * norm) & (norm > 0)
    near = np.abs(tris[:, :, 1].mean(axis=1) - floor_y) <= cfg.max_climb_m
    floor_xz = tris[flat & near][:, :, [0, 2]]
    floor = shapely.union_all(shapely.polygons(np.concatenate([floor_xz, floor_xz[:, :1]], axis=1)))
    # a scan's floor has cracks and pinholes the 5 cm floor raster does not see: closed at half a cell
    half = cfg.cell_m / 2
    floor = shapely.buffer(shapely.buffer(floor, half, join_style="mitre"), -half, join_style="mitre")
    _, _, obstacles = outline.band_outline(tris, normal, floor_y + cfg.max_climb_m, floor_y + config.agent.height_m,
                                           0.0, cfg.clearance_m)
    inner = shapely.buffer(floor, -cfg.clearance_m, quad_segs=quad_segs)  # the clearance from bare floor edges too
    return shapely.difference(inner, shapely.buffer(obstacles, cfg.clearance_m, quad_segs=quad_segs))


def reference_geodesics(free, pairs: np.ndarray) -> np.ndarray:
    """(P,) shortest-path lengths in the polygon ``free`` between x-z point pairs (P, 2, 2): the textbook reduced
    visibility graph over its reflex vertices (an edge where the straight segment is covered by ``free`` and its
    line supports the boundary at both ends, both neighbours of each end vertex on one side), plus each pair's two
    points joined to every vertex they see; Dijkstra. inf where a point lies outside or the two are not
    connected. Independent of ``mapless.scenes.geodesic``: shapely's predicates only."""
    import shapely
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    nodes, prev, nxt = [], [], []
    free = shapely.orient_polygons(free)  # exteriors counter-clockwise, holes clockwise: the area on the left
    for ring in shapely.get_rings(shapely.get_parts(free)):
        c = shapely.get_coordinates(ring)[:-1]
        if len(c) < 3:
            continue
        p, q = np.roll(c, 1, axis=0), np.roll(c, -1, axis=0)
        cross = (c[:, 0] - p[:, 0]) * (q[:, 1] - c[:, 1]) - (c[:, 1] - p[:, 1]) * (q[:, 0] - c[:, 0])
        reflex = cross < 0  # a right turn with the area on the left
        nodes.append(c[reflex])
        prev.append(p[reflex])
        nxt.append(q[reflex])
    nodes = np.concatenate(nodes) if nodes else np.zeros((0, 2))
    prev = np.concatenate(prev) if prev else np.zeros((0, 2))
    nxt = np.concatenate(nxt) if nxt else np.zeros((0, 2))
    shapely.prepare(free)

    def supports(k: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Whether the line through node k with direction d has both of k's ring neighbours on one side."""
        a = d[:, 0] * (prev[k, 1] - nodes[k, 1]) - d[:, 1] * (prev[k, 0] - nodes[k, 0])
        b = d[:, 0] * (nxt[k, 1] - nodes[k, 1]) - d[:, 1] * (nxt[k, 0] - nodes[k, 0])
        return a * b >= -1e-12  # same side, or on the line

    n = len(nodes)
    i, j = np.triu_indices(n, 1)
    d = nodes[j] - nodes[i]
    tangent = supports(i, d) & supports(j, d)
    i, j = i[tangent], j[tangent]
    ok = np.zeros(len(i), bool)
    for s in range(0, len(i), 200_000):
        lines = shapely.linestrings(np.stack([nodes[i[s:s + 200_000]], nodes[j[s:s + 200_000]]], axis=1))
        ok[s:s + 200_000] = shapely.covers(free, lines)
    i, j = i[ok], j[ok]
    base_w = np.hypot(*(nodes[i] - nodes[j]).T)
    out = np.full(len(pairs), np.inf)
    for k, (a, b) in enumerate(pairs):
        ends = np.array([a, b])
        if not shapely.covers(free, shapely.points(ends)).all():
            continue
        ii, jj, ww = [i], [j], [base_w]
        for e, point in enumerate(ends):
            dd = nodes - point
            sees = np.nonzero(supports(np.arange(n), dd))[0]
            sees = sees[shapely.covers(free, shapely.linestrings(
                np.stack([np.repeat(point[None], len(sees), axis=0), nodes[sees]], axis=1)))]
            ii.append(np.full(len(sees), n + e))
            jj.append(sees)
            ww.append(np.hypot(*dd[sees].T))
        if shapely.covers(free, shapely.LineString(ends)):
            ii.append(np.array([n]))
            jj.append(np.array([n + 1]))
            ww.append(np.array([np.hypot(*(b - a))]))
        adj = csr_matrix((np.concatenate(ww) + 1e-12, (np.concatenate(ii), np.concatenate(jj))), shape=(n + 2, n + 2))
        out[k] = dijkstra(adj, directed=False, indices=n)[n + 1]
    return out
