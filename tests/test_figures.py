"""Figures: the GIF's map panel puts the paths where the grid says they are."""

from __future__ import annotations

import numpy as np

from mapless.eval.figures import map_frames, write_episode_gif
from mapless.scenes.navgrid import NavGrid


def _grid() -> NavGrid:
    free = np.ones((20, 40), bool)
    return NavGrid(navigable=free, origin=(-1.0, 2.0), cell_m=0.1, floor_y=0.0, obstacles=~free, floor=free)


def test_map_frames_draw_true_estimate_and_goal_at_their_cells():
    grid = _grid()
    true_xz = np.array([[-0.95, 2.05], [0.0, 2.5], [1.0, 3.0]])
    est = np.array([[-0.95, 2.05], [0.5, 2.5]])
    frames = map_frames(grid, true_xz, 40, estimated_xz=est, goal_xz=np.array([2.5, 3.5]))
    assert len(frames) == 3 and frames[0].shape == (40, 80, 3) and frames[0].dtype == np.uint8
    last = frames[-1]
    # x 0.0 -> column (0.0 + 1.0) / 0.1 * 2 = 20, z 2.5 -> row 10: the true path (blue) stays drawn.
    assert tuple(last[10, 20]) == (40, 90, 220)
    assert tuple(last[10, 30]) == (250, 150, 20)  # the estimate at x 0.5
    assert tuple(last[30, 70]) == (220, 30, 30)  # goal at (2.5, 3.5)
    assert tuple(last[20, 40]) == (0, 0, 0)  # current position marker at (1.0, 3.0)
    assert tuple(frames[0][20, 40]) != (0, 0, 0)  # not yet there at t = 0


def test_episode_gif_has_a_map_panel(tmp_path):
    from PIL import Image

    grid = _grid()
    rgb = [np.full((40, 64, 3), 60 * t, np.uint8) for t in range(3)]  # distinct frames (PIL merges equal ones)
    depth = [np.full((40, 64, 1), 0.5, np.float32)] * 3
    maps = map_frames(grid, np.array([[0.0, 2.5]] * 3), 40)
    write_episode_gif(rgb, depth, tmp_path / "e.gif", maps=maps)
    gif = Image.open(tmp_path / "e.gif")
    assert gif.size == (64 + 64 + 80, 40) and gif.n_frames == 3
