"""The moderngl renderer: analytic depth, image orientation, determinism, and the sensor-noise shader against the
numpy reference (mapless.sim.sensor_noise) and against exact distributions.

Geometry tests use odd resolutions (65 x 37, 641 x 361) so that the centre pixel's ray is the optical axis
(RENDERER_FACTS "Center pixel"). Depth tolerances: 1 mm (the R32F linear-z target is exact to float precision).

Noise tests render four scenes at the CPU preset's 160 x 90 -- a textured room (depths 1-12 m, beyond the 10 m
Redwood limit at the far wall), a fronto-parallel wall at 2 m, the floor seen under the -20 deg tilt, and a wall
seen obliquely -- with S seeds each, and apply the numpy reference to the clean render with a fixed Generator.
Every comparison allows Z standard errors of the difference, the standard errors estimated from the samples
(conservative: the pixel set is fixed, so the between-pixel spread also enters the estimate).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats
from scipy.special import ndtr

from mapless.config import CPU, SensorNoiseConfig
from mapless.devices import flat_lookup_table, load_redwood_table, redwood_lookup_stride
from mapless.geometry import pitch_rotation, pixel_rays, yaw_rotation
from mapless.scenes.mesh import SceneMesh
from mapless.scenes.shapes import Material, box, quad, shade, with_textures
from mapless.scenes.textures import make_texture_array
from mapless.sim.renderer import Renderer
from mapless.sim.sensor_noise import (
    clip_and_normalize_depth,
    redwood_noise,
    sample_gaussian_rgb_noise,
    sample_redwood_noise,
)

NO_TEXTURES = np.zeros((0, 1, 1, 3), np.uint8)
NOISELESS = SensorNoiseConfig(rgb_intensity=0.0, redwood_enabled=False)
CAM_ODD = replace(CPU.camera, width=65, height=37, pitch_deg=0.0)
DEPTH_TOL_M = 1e-3
Z = 5.0  # standard errors allowed in every statistical comparison
SEEDS = 49  # frames per scene in the noise statistics (odd: per-pixel medians are sample values)
LAYOUTS = ("v0.1.7", "80x80x5")


def _mesh(parts) -> SceneMesh:
    return with_textures(parts, NO_TEXTURES)


def _wall_at_z(z: float, tint=(0.7, 0.5, 0.3), half=30.0):
    """Large wall in the plane z = const, facing +z."""
    return quad(np.array([(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)]), Material(-1, tint),
                facing=np.array([0.0, 0.0, 1.0]))


def _floor(y: float = 0.0, half: float = 60.0, tint=(0.7, 0.5, 0.3)):
    return quad(np.array([(-half, y, half), (half, y, half), (half, y, -half), (-half, y, -half)]), Material(-1, tint))


def _pose(x=0.0, y=0.0, z=0.0, yaw=0.0) -> np.ndarray:
    return np.array([x, y, z, yaw], dtype=np.float64)


def _centre(img):
    return img[img.shape[0] // 2, img.shape[1] // 2]


# ----------------------------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("dist", [0.5, 2.0, 7.3])
@pytest.mark.parametrize("yaw", [0.0, 0.4, -0.9])
def test_centre_pixel_depth_of_a_wall(dist, yaw):
    """Wall z = -dist, camera level at yaw: the optical axis meets it at z-depth dist / cos(yaw)."""
    r = Renderer(CAM_ODD)
    r.set_scene(_mesh([_wall_at_z(-dist)]))
    _, depth = r.render_clean(_pose(0.0, 0.0, 0.0, yaw))
    assert depth.dtype == np.float32 and depth.shape == (37, 65)
    assert abs(float(_centre(depth)) - dist / math.cos(yaw)) < DEPTH_TOL_M
    r.release()


def test_fronto_parallel_wall_is_z_depth_everywhere():
    """Depth is z-depth (not range): every pixel of a fronto-parallel wall reads its distance, at 641 x 361."""
    cam = replace(CPU.camera, width=641, height=361, pitch_deg=0.0)
    r = Renderer(cam)
    r.set_scene(_mesh([_wall_at_z(-4.0), _wall_at_z(7.0)]))
    _, depth = r.render_clean(_pose(1.0, 0.3, 1.0, 0.0))  # wall 5 m ahead
    np.testing.assert_allclose(depth, 5.0, atol=DEPTH_TOL_M)
    _, depth = r.render_clean(_pose(1.0, 0.3, 1.0, math.pi))  # turned around: the other wall, 6 m
    np.testing.assert_allclose(depth, 6.0, atol=DEPTH_TOL_M)
    assert abs(float(_centre(depth)) - 6.0) < 1e-5
    r.release()


def test_wall_along_x_at_yaw_ninety():
    r = Renderer(CAM_ODD)
    wall = quad(np.array([(-3.0, -5, -30), (-3.0, -5, 30), (-3.0, 5, 30), (-3.0, 5, -30)]), Material(-1))
    r.set_scene(_mesh([wall]))
    _, depth = r.render_clean(_pose(0.5, 0.0, 0.0, math.pi / 2))  # faces -x, the wall is 3.5 m ahead
    assert abs(float(_centre(depth)) - 3.5) < DEPTH_TOL_M
    _, depth = r.render_clean(_pose(0.5, 0.0, 0.0, -math.pi / 2))  # faces +x: nothing there
    assert float(depth.max()) == 0.0
    r.release()


@pytest.mark.parametrize("size", [(65, 37), (161, 91)])
def test_tilted_floor_matches_ray_plane_depth(size):
    """Camera at 0.88 m pitched -20 deg over the floor y = 0.5: every floor pixel's z-depth equals the analytic
    ray-plane intersection through the pixel centre (geometry.pixel_rays), within 1 mm."""
    w, h = size
    cam = replace(CPU.camera, width=w, height=h)
    r = Renderer(cam)
    r.set_scene(_mesh([_floor(0.5, half=80.0)]))
    rng = np.random.default_rng(0)
    for _ in range(3):
        pose = _pose(rng.uniform(-3, 3), 0.5, rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi))
        _, depth = r.render_clean(pose)
        rays = pixel_rays(w, h, cam.hfov_deg)  # z component -1: the ray parameter is the z-depth
        world = rays @ (yaw_rotation(pose[3]) @ pitch_rotation(math.radians(cam.pitch_deg))).T
        with np.errstate(divide="ignore"):
            t = np.where(world[..., 1] < 0, -cam.mount_height_m / world[..., 1], np.inf)
        # 1 mm within the sensor's 10 m range; beyond, grazing rays to 40 m (well inside the 160 m floor quad)
        # within float32 interpolation precision (relative 2e-4)
        near, far = t < 10.0, (t >= 10.0) & (t < 40.0)
        assert near.sum() > 0.5 * w * h and far.sum() > 0
        np.testing.assert_allclose(depth[near], t[near], atol=DEPTH_TOL_M, rtol=0)
        np.testing.assert_allclose(depth[far], t[far], rtol=2e-4)
        assert np.all(depth[np.isinf(t)] == 0.0)  # above the horizon: nothing hit
    r.release()


def _coloured_room():
    """Room [-2, 2] x [0, 2.6] x [-3, 3] with a red floor, blue ceiling, green -x wall, yellow +x wall, grey ends."""
    x0, x1, z0, z1, hh = -2.0, 2.0, -3.0, 3.0, 2.6
    red, blue, green, yellow, grey = (Material(-1, c) for c in
                                      ((1, 0, 0), (0, 0, 1), (0, 1, 0), (1, 1, 0), (0.5, 0.5, 0.5)))
    return _mesh([
        quad(np.array([(x0, 0, z1), (x1, 0, z1), (x1, 0, z0), (x0, 0, z0)]), red),
        quad(np.array([(x0, hh, z0), (x1, hh, z0), (x1, hh, z1), (x0, hh, z1)]), blue),
        quad(np.array([(x0, 0, z1), (x0, 0, z0), (x0, hh, z0), (x0, hh, z1)]), green),
        quad(np.array([(x1, 0, z0), (x1, 0, z1), (x1, hh, z1), (x1, hh, z0)]), yellow),
        quad(np.array([(x0, 0, z0), (x1, 0, z0), (x1, hh, z0), (x0, hh, z0)]), grey),
        quad(np.array([(x1, 0, z1), (x0, 0, z1), (x0, hh, z1), (x1, hh, z1)]), grey),
    ])


def test_image_is_upright_and_not_mirrored():
    cam = replace(CPU.camera, width=65, height=37, pitch_deg=0.0, hfov_deg=120.0)
    r = Renderer(cam)
    r.set_scene(_coloured_room())
    rgb, depth = r.render_clean(_pose(0.0, 0.0, 2.0, 0.0))  # looking along -z down the room
    mid_row, mid_col = 37 // 2, 65 // 2

    def expect(pixel, tint, normal):
        want = np.round(np.clip(np.asarray(tint) * shade(np.asarray(normal, float)), 0, 1) * 255)
        np.testing.assert_allclose(pixel.astype(float), want, atol=1.0)

    expect(rgb[-1, mid_col], (1, 0, 0), (0, 1, 0))  # bottom row: the floor
    expect(rgb[0, mid_col], (0, 0, 1), (0, -1, 0))  # top row: the ceiling
    expect(rgb[mid_row, 0], (0, 1, 0), (1, 0, 0))  # left column: the -x wall (the agent's left)
    expect(rgb[mid_row, -1], (1, 1, 0), (-1, 0, 0))  # right column: the +x wall
    # Below the far wall (5 m), the floor's z-depth grows toward the horizon, i.e. upward in the image.
    column = depth[mid_row + 1:, mid_col].astype(np.float64)
    floor_part = column[column < 4.99]
    assert len(floor_part) > 10 and np.all(np.diff(floor_part) < 0)
    # Turning left by 90 deg the agent faces -x: the green wall is straight ahead.
    rgb, _ = r.render_clean(_pose(0.0, 0.0, 2.0, math.pi / 2))
    expect(rgb[mid_row, mid_col], (0, 1, 0), (1, 0, 0))
    r.release()


def test_left_object_appears_in_left_columns():
    """A box 1 m left of the optical axis (world -x at yaw 0) shows in the left half only."""
    r = Renderer(CAM_ODD)
    r.set_scene(_mesh([_wall_at_z(-6.0), box((-1.4, 0.5, -3.4), (-0.6, 1.3, -2.6), Material(-1, (1, 0, 0)))]))
    _, depth = r.render_clean(_pose())
    near = depth < 5.0
    cols = np.nonzero(near.any(axis=0))[0]
    assert len(cols) > 3 and cols.max() < 65 // 2
    rows = np.nonzero(near.any(axis=1))[0]  # the box spans 0.5-1.3 m; the camera is at 0.88 m: both halves
    assert rows.min() < 37 // 2 < rows.max()
    r.release()


def test_render_requires_a_scene():
    r = Renderer(CAM_ODD)
    with pytest.raises(RuntimeError, match="set_scene"):
        r.render_clean(_pose())
    r.release()


# ----------------------------------------------------------------------------------------------- scenes for noise
def _textured_room():
    tex = make_texture_array(["wood_planks", "brick", "wallpaper_stripes", "plaster"], 64, np.random.default_rng(0))
    x0, x1, z0, z1, hh = -3.0, 3.0, -11.5, 2.0, 2.6
    floor_m, brick, paper, plaster = (Material(i, (1, 1, 1), s) for i, s in enumerate((0.7, 0.8, 1.0, 1.0)))
    parts = [
        quad(np.array([(x0, 0, z1), (x1, 0, z1), (x1, 0, z0), (x0, 0, z0)]), floor_m),
        quad(np.array([(x0, hh, z0), (x1, hh, z0), (x1, hh, z1), (x0, hh, z1)]), plaster),
        quad(np.array([(x0, 0, z0), (x1, 0, z0), (x1, hh, z0), (x0, hh, z0)]), brick),
        quad(np.array([(x0, 0, z1), (x0, 0, z0), (x0, hh, z0), (x0, hh, z1)]), paper),
        quad(np.array([(x1, 0, z0), (x1, 0, z1), (x1, hh, z1), (x1, hh, z0)]), paper),
        box((0.8, 0.0, -4.0), (1.6, 0.9, -3.2), brick),
    ]
    return with_textures(parts, tex)


def _noise_scenes():
    """name -> (mesh, pose, pitch_deg)."""
    return {
        "room": (_textured_room(), _pose(0.4, 0.0, 0.5, 0.15), -20.0),
        "wall2m": (_mesh([_wall_at_z(-2.0)]), _pose(), 0.0),
        "floor": (_mesh([_floor()]), _pose(), -20.0),
        # 0.7 m from a wall seen 1.2 rad off its normal: z-depth 0.7-10+ m, ~6 quantization steps per 2 columns
        "oblique": (_mesh([_wall_at_z(-0.7)]), _pose(0.0, 0.0, 0.0, 1.2), 0.0),
    }


class _Frames:
    """Clean render, S shader frames and S numpy-reference frames of one scene and table layout."""

    def __init__(self, mesh, pose, pitch, layout):
        cam = replace(CPU.camera, pitch_deg=pitch)
        noise = SensorNoiseConfig(redwood_table_layout=layout)
        r = Renderer(cam, noise)
        r.set_scene(mesh)
        self.cam = cam
        self.rgb0, self.depth0 = r.render_clean(pose)
        frames = [r.render(pose, seed) for seed in range(SEEDS)]
        r.release()
        self.rgb = np.stack([f[0] for f in frames])
        self.depth = self._metric(np.stack([f[1] for f in frames]))
        flat = flat_lookup_table(load_redwood_table(noise.redwood_table_path), layout)
        stride = redwood_lookup_stride(layout)
        rng = np.random.default_rng(2021)
        ref_rgb, ref_depth = [], []
        for _ in range(SEEDS):
            ref_rgb.append(sample_gaussian_rgb_noise(self.rgb0, noise.rgb_intensity, rng))
            noisy = sample_redwood_noise(self.depth0, flat, stride, noise.redwood_multiplier, rng)
            obs = clip_and_normalize_depth(noisy, cam.min_depth_m, cam.max_depth_m, cam.normalize_depth)
            ref_depth.append(obs[..., 0])
        self.ref_rgb = np.stack(ref_rgb)
        self.ref_depth = self._metric(np.stack(ref_depth))
        # The noise-free Redwood output at each pixel (no jitter, no disparity noise): the value a frame shows
        # at pixel p when its jitter lands on pixel q and the disparity noise does not change the rounding is
        # noise_free[q].
        zeros = np.zeros((*self.depth0.shape, 3), np.float32)
        self.noise_free = self._metric(clip_and_normalize_depth(
            redwood_noise(self.depth0, zeros, flat, stride, noise.redwood_multiplier),
            cam.min_depth_m, cam.max_depth_m, cam.normalize_depth)[..., 0])

    def _metric(self, obs):
        """Normalized observation -> metres, invalid (0) -> 0."""
        c = self.cam
        metres = obs.astype(np.float64) * (c.max_depth_m - c.min_depth_m) + c.min_depth_m
        return np.where(obs > 0, metres, 0.0).astype(np.float32)


@pytest.fixture(scope="module")
def frames():
    """frames(scene, layout) -> _Frames, rendered once per module."""
    cache: dict[tuple[str, str], _Frames] = {}

    def get(scene: str, layout: str) -> _Frames:
        if (scene, layout) not in cache:
            mesh, pose, pitch = _noise_scenes()[scene]
            cache[scene, layout] = _Frames(mesh, pose, pitch, layout)
        return cache[scene, layout]

    yield get
    cache.clear()


def _mean_sd_se(x: np.ndarray) -> tuple[float, float, float, float]:
    """Mean, sd, and their standard errors (sd's from the fourth central moment)."""
    x = np.asarray(x, dtype=np.float64).ravel()
    n = x.size
    m, s = float(x.mean()), float(x.std())
    m4 = float(((x - m) ** 4).mean())
    return m, s, s / math.sqrt(n), math.sqrt(max(m4 - s**4, 0.0) / n) / (2 * max(s, 1e-12))


def _assert_same_mean_sd(a: np.ndarray, b: np.ndarray, what: str) -> None:
    ma, sa, sema, sesa = _mean_sd_se(a)
    mb, sb, semb, sesb = _mean_sd_se(b)
    assert abs(ma - mb) <= Z * math.hypot(sema, semb) + 1e-9, (what, "mean", ma, mb, math.hypot(sema, semb))
    assert abs(sa - sb) <= Z * math.hypot(sesa, sesb) + 1e-9, (what, "sd", sa, sb, math.hypot(sesa, sesb))


def _assert_same_fraction(ka: float, na: int, kb: float, nb: int, what: str) -> None:
    pa, pb = ka / na, kb / nb
    p = (ka + kb) / (na + nb)
    se = math.sqrt(max(p * (1 - p), 1e-12) * (1 / na + 1 / nb))
    assert abs(pa - pb) <= Z * se + 1e-12, (what, pa, pb, se)


# ----------------------------------------------------------------------------------------------- determinism
def test_same_pose_gives_identical_images():
    r = Renderer(replace(CPU.camera, width=65, height=37), SensorNoiseConfig())
    r.set_scene(_textured_room())
    pose = _pose(0.4, 0.0, 0.5, 0.15)
    rgb_a, depth_a = r.render_clean(pose)
    noisy_a = r.render(pose, 7)
    rng = np.random.default_rng(3)
    for _ in range(5):
        other = _pose(rng.uniform(-2, 2), 0.0, rng.uniform(-8, 1), rng.uniform(-3, 3))
        r.render_clean(other)
        r.render(other, int(rng.integers(1000)))
    rgb_b, depth_b = r.render_clean(pose)
    noisy_b = r.render(pose, 7)
    np.testing.assert_array_equal(rgb_a, rgb_b)
    np.testing.assert_array_equal(depth_a, depth_b)
    np.testing.assert_array_equal(noisy_a[0], noisy_b[0])
    np.testing.assert_array_equal(noisy_a[1], noisy_b[1])
    # A second renderer (same process, same context) gives the same frames.
    r2 = Renderer(replace(CPU.camera, width=65, height=37), SensorNoiseConfig())
    r2.set_scene(_textured_room())
    np.testing.assert_array_equal(r2.render_clean(pose)[1], depth_a)
    np.testing.assert_array_equal(r2.render(pose, 7)[0], noisy_a[0])
    r.release()
    r2.release()


def test_noise_is_a_function_of_the_seed():
    r = Renderer(replace(CPU.camera, width=65, height=37), SensorNoiseConfig())
    r.set_scene(_textured_room())
    pose = _pose(0.4, 0.0, 0.5, 0.15)
    rgb1, d1 = r.render(pose, 1)
    rgb2, d2 = r.render(pose, 2)
    rgb1b, d1b = r.render(pose, 1)
    np.testing.assert_array_equal(rgb1, rgb1b)
    np.testing.assert_array_equal(d1, d1b)
    assert np.mean(rgb1 != rgb2) > 0.9  # sd 25 levels: almost every value differs
    assert np.mean(d1 != d2) > 0.05
    assert rgb1.dtype == np.uint8 and rgb1.shape == (37, 65, 3)
    assert d1.dtype == np.float32 and d1.shape == (37, 65) and d1.min() >= 0.0 and d1.max() <= 1.0
    # Seeds are taken modulo 2**32.
    np.testing.assert_array_equal(r.render(pose, 5 + 2**32)[0], r.render(pose, 5)[0])
    r.release()


def test_noise_disabled_render_is_clipped_clean_render():
    small = replace(CPU.camera, width=65, height=37)
    for cam in (small, replace(small, normalize_depth=False)):
        r = Renderer(cam, NOISELESS)
        r.set_scene(_textured_room())
        for pose in (_pose(0.4, 0.0, 0.5, 0.15), _pose(-2.5, 0.0, -11.2, 0.3), _pose(0.0, 0.0, -5.0, 2.0)):
            rgb0, depth0 = r.render_clean(pose)
            rgb, depth = r.render(pose, 11)
            np.testing.assert_array_equal(rgb, rgb0)
            want = clip_and_normalize_depth(depth0, cam.min_depth_m, cam.max_depth_m, cam.normalize_depth)[..., 0]
            np.testing.assert_array_equal(depth, want)
        r.release()
    # The scene really has depths beyond the clip range (far wall at ~12 m) and the clip is exercised.
    r = Renderer(replace(CPU.camera, width=65, height=37), NOISELESS)
    r.set_scene(_textured_room())
    _, depth0 = r.render_clean(_pose(0.4, 0.0, 0.5, 0.15))
    _, depth = r.render(_pose(0.4, 0.0, 0.5, 0.15), 0)
    assert (depth0 > 10.0).any() and (depth == 1.0).any()
    r.release()


# ----------------------------------------------------------------------------------------------- RGB noise
def _exact_rgb_noise_moments(clean: np.ndarray, sigma: float) -> tuple[float, float]:
    """Mean and variance of out - clean pooled over pixels, out = uint8(clip(c/255 + sigma n, 0, 1) * 255)."""
    k = np.arange(256, dtype=np.float64)
    values, counts = np.unique(clean.ravel(), return_counts=True)
    m1 = m2 = 0.0
    for c, cnt in zip(values.astype(np.float64), counts):
        p = _exact_rgb_pmf(c, sigma)
        m1 += cnt * float(p @ (k - c))
        m2 += cnt * float(p @ (k - c) ** 2)
    m1, m2 = m1 / clean.size, m2 / clean.size
    return m1, m2 - m1 * m1


def _exact_rgb_pmf(c: float, sigma: float) -> np.ndarray:
    """P(out = k), k = 0..255: out = k iff k/255 <= c/255 + sigma n < (k+1)/255 (out = 255 iff >= 1)."""
    k = np.arange(256, dtype=np.float64)
    lo = ndtr((k / 255.0 - c / 255.0) / sigma)
    hi = ndtr(((k + 1) / 255.0 - c / 255.0) / sigma)
    p = hi - lo
    p[0] = hi[0]
    p[255] = 1.0 - lo[255]
    return p


@pytest.mark.parametrize("scene", ["room", "wall2m", "floor"])
def test_rgb_noise_matches_reference_and_exact_moments(scene, frames):
    f = frames(scene, "v0.1.7")
    for ch in range(3):
        got = f.rgb[..., ch].astype(np.float64) - f.rgb0[..., ch]
        ref = f.ref_rgb[..., ch].astype(np.float64) - f.rgb0[..., ch]
        _assert_same_mean_sd(got, ref, f"{scene} channel {ch}")
        mean, var = _exact_rgb_noise_moments(f.rgb0[..., ch], 0.1)
        m, s, sem, ses = _mean_sd_se(got)
        assert abs(m - mean) <= Z * sem, (ch, m, mean, sem)
        assert abs(s - math.sqrt(var)) <= Z * ses, (ch, s, math.sqrt(var), ses)


def test_rgb_noise_distribution_is_exact_on_a_flat_colour(frames):
    """The wall has one colour: the histogram of each channel over all pixels and frames fits the exact pmf
    (chi-square, bins with expected count >= 20 pooled; p > 1e-4)."""
    f = frames("wall2m", "v0.1.7")
    for ch in range(3):
        values = np.unique(f.rgb0[..., ch])
        assert len(values) == 1
        c = float(values[0])
        counts = np.bincount(f.rgb[..., ch].ravel(), minlength=256).astype(np.float64)
        expected = _exact_rgb_pmf(c, 0.1) * counts.sum()
        keep = expected >= 20
        obs = np.append(counts[keep], counts[~keep].sum())
        exp = np.append(expected[keep], expected[~keep].sum())
        chi2 = float(((obs - exp) ** 2 / exp).sum())
        p = stats.chi2.sf(chi2, len(obs) - 1)
        assert p > 1e-4, (ch, c, chi2, len(obs), p)


def test_rgb_noise_is_independent_across_channels_pixels_and_seeds(frames):
    f = frames("wall2m", "v0.1.7")
    noise = f.rgb.astype(np.float64) - f.rgb0
    flat = noise.reshape(-1, 3)
    bound = Z / math.sqrt(len(flat))  # sd of a sample correlation of independent variables is 1/sqrt(n)
    corr = np.corrcoef(flat.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < bound), corr
    for a, b, what in ((noise[:, :, :-1], noise[:, :, 1:], "horizontal"), (noise[:, :-1], noise[:, 1:], "vertical"),
                       (noise[:-1], noise[1:], "consecutive seeds")):
        rho = np.corrcoef(a[..., 0].ravel(), b[..., 0].ravel())[0, 1]
        assert abs(rho) < Z / math.sqrt(a[..., 0].size), (what, rho)
    # Depth (disparity) noise is independent of the blue noise (both come from one Box-Muller pair).
    valid = f.depth > 0
    rho = np.corrcoef(noise[..., 2][valid], (f.depth - f.depth0[None])[valid])[0, 1]
    assert abs(rho) < Z / math.sqrt(valid.sum()), rho


# ----------------------------------------------------------------------------------------------- Redwood noise
SCENES = ("room", "wall2m", "floor", "oblique")


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("scene", SCENES)
def test_redwood_invalid_pixels_match_reference(scene, layout, frames):
    f = frames(scene, layout)
    inv, ref_inv = f.depth == 0, f.ref_depth == 0
    n = inv.size
    assert 0.02 < ref_inv.mean() < 0.6  # the table's invalid border cells are in view
    _assert_same_fraction(inv.sum(), n, ref_inv.sum(), n, f"{scene} {layout} invalid fraction")
    # Per pixel: no pixel is invalid in (nearly) every frame for one and in (nearly) none for the other --
    # the table cells, their layout and the 10 m limit map to the same pixels.
    p, q = inv.mean(axis=0), ref_inv.mean(axis=0)
    assert not np.any((p >= 0.9) & (q <= 0.1)) and not np.any((q >= 0.9) & (p <= 0.1))


_DEPTH_BINS_M = ((0.5, 1.5), (1.5, 2.5), (2.5, 4.0), (4.0, 7.0), (7.0, 10.0))


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("scene", SCENES)
def test_redwood_depth_error_matches_reference(scene, layout, frames):
    """Mean and sd of the depth error (noisy - clean, valid pixels) in clean-depth bins, and the fraction of
    valid pixels in each bin."""
    f = frames(scene, layout)
    clean = np.broadcast_to(f.depth0[None], f.depth.shape).astype(np.float64)
    tested = 0
    for lo, hi in _DEPTH_BINS_M:
        in_bin = (clean >= lo) & (clean < hi)
        got, ref = in_bin & (f.depth > 0), in_bin & (f.ref_depth > 0)
        if in_bin.sum() < 5000:
            continue
        tested += 1
        _assert_same_fraction(got.sum(), in_bin.sum(), ref.sum(), in_bin.sum(), f"{scene} {layout} {lo}-{hi} m valid")
        _assert_same_mean_sd((f.depth - clean)[got], (f.ref_depth - clean)[ref], f"{scene} {layout} {lo}-{hi} m")
    assert tested >= 1


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("scene", SCENES)
def test_redwood_neighbour_value_frequencies_match_reference(scene, layout, frames):
    """How often a pixel's output equals the noise-free value of itself or of a neighbour (offset dy, dx): the
    joint effect of the jitter (which pixel is read), the 2 x 2 downsampling and the disparity noise."""
    f = frames(scene, layout)
    core = (slice(None), slice(3, -3), slice(3, -3))
    n = f.depth[core].size
    for dy in range(-2, 3):
        for dx in range(-2, 3):
            shifted = np.roll(f.noise_free, (-dy, -dx), axis=(0, 1))[None]
            same = lambda d: (np.isclose(d, shifted, rtol=1e-5, atol=0) & (d > 0))[core].sum()  # noqa: E731
            _assert_same_fraction(same(f.depth), n, same(f.ref_depth), n, f"{scene} {layout} offset {(dy, dx)}")


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("scene", SCENES)
def test_redwood_per_pixel_medians_match_reference(scene, layout, frames):
    """The per-pixel median over the frames (the table multiplier and the quantization level of each pixel)
    agrees with the reference on >= 90 % of the valid pixels and never differs by more than one disparity step
    (1/8 unit) -- a wrong table cell or bin would shift whole cells by one or more steps."""
    f = frames(scene, layout)
    med, ref_med = np.median(f.depth, axis=0), np.median(f.ref_depth, axis=0)
    both = (med > 0) & (ref_med > 0)
    assert both.mean() > 0.3
    same = np.isclose(med, ref_med, rtol=1e-5, atol=0)[both]
    assert same.mean() >= 0.9, same.mean()
    # In disparity steps: 35.130 * 8 / d is the integer denominator.
    steps = np.abs(35.130 * 8.0 / med[both] - 35.130 * 8.0 / ref_med[both])
    assert steps.max() <= 1.0 + 1e-3, steps.max()


def _source_block_frequencies(f: _Frames, depth: np.ndarray, axis: int) -> dict[str, tuple[int, int]]:
    """Along ``axis`` (1 rows, 2 columns), classify each output as read from its own 2 x 2 block, the block
    before, or the block after, by the nearest noise-free candidate in disparity. Returns, for even and odd
    positions, (count read from the block before / after as appropriate, number of samples)."""
    nf = f.noise_free
    size = nf.shape[axis - 1]
    out = {}
    for parity in (0, 1):
        idx = np.arange(4 + parity, size - 4, 2)
        take = lambda a, k: np.take(a, k, axis=axis - 1)  # noqa: E731
        # candidates: value read at the position before / at / after the block boundary that matters
        before = take(nf, idx - 1 if parity == 0 else idx - 2)
        own = take(nf, idx)
        after = take(nf, idx + 2 if parity == 0 else idx + 1)
        sample = np.take(depth, idx, axis=axis)
        cand = np.stack([before, own, after])  # (3, ...) over the taken slice
        valid = (cand > 0).all(axis=0)[None] & (sample > 0)
        disp = 1.0 / np.where(sample > 0, sample, np.inf)
        dist = np.abs(disp[None] - 1.0 / np.where(cand > 0, cand, np.inf)[:, None])
        label = np.argmin(dist, axis=0)
        moved = (label == 0) if parity == 0 else (label == 2)
        wrong_way = (label == 2) if parity == 0 else (label == 0)
        out[f"parity {parity}"] = (int((moved & valid).sum()), int(valid.sum()), int((wrong_way & valid).sum()))
    return out


@pytest.mark.parametrize("scene, axis", [("floor", 1), ("oblique", 2)])
def test_redwood_jitter_offsets_follow_their_distribution(scene, axis, frames):
    """The 2 x 2 block a pixel reads moves to the previous block (even positions, offset <= -1) or to the next
    one (odd positions, offset >= +1) with probability P(0.25 r <= -0.5) = Phi(-2) = 0.02275 each, and never the
    other way (|offset| >= 2 has probability Phi(-6)). The floor identifies row jitter (depth changes by >= 5
    quantization steps per block row), the oblique wall column jitter (~6 steps per block column). Checked for
    the shader against the exact value, and for the reference the same way."""
    f = frames(scene, "80x80x5")
    p_move = float(ndtr(-2.0))
    for name, depth in (("shader", f.depth), ("reference", f.ref_depth)):
        for parity, (moved, n, wrong) in _source_block_frequencies(f, depth, axis).items():
            assert n > 50_000
            se = math.sqrt(p_move * (1 - p_move) / n)
            assert abs(moved / n - p_move) <= Z * se, (name, parity, moved / n, p_move, se)
            assert wrong <= 3, (name, parity, wrong)
