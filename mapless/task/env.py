"""``PointNavEnv``: the Habitat Challenge 2021 PointNav task (PointNav-v2) as a Gymnasium environment.

An agent in a house must reach a goal given once, at the start, as (distance, angle) from its start pose, with a
noisy RGB-D camera, noisy LoCoBot actuation, collisions without sliding and no GPS+Compass.

**Action space** ``Discrete(4)``: 0 STOP, 1 MOVE_FORWARD (0.25 m), 2 TURN_LEFT (30 deg), 3 TURN_RIGHT (30 deg), with
PyRobot LoCoBot/Proportional noise at multiplier 0.5 (``mapless.sim.actuation_noise``).

**Observation space** ``Dict``:

* ``rgb``: (H, W, 3) uint8, Gaussian noise of sd 0.1 per channel;
* ``depth``: (H, W, 1) float32, Redwood-noised metric depth clipped to [0.1, 10] m and normalized to [0, 1];
* ``pointgoal``: (2,) float32 ``[rho, theta]`` in metres and radians (theta positive to the left) of the goal
  relative to the **start** pose, constant for the episode (the challenge ``pointgoal`` sensor).

Ground truth never appears in observations; ``info`` carries it for training and oracles: ``pose`` (x, y, z, yaw),
``egomotion`` (the true motion of the last step in the agent frame before it, after collision filtering),
``collided``, and the measures ``distance_to_goal``, ``success``, ``spl``, ``soft_spl``, ``path_length``,
``steps``, ``collisions``, plus ``episode_id``, ``scene_id``, ``geodesic_distance`` (d0 at reset).

**Reward** (HL ``NavRLEnv``): ``slack_reward + (d_{t-1} - d_t) + success_reward * [Success or SPL]``.

**Episode end**: STOP ends it (``terminated``); otherwise it is ``truncated`` after ``max_episode_steps`` (500)
steps, STOP included in the count. Stepping after the end raises.

**Episodes**: ``reset(seed=s)`` reseeds the environment's generator and rewinds to the first episode;
``reset()`` moves to the next episode (cycling); ``reset(options={"episode_index": i})`` picks one. Actuation
noise is drawn from ``self.np_random`` and sensor noise from a generator seeded from it at reset, so a seed
replays an episode exactly, and the trajectory of an action sequence does not depend on ``sensors``.

``sensors=False`` skips rendering (observations hold zeros) for agents that use ground truth only (oracles),
which is much faster.

**Deferred observations** (pair collection renders only the frames it keeps): ``reset(..., observe=False)`` and
``step(action, observe=False)`` do everything but render and return ``None`` in place of the observation;
``observation()`` then renders the current state. Each state (after a reset or a step) draws its frame noise seed
when it is entered, rendered or not, so ``observation()`` returns exactly what ``observe=True`` would have, and the
frames of later states do not depend on which states were rendered.

**Saved state**: ``get_state()`` is the env's whole state between steps as plain Python, and ``set_state`` of it on
an env of the same episodes continues bit for bit (training checkpoints resume exactly).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mapless.config import Config
from mapless.geometry import compose, make_pose, polar_goal, relative
from mapless.scenes.catalog import Scene, SceneCache, SceneError, check_scene_files
from mapless.scenes.geodesic import GoalField
from mapless.actions import STOP
from mapless.sim.actuation_noise import sample_egomotion
from mapless.sim.renderer import Renderer
from mapless.task import metrics
from mapless.task.episodes import Episode, EpisodeError, check_episode


class PointNavEnv(gym.Env):
    """PointNav-v2 over a list of episodes; see the module docstring for spaces, reward and episode end."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}
    """``render_fps`` is only the playback rate for recordings (``write_episode_gif``'s default): steps are untimed."""

    def __init__(
        self,
        config: Config,
        episodes: list[Episode],
        *,
        scenes_dir: str | Path | None = None,
        sensors: bool = True,
        render_mode: str | None = None,
        source: str = "episodes",
        scenes: SceneCache | None = None,
        scene_cache: str | Path | bool | None = True,
    ) -> None:
        """``scenes``: a scene cache to share (e.g. with the episode generator that already loaded the house, its
        goals' distance fields included); None makes one of this env's own, keeping the scenes' preparation in
        ``scene_cache`` (a folder, True: the default one, False: none; ``mapless.scenes.scene_cache``)."""
        if not episodes:
            raise EpisodeError(f"{source}: no episodes")
        check_scene_files((e.scene_id for e in episodes), scenes_dir, source)  # before any episode runs
        self.config = config
        self.episodes = list(episodes)
        self.sensors = sensors
        self.render_mode = render_mode
        self.source = source
        cam = config.camera
        h, w = cam.height, cam.width
        self.observation_space = spaces.Dict(
            {
                "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
                "depth": spaces.Box(0.0, 1.0 if cam.normalize_depth else cam.max_depth_m, (h, w, 1), np.float32),
                "pointgoal": spaces.Box(-np.inf, np.inf, (2,), np.float32),
            }
        )
        self.action_space = spaces.Discrete(4)
        self._scenes = scenes if scenes is not None else SceneCache(config, scenes_dir, scene_cache=scene_cache)
        self._renderer: Renderer | None = None
        self._rendered_scene: str | None = None
        self._cursor = -1
        self.scene: Scene | None = None
        self.episode: Episode | None = None
        self.pose = np.zeros(4)
        self._done = True
        self.collided = False
        """Whether the last step collided (ground truth, for oracles)."""
        self._last_rgb = np.zeros((h, w, 3), np.uint8)
        self._frame_seed: int | None = None

    # --------------------------------------------------------------------------------------------- episodes
    def _load_episode(self, index: int) -> None:
        raw = self.episodes[index]
        try:
            scene = self._scenes.get(raw.scene_id, floor_y=raw.start_position[1])
        except SceneError as err:
            raise SceneError(f"{self.source}: episode {raw.episode_id!r}: {err}") from err
        self.episode = check_episode(raw, scene, self.source)
        self.scene = scene
        if self.sensors and self._rendered_scene != scene.scene_id:
            if self._renderer is None:
                self._renderer = Renderer(self.config.camera, self.config.sensor_noise)
            self._renderer.set_scene(scene.mesh)
            self._rendered_scene = scene.scene_id
        self._goal = np.array(self.episode.goal_position)
        self._field = scene.navgrid.distance_field(self._goal)

    @property
    def goal_position(self) -> np.ndarray:
        """World position of the current episode's goal (ground truth, for oracles and evaluation)."""
        return self._goal

    @property
    def distance_field(self) -> GoalField:
        """Geodesic distances to the current goal over ``self.scene.navgrid`` (ground truth)."""
        return self._field

    def distance_to_goal(self, position: np.ndarray | None = None) -> float:
        """Geodesic distance from ``position`` (default: the agent) to the episode goal."""
        p = self.pose[:3] if position is None else position
        return self.scene.navgrid.distance_at(self._field, p)

    # ------------------------------------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None, observe: bool = True):
        """Start an episode (module docstring: which one, seeding); ``(observation, info)``, the observation None
        with ``observe=False`` (render it later with ``observation()``)."""
        super().reset(seed=seed)
        if options and "episode_index" in options:
            index = int(options["episode_index"])
            if not 0 <= index < len(self.episodes):
                raise IndexError(f"episode_index {index} outside [0, {len(self.episodes)})")
            self._cursor = index
        elif seed is not None:
            self._cursor = 0
        else:
            self._cursor = (self._cursor + 1) % len(self.episodes)
        self._load_episode(self._cursor)
        ep = self.episode
        self.pose = make_pose(ep.start_position, ep.start_yaw)
        self._pointgoal = polar_goal(self.pose, self._goal).astype(np.float32)
        # Frame noise seeds come from their own generator, seeded from the episode's stream, so that actuation
        # noise (self.np_random) replays the same trajectory with sensors on or off.
        self._frame_rng = np.random.default_rng(int(self.np_random.integers(0, 2**63)))
        self._frame_seed = int(self._frame_rng.integers(0, 2**32))
        self._d0 = self.distance_to_goal()
        self._prev_distance = self._d0
        self._steps = 0
        self._path_length = 0.0
        self._collisions = 0
        self._stop_called = False
        self._done = False
        self.collided = False
        info = self._info(np.zeros(4), False, self._d0, 0.0, 0.0)
        return (self.observation() if observe else None), info

    def step(self, action, *, observe: bool = True):
        """One action; ``(observation, reward, terminated, truncated, info)``, the observation None with
        ``observe=False`` (physics, noise draws and episode bookkeeping as usual; ``observation()`` renders it)."""
        if self._done:
            raise RuntimeError("step() called after the episode ended; call reset()")
        action = int(action)
        if not 0 <= action < 4:
            raise ValueError(f"action {action} outside Discrete(4)")
        self._steps += 1
        before = self.pose
        collided = False
        if action == STOP:
            self._stop_called = True
            ego = np.zeros(4)
        else:
            target = compose(before, sample_egomotion(action, self.config.motion, self.config.actuation,
                                                      self.np_random))
            filtered = self.scene.navgrid.try_step(before[:3], target[:3])
            moved2 = (filtered[0] - before[0]) ** 2 + (filtered[2] - before[2]) ** 2
            wanted2 = (target[0] - before[0]) ** 2 + (target[2] - before[2]) ** 2
            collided = moved2 + 1e-5 < wanted2
            self.pose = np.array([filtered[0], filtered[1], filtered[2], target[3]])
            self._path_length += math.sqrt(moved2 + (filtered[1] - before[1]) ** 2)
            self._collisions += int(collided)
            ego = relative(before, self.pose)
        d = self.distance_to_goal()
        cfg = self.config.task
        succ = metrics.success(self._stop_called, d, cfg.success_distance_m)
        spl = metrics.spl(succ, self._d0, self._path_length)
        # Progress is measured between positions whose geodesic distance is defined: a step to a point the
        # geometry cannot resolve (inf) earns none and the next resolved step the whole change, never a NaN.
        progress = self._prev_distance - d if math.isfinite(d) and math.isfinite(self._prev_distance) else 0.0
        reward = cfg.slack_reward + progress
        reward += cfg.success_reward * (spl if cfg.terminal_reward_measure == "spl" else succ)
        if math.isfinite(d):
            self._prev_distance = d
        terminated = self._stop_called
        truncated = not terminated and self._steps >= cfg.max_episode_steps
        self._done = terminated or truncated
        self.collided = collided
        info = self._info(ego, collided, d, succ, spl)
        self._frame_seed = int(self._frame_rng.integers(0, 2**32))
        return (self.observation() if observe else None), float(reward), terminated, truncated, info

    # ------------------------------------------------------------------------------------------ checkpoints
    STATE_FORMAT = "mapless.env.state/1"
    """The ``format`` entry of ``get_state``'s dict."""

    def get_state(self) -> dict[str, Any]:
        """Everything the next steps depend on, as plain Python (lists, floats, ints: a weights-only checkpoint
        takes it): the episode cursor, the true pose, both noise generators, the current state's frame seed and the
        episode's measures. ``set_state`` of it on an env of the same episodes continues bit for bit: the same
        actions give the same observations, rewards and infos as this env would."""
        if self._frame_seed is None:
            raise RuntimeError("get_state() called before reset()")
        return {
            "format": self.STATE_FORMAT, "episodes": len(self.episodes), "cursor": int(self._cursor),
            "episode_id": self.episode.episode_id, "pose": [float(v) for v in self.pose],
            "np_random": self.np_random.bit_generator.state, "frame_rng": self._frame_rng.bit_generator.state,
            "frame_seed": self._frame_seed, "pointgoal": [float(v) for v in self._pointgoal],
            "d0": float(self._d0), "prev_distance": float(self._prev_distance), "steps": int(self._steps),
            "path_length": float(self._path_length), "collisions": int(self._collisions),
            "stop_called": bool(self._stop_called), "done": bool(self._done), "collided": bool(self.collided),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue from ``get_state``'s dict (taken on an env of the same episode list): loads the episode's scene,
        then restores the pose, generators and measures. ValueError when the state is of another episode list."""
        if not isinstance(state, dict) or state.get("format") != self.STATE_FORMAT:
            raise ValueError(f"{self.source}: not an environment state (format {state.get('format')!r})"
                             if isinstance(state, dict) else f"{self.source}: not an environment state")
        cursor = int(state["cursor"])
        if state["episodes"] != len(self.episodes) or not 0 <= cursor < len(self.episodes) \
                or self.episodes[cursor].episode_id != state["episode_id"]:
            raise ValueError(f"{self.source}: the saved environment state is of another episode list "
                             f"(episode {state['episode_id']!r} at {cursor} of {state['episodes']})")
        self._cursor = cursor
        self._load_episode(cursor)
        self.pose = np.array(state["pose"], dtype=np.float64)
        self.np_random = np.random.Generator(np.random.PCG64())
        self.np_random.bit_generator.state = state["np_random"]
        self._frame_rng = np.random.Generator(np.random.PCG64())
        self._frame_rng.bit_generator.state = state["frame_rng"]
        self._frame_seed = int(state["frame_seed"])
        self._pointgoal = np.array(state["pointgoal"], dtype=np.float32)
        self._d0, self._prev_distance = float(state["d0"]), float(state["prev_distance"])
        self._steps, self._path_length = int(state["steps"]), float(state["path_length"])
        self._collisions = int(state["collisions"])
        self._stop_called, self._done = bool(state["stop_called"]), bool(state["done"])
        self.collided = bool(state["collided"])

    def observation(self) -> dict[str, np.ndarray]:
        """The observation of the current state (after the last reset or step), rendered now with that state's
        frame noise seed: the one ``observe=True`` returns. Rendering it again gives the same arrays."""
        if self._frame_seed is None:
            raise RuntimeError("observation() called before reset()")
        cam = self.config.camera
        if self.sensors:
            rgb, depth = self._renderer.render(self.pose, self._frame_seed)
            depth = depth[:, :, None]
        else:
            rgb = np.zeros((cam.height, cam.width, 3), np.uint8)
            depth = np.zeros((cam.height, cam.width, 1), np.float32)
        self._last_rgb = rgb
        return {"rgb": rgb, "depth": depth, "pointgoal": self._pointgoal.copy()}

    def _info(self, ego: np.ndarray, collided: bool, d: float, succ: float, spl: float) -> dict[str, Any]:
        return {
            "pose": self.pose.copy(),
            "egomotion": ego,
            "collided": collided,
            "distance_to_goal": d,
            "success": succ,
            "spl": spl,
            "soft_spl": metrics.soft_spl(d, self._d0, self._path_length),
            "path_length": self._path_length,
            "steps": self._steps,
            "collisions": self._collisions,
            "episode_id": self.episode.episode_id,
            "scene_id": self.episode.scene_id,
            "geodesic_distance": self._d0,
        }

    def render(self) -> np.ndarray | None:
        """The last RGB observation (``render_mode='rgb_array'``)."""
        return self._last_rgb.copy() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.release()
            self._renderer = None
            self._rendered_scene = None
        super().close()
