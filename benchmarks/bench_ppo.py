"""PPO training env-steps/s vs the bare vector env's, in one run; prints one JSON object.

    .venv/bin/python benchmarks/bench_ppo.py --preset cpu --updates 6 --repeats 3
"""

from __future__ import annotations

import argparse
import json

from mapless.config import PRESETS
from mapless.eval.bench_ppo import bench_ppo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu", choices=tuple(PRESETS), help="preset (default: cpu)")
    parser.add_argument("--updates", type=int, default=6, help="timed PPO updates (default: 6)")
    parser.add_argument("--repeats", type=int, default=3, help="timed vector-env runs (default: 3)")
    args = parser.parse_args()
    if args.updates < 2 or args.repeats < 1:
        parser.error("--updates must be >= 2 and --repeats >= 1")
    print(json.dumps(bench_ppo(args.preset, args.updates, args.repeats), indent=2))


if __name__ == "__main__":
    main()
