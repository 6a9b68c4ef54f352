"""Mesh primitives for procedural scenes: textured quads and boxes with world-scale texture coordinates and
baked directional shading (so faces of one material differ in brightness by orientation, as under room light)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapless.scenes.mesh import SceneMesh

_LIGHT = np.array([0.35, 0.85, 0.4]) / np.linalg.norm([0.35, 0.85, 0.4])


@dataclass
class Part:
    """Geometry of a primitive, the fields of ``SceneMesh`` without its texture array."""

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    colors: np.ndarray
    layers: np.ndarray


def join(parts: list[Part]) -> Part:
    """Concatenate parts into one, re-indexing faces."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return Part(
        vertices=np.concatenate([p.vertices for p in parts]).astype(np.float32),
        faces=np.concatenate([p.faces + o for p, o in zip(parts, offsets)]).astype(np.uint32),
        uvs=np.concatenate([p.uvs for p in parts]).astype(np.float32),
        colors=np.concatenate([p.colors for p in parts]).astype(np.float32),
        layers=np.concatenate([p.layers for p in parts]).astype(np.float32),
    )


def with_textures(parts: list[Part], textures: np.ndarray) -> SceneMesh:
    """Join primitives into one scene mesh over a (L, S, S, 3) uint8 texture array."""
    p = join(parts)
    return SceneMesh(vertices=p.vertices, faces=p.faces, uvs=p.uvs, colors=p.colors, layers=p.layers,
                     textures=textures)


@dataclass(frozen=True)
class Material:
    """Texture layer (-1: none), RGB tint in [0, 1], and metres per texture repeat."""

    layer: int
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    scale_m: float = 1.0


def shade(normal: np.ndarray) -> float:
    """Baked lighting factor of a face with unit ``normal``: ambient plus a soft directional term."""
    n = np.asarray(normal, dtype=np.float64)
    return float(0.62 + 0.38 * max(0.0, float(n @ _LIGHT)) + 0.06 * n[1])


def quad(
    corners: np.ndarray,
    material: Material,
    uv_axes: tuple[np.ndarray, np.ndarray] | None = None,
    facing: np.ndarray | None = None,
) -> Part:
    """A planar quad from four corners (4, 3) in counter-clockwise order seen from the visible side; with
    ``facing`` (a direction toward the viewer) the order is reversed where needed, so any cyclic order works.

    Texture coordinates are the corners' coordinates along ``uv_axes`` (two world directions; by default the first
    edge and the in-plane perpendicular) divided by the material's ``scale_m``, so textures keep their world size.
    """
    p = np.asarray(corners, dtype=np.float64)
    n = np.cross(p[1] - p[0], p[3] - p[0])
    if facing is not None and float(n @ np.asarray(facing, dtype=np.float64)) < 0:
        p = p[::-1].copy()
        n = -n
    e1 = p[1] - p[0]
    n /= np.linalg.norm(n)
    if uv_axes is None:
        u_ax = e1 / np.linalg.norm(e1)
        v_ax = np.cross(n, u_ax)
    else:
        u_ax, v_ax = uv_axes
    uv = np.stack([p @ u_ax, p @ v_ax], axis=1) / material.scale_m
    color = np.clip(np.asarray(material.tint) * shade(n), 0.0, 1.0)
    return Part(
        vertices=p.astype(np.float32),
        faces=np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
        uvs=uv.astype(np.float32),
        colors=np.tile(color, (4, 1)).astype(np.float32),
        layers=np.full(4, material.layer, dtype=np.float32),
    )


def box(lo: np.ndarray, hi: np.ndarray, material: Material, skip: tuple[str, ...] = ()) -> Part:
    """Axis-aligned box between corners ``lo`` and ``hi`` with outward faces; ``skip`` names faces to omit
    ('+x', '-x', '+y', '-y', '+z', '-z'), e.g. the hidden bottom of furniture standing on the floor."""
    x0, y0, z0 = (float(v) for v in lo)
    x1, y1, z1 = (float(v) for v in hi)
    faces = {
        "+y": [(x0, y1, z1), (x1, y1, z1), (x1, y1, z0), (x0, y1, z0)],
        "-y": [(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)],
        "+x": [(x1, y0, z1), (x1, y0, z0), (x1, y1, z0), (x1, y1, z1)],
        "-x": [(x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0)],
        "+z": [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],
        "-z": [(x1, y0, z0), (x0, y0, z0), (x0, y1, z0), (x1, y1, z0)],
    }
    parts = [quad(np.array(c), material) for name, c in faces.items() if name not in skip]
    return join(parts)


def prism(center: np.ndarray, radius: float, y0: float, y1: float, sides: int, material: Material) -> Part:
    """Upright regular prism (a cylinder approximation: vases, bins, pillars) with a top cap."""
    cx, cz = float(center[0]), float(center[1])
    ang = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    ring = np.stack([cx + radius * np.cos(ang), cz - radius * np.sin(ang)], axis=1)  # counter-clockwise from +y
    parts = []
    for i in range(sides):
        (ax, az), (bx, bz) = ring[i], ring[(i + 1) % sides]
        parts.append(quad(np.array([(ax, y0, az), (bx, y0, bz), (bx, y1, bz), (ax, y1, az)]), material))
    top = np.column_stack([ring[:, 0], np.full(sides, y1), ring[:, 1]])
    cap_faces = np.array([[0, i, i + 1] for i in range(1, sides - 1)], dtype=np.uint32)
    uv = top[:, [0, 2]] / material.scale_m
    color = np.clip(np.asarray(material.tint) * shade(np.array([0.0, 1.0, 0.0])), 0, 1)
    parts.append(
        Part(
            vertices=top.astype(np.float32),
            faces=cap_faces,
            uvs=uv.astype(np.float32),
            colors=np.tile(color, (sides, 1)).astype(np.float32),
            layers=np.full(sides, material.layer, dtype=np.float32),
            )
    )
    return join(parts)

