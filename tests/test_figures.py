"""Figures: the GIF's map panel puts the paths where the grid says they are; maps, plots and GIFs explain
themselves (legend entries, titles in words, units, binned rates with Wilson intervals, readable GIF size)."""

from __future__ import annotations

import math

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import LineCollection, PathCollection
from PIL import Image

from mapless.config import TINY
from mapless.eval.result import AGENTS
from mapless.eval.figures import (
    COLLISION_RGB,
    ESTIMATE_CMAP,
    GIF_COLLISION_RGB,
    GIF_ESTIMATE_RGB,
    GIF_GOAL_RGB,
    GIF_MIN_HEIGHT_PX,
    GIF_MIN_WIDTH_PX,
    GIF_TRUE_RGB,
    GOAL_RGB,
    LOCALIZATION,
    describe_map_key,
    distance_bins,
    episode_title,
    gif_map_key,
    gif_scale,
    map_frames,
    plot_success_vs_distance,
    plot_topdown,
    success_vs_distance_figure,
    topdown_figure,
    write_episode_gif,
)
from mapless.scenes.catalog import load_scene
from mapless.scenes.navgrid import NavGrid
from mapless.actions import MOVE_FORWARD, TURN_LEFT
from mapless.task.metrics import wilson_ci95


def _grid() -> NavGrid:
    free = np.ones((20, 40), bool)
    return NavGrid(origin=(-1.0, 2.0), cell_m=0.1, floor_y=0.0, floor=free, obstacles=~free, segments=np.zeros((0, 4)))


def _episode(**overrides) -> dict:
    e = {"episode_id": "test-0-12", "scene_id": "procedural/apartment/1100000", "success": 1.0, "spl": 0.71,
         "geodesic_distance": 4.12, "path_length": 5.8, "steps": 44, "collisions": 2, "distance_to_goal": 0.23}
    return {**e, **overrides}


def _legend(fig: plt.Figure) -> list[str]:
    return [t.get_text() for t in fig.axes[0].get_legend().get_texts()]


# ------------------------------------------------------------------------------------------------ map panel
def test_map_frames_draw_true_estimate_and_goal_at_their_cells():
    grid = _grid()
    true_xz = np.array([[-0.95, 2.05], [0.0, 2.5], [1.0, 3.0]])
    est = np.array([[-0.95, 2.05], [0.0, 2.5], [0.5, 2.5]])
    frames = map_frames(grid, true_xz, 40, estimated_xz=est, goal_xz=np.array([2.5, 3.5]))
    assert len(frames) == 3 and frames[0].shape == (40, 80, 3) and frames[0].dtype == np.uint8
    last = frames[-1]
    # x 0.0 -> column (0.0 + 1.0) / 0.1 * 2 = 20, z 2.5 -> row 10: the true path (blue) stays drawn.
    # Where the estimate agrees (t = 1) its 1 px dot sits inside the true path's 3 px square: both visible.
    assert tuple(last[10, 20]) == GIF_ESTIMATE_RGB and tuple(last[10, 21]) == GIF_TRUE_RGB
    assert tuple(last[10, 30]) == GIF_ESTIMATE_RGB  # the estimate at x 0.5
    assert tuple(last[10, 31]) != GIF_ESTIMATE_RGB  # a 1 px dot
    assert tuple(last[30, 70]) == (220, 30, 30)  # goal at (2.5, 3.5)
    assert tuple(last[20, 40]) == (0, 0, 0)  # current position marker at (1.0, 3.0)
    assert tuple(frames[0][20, 40]) != (0, 0, 0)  # not yet there at t = 0


# ------------------------------------------------------------------------------------------------ GIF
def test_episode_gif_is_upscaled_with_nearest_neighbour_and_captioned(tmp_path):
    grid = _grid()
    rgb = [np.full((40, 64, 3), 60 * t, np.uint8) for t in range(3)]  # distinct frames (PIL merges equal ones)
    rgb[0][:, :32] = (200, 10, 10)  # a sharp edge that nearest-neighbour upscaling keeps sharp
    depth = [np.full((40, 64, 1), 0.5, np.float32)] * 3
    maps = map_frames(grid, np.array([[0.0, 2.5]] * 3), 40)
    write_episode_gif(rgb, depth, tmp_path / "e.gif", maps=maps, actions=[MOVE_FORWARD, TURN_LEFT],
                      distances_m=[3.0, 2.75, 2.75])
    gif = Image.open(tmp_path / "e.gif")
    k = gif_scale(64 + 64 + 80, 40)
    assert k >= 3 and k == max(math.ceil(GIF_MIN_HEIGHT_PX / 40), math.ceil(GIF_MIN_WIDTH_PX / 208))
    width, height = gif.size
    assert width == (64 + 64 + 80) * k >= GIF_MIN_WIDTH_PX and gif.n_frames == 3
    body_h = 40 * k
    first = np.asarray(gif.convert("RGB"))
    top = _body_top(first)
    assert top >= 12 and height - top - body_h >= 24  # a header above the panels, caption and key below
    panel = first[top:top + body_h]
    # The RGB edge at column 32 becomes a sharp edge at 32 k (no blending), red exactly on one side.
    assert tuple(panel[5, 32 * k - 1]) == (200, 10, 10) and tuple(panel[5, 32 * k]) == (0, 0, 0)
    # Header and caption carry text (dark pixels on the white strips).
    assert (first[:top] < 100).any() and (first[top + body_h:] < 100).any()
    # The map's key colours survive the GIF palette exactly.
    colours = {tuple(c) for c in first.reshape(-1, 3)}
    assert GIF_TRUE_RGB in colours and GIF_ESTIMATE_RGB in colours


def _body_top(frame: np.ndarray) -> int:
    """The first row of the GIF's panels: where column 2 turns the RGB panel's red (200, 10, 10)."""
    return int(np.flatnonzero((frame[:, 2] == (200, 10, 10)).all(axis=1))[0])


def test_map_frames_draw_the_success_circle_and_collisions_over_the_agent():
    grid = _grid()
    true_xz = np.array([[-0.95, 2.05], [0.0, 2.5], [1.0, 3.0]])
    frames = map_frames(grid, true_xz, 40, goal_xz=np.array([2.5, 3.5]), success_distance_m=0.36,
                        collided=np.array([False, True]))
    last = frames[-1]
    # Goal (2.5, 3.5) -> pixel (row 30, col 70); 0.36 m = 7.2 px: a 1 px ring 7 px away, nothing in between.
    for row, col in ((30, 77), (30, 62), (37, 70), (22, 70)):
        assert tuple(last[row, col]) == GIF_GOAL_RGB, (row, col)
    for row, col in ((30, 74), (30, 79), (33, 70)):
        assert tuple(last[row, col]) != GIF_GOAL_RGB, (row, col)
    # Step 2 was blocked: a magenta cross at (1.0, 3.0) -> (20, 40), drawn over the black agent marker.
    for row, col in ((20, 40), (18, 38), (22, 42), (18, 42), (22, 38)):
        assert tuple(last[row, col]) == GIF_COLLISION_RGB, (row, col)
    assert tuple(last[19, 40]) == (0, 0, 0)  # the agent marker around the cross
    assert not (frames[1] == GIF_COLLISION_RGB).all(axis=2).any()  # not before the collision
    without = map_frames(grid, true_xz, 40, goal_xz=np.array([2.5, 3.5]))
    assert tuple(without[-1][30, 77]) != GIF_GOAL_RGB  # no success distance, no circle


def test_episode_gif_shows_the_success_circle_and_collisions_in_their_colours(tmp_path):
    grid = _grid()
    true_xz = np.array([[-0.95, 2.05], [0.0, 2.5], [1.0, 3.0]])
    maps = map_frames(grid, true_xz, 40, goal_xz=np.array([2.5, 3.5]), success_distance_m=0.36,
                      collided=np.array([False, True]))
    rgb = [np.full((40, 64, 3), (200, 10, 10), np.uint8) for _ in range(3)]
    rgb[1][:, 40:], rgb[2][:, 40:] = 50, 90  # distinct frames (PIL merges equal ones)
    depth = [np.full((40, 64, 1), 0.5, np.float32)] * 3
    write_episode_gif(rgb, depth, tmp_path / "e.gif", maps=maps, map_key=gif_map_key("vo-fused"))
    gif = Image.open(tmp_path / "e.gif")
    k = gif_scale(64 + 64 + 80, 40)
    gif.seek(2)
    last = np.asarray(gif.convert("RGB"))
    top, left = _body_top(last), 2 * 64 * k
    ring = last[top + 30 * k:top + 31 * k, left + 77 * k:left + 78 * k]  # map pixel (30, 77), upscaled
    assert (ring == GIF_GOAL_RGB).all()
    cross = last[top + 18 * k:top + 19 * k, left + 38 * k:left + 39 * k]  # map pixel (18, 38)
    assert (cross == GIF_COLLISION_RGB).all()


def test_gif_key_names_the_localization_and_the_demo_line_says_the_same_colours():
    key = gif_map_key("vo-fused-tta")
    assert ("estimate (fused odometry, test-time ensembled)", GIF_ESTIMATE_RGB, "orange") in key
    assert ("goal and success circle", GIF_GOAL_RGB, "red") in key
    assert ("collisions", GIF_COLLISION_RGB, "magenta") in key
    assert len({rgb for _, rgb, _ in key}) == len(key)  # every element its own colour
    words = describe_map_key(key)
    assert "orange estimate (fused odometry" in words and "red goal and success circle" in words
    assert "magenta collisions" in words and "blue true path" in words
    assert not any("estimate" in label for label, _, _ in gif_map_key("planner"))  # it estimates nothing


def test_gif_scale_reaches_the_minimum_size_and_leaves_large_frames_alone():
    assert gif_scale(160 * 2 + 150, 90) == 3  # the cpu preset: 160x90 frames, 3x -> 1410 px wide
    assert gif_scale(640 * 2 + 600, 360) == 1  # the paper preset is big enough
    assert gif_scale(64 * 2 + 64, 64) == 5  # tiny: 5x to reach 270 px high and 900 px wide


# ------------------------------------------------------------------------------------------------ top-down maps
def test_episode_map_has_a_legend_entry_per_element_and_a_title_in_words():
    grid = _grid()
    true_xz = np.array([[-0.5, 2.5], [0.0, 2.5], [0.0, 2.5], [0.5, 3.0]])
    est = np.array([[-0.5, 2.5], [0.1, 2.6], [0.2, 2.7]])
    fig = topdown_figure(grid, true_xz=true_xz, estimated_xz=est, start_xz=true_xz[0],
                         goal_xz=np.array([1.0, 3.2]), episode=_episode(), agent_name="vo-tta",
                         collided=np.array([False, True, False]))
    try:
        legend = "\n".join(_legend(fig))
        # The last estimate (0.2, 2.7) belongs to true position 2, (0.0, 2.5): error sqrt(0.08) = 0.28 m.
        for words in ("navigable", "walls and furniture", "no floor", "true path", "estimate", "start", "goal",
                      "0.36 m", "collision", "(1)", "ended", "localization error at the last estimate (0.28 m)"):
            assert words in legend, words
        title = fig.axes[0].get_title(loc="left")
        assert title.startswith("episode test-0-12 · success · geodesic 4.1 m · SPL 0.71\n")
        assert "vo-tta agent" in title and "2 collisions" in title and "d0" not in title
        ax = fig.axes[0]
        assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "z (m)"
        assert ax.get_xlim() == pytest.approx((-1.0, 3.0)) and ax.get_ylim() == pytest.approx((4.0, 2.0))
        assert any("scale: " in t.get_text() for t in _all_texts(fig))
    finally:
        plt.close(fig)


@pytest.mark.parametrize("agent, words", [("gt-policy", "true egomotion"), ("vo", "learned VO"),
                                          ("vo-tta", "learned VO, test-time ensembled"),
                                          ("vo-geometric", "geometric odometry"), ("vo-fused", "fused odometry"),
                                          ("vo-fused-tta", "fused odometry, test-time ensembled")])
def test_episode_map_legend_names_how_the_agent_localizes(agent, words):
    true_xz = np.array([[-0.5, 2.5], [0.0, 2.5], [0.5, 3.0]])
    fig = topdown_figure(_grid(), true_xz=true_xz, estimated_xz=true_xz[:2] + 0.1, agent_name=agent)
    try:
        (entry,) = [t for t in _legend(fig) if "estimate of its path" in t]
        assert f"({words}; orange → yellow)" in entry and "visual odometry" not in entry
    finally:
        plt.close(fig)


def test_every_agent_with_an_estimate_has_a_localization_name():
    assert set(LOCALIZATION) == set(AGENTS) - {"oracle", "planner"}


def test_the_estimate_never_takes_the_goal_or_collision_colours():
    """The estimate once started in the red of the goal and the collision crosses (an autumn colormap)."""
    grid = _grid()
    true_xz = np.array([[-0.5, 2.5], [0.0, 2.5], [0.0, 2.5], [0.5, 3.0]])
    fig = topdown_figure(grid, true_xz=true_xz, estimated_xz=true_xz[:3] + 0.05, start_xz=true_xz[0],
                         goal_xz=np.array([1.0, 3.2]), collided=np.array([False, True, False]))
    try:
        ax = fig.axes[0]
        (cross,) = [line for line in ax.get_lines() if line.get_marker() == "x"]
        (square,) = [line for line in ax.get_lines() if line.get_marker() == "s" and
                     tuple(line.get_xdata()) == (1.0,)]
        assert np.allclose(matplotlib.colors.to_rgb(cross.get_color()), np.array(COLLISION_RGB) / 255)
        assert np.allclose(matplotlib.colors.to_rgb(square.get_color()), np.array(GOAL_RGB) / 255)
        estimate = [c for c in ax.collections if isinstance(c, LineCollection) and c.cmap is ESTIMATE_CMAP]
        assert len(estimate) == 1
        shades = ESTIMATE_CMAP(np.linspace(0.0, 1.0, 11))[:, :3]
        for rgb in (GOAL_RGB, COLLISION_RGB):
            assert np.linalg.norm(shades - np.array(rgb) / 255, axis=1).min() > 0.3, rgb
        # The GIF's estimate is the colormap's first colour: the same orange in both pictures.
        assert np.allclose(shades[0], np.array(GIF_ESTIMATE_RGB) / 255)
    finally:
        plt.close(fig)


def _all_texts(fig: plt.Figure) -> list:
    return [t for t in fig.findobj(lambda o: hasattr(o, "get_text"))]


def test_failed_episode_title_says_failure():
    assert episode_title(_episode(success=0.0, spl=0.0), None).startswith("episode test-0-12 · failure · ")


def test_house_map_labels_rooms_and_has_the_area_legend_and_scale_bar(tmp_path):
    scene = load_scene("procedural/apartment/1100000", TINY)
    fig = topdown_figure(scene.navgrid, title=scene.scene_id, house=scene.house)
    try:
        texts = [t.get_text() for t in fig.axes[0].texts]
        rooms = [r for r in scene.house.rooms if r.kind != "corridor"]
        assert sum(t.startswith("room ") for t in texts) == len(rooms) >= 1
        assert len(_legend(fig)) == 4  # the four kinds of area; no episode, no path entries
        assert any(t.get_text().startswith("scale: ") and t.get_text().endswith(" m") for t in _all_texts(fig))
    finally:
        plt.close(fig)
    plot_topdown(scene.navgrid, tmp_path / "house.png", title=scene.scene_id)  # the `scenes show` call
    assert Image.open(tmp_path / "house.png").size[0] > 600


# ------------------------------------------------------------------------------------------------ success vs distance
def test_distance_bins_have_equal_counts_and_a_minimum_size():
    d = np.arange(30, dtype=float)[::-1]
    bins = distance_bins(d, 6, min_count=5)
    assert [len(b) for b in bins] == [5] * 6
    assert [float(d[b].min()) for b in bins] == [0.0, 5.0, 10.0, 15.0, 20.0, 25.0]
    assert len(distance_bins(d[:12], 6, min_count=5)) == 2  # 12 episodes: 2 bins of 6, not 6 of 2
    assert len(distance_bins(d[:4], 6, min_count=5)) == 1


def test_success_vs_distance_shows_binned_rates_with_wilson_bands_not_joined_points(tmp_path):
    rng = np.random.default_rng(0)
    d = rng.uniform(1.0, 10.0, 40)
    episodes = [{"geodesic_distance": float(x), "success": float(x < 5.0), "spl": 0.7 * float(x < 5.0)} for x in d]
    fig = success_vs_distance_figure(episodes, bins=4, agent_name="planner")
    try:
        ax = fig.axes[0]
        assert "(m)" in ax.get_xlabel() and "success rate" in ax.get_ylabel()
        assert ax.get_title(loc="left").startswith("planner: success vs. distance") and "40 episodes" in \
            ax.get_title(loc="left")
        # Episodes are scatter points, never a line through them.
        points = [c for c in ax.collections if isinstance(c, PathCollection)]
        assert sum(len(c.get_offsets()) for c in points) == 40
        assert all(len(line.get_xdata()) <= 2 for line in ax.get_lines())  # bars and markers only
        # One bar per bin at its success rate, spanning the bin; bins tile the distance axis.
        bars = [line for line in ax.get_lines() if len(line.get_xdata()) == 2 and line.get_ydata()[0] ==
                line.get_ydata()[1] and line.get_linewidth() == 2.5]
        assert len(bars) == 4
        groups = distance_bins(d, 4, 5)
        rates = sorted(float(np.mean([episodes[i]["success"] for i in g])) for g in groups)
        assert sorted(b.get_ydata()[0] for b in bars) == pytest.approx(rates)
        spans = sorted((b.get_xdata()[0], b.get_xdata()[1]) for b in bars)
        assert all(spans[i][1] == pytest.approx(spans[i + 1][0]) for i in range(3))
        labels = [t.get_text() for t in ax.texts]
        assert sorted(labels) == sorted(f"{int(sum(episodes[i]['success'] for i in g))}/{len(g)}" for g in groups)
        assert "Wilson" in "\n".join(_legend(fig))
        # The shaded band of the lowest-distance bin is that bin's Wilson interval.
        first = min(groups, key=lambda g: d[g].min())
        band = min(ax.collections[2:], key=lambda c: c.get_paths()[0].vertices[:, 0].min())
        ys = band.get_paths()[0].vertices[:, 1]
        assert (ys.min(), ys.max()) == pytest.approx(wilson_ci95(sum(episodes[i]["success"] for i in first),
                                                                 len(first)))
    finally:
        plt.close(fig)
    plot_success_vs_distance(episodes, tmp_path / "s.png")
    assert Image.open(tmp_path / "s.png").size[0] > 600
