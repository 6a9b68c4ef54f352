"""The depth camera's and the robot's device models, as data: the Redwood distortion table and noise constants,
and the LoCoBot's PyRobot actuation noise.

The simulator renders with them (``mapless.sim.sensor_noise``, ``mapless.sim.renderer``,
``mapless.sim.actuation_noise``) and the odometry inverts them (``mapless.odometry.calibration``, ``.cloud``,
``.geometric``); both import them from here, so the odometry needs nothing from the simulator. NumPy only.

Redwood distortion table. The Redwood depth noise model (HABITAT_FACTS section 3b) divides each depth by a
multiplier read from an 80 x 80 x 5 table: 80 rows (6-pixel bins of a 480-row image) x 80 columns (8-pixel bins of
a 640-column image) x 5 depth bins centred at 1, 3, 5, 7, 9 m; 0 marks invalid cells (depth 0 comes out).
habitat-sim ships it as ``redwood-depth-dist-model.npy``, float32 (80, 400). mapless does not redistribute that
file. Instead ``mapless/data/redwood_fit.npz`` holds a smooth model fitted to it by ``scripts/fit_redwood_table.py``:

- values: per depth bin, a tensor-product Legendre polynomial of degree 4 in the row and 8 in the column, in
  normalized cell coordinates ``(index - 39.5) / 39.5`` in [-1, 1], least-squares fitted on the valid cells
  (5 x 5 x 9 = 225 coefficients);
- validity: the bounding box of the valid cells (rows 2..77, columns 1..75) minus boxes of the invalid cells inside
  it (one box here: row 2, columns 55..75), which reproduces the official zeros exactly.

Fit errors against the official table, on its 5,679 valid cells (all 5 bins): RMSE 0.0065, max abs error 0.167
(per bin RMSE 0.0013 / 0.0025 / 0.0039 / 0.0066 / 0.0119, max 0.0053 / 0.0088 / 0.0163 / 0.122 / 0.167; the
large ones are the 9 m bin's patches of placeholder 1.0 entries); cells whose validity differs: 0. A multiplier
error is the same relative error of the undistorted depth (0.65 % RMS) before quantization. The official
values have per-bin spreads 0.0025 / 0.011 / 0.022 / 0.032 / 0.032, mostly cell-to-cell jitter a smooth model
cannot follow. Pass the official file's path (``SensorNoiseConfig.redwood_table_path``) to use it instead.

Layouts. The model reads bin k of cell (yb, xb) at flat index ``yb * 400 + xb * S + k`` of the (80, 400) array,
with stride S = 4 in HS v0.1.7 (which reshapes the table to (80, 100, 4), mis-indexing it; the 2021 challenge
build) and S = 5 after HS PR #1684 (the table's true 80 x 80 x 5 layout). The flat array is the same for both,
``table.reshape(80, 400)``; only the stride of the lookup differs.

Redwood noise constants (``REDWOOD_*``): HS ``RedwoodDepthNoiseModel`` (``redwood_depth_noise_model.py``, after the
Redwood / CLAMS simulator of Choi, Zhou and Koltun, CVPR 2015); ``mapless.sim.sensor_noise`` states the algorithm.

PyRobot actuation noise (HABITAT_FACTS section 2): HS ``habitat_sim/agent/controls/pyrobot_noisy_controls.py``
(same numbers in the 2020 and 2021 challenge builds), selected by HL's ``pyrobotnoisy`` action space; the challenge
uses LoCoBot / Proportional with noise multiplier 0.5. ``mapless.sim.actuation_noise`` states how a step is drawn;
``noiseless_egomotion`` is the commanded motion that noise perturbs.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.polynomial import legendre

from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.config import MotionConfig
from mapless.errors import MaplessError

TABLE_ROWS = 80
"""Row bins of the table (6-pixel bins of a 480-row image)."""
TABLE_COLS = 80
"""Column bins of the table (8-pixel bins of a 640-column image)."""
DEPTH_BINS = 5
"""Depth bins, centred at 1, 3, 5, 7, 9 m."""
FLAT_WIDTH = TABLE_COLS * DEPTH_BINS
"""Width of the flat (80, 400) array the noise model indexes."""

LAYOUT_STRIDES = {"v0.1.7": 4, "80x80x5": 5}
"""Lookup stride S of each table layout: bin k of cell (yb, xb) is at flat index yb * 400 + xb * S + k."""

FIT_DATA = "data/redwood_fit.npz"
"""The fitted model, relative to the ``mapless`` package."""

_CENTRE = (TABLE_ROWS - 1) / 2.0


class RedwoodTableError(MaplessError):
    """A Redwood distortion table file that cannot be used; the message names the file."""


def redwood_lookup_stride(layout: str) -> int:
    """Stride S of ``layout`` ('v0.1.7': 4, '80x80x5': 5) in the flat lookup ``yb * 400 + xb * S + k``."""
    try:
        return LAYOUT_STRIDES[layout]
    except KeyError:
        known = ", ".join(LAYOUT_STRIDES)
        raise ValueError(f"unknown redwood table layout {layout!r}; expected one of {known}") from None


def flat_lookup_table(table: np.ndarray, layout: str) -> np.ndarray:
    """The (80, 400) float32 array the noise model indexes at ``yb * 400 + xb * S + k`` (S from ``layout``).

    ``table``: (80, 80, 5) or (80, 400). Both layouts use the same flat array, ``table.reshape(80, 400)``; the
    layout is validated here and its stride comes from ``redwood_lookup_stride``.
    """
    redwood_lookup_stride(layout)
    if table.shape not in ((TABLE_ROWS, TABLE_COLS, DEPTH_BINS), (TABLE_ROWS, FLAT_WIDTH)):
        raise ValueError(f"redwood table has shape {table.shape}; expected (80, 80, 5) or (80, 400)")
    return np.ascontiguousarray(table.reshape(TABLE_ROWS, FLAT_WIDTH), dtype=np.float32)


def load_redwood_table(path: str | None) -> np.ndarray:
    """The (80, 80, 5) float32 distortion table: the package's fitted model (``path=None``) or an official .npy.

    The file must be a .npy of float dtype, shape (80, 400) or (80, 80, 5), finite and >= 0; otherwise a
    ``ValueError`` names the file and the problem.
    """
    if path is None:
        return evaluate_redwood_model(load_fit_params())
    if not Path(path).is_file():
        raise RedwoodTableError(f"{path}: no such file")
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, EOFError) as err:
        raise RedwoodTableError(f"{path}: not a .npy array file ({err})") from err
    if isinstance(data, np.lib.npyio.NpzFile):
        data.close()
        raise RedwoodTableError(f"{path}: is an .npz archive; expected a .npy array")
    if data.shape not in ((TABLE_ROWS, FLAT_WIDTH), (TABLE_ROWS, TABLE_COLS, DEPTH_BINS)):
        raise ValueError(f"{path}: table has shape {data.shape}; expected (80, 400) or (80, 80, 5)")
    if not np.issubdtype(data.dtype, np.floating):
        raise ValueError(f"{path}: table has dtype {data.dtype}; expected a float dtype")
    if not np.all(np.isfinite(data)):
        raise RedwoodTableError(f"{path}: table has non-finite values")
    if np.any(data < 0):
        raise RedwoodTableError(f"{path}: table has negative values")
    return data.reshape(TABLE_ROWS, TABLE_COLS, DEPTH_BINS).astype(np.float32)


def load_fit_params() -> dict[str, np.ndarray]:
    """The package's fitted model parameters (see ``fit_redwood_model``)."""
    with resources.as_file(resources.files("mapless").joinpath(FIT_DATA)) as path:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in ("coef", "valid_box", "invalid_boxes")}


def valid_cells(table: np.ndarray) -> np.ndarray:
    """(80, 80) bool: cells whose 5 bins are all non-zero. ``table``: (80, 80, 5)."""
    return np.all(table != 0, axis=-1)


def _normalized_grid() -> tuple[np.ndarray, np.ndarray]:
    """(80, 80) row and column coordinates of the cells, mapped to [-1, 1]."""
    idx = (np.arange(TABLE_ROWS, dtype=np.float64) - _CENTRE) / _CENTRE
    return np.meshgrid(idx, idx, indexing="ij")


def _region_mask(valid_box: np.ndarray, invalid_boxes: np.ndarray) -> np.ndarray:
    """(80, 80) bool: inside the inclusive box (row0, row1, col0, col1) and outside every invalid box."""
    mask = np.zeros((TABLE_ROWS, TABLE_COLS), dtype=bool)
    r0, r1, c0, c1 = (int(v) for v in valid_box)
    mask[r0 : r1 + 1, c0 : c1 + 1] = True
    for r0, r1, c0, c1 in np.asarray(invalid_boxes, dtype=np.int64).reshape(-1, 4):
        mask[r0 : r1 + 1, c0 : c1 + 1] = False
    return mask


def _invalid_boxes(valid: np.ndarray, valid_box: tuple[int, int, int, int]) -> np.ndarray:
    """(n, 4) int64 inclusive boxes covering exactly the invalid cells inside ``valid_box``.

    Each row's runs of invalid columns become boxes; a run repeated in consecutive rows extends its box down.
    """
    r0, r1, c0, c1 = valid_box
    boxes: list[list[int]] = []
    open_runs: dict[tuple[int, int], int] = {}
    for row in range(r0, r1 + 1):
        runs = []
        col = c0
        while col <= c1:
            if valid[row, col]:
                col += 1
                continue
            start = col
            while col <= c1 and not valid[row, col]:
                col += 1
            runs.append((start, col - 1))
        next_open = {}
        for run in runs:
            if run in open_runs:
                boxes[open_runs[run]][1] = row
                next_open[run] = open_runs[run]
            else:
                boxes.append([row, row, run[0], run[1]])
                next_open[run] = len(boxes) - 1
        open_runs = next_open
    return np.array(boxes, dtype=np.int64).reshape(-1, 4)


def fit_redwood_model(table: np.ndarray, row_degree: int = 4, col_degree: int = 8) -> dict[str, np.ndarray]:
    """Fit the smooth stand-in to an official (80, 80, 5) table.

    Returns ``coef``: (5, row_degree + 1, col_degree + 1) float64 Legendre coefficients per depth bin, fitted by
    least squares on the valid cells; ``valid_box``: (4,) int64 inclusive (row0, row1, col0, col1) bounding box of
    the valid cells; ``invalid_boxes``: (n, 4) int64 boxes of the invalid cells inside it.
    """
    if table.shape != (TABLE_ROWS, TABLE_COLS, DEPTH_BINS):
        raise ValueError(f"redwood table has shape {table.shape}; expected (80, 80, 5)")
    valid = valid_cells(table)
    rows, cols = np.nonzero(valid)
    if rows.size == 0:
        raise ValueError("redwood table has no valid cells")
    valid_box = (int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max()))
    v, u = _normalized_grid()
    basis = legendre.legvander2d(v[valid], u[valid], [row_degree, col_degree])
    values = table[valid].astype(np.float64)
    coef, *_ = np.linalg.lstsq(basis, values, rcond=None)
    coef = coef.T.reshape(DEPTH_BINS, row_degree + 1, col_degree + 1)
    return {
        "coef": coef,
        "valid_box": np.array(valid_box, dtype=np.int64),
        "invalid_boxes": _invalid_boxes(valid, valid_box),
    }


def evaluate_redwood_model(params: dict[str, np.ndarray]) -> np.ndarray:
    """(80, 80, 5) float32 table of a fitted model: the polynomials on the valid region, 0 elsewhere."""
    coef = np.asarray(params["coef"], dtype=np.float64)
    if coef.ndim != 3 or coef.shape[0] != DEPTH_BINS:
        raise ValueError(f"redwood fit coef has shape {coef.shape}; expected (5, rows, cols)")
    v, u = _normalized_grid()
    values = np.stack([legendre.legval2d(v, u, coef[k]) for k in range(DEPTH_BINS)], axis=-1)
    mask = _region_mask(params["valid_box"], params["invalid_boxes"])
    return np.where(mask[..., None], values, 0.0).astype(np.float32)


def redwood_fit_errors(fitted: np.ndarray, official: np.ndarray) -> dict[str, float | int | list[float]]:
    """Errors of a (80, 80, 5) table against the official one, on the official valid cells.

    Keys: ``rmse``, ``max_abs`` (all bins), ``rmse_per_bin``, ``max_abs_per_bin``, ``valid_cells`` (official
    count), ``validity_mismatch_fraction`` (cells of the 6,400 valid in one table but not the other).
    """
    valid = valid_cells(official)
    err = fitted[valid].astype(np.float64) - official[valid].astype(np.float64)
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "max_abs": float(np.abs(err).max()),
        "rmse_per_bin": [float(x) for x in np.sqrt(np.mean(err**2, axis=0))],
        "max_abs_per_bin": [float(x) for x in np.abs(err).max(axis=0)],
        "valid_cells": int(valid.sum()),
        "validity_mismatch_fraction": float(np.mean(valid_cells(fitted) != valid)),
    }


REDWOOD_MAX_DEPTH_M = 10.0
"""Depths at or beyond this read 0 (invalid)."""
REDWOOD_JITTER_PX = 0.25
"""Sd of the pixel-position jitter, pixels (times the multiplier)."""
REDWOOD_DISPARITY_CONSTANT = 35.130
"""Disparity = this / depth (metres): the Kinect-like baseline times focal length of the Redwood model."""
REDWOOD_DISPARITY_NOISE = 0.027778
"""Sd of the disparity noise, disparity units (times the multiplier)."""
REDWOOD_DISPARITY_STEPS = 8.0
"""Disparity is quantized to 1 / this of a unit."""
REDWOOD_MODEL_WIDTH_PX = 640
"""The table was made for a 640 x 480 sensor; pixel columns are remapped to this width ..."""
REDWOOD_MODEL_HEIGHT_PX = 480
"""... and rows to this height."""
REDWOOD_CELL_W_PX = 8
"""Table columns are 8-pixel bins of the 640-column image."""
REDWOOD_CELL_H_PX = 6
"""Table rows are 6-pixel bins of the 480-row image."""


TRUNCATION_SD = 3.0
"""Every sample is truncated to mean +- this many standard deviations (HS ``_TruncatedMultivariateGaussian``)."""

MIN_COMMAND_FRACTION = 0.05
"""The raw forward translation (and raw turn rotation) sample is bounded below by -(1 - this) * |command|."""


class MotionNoiseModel(NamedTuple):
    """Noise of one motion type: translation [along heading, lateral] in metres, rotation in radians."""

    linear_mean: tuple[float, float]
    linear_var: tuple[float, float]
    rotation_mean: float
    rotation_var: float


class ControllerNoiseModel(NamedTuple):
    """The two motion types of a controller: ``linear_motion`` (forward moves), ``rotational_motion`` (turns)."""

    linear_motion: MotionNoiseModel
    rotational_motion: MotionNoiseModel


PYROBOT_NOISE_MODELS: dict[str, dict[str, ControllerNoiseModel]] = {
    "LoCoBot": {
        "ILQR": ControllerNoiseModel(
            linear_motion=MotionNoiseModel((0.014, 0.009), (0.006, 0.005), 0.008, 0.004),
            rotational_motion=MotionNoiseModel((0.003, 0.003), (0.002, 0.003), 0.023, 0.012),
        ),
        "Proportional": ControllerNoiseModel(
            linear_motion=MotionNoiseModel((0.017, 0.042), (0.007, 0.023), 0.031, 0.026),
            rotational_motion=MotionNoiseModel((0.001, 0.005), (0.001, 0.004), 0.043, 0.017),
        ),
        "Movebase": ControllerNoiseModel(
            linear_motion=MotionNoiseModel((0.074, 0.036), (0.019, 0.033), 0.189, 0.038),
            rotational_motion=MotionNoiseModel((0.002, 0.003), (0.0, 0.002), 0.219, 0.019),
        ),
    },
    "LoCoBot-Lite": {
        "ILQR": ControllerNoiseModel(
            linear_motion=MotionNoiseModel((0.142, 0.023), (0.008, 0.008), 0.031, 0.028),
            rotational_motion=MotionNoiseModel((0.002, 0.002), (0.001, 0.002), 0.122, 0.03),
        ),
        "Proportional": ControllerNoiseModel(
            linear_motion=MotionNoiseModel((0.135, 0.043), (0.007, 0.009), 0.049, 0.009),
            rotational_motion=MotionNoiseModel((0.002, 0.002), (0.002, 0.001), 0.054, 0.061),
        ),
        "Movebase": ControllerNoiseModel(
            linear_motion=MotionNoiseModel((0.192, 0.117), (0.055, 0.144), 0.128, 0.143),
            rotational_motion=MotionNoiseModel((0.002, 0.001), (0.001, 0.001), 0.173, 0.025),
        ),
    },
}
"""HS ``pyrobot_noise_models``: robot -> controller -> motion type; means and **variances** (HABITAT_FACTS 2)."""


def noiseless_egomotion(action: int, motion: MotionConfig) -> np.ndarray:
    """The commanded egomotion (dx, dy, dz, dyaw) float64 of an action: what HL's noiseless oracle actions do."""
    if action == MOVE_FORWARD:
        return np.array([0.0, 0.0, -motion.forward_m, 0.0])
    if action == TURN_LEFT:
        return np.array([0.0, 0.0, 0.0, math.radians(motion.turn_deg)])
    if action == TURN_RIGHT:
        return np.array([0.0, 0.0, 0.0, -math.radians(motion.turn_deg)])
    if action == STOP:
        return np.zeros(4)
    raise ValueError(f"unknown action {action!r}; expected 0 (STOP) .. 3 (TURN_RIGHT)")
