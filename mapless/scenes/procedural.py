"""Seeded procedural houses: the embedded default scenes of mapless (no download, no licence).

A house is a rectangle of ``min_size_m``..``max_size_m`` a side, partitioned recursively (binary space partition)
into rooms and, in larger houses, corridors; adjacent rooms are joined by doorways along a random spanning tree
plus extra loops, and furnished with furniture against the walls, free-standing tables, and floor clutter. Every
surface is textured with a procedural material (``mapless.scenes.textures``) at world scale, and shading is baked
per face, so that RGB frames carry trackable features. The result is a ``SceneMesh`` the renderer draws and the
navigation grid slices, like any real scan.

Two families with visibly different layouts and palettes, for transfer experiments:

* ``apartment``: homes of bedrooms, living rooms, kitchens and corridors; 2.6 m ceilings, wood, tile, carpet and
  wallpaper; beds, sofas, wardrobes, tables and clutter.
* ``office``: open-plan floors with long corridors, pillars, rows of desks and cubicle partitions; 3.0 m
  ceilings, concrete, grey carpet, metal and brick.

Scene ids are ``procedural/<family>/<seed>``; ``HouseConfig.split_seeds`` gives disjoint seed ranges per split.
The same (family, seed, config) always gives the same house.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapless.config import HouseConfig
from mapless.names import FAMILIES
from mapless.scenes.mesh import SceneMesh
from mapless.scenes.shapes import Material, Part, box, prism, quad, with_textures
from mapless.scenes.textures import make_texture_array

DOOR_HEIGHT_M = 2.05


@dataclass
class Rect:
    """Axis-aligned floor rectangle [x0, x1] x [z0, z1], metres."""

    x0: float
    z0: float
    x1: float
    z1: float

    @property
    def w(self) -> float:
        return self.x1 - self.x0

    @property
    def d(self) -> float:
        return self.z1 - self.z0

    @property
    def area(self) -> float:
        return self.w * self.d


@dataclass
class Door:
    """A doorway in the wall on the line ``axis = coord`` ('x': wall at x = coord, spanning z), over [a, b]."""

    axis: str
    coord: float
    a: float
    b: float


@dataclass
class Room:
    rect: Rect
    kind: str
    doors: list[Door] = field(default_factory=list)


@dataclass
class House:
    """A generated house: its mesh plus the layout it came from (rooms, doors) for drawing and tests."""

    scene_id: str
    family: str
    seed: int
    mesh: SceneMesh
    rooms: list[Room]
    doors: list[Door]
    bounds: Rect


def scene_id(family: str, seed: int) -> str:
    """The scene id of a procedural house."""
    return f"procedural/{family}/{seed}"


def parse_scene_id(sid: str) -> tuple[str, int] | None:
    """(family, seed) of a procedural scene id, None if ``sid`` is not one."""
    parts = sid.split("/")
    if len(parts) != 3 or parts[0] != "procedural" or parts[1] not in FAMILIES or not parts[2].isdigit():
        return None
    return parts[1], int(parts[2])


def unknown_family(family: str) -> str:
    """The message for a house family that is not one of ``FAMILIES``."""
    return f"unknown house family {family!r}; expected one of {', '.join(FAMILIES)}"


def scene_id_problem(sid: str) -> str | None:
    """What is wrong with ``sid`` as a procedural scene id, for an id that starts with ``procedural/`` but does
    not parse (a family typo, a missing or non-integer seed); None for anything else."""
    parts = sid.split("/")
    if parts[0] != "procedural" or parse_scene_id(sid) is not None:
        return None
    if len(parts) != 3:
        return f"a procedural scene id is procedural/<family>/<seed> (family one of {', '.join(FAMILIES)})"
    if parts[1] not in FAMILIES:
        return unknown_family(parts[1])
    return f"the seed {parts[2]!r} is not a non-negative integer"


# Materials: texture kinds per surface role and family; tints keep the textures' own colours mostly.
_PALETTES = {
    "apartment": {
        "floor": ("wood_planks", "floor_tiles", "carpet", "parquet", "marble"),
        "wall": ("plaster", "wallpaper_stripes", "wallpaper_pattern", "plaster", "brick"),
        "furniture": ("wood_planks", "fabric", "parquet", "marble", "metal_panel"),
        "ceiling": ("plaster",),
        "picture": ("wallpaper_pattern", "marble", "fabric", "floor_tiles"),
    },
    "office": {
        "floor": ("carpet", "concrete", "floor_tiles"),
        "wall": ("concrete", "brick", "metal_panel", "plaster"),
        "furniture": ("metal_panel", "wood_planks", "fabric", "concrete"),
        "ceiling": ("concrete",),
        "picture": ("wallpaper_stripes", "metal_panel", "marble"),
    },
}


class _Materials:
    """Per-house texture array and random material choice by role."""

    def __init__(self, family: str, rng: np.random.Generator, texture_px: int) -> None:
        pal = _PALETTES[family]
        self.roles: dict[str, list[int]] = {}
        kinds: list[str] = []
        for role, options in pal.items():
            n = 1 if role == "ceiling" else min(len(options) + 1, 4 if role != "furniture" else 5)
            chosen = [options[i % len(options)] for i in rng.permutation(max(n, len(options)))[:n]]
            self.roles[role] = list(range(len(kinds), len(kinds) + len(chosen)))
            kinds.extend(chosen)
        self.textures = make_texture_array(kinds, texture_px, rng)
        self.rng = rng

    def pick(self, role: str, scale_m: float | None = None) -> Material:
        layer = int(self.rng.choice(self.roles[role]))
        tint = tuple(float(v) for v in np.clip(1.0 - 0.25 * self.rng.random(3), 0, 1))
        scale = scale_m if scale_m is not None else float(self.rng.uniform(0.8, 1.6))
        return Material(layer=layer, tint=tint, scale_m=scale)


def generate_house(seed: int, cfg: HouseConfig, family: str = "apartment") -> House:
    """The procedural house of ``family`` for ``seed`` (deterministic)."""
    if family not in FAMILIES:
        raise ValueError(unknown_family(family))
    rng = np.random.default_rng([seed, FAMILIES.index(family)])
    office = family == "office"
    wall_h = cfg.wall_height_m + (0.4 if office else 0.0)
    t = cfg.wall_thickness_m
    # Side lengths skewed toward small houses (mean ~10 m at the defaults) so that episode lengths resemble
    # Gibson's (geodesic 1-30 m, mean ~6 m); the largest houses still reach max_size_m.
    side = cfg.min_size_m + (cfg.max_size_m - cfg.min_size_m) * rng.beta(1.6, 3.6)
    other = float(np.clip(side * rng.uniform(0.6, 1.3), cfg.min_size_m, cfg.max_size_m))
    bounds = Rect(0.0, 0.0, side, other) if rng.random() < 0.5 else Rect(0.0, 0.0, other, side)
    min_room = cfg.min_room_m * (1.5 if office else 1.0)
    rooms = _partition(bounds, rng, min_room, corridor_prob=0.8 if office else 0.45, office=office)
    doors = _connect(rooms, rng, cfg, t, office)
    mats = _Materials(family, rng, cfg.texture_px)
    parts: list[Part] = []
    ceiling = mats.pick("ceiling", 2.0)
    for room in rooms:
        parts.extend(_room_shell(room, mats, wall_h, t))
        parts.extend(_ceiling(room.rect, ceiling, wall_h, t))
    for door in doors:
        parts.extend(_door_frame(door, mats, t))
    for room in rooms:
        parts.extend(_furnish(room, mats, cfg, t, rng, office))
    mesh = with_textures(parts, mats.textures)
    return House(scene_id=scene_id(family, seed), family=family, seed=seed, mesh=mesh, rooms=rooms, doors=doors,
                 bounds=bounds)


# ------------------------------------------------------------------------------------------------- layout
def _partition(bounds: Rect, rng: np.random.Generator, min_room: float, corridor_prob: float,
               office: bool) -> list[Room]:
    """Binary space partition into rooms; big cells may be split by a corridor strip instead of a wall."""
    out: list[Room] = []
    stack = [(bounds, 0)]
    max_area = 45.0 if office else 32.0
    while stack:
        r, depth = stack.pop()
        splittable = [ax for ax, length in (("x", r.w), ("z", r.d)) if length >= 2 * min_room + 0.2]
        want = r.area > max_area or (r.area > 2.2 * min_room * min_room and rng.random() < 0.55)
        if not (splittable and want) or depth > 8:
            out.append(Room(r, "room"))
            continue
        if len(splittable) == 2:
            along_x = r.w > r.d if abs(r.w - r.d) > 0.5 else bool(rng.random() < 0.5)
        else:
            along_x = splittable[0] == "x"
        length = r.w if along_x else r.d
        corridor_w = rng.uniform(1.3, 2.0) if office else rng.uniform(1.1, 1.6)
        if length > 2 * min_room + corridor_w and min(r.w, r.d) > 5.0 and rng.random() < corridor_prob:
            a = rng.uniform(min_room, length - min_room - corridor_w)
            cuts = (a, a + corridor_w)
            pieces = _cut(r, along_x, cuts)
            stack.append((pieces[0], depth + 1))
            out.append(Room(pieces[1], "corridor"))
            stack.append((pieces[2], depth + 1))
        else:
            a = rng.uniform(min_room, length - min_room)
            for piece in _cut(r, along_x, (a,)):
                stack.append((piece, depth + 1))
    return out


def _cut(r: Rect, along_x: bool, cuts: tuple[float, ...]) -> list[Rect]:
    edges = [0.0, *cuts, r.w if along_x else r.d]
    if along_x:
        return [Rect(r.x0 + a, r.z0, r.x0 + b, r.z1) for a, b in zip(edges[:-1], edges[1:])]
    return [Rect(r.x0, r.z0 + a, r.x1, r.z0 + b) for a, b in zip(edges[:-1], edges[1:])]


def _shared_walls(rooms: list[Room]) -> list[tuple[int, int, str, float, float, float]]:
    """(i, j, axis, coord, a, b): the wall segments rooms i and j share (axis 'x': the wall lies at x = coord)."""
    out = []
    for i, ri in enumerate(rooms):
        for j in range(i + 1, len(rooms)):
            a, b = ri.rect, rooms[j].rect
            for axis, ca, cb in (("x", a.x1, b.x0), ("x", a.x0, b.x1), ("z", a.z1, b.z0), ("z", a.z0, b.z1)):
                if abs(ca - cb) > 1e-6:
                    continue
                lo, hi = (max(a.z0, b.z0), min(a.z1, b.z1)) if axis == "x" else (max(a.x0, b.x0), min(a.x1, b.x1))
                if hi - lo > 1e-6:
                    out.append((i, j, axis, ca, lo, hi))
    return out


def _connect(rooms: list[Room], rng: np.random.Generator, cfg: HouseConfig, t: float, office: bool) -> list[Door]:
    """Doorways along a random spanning tree of the room adjacency (every room reachable) plus extra loops."""
    walls = [w for w in _shared_walls(rooms) if w[5] - w[4] >= cfg.door_width_m[0] + 2 * t + 0.1]
    order = rng.permutation(len(walls))
    parent = list(range(len(rooms)))

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    doors = []
    for k in order:
        i, j, axis, coord, lo, hi = walls[k]
        joined = find(i) != find(j)
        corridor = "corridor" in (rooms[i].kind, rooms[j].kind)
        extra = cfg.extra_door_prob * (2.0 if corridor else 1.0)
        if not joined and rng.random() >= extra:
            continue
        parent[find(i)] = find(j)
        wide = cfg.door_width_m[1] + (0.4 if office else 0.0)
        width = float(min(rng.uniform(cfg.door_width_m[0], wide), hi - lo - 2 * t - 0.1))
        # Same draw as rng.uniform(start, stop), safe when rounding makes stop fall a hair below start.
        start = lo + t + 0.05
        a = float(start + max(0.0, hi - t - 0.05 - width - start) * rng.random())
        door = Door(axis, coord, a, a + width)
        doors.append(door)
        rooms[i].doors.append(door)
        rooms[j].doors.append(door)
    return doors


# -------------------------------------------------------------------------------------------- geometry
def _room_shell(room: Room, mats: _Materials, wall_h: float, t: float) -> list[Part]:
    """Floor and the four inner wall faces of a room (inset by half a wall), with doorway openings."""
    r = room.rect
    x0, z0, x1, z1 = r.x0 + t / 2, r.z0 + t / 2, r.x1 - t / 2, r.z1 - t / 2
    floor_mat = mats.pick("floor")
    wall_mat = mats.pick("wall")
    parts = [quad(np.array([(x0, 0, z1), (x1, 0, z1), (x1, 0, z0), (x0, 0, z0)]), floor_mat,
                  (np.array([1.0, 0, 0]), np.array([0, 0, 1.0])))]
    # Each side: (wall axis, inset coordinate, wall line, inward normal).
    sides = (("z", z0, r.z0, (0, 0, 1)), ("x", x1, r.x1, (-1, 0, 0)), ("z", z1, r.z1, (0, 0, -1)),
             ("x", x0, r.x0, (1, 0, 0)))
    for axis, coord, line, inward in sides:
        gaps = sorted((d.a, d.b) for d in room.doors if d.axis == axis and abs(d.coord - line) < 1e-6)
        lo, hi = (x0, x1) if axis == "z" else (z0, z1)
        pieces, cur = [], lo
        for a, b in gaps:
            pieces.append((cur, max(cur, a), 0.0, wall_h))
            pieces.append((a, b, DOOR_HEIGHT_M, wall_h))
            cur = b
        pieces.append((cur, hi, 0.0, wall_h))
        for a, b, y0, y1 in pieces:
            if b - a > 1e-4:
                parts.append(quad(_vertical_rect(axis, coord, a, b, y0, y1), wall_mat, facing=np.array(inward)))
    return parts


def _vertical_rect(axis: str, coord: float, a: float, b: float, y0: float, y1: float) -> np.ndarray:
    """Corners of a vertical rectangle on the line ``axis = coord`` spanning [a, b] x [y0, y1]."""
    if axis == "z":
        return np.array([(a, y0, coord), (b, y0, coord), (b, y1, coord), (a, y1, coord)])
    return np.array([(coord, y0, a), (coord, y0, b), (coord, y1, b), (coord, y1, a)])


def _ceiling(r: Rect, mat: Material, wall_h: float, t: float) -> list[Part]:
    x0, z0, x1, z1 = r.x0 + t / 2, r.z0 + t / 2, r.x1 - t / 2, r.z1 - t / 2
    return [quad(np.array([(x0, wall_h, z0), (x1, wall_h, z0), (x1, wall_h, z1), (x0, wall_h, z1)]), mat,
                 (np.array([1.0, 0, 0]), np.array([0, 0, 1.0])))]


def _door_frame(door: Door, mats: _Materials, t: float) -> list[Part]:
    """The floor strip, the two jambs and the head of a doorway through a wall of thickness t."""
    mat = mats.pick("furniture", 1.0)
    c, a, b = door.coord, door.a, door.b
    other = "z" if door.axis == "x" else "x"
    along = np.array([0.0, 0, 1]) if door.axis == "x" else np.array([1.0, 0, 0])
    # Jambs: faces across the wall thickness at both ends of the gap, looking into the gap.
    parts = [quad(_vertical_rect(other, a, c - t / 2, c + t / 2, 0.0, DOOR_HEIGHT_M), mat, facing=along),
             quad(_vertical_rect(other, b, c - t / 2, c + t / 2, 0.0, DOOR_HEIGHT_M), mat, facing=-along)]
    if door.axis == "x":
        rect = np.array([(c - t / 2, 0, a), (c + t / 2, 0, a), (c + t / 2, 0, b), (c - t / 2, 0, b)])
    else:
        rect = np.array([(a, 0, c - t / 2), (b, 0, c - t / 2), (b, 0, c + t / 2), (a, 0, c + t / 2)])
    up = np.array([0.0, 1, 0])
    plane_axes = (np.array([1.0, 0, 0]), np.array([0, 0, 1.0]))
    parts.append(quad(rect, mats.pick("floor"), plane_axes, facing=up))
    head = rect + np.array([0.0, DOOR_HEIGHT_M, 0.0])
    parts.append(quad(head, mat, plane_axes, facing=-up))
    return parts


# ------------------------------------------------------------------------------------------- furniture
# name: (width range, depth range, height range, against a wall?)
_APARTMENT_PIECES = {
    "wardrobe": ((0.8, 1.8), (0.5, 0.65), (1.8, 2.2), True),
    "bed": ((1.4, 2.0), (1.9, 2.1), (0.45, 0.6), True),
    "sofa": ((1.6, 2.4), (0.8, 0.95), (0.75, 0.9), True),
    "shelf": ((0.6, 1.4), (0.3, 0.45), (0.9, 2.0), True),
    "counter": ((1.2, 2.6), (0.6, 0.65), (0.9, 0.95), True),
    "dresser": ((0.8, 1.4), (0.45, 0.55), (0.8, 1.1), True),
    "table": ((0.8, 1.6), (0.7, 1.0), (0.72, 0.78), False),
    "armchair": ((0.7, 0.9), (0.7, 0.9), (0.8, 1.0), False),
    "island": ((1.0, 1.8), (0.7, 0.9), (0.9, 0.95), False),
}
_OFFICE_PIECES = {
    "cabinet": ((0.8, 1.2), (0.45, 0.6), (1.0, 1.9), True),
    "shelf": ((0.8, 1.6), (0.35, 0.45), (1.6, 2.1), True),
    "desk": ((1.2, 1.8), (0.7, 0.8), (0.72, 0.76), False),
    "partition": ((1.2, 2.4), (0.06, 0.08), (1.2, 1.6), False),
    "meeting_table": ((1.8, 3.0), (0.9, 1.2), (0.72, 0.76), False),
    "pillar": ((0.35, 0.5), (0.35, 0.5), (3.0, 3.0), False),
}


def _furnish(room: Room, mats: _Materials, cfg: HouseConfig, t: float, rng: np.random.Generator,
             office: bool) -> list[Part]:
    """Furniture against the walls, free-standing pieces and floor clutter, keeping doorway approaches clear."""
    r = room.rect
    inner = Rect(r.x0 + t / 2, r.z0 + t / 2, r.x1 - t / 2, r.z1 - t / 2)
    keep_out = [door_zone(d, t) for d in room.doors]
    placed: list[Rect] = []
    parts: list[Part] = []
    pieces = _OFFICE_PIECES if office else _APARTMENT_PIECES
    names = list(pieces)
    corridor = room.kind == "corridor"
    n_furniture = int(rng.poisson(cfg.furniture_per_m2 * inner.area * (0.25 if corridor else 1.0)))
    for _ in range(n_furniture):
        name = names[int(rng.integers(len(names)))]
        (w0, w1), (d0, d1), (h0, h1), wall = pieces[name]
        if corridor and not wall:
            continue
        w, d, h = rng.uniform(w0, w1), rng.uniform(d0, d1), rng.uniform(h0, h1)
        for _attempt in range(12):
            fp = place_footprint(inner, w, d, wall, rng)
            if fp is None:
                break
            if any(rects_overlap(fp, k, 0.0) for k in keep_out) or any(rects_overlap(fp, k, 0.35) for k in placed):
                continue
            placed.append(fp)
            parts.extend(_piece_mesh(name, fp, h, mats, rng))
            break
    n_clutter = int(rng.poisson(cfg.clutter_per_m2 * inner.area))
    for _ in range(n_clutter):
        s = rng.uniform(0.15, 0.45)
        for _attempt in range(8):
            fp = place_footprint(inner, s, s, bool(rng.random() < 0.5), rng)
            if fp is None:
                break
            if any(rects_overlap(fp, k, 0.0) for k in keep_out) or any(rects_overlap(fp, k, 0.05) for k in placed):
                continue
            placed.append(fp)
            h = rng.uniform(0.25, 0.7)
            mat = mats.pick("furniture")
            if rng.random() < 0.5:
                parts.append(box(np.array([fp.x0, 0, fp.z0]), np.array([fp.x1, h, fp.z1]), mat, skip=("-y",)))
            else:
                centre = np.array([(fp.x0 + fp.x1) / 2, (fp.z0 + fp.z1) / 2])
                parts.append(prism(centre, s / 2, 0.0, h, 8, mat))
            break
    parts.extend(_pictures(inner, room, mats, rng))
    return parts


def door_zone(door: Door, t: float) -> Rect:
    """Rectangle in front of and behind a doorway kept free of furniture (1.0 m deep each side)."""
    depth = 1.0 + t / 2
    if door.axis == "x":
        return Rect(door.coord - depth, door.a - 0.2, door.coord + depth, door.b + 0.2)
    return Rect(door.a - 0.2, door.coord - depth, door.b + 0.2, door.coord + depth)


def rects_overlap(a: Rect, b: Rect, margin: float) -> bool:
    return a.x0 < b.x1 + margin and b.x0 < a.x1 + margin and a.z0 < b.z1 + margin and b.z0 < a.z1 + margin


def place_footprint(inner: Rect, w: float, d: float, wall: bool, rng: np.random.Generator) -> Rect | None:
    """A footprint of width w (along the wall) and depth d, against a random wall or free in the room."""
    if wall:
        side = int(rng.integers(4))
        along = side in (0, 2)  # walls at z0 / z1 run along x
        span = inner.w if along else inner.d
        if w > span - 0.1:
            return None
        a = rng.uniform(0.05, span - w - 0.05)
        if side == 0:
            return Rect(inner.x0 + a, inner.z0, inner.x0 + a + w, inner.z0 + d)
        if side == 2:
            return Rect(inner.x0 + a, inner.z1 - d, inner.x0 + a + w, inner.z1)
        if side == 1:
            return Rect(inner.x1 - d, inner.z0 + a, inner.x1, inner.z0 + a + w)
        return Rect(inner.x0, inner.z0 + a, inner.x0 + d, inner.z0 + a + w)
    if rng.random() < 0.5:
        w, d = d, w
    if w > inner.w - 1.2 or d > inner.d - 1.2:
        return None
    x = rng.uniform(inner.x0 + 0.6, inner.x1 - 0.6 - w)
    z = rng.uniform(inner.z0 + 0.6, inner.z1 - 0.6 - d)
    return Rect(x, z, x + w, z + d)


def _piece_mesh(name: str, fp: Rect, h: float, mats: _Materials, rng: np.random.Generator) -> list[Part]:
    mat = mats.pick("furniture")
    lo, hi = np.array([fp.x0, 0.0, fp.z0]), np.array([fp.x1, h, fp.z1])
    if name in ("table", "desk", "meeting_table"):
        top = box(np.array([fp.x0, h - 0.04, fp.z0]), hi, mat)
        leg_mat = mats.pick("furniture")
        legs = []
        for x in (fp.x0 + 0.03, fp.x1 - 0.08):
            for z in (fp.z0 + 0.03, fp.z1 - 0.08):
                legs.append(box(np.array([x, 0.0, z]), np.array([x + 0.05, h - 0.04, z + 0.05]), leg_mat,
                                skip=("-y", "+y")))
        return [top, *legs]
    if name == "pillar":
        return [box(lo, hi, mat, skip=("-y", "+y"))]
    if name == "bed":
        frame = box(lo, np.array([fp.x1, 0.3, fp.z1]), mat, skip=("-y",))
        mattress = box(np.array([fp.x0 + 0.03, 0.3, fp.z0 + 0.03]), np.array([fp.x1 - 0.03, h, fp.z1 - 0.03]),
                       mats.pick("furniture"), skip=("-y",))
        return [frame, mattress]
    return [box(lo, hi, mat, skip=("-y",))]


def _pictures(inner: Rect, room: Room, mats: _Materials, rng: np.random.Generator) -> list[Part]:
    """Framed pictures and panels on the walls between 1.0 and 2.0 m (above the body, visible to the camera)."""
    parts = []
    for _ in range(int(rng.integers(0, 4))):
        side = int(rng.integers(4))
        w, h = rng.uniform(0.4, 1.2), rng.uniform(0.3, 0.8)
        y0 = rng.uniform(1.0, 1.9 - h) if h < 0.9 else 1.0
        along = side in (0, 2)
        span = inner.w if along else inner.d
        if w > span - 0.4:
            continue
        a = rng.uniform(0.2, span - w - 0.2)
        mat = mats.pick("picture", rng.uniform(0.3, 0.8))
        e = 0.01
        if side in (0, 2):
            z = inner.z0 + e if side == 0 else inner.z1 - e
            pts = _vertical_rect("z", z, inner.x0 + a, inner.x0 + a + w, y0, y0 + h)
            inward = (0, 0, 1) if side == 0 else (0, 0, -1)
        else:
            x = inner.x1 - e if side == 1 else inner.x0 + e
            pts = _vertical_rect("x", x, inner.z0 + a, inner.z0 + a + w, y0, y0 + h)
            inward = (-1, 0, 0) if side == 1 else (1, 0, 0)
        parts.append(quad(pts, mat, facing=np.array(inward)))
    return parts
