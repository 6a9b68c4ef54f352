"""Loading scene meshes: geometry and scene-graph transforms, the z-up flag, textures under the stated uv
convention, vertex colours, the .glb round trip, and one clear MeshError per unreadable file."""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh
from PIL import Image

from mapless.scenes import mesh_io
from mapless.scenes.mesh import SceneMesh
from mapless.scenes.mesh_io import MeshError, load_mesh, save_mesh_glb

RED, BLUE, GREEN, WHITE = (255, 0, 0), (0, 0, 255), (0, 255, 0), (255, 255, 255)


def quadrant_image(side: int = 64) -> np.ndarray:
    """(side, side, 3) uint8 image, row 0 at the top: red | blue above, green | white below."""
    img = np.empty((side, side, 3), np.uint8)
    h = side // 2
    img[:h, :h], img[:h, h:], img[h:, :h], img[h:, h:] = RED, BLUE, GREEN, WHITE
    return img


def textured_box(rng: np.random.Generator, image: np.ndarray) -> trimesh.Trimesh:
    """Unit box whose 8 vertices have uvs (trimesh convention, v up) inside the image quadrants, off the edges."""
    box = trimesh.creation.box()
    uv = rng.choice([0.1, 0.3, 0.7, 0.9], size=(len(box.vertices), 2))
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(image))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return box


def sample(mesh: SceneMesh, vertex: int) -> np.ndarray:
    """Texel of a vertex under the documented convention: textures[l][floor(v * S), floor(u * S)], repeating."""
    layer = int(mesh.layers[vertex])
    side = mesh.textures.shape[1]
    u, v = mesh.uvs[vertex]
    return mesh.textures[layer][int(np.floor(v * side)) % side, int(np.floor(u * side)) % side]


def translation(offset) -> np.ndarray:
    return trimesh.transformations.translation_matrix(offset)


def sorted_rows(a: np.ndarray) -> np.ndarray:
    """Rows in lexicographic order, to compare meshes whose loader reordered faces."""
    return a[np.lexsort(np.round(a, 6).T[::-1])]


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_textured_glb_applies_node_transform_and_samples_the_right_texel(tmp_path):
    rng = np.random.default_rng(0)
    image = quadrant_image()
    box = textured_box(rng, image)
    scene = trimesh.Scene()
    scene.add_geometry(box, transform=translation([1.0, 2.0, -3.0]))
    path = tmp_path / "box.glb"
    path.write_bytes(scene.export(file_type="glb"))

    mesh = load_mesh(path, texture_px=32)

    assert mesh.faces.shape == (12, 3) and mesh.faces.dtype == np.uint32
    np.testing.assert_allclose(mesh.vertices, box.vertices + [1.0, 2.0, -3.0], atol=1e-6)
    assert mesh.textures.shape == (1, 32, 32, 3)
    assert np.all(mesh.layers == 0)
    np.testing.assert_allclose(mesh.colors, 1.0)  # no baseColorFactor: white tint
    # trimesh's own sampler (v up from the image bottom) is the independent reference for the expected colour
    expected = trimesh.visual.color.uv_to_color(box.visual.uv, Image.fromarray(image))[:, :3]
    assert len({tuple(c) for c in expected}) > 1
    for v in range(len(mesh.vertices)):
        np.testing.assert_array_equal(sample(mesh, v), expected[v])


def test_jpeg_texture_decoded_at_reduced_scale_keeps_its_layout(tmp_path):
    rng = np.random.default_rng(11)
    buffer = io.BytesIO()
    Image.fromarray(quadrant_image(256)).save(buffer, format="JPEG", quality=95)
    jpeg = Image.open(io.BytesIO(buffer.getvalue()))
    box = textured_box(rng, quadrant_image())
    box.visual.material.baseColorTexture = jpeg
    path = tmp_path / "jpeg.glb"
    box.export(path)
    mesh = load_mesh(path, texture_px=32)
    assert mesh.textures.shape == (1, 32, 32, 3)
    expected = trimesh.visual.color.uv_to_color(box.visual.uv, Image.fromarray(quadrant_image()))[:, :3]
    for v in range(len(mesh.vertices)):
        assert np.abs(sample(mesh, v).astype(int) - expected[v]).max() < 40


def test_base_color_factor_is_the_tint(tmp_path):
    box = textured_box(np.random.default_rng(1), quadrant_image())
    box.visual.material.baseColorFactor = [255, 128, 0, 255]
    path = tmp_path / "tinted.glb"
    box.export(path)
    mesh = load_mesh(path, texture_px=16)
    np.testing.assert_allclose(mesh.colors, np.broadcast_to([1.0, 128 / 255, 0.0], (8, 3)), atol=1e-6)


def test_identical_images_share_one_layer(tmp_path):
    rng = np.random.default_rng(2)
    scene = trimesh.Scene()
    for x in range(3):  # three geometries, three PIL images with the same pixels, one other image
        scene.add_geometry(textured_box(rng, quadrant_image()), transform=translation([2.0 * x, 0, 0]))
    scene.add_geometry(textured_box(rng, quadrant_image()[::-1].copy()), transform=translation([0, 0, 5.0]))
    path = tmp_path / "four.glb"
    path.write_bytes(scene.export(file_type="glb"))
    mesh = load_mesh(path, texture_px=16)
    assert len(mesh.faces) == 48
    assert mesh.textures.shape[0] == 2
    assert set(np.unique(mesh.layers)) == {0.0, 1.0}


def test_layer_cap_shrinks_layers_and_drops_the_least_used_images(monkeypatch):
    monkeypatch.setattr(mesh_io, "MAX_LAYERS", 3)
    monkeypatch.setattr(mesh_io, "FULL_SIZE_LAYERS", 2)
    monkeypatch.setattr(mesh_io, "MIN_TEXTURE_PX", 8)
    images = [np.full((64, 64, 3), 40 * i, np.uint8) for i in range(5)]
    faces_used = [5, 1, 4, 2, 3]  # images 1 and 3 are used least
    parts = [
        mesh_io._Part(
            np.zeros((3, 3)), np.zeros((f, 3), np.int64), np.zeros((3, 2), np.float32), np.ones((3, 3), np.float32), i
        )
        for i, f in enumerate(faces_used)
    ]
    textures = mesh_io._assign_layers(parts, images, 64)
    # 3 layers of 64 px exceed 2 x 64^2 texels; 32 px fit
    assert textures.shape == (3, 32, 32, 3)
    assert [p.image for p in parts] == [0, -1, 1, -1, 2]
    np.testing.assert_array_equal(textures[:, 0, 0, 0], [0, 80, 160])
    np.testing.assert_allclose(parts[1].colors, 40 / 255, atol=1e-6)  # dropped image: tint x its mean colour
    np.testing.assert_allclose(parts[3].colors, 120 / 255, atol=1e-6)


def test_vertex_coloured_ply(tmp_path):
    rng = np.random.default_rng(3)
    sphere = trimesh.creation.icosphere(subdivisions=2)
    rgb = rng.integers(0, 256, size=(len(sphere.vertices), 3), dtype=np.uint8)
    rgba = np.hstack([rgb, np.full((len(rgb), 1), 255, np.uint8)])
    sphere.visual = trimesh.visual.ColorVisuals(sphere, vertex_colors=rgba)
    path = tmp_path / "sphere.ply"
    sphere.export(path)

    mesh = load_mesh(path)

    np.testing.assert_allclose(mesh.vertices, sphere.vertices, atol=1e-6)
    np.testing.assert_array_equal(mesh.faces, sphere.faces)
    np.testing.assert_allclose(mesh.colors, rgb / 255.0, atol=1e-6)
    assert np.all(mesh.layers == -1) and mesh.textures.shape[0] == 0


def test_face_coloured_ply_spreads_colours_to_corners(tmp_path):
    box = trimesh.creation.box()
    rgb = np.random.default_rng(4).integers(0, 256, size=(12, 3), dtype=np.uint8)
    box.visual = trimesh.visual.ColorVisuals(box, face_colors=np.hstack([rgb, np.full((12, 1), 255, np.uint8)]))
    path = tmp_path / "faces.ply"
    box.export(path)
    mesh = load_mesh(path)
    np.testing.assert_allclose(mesh.triangles, box.triangles, atol=1e-6)
    np.testing.assert_allclose(mesh.colors[mesh.faces], np.repeat(rgb[:, None] / 255.0, 3, axis=1), atol=1e-6)


def test_obj_plain_and_textured(tmp_path):
    plain = trimesh.creation.box(extents=[1.0, 2.0, 3.0])
    plain.export(tmp_path / "plain.obj")
    mesh = load_mesh(tmp_path / "plain.obj")
    assert len(mesh.faces) == 12
    np.testing.assert_allclose(
        sorted_rows(mesh.triangles.reshape(-1, 9)), sorted_rows(plain.triangles.reshape(-1, 9)), atol=1e-6
    )
    np.testing.assert_allclose(mesh.colors, mesh_io.DEFAULT_GREY)
    assert np.all(mesh.layers == -1)

    rng = np.random.default_rng(5)
    box = trimesh.creation.box()
    uv = rng.choice([0.1, 0.3, 0.7, 0.9], size=(8, 2))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(quadrant_image()))
    (tmp_path / "tex").mkdir()
    box.export(tmp_path / "tex" / "box.obj")
    mesh = load_mesh(tmp_path / "tex" / "box.obj", texture_px=32)
    assert mesh.textures.shape == (1, 32, 32, 3) and len(mesh.faces) == 12
    expected = trimesh.visual.color.uv_to_color(uv, Image.fromarray(quadrant_image()))[:, :3]
    for v in range(len(mesh.vertices)):  # match each loaded vertex to its source vertex by position
        source = int(np.argmin(np.linalg.norm(box.vertices - mesh.vertices[v], axis=1)))
        np.testing.assert_array_equal(sample(mesh, v), expected[source])


def test_z_up_flag_rotates_floor_into_xz_plane(tmp_path):
    # a z-up floor quad at height z = 0.5 facing up (+z), plus an off-axis point to pin the rotation
    vertices = np.array([[0.0, 0.0, 0.5], [2.0, 0.0, 0.5], [2.0, 3.0, 0.5], [0.0, 3.0, 0.5], [1.0, 4.0, 1.5]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [3, 2, 4]])
    path = tmp_path / "zup.ply"
    trimesh.Trimesh(vertices, faces, process=False).export(path)

    raw = load_mesh(path)
    np.testing.assert_allclose(raw.vertices, vertices, atol=1e-6)
    rotated = load_mesh(path, z_up=True)
    x, y, z = vertices.T
    np.testing.assert_allclose(rotated.vertices, np.stack([x, z, -y], axis=1), atol=1e-6)
    np.testing.assert_allclose(rotated.vertices[:4, 1], 0.5, atol=1e-6)  # floor height is now y
    np.testing.assert_allclose(face_normals(rotated.vertices, rotated.faces)[:2], [[0, 1, 0], [0, 1, 0]], atol=1e-6)


def test_mirroring_node_transform_keeps_faces_facing_out(tmp_path):
    box = trimesh.creation.box()
    scene = trimesh.Scene()
    scene.add_geometry(box, transform=np.diag([-1.0, 1.0, 1.0, 1.0]))
    path = tmp_path / "mirror.glb"
    path.write_bytes(scene.export(file_type="glb"))
    mesh = load_mesh(path)
    centroids = mesh.triangles.mean(axis=1)
    outward = np.einsum("ij,ij->i", face_normals(mesh.vertices, mesh.faces), centroids)
    assert np.all(outward > 0)


def three_part_mesh(rng: np.random.Generator) -> SceneMesh:
    """Untextured box, then a box on layer 0 and a box on layer 1, each tinted; vertices grouped in that order."""
    boxes = [trimesh.creation.box(transform=translation([2.0 * i, 0.5, 0])) for i in range(3)]
    n = len(boxes[0].vertices)
    textures = np.stack([quadrant_image(16), rng.integers(0, 256, size=(16, 16, 3), dtype=np.uint8)])
    return SceneMesh(
        vertices=np.concatenate([b.vertices for b in boxes]).astype(np.float32),
        faces=np.concatenate([b.faces + i * n for i, b in enumerate(boxes)]).astype(np.uint32),
        uvs=rng.random((3 * n, 2)).astype(np.float32),
        colors=rng.integers(0, 256, size=(3 * n, 3)).astype(np.float32) / 255.0,
        layers=np.repeat([-1.0, 0.0, 1.0], n).astype(np.float32),
        textures=textures,
    )


def test_save_glb_round_trip(tmp_path):
    mesh = three_part_mesh(np.random.default_rng(6))
    path = tmp_path / "house.glb"
    save_mesh_glb(mesh, path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["house.glb"]  # the temporary file is gone

    back = load_mesh(path, texture_px=16)

    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_array_equal(back.layers, mesh.layers)
    np.testing.assert_array_equal(back.textures, mesh.textures)
    textured = mesh.layers >= 0
    np.testing.assert_allclose(back.uvs[textured], mesh.uvs[textured], atol=1e-6)
    np.testing.assert_allclose(back.colors, mesh.colors, atol=0.5 / 255 + 1e-6)


def test_save_glb_rejects_empty_mesh(tmp_path):
    empty = SceneMesh(
        vertices=np.zeros((0, 3), np.float32),
        faces=np.zeros((0, 3), np.uint32),
        uvs=np.zeros((0, 2), np.float32),
        colors=np.zeros((0, 3), np.float32),
        layers=np.zeros(0, np.float32),
        textures=np.zeros((0, 4, 4, 3), np.uint8),
    )
    with pytest.raises(MeshError, match="empty.glb"):
        save_mesh_glb(empty, tmp_path / "empty.glb")


PLY_TRIANGLE_HEADER = (
    b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"
)


GLTF_MISSING_BUFFER = b'{"asset": {"version": "2.0"}, "buffers": [{"uri": "gone.bin", "byteLength": 4}]}'


def write_bytes(path, data: bytes):
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    "make, problem",
    [
        (lambda d: d / "missing.glb", "no such file"),
        (lambda d: write_bytes(d / "garbage.glb", np.random.default_rng(7).bytes(512)), "not a readable mesh"),
        (lambda d: write_bytes(d / "garbage.obj", np.random.default_rng(8).bytes(512)), ""),
        (lambda d: write_bytes(d / "cut.gltf", b'{"asset": {"version": "2.0"}, "meshes": ['), "invalid glTF JSON"),
        (lambda d: write_bytes(d / "nobuffer.gltf", GLTF_MISSING_BUFFER), "not a readable mesh"),
        (lambda d: write_bytes(d / "points.xyz", b"0 0 0\n1 0 0\n0 1 0\n"), "unsupported mesh format"),
        (lambda d: d / "points.ply", "no triangles"),
        (lambda d: write_bytes(d / "badindex.ply", PLY_TRIANGLE_HEADER + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n"), "beyond"),
        (lambda d: write_bytes(d / "nan.ply", PLY_TRIANGLE_HEADER + b"0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n"), "non-finite"),
    ],
)
def test_bad_files_raise_one_mesh_error_naming_the_file(tmp_path, make, problem):
    trimesh.PointCloud(np.random.default_rng(9).random((20, 3))).export(tmp_path / "points.ply")
    path = make(tmp_path)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    message = str(info.value)
    assert path.name in message and problem in message
    assert "\n" not in message


def test_truncated_glb_and_corrupt_texture_raise_mesh_error(tmp_path):
    box = textured_box(np.random.default_rng(10), quadrant_image())
    data = trimesh.Scene(box).export(file_type="glb")
    truncated = write_bytes(tmp_path / "cut.glb", data[: len(data) // 2])
    with pytest.raises(MeshError, match="cut.glb"):
        load_mesh(truncated)
    png = data.find(b"\x89PNG")
    assert png > 0
    broken = bytearray(data)
    broken[png + 40 : png + 200] = bytes(160)  # zero the image's pixel data, keep the container intact
    corrupt = write_bytes(tmp_path / "badtex.glb", bytes(broken))
    try:
        mesh = load_mesh(corrupt)
    except MeshError as err:
        assert "badtex.glb" in str(err)
    else:  # trimesh may drop an undecodable image itself; then the box must still load, untextured
        assert len(mesh.faces) == 12
