"""experiments/vo_scale.py's comparison statistics on hand-computed cases: the paired differences of Table 1's rows."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _vo_scale():
    sys.path.insert(0, str(ROOT / "experiments"))  # it imports its sibling vo_ablation
    try:
        spec = importlib.util.spec_from_file_location("vo_scale", ROOT / "experiments" / "vo_scale.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "experiments"))
    return module


def test_headline_pairs_split_forward_translation_from_turn_rotation():
    pairs = {"action": [0, 1, 0, 2], "translation_cm": [1.0, 9.0, 3.0, 9.0], "rotation_crad": [9.0, 2.0, 9.0, 4.0]}
    assert _vo_scale()._headline_pairs(pairs) == {"forward_translation_cm": [1.0, 3.0],
                                                   "turn_rotation_crad": [2.0, 4.0]}


def test_mean_interval_is_the_student_t_95_percent_interval_over_pairs():
    got = _vo_scale().mean_interval([1.0, 2.0, 3.0, 6.0])  # mean 3, sample sd sqrt(14/3)
    half = 3.182446 * math.sqrt(14 / 3) / 2  # t(0.975, 3 degrees of freedom), from a t table
    assert got["mean"] == 3.0 and got["n"] == 4
    assert got["ci"] == pytest.approx([3.0 - half, 3.0 + half], abs=1e-5)
    signed = _vo_scale().mean_interval([-1.0, 1.0, -1.0, 1.0])  # a difference: no clipping at 0
    assert signed["ci"][0] < -1.0 and signed["ci"][1] > 1.0


def test_paired_difference_averages_each_pair_over_seeds_and_checks_the_sign_per_seed():
    vo_scale = _vo_scale()
    worse = {0: {"forward_translation_cm": [3.0, 5.0], "turn_rotation_crad": [2.0, 2.0]},
             1: {"forward_translation_cm": [2.0, 2.0], "turn_rotation_crad": [1.0, 3.0]}}
    better = {0: {"forward_translation_cm": [1.0, 2.0], "turn_rotation_crad": [1.0, 1.0]},
              1: {"forward_translation_cm": [3.0, 3.0], "turn_rotation_crad": [0.0, 2.0]}}
    d = vo_scale.paired_difference(worse, better)
    assert d["per_seed"][0]["forward_translation_cm"]["mean"] == 2.5  # (2 + 3) / 2
    assert d["per_seed"][1]["forward_translation_cm"]["mean"] == -1.0
    # each pair averaged over the seeds: (2 - 1) / 2, (3 - 1) / 2 -> 0.5, 1.0
    assert d["mean_over_seeds"]["forward_translation_cm"]["mean"] == pytest.approx(0.75)
    assert d["holds_every_seed"] == {"forward_translation_cm": False, "turn_rotation_crad": True}
    assert d["mean_over_seeds"]["turn_rotation_crad"]["ci"] == pytest.approx([1.0, 1.0])  # no spread: no width
