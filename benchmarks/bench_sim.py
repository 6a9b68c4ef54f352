"""Simulator throughput per preset (raw render FPS, single-env and vector-env steps/s); prints one JSON object.

    .venv/bin/python benchmarks/bench_sim.py --presets cpu,paper --steps 300 --repeats 3
"""

from __future__ import annotations

import argparse
import json

from mapless.config import PRESETS
from mapless.eval.bench_sim import bench_sim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="cpu,paper",
                        help=f"comma-separated presets among {', '.join(PRESETS)} (default: cpu,paper)")
    parser.add_argument("--steps", type=int, default=300, help="frames / env steps per timed run (default: 300)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per measurement (default: 3)")
    args = parser.parse_args()
    presets = tuple(args.presets.split(","))
    unknown = [name for name in presets if name not in PRESETS]
    if unknown:
        parser.error(f"unknown preset(s) {', '.join(unknown)}; expected among {', '.join(PRESETS)}")
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    print(json.dumps(bench_sim(presets, steps=args.steps, repeats=args.repeats), indent=2))


if __name__ == "__main__":
    main()
