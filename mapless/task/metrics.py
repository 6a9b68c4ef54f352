"""PointNav measures (HL ``habitat/tasks/nav/nav.py``; HABITAT_FACTS section 4) and their aggregation.

Per episode, with d0 the geodesic distance from the start at reset, p the path length (sum of the straight
distances between consecutive positions) and d_T the final geodesic distance:

* Success = 1 iff STOP was called with d_T < success distance (0.36 m);
* SPL = Success * d0 / max(d0, p);
* SoftSPL = max(0, 1 - d_T / d0) * d0 / max(d0, p) (no STOP needed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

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


def wilson_ci95(successes: float, n: int) -> tuple[float, float]:
    """The Wilson score 95 % interval of a success rate ``successes / n`` (inside [0, 1]); NaN for n = 0."""
    if n == 0:
        return math.nan, math.nan
    z = 1.959963984540054
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return centre - half, centre + half


def mean_ci95(values: list[float] | np.ndarray, lower: float | None = 0.0, upper: float = math.inf, *,
              wilson: bool = True) -> dict[str, float]:
    """Mean with a 95 % interval that stays inside the quantity's range [``lower``, ``upper``].

    Every value 0 or 1 (success rates): the Wilson score interval, inside [0, 1] by construction. Otherwise the
    Student-t interval mean +- t(0.975, n - 1) sd / sqrt(n) (sd with ddof 1; zero width for n = 1), clipped to
    [``lower``, ``upper``]. ``lower`` defaults to 0 because every PointNav measure (rates, distances, path length,
    steps, collisions, localization error) is non-negative: a mean of few collisions must not get a negative
    bound. Pass ``lower=None`` for a signed quantity; a value below ``lower`` raises ValueError (wrong bound).
    ``wilson=False``: the Student-t interval even when every value is 0 or 1 (a paired difference of continuous
    quantities that happens to be all 0 / 1 is no success rate). Non-finite values are dropped; no values give NaN
    with n = 0."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return {"mean": math.nan, "ci95_low": math.nan, "ci95_high": math.nan, "n": 0}
    floor = -math.inf if lower is None else lower
    if x.min() < floor or x.max() > upper:
        raise ValueError(f"mean_ci95: values in [{x.min():g}, {x.max():g}] leave the bounds [{floor:g}, {upper:g}]")
    mean = float(x.mean())
    if wilson and np.all((x == 0) | (x == 1)):
        lo, hi = wilson_ci95(float(x.sum()), n)
    else:
        from scipy.stats import t as t_dist  # here, not at the top: scipy.stats costs the env's importers 0.5 s

        half = float(t_dist.ppf(0.975, n - 1)) * float(x.std(ddof=1)) / math.sqrt(n) if n > 1 else 0.0
        lo, hi = max(floor, mean - half), min(upper, mean + half)
    return {"mean": mean, "ci95_low": float(lo), "ci95_high": float(hi), "n": n}


def paired_difference(a: Mapping[int, Sequence[float]], b: Mapping[int, Sequence[float]]) -> dict:
    """``a - b`` item by item for each training seed, where ``a[seed]`` and ``b[seed]`` hold one value per
    evaluation item (episode or VO pair) in the same order: per seed and averaged over the seeds (each item's
    difference averaged over the seeds first), each ``mean_ci95`` (Student-t, unbounded) over the items. The
    interval covers which items were drawn, not which seed trained: ``sign_every_seed`` is +1 (-1) when every
    seed's mean difference is positive (negative), 0 when the signs differ or one is 0.

    Raises ValueError when ``a`` and ``b`` hold different seeds or a seed's item counts differ."""
    seeds = sorted(a)
    if not seeds or seeds != sorted(b):
        raise ValueError(f"paired_difference: seeds {seeds} and {sorted(b)} differ (or none)")
    diff = {}
    for seed in seeds:
        x, y = np.asarray(a[seed], dtype=np.float64), np.asarray(b[seed], dtype=np.float64)
        if x.shape != y.shape or x.ndim != 1:
            raise ValueError(f"paired_difference: seed {seed} has {x.size} items against {y.size}")
        diff[seed] = x - y
    if len({d.size for d in diff.values()}) != 1:
        raise ValueError("paired_difference: the seeds were evaluated on different numbers of items")
    per_seed = {s: mean_ci95(d, lower=None, wilson=False) for s, d in diff.items()}
    signs = {(m["mean"] > 0) - (m["mean"] < 0) for m in per_seed.values()}  # NaN: 0
    return {"seeds": seeds, "items": int(next(iter(diff.values())).size), "per_seed": per_seed,
            "mean_over_seeds": mean_ci95(np.mean(np.stack(list(diff.values())), axis=0), lower=None, wilson=False),
            "sign_every_seed": signs.pop() if len(signs) == 1 else 0}
