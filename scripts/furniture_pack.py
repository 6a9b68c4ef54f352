"""Build ``tests/data/furniture_cc0.npz``: the geometry of Sweet Home 3D's free furniture catalog (CC0 part).

The furnished test and benchmark houses (``mapless.bench.scenes``) are filled with real catalog furniture, the
kind of geometry a scanned or modelled house has: tens of thousands of triangles per piece, thin legs, curved
backs. This script reads the CC0 catalog of Debian's ``sweethome3d-furniture`` package
(``apt-get install sweethome3d-furniture``; BlendSwap-CC-0.sh3f, released under Creative Commons Zero) and keeps,
for every indoor piece that stands on the floor, its triangles scaled to the catalog's width x height x depth
and one colour. Vertices are stored as uint16 fractions of the piece's box (0.03 mm steps on a 2 m piece).

    .venv/bin/python scripts/furniture_pack.py [--catalog /usr/share/sweethome3d/furniture/BlendSwap-CC-0.sh3f]
"""

from __future__ import annotations

import argparse
import io
import re
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import trimesh

INDOOR = ("Bathroom", "Bedroom", "Kitchen", "Living room", "Office", "Miscellaneous")
EXCLUDE = ("Truck", "Shipping container", "Fence", "Pedestrian railing", "Child swing", "Wheelbarrow", "Motorbike",
           "Mixer", "Rigged fan", "Table fan", "Electric guitar", "Teddy bear", "Briefcase", "Knife stand", "Umbrella",
           "Orchids", "Extinguisher", "Speaker", "TV", "Radiator")
"""Not furniture that stands on a house's floor (vehicles, outdoor pieces), or small things that usually sit on
furniture."""
MAX_TRIANGLES = 24_000
"""Heavier pieces are left out to keep the pack a few MB; a house reaches 10^5-10^6 triangles with many pieces."""
MIN_SIDE_M = 0.25
"""Pieces whose footprint is smaller than this on both sides (cups, books) are left out: they are clutter
the height band rarely meets."""
MIN_HEIGHT_M = 0.3


def read_catalog(path: Path) -> tuple[dict[int, dict[str, str]], zipfile.ZipFile]:
    archive = zipfile.ZipFile(path)
    props: dict[int, dict[str, str]] = {}
    text = archive.read("PluginFurnitureCatalog.properties").decode("latin-1")
    for line in text.splitlines():
        m = re.match(r"^(\w+)#(\d+)=(.*)$", line.strip())
        if m:
            props.setdefault(int(m.group(2)), {})[m.group(1)] = m.group(3)
    return props, archive


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--catalog", type=Path, default=Path("/usr/share/sweethome3d/furniture/BlendSwap-CC-0.sh3f"))
    parser.add_argument("--out", type=Path, default=Path(__file__).parents[1] / "tests" / "data" / "furniture_cc0.npz")
    args = parser.parse_args()
    if not args.catalog.is_file():
        print(f"{args.catalog}: no such catalog (apt-get install sweethome3d-furniture)", file=sys.stderr)
        return 2
    props, archive = read_catalog(args.catalog)
    names, categories, sizes, colours, vert_parts, face_parts = [], [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        archive.extractall(tmp)
        for _, p in sorted(props.items()):
            size = np.array([float(p["width"]), float(p["height"]), float(p["depth"])]) / 100.0
            if (p["category"] not in INDOOR or p["name"] in EXCLUDE or float(p.get("elevation", "0")) > 0
                    or size[1] < MIN_HEIGHT_M or max(size[0], size[2]) < MIN_SIDE_M):
                continue
            scene = trimesh.load(Path(tmp) / p["model"].lstrip("/"), force="scene", process=False)
            meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
            if not meshes:
                continue
            mesh = trimesh.util.concatenate(meshes)
            if len(mesh.faces) > MAX_TRIANGLES:
                continue
            v = np.asarray(mesh.vertices, np.float64)
            if "modelRotation" in p:
                v = v @ np.array([float(x) for x in p["modelRotation"].split()]).reshape(3, 3).T
            lo, hi = v.min(axis=0), v.max(axis=0)
            frac = (v - lo) / np.maximum(hi - lo, 1e-12)
            rgb = []
            for g in meshes:
                c = getattr(g.visual, "main_color", None)
                if c is None:
                    c = g.visual.to_color().main_color
                rgb.append(np.asarray(c[:3], np.float64) / 255 * len(g.faces))
            names.append(p["name"])
            categories.append(p["category"])
            sizes.append(size)
            colours.append(np.sum(rgb, axis=0) / len(mesh.faces))
            vert_parts.append(np.round(frac * 65535).astype(np.uint16))
            face_parts.append(np.asarray(mesh.faces, np.uint32))
    vert_ptr = np.cumsum([0] + [len(v) for v in vert_parts])
    face_ptr = np.cumsum([0] + [len(f) for f in face_parts])
    buf = io.BytesIO()
    np.savez_compressed(buf, names=np.array(names), categories=np.array(categories),
                        sizes_m=np.array(sizes, np.float32), colours=np.array(colours, np.float32),
                        vertices=np.concatenate(vert_parts), faces=np.concatenate(face_parts),
                        vert_ptr=vert_ptr, face_ptr=face_ptr)
    args.out.write_bytes(buf.getvalue())
    print(f"{args.out}: {len(names)} pieces, {face_ptr[-1]} triangles, {len(buf.getvalue()) / 1e6:.1f} MB",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
