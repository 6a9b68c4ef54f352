"""The depth camera's distortion calibration as data: a Redwood-style table of per-cell, per-depth multipliers.

The Redwood sensor model (``mapless.sim.sensor_noise.redwood_noise``) reads a multiplier f from an 80 x 80 x 5
table for each pixel's cell (the pixel remapped to a 640 x 480 image, 6 x 8-pixel cells) and its true depth d
(linear between bins centred at 1, 3, 5, 7, 9 m) and returns d / f, then adds disparity noise and quantizes.
``DepthCalibration.undistort`` inverts that: it solves ``d = d_obs * f(pixel, d)`` per pixel by fixed-point steps
(f is linear in d between bin centres, so each step solves the current bin exactly).

A calibration is one of: the table the sensor model renders with (``SensorNoiseConfig`` through the loader the
renderer uses, ``mapless.devices.load_redwood_table``: the package's fitted table, or the official file it names),
the package's fitted table, any ``.npy`` table of shape (80, 80, 5) or (80, 400) (a real camera's calibration fits
this slot), or ``none`` (identity: depth is used as observed). The layout ('v0.1.7' or '80x80x5',
``mapless.devices.LAYOUT_STRIDES``) says how the camera indexes the table and must match the sensor's.

A pixel whose cell reads a zero factor in any of its five bin slots (the table's invalid cells, and under the
v0.1.7 layout the cells that straddle one) cannot be inverted and comes out invalid (0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapless.config import SensorNoiseConfig
from mapless.devices import (
    DEPTH_BINS,
    FLAT_WIDTH,
    REDWOOD_CELL_H_PX,
    REDWOOD_CELL_W_PX,
    REDWOOD_MAX_DEPTH_M,
    REDWOOD_MODEL_HEIGHT_PX,
    REDWOOD_MODEL_WIDTH_PX,
    TABLE_COLS,
    TABLE_ROWS,
    flat_lookup_table,
    load_redwood_table,
    redwood_lookup_stride,
)
from mapless.errors import MaplessError

MIN_FACTOR = 1e-5
"""Multipliers below this are invalid (the sensor model outputs 0 for them)."""
BIN_LINES = 6
"""Pieces of the multiplier's piecewise-linear dependence on depth: below 1 m, the four spans between the bin
centres 1, 3, 5, 7, 9 m, and beyond 9 m."""
MAX_DEPTH_M = REDWOOD_MAX_DEPTH_M
"""Iterates are kept within [0, 2x this] (only inconsistent pixels, which come out invalid, reach the bounds)."""


class CalibrationError(MaplessError):
    """A depth calibration that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True, eq=False)
class DepthCalibration:
    """A depth-distortion table and how the camera indexes it, or the identity (``flat is None``).

    ``flat``: (80, 400) float32 multipliers read at ``yb * 400 + xb * stride + k`` (or None: no undistortion);
    ``stride``: 4 ('v0.1.7') or 5 ('80x80x5'); ``source``: where the table came from (recorded in results);
    ``iterations``: per-bin solves of ``undistort``.
    """

    flat: np.ndarray | None = field(repr=False)
    stride: int
    source: str
    iterations: int = 3
    _cells: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=dict, init=False, repr=False)

    @classmethod
    def identity(cls) -> DepthCalibration:
        """No undistortion: ``undistort`` returns its input (as float64)."""
        return cls(None, 5, "none")

    @classmethod
    def from_sensor(cls, noise: SensorNoiseConfig) -> DepthCalibration:
        """The table the renderer distorts with (a perfectly calibrated camera), in its layout."""
        source = noise.redwood_table_path or "fit"
        return cls.from_table(_load(noise.redwood_table_path), noise.redwood_table_layout, source)

    @classmethod
    def from_file(cls, path: str, layout: str) -> DepthCalibration:
        """An .npy table of shape (80, 80, 5) or (80, 400); raises CalibrationError naming ``path``."""
        return cls.from_table(_load(str(path)), layout, str(path))

    @classmethod
    def from_table(cls, table: np.ndarray, layout: str, source: str) -> DepthCalibration:
        """A (80, 80, 5) or (80, 400) table; every cell must be all zero (invalid) or all finite and > 0."""
        table = np.asarray(table)
        if table.shape not in ((TABLE_ROWS, TABLE_COLS, DEPTH_BINS), (TABLE_ROWS, FLAT_WIDTH)):
            raise CalibrationError(f"{source}: table has shape {table.shape}; expected (80, 80, 5) or (80, 400)")
        cells = table.reshape(TABLE_ROWS, TABLE_COLS, DEPTH_BINS).astype(np.float64)
        if not np.all(np.isfinite(cells)):
            raise CalibrationError(f"{source}: table has non-finite factors")
        valid = np.any(cells != 0, axis=-1)
        bad = valid & np.any(cells <= 0, axis=-1)
        if bad.any():
            row, col = (int(v) for v in np.argwhere(bad)[0])
            raise CalibrationError(f"{source}: {int(bad.sum())} valid cells have non-positive factors "
                                   f"(first: row {row}, column {col}: {cells[row, col].tolist()})")
        try:
            stride = redwood_lookup_stride(layout)
        except ValueError as err:
            raise CalibrationError(f"{source}: {err}") from err
        return cls(flat_lookup_table(cells, layout), stride, source)

    @classmethod
    def from_spec(cls, spec: str, noise: SensorNoiseConfig, layout: str | None = None) -> DepthCalibration:
        """``spec``: 'sensor' (``from_sensor``), 'fit' (the package's fitted table), 'none' or an .npy path;
        ``layout`` defaults to the sensor's."""
        layout = noise.redwood_table_layout if layout is None else layout
        if spec == "none":
            return cls.identity()
        if spec == "sensor":
            return cls.from_table(_load(noise.redwood_table_path), layout, noise.redwood_table_path or "fit")
        if spec == "fit":
            return cls.from_table(_load(None), layout, "fit")
        return cls.from_file(spec, layout)

    def undistort(self, depth_m: np.ndarray) -> np.ndarray:
        """True depth (H, W) float64 metres from observed depth (H, W) metres; 0 (or below) = invalid stays 0.

        Solves ``d = d_obs * f(pixel, d)``: f is linear in d between bin centres, f = alpha + beta d, so within
        the bin of the current d the root is d_obs alpha / (1 - d_obs beta); ``iterations`` such steps from
        d = d_obs settle the bin (the answer is then exact). Pixels whose cell has a zero factor in any of its five
        slots, or where no consistent root is found (only where f rises faster than 1 / d_obs per metre, so the
        sensor maps two depths to one reading), come out 0. The identity returns ``depth_m`` as float64.
        """
        observed = np.where(depth_m > 0, depth_m, 0.0).astype(np.float64)
        if self.flat is None:
            return observed
        shape = depth_m.shape
        if shape not in self._cells:
            self._cells[shape] = _cells(*shape, self.flat, self.stride)
        alpha, beta, invertible = self._cells[shape]
        d = observed
        for _ in range(self.iterations):
            a, b = _line(alpha, beta, d)
            denom = 1.0 - observed * b
            d = np.divide(observed * a, denom, out=observed.copy(), where=denom > 0)
            d = np.clip(d, 0.0, 2.0 * MAX_DEPTH_M)
        a, b = _line(alpha, beta, d)
        consistent = np.abs(d - observed * (a + b * d)) <= 1e-9 * d
        return np.where(invertible & consistent & (observed > 0), d, 0.0)


def _load(path: str | None) -> np.ndarray:
    """The (80, 80, 5) table via the renderer's loader (``load_redwood_table``); its errors become CalibrationError."""
    try:
        return load_redwood_table(path)
    except ValueError as err:
        raise CalibrationError(str(err)) from err


def _line(alpha: np.ndarray, beta: np.ndarray, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(alpha, beta) (H, W) of each pixel's multiplier line f = alpha + beta d on the bin of ``depth_m`` (H, W),
    from the per-bin lines (H, W, 6) of ``_cells``."""
    index = np.minimum(((depth_m + 1.0) / 2.0).astype(np.intp), BIN_LINES - 1)
    index += np.arange(0, depth_m.size * BIN_LINES, BIN_LINES).reshape(depth_m.shape)
    return np.take(alpha, index), np.take(beta, index)


def _cells(height: int, width: int, flat: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel of an (H, W) frame the sensor model's multiplier as lines f = alpha + beta d, one per depth bin
    i2 = int((d + 1) / 2) = 0 .. 5 (the last holds for all d >= 9 m): alpha, beta (H, W, 6) float64; and whether
    all five slots its cell can read are at least MIN_FACTOR, (H, W) bool. The cell is that of ``redwood_noise``
    step 3 without jitter; between bin centres 2 i1 + 1 and 2 i1 + 3 m (i1 = i2 - 1) f interpolates T[clamp(i1)]
    and T[min(i2, 4)]."""
    flat = flat.reshape(-1).astype(np.float64)
    rows = np.arange(height, dtype=np.float64)[:, None]
    cols = np.arange(width, dtype=np.float64)[None, :]
    model_y = (rows / max(height - 1.0, 1.0) * (REDWOOD_MODEL_HEIGHT_PX - 1.0) + 0.5).astype(np.intp)
    model_x = (cols / max(width - 1.0, 1.0) * (REDWOOD_MODEL_WIDTH_PX - 1.0) + 0.5).astype(np.intp)
    base = (model_y // REDWOOD_CELL_H_PX) * FLAT_WIDTH + (model_x // REDWOOD_CELL_W_PX) * stride
    slots = flat[base[..., None] + np.arange(DEPTH_BINS)]
    i2 = np.arange(BIN_LINES)
    i1 = i2 - 1
    lo = slots[..., np.clip(i1, 0, DEPTH_BINS - 1)]
    hi = slots[..., np.minimum(i2, DEPTH_BINS - 1)]
    beta = 0.5 * (hi - lo)
    return lo - (2.0 * i1 + 1.0) * beta, beta, np.all(slots >= MIN_FACTOR, axis=-1)
