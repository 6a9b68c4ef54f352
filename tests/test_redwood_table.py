"""Redwood distortion table: the fitted stand-in, its error against the official file, layouts, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapless.devices import (
    evaluate_redwood_model,
    fit_redwood_model,
    flat_lookup_table,
    load_fit_params,
    load_redwood_table,
    redwood_fit_errors,
    redwood_lookup_stride,
)

OFFICIAL = Path("/work/shared/data/redwood-depth-dist-model.npy")
needs_official = pytest.mark.skipif(not OFFICIAL.is_file(), reason="official Redwood table not available")


def _expected_valid() -> np.ndarray:
    """The official table's valid cells: rows 2..77 x columns 1..75, minus row 2 columns 55..75."""
    valid = np.zeros((80, 80), dtype=bool)
    valid[2:78, 1:76] = True
    valid[2, 55:76] = False
    return valid


def test_fitted_table_shape_and_valid_region() -> None:
    table = load_redwood_table(None)
    assert table.shape == (80, 80, 5) and table.dtype == np.float32
    valid = _expected_valid()
    assert np.all(table[~valid] == 0.0)
    assert np.all((table[valid] > 0.8) & (table[valid] < 1.2))


def test_package_data_is_compact() -> None:
    """The npz holds a few hundred parameters, not the 32,000 table values."""
    params = load_fit_params()
    assert sum(v.size for v in params.values()) <= 300


@needs_official
def test_fit_error_against_official_table() -> None:
    """Bounds a little above the figures stated in mapless.devices' docstring (RMSE 0.0065, max 0.167)."""
    errors = redwood_fit_errors(load_redwood_table(None), load_redwood_table(str(OFFICIAL)))
    assert errors["valid_cells"] == 5679
    assert errors["validity_mismatch_fraction"] == 0.0
    assert errors["rmse"] < 0.007
    assert errors["max_abs"] < 0.17
    assert np.all(np.array(errors["rmse_per_bin"]) < [0.0015, 0.003, 0.0045, 0.007, 0.0125])


@needs_official
def test_refit_reproduces_package_data() -> None:
    official = load_redwood_table(str(OFFICIAL))
    params = fit_redwood_model(official)
    stored = load_fit_params()
    np.testing.assert_allclose(params["coef"], stored["coef"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(params["valid_box"], stored["valid_box"])
    np.testing.assert_array_equal(params["invalid_boxes"], stored["invalid_boxes"])


@needs_official
def test_official_file_loads_as_80x80x5() -> None:
    raw = np.load(OFFICIAL)
    table = load_redwood_table(str(OFFICIAL))
    assert table.shape == (80, 80, 5) and table.dtype == np.float32
    np.testing.assert_array_equal(table.reshape(80, 400), raw)
    assert np.array_equal(table.reshape(80, 80, 5)[..., 0] != 0, _expected_valid())


def test_fit_recovers_a_polynomial_table_exactly() -> None:
    """A table that is itself a low-degree polynomial on an irregular region is fitted to rounding error."""
    rows, cols = np.meshgrid(np.arange(80) / 79.0, np.arange(80) / 79.0, indexing="ij")
    bins = [1.0 + 0.01 * k * (rows**2 - cols**3 + rows * cols) for k in range(5)]
    table = np.stack(bins, axis=-1)
    valid = _expected_valid()
    valid[40:42, 10:12] = False
    table[~valid] = 0.0
    params = fit_redwood_model(table)
    assert params["valid_box"].tolist() == [2, 77, 1, 75]
    assert params["invalid_boxes"].tolist() == [[2, 2, 55, 75], [40, 41, 10, 11]]
    fitted = evaluate_redwood_model(params)
    errors = redwood_fit_errors(fitted, table.astype(np.float32))
    assert errors["validity_mismatch_fraction"] == 0.0
    assert errors["max_abs"] < 1e-6


@pytest.mark.parametrize("layout, stride", [("v0.1.7", 4), ("80x80x5", 5)])
def test_flat_lookup_layouts(layout: str, stride: int) -> None:
    table = np.arange(80 * 80 * 5, dtype=np.float32).reshape(80, 80, 5)
    flat = flat_lookup_table(table, layout)
    assert flat.shape == (80, 400) and flat.dtype == np.float32
    assert redwood_lookup_stride(layout) == stride
    np.testing.assert_array_equal(flat, table.reshape(80, 400))
    np.testing.assert_array_equal(flat_lookup_table(table.reshape(80, 400), layout), flat)
    yb, xb, k = 7, 13, 3
    value = flat.reshape(-1)[yb * 400 + xb * stride + k]
    if layout == "80x80x5":
        assert value == table[yb, xb, k]
    else:
        true_col, true_bin = divmod(4 * xb + k, 5)  # v0.1.7 reads true cell (yb, (4 xb + k) // 5)
        assert value == table[yb, true_col, true_bin]


def test_unknown_layout_rejected() -> None:
    with pytest.raises(ValueError, match="unknown redwood table layout"):
        redwood_lookup_stride("80x100x4")
    with pytest.raises(ValueError, match="unknown redwood table layout"):
        flat_lookup_table(np.zeros((80, 400), np.float32), "bad")


def test_bad_files_name_the_file(tmp_path: Path) -> None:
    (tmp_path / "text.npy").write_text("not an array\n")
    (tmp_path / "empty.npy").write_bytes(b"")
    np.save(tmp_path / "shape.npy", np.ones((80, 80), np.float32))
    np.save(tmp_path / "ints.npy", np.ones((80, 400), np.int32))
    nans = np.ones((80, 400), np.float32)
    nans[3, 4] = np.nan
    np.save(tmp_path / "nans.npy", nans)
    np.save(tmp_path / "negative.npy", -np.ones((80, 400), np.float32))
    with (tmp_path / "archive.npy").open("wb") as f:
        np.savez(f, table=np.ones((80, 400), np.float32))
    problems = {
        "missing.npy": "no such file",
        "text.npy": "not a .npy",
        "empty.npy": "not a .npy",
        "shape.npy": "shape (80, 80)",
        "ints.npy": "dtype int32",
        "nans.npy": "non-finite",
        "negative.npy": "negative",
        "archive.npy": ".npz archive",
    }
    for name, problem in problems.items():
        path = str(tmp_path / name)
        with pytest.raises(ValueError) as info:
            load_redwood_table(path)
        message = str(info.value)
        assert message.startswith(f"{path}: ") and problem in message, message
