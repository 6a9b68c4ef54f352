"""Depth calibration: undistortion against a per-pixel solver and against the simulator's own distortion, the
sensor default, and bad calibration files (one CalibrationError naming the file)."""

from __future__ import annotations

import numpy as np
import pytest

from mapless.config import SensorNoiseConfig
from mapless.devices import REDWOOD_DISPARITY_CONSTANT, flat_lookup_table, load_redwood_table
from mapless.errors import MaplessError
from mapless.odometry.calibration import CalibrationError, DepthCalibration
from mapless.sim.sensor_noise import redwood_noise

LAYOUTS = ("v0.1.7", "80x80x5")


def _factor_loop(flat: np.ndarray, stride: int, height: int, width: int, j: int, i: int, d: float) -> float:
    """The sensor model's multiplier at pixel (j, i) and true depth d, written out (HABITAT_FACTS 3b step 4)."""
    table = flat.reshape(-1)
    xb = int(i / (width - 1) * 639.0 + 0.5) // 8
    yb = int(j / (height - 1) * 479.0 + 0.5) // 6
    i2 = int((d + 1) / 2)
    i1 = i2 - 1
    a = (d - (i1 * 2.0 + 1.0)) / 2.0
    return (1.0 - a) * float(table[yb * 400 + xb * stride + min(max(i1, 0), 4)]) + a * float(
        table[yb * 400 + xb * stride + min(i2, 4)])


def _solve_loop(calibration: DepthCalibration, observed: np.ndarray) -> np.ndarray:
    """Per pixel: the root of g(d) = d - d_obs f(d) by bisection on [d_obs / 2, 2 d_obs]; 0 where the cell has a
    zero factor among its five slots or the observation is invalid."""
    height, width = observed.shape
    table = calibration.flat.reshape(-1)
    out = np.zeros_like(observed, dtype=np.float64)
    for j in range(height):
        for i in range(width):
            d_obs = float(observed[j, i])
            xb = int(i / (width - 1) * 639.0 + 0.5) // 8
            yb = int(j / (height - 1) * 479.0 + 0.5) // 6
            base = yb * 400 + xb * calibration.stride
            if d_obs <= 0 or min(float(table[base + k]) for k in range(5)) < 1e-5:
                continue
            lo, hi = 0.5 * d_obs, 2.0 * d_obs
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                g = mid - d_obs * _factor_loop(calibration.flat, calibration.stride, height, width, j, i, mid)
                lo, hi = (mid, hi) if g < 0 else (lo, mid)
            out[j, i] = 0.5 * (lo + hi)
    return out


@pytest.mark.parametrize("layout", LAYOUTS)
def test_undistort_equals_per_pixel_solver(layout):
    """The vectorized per-bin solve matches bisection to 1e-9 relative on 24 x 32 frames of 0.2-9.8 m, with
    invalid zeros and the table's invalid border cells (rows 0-1 of the model image map to image row 0)."""
    calibration = DepthCalibration.from_sensor(SensorNoiseConfig(redwood_table_layout=layout))
    rng = np.random.default_rng(0)
    observed = rng.uniform(0.2, 9.8, (24, 32))
    observed[rng.random(observed.shape) < 0.1] = 0.0
    got = calibration.undistort(observed)
    want = _solve_loop(calibration, observed)
    assert np.array_equal(got > 0, want > 0)
    assert (want == 0).sum() > (observed == 0).sum()  # the invalid cells are exercised
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=0)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_undistort_inverts_the_sensor_distortion_to_within_quantization(layout):
    """Noise-free Redwood (multiplier 0: 2x2 downsampling, distortion, 1/8 disparity rounding) then undistortion
    gives back each block's even-pixel depth: in true disparity 35.13 / d within the rounding's half step 1/16,
    divided by the multiplier (<= 1.12 after dividing) and times the solve's gain 1 / (1 - d f' / f) (<= 1.25 for
    this table); without undistortion the error would be the distortion itself, over 2 %."""
    noise = SensorNoiseConfig(redwood_table_layout=layout)
    calibration = DepthCalibration.from_sensor(noise)
    rng = np.random.default_rng(1)
    clean = rng.uniform(0.3, 9.5, (90, 160)).astype(np.float32)
    observed = redwood_noise(clean, np.zeros((90, 160, 3), np.float32), calibration.flat, calibration.stride, 0.0)
    got = calibration.undistort(observed.astype(np.float64))
    truth = np.repeat(np.repeat(clean[::2, ::2], 2, 0), 2, 1).astype(np.float64)
    valid = got > 0
    assert np.all(observed[valid] > 0) and valid.sum() > 0.97 * (observed > 0).sum()  # cells straddling a zero
    disparity_error = np.abs(REDWOOD_DISPARITY_CONSTANT / got[valid] - REDWOOD_DISPARITY_CONSTANT / truth[valid])
    assert disparity_error.max() <= 0.0625 * 1.12 * 1.25
    raw_error = np.abs(observed[valid] / truth[valid] - 1.0)
    assert raw_error.max() > 0.02  # the distortion is there to undo


def test_identity_and_sensor_default():
    """'none' returns the depth unchanged (invalid stays 0); 'sensor' is exactly the renderer's table."""
    depth = np.array([[0.0, 1.5], [3.25, -1.0]])
    identity = DepthCalibration.from_spec("none", SensorNoiseConfig())
    np.testing.assert_array_equal(identity.undistort(depth), [[0.0, 1.5], [3.25, 0.0]])
    sensor = DepthCalibration.from_spec("sensor", SensorNoiseConfig())
    np.testing.assert_array_equal(sensor.flat, flat_lookup_table(load_redwood_table(None), "v0.1.7"))
    assert sensor.stride == 4 and sensor.source == "fit"
    fit = DepthCalibration.from_spec("fit", SensorNoiseConfig(), layout="80x80x5")
    assert fit.stride == 5 and fit.source == "fit"


def _write(tmp_path, name: str, array) -> str:
    path = tmp_path / name
    np.save(path, array)
    return str(path)


def test_bad_calibration_files_raise_one_error_naming_the_file(tmp_path):
    good = load_redwood_table(None)
    nan = good.copy()
    nan[10, 10, 2] = np.nan
    negative = good.copy()
    negative[5, 6, 0] = -0.5
    partial = good.copy()
    partial[20, 30, 3] = 0.0  # a valid cell with one zero factor
    cases = {
        "shape.npy": np.ones((80, 80)),
        "nan.npy": nan,
        "negative.npy": negative,
        "partial.npy": partial,
        "ints.npy": np.ones((80, 400), dtype=np.int32),
    }
    for name, array in cases.items():
        path = _write(tmp_path, name, array)
        with pytest.raises(CalibrationError, match=path):
            DepthCalibration.from_spec(path, SensorNoiseConfig())
    text = tmp_path / "text.npy"
    text.write_text("not an array")
    for path in (str(text), str(tmp_path / "missing.npy")):
        with pytest.raises(CalibrationError, match=path):
            DepthCalibration.from_file(path, "v0.1.7")
    assert issubclass(CalibrationError, MaplessError)
    ok = DepthCalibration.from_file(_write(tmp_path, "flat.npy", good.reshape(80, 400)), "80x80x5")
    np.testing.assert_array_equal(ok.flat, good.reshape(80, 400))
