"""PointNav measures (HL ``habitat/tasks/nav/nav.py``; HABITAT_FACTS section 4) and their aggregation.

Per episode, with d0 the geodesic distance from the start at reset, p the path length (sum of the straight
distances between consecutive positions) and d_T the final geodesic distance:

* Success = 1 iff STOP was called with d_T < success distance (0.36 m);
* SPL = Success * d0 / max(d0, p);
* SoftSPL = max(0, 1 - d_T / d0) * d0 / max(d0, p) (no STOP needed).
"""

from __future__ import annotations

import math

import numpy as np


def success(stop_called: bool, distance_to_goal: float, success_distance: float) -> float:
    """1.0 iff STOP was called strictly within ``success_distance`` (geodesic) of the goal."""
    return 1.0 if stop_called and distance_to_goal < success_distance else 0.0


def spl(is_success: float, start_distance: float, path_length: float) -> float:
    """Success weighted by (normalized inverse) path length."""
    if not is_success:
        return 0.0
    return start_distance / max(start_distance, path_length) if start_distance > 0 else 1.0


def soft_spl(distance_to_goal: float, start_distance: float, path_length: float) -> float:
    """Habitat's SoftSPL: progress toward the goal weighted by path efficiency."""
    if start_distance <= 0:
        return 1.0
    progress = max(0.0, 1.0 - distance_to_goal / start_distance)
    return progress * start_distance / max(start_distance, path_length)


def mean_ci95(values: list[float] | np.ndarray) -> dict[str, float]:
    """Mean with a 95 % interval: the normal approximation (mean +- 1.96 sd / sqrt(n)) for continuous values,
    and the Wilson score interval when every value is 0 or 1 (success rates)."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return {"mean": math.nan, "ci95_low": math.nan, "ci95_high": math.nan, "n": 0}
    mean = float(x.mean())
    if np.all((x == 0) | (x == 1)):
        z = 1.959963984540054
        denom = 1 + z * z / n
        centre = (mean + z * z / (2 * n)) / denom
        half = z * math.sqrt(mean * (1 - mean) / n + z * z / (4 * n * n)) / denom
        lo, hi = centre - half, centre + half
    else:
        half = 1.959963984540054 * float(x.std(ddof=1)) / math.sqrt(n) if n > 1 else 0.0
        lo, hi = mean - half, mean + half
    return {"mean": mean, "ci95_low": float(lo), "ci95_high": float(hi), "n": n}
