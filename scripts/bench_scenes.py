"""Write the real-looking meshes ``mapless scenes bench`` is measured on (deterministic; a few seconds).

    .venv/bin/python scripts/bench_scenes.py --out outputs/bench_scenes
    .venv/bin/mapless scenes bench outputs/bench_scenes/*.glb --json

* ``furnished_0.glb``, ``furnished_3.glb``: procedural apartments (seeds 0 and 3) of 90-140 m^2 furnished with
  40 pieces of Sweet Home 3D's CC0 catalog (``tests/data/furniture_cc0.npz``, from ``scripts/furniture_pack.py``), more
  until the mesh has 300k triangles;
* ``scan_0.glb``: ``furnished_0`` made scan-like (``mapless.bench.scenes.scan_like``): ~1M triangles, 3 mm of
  vertex noise, holes, duplicate and degenerate faces.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mapless.bench.scenes import FurniturePack, furnished_house, scan_like
from mapless.scenes.mesh_io import save_mesh_glb

PACK = Path(__file__).parents[1] / "tests" / "data" / "furniture_cc0.npz"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/bench_scenes"))
    parser.add_argument("--pieces", type=int, default=40)
    parser.add_argument("--scan-triangles", type=int, default=1_000_000)
    args = parser.parse_args()
    pack = FurniturePack.load(PACK)
    for seed in (0, 3):
        mesh = furnished_house(seed, pack, pieces=args.pieces, min_triangles=300_000)
        save_mesh_glb(mesh, args.out / f"furnished_{seed}.glb")
        print(f"{args.out / f'furnished_{seed}.glb'}: {len(mesh.faces):,} triangles", file=sys.stderr)
        if seed == 0:
            scan = scan_like(mesh, args.scan_triangles)
            save_mesh_glb(scan, args.out / "scan_0.glb")
            print(f"{args.out / 'scan_0.glb'}: {len(scan.faces):,} triangles", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
