"""Procedural textures: shape, determinism, seamless tiling, trackable content and speed."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from mapless.scenes.textures import TEXTURE_KINDS, make_texture, make_texture_array

REQUIRED_KINDS = {
    "wood_planks", "floor_tiles", "carpet", "plaster", "wallpaper_stripes", "wallpaper_pattern",
    "brick", "concrete", "fabric", "marble", "parquet", "metal_panel",
}
NOISE_KINDS = ("plaster", "concrete", "carpet", "marble")
"""Kinds without a cell pattern: a crop of a larger texture is not periodic at the crop size."""
SEEDS = range(16)


def _texture(kind: str, size: int = 128, seed: int = 0) -> np.ndarray:
    return make_texture(kind, size, np.random.default_rng(seed))


def _luminance(image: np.ndarray) -> np.ndarray:
    """(S, S) float64 Rec. 601 luma, 0-255."""
    return image.astype(np.float64) @ np.array([0.299, 0.587, 0.114])


def _adjacent_and_wrap(image: np.ndarray, axis: int) -> tuple[np.ndarray, float]:
    """Mean absolute RGB difference of each interior pair of adjacent rows (axis 0) or columns (axis 1), and of
    the wrap-around pair (last, first)."""
    f = np.moveaxis(image.astype(np.float64), axis, 0)
    interior = np.abs(np.diff(f, axis=0)).mean(axis=(1, 2))
    return interior, float(np.abs(f[-1] - f[0]).mean())


def _seam_rank(image: np.ndarray, axis: int) -> float:
    """Fraction of interior adjacent pairs that differ less than the wrap-around pair; ~uniform in [0, 1] for a
    periodic texture, 1.0 for a seam that is a discontinuity."""
    interior, wrap = _adjacent_and_wrap(image, axis)
    return float((interior < wrap).mean())


def test_kinds_cover_the_materials_of_a_house():
    assert REQUIRED_KINDS <= set(TEXTURE_KINDS)
    assert len(set(TEXTURE_KINDS)) == len(TEXTURE_KINDS)


@pytest.mark.parametrize("kind", TEXTURE_KINDS)
@pytest.mark.parametrize("size", [32, 64, 128, 512])
def test_shape_and_dtype(kind, size):
    image = _texture(kind, size)
    assert image.shape == (size, size, 3)
    assert image.dtype == np.uint8


@pytest.mark.parametrize("kind", TEXTURE_KINDS)
def test_same_seed_same_texture_different_seed_different_texture(kind):
    first, again, other = _texture(kind, seed=7), _texture(kind, seed=7), _texture(kind, seed=8)
    np.testing.assert_array_equal(first, again)
    assert np.abs(first.astype(np.int16) - other).mean() > 2.0


def test_texture_array_stacks_the_same_draws_as_single_calls():
    kinds = ["brick", "carpet", "brick", "marble"]
    stacked = make_texture_array(kinds, 64, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    assert stacked.shape == (4, 64, 64, 3) and stacked.dtype == np.uint8
    for layer, kind in zip(stacked, kinds):
        np.testing.assert_array_equal(layer, make_texture(kind, 64, rng))
    assert not np.array_equal(stacked[0], stacked[2])  # one stream: the second brick wall is a new one
    assert make_texture_array([], 64, np.random.default_rng(0)).shape == (0, 64, 64, 3)


def test_unknown_kind_names_itself_and_the_known_kinds():
    with pytest.raises(ValueError, match="lava") as info:
        make_texture("lava", 64, np.random.default_rng(0))
    assert all(kind in str(info.value) for kind in TEXTURE_KINDS)


@pytest.mark.parametrize("size", [16, 48, 100, 1024])
def test_size_must_be_a_power_of_two_in_range(size):
    with pytest.raises(ValueError, match=str(size)):
        make_texture("brick", size, np.random.default_rng(0))
    with pytest.raises(ValueError, match=str(size)):
        make_texture_array([], size, np.random.default_rng(0))


@pytest.mark.parametrize("kind", TEXTURE_KINDS)
@pytest.mark.parametrize("size", [64, 128])
def test_seam_is_like_an_interior_edge(kind, size):
    """Tileability, per texture: the wrap-around difference (last vs first row, last vs first column) is at most
    3x the mean difference of adjacent interior rows/columns. Over 16 seeds the seam's rank among the interior
    differences averages at most 0.75 (a periodic texture's seam ranks ~uniformly, mean 0.5, standard error
    0.29 / sqrt(16) = 0.07; a discontinuous seam ranks 1.0, see the control test below)."""
    ranks = []
    for seed in SEEDS:
        image = _texture(kind, size, seed)
        for axis in (0, 1):
            interior, wrap = _adjacent_and_wrap(image, axis)
            assert wrap <= 3.0 * interior.mean(), f"seed {seed} axis {axis}: seam {wrap:.1f} vs {interior.mean():.1f}"
            ranks.append(_seam_rank(image, axis))
    assert np.mean(ranks) <= 0.75


@pytest.mark.parametrize("kind", NOISE_KINDS)
def test_seam_rank_detects_a_non_periodic_texture(kind):
    """Control for the tileability test: a 128 crop of a 256 texture has a real seam and ranks near 1."""
    ranks = [
        _seam_rank(_texture(kind, 256, seed)[:128, :128], axis) for seed in range(8) for axis in (0, 1)
    ]
    assert np.mean(ranks) >= 0.9


@pytest.mark.parametrize("kind", TEXTURE_KINDS)
def test_content_is_trackable_structure(kind):
    """Not flat: every channel's std >= 2.5 levels and RMS luma gradient >= 3 levels/pixel. Structure beyond
    the finest scale: std of 8x8 block means of luma >= 1. Not i.i.d. noise: the lag-1 correlation of luma is
    >= 0.2 along both axes (i.i.d. pixels give ~0 +- 0.01 at 128x128)."""
    for seed in range(8):
        image = _texture(kind, 128, seed)
        assert image.reshape(-1, 3).astype(np.float64).std(axis=0).min() >= 2.5
        luma = _luminance(image)
        gradient = np.sqrt((np.diff(luma, axis=0) ** 2).mean() + (np.diff(luma, axis=1) ** 2).mean())
        assert gradient >= 3.0
        assert luma.reshape(16, 8, 16, 8).mean(axis=(1, 3)).std() >= 1.0
        centred = luma - luma.mean()
        for lag_pairs in ((centred[1:], centred[:-1]), (centred[:, 1:], centred[:, :-1])):
            correlation = (lag_pairs[0] * lag_pairs[1]).mean() / centred.var()
            assert correlation >= 0.2, f"seed {seed}: lag-1 correlation {correlation:.2f}"


def test_white_noise_fails_the_correlation_bound():
    """Control for the structure test: i.i.d. pixels are uncorrelated with their neighbours."""
    centred = np.random.default_rng(0).normal(size=(128, 128))
    assert abs((centred[1:] * centred[:-1]).mean() / centred.var()) < 0.05


def test_kinds_differ_from_each_other():
    """Same seed, different kinds: mean absolute RGB difference >= 10 levels for every pair."""
    images = {kind: _texture(kind, 128, 5).astype(np.int16) for kind in TEXTURE_KINDS}
    for a, b in itertools.combinations(TEXTURE_KINDS, 2):
        assert np.abs(images[a] - images[b]).mean() >= 10.0, (a, b)


def test_speed_at_128():
    """A 128x128 texture takes ~2-5 ms on one core; the bound (20 ms mean, best of 3 rounds) leaves room for
    a loaded CI machine."""
    rng = np.random.default_rng(0)
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for kind in TEXTURE_KINDS:
            make_texture(kind, 128, rng)
        best = min(best, (time.perf_counter() - start) / len(TEXTURE_KINDS))
    assert best < 0.020
