"""VO training throughput: static shards and online data pipelines vs in-memory tensors; prints one JSON object.

    .venv/bin/python benchmarks/bench_vo.py --preset cpu --steps 20 --repeats 3 --workers 2
"""

from __future__ import annotations

import argparse
import json

from mapless.config import PRESETS
from mapless.eval.bench_vo import bench_vo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu", choices=tuple(PRESETS), help="preset (default: cpu)")
    parser.add_argument("--data", default=None, help="folder with a collected train/ split (default: collect one)")
    parser.add_argument("--steps", type=int, default=20, help="training steps per timed run (default: 20)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per mode (default: 3)")
    parser.add_argument("--workers", type=int, default=2, help="DataLoader workers (default: 2)")
    args = parser.parse_args()
    if args.steps < 1 or args.repeats < 1 or args.workers < 0:
        parser.error("--steps and --repeats must be >= 1, --workers >= 0")
    print(json.dumps(bench_vo(args.preset, args.data, steps=args.steps, repeats=args.repeats,
                              num_workers=args.workers), indent=2))


if __name__ == "__main__":
    main()
