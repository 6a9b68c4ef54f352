"""The navigating agent: a trained policy that keeps the goal in its own frame, moved by each step's egomotion.

``PolicyAgent`` has the shape of ``habitat.Agent`` (``reset()``, ``act(observations) -> action``). At the first
step of an episode it reads the goal once from the ``pointgoal`` observation (rho, phi relative to the start);
after every step it moves that goal (``mapless.policy.goal.GoalTracker``, the tracker training uses) by the
egomotion its odometry (``mapless.odometry``) estimates from the observations before and after the step:

* ``true``: the simulator's pose (the paper's GT-localization policy);
* ``learned``: the VO model (the paper's agent; with ``tta`` its test-time ensembling);
* ``geometric``: calibrated depth ICP started from the action's mean motion (no training);
* ``fused``: depth ICP started from and regularised by the learned VO (beyond the paper: a calibrated camera).

The policy sees only this tracked goal, never the pose. Its action is the argmax (or a sample); with
``decode.unstick_after`` K > 0 (``mapless eval --unstick-after K``), K forwards in a row that the odometry says were
blocked start a recovery: one way round (the policy's likelier turn then), a turn after every blocked forward and a
forward after every turn, whatever the policy asks except STOP, until a forward moves (``unstuck_steps`` counts
the steps it changed). ``estimated_trajectory_xz`` accumulates the agent's own
estimate of its path in its start frame (x right, z back), for the top-down maps; ``odometry_status`` counts how
each step's estimate was made (e.g. 'icp', 'prior:gate').

``AgentSpec`` names an agent (kind, checkpoints, odometry, calibration) and checks it before any episode runs;
``build_agent(spec, env)`` makes one for an env.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.config import Config
from mapless.errors import MaplessError
from mapless.names import AGENT_KINDS
from mapless.names import ODOMETRIES as ODOMETRY_KINDS
from mapless.geometry import compose
from mapless.odometry.calibration import DepthCalibration
from mapless.odometry.geometric import FusedOdometry, GeometricOdometry
from mapless.odometry.ground_truth import TrueOdometry
from mapless.odometry.interface import Odometry
from mapless.odometry.learned import LearnedOdometry
from mapless.policy.goal import GoalTracker
from mapless.policy.model import PolicyNet, policy_from_state, preprocess, read_policy_checkpoint
from mapless.task.env import PointNavEnv
from mapless.task.oracles import HeuristicPlanner, ShortestPathFollower
from mapless.vo.model import read_vo_checkpoint, vo_from_state


class PolicyAgent:
    """Policy + goal tracking; ``deterministic`` picks the argmax action, else samples with ``seed``; the way out
    of a dead end is ``config.decode``'s (module docstring)."""

    def __init__(self, model: PolicyNet, config: Config, odometry: Odometry, *,
                 deterministic: bool = True, seed: int = 0) -> None:
        self.model = model.eval()
        self.config = config
        self.odometry = odometry
        self.deterministic = deterministic
        self.generator = torch.Generator().manual_seed(seed)
        self.reset()

    @property
    def goal_xz(self) -> np.ndarray:
        """The tracked goal, agent-frame (x right, z backward) metres."""
        return self.goals.goal_xz[0]

    def reseed(self, seed: int) -> None:
        """Restart the sampling stream at ``seed`` (the evaluation calls it with its seed + the episode's index at
        each reset, so a sampled episode does not depend on the episodes run before it)."""
        self.generator.manual_seed(seed)

    def reset(self) -> None:
        self.odometry_status: Counter[str] = Counter()
        self.blocked_forwards = 0  # blocked MOVE_FORWARDs since the last one that moved (decode.unstick_after)
        self._unstick_turn: int | None = None
        self._just_blocked = False  # the step that led to these observations was a blocked MOVE_FORWARD
        self.unstuck_steps = 0  # steps this episode whose action the recovery changed
        self.state = self.model.initial_state(1)
        self.prev_action = -1
        self.goals = GoalTracker(1)
        self._started = False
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
        first = not self._started
        if first:
            self._started = True
            self.goals.start(0, observations["pointgoal"])
            self.odometry.reset(observations)
        else:
            estimate = self.odometry.estimate(self._prev_obs, observations, self.prev_action)
            self.odometry_status[estimate.status] += 1
            motion = estimate.motion
            self._just_blocked = False
            if self.prev_action == MOVE_FORWARD:
                moved = math.hypot(motion[0], motion[2])
                if moved < self.config.decode.blocked_fraction * self.config.motion.forward_m:
                    self.blocked_forwards += 1
                    self._just_blocked = True
                else:
                    self.blocked_forwards, self._unstick_turn = 0, None
            self.goals.move(0, motion)
            self._pose_estimate = compose(self._pose_estimate, motion)
            self.estimated_trajectory_xz.append(self._pose_estimate[[0, 2]].copy())
        cfg = self.model.config  # the checkpoint's own input size and modalities, whatever the preset's
        rgb = torch.from_numpy(observations["rgb"])[None] if cfg.modalities == "rgbd" else None
        visual = preprocess(torch.from_numpy(observations["depth"])[None], cfg, rgb)
        goal = torch.from_numpy(self.goals.polar())
        action, _, _, logits, self.state = self.model.act(
            visual, goal, torch.tensor([self.prev_action]), torch.tensor([0.0 if first else 1.0]), self.state,
            deterministic=self.deterministic, generator=self.generator)
        self.prev_action = int(action[0])
        after = self.config.decode.unstick_after
        if after and self.prev_action != STOP and self.blocked_forwards >= after:
            # stuck: turn one way and try a forward, alternately, whatever the policy turns, until a forward moves
            if self._unstick_turn is None:  # the policy's likelier turn at the start of the recovery
                self._unstick_turn = TURN_LEFT if logits[0, TURN_LEFT] >= logits[0, TURN_RIGHT] else TURN_RIGHT
            chosen = self._unstick_turn if self._just_blocked else MOVE_FORWARD
            self.unstuck_steps += chosen != self.prev_action
            self.prev_action = chosen
        self._prev_obs = observations
        return self.prev_action


AGENTS = AGENT_KINDS
"""What ``build_agent`` builds: the shortest-path follower and the paper's heuristic planner (both on the true
state), the trained policy with ground-truth egomotion, and the policy localized by an odometry (no GPS+Compass)."""

ODOMETRIES = ODOMETRY_KINDS
"""Odometries of the ``vo`` agent: the paper's learned VO, calibrated depth ICP alone, and ICP fused with the VO."""


def same_camera(path: str | Path, trained: Config, config: Config) -> None:
    """A checkpoint must have been trained on the camera it runs with (the same preset resolution)."""
    if trained.camera != config.camera:
        raise MaplessError(f"{path}: trained for preset {trained.name!r} ({trained.camera.width}x"
                           f"{trained.camera.height}), running {config.name!r} ({config.camera.width}x"
                           f"{config.camera.height}); pass --preset {trained.name}")


def describe_policy(path: str | Path, state: dict[str, Any] | None = None) -> dict[str, Any]:
    """What a result records of a policy checkpoint (for reports); ``state``: the checkpoint already read."""
    state = read_policy_checkpoint(path) if state is None else state
    return {"checkpoint": str(path), "stage": state["stage"], "env_steps": state["env_steps"],
            "encoder": state["config"]["policy"]["encoder"], "seed": state["config"]["policy_train"]["seed"]}


def describe_vo(path: str | Path, tta: bool, state: dict[str, Any] | None = None) -> dict[str, Any]:
    """What a result records of a VO checkpoint: the Table 1 / Table 2 row attributes and what its error model was
    measured on; ``state``: the checkpoint already read."""
    state = read_vo_checkpoint(path) if state is None else state
    vo, vo_train, vo_data = (state["config"].get(k, {}) for k in ("vo", "vo_train", "vo_data"))
    return {"checkpoint": str(path), "encoder": vo.get("encoder"), "modalities": vo.get("modalities"),
            "embedding": vo.get("embedding"), "fc_layers": vo.get("fc_layers"), "flip_p": vo_train.get("flip_p"),
            "swap_p": vo_train.get("swap_p"), "tta": tta, "train_pairs": state.get("train_pairs"),
            "families": list(vo_data.get("families", [])), "init": state.get("init"),
            "init_families": state.get("init_families"), "seed": vo_train.get("seed"), "step": state.get("step"),
            "error_model": (state.get("error_model") or {}).get("measured_on")}


class AgentSpec:
    """What ``build_agent`` builds: its kind (``AGENTS``); for the ``vo`` agent its odometry (``ODOMETRIES``;
    default ``fused`` with a VO checkpoint, ``geometric`` without) and the depth calibration the ICP undoes
    (``depth_calibration``: 'sensor' = the table the camera renders with, 'fit', 'none' or an .npy path; default
    the config's); checkpoints, TTA and action choice (``deterministic`` argmax, else sampled with ``seed``).
    Checked when made (checkpoints loaded, cameras compared, calibration read), so bad input fails before any env
    or episode exists."""

    def __init__(self, kind: str, config: Config, *, policy_checkpoint: str | Path | None = None,
                 vo_checkpoint: str | Path | None = None, tta: bool = False, odometry: str | None = None,
                 depth_calibration: str | None = None, deterministic: bool = True, seed: int = 0) -> None:
        if kind not in AGENTS:
            raise MaplessError(f"unknown agent {kind!r}; expected one of {', '.join(AGENTS)}")
        if depth_calibration is not None:
            config = replace(config, odometry=replace(config.odometry, calibration=depth_calibration))
        self.kind, self.config, self.tta, self.deterministic, self.seed = kind, config, tta, deterministic, seed
        self.policy_checkpoint, self.vo_checkpoint = policy_checkpoint, vo_checkpoint
        self.policy = self.vo = self.calibration = None
        self.policy_info: dict[str, Any] | None = None
        self.vo_info: dict[str, Any] | None = None
        self.odometry = None if kind != "vo" else odometry or ("fused" if vo_checkpoint else "geometric")
        if self.odometry is not None and self.odometry not in ODOMETRIES:
            raise MaplessError(f"unknown odometry {self.odometry!r}; expected one of {', '.join(ODOMETRIES)}")
        if kind in ("gt-policy", "vo"):
            if not policy_checkpoint:
                raise MaplessError(f"agent {kind} needs a policy checkpoint (--policy-checkpoint)")
            state = read_policy_checkpoint(policy_checkpoint)
            self.policy, trained = policy_from_state(state, policy_checkpoint)
            self.policy_info = describe_policy(policy_checkpoint, state)
            same_camera(policy_checkpoint, trained, config)
        if self.odometry in ("learned", "fused"):
            if not vo_checkpoint:
                raise MaplessError(f"odometry {self.odometry} needs a VO checkpoint (--vo-checkpoint); "
                                   "--odometry geometric needs none")
            state = read_vo_checkpoint(vo_checkpoint)
            self.vo, trained = vo_from_state(state, vo_checkpoint)
            self.vo_info = describe_vo(vo_checkpoint, tta, state)
            same_camera(vo_checkpoint, trained, config)
        if self.odometry in ("geometric", "fused"):
            self.calibration = DepthCalibration.from_spec(config.odometry.calibration, config.sensor_noise,
                                                          config.odometry.calibration_layout)

    @property
    def name(self) -> str:
        """The agent's name in results: the kind; the paper's VO agent is 'vo' ('vo-tta' with test-time
        ensembling), the others 'vo-geometric', 'vo-fused' ('vo-fused-tta' when its VO uses TTA)."""
        if self.kind != "vo":
            return self.kind
        base = "vo" if self.odometry == "learned" else f"vo-{self.odometry}"
        return f"{base}-tta" if self.tta and self.odometry != "geometric" else base

    @property
    def needs_sensors(self) -> bool:
        """Whether the env must render (the oracles read only the true state)."""
        return self.kind not in ("oracle", "planner")

    def make_odometry(self, env: PointNavEnv) -> Odometry:
        """A fresh odometry of this agent for ``env``."""
        if self.kind == "gt-policy":
            return TrueOdometry(env)
        learned = LearnedOdometry(self.vo, self.config, tta=self.tta) if self.vo is not None else None
        if self.odometry == "learned":
            return learned
        if self.odometry == "geometric":
            return GeometricOdometry(self.config, self.calibration)
        return FusedOdometry(learned, self.config, self.calibration)

    def describe(self) -> dict[str, Any]:
        """The result's checkpoint entries: ``checkpoints``, the ``policy`` / ``vo`` blocks and ``odometry`` (None
        where absent)."""
        odometry = None
        if self.odometry is not None:
            odometry = {"kind": self.odometry, "tta": self.tta if self.vo is not None else None,
                        "calibration": self.calibration.source if self.calibration is not None else None,
                        "beyond_paper": self.odometry != "learned"}
        return {"checkpoints": {"policy": None if self.policy_checkpoint is None else str(self.policy_checkpoint),
                                "vo": None if self.vo_checkpoint is None else str(self.vo_checkpoint)},
                "policy": self.policy_info if self.policy is not None else None,
                "vo": self.vo_info if self.vo is not None else None,
                "odometry": odometry}


def build_agent(spec: AgentSpec, env: PointNavEnv) -> Any:
    """A fresh agent of ``spec`` acting in ``env`` (``reset()`` / ``act(observations) -> action``)."""
    if spec.kind == "oracle":
        return ShortestPathFollower(env)
    if spec.kind == "planner":
        return HeuristicPlanner(env)
    return PolicyAgent(spec.policy, spec.config, spec.make_odometry(env), deterministic=spec.deterministic,
                       seed=spec.seed)
