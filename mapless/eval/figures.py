"""Figures a newcomer can read unaided: top-down maps of houses and episodes, success against distance, episode GIFs.

Top-down maps draw the navigation grid seen from above (x to the right, z downward, so yaw 0 faces up), with a
legend of its areas (navigable floor light, floor too close to obstacles grey, walls and furniture brown, no floor
black) and a scale bar. Episode maps add the true trajectory in a blue-green colormap (cv2 COLORMAP_WINTER in
the paper), the agent's own estimate of it in orange-yellow (dashed; the paper's red-yellow COLORMAP_AUTUMN would
start in the goal's red), both going from the first colour at the start to the last at the end, the start (blue
square), the goal (red square, with the success circle), the end of the episode, collisions (magenta crosses) and a
title that says the outcome in words. The legend names how the agent localized (``LOCALIZATION``). The GIF's map
panel (``map_frames``) uses the same colours: the estimate orange, the goal and its success circle red, collisions
magenta.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import Colormap, LinearSegmentedColormap  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar  # noqa: E402

from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT  # noqa: E402
from mapless.atomic import atomic_save  # noqa: E402
from mapless.scenes.navgrid import NavGrid  # noqa: E402
from mapless.scenes.procedural import House  # noqa: E402
from mapless.task.metrics import wilson_ci95  # noqa: E402

NAVIGABLE_RGB = (235, 235, 230)
NEAR_OBSTACLE_RGB = (150, 150, 150)
OBSTACLE_RGB = (125, 85, 55)
NO_FLOOR_RGB = (25, 25, 25)
AREA_LEGEND = (
    ("navigable: the agent's centre may be here", NAVIGABLE_RGB),
    ("floor too close to an obstacle for the body", NEAR_OBSTACLE_RGB),
    ("walls and furniture", OBSTACLE_RGB),
    ("no floor (outside the house, inside walls)", NO_FLOOR_RGB),
)
"""Legend label and colour of each area of ``grid_image``."""

GOAL_RGB = (220, 30, 30)
"""The goal and its success circle, in the maps and the GIF (red)."""
COLLISION_RGB = (200, 0, 200)
"""Collision crosses, in the maps and the GIF (magenta: apart from the goal's red and the estimate's orange)."""
ESTIMATE_RGB = (250, 150, 20)
"""The estimated path in the GIF, and the start of its orange-to-yellow colormap in the maps."""
TRUE_PATH_CMAP = matplotlib.colormaps["winter"]
ESTIMATE_CMAP = LinearSegmentedColormap.from_list("estimate", [np.array(ESTIMATE_RGB) / 255, (0.92, 0.8, 0.0)])
LOCALIZATION = {"gt-policy": "true egomotion", "vo": "learned VO", "vo-tta": "learned VO, test-time ensembled",
                "vo-geometric": "geometric odometry", "vo-fused": "fused odometry",
                "vo-fused-tta": "fused odometry, test-time ensembled"}
"""How each agent that estimates its path (``mapless.eval.result.AGENTS``) localizes, as the legends say it."""
ACTION_NAMES = {STOP: "stop", MOVE_FORWARD: "move forward 0.25 m", TURN_LEFT: "turn left 30°",
                TURN_RIGHT: "turn right 30°"}

# Colours of the GIF's map panel (map_frames).
GIF_TRUE_RGB, GIF_ESTIMATE_RGB = (40, 90, 220), ESTIMATE_RGB
GIF_GOAL_RGB, GIF_START_RGB, GIF_COLLISION_RGB = GOAL_RGB, (20, 40, 130), COLLISION_RGB
GIF_MIN_HEIGHT_PX, GIF_MIN_WIDTH_PX = 270, 900
"""``write_episode_gif`` upscales frames (nearest neighbour, integer factor) to at least this size."""


def grid_image(grid: NavGrid) -> np.ndarray:
    """(rows, cols, 3) uint8 top-down picture of a navigation grid in the ``AREA_LEGEND`` colours."""
    img = np.full(grid.shape + (3,), NO_FLOOR_RGB[0], dtype=np.uint8)
    img[grid.floor] = NEAR_OBSTACLE_RGB
    img[grid.navigable] = NAVIGABLE_RGB
    img[grid.obstacles] = OBSTACLE_RGB
    return img


def _extent(grid: NavGrid) -> list[float]:
    x0, z0 = grid.origin
    rows, cols = grid.shape
    return [x0, x0 + cols * grid.cell_m, z0 + rows * grid.cell_m, z0]


def _save(fig: plt.Figure, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_save(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight"))
    finally:
        plt.close(fig)


def _path(ax: plt.Axes, xz: np.ndarray, cmap: Colormap, width: float, linestyle: str = "solid") -> None:
    if len(xz) < 2:
        return
    segments = np.stack([xz[:-1], xz[1:]], axis=1)
    lc = LineCollection(segments, cmap=cmap, linewidths=width, linestyles=linestyle, zorder=3)
    lc.set_array(np.linspace(0.0, 1.0, len(segments)))
    ax.add_collection(lc)


def _scale_bar_m(span_m: float) -> float:
    """A round scale-bar length: about a fifth of the map's span."""
    for length in (0.5, 1.0, 2.0, 5.0, 10.0, 20.0):
        if length >= span_m / 6:
            return length
    return 50.0


def _add_scale_bar(ax: plt.Axes, grid: NavGrid) -> None:
    """A metre scale bar beside the map (below the legend), so that it never hides part of the map."""
    length = _scale_bar_m(max(grid.shape) * grid.cell_m)
    bar = AnchoredSizeBar(ax.transData, length, f"scale: {length:g} m", loc="lower left", pad=0.0, borderpad=0.0,
                          sep=3, color="black", frameon=False, size_vertical=max(grid.shape) * grid.cell_m / 120,
                          fontproperties={"size": 8}, bbox_to_anchor=(1.03, 0.0), bbox_transform=ax.transAxes)
    ax.add_artist(bar)


def _room_labels(ax: plt.Axes, house: House) -> None:
    number = 0
    for room in house.rooms:
        r = room.rect
        if room.kind == "corridor":
            text = "corridor"
        else:
            number += 1
            text = f"room {number}"
        ax.text((r.x0 + r.x1) / 2, (r.z0 + r.z1) / 2, text, ha="center", va="center", fontsize=8, color="#222222",
                zorder=2, bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "alpha": 0.75, "edgecolor": "none"})


def _cmap_colour(cmap: Colormap, value: float) -> tuple[float, float, float, float]:
    return cmap(value)


def localization_name(agent_name: str | None) -> str:
    """How ``agent_name`` localizes (``LOCALIZATION``), e.g. 'fused odometry'; 'its odometry' for another name."""
    return LOCALIZATION.get(agent_name or "", "its odometry")


def episode_title(episode: dict[str, Any], agent_name: str | None = None) -> str:
    """Two title lines from an episode's metrics (``mapless.eval.runner`` records): outcome in words, then details,
    e.g. 'episode test-0-12 · success · geodesic 4.1 m · SPL 0.71'."""
    ok = bool(episode.get("success"))
    first = [f"episode {episode['episode_id']}", "success" if ok else "failure",
             f"geodesic {episode['geodesic_distance']:.1f} m", f"SPL {episode['spl']:.2f}"]
    second = [f"{agent_name} agent" if agent_name else None, episode.get("scene_id")]
    if "steps" in episode:
        second.append(f"{int(episode['steps'])} steps")
    if "path_length" in episode:
        second.append(f"path {episode['path_length']:.1f} m")
    if "collisions" in episode:
        n = int(episode["collisions"])
        second.append(f"{n} collision{'' if n == 1 else 's'}")
    if "distance_to_goal" in episode:
        second.append(f"ended {episode['distance_to_goal']:.2f} m from the goal")
    return " · ".join(first) + "\n" + " · ".join(s for s in second if s)


def plot_topdown(grid: NavGrid, path: str | Path, **kwargs: Any) -> None:
    """Write ``topdown_figure(grid, **kwargs)`` as a PNG (the house map of ``mapless scenes show`` and the episode
    maps of ``mapless eval``)."""
    _save(topdown_figure(grid, **kwargs), path)


def topdown_figure(
    grid: NavGrid,
    *,
    true_xz: np.ndarray | None = None,
    estimated_xz: np.ndarray | None = None,
    start_xz: np.ndarray | None = None,
    goal_xz: np.ndarray | None = None,
    success_distance_m: float = 0.36,
    title: str = "",
    episode: dict[str, Any] | None = None,
    agent_name: str | None = None,
    collided: np.ndarray | None = None,
    house: House | None = None,
) -> plt.Figure:
    """A top-down map of ``grid`` with a legend and a scale bar, and whatever is given of: the true and the
    estimated trajectory ((T, 2) world x-z arrays), start, goal, collisions (``collided``: (T - 1,) bool, one per
    step, marking ``true_xz[1:]``), room labels (``house``). With ``episode`` (its metrics) the title says the
    outcome (``episode_title``) and ``title``, if any, goes above it; the estimate's legend entry names how
    ``agent_name`` localizes (``localization_name``)."""
    rows, cols = grid.shape
    map_w = 6.0
    fig, ax = plt.subplots(figsize=(map_w + 3.4, max(3.0, map_w * rows / max(cols, 1)) + 0.8))
    extent = _extent(grid)
    ax.imshow(grid_image(grid), extent=extent, interpolation="nearest", zorder=0)
    handles: list[Any] = [Patch(facecolor=np.array(rgb) / 255, edgecolor="0.5", label=label)
                          for label, rgb in AREA_LEGEND]
    if house is not None:
        _room_labels(ax, house)
    if true_xz is not None:
        true_xz = np.asarray(true_xz)
        _path(ax, true_xz, TRUE_PATH_CMAP, 2.5)
        handles.append(Line2D([], [], color=_cmap_colour(TRUE_PATH_CMAP, 0.5), lw=2.5,
                              label="true path (blue at the start → green at the end)"))
    if estimated_xz is not None:
        estimated_xz = np.asarray(estimated_xz)
        _path(ax, estimated_xz, ESTIMATE_CMAP, 1.8, "dashed")
        handles.append(Line2D([], [], color=_cmap_colour(ESTIMATE_CMAP, 0.4), lw=1.8, ls="--",
                              label=f"the agent's own estimate of its path\n({localization_name(agent_name)}; "
                                    "orange → yellow)"))
    if collided is not None and true_xz is not None:
        collided = np.asarray(collided, dtype=bool)
        hits = true_xz[1:][: len(collided)][collided[: len(true_xz) - 1]]
        if len(hits):
            ax.plot(hits[:, 0], hits[:, 1], "x", color=np.array(COLLISION_RGB) / 255, ms=7, mew=2, zorder=5)
        handles.append(Line2D([], [], ls="none", marker="x", color=np.array(COLLISION_RGB) / 255, ms=7, mew=2,
                              label=f"collision: a step blocked by an obstacle ({len(hits)})"))
    if goal_xz is not None:
        goal = np.array(GOAL_RGB) / 255
        ax.add_patch(plt.Circle(tuple(goal_xz), success_distance_m, color=goal, fill=False, lw=1.2, zorder=4))
        ax.plot(*goal_xz, "s", color=goal, ms=8, mec="white", zorder=6)
        handles.append(Line2D([], [], ls="none", marker="s", color=goal, ms=8, mec="white",
                              label=f"goal (circle: STOP within {success_distance_m:g} m succeeds)"))
    if start_xz is not None:
        ax.plot(*start_xz, "s", color="blue", ms=8, mec="white", zorder=6)
        handles.append(Line2D([], [], ls="none", marker="s", color="blue", ms=8, mec="white", label="start"))
    if true_xz is not None and len(true_xz) > 1:
        ax.plot(*true_xz[-1], "o", mfc="none", mec="black", ms=9, mew=1.8, zorder=6)
        handles.append(Line2D([], [], ls="none", marker="o", mfc="none", mec="black", ms=9, mew=1.8,
                              label="where the episode ended"))
        if estimated_xz is not None and len(estimated_xz) > 1:
            est_end, true_at = estimated_xz[-1], true_xz[len(estimated_xz) - 1]
            ax.plot([est_end[0], true_at[0]], [est_end[1], true_at[1]], ":", color="black", lw=1.2, zorder=5)
            error = float(np.linalg.norm(est_end - true_at))
            handles.append(Line2D([], [], ls=":", color="black", lw=1.2,
                                  label=f"localization error at the last estimate ({error:.2f} m)"))
    _add_scale_bar(ax, grid)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    lines = [title] if title else []
    if episode is not None:
        lines.append(episode_title(episode, agent_name))
    ax.set_title("\n".join(lines), fontsize=9, loc="left")
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False,
              borderaxespad=0.0)
    return fig


MIN_EPISODES_PER_BIN = 5
"""``plot_success_vs_distance`` uses fewer bins rather than bins of fewer episodes than this."""


def distance_bins(distances_m: np.ndarray, bins: int, min_count: int = 1) -> list[np.ndarray]:
    """Indices of ``distances_m`` in up to ``bins`` bins of (nearly) equal count, at least ``min_count`` each when
    there are that many values, in order of distance."""
    order = np.argsort(distances_m, kind="stable")
    n = max(1, min(bins, len(order) // max(min_count, 1)))
    return [g for g in np.array_split(order, n) if len(g)]


def plot_success_vs_distance(episodes: list[dict], path: str | Path, bins: int = 6, *,
                             agent_name: str | None = None) -> None:
    """Write ``success_vs_distance_figure`` as a PNG."""
    _save(success_vs_distance_figure(episodes, bins, agent_name=agent_name), path)


def success_vs_distance_figure(episodes: list[dict], bins: int = 6, *, agent_name: str | None = None
                               ) -> plt.Figure:
    """Success rate against the episode's geodesic start-goal distance: per bin of (nearly) equal episode count
    (``MIN_EPISODES_PER_BIN`` at least), the rate as a bar across the bin with its Wilson 95 % interval shaded, and
    the bin's mean SPL; each episode as a jittered dot at 1 (success) or 0 (failure)."""
    d = np.array([e["geodesic_distance"] for e in episodes], dtype=np.float64)
    s = np.array([e["success"] for e in episodes], dtype=np.float64)
    p = np.array([e["spl"] for e in episodes], dtype=np.float64)
    groups = distance_bins(d, bins, MIN_EPISODES_PER_BIN)
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    rng = np.random.default_rng(0)  # jitter only; fixed so the picture is reproducible
    jitter = rng.uniform(-0.035, 0.035, len(d))
    ok = s > 0.5
    ax.scatter(d[ok], 1.0 + jitter[ok], s=12, color="#2ca02c", alpha=0.55, lw=0, zorder=2)
    ax.scatter(d[~ok], 0.0 + jitter[~ok], s=12, color="#d62728", alpha=0.55, lw=0, zorder=2)
    # Bin edges halfway between neighbouring bins, so the bars tile the distance axis like a histogram.
    firsts, lasts = [float(d[g].min()) for g in groups], [float(d[g].max()) for g in groups]
    edges = [firsts[0]] + [(lasts[i] + firsts[i + 1]) / 2 for i in range(len(groups) - 1)] + [lasts[-1]] \
        if groups else []
    pad = 0.02 * max(float(np.ptp(d)), 1.0) if len(d) else 0.0
    for i, g in enumerate(groups):
        lo, hi = edges[i] - (pad if i == 0 else 0.0), edges[i + 1] + (pad if i == len(groups) - 1 else 0.0)
        rate = float(s[g].mean())
        c_lo, c_hi = wilson_ci95(float(s[g].sum()), len(g))
        ax.fill_between([lo, hi], c_lo, c_hi, color="#1f77b4", alpha=0.2, lw=0, zorder=1)
        ax.plot([lo, hi], [rate, rate], color="#1f77b4", lw=2.5, zorder=3, solid_capstyle="butt")
        ax.plot([(lo + hi) / 2], [float(p[g].mean())], "D", color="#ff7f0e", ms=6, mec="white", zorder=4)
        ax.text((lo + hi) / 2, 1.085, f"{int(round(s[g].sum()))}/{len(g)}", ha="center", va="center", fontsize=7,
                color="#1f77b4")
        if i:
            ax.axvline(lo, color="#1f77b4", lw=0.6, alpha=0.4, zorder=1)
    handles = [
        Line2D([], [], color="#1f77b4", lw=2.5, label="success rate of a distance bin\n(the bar spans the bin; "
                                                       "label: successes / episodes)"),
        Patch(facecolor="#1f77b4", alpha=0.2, label="95 % interval of that rate (Wilson)"),
        Line2D([], [], ls="none", color="#ff7f0e", marker="D", ms=6, mec="white", label="mean SPL of the bin"),
        Line2D([], [], ls="none", marker="o", color="#2ca02c", alpha=0.6, ms=4,
               label="one episode that succeeded (at 1, jittered)"),
        Line2D([], [], ls="none", marker="o", color="#d62728", alpha=0.6, ms=4,
               label="one episode that failed (at 0, jittered)"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False,
              borderaxespad=0.0)
    ax.set_xlabel("geodesic (shortest-path) distance from start to goal (m)")
    ax.set_ylabel("success rate (fraction of episodes)")
    ax.set_ylim(-0.08, 1.13)
    ax.grid(alpha=0.3)
    who = f"{agent_name}: " if agent_name else ""
    binning = (f"{len(groups)} bins of equal count" if len(groups) > 1
               else f"one bin (fewer than {2 * MIN_EPISODES_PER_BIN} episodes to split)")
    ax.set_title(f"{who}success vs. distance to the goal: {len(d)} episodes, {s.mean():.0%} successful, {binning}"
                 if len(d) else f"{who}success vs. distance to the goal (no episodes)", fontsize=9, loc="left")
    return fig


def map_frames(grid: NavGrid, true_xz: np.ndarray, height: int, *, estimated_xz: np.ndarray | None = None,
               goal_xz: np.ndarray | None = None, success_distance_m: float | None = None,
               collided: np.ndarray | None = None) -> list[np.ndarray]:
    """Per step t, a (height, W, 3) uint8 top-down map with the start (dark blue), the true path (blue, 3 px
    squares), collisions (magenta 5 px crosses over everything else; ``collided``: (T - 1,) bool, one per step,
    marking ``true_xz[1:]``) and the estimated path (orange, 1 px dots drawn on top, so that both stay visible
    where they agree) up to t, the goal (red) and its success circle (a 1 px red ring of radius
    ``success_distance_m``): the map panel of ``write_episode_gif``. Paths are (T, 2) world x-z arrays."""
    from PIL import Image

    base = grid_image(grid)
    scale = height / base.shape[0]
    width = max(1, round(base.shape[1] * scale))
    base = np.asarray(Image.fromarray(base).resize((width, height), Image.NEAREST))

    def pixel(p: np.ndarray) -> tuple[int, int]:
        col = (float(p[0]) - grid.origin[0]) / grid.cell_m * scale
        row = (float(p[1]) - grid.origin[1]) / grid.cell_m * scale
        return min(max(int(row), 0), height - 1), min(max(int(col), 0), width - 1)

    def dot(img: np.ndarray, p: np.ndarray, color: tuple[int, int, int], r: int = 1) -> None:
        row, col = pixel(p)
        img[max(0, row - r):row + r + 1, max(0, col - r):col + r + 1] = color

    def cross(img: np.ndarray, p: np.ndarray, color: tuple[int, int, int], r: int = 2) -> None:
        row, col = pixel(p)
        for i in range(-r, r + 1):
            for c in (col - i, col + i):
                if 0 <= row + i < height and 0 <= c < width:
                    img[row + i, c] = color

    frames, canvas = [], base.copy()
    if goal_xz is not None and success_distance_m is not None:
        # The pixels whose centres lie within half a pixel of the circle.
        centre_col = (float(goal_xz[0]) - grid.origin[0]) / grid.cell_m * scale
        centre_row = (float(goal_xz[1]) - grid.origin[1]) / grid.cell_m * scale
        rows, cols = np.mgrid[0:height, 0:width] + 0.5
        ring = np.abs(np.hypot(rows - centre_row, cols - centre_col) - success_distance_m / grid.cell_m * scale)
        canvas[ring <= 0.5] = GIF_GOAL_RGB
    if goal_xz is not None:
        dot(canvas, goal_xz, GIF_GOAL_RGB, 2)
    if len(true_xz):
        dot(canvas, true_xz[0], GIF_START_RGB, 2)
    hits = np.zeros(len(true_xz), dtype=bool)
    if collided is not None:
        steps = np.asarray(collided, dtype=bool)[: max(len(true_xz) - 1, 0)]
        hits[1:1 + len(steps)] = steps
    for t in range(len(true_xz)):
        dot(canvas, true_xz[t], GIF_TRUE_RGB)
        if estimated_xz is not None and t < len(estimated_xz):
            dot(canvas, estimated_xz[t], GIF_ESTIMATE_RGB, 0)
        frame = canvas.copy()
        dot(frame, true_xz[t], (0, 0, 0), 2)
        for hit in true_xz[: t + 1][hits[: t + 1]]:  # on top of everything, the agent included
            cross(frame, hit, GIF_COLLISION_RGB)
        frames.append(frame)
    return frames


MapKey = tuple[tuple[str, tuple[int, int, int], str], ...]
"""A colour key: (label, RGB, colour in words) per element (``gif_map_key``)."""


def gif_scale(width: int, height: int) -> int:
    """The integer upscaling that brings a (height, width) frame to at least GIF_MIN_HEIGHT_PX x GIF_MIN_WIDTH_PX."""
    return max(1, math.ceil(GIF_MIN_HEIGHT_PX / height), math.ceil(GIF_MIN_WIDTH_PX / width))


def write_episode_gif(rgb: list[np.ndarray], depth: list[np.ndarray], path: str | Path, fps: int = 8,
                      maps: list[np.ndarray] | None = None, *, actions: list[int] | None = None,
                      distances_m: list[float] | None = None, map_key: MapKey | None = None) -> None:
    """Animated GIF of an episode's observations, readable as is: RGB (H, W, 3) uint8 beside depth (H, W, 1) in
    [0, 1] (grey, dark = near) and, if given, a map panel per frame (``map_frames`` with height H), upscaled with
    nearest neighbour by ``gif_scale``, under a header naming the panels and over a caption per frame: step, the
    action that led to the frame (``actions``: one per step, frame t > 0 follows ``actions[t - 1]``), the geodesic
    distance to the goal (``distances_m``: one per frame) and, on lines of its own, the map's colour key
    (``map_key``: ``gif_map_key`` of the agent; by default ``gif_map_key()``)."""
    from PIL import Image, ImageDraw, ImageFont

    h, w = rgb[0].shape[:2]
    map_w = maps[0].shape[1] if maps else 0
    k = gif_scale(2 * w + map_w, h)
    font = ImageFont.load_default(size=max(12, 6 * k))
    line_h = int(font.size * 1.5)
    total_w = (2 * w + map_w) * k
    key = gif_map_key() if map_key is None else map_key
    key_rows = _key_rows(key, font, total_w) if maps is not None else []
    names = ["camera RGB (noisy)", "depth (dark = near, black = no reading)"] + (["map (top-down)"] if maps else [])
    frames = []
    last = len(rgb) - 1
    for t, (color, d) in enumerate(zip(rgb, depth)):
        grey = (np.clip(d[..., 0], 0.0, 1.0) * 255).astype(np.uint8)
        panels = [color, np.repeat(grey[..., None], 3, axis=2)]
        if maps is not None:
            panels.append(maps[min(t, len(maps) - 1)])
        body = np.concatenate(panels, axis=1).repeat(k, axis=0).repeat(k, axis=1)
        canvas = Image.new("RGB", (total_w, (2 + len(key_rows)) * line_h + h * k), (255, 255, 255))
        canvas.paste(Image.fromarray(body), (0, line_h))
        draw = ImageDraw.Draw(canvas)
        for x, name in zip((0, w * k, 2 * w * k), names):
            draw.text((x + 6, line_h // 6), name, fill=(0, 0, 0), font=font)
        parts = [f"step {t} / {last}"]
        if actions is not None:
            parts.append("start" if t == 0 else f"after: {ACTION_NAMES.get(int(actions[t - 1]), actions[t - 1])}")
        if distances_m is not None and t < len(distances_m):
            parts.append(f"{distances_m[t]:.2f} m to the goal")
        y = line_h + h * k + line_h // 6
        draw.text((6, y), "   ·   ".join(parts), fill=(0, 0, 0), font=font)
        for i, row in enumerate(key_rows):
            _draw_key_row(draw, row, y + (i + 1) * line_h, font)
        frames.append(canvas)
    palette = _gif_palette(frames)
    frames = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_save(path, lambda tmp: frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                                                 duration=int(1000 / fps), loop=0))


def _gif_palette(frames: list[Any]) -> Any:
    """One palette for every frame: the map and key colours exactly (a GIF holds 256 colours and an adaptive
    palette per frame would shift them), then the colours of up to 16 frames spread over the episode."""
    from PIL import Image

    reserved = [(255, 255, 255), (0, 0, 0), GIF_START_RGB, GIF_TRUE_RGB, GIF_ESTIMATE_RGB, GIF_GOAL_RGB,
                GIF_COLLISION_RGB, *(rgb for _, rgb in AREA_LEGEND)]
    picks = frames[:: max(1, len(frames) // 16)][:16]
    small = [f.resize((f.width // 4, f.height // 4), Image.NEAREST) for f in picks]
    mosaic = Image.new("RGB", (small[0].width, small[0].height * len(small)))
    for i, f in enumerate(small):
        mosaic.paste(f, (0, i * f.height))
    adaptive = mosaic.quantize(colors=256 - len(reserved)).getpalette()[: 3 * (256 - len(reserved))]
    flat = [c for rgb in reserved for c in rgb] + adaptive
    palette = Image.new("P", (1, 1))
    palette.putpalette(flat + [0] * (768 - len(flat)))
    return palette


def gif_map_key(agent_name: str | None = None) -> MapKey:
    """Colour key of the GIF's map panel (``map_frames``) for ``agent_name``: (label, RGB, colour in words) per
    element, the estimate named by how the agent localizes (``LOCALIZATION``) and left out for an agent that
    estimates nothing (oracle, planner); with no name, the estimate of 'its odometry'."""
    estimate = agent_name is None or agent_name in LOCALIZATION
    return tuple(entry for entry in (
        ("agent", (0, 0, 0), "black"),
        ("start", GIF_START_RGB, "dark blue"),
        ("true path", GIF_TRUE_RGB, "blue"),
        (f"estimate ({localization_name(agent_name)})", GIF_ESTIMATE_RGB, "orange") if estimate else None,
        ("goal and success circle", GIF_GOAL_RGB, "red"),
        ("collisions", GIF_COLLISION_RGB, "magenta"),
    ) if entry is not None)


def describe_map_key(map_key: MapKey) -> str:
    """The key in words, e.g. 'black agent, dark blue start, ..., magenta collisions' (``mapless demo`` prints it)."""
    return ", ".join(f"{colour} {label}" for label, _, colour in map_key)


def _key_rows(map_key: MapKey, font: Any, width: int) -> list[list[tuple[str, tuple[int, int, int]]]]:
    """The key's entries in rows that fit ``width`` pixels, in order."""
    from PIL import Image, ImageDraw

    draw = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    rows: list[list[tuple[str, tuple[int, int, int]]]] = [[]]
    used = 6
    for label, rgb, _ in map_key:
        entry_w = _key_entry_width(draw, label, font)
        if rows[-1] and used + entry_w > width:
            rows.append([])
            used = 6
        rows[-1].append((label, rgb))
        used += entry_w
    return [row for row in rows if row]


def _key_entry_width(draw: Any, label: str, font: Any) -> int:
    return int(font.size * 0.8) + 4 + int(draw.textlength(label, font=font)) + 14


def _draw_key_row(draw: Any, row: list[tuple[str, tuple[int, int, int]]], y: int, font: Any) -> None:
    box = int(font.size * 0.8)
    x = 6
    for label, rgb in row:
        draw.rectangle((x, y + 2, x + box, y + 2 + box), fill=rgb)
        draw.text((x + box + 4, y), label, fill=(0, 0, 0), font=font)
        x += _key_entry_width(draw, label, font)


def plot_drift(result: dict, path: str | Path) -> None:
    """Mean VO position error vs step with the 25-75 % band over running episodes (``mapless.eval.drift.vo_drift``
    output)."""
    curve = result["position_error_m"]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.fill_between(curve["step"], curve["p25"], curve["p75"], alpha=0.3, label="25-75 %")
    ax.plot(curve["step"], curve["mean"], label="mean")
    ax.set_xlabel("VO steps")
    ax.set_ylabel("position error (m)")
    ax.set_title(f"VO drift over {result['num_episodes']} episodes" + (" (TTA)" if result.get("tta") else ""))
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)
