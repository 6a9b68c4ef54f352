"""The navigating agent: a trained policy that keeps the goal in its own frame, moved by each step's egomotion.

``PolicyAgent`` has the shape of ``habitat.Agent`` (``reset()``, ``act(observations) -> action``). At the first
step of an episode it reads the goal once from the ``pointgoal`` observation (rho, phi relative to the start);
after every step it moves that goal by the inverse of the step's egomotion, as given by its ``egomotion`` source:

* ``GroundTruthEgomotion(env)``: the true motion of the last step (the paper's GT-localization policy);
* a visual-odometry source (``mapless.vo``), estimating it from the last two RGB-D frames.

The policy sees only this tracked goal, never the pose. ``estimated_trajectory_xz`` accumulates the agent's own
estimate of its path in its start frame (x right, z back), for the top-down maps.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

from mapless.config import Config
from mapless.geometry import cartesian_to_polar, compose, move_goal, polar_to_cartesian, relative
from mapless.policy.model import PolicyNet, preprocess
from mapless.task.env import PointNavEnv


class EgomotionSource(Protocol):
    """Estimates the egomotion (dx, dy, dz, dyaw) of the step that led from ``before`` to ``after``; ``start`` is
    called with the first observation of each episode."""

    def start(self, observations: dict[str, np.ndarray]) -> None: ...

    def estimate(self, before: dict[str, np.ndarray], after: dict[str, np.ndarray], action: int) -> np.ndarray: ...


class GroundTruthEgomotion:
    """The true egomotion of each step, read from the environment's pose (ground-truth localization)."""

    def __init__(self, env: PointNavEnv) -> None:
        self.env = env
        self._pose: np.ndarray | None = None

    def start(self, observations: dict[str, np.ndarray]) -> None:
        self._pose = self.env.pose.copy()

    def estimate(self, before: dict[str, np.ndarray], after: dict[str, np.ndarray], action: int) -> np.ndarray:
        if self._pose is None:
            raise RuntimeError("GroundTruthEgomotion.estimate called before start")
        pose_before, self._pose = self._pose, self.env.pose.copy()
        return relative(pose_before, self._pose)


class VOEgomotion:
    """Visual odometry: the egomotion of each step estimated by a ``VOModel`` from the two RGB-D frames around it
    (with the paper's test-time ensembling when ``tta``)."""

    def __init__(self, model: torch.nn.Module, tta: bool = False) -> None:
        from mapless.vo.drift import model_predictor

        self.tta = tta
        self._predict = model_predictor(model.eval(), tta=tta)

    def start(self, observations: dict[str, np.ndarray]) -> None:
        """Nothing to record: the estimate needs only the frames of each step."""

    def estimate(self, before: dict[str, np.ndarray], after: dict[str, np.ndarray], action: int) -> np.ndarray:
        return self._predict(before, after, action, None)


class PolicyAgent:
    """Policy + goal tracking; ``deterministic`` picks the argmax action, else samples with ``seed``."""

    def __init__(self, model: PolicyNet, config: Config, egomotion: EgomotionSource, *,
                 deterministic: bool = True, seed: int = 0) -> None:
        self.model = model.eval()
        self.config = config
        self.egomotion = egomotion
        self.deterministic = deterministic
        self.generator = torch.Generator().manual_seed(seed)
        self.reset()

    def reset(self) -> None:
        self.state = self.model.initial_state(1)
        self.prev_action = -1
        self.goal_xz: np.ndarray | None = None
        self._prev_obs: dict[str, np.ndarray] | None = None
        self._pose_estimate = np.zeros(4)
        self.estimated_trajectory_xz: list[np.ndarray] = [np.zeros(2)]

    def _check(self, observations: dict[str, np.ndarray]) -> None:
        cam = self.config.camera
        for key, shape, dtype in (("depth", (cam.height, cam.width, 1), np.float32),
                                  ("rgb", (cam.height, cam.width, 3), np.uint8), ("pointgoal", (2,), np.float32)):
            value = observations.get(key)
            if value is None:
                raise ValueError(f"observations lack {key!r}")
            if value.shape != shape or value.dtype != dtype:
                raise ValueError(f"observation {key!r} is {value.dtype}{tuple(value.shape)}, expected "
                                 f"{np.dtype(dtype)}{shape} (preset {self.config.name})")

    def act(self, observations: dict[str, np.ndarray]) -> int:
        """The next action (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT) for this step's observations."""
        self._check(observations)
        first = self.goal_xz is None
        if first:
            self.goal_xz = polar_to_cartesian(observations["pointgoal"])
            self.egomotion.start(observations)
        else:
            motion = self.egomotion.estimate(self._prev_obs, observations, self.prev_action)
            self.goal_xz = move_goal(self.goal_xz, motion)
            self._pose_estimate = compose(self._pose_estimate, motion)
            self.estimated_trajectory_xz.append(self._pose_estimate[[0, 2]].copy())
        cfg = self.config.policy
        rgb = torch.from_numpy(observations["rgb"])[None] if cfg.modalities == "rgbd" else None
        visual = preprocess(torch.from_numpy(observations["depth"])[None], cfg, rgb)
        goal = torch.tensor(cartesian_to_polar(self.goal_xz), dtype=torch.float32)[None]
        action, _, _, _, self.state = self.model.act(
            visual, goal, torch.tensor([self.prev_action]), torch.tensor([0.0 if first else 1.0]), self.state,
            deterministic=self.deterministic, generator=self.generator)
        self.prev_action = int(action[0])
        self._prev_obs = observations
        return self.prev_action
