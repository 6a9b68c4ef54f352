"""What the scene cache (``--scene-cache``, on by default) saves when an env enters a house.

A training env moves to a new house every ``episodes_per_scene`` episodes (~550 env steps at the cpu preset) and
then loads the scene (house generation, navigation grid) and builds its corner graph. For each of the first
``--houses`` train houses, side by side in one run: the load + graph build without a cache, the same into an
empty cache folder (build + write), and from the filled folder (read). Prints one JSON object of per-house
seconds and their medians, plus the cache file sizes::

    .venv/bin/python experiments/graph_cache.py --houses 8
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from mapless.config import get_preset
from mapless.scenes.catalog import load_scene, split_scene_ids


def _timed(sid: str, config, scene_cache: Path | None) -> float:
    start = time.perf_counter()
    load_scene(sid, config, scene_cache=scene_cache).navgrid.corner_graph()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--houses", type=int, default=8)
    parser.add_argument("--preset", default="cpu")
    args = parser.parse_args()
    config = get_preset(args.preset)
    rows = {"no_cache_s": [], "cold_cache_s": [], "warm_cache_s": []}
    with tempfile.TemporaryDirectory() as folder:
        cache = Path(folder)
        for sid in split_scene_ids("train", args.houses, config):
            rows["no_cache_s"].append(_timed(sid, config, None))
            rows["cold_cache_s"].append(_timed(sid, config, cache))
            rows["warm_cache_s"].append(_timed(sid, config, cache))
        sizes = [p.stat().st_size for p in cache.glob("graph-*.npz")]
    result = {"preset": args.preset, "houses": args.houses, "cache_file_mb_median": statistics.median(sizes) / 2**20}
    for key, values in rows.items():
        result[key] = {"runs": [round(v, 4) for v in values], "median": statistics.median(values)}
    result["saved_per_house_s"] = result["no_cache_s"]["median"] - result["warm_cache_s"]["median"]
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
