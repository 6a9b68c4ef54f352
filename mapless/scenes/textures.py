"""Seeded procedural textures for the walls, floors and furniture of the procedural houses.

A visual-odometry network estimates motion from how image content moves between frames, so surfaces need
content it can track: edges (plank gaps, grout, mortar), corners (tile and panel crossings, rivets) and blobs
at several scales (knots, mottling, veins). Flat colour gives it nothing, and i.i.d. pixel noise aliases and
flickers under motion, so every texture here is band-limited structure: periodic noise filtered in the Fourier
domain (amplitude ~ k^-slope over integer frequencies, so it wraps exactly) plus periodic patterns whose cells
divide the texture side. Every texture therefore tiles seamlessly under GL_REPEAT. Pattern scales are in
texture units (fractions of the side) so a kind looks the same at every size, with fine detail capped at a few
pixels so small textures stay smooth rather than aliased. Colours come from per-material palettes, jittered by
the caller's Generator; the same Generator state gives the same texture.

Outputs are 8-bit RGB images, ``(S, S, 3) uint8``; uploaded as-is to OpenGL, row 0 is texture coordinate v = 0.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np

TEXTURE_KINDS: tuple[str, ...] = (
    "wood_planks",
    "floor_tiles",
    "carpet",
    "plaster",
    "wallpaper_stripes",
    "wallpaper_pattern",
    "brick",
    "concrete",
    "fabric",
    "marble",
    "parquet",
    "metal_panel",
)
"""Every kind ``make_texture`` knows, in a fixed order."""

MIN_SIZE = 32
"""Smallest texture side, pixels."""
MAX_SIZE = 512
"""Largest texture side, pixels."""

# Base colours per material, RGB in [0, 1]; ``_pick`` jitters them.
_WOOD = ((0.62, 0.42, 0.24), (0.45, 0.28, 0.15), (0.76, 0.58, 0.38), (0.40, 0.20, 0.12), (0.82, 0.68, 0.50),
         (0.55, 0.45, 0.36))
_TILE = ((0.92, 0.91, 0.88), (0.85, 0.80, 0.70), (0.70, 0.38, 0.25), (0.45, 0.47, 0.50), (0.30, 0.42, 0.58),
         (0.42, 0.55, 0.45), (0.15, 0.15, 0.16), (0.78, 0.72, 0.62))
_CARPET = ((0.70, 0.64, 0.54), (0.50, 0.50, 0.52), (0.25, 0.32, 0.48), (0.52, 0.20, 0.20), (0.35, 0.42, 0.30),
           (0.45, 0.35, 0.28), (0.62, 0.58, 0.66))
_PAINT = ((0.92, 0.90, 0.85), (0.93, 0.88, 0.76), (0.80, 0.86, 0.88), (0.86, 0.90, 0.80), (0.90, 0.82, 0.80),
          (0.82, 0.80, 0.78), (0.95, 0.93, 0.90))
_PAPER = ((0.93, 0.90, 0.82), (0.85, 0.88, 0.86), (0.90, 0.84, 0.84), (0.80, 0.84, 0.90), (0.88, 0.86, 0.74))
_ACCENT = ((0.55, 0.22, 0.25), (0.22, 0.35, 0.55), (0.30, 0.48, 0.35), (0.70, 0.55, 0.25), (0.45, 0.45, 0.50),
           (0.60, 0.40, 0.55), (0.25, 0.25, 0.28))
_BRICK = ((0.62, 0.28, 0.20), (0.70, 0.40, 0.28), (0.50, 0.25, 0.20), (0.75, 0.60, 0.45), (0.55, 0.35, 0.30))
_MORTAR = ((0.78, 0.76, 0.72), (0.62, 0.60, 0.58), (0.85, 0.82, 0.74))
_CONCRETE = ((0.62, 0.62, 0.60), (0.55, 0.54, 0.52), (0.70, 0.68, 0.64), (0.48, 0.50, 0.52))
_FABRIC = ((0.30, 0.35, 0.50), (0.55, 0.25, 0.22), (0.40, 0.45, 0.35), (0.70, 0.65, 0.55), (0.35, 0.33, 0.33),
           (0.60, 0.50, 0.30), (0.45, 0.30, 0.45), (0.75, 0.75, 0.72))
_MARBLE = ((0.92, 0.91, 0.89), (0.78, 0.78, 0.80), (0.12, 0.12, 0.13), (0.25, 0.38, 0.32), (0.85, 0.78, 0.66),
           (0.80, 0.68, 0.66))
_METAL = ((0.72, 0.73, 0.75), (0.55, 0.56, 0.58), (0.35, 0.36, 0.38), (0.70, 0.50, 0.35), (0.35, 0.45, 0.38),
          (0.30, 0.38, 0.50))


def make_texture(kind: str, size: int, rng: np.random.Generator) -> np.ndarray:
    """One seamlessly tileable texture of a material kind.

    kind: one of ``TEXTURE_KINDS``. size: side in pixels, a power of two in [32, 512]. rng: consumed for the
    palette and the noise, so the same Generator state gives the same image.
    Returns (size, size, 3) uint8 RGB.
    """
    maker = _MAKERS.get(kind)
    if maker is None:
        raise ValueError(f"unknown texture kind {kind!r}; known kinds: {', '.join(TEXTURE_KINDS)}")
    _check_size(size)
    image = maker(rng, size)
    return np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)


def make_texture_array(kinds: list[str], size: int, rng: np.random.Generator) -> np.ndarray:
    """One texture per kind, in order, drawn from one Generator: (len(kinds), size, size, 3) uint8.

    The layers fit ``SceneMesh.textures``; an empty list gives (0, size, size, 3).
    """
    if not kinds:
        _check_size(size)
        return np.zeros((0, size, size, 3), dtype=np.uint8)
    return np.stack([make_texture(kind, size, rng) for kind in kinds])


def _check_size(size: int) -> None:
    """Reject sides that are not a power of two in [MIN_SIZE, MAX_SIZE]."""
    if not (isinstance(size, (int, np.integer)) and MIN_SIZE <= size <= MAX_SIZE and size & (size - 1) == 0):
        raise ValueError(f"texture size {size!r} is not a power of two in [{MIN_SIZE}, {MAX_SIZE}]")


# ----------------------------------------------------------------------------------------------------------------
# Building blocks: periodic noise, cells, lines and colour, all float32 on the (S, S) pixel grid.


@lru_cache(maxsize=8)
def _frequencies(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer frequencies of rfft2 on an (S, S) grid, cycles per texture: ky (S, 1) and kx (1, S//2+1)."""
    ky = (np.fft.fftfreq(size) * size).astype(np.float32)[:, None]
    kx = (np.fft.rfftfreq(size) * size).astype(np.float32)[None, :]
    return ky, kx


def _noise(
    rng: np.random.Generator,
    size: int,
    *,
    slope: float = 1.0,
    k_min: float = 1.0,
    k_max: float | None = None,
    stretch: float = 1.0,
    angle: float = 0.0,
) -> np.ndarray:
    """(S, S) float32 periodic Gaussian noise with zero mean and unit std.

    Amplitude spectrum ~ k^-slope for k_min <= k <= k_max (cycles per texture, default k_max = S/2); only
    integer frequencies exist, so the field wraps exactly. stretch > 1 elongates features by that factor along
    the direction ``angle`` (radians from +x towards +y), as in wood grain or brushed metal.
    """
    ky, kx = _frequencies(size)
    along = kx * np.float32(np.cos(angle)) + ky * np.float32(np.sin(angle))
    across = ky * np.float32(np.cos(angle)) - kx * np.float32(np.sin(angle))
    k = np.sqrt((along * np.float32(stretch)) ** 2 + across**2)
    band = (k >= k_min) & (k <= (size / 2 if k_max is None else k_max))
    amplitude = np.where(band, np.maximum(k, 1e-6) ** np.float32(-slope), np.float32(0.0))
    spectrum = np.fft.rfft2(rng.standard_normal((size, size), dtype=np.float32)) * amplitude
    field = np.fft.irfft2(spectrum, s=(size, size)).astype(np.float32)
    field -= field.mean()
    return field / max(float(field.std()), 1e-12)


def _coords(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre texture coordinates in [0, 1): x (1, S) and y (S, 1) float32."""
    t = (np.arange(size, dtype=np.float32) + 0.5) / size
    return t[None, :], t[:, None]


def _cells(
    t: np.ndarray, n: int, size: int, offset: float | np.ndarray = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split texture coordinate t in [0, 1) into n equal periodic cells, shifted by ``offset`` cells.

    Returns the cell index (int, in [0, n)), the position inside the cell in [0, 1), and the distance to the
    nearest cell boundary in pixels; all shaped like t. An offset of 0.5 puts the texture's own seam mid-cell.
    """
    f = t * n + np.float32(offset)
    index = np.floor(f)
    local = f - index
    return index.astype(np.intp) % n, local, np.minimum(local, 1.0 - local) * np.float32(size / n)


def _count(rng: np.random.Generator, choices: list[int], size: int, min_cell_px: float, step: int = 1) -> int:
    """Number of pattern cells per side: a random choice, capped (to a multiple of step, at least step) so a
    cell spans at least min_cell_px pixels; small textures get coarser patterns instead of aliased ones."""
    cap = max(step, int(size / min_cell_px) // step * step)
    return min(int(rng.choice(choices)), cap)


def _line(distance_px: np.ndarray, width_px: float) -> np.ndarray:
    """Antialiased coverage in [0, 1] of a line of width_px pixels centred where distance_px is 0."""
    return np.clip(width_px / 2 + 0.5 - distance_px, 0.0, 1.0)


def _fill(signed_px: np.ndarray) -> np.ndarray:
    """Antialiased coverage in [0, 1] of a shape from its signed distance in pixels (negative inside)."""
    return np.clip(0.5 - signed_px, 0.0, 1.0)


def _wrap(d: np.ndarray) -> np.ndarray:
    """Shortest periodic difference of texture coordinates, in [-0.5, 0.5)."""
    return d - np.round(d)


def _emboss(height: np.ndarray, strength: float) -> np.ndarray:
    """(S, S) float32 shading factor around 1 that lights a height field from the top-left (periodic)."""
    slope = (np.roll(height, 1, axis=1) - np.roll(height, -1, axis=1)) + (
        np.roll(height, 1, axis=0) - np.roll(height, -1, axis=0)
    )
    return 1.0 + np.float32(strength) * slope


def _pick(rng: np.random.Generator, palette: tuple[tuple[float, ...], ...], jitter: float = 0.06) -> np.ndarray:
    """(3,) float32 RGB: a palette entry scaled in brightness and per channel by small random factors."""
    base = np.asarray(palette[int(rng.integers(len(palette)))], dtype=np.float32)
    scale = rng.uniform(1 - jitter, 1 + jitter, 3) * rng.uniform(1 - 1.5 * jitter, 1 + 1.5 * jitter)
    return np.clip(base * scale.astype(np.float32), 0.0, 1.0)


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(S, S, 3) float32 blend of colours or images a and b by weight t (S, S) in [0, 1]."""
    t = np.asarray(t, dtype=np.float32)[..., None]
    return a * (1.0 - t) + b * t


def _shade(colour: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """(S, S, 3) float32: colour (3,) or image (S, S, 3) times a per-pixel factor (S, S)."""
    return colour * np.asarray(factor, dtype=np.float32)[..., None]


def _line_width(size: int, fraction: float) -> float:
    """Width in pixels of a line that is ``fraction`` of the texture side, at least 2 px so it spans the seam."""
    return max(2.0, size * fraction)


# ----------------------------------------------------------------------------------------------------------------
# Materials: each maps (rng, size) to an (S, S, 3) float32 image in [0, 1] (values outside are clipped).


def _wood_grain(rng: np.random.Generator, size: int, light: np.ndarray, angle: float) -> np.ndarray:
    """(S, S, 3) float32 continuous wood: long grain streaks, warped growth rings and a couple of knots,
    running along ``angle`` (0 = along x, pi/2 = along y)."""
    dark = light * np.float32(rng.uniform(0.45, 0.62))
    grain = _noise(rng, size, slope=0.9, k_min=2.0, k_max=size / 3, stretch=14.0, angle=angle)
    warp = _noise(rng, size, slope=2.0, k_max=12.0, stretch=4.0, angle=angle)
    x, y = _coords(size)
    across = y if angle == 0.0 else x
    rings = int(rng.integers(10, 20))
    phase = 2 * np.pi * (rings * across + np.float32(0.6) * warp)
    late_wood = (0.5 + 0.5 * np.sin(phase)) ** 4
    t = 0.62 + 0.12 * grain - 0.30 * late_wood
    for _ in range(int(rng.integers(0, 3))):
        cx, cy = rng.uniform(0, 1, 2)
        dx, dy = _wrap(x - np.float32(cx)), _wrap(y - np.float32(cy))
        along, perp = (dx, dy) if angle == 0.0 else (dy, dx)
        radius = rng.uniform(0.015, 0.035)
        r = np.sqrt((along / 1.8) ** 2 + perp**2) / np.float32(radius)
        t = t - 0.45 * np.exp(-(r**2)) - 0.15 * np.exp(-((r - 1.6) ** 2) * 3)
    return _mix(dark, light, np.clip(t, 0.0, 1.2))


def _wood_planks(rng: np.random.Generator, size: int) -> np.ndarray:
    """Floorboards along x: 4-8 rows of planks, staggered end joints, dark gaps, per-board tone."""
    light = _pick(rng, _WOOD)
    wood = _wood_grain(rng, size, light, angle=0.0)
    rows = _count(rng, [4, 6, 8], size, 8.0)
    per_row = int(rng.choice([1, 2]))
    x, y = _coords(size)
    row, _, row_edge_px = _cells(y, rows, size, offset=0.5)
    # End joints sit at stagger + k / per_row; keeping them off x = 0 keeps the texture seam inside boards.
    margin = 3 * _line_width(size, 1 / 128) / size
    stagger = rng.uniform(margin, 1 / per_row - margin, rows) + rng.integers(0, per_row, rows) / per_row
    stagger = stagger.astype(np.float32)
    seg, _, joint_px = _cells((x - stagger[row]) % 1.0, per_row, size)
    # Each board shows its own patch of the periodic wood field: integer shifts keep the field continuous in x.
    shift_y = rng.integers(0, size, (rows, per_row))[row, seg]
    shift_x = rng.integers(0, size, (rows, per_row))[row, seg]
    iy, ix = np.indices((size, size))
    image = wood[(iy + shift_y) % size, (ix + shift_x) % size]
    tone = rng.uniform(0.82, 1.12, (rows, per_row)).astype(np.float32)[row, seg]
    width = _line_width(size, 1 / 128)
    gap = np.maximum(_line(row_edge_px, width), _line(joint_px, width))
    bevel = 1.0 - 0.18 * np.exp(-row_edge_px / (1.5 * width))
    return _shade(image, tone * bevel * (1.0 - 0.7 * gap))


def _parquet(rng: np.random.Generator, size: int) -> np.ndarray:
    """Basket-weave parquet: a checkerboard of square cells, each of 3-4 strips alternately along x and y."""
    light = _pick(rng, _WOOD)
    along_x = _wood_grain(rng, size, light, angle=0.0)
    along_y = _wood_grain(rng, size, light, angle=np.pi / 2)
    n = _count(rng, [4, 6], size, 12.0, step=2)
    strips = int(rng.choice([3, 4]))
    x, y = _coords(size)
    ci, fx, cell_x_px = _cells(x, n, size, offset=0.5 / strips)
    cj, fy, cell_y_px = _cells(y, n, size, offset=0.5 / strips)
    horizontal = (ci + cj) % 2 == 0
    strip_px = size / n / strips
    sy = np.minimum(np.floor(fy * strips), strips - 1).astype(np.intp)
    sx = np.minimum(np.floor(fx * strips), strips - 1).astype(np.intp)
    strip = np.where(horizontal, sy, sx)
    dy_strip = np.minimum(fy * strips - sy, 1 - (fy * strips - sy)) * np.float32(strip_px)
    dx_strip = np.minimum(fx * strips - sx, 1 - (fx * strips - sx)) * np.float32(strip_px)
    shifts = rng.integers(0, size, (2, n, n, strips))
    iy, ix = np.indices((size, size))
    sh_y, sh_x = shifts[0][cj, ci, strip], shifts[1][cj, ci, strip]
    image = np.where(
        horizontal[..., None],
        along_x[(iy + sh_y) % size, (ix + sh_x) % size],
        along_y[(iy + sh_y) % size, (ix + sh_x) % size],
    )
    tone = rng.uniform(0.8, 1.12, (n, n, strips)).astype(np.float32)[cj, ci, strip]
    width = _line_width(size, 1 / 160)
    seam = np.maximum(_line(cell_x_px, width), _line(cell_y_px, width))
    seam = np.maximum(seam, _line(np.where(horizontal, dy_strip, dx_strip), width))
    return _shade(image, tone * (1.0 - 0.65 * seam))


def _floor_tiles(rng: np.random.Generator, size: int) -> np.ndarray:
    """Ceramic tiles: 2-8 per side, plain, checkerboard or mixed shades, speckled glaze, bevels and grout."""
    n = _count(rng, [2, 4, 8], size, 12.0, step=2)
    first = _pick(rng, _TILE)
    second = _pick(rng, _TILE)
    scheme = rng.choice(["plain", "checker", "mixed"])
    x, y = _coords(size)
    ci, fx, dx_px = _cells(x, n, size, offset=0.5)
    cj, fy, dy_px = _cells(y, n, size, offset=0.5)
    if scheme == "checker":
        chooser = ((ci + cj) % 2).astype(np.float32)
    elif scheme == "mixed":
        second = first * np.float32(rng.uniform(0.72, 0.85))
        chooser = rng.uniform(0, 1, (n, n)).astype(np.float32)[cj, ci]
    else:
        chooser = np.zeros((size, size), dtype=np.float32)
    base = _mix(first, second, chooser)
    tone = rng.uniform(0.92, 1.06, (n, n)).astype(np.float32)[cj, ci]
    cloud = _noise(rng, size, slope=1.3, k_min=2.0, k_max=size / 4)
    speckle = _noise(rng, size, slope=0.0, k_min=size / 12, k_max=size / 4)
    tile_px = size / n
    bevel_w = max(1.5, tile_px / 24)
    bevel = (0.12 * np.exp(-fy * np.float32(tile_px) / bevel_w) + 0.08 * np.exp(-fx * np.float32(tile_px) / bevel_w)
             - 0.12 * np.exp(-(1 - fy) * np.float32(tile_px) / bevel_w)
             - 0.08 * np.exp(-(1 - fx) * np.float32(tile_px) / bevel_w))
    surface = tone * (1.0 + 0.05 * cloud - 0.05 * np.clip(speckle - 1.2, 0, None)) * (1.0 + bevel)
    image = _shade(base, surface)
    grout_colour = _pick(rng, _MORTAR) * np.float32(rng.uniform(0.7, 1.0))
    grout = np.maximum(_line(dx_px, _line_width(size, 1 / 96)), _line(dy_px, _line_width(size, 1 / 96)))
    grout_img = _shade(grout_colour, 1.0 + 0.06 * speckle)
    return _mix(image, grout_img, grout)


def _carpet(rng: np.random.Generator, size: int) -> np.ndarray:
    """Wall-to-wall carpet: mottled pile at several scales, tufts, and sometimes a woven lattice motif."""
    base = _pick(rng, _CARPET, jitter=0.08)
    mottle = _noise(rng, size, slope=1.3, k_min=2.0, k_max=size / 4)
    tufts = _noise(rng, size, slope=0.0, k_min=size / 10, k_max=size / 3)
    shade = 1.0 + 0.12 * mottle + 0.10 * tufts
    if rng.uniform() < 0.5:
        n = _count(rng, [4, 8], size, 12.0)
        x, y = _coords(size)
        _, fu, _ = _cells(x, n, size)
        _, fv, _ = _cells(y, n, size)
        u, v = fu - 0.5, fv - 0.5
        diamond = np.abs(np.abs(u) + np.abs(v) - 0.35) * np.float32(size / n / np.sqrt(2))
        shade = shade * (1.0 - 0.22 * _line(diamond, _line_width(size, 1 / 48)))
    return _shade(base, shade)


def _plaster(rng: np.random.Generator, size: int) -> np.ndarray:
    """Painted skip-trowel plaster: flat trowelled patches with lit edges, orange-peel stipple, broad clouding."""
    base = _pick(rng, _PAINT, jitter=0.04)
    patches = _noise(rng, size, slope=1.2, k_min=3.0, k_max=size / 6, stretch=1.6, angle=rng.uniform(0, np.pi))
    cloud = _noise(rng, size, slope=2.0, k_max=8.0)
    peel = _noise(rng, size, slope=0.8, k_min=size / 16, k_max=size / 4)
    plateau = np.clip(patches - 0.2, 0.0, None)
    shade = (1.0 + 0.05 * plateau + 0.03 * cloud) * _emboss(plateau, 0.06 * size / 128) * _emboss(peel, 0.025)
    return _shade(base, shade)


def _paper_grain(rng: np.random.Generator, size: int) -> np.ndarray:
    """(S, S) float32 shading around 1 for embossed paper."""
    fibres = _noise(rng, size, slope=0.5, k_min=size / 16, k_max=size / 4)
    cloud = _noise(rng, size, slope=1.5, k_max=16.0)
    return (1.0 + 0.02 * cloud) * _emboss(fibres, 0.02)


def _wallpaper_stripes(rng: np.random.Generator, size: int) -> np.ndarray:
    """Striped wallpaper: 2-8 repeats of 2-4 bands with pinstripes, and a row of dots in one band."""
    paper = _pick(rng, _PAPER, jitter=0.04)
    colours = [paper, _pick(rng, _ACCENT), paper * np.float32(0.9), _pick(rng, _ACCENT)]
    repeats = _count(rng, [2, 4, 8], size, 16.0)
    bands = int(rng.integers(2, 5))
    edges = np.concatenate([[0.0], np.cumsum(rng.dirichlet(np.full(bands, 3.0)))[:-1]]).astype(np.float32)
    x, y = _coords(size)
    period_px = size / repeats
    local = (x * repeats + np.float32(edges[1] / 2)) % 1.0  # the texture seam falls mid-band
    band = np.searchsorted(edges, local[0], side="right") - 1
    palette = np.stack(colours[:bands])
    image = np.broadcast_to(palette[band][None], (size, size, 3)).astype(np.float32)
    boundary = np.concatenate([edges, [1.0]])
    edge_px = np.min(np.abs(local[0][:, None] - boundary[None, :]), axis=1) * np.float32(period_px)
    pin = _line(edge_px, _line_width(size, 1 / 256))[None, :] * np.ones((size, 1), dtype=np.float32)
    image = _shade(image, 1.0 - 0.3 * pin)
    # Dots centred in the widest band, so the pattern also moves visibly under vertical motion.
    widths = np.diff(boundary)
    widest = int(np.argmax(widths))
    centre = float(boundary[widest] + widths[widest] / 2)
    du = (local - np.float32(centre)) * np.float32(period_px)
    _, fv, _ = _cells(y, repeats * 2, size)
    dv = (fv - 0.5) * np.float32(size / (repeats * 2))
    radius = min(widths[widest] * period_px * 0.3, size / (repeats * 2) * 0.3)
    dots = _fill(np.sqrt(du**2 + dv**2) - np.float32(radius))
    dot_colour = colours[1] if widest != 1 else colours[3] * np.float32(0.8)
    image = _mix(image, np.broadcast_to(dot_colour, image.shape), dots)
    return _shade(image, _paper_grain(rng, size))


def _wallpaper_pattern(rng: np.random.Generator, size: int) -> np.ndarray:
    """Patterned wallpaper: rosettes, diamonds, dots or a trellis on a straight lattice (with dots at the cell
    corners) or a half-drop lattice."""
    paper = _pick(rng, _PAPER, jitter=0.04)
    ink = _pick(rng, _ACCENT)
    accent = _pick(rng, _ACCENT)
    n = _count(rng, [4, 6, 8], size, 10.0, step=2)
    motif = rng.choice(["rosette", "diamond", "dots", "trellis"])
    # Half-drop shifts odd columns by half a cell; the trellis and the corner dots need the straight lattice.
    half_drop = motif != "trellis" and rng.uniform() < 0.5
    x, y = _coords(size)
    cell_px = np.float32(size / n)
    ci, fu, _ = _cells(x, n, size)
    _, fv, _ = _cells(y, n, size, offset=0.5 * (ci % 2) if half_drop else 0.0)
    u, v = fu - 0.5, fv - 0.5
    r = np.sqrt(u**2 + v**2)
    if motif == "rosette":
        petals = int(rng.integers(4, 9))
        outline = 0.30 * (0.72 + 0.28 * np.cos(petals * np.arctan2(v, u)))
        shape = _fill((r - outline) * cell_px)
        centre = _fill((r - 0.07) * cell_px)
    elif motif == "diamond":
        shape = _fill((np.abs(u) / 0.8 + np.abs(v) - 0.32) * cell_px)
        centre = _fill((np.abs(u) / 0.8 + np.abs(v) - 0.12) * cell_px)
    elif motif == "dots":
        shape = _fill((r - 0.2) * cell_px)
        centre = _fill((np.abs(r - 0.1) - 0.03) * cell_px)
    else:
        shape = _line(np.abs(np.abs(u) + np.abs(v) - 0.5) / np.sqrt(2) * cell_px, _line_width(size, 1 / 96))
        centre = _fill((np.maximum(np.abs(u), np.abs(v)) - 0.08) * cell_px)
    corner = np.sqrt((0.5 - np.abs(u)) ** 2 + (0.5 - np.abs(v)) ** 2)
    corner_dots = _fill((corner - 0.05) * cell_px) if motif != "trellis" and not half_drop else np.zeros_like(corner)
    image = np.broadcast_to(paper, (size, size, 3)).astype(np.float32)
    image = _mix(image, np.broadcast_to(ink, image.shape), np.maximum(shape, corner_dots))
    image = _mix(image, np.broadcast_to(accent, image.shape), centre)
    return _shade(image, _paper_grain(rng, size))


def _brick(rng: np.random.Generator, size: int) -> np.ndarray:
    """Running-bond brick: 8-12 courses of 3-4 bricks, per-brick colour, speckle, recessed mortar joints."""
    base = _pick(rng, _BRICK, jitter=0.05)
    mortar = _pick(rng, _MORTAR, jitter=0.04)
    rows = _count(rng, [8, 10, 12], size, 6.0, step=2)
    per_row = _count(rng, [3, 4], size, 12.0)
    x, y = _coords(size)
    # Offsets put the texture seam mid-course and a quarter brick away from every head joint.
    row, fy, dy_px = _cells(y, rows, size, offset=0.5)
    col, fx, dx_px = _cells(x, per_row, size, offset=0.25 + 0.5 * (row % 2))
    tone = rng.uniform(0.78, 1.12, (rows, per_row)).astype(np.float32)
    hue = rng.uniform(0.94, 1.06, (rows, per_row, 3)).astype(np.float32)
    burnt = rng.uniform(0, 1, (rows, per_row)) < 0.12
    tone = np.where(burnt, tone * 0.6, tone)
    body = base * hue[row, col] * tone[row, col][..., None]
    grit = _noise(rng, size, slope=0.3, k_min=size / 16, k_max=size / 3)
    cloud = _noise(rng, size, slope=1.5, k_min=2.0, k_max=size / 6)
    course_px = np.float32(size / rows)
    joint = _line_width(size, 0.14 / rows)
    edge = np.minimum(dy_px, dx_px)
    shading = (1.0 + 0.07 * cloud - 0.12 * np.clip(grit - 1.0, 0, None)) * (1.0 - 0.22 * np.exp(-edge / joint))
    shading = shading * (1.0 + 0.08 * (0.5 - fy) * (dy_px < course_px / 3))
    brick_img = _shade(body, shading)
    mortar_img = _shade(mortar, (1.0 + 0.06 * grit) * (0.8 + 0.2 * fy))
    cover = np.maximum(_line(dy_px, joint), _line(dx_px, joint))
    return _mix(brick_img, mortar_img, cover)


def _concrete(rng: np.random.Generator, size: int) -> np.ndarray:
    """Cast concrete: multi-scale grey mottling, stains, air pits, and sometimes formwork seams and tie holes."""
    base = _pick(rng, _CONCRETE, jitter=0.04)
    mottle = _noise(rng, size, slope=1.0, k_min=2.0, k_max=size / 3)
    stain = _noise(rng, size, slope=2.0, k_max=8.0)
    pits = _noise(rng, size, slope=0.0, k_min=size / 16, k_max=size / 6)
    pit = np.clip(pits - 2.2, 0, None)
    shade = (1.0 + 0.07 * mottle + 0.06 * stain - 0.5 * pit) * _emboss(mottle, 0.02)
    if rng.uniform() < 0.5:
        n = int(rng.choice([1, 2]))
        x, y = _coords(size)
        _, fu, dx_px = _cells(x, n, size)
        _, fv, dy_px = _cells(y, n, size)
        seam = np.maximum(_line(dx_px, _line_width(size, 1 / 200)), _line(dy_px, _line_width(size, 1 / 200)))
        panel_px = np.float32(size / n)
        hole_u = np.minimum(np.abs(fu - 0.25), np.abs(fu - 0.75))
        hole_v = np.minimum(np.abs(fv - 0.25), np.abs(fv - 0.75))
        r = np.sqrt(hole_u**2 + hole_v**2) * panel_px
        radius = np.float32(size * 0.02)
        holes = _fill(r - radius)
        rim = _line(np.abs(r - radius * 1.6), _line_width(size, 1 / 128))
        shade = shade * (1.0 - 0.25 * seam) * (1.0 - 0.5 * holes) * (1.0 + 0.08 * rim)
    return _shade(base, shade)


def _fabric(rng: np.random.Generator, size: int) -> np.ndarray:
    """Upholstery: plain or twill weave of rounded threads, as a solid heather or a tartan plaid."""
    threads = min(int(rng.choice([32, 48, 64])), size // 4)
    weave = 2 if rng.uniform() < 0.5 else 4
    x, y = _coords(size)
    i, fx, _ = _cells(x, threads, size, offset=0.5)
    j, fy, _ = _cells(y, threads, size, offset=0.5)
    warp_on_top = (i + j) % weave < weave // 2
    if rng.uniform() < 0.5:
        palette = np.stack([_pick(rng, _FABRIC) for _ in range(3)])
        repeat = threads // int(rng.choice([1, 2]))
        stripes = min(6, repeat)
        widths = 1 + rng.multinomial(repeat - stripes, np.full(stripes, 1 / stripes))
        sett = np.repeat(np.arange(stripes) % 3, widths)
        warp_colour = palette[sett[i % repeat]]
        weft_colour = palette[sett[j % repeat]]
    else:
        colour = _pick(rng, _FABRIC)
        warp_colour = np.broadcast_to(colour, (1, size, 3))
        weft_colour = np.broadcast_to(colour * np.float32(rng.uniform(0.8, 0.95)), (size, 1, 3))
    slub = rng.uniform(0.9, 1.1, (2, threads)).astype(np.float32)
    warp_shade = (0.7 + 0.3 * np.sin(np.pi * fx)) * slub[0][i]
    weft_shade = (0.7 + 0.3 * np.sin(np.pi * fy)) * slub[1][j]
    image = np.where(
        warp_on_top[..., None],
        warp_colour * warp_shade[..., None],
        weft_colour * weft_shade[..., None],
    )
    folds = _noise(rng, size, slope=1.8, k_min=1.0, k_max=12.0)
    fuzz = _noise(rng, size, slope=1.0, k_min=4.0, k_max=size / 4)
    return _shade(image, 1.0 + 0.08 * folds + 0.05 * fuzz)


def _marble(rng: np.random.Generator, size: int) -> np.ndarray:
    """Polished marble: clouded base, a web of thin veins along noise level sets, and a few bold veins."""
    base = _pick(rng, _MARBLE, jitter=0.04)
    luminance = float(base.mean())
    vein_colour = base * np.float32(0.45) if luminance > 0.5 else np.float32(0.85) - base * np.float32(0.2)
    cloud = _noise(rng, size, slope=1.8, k_max=16.0)
    web = _noise(rng, size, slope=2.0, k_min=2.0, k_max=min(size / 4, 40.0))
    turbulence = _noise(rng, size, slope=1.8, k_min=1.0, k_max=min(size / 4, 32.0))
    # Veins at least ~1 px wide on small textures, where the web field changes fast per pixel.
    thickness = np.exp(0.4 * _noise(rng, size, slope=2.0, k_max=6.0)) * np.float32(max(1.0, 64 / size))
    x, y = _coords(size)
    a, b = int(rng.integers(1, 3)), int(rng.integers(-2, 3))
    phase = np.pi * (a * x + b * y) + 1.5 * turbulence
    bold = np.exp(-((np.sin(phase) / (0.1 * thickness)) ** 2))
    fragments = np.clip(0.6 + _noise(rng, size, slope=1.5, k_min=2.0, k_max=10.0), 0.0, 1.0)
    fine = np.exp(-((web / (0.06 * thickness)) ** 2)) * fragments
    image = _shade(base, 1.0 + 0.06 * cloud + 0.04 * turbulence)
    return _mix(image, np.broadcast_to(vein_colour, image.shape), np.clip(0.8 * bold + 0.5 * fine, 0, 1))


def _metal_panel(rng: np.random.Generator, size: int) -> np.ndarray:
    """Metal: brushed panels with bevelled seams and domed rivets, or raised diamond tread plate."""
    base = _pick(rng, _METAL, jitter=0.04)
    brushed = _noise(rng, size, slope=0.5, k_min=1.0, k_max=size / 3, stretch=30.0)
    sheen = _noise(rng, size, slope=2.0, k_max=6.0)
    shade = 1.0 + 0.05 * brushed + 0.06 * sheen
    x, y = _coords(size)
    if rng.uniform() < 0.65:
        nx, ny = _count(rng, [1, 2, 4], size, 16.0), int(rng.choice([1, 2]))
        _, fu, dx_px = _cells(x, nx, size, offset=0.25)
        _, fv, dy_px = _cells(y, ny, size, offset=0.25)
        pw, ph = np.float32(size / nx), np.float32(size / ny)
        bevel_w = _line_width(size, 1 / 128)
        shade = shade * (1.0 + 0.25 * np.exp(-fv * ph / bevel_w) + 0.15 * np.exp(-fu * pw / bevel_w)
                         - 0.25 * np.exp(-(1 - fv) * ph / bevel_w) - 0.15 * np.exp(-(1 - fu) * pw / bevel_w))
        seam = np.maximum(_line(dx_px, _line_width(size, 1 / 128)), _line(dy_px, _line_width(size, 1 / 128)))
        shade = shade * (1.0 - 0.6 * seam)
        inset = np.float32(size * 0.03)
        radius = np.float32(max(1.5, size * 0.012))
        for cu in (inset / pw, 0.5, 1 - inset / pw):
            for cv in (inset / ph, 0.5, 1 - inset / ph):
                if cu == 0.5 and cv == 0.5:
                    continue
                du, dv = (fu - cu) * pw / radius, (fv - cv) * ph / radius
                r = np.sqrt(du**2 + dv**2)
                inside = _fill((r - 1.0) * radius)
                shade = shade * (1.0 - 0.3 * inside * (du + dv) - 0.25 * _line((r - 1.15) * radius, 1.0))
    else:
        n = _count(rng, [4, 6, 8], size, 8.0, step=2)
        ci, fu, _ = _cells(x, n, size)
        cj, fv, _ = _cells(y, n, size)
        u, v = fu - 0.5, fv - 0.5
        flip = np.where((ci + cj) % 2 == 0, 1.0, -1.0).astype(np.float32)
        s, t = (u + flip * v) / np.sqrt(2), (u - flip * v) / np.sqrt(2)
        bar = np.sqrt((s / 0.3) ** 2 + (t / 0.1) ** 2)
        height = np.clip(1.0 - bar, 0.0, None) ** 0.5
        shade = shade * _emboss(height, 0.5 * size / 128)
    return _shade(base, shade)


_MAKERS: dict[str, Callable[[np.random.Generator, int], np.ndarray]] = {
    "wood_planks": _wood_planks,
    "floor_tiles": _floor_tiles,
    "carpet": _carpet,
    "plaster": _plaster,
    "wallpaper_stripes": _wallpaper_stripes,
    "wallpaper_pattern": _wallpaper_pattern,
    "brick": _brick,
    "concrete": _concrete,
    "fabric": _fabric,
    "marble": _marble,
    "parquet": _parquet,
    "metal_panel": _metal_panel,
}
