"""experiments/vo_resolve.py's statistics on analytic cases: a perfect, a constant and a shrunk predictor."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _resolution():
    spec = importlib.util.spec_from_file_location("vo_resolve", ROOT / "experiments" / "vo_resolve.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.resolution


def test_resolution_tells_a_seen_output_from_one_predicted_as_a_constant():
    resolution = _resolution()
    truth = np.array([0.50, 0.54, 0.46, 0.52, 0.48])  # mean 0.5, |deviations| 0, .04, .04, .02, .02
    perfect = resolution(truth.copy(), truth)
    assert perfect["slope"] == pytest.approx(1.0) and perfect["corr"] == pytest.approx(1.0) and perfect["mae"] == 0
    blind = resolution(np.full(5, 0.5), truth)
    assert blind["slope"] == 0 and blind["pred_sd"] == 0 and np.isnan(blind["corr"])
    assert blind["mae"] == pytest.approx(blind["mae_of_mean"]) and blind["mae_of_mean"] == pytest.approx(0.024)
    half = resolution(0.5 + 0.5 * (truth - 0.5), truth)  # sees half of each deviation
    assert half["slope"] == pytest.approx(0.5) and half["corr"] == pytest.approx(1.0)
    assert half["mae"] == pytest.approx(0.012) and half["pred_sd"] == pytest.approx(0.5 * truth.std())
