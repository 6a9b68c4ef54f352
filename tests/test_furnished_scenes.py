"""Navigation geometry on real-looking meshes: a house furnished with real catalog furniture (Sweet Home 3D's CC0
models, ``tests/data/furniture_cc0.npz``) and a scan-like copy of it (subdivided, noisy, holed, with duplicate
and degenerate faces). Procedural boxes hide what these show: the geometry's cost must follow the free space's
outline, and its clearance and geodesics must stay exact on curved, finely tessellated furniture."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from mapless.bench.scenes import FurniturePack, furnished_house, reference_free_space, reference_geodesics, scan_like
from mapless.config import CPU
from mapless.scenes import outline
from mapless.scenes.navgrid import NavGridError, build_navgrid
from mapless.task.episodes import generate_scene_episodes

PACK = Path(__file__).parent / "data" / "furniture_cc0.npz"


@pytest.fixture(scope="module")
def pack():
    return FurniturePack.load(PACK)


@pytest.fixture(scope="module")
def furnished(pack):
    """A 40-70 m^2 apartment with 12 catalog pieces (~70k triangles) and its navigation grid (no cache)."""
    mesh = furnished_house(3, pack, pieces=12, min_area_m2=40.0, max_area_m2=70.0)
    return mesh, build_navgrid(mesh, CPU.agent, CPU.navgrid, scene_cache=False)


def _exact_obstacles(mesh, grid):
    """The unsimplified band outline of ``mesh`` (the reference the clearance is measured against)."""
    tris = mesh.triangles
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    lo, hi = grid.floor_y + CPU.navgrid.max_climb_m, grid.floor_y + CPU.agent.height_m
    return outline.band_outline(tris, normal, lo, hi, 0.0, CPU.navgrid.clearance_m)[2]


def test_the_pack_is_real_furniture(pack):
    """The committed pack: dozens of pieces of thousands of triangles each, in plausible sizes."""
    tri = np.diff(pack.face_ptr)
    assert len(pack.names) >= 50 and tri.sum() > 400_000 and np.median(tri) > 5_000
    assert (pack.sizes_m > 0.1).all() and (pack.sizes_m < 3.0).all()
    assert {"Chair", "Sofa", "Desk", "Refrigerator"} <= set(pack.names)


def test_outline_not_triangles_sets_the_cost(furnished):
    """~10^5 triangles become a few hundred outline vertices and a graph of comparable size."""
    mesh, grid = furnished
    assert len(mesh.faces) > 60_000 and grid.band_triangles > 40_000
    assert grid.outline_vertices < 2_000 and len(grid.segments) < 3_000
    assert len(grid.corner_graph().nodes) < 3_000


def test_clearance_from_furniture_is_exact(furnished):
    """Steps from navigable points straight at obstacles stop 0.20 m (+-1 cm; here to the 5 mm outline
    tolerance plus the 0.1 mm pull-back) from the exact, unsimplified band outline, on curved and tessellated
    furniture as on walls; no navigable cell centre is nearer than that."""
    mesh, grid = furnished
    exact = _exact_obstacles(mesh, grid)
    shapely.prepare(exact)
    rng = np.random.default_rng(0)
    stops = []
    for _ in range(300):
        p = grid.sample_navigable(rng)
        yaw = rng.uniform(-math.pi, math.pi)
        end = p + 1.5 * np.array([math.cos(yaw), 0.0, math.sin(yaw)])
        out = grid.try_step(p, end)
        if np.hypot(*(out - end)[[0, 2]]) > 1e-6:
            stops.append(out[[0, 2]])
    assert len(stops) > 100
    d = shapely.distance(exact, shapely.points(np.array(stops)))
    assert d.min() >= 0.20 - 0.005 - 1e-6 and d.max() <= 0.20 + 0.005 + 1e-4 + 1e-6
    assert np.median(np.abs(d - 0.20)) < 0.002
    rows, cols = np.nonzero(grid.navigable)
    centres = np.stack([grid.origin[0] + (cols + 0.5) * grid.cell_m, grid.origin[1] + (rows + 0.5) * grid.cell_m], 1)
    assert shapely.distance(exact, shapely.points(centres)).min() >= 0.20 - 0.005 - 1e-6


def test_geodesics_match_a_naive_visibility_graph_over_the_unsimplified_outline(furnished):
    """20 episodes: the corner graph's geodesic within max(2 cm, 1 %) of the reduced visibility graph over the
    exact free space (``reference_geodesics``: shapely's predicates only)."""
    mesh, grid = furnished
    from mapless.scenes.catalog import Scene

    scene = Scene(scene_id="furnished", mesh=mesh, navgrid=grid)
    episodes = generate_scene_episodes(scene, 20, CPU.episodes, CPU.navgrid.island_radius_min_m,
                                       np.random.default_rng(1))
    pairs = np.array([[[e.start_position[0], e.start_position[2]], [e.goal_position[0], e.goal_position[2]]]
                      for e in episodes])
    ref = reference_geodesics(reference_free_space(mesh, CPU, grid.floor_y, quad_segs=8), pairs)
    ours = np.array([e.geodesic_distance for e in episodes])
    assert np.isfinite(ref).all()
    assert (np.abs(ours - ref) <= np.maximum(0.02, 0.01 * ref)).all(), np.c_[ours, ref]


def test_a_scan_like_mesh_prepares_like_its_clean_source(furnished):
    """The same house subdivided to ~4x the triangles, with 3 mm noise, holes, duplicates and degenerate faces:
    its outline stays a few thousand vertices and its navigable area within 5 % of the clean house's."""
    mesh, grid = furnished
    scan = scan_like(mesh, 4 * len(mesh.faces), seed=2)
    assert len(scan.faces) >= 3 * len(mesh.faces)  # holes in dense furniture take some back
    g = build_navgrid(scan, CPU.agent, CPU.navgrid, scene_cache=False)
    assert g.outline_vertices < 4_000
    assert g.navigable.sum() == pytest.approx(grid.navigable.sum(), rel=0.05)
    graph = g.corner_graph()
    assert 0 < len(graph.nodes) < 5_000


def test_bad_meshes_are_refused_at_once_with_what_to_change(furnished):
    """An empty height band (a bare floor), a mesh over the triangle limit, and free space nowhere wide
    enough: each one NavGridError naming the mesh, before any costly step."""
    import dataclasses

    from mapless.scenes.mesh import SceneMesh

    mesh, _ = furnished
    tris = mesh.triangles
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    flat = np.abs(normal[:, 1]) > 0.99 * np.linalg.norm(normal, axis=1)
    low = tris[:, :, 1].max(axis=1) < 0.05
    floor_only = SceneMesh(vertices=mesh.vertices, faces=mesh.faces[flat & low], uvs=mesh.uvs, colors=mesh.colors,
                           layers=mesh.layers, textures=mesh.textures)
    with pytest.raises(NavGridError, match=r"bare\.glb: nothing stands in the body's height band.*--z-up"):
        build_navgrid(floor_only, CPU.agent, CPU.navgrid, source="bare.glb", scene_cache=False)
    small = dataclasses.replace(CPU.navgrid, max_triangles=1000)
    with pytest.raises(NavGridError, match=r"big\.glb: .* triangles, more than NavGridConfig.max_triangles.*decimate"):
        build_navgrid(mesh, CPU.agent, small, source="big.glb", scene_cache=False)
    wide = dataclasses.replace(CPU.navgrid, clearance_m=2.0, outline_tolerance_m=0.005)
    with pytest.raises(NavGridError, match=r"tight\.glb: no floor area wide enough.*metres"):
        build_navgrid(mesh, CPU.agent, wide, source="tight.glb", scene_cache=False)
