"""PointNav measures against hand-computed values (HABITAT_FACTS section 4) and the 95 % intervals of
``mean_ci95`` against the Student-t and Wilson formulas worked out by hand, inside each quantity's range."""

from __future__ import annotations

import math

import pytest

from mapless.task.metrics import mean_ci95, paired_difference, soft_spl, spl, success, wilson_ci95

Z95 = 1.959963984540054
T975_DF3 = 3.1824463052837078
"""Student t 0.975 quantile, 3 degrees of freedom (tables: 3.182)."""
T975_DF9 = 2.262157162798205
"""Student t 0.975 quantile, 9 degrees of freedom (tables: 2.262)."""


# ----------------------------------------------------------------------------------------------- success
@pytest.mark.parametrize(
    ("stop_called", "distance", "expected"),
    [
        (True, 0.0, 1.0),
        (True, 0.35, 1.0),
        (True, 0.36, 0.0),  # strictly below the success distance (HL: distance_to_goal < SUCCESS_DISTANCE)
        (True, 0.5, 0.0),
        (False, 0.0, 0.0),  # no STOP, no success, however close
        (False, 0.1, 0.0),
    ],
)
def test_success_needs_stop_strictly_within_the_success_distance(stop_called, distance, expected):
    assert success(stop_called, distance, 0.36) == expected


# --------------------------------------------------------------------------------------------------- SPL
def test_spl_of_a_success_with_a_longer_path_is_d0_over_p():
    assert spl(1.0, 5.0, 8.0) == pytest.approx(0.625)  # 5 / max(5, 8)


def test_spl_is_one_for_a_path_no_longer_than_d0():
    # The path can be shorter than d0 (d0 is a geodesic to the goal, success only needs < 0.36 m): max(d0, p) = d0.
    assert spl(1.0, 5.0, 5.0) == pytest.approx(1.0)
    assert spl(1.0, 5.0, 4.8) == pytest.approx(1.0)


def test_spl_of_a_failure_is_zero():
    assert spl(0.0, 5.0, 8.0) == 0.0
    assert spl(0.0, 5.0, 5.0) == 0.0


# ---------------------------------------------------------------------------------------------- SoftSPL
def test_soft_spl_against_hand_computation():
    # d0 = 5, p = 8, d_T = 1: progress 1 - 1/5 = 0.8, efficiency 5/8.
    assert soft_spl(1.0, 5.0, 8.0) == pytest.approx(0.8 * 5.0 / 8.0)
    # At the goal with a path shorter than d0: progress 1, efficiency 1.
    assert soft_spl(0.0, 5.0, 4.0) == pytest.approx(1.0)
    # Halfway, path of 2.5 (< d0): 0.5 * 5 / 5.
    assert soft_spl(2.5, 5.0, 2.5) == pytest.approx(0.5)


def test_soft_spl_needs_no_stop_and_is_clamped_at_zero_when_farther_than_the_start():
    # Ended 7 m away after starting 5 m away: max(0, 1 - 7/5) = 0.
    assert soft_spl(7.0, 5.0, 12.0) == 0.0
    # SoftSPL does not take a success argument: the same final distance gives the same value with or without STOP.
    assert soft_spl(0.3, 5.0, 6.0) == pytest.approx((1 - 0.3 / 5) * 5 / 6)


# ------------------------------------------------------------------------------------------- mean_ci95
def test_mean_ci95_student_t_interval_for_continuous_values():
    values = [1.0, 2.0, 3.0, 4.0]
    # mean 2.5; sample sd (ddof 1) = sqrt(((1.5^2 + 0.5^2) * 2) / 3) = sqrt(5/3); half = t(0.975, 3) sd / sqrt(4).
    sd = math.sqrt(5.0 / 3.0)
    half = T975_DF3 * sd / 2.0
    out = mean_ci95(values)
    assert out["n"] == 4
    assert out["mean"] == pytest.approx(2.5)
    assert out["ci95_low"] == pytest.approx(2.5 - half)
    assert out["ci95_high"] == pytest.approx(2.5 + half)
    assert out["ci95_low"] == pytest.approx(0.4457, abs=1e-4)  # 2.5 - 3.182446 * 1.29099 / 2


def test_mean_ci95_of_a_count_never_goes_below_zero():
    # Collisions of 10 episodes: one episode with 6, the rest none. mean 0.6, sd = sqrt((5.4^2 + 9 * 0.6^2) / 9)
    # = 1.8974; half = t(0.975, 9) sd / sqrt(10) = 2.262157 * 0.6 = 1.357: the unbounded low end would be -0.757.
    values = [6.0] + [0.0] * 9
    out = mean_ci95(values)
    half = T975_DF9 * 1.8973666 / math.sqrt(10)
    assert out["mean"] == pytest.approx(0.6)
    assert out["ci95_low"] == 0.0
    assert out["ci95_high"] == pytest.approx(0.6 + half, abs=1e-6)
    # A signed quantity keeps its negative end when the caller says it has no lower bound.
    assert mean_ci95(values, lower=None)["ci95_low"] == pytest.approx(0.6 - half, abs=1e-6)


def test_mean_ci95_respects_an_upper_bound_and_rejects_values_outside_the_bounds():
    spl = [1.0, 1.0, 1.0, 0.5]  # not all 0/1: the t interval, whose high end 1.273 is clipped to 1
    out = mean_ci95(spl, upper=1.0)
    assert out["ci95_high"] == 1.0 and out["ci95_low"] == pytest.approx(0.875 - T975_DF3 * 0.25 / 2)
    with pytest.raises(ValueError, match="leave the bounds"):
        mean_ci95([-0.5, 1.0])
    with pytest.raises(ValueError, match="leave the bounds"):
        mean_ci95([0.5, 1.5], upper=1.0)


def test_mean_ci95_without_wilson_is_student_t_even_for_zero_one_values():
    # A paired difference that happens to be 0 / 1 on every item: mean 0.5, sd sqrt(1/3), t(0.975, 3) sd / 2.
    out = mean_ci95([0.0, 1.0, 0.0, 1.0], lower=None, wilson=False)
    half = T975_DF3 * math.sqrt(1.0 / 3.0) / 2.0
    assert out["ci95_low"] == pytest.approx(0.5 - half) and out["ci95_high"] == pytest.approx(0.5 + half)
    assert mean_ci95([1.0, 1.0], wilson=False)["ci95_low"] == 1.0  # no spread: no width
    assert mean_ci95([1.0, 1.0])["ci95_low"] < 1.0  # Wilson: 2 of 2 is not certainty


def test_mean_ci95_wilson_interval_for_success_rates():
    # 7 successes out of 10: the textbook Wilson 95 % interval is [0.3968, 0.8922].
    values = [1.0] * 7 + [0.0] * 3
    n, p = 10, 0.7
    denom = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / denom
    out = mean_ci95(values)
    assert out["n"] == 10
    assert out["mean"] == pytest.approx(0.7)
    assert out["ci95_low"] == pytest.approx(centre - half)
    assert out["ci95_high"] == pytest.approx(centre + half)
    assert (out["ci95_low"], out["ci95_high"]) == pytest.approx((0.3968, 0.8922), abs=1e-4)


def test_wilson_ci95_is_the_textbook_interval_and_nan_without_trials():
    assert wilson_ci95(7, 10) == pytest.approx((0.3968, 0.8922), abs=1e-4)
    assert all(math.isnan(v) for v in wilson_ci95(0, 0))


def test_mean_ci95_wilson_interval_stays_inside_zero_one_at_the_extremes():
    # All successes: the normal approximation would give a zero-width interval at 1; Wilson gives
    # [n / (n + z^2), 1] = [10 / 13.8415, 1].
    out = mean_ci95([1.0] * 10)
    assert out["mean"] == 1.0
    assert out["ci95_high"] == pytest.approx(1.0)
    assert out["ci95_low"] == pytest.approx(10 / (10 + Z95**2))
    out = mean_ci95([0.0] * 10)
    assert out["ci95_low"] == pytest.approx(0.0, abs=1e-12)
    assert out["ci95_high"] == pytest.approx(Z95**2 / (10 + Z95**2))


def test_mean_ci95_of_nothing_is_nan_with_n_zero():
    out = mean_ci95([])
    assert out["n"] == 0
    assert math.isnan(out["mean"]) and math.isnan(out["ci95_low"]) and math.isnan(out["ci95_high"])


# ------------------------------------------------------------------------------------- paired_difference
def test_paired_difference_per_seed_and_each_item_averaged_over_seeds_first():
    # seed 0: a - b = +1, +3, +2, +6 (mean 3, sd sqrt(14/3)); seed 1: +1, -1, +2, -2 (mean 0).
    a = {0: [2.0, 4.0, 3.0, 7.0], 1: [1.0, 0.0, 3.0, 0.0]}
    b = {0: [1.0, 1.0, 1.0, 1.0], 1: [0.0, 1.0, 1.0, 2.0]}
    got = paired_difference(a, b)
    assert got["seeds"] == [0, 1] and got["items"] == 4
    half = T975_DF3 * math.sqrt(14.0 / 3.0) / 2.0
    assert got["per_seed"][0]["mean"] == pytest.approx(3.0)
    assert got["per_seed"][0]["ci95_low"] == pytest.approx(3.0 - half)
    assert got["per_seed"][1]["mean"] == pytest.approx(0.0)
    # item by item over the seeds: (1+1)/2, (3-1)/2, (2+2)/2, (6-2)/2 = 1, 1, 2, 2 -> mean 1.5, sd sqrt(1/3)
    half = T975_DF3 * math.sqrt(1.0 / 3.0) / 2.0
    assert got["mean_over_seeds"]["mean"] == pytest.approx(1.5)
    assert got["mean_over_seeds"]["ci95_high"] == pytest.approx(1.5 + half)
    assert got["sign_every_seed"] == 0  # seed 1's mean is exactly 0: no sign


def test_paired_difference_sign_every_seed_and_signed_intervals():
    assert paired_difference({0: [1.0, 2.0], 5: [0.5, 0.5]}, {0: [0.0, 0.0], 5: [0.0, 0.0]})["sign_every_seed"] == 1
    worse = paired_difference({0: [0.0, 0.0], 1: [0.0, 1.0]}, {0: [1.0, 0.5], 1: [1.0, 1.0]})
    assert worse["sign_every_seed"] == -1
    mixed = paired_difference({0: [1.0], 1: [0.0]}, {0: [0.0], 1: [1.0]})
    assert mixed["sign_every_seed"] == 0 and mixed["mean_over_seeds"]["mean"] == 0.0
    # 0 / 1 differences are Student-t, not Wilson, and not clipped at 0
    flips = paired_difference({0: [1.0, 0.0, 1.0, 0.0]}, {0: [0.0, 1.0, 0.0, 1.0]})["per_seed"][0]
    assert flips["ci95_low"] < -1.0 and flips["ci95_high"] > 1.0


def test_paired_difference_refuses_unpaired_inputs():
    with pytest.raises(ValueError, match="seeds"):
        paired_difference({0: [1.0]}, {1: [1.0]})
    with pytest.raises(ValueError, match="seed 0 has 2 items against 1"):
        paired_difference({0: [1.0, 2.0]}, {0: [1.0]})
    with pytest.raises(ValueError, match="different numbers of items"):
        paired_difference({0: [1.0], 1: [1.0, 2.0]}, {0: [1.0], 1: [1.0, 2.0]})
