"""Scene ids to loaded scenes: procedural houses by seed, mesh files by path; split scene lists; a small cache.

Scene ids are either ``procedural/<family>/<seed>`` (generated on demand, deterministic) or a mesh path, as in
Habitat episode files (``data/scene_datasets/gibson/Pablo.glb``), resolved against ``scenes_dir`` first, then as
given.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from mapless.config import Config
from mapless.errors import MaplessError
from mapless.scenes.mesh import SceneMesh
from mapless.scenes.mesh_io import MeshError, load_mesh
from mapless.scenes.navgrid import NavGrid, NavGridError, build_navgrid
from mapless.scenes.procedural import (
    FAMILIES,
    House,
    generate_house,
    parse_scene_id,
    scene_id,
    scene_id_problem,
    unknown_family,
)


class SceneError(MaplessError):
    """A scene that cannot be loaded or has no usable floor; the message names the scene and the problem."""


@dataclass
class Scene:
    """A loaded scene: render mesh, navigation grid and, for procedural houses, the layout."""

    scene_id: str
    mesh: SceneMesh
    navgrid: NavGrid
    house: House | None = None


def outside_scenes_dir(sid: str) -> str | None:
    """Why the mesh scene id ``sid`` would be read from outside the scenes folder (Habitat's ids are relative
    paths inside it): 'is an absolute path', "climbs out with '..'", or None (inside; procedural ids too).
    A lexical check: links inside the folder that point elsewhere are the user's own layout and stay allowed."""
    if parse_scene_id(sid) is not None:
        return None
    if os.path.isabs(sid):
        return "is an absolute path"
    norm = os.path.normpath(sid)
    if norm == os.pardir or norm.startswith(os.pardir + os.sep):
        return "climbs out with '..'"
    return None


def resolve_mesh_path(sid: str, scenes_dir: str | Path | None) -> Path:
    """The file a mesh scene id names: under ``scenes_dir`` if it exists there, else the path as given."""
    path = Path(sid)
    if scenes_dir is not None and not path.is_absolute():
        candidate = Path(scenes_dir) / path
        if candidate.exists():
            return candidate
    return path


def existing_mesh_path(sid: str, scenes_dir: str | Path | None) -> Path:
    """``resolve_mesh_path``, or SceneError naming the path (and ``scenes_dir``) when no such file exists."""
    path = resolve_mesh_path(sid, scenes_dir)
    if not path.is_file():
        problem = scene_id_problem(sid)
        if problem is not None:
            raise SceneError(f"{sid}: not a scene file, nor a procedural house: {problem}")
        looked = f" (nor under --scenes-dir {scenes_dir})" if scenes_dir is not None else ""
        raise SceneError(f"{path}: no such scene file{looked}")
    return path


def check_scene_files(scene_ids: Iterable[str], scenes_dir: str | Path | None, source: str) -> None:
    """SceneError naming ``source`` and the first scene id whose mesh file does not exist (procedural ids are
    generated, not read): the cheap check a run makes before its first episode, so that a missing scene in the
    middle of an episodes file does not fail the run after hours of earlier episodes."""
    for sid in dict.fromkeys(scene_ids):
        if parse_scene_id(sid) is None:
            try:
                existing_mesh_path(sid, scenes_dir)
            except SceneError as err:
                raise SceneError(f"{source}: scene {sid!r}: {err}") from err


def load_scene(
    sid: str,
    config: Config,
    *,
    scenes_dir: str | Path | None = None,
    floor_y: float | None = None,
    z_up: bool = False,
    scene_cache: str | Path | bool | None = True,
) -> Scene:
    """Load (or generate) a scene and slice its navigation grid at ``floor_y`` (None: the largest floor);
    ``scene_cache``: where its preparation (navigation grid, corner graph) is kept across processes: a folder,
    True for the default one, False for none (``mapless.scenes.scene_cache``)."""
    parsed = parse_scene_id(sid)
    try:
        if parsed is not None:
            family, seed = parsed
            house = generate_house(seed, config.houses, family)
            grid = build_navgrid(house.mesh, config.agent, config.navgrid, floor_y=0.0, source=sid,
                                 scene_cache=scene_cache)
            return Scene(scene_id=sid, mesh=house.mesh, navgrid=grid, house=house)
        path = existing_mesh_path(sid, scenes_dir)
        mesh = load_mesh(path, z_up=z_up)
        grid = build_navgrid(mesh, config.agent, config.navgrid, floor_y=floor_y, source=str(path),
                             scene_cache=scene_cache)
        return Scene(scene_id=sid, mesh=mesh, navgrid=grid)
    except (MeshError, NavGridError) as err:
        raise SceneError(str(err)) from err


def split_scene_ids(split: str, count: int, config: Config, family: str = "apartment") -> list[str]:
    """The first ``count`` procedural scene ids of a split (disjoint seed ranges per split)."""
    if family not in FAMILIES:
        raise ValueError(unknown_family(family))
    start, stop = config.houses.seed_range(split)
    if count > stop - start:
        raise ValueError(f"split {split!r} has only {stop - start} scenes, asked for {count}")
    return [scene_id(family, seed) for seed in range(start, start + count)]


class SceneCache:
    """Keeps the few most recently used scenes loaded (scene generation and grid slicing take ~0.1-1 s)."""

    def __init__(self, config: Config, scenes_dir: str | Path | None = None, capacity: int = 4,
                 scene_cache: str | Path | bool | None = True) -> None:
        self.config = config
        self.scenes_dir = scenes_dir
        self.capacity = capacity
        self.scene_cache = scene_cache
        self._scenes: OrderedDict[tuple[str, float | None], Scene] = OrderedDict()

    def get(self, sid: str, floor_y: float | None = None) -> Scene:
        """The loaded scene ``sid`` (floor level ``floor_y`` for meshes; ignored for procedural houses)."""
        key = (sid, None if parse_scene_id(sid) else (None if floor_y is None else round(floor_y, 1)))
        scene = self._scenes.get(key)
        if scene is None:
            scene = load_scene(sid, self.config, scenes_dir=self.scenes_dir, floor_y=floor_y,
                               scene_cache=self.scene_cache)
            self._scenes[key] = scene
            if len(self._scenes) > self.capacity:
                self._scenes.popitem(last=False)
        else:
            self._scenes.move_to_end(key)
        return scene
