"""Read real scene meshes into a ``SceneMesh`` and write one back to a ``.glb`` file.

Formats: ``.glb`` and ``.gltf`` (Habitat's Gibson, Matterport3D and HM3D scenes), ``.obj`` (with its ``.mtl`` and
images next to it) and ``.ply``, all read by trimesh. Every node of the scene graph is baked into world
coordinates with its transform; points, lines and empty geometry are dropped, so a file must hold triangles.

Frame: mapless's world is y up (``mapless.geometry``). Habitat's ``.glb`` scenes are already y up and load
unchanged (the default). ``z_up=True`` is for raw scans and CAD/Blender exports in the z-up convention: it maps
(x, y, z) -> (x, z, -y), a rotation of -90 degrees about x, so the file's floor (x-y plane) becomes the x-z plane.

Materials, per geometry, first match wins:

1. a base-colour image (glTF ``baseColorTexture`` or an OBJ ``map_Kd``) and texture coordinates: the image becomes
   a layer of the shared texture array; tint = glTF ``baseColorFactor`` times glTF ``COLOR_0`` where present, else
   white (an OBJ's ``Kd`` is ignored, as ``map_Kd`` replaces it);
2. vertex colours (a ``.ply``'s red/green/blue, glTF ``COLOR_0``): tint, layer -1; face colours are spread to
   their three corners (those faces get vertices of their own);
3. otherwise the material colour (``baseColorFactor`` or ``Kd``) or grey ``DEFAULT_GREY``, layer -1.

Colours are taken as stored, scaled to [0, 1]; no sRGB/linear conversion is applied.

Texture array: every image is converted to RGB (alpha dropped) and resized to ``texture_px`` x ``texture_px``;
images with identical resized pixels share one layer, numbered in order of first use. Up to ``FULL_SIZE_LAYERS``
distinct images keep ``texture_px``; with more, the side is halved (not below ``MIN_TEXTURE_PX``) until the array
holds at most ``FULL_SIZE_LAYERS * texture_px**2`` texels per channel. At most ``MAX_LAYERS`` layers are kept (the
least guaranteed ``GL_MAX_ARRAY_TEXTURE_LAYERS`` of OpenGL 3.3); the images used by the fewest faces beyond that
become untextured, their tint multiplied by the image's mean colour.

Texture convention (glTF's): ``uvs`` have their origin at the **top-left** of the image, u to the right and v
**down**, and ``textures[l][row, col]`` stores the image with row 0 at its **top**. So the texel of (u, v) is
``textures[l][floor(frac(v) * S), floor(frac(u) * S)]``. Uploaded to OpenGL with row 0 first (row 0 is then
t = 0), ``texture(sampler, vec3(uv, layer))`` samples it directly: no flip in the shader or the upload.
(trimesh itself keeps the OBJ/OpenGL convention, v up from the bottom row; loading stores v as ``1 - v_trimesh``.)
"""

from __future__ import annotations

import hashlib
import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image

from mapless.atomic import atomic_write_bytes
from mapless.errors import MaplessError
from mapless.scenes.mesh import SceneMesh

if TYPE_CHECKING:  # trimesh (~0.8 s to import, with scipy and networkx) loads only when a mesh file is read or written
    import trimesh

SUPPORTED_SUFFIXES = (".glb", ".gltf", ".obj", ".ply")
MAX_LAYERS = 256
"""Most texture layers kept: OpenGL 3.3 guarantees GL_MAX_ARRAY_TEXTURE_LAYERS >= 256."""
FULL_SIZE_LAYERS = 64
"""Up to this many distinct images keep ``texture_px``; more shrink every layer to stay in that many texels."""
MIN_TEXTURE_PX = 32
"""Smallest side the layer shrinking goes down to."""
DEFAULT_GREY = 0.7
"""Tint of geometry with neither texture, vertex colours nor material colour."""

_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
# What trimesh, its parsers and PIL raise on unreadable input (JSONDecodeError and UnicodeDecodeError are
# ValueErrors, PIL's UnidentifiedImageError and a missing .gltf buffer are OSErrors).
_READ_ERRORS = (ValueError, KeyError, IndexError, TypeError, OSError, EOFError, NotImplementedError, struct.error)


class MeshError(MaplessError):
    """A mesh file that cannot be loaded or saved; the message names the file and the problem."""


@dataclass
class _Part:
    """One geometry instance baked into the world, before texture layers are assigned."""

    vertices: np.ndarray  # (N, 3) float64 world
    faces: np.ndarray  # (F, 3) int64
    uvs: np.ndarray  # (N, 2) float32, glTF convention (v down)
    colors: np.ndarray  # (N, 3) float32 tint
    image: int  # index into the distinct images, -1 when untextured


def load_mesh(path: str | Path, *, z_up: bool = False, texture_px: int = 512) -> SceneMesh:
    """Load a ``.glb``/``.gltf``/``.obj``/``.ply`` scene as one y-up ``SceneMesh`` (see the module docstring).

    ``z_up``: the file is z up (raw scans, CAD exports); rotate (x, y, z) -> (x, z, -y). ``texture_px``: side of
    the square texture layers. Raises ``MeshError`` for a missing, unsupported, unreadable or triangle-less file.
    """
    path = Path(path)
    if texture_px < 1:
        raise ValueError(f"texture_px must be >= 1, got {texture_px}")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise MeshError(f"{path}: unsupported mesh format {path.suffix!r} (supported: {', '.join(SUPPORTED_SUFFIXES)})")
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    if path.suffix.lower() == ".gltf":  # trimesh reports bad JSON as a missing file; say what it is
        try:
            json.loads(path.read_bytes())
        except (ValueError, OSError) as err:
            raise MeshError(f"{path}: not a readable mesh (invalid glTF JSON: {err})") from err
    import trimesh

    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        parts, images = _collect_parts(scene, z_up=z_up, texture_px=texture_px)
    except ImportError as err:
        raise MeshError(f"{path}: trimesh needs an optional package to read this file ({err})") from err
    except _READ_ERRORS as err:
        raise MeshError(f"{path}: not a readable mesh ({type(err).__name__}: {err})") from err
    if not parts:
        raise MeshError(f"{path}: the file holds no triangles")
    textures = _assign_layers(parts, images, texture_px)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return SceneMesh(
        vertices=np.concatenate([p.vertices for p in parts]).astype(np.float32),
        faces=np.concatenate([p.faces + o for p, o in zip(parts, offsets)]).astype(np.uint32),
        uvs=np.concatenate([p.uvs for p in parts]).astype(np.float32),
        colors=np.concatenate([p.colors for p in parts]).astype(np.float32),
        layers=np.concatenate([np.full(len(p.vertices), p.image, np.float32) for p in parts]),
        textures=textures,
    )


def _collect_parts(scene: trimesh.Scene, *, z_up: bool, texture_px: int) -> tuple[list[_Part], list[np.ndarray]]:
    """Bake every triangle geometry of ``scene`` into world parts; images come back resized and de-duplicated."""
    import trimesh

    images: list[np.ndarray] = []
    by_id: dict[int, tuple[Image.Image, int]] = {}  # id(image) -> (the image, kept alive so ids stay unique; index)
    by_hash: dict[bytes, int] = {}
    parts = []
    # the file's order of meshes (trimesh's node order is a traversal order), then each mesh's instances
    instances = [(g, node) for g in scene.geometry for node in scene.graph.geometry_nodes.get(g, [])]
    for name, node in instances:
        geometry = scene.geometry[name]
        if not isinstance(geometry, trimesh.Trimesh) or len(geometry.faces) == 0:
            continue
        transform, _ = scene.graph[node]
        matrix = np.asarray(transform, dtype=np.float64)
        if z_up:
            matrix = _Z_UP_TO_Y_UP @ matrix
        vertices = np.asarray(geometry.vertices, dtype=np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
        faces = np.asarray(geometry.faces, dtype=np.int64)
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError(f"geometry {name!r} has face indices beyond its {len(vertices)} vertices")
        if not np.isfinite(vertices).all():
            raise ValueError(f"geometry {name!r} has non-finite vertex positions")
        if np.linalg.det(matrix[:3, :3]) < 0:  # a mirroring transform turns the winding around
            faces = faces[:, ::-1]
        uvs, colors, image, face_colors = _material(geometry.visual, len(vertices))
        if face_colors is not None:  # give every face its own corners so each can carry the face colour
            vertices, uvs = vertices[faces.ravel()], uvs[faces.ravel()]
            colors = np.repeat(face_colors, 3, axis=0)
            faces = np.arange(3 * len(faces), dtype=np.int64).reshape(-1, 3)
        index = -1
        if image is not None:
            _, index = by_id.get(id(image), (image, -1))
            if index < 0:
                pixels = _resize_rgb(image, texture_px)
                key = hashlib.blake2b(pixels.tobytes(), digest_size=16).digest()
                index = by_hash.setdefault(key, len(images))
                if index == len(images):
                    images.append(pixels)
                by_id[id(image)] = (image, index)
        parts.append(_Part(vertices, faces, uvs, colors, index))
    return parts, images


def _material(visual, n: int) -> tuple[np.ndarray, np.ndarray, Image.Image | None, np.ndarray | None]:
    """(uvs (n, 2) glTF convention, tint (n, 3), texture image or None, per-face colours (F, 3) or None)."""
    import trimesh

    uvs = np.zeros((n, 2), np.float32)
    if isinstance(visual, trimesh.visual.TextureVisuals):
        material = visual.material
        if isinstance(material, trimesh.visual.material.PBRMaterial):
            image, factor = material.baseColorTexture, material.baseColorFactor
        elif isinstance(material, trimesh.visual.material.SimpleMaterial):  # an OBJ's map_Kd replaces its Kd
            image = material.image
            factor = material.diffuse if image is None else None
        else:
            image, factor = None, None
        has_uv = visual.uv is not None and len(visual.uv) == n
        if has_uv:
            uv = np.asarray(visual.uv, dtype=np.float64)[:, :2]
            uvs = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1).astype(np.float32)
        if isinstance(image, np.ndarray):
            image = Image.fromarray(image)
        if not has_uv:
            image = None
        default = 1.0 if image is not None else DEFAULT_GREY
        tint = _unit_colors(factor)[:3] if factor is not None else np.full(3, default, np.float32)
        colors = np.broadcast_to(tint, (n, 3)).astype(np.float32)
        vertex_color = visual.vertex_attributes.get("color") if hasattr(visual, "vertex_attributes") else None
        if vertex_color is not None and len(vertex_color) == n:
            colors = colors * _unit_colors(vertex_color)[:, :3]
        return uvs, colors, image, None
    if isinstance(visual, trimesh.visual.ColorVisuals):
        if visual.kind == "vertex":
            return uvs, _unit_colors(visual.vertex_colors)[:, :3], None, None
        if visual.kind == "face":
            return uvs, np.full((n, 3), DEFAULT_GREY, np.float32), None, _unit_colors(visual.face_colors)[:, :3]
    return uvs, np.full((n, 3), DEFAULT_GREY, np.float32), None, None


def _unit_colors(values) -> np.ndarray:
    """Colours scaled to float32 [0, 1] from unsigned-integer or float storage."""
    values = np.asarray(values)
    if np.issubdtype(values.dtype, np.integer):
        return (values / np.iinfo(values.dtype).max).astype(np.float32)
    return np.clip(values, 0.0, 1.0).astype(np.float32)


def _resize_rgb(image: Image.Image, side: int) -> np.ndarray:
    """(side, side, 3) uint8, row 0 = top of the image."""
    image.draft("RGB", (side, side))  # a JPEG not yet decoded decodes at 1/2, 1/4 or 1/8 scale if still >= side
    rgb = image if image.mode == "RGB" else image.convert("RGB")
    if rgb.size != (side, side):
        rgb = rgb.resize((side, side), Image.Resampling.BILINEAR, reducing_gap=3.0)
    return np.asarray(rgb, dtype=np.uint8)


def _assign_layers(parts: list[_Part], images: list[np.ndarray], texture_px: int) -> np.ndarray:
    """Cap and shrink the distinct images into the (L, S, S, 3) array; renumber ``part.image`` as layers."""
    faces_per_image = np.zeros(len(images), np.int64)
    for part in parts:
        if part.image >= 0:
            faces_per_image[part.image] += len(part.faces)
    kept = np.sort(np.argsort(-faces_per_image, kind="stable")[:MAX_LAYERS])
    layer_of = np.full(len(images), -1, np.int64)
    layer_of[kept] = np.arange(len(kept))
    for part in parts:
        if part.image >= 0 and layer_of[part.image] < 0:
            part.colors = part.colors * (images[part.image].reshape(-1, 3).mean(axis=0) / 255.0).astype(np.float32)
        part.image = int(layer_of[part.image]) if part.image >= 0 else -1
    side = texture_px
    while len(kept) * side**2 > FULL_SIZE_LAYERS * texture_px**2 and side // 2 >= MIN_TEXTURE_PX:
        side //= 2
    if side == texture_px:
        layers = [images[i] for i in kept]
    else:
        layers = [_resize_rgb(Image.fromarray(images[i]), side) for i in kept]
    return np.stack(layers) if layers else np.zeros((0, side, side, 3), np.uint8)


def save_mesh_glb(mesh: SceneMesh, path: str | Path) -> None:
    """Write ``mesh`` to a binary glTF file, atomically: one primitive per texture layer plus one untextured.

    Each face takes the layer of its first corner. Textures go in as PNG base-colour images, tints as ``COLOR_0``
    (omitted on a textured primitive whose tint is all white), so ``load_mesh`` reads the same mesh back, tints
    quantized to 1/255.
    """
    path = Path(path)
    if len(mesh.faces) == 0:
        raise MeshError(f"{path}: cannot save a mesh with no faces")
    import trimesh

    faces = mesh.faces.astype(np.int64)
    face_layer = mesh.layers[faces[:, 0]].astype(np.int64)
    scene = trimesh.Scene()
    for layer in np.unique(face_layer):
        used, inverse = np.unique(faces[face_layer == layer], return_inverse=True)
        rgba = np.full((len(used), 4), 255, np.uint8)
        rgba[:, :3] = np.round(np.clip(mesh.colors[used], 0.0, 1.0) * 255.0).astype(np.uint8)
        if layer < 0:
            visual = trimesh.visual.ColorVisuals(vertex_colors=rgba)
        else:
            uv = mesh.uvs[used].astype(np.float64)
            material = trimesh.visual.material.PBRMaterial(
                baseColorTexture=Image.fromarray(mesh.textures[layer]), baseColorFactor=[255, 255, 255, 255]
            )
            visual = trimesh.visual.TextureVisuals(uv=np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1), material=material)
            if (rgba[:, :3] < 255).any():
                visual.vertex_attributes["color"] = rgba
        part = trimesh.Trimesh(
            vertices=mesh.vertices[used].astype(np.float64),
            faces=inverse.reshape(-1, 3),
            visual=visual,
            process=False,
        )
        scene.add_geometry(part, geom_name=f"layer_{layer}" if layer >= 0 else "untextured")
    data = scene.export(file_type="glb")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_write_bytes(path, data)
    except OSError as err:
        raise MeshError(f"{path}: cannot write the mesh ({err})") from err
