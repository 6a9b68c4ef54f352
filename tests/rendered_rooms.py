"""Scenes with known geometry for tests that render (imported by test modules; pytest puts tests/ on sys.path).

A grey, untextured room around ``START``: the geometric odometry's recovery tests and the VO warp tests
(de-rotation, forward compensation, refinement) render their frames in it; ``render_pairs`` renders VO pairs there.
"""

from __future__ import annotations

import numpy as np

from mapless.config import CPU, CameraConfig
from mapless.scenes.shapes import Material, box, prism, quad, with_textures
from mapless.sim.renderer import Renderer
from mapless.sim.sensor_noise import clip_and_normalize_depth
from mapless.vo.model import stack_pair

GREY = Material(-1, (0.6, 0.6, 0.6))
NO_TEXTURES = np.zeros((0, 1, 1, 3), np.uint8)
START = np.array([0.3, 0.0, 0.5, 0.2])
"""Agent pose (x, y, z, yaw) inside ``room()``."""


def wall(a, b, height=2.6):
    """Vertical quad from floor point a = (x, z) to b, visible from its left side going a -> b seen from above."""
    (x0, z0), (x1, z1) = a, b
    return quad(np.array([(x0, 0, z0), (x1, 0, z1), (x1, height, z1), (x0, height, z0)]), GREY)


def floor(half=40.0):
    return quad(np.array([(-half, 0, half), (half, 0, half), (half, 0, -half), (-half, 0, -half)]), GREY)


def room():
    """A 5.5 x 6 m room with two boxes and a diamond pillar (faces at 45 deg): from START every planar direction is
    constrained in both frames of every test motion."""
    x0, x1, z0, z1 = -2.5, 3.0, -4.0, 2.0
    parts = [floor(), wall((x0, z1), (x0, z0)), wall((x1, z0), (x1, z1)), wall((x0, z0), (x1, z0)),
             wall((x1, z1), (x0, z1)), box(np.array([0.5, 0.0, -2.5]), np.array([1.1, 0.9, -1.9]), GREY),
             box(np.array([-1.2, 0.0, -2.2]), np.array([-0.7, 1.2, -1.7]), GREY),
             prism(np.array([0.1, -3.3]), 0.35, 0.0, 1.5, 4, GREY)]
    return with_textures(parts, NO_TEXTURES)


def render_pairs(poses, camera: CameraConfig = CPU.camera):
    """Noise-free frame pairs (batch 1, ``stack_pair`` order, 'rgbd') from START to each of ``poses`` (a dict of
    name -> pose), rendered in ``room()`` by ``camera``."""
    renderer = Renderer(camera)
    renderer.set_scene(room())

    def obs(pose):
        rgb, depth = renderer.render_clean(pose)
        depth = clip_and_normalize_depth(depth, camera.min_depth_m, camera.max_depth_m, camera.normalize_depth)
        return {"rgb": rgb[None], "depth": depth.reshape(1, camera.height, camera.width, 1)}

    start = obs(START)
    pairs = {name: stack_pair(start, obs(pose), "rgbd") for name, pose in poses.items()}
    renderer.release()
    return pairs
