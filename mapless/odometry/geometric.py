"""Geometric odometry: undistorted depth, planar MAP ICP (``mapless.odometry.icp``) and its priors.

``GeometricOdometry`` starts the ICP at the action's mean motion under the actuation noise model and regularises
it by that noise's covariance (``action_prior``). ``FusedOdometry`` starts it at another odometry's estimate
(the learned VO's) and regularises it by that estimate's covariance, so directions the walls leave unconstrained
keep the prior's value. Both fall back to their prior, never NaN, when the ICP cannot be trusted:

- ``few_points``: fewer than ``min_points`` wall points in a frame or matches at the end (facing a wall nearer
  than the minimum depth, an empty view, invalid depth);
- ``diverged``: a non-finite result or a covariance that is not positive definite;
- ``gate``: a result farther from the prior than ``gate_sigmas`` in the prior's Mahalanobis distance, where for
  MOVE_FORWARD the sd along the heading also holds ``collision_sd_m`` (``collision_allowance``: a collision stops
  the step anywhere between 0 and forward_m, which a prior of the commanded step does not expect). The action
  prior carries that allowance itself; for the fused odometry it widens only the gate, not the MAP prior (the
  learned VO's measured covariance already holds its errors on collisions). A gated fused step is retried once with
  the VO's covariance widened by the actuation noise's (``OdometryConfig.gate_retry``; status 'retry:icp' when the
  retry passes its own, as widened, gate).

A collision (no or truncated motion) is then measured like any other motion where the walls constrain it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from mapless.config import ActuationNoiseConfig, Config, MotionConfig
from mapless.odometry.calibration import DepthCalibration
from mapless.odometry.cloud import PlanarCloud, frame_cloud
from mapless.odometry.icp import PRIOR_VARIANCE_FLOOR, planar_icp
from mapless.odometry.interface import Odometry, OdometryEstimate
from mapless.actions import MOVE_FORWARD, STOP
from mapless.devices import PYROBOT_NOISE_MODELS, TRUNCATION_SD, noiseless_egomotion

PLANAR = [0, 2, 3]
"""Indices of (dx, dz, dyaw) in a (4,) egomotion."""


def truncated_variance_factor(bound_sd: float = TRUNCATION_SD) -> float:
    """Variance of a standard normal truncated to +-``bound_sd``: 1 - 2 b phi(b) / (2 Phi(b) - 1)."""
    phi = math.exp(-0.5 * bound_sd**2) / math.sqrt(2.0 * math.pi)
    return 1.0 - 2.0 * bound_sd * phi / math.erf(bound_sd / math.sqrt(2.0))


def action_prior(action: int, motion: MotionConfig, actuation: ActuationNoiseConfig,
                 collision_sd_m: float = 0.0) -> OdometryEstimate:
    """The mean egomotion of an env action under the actuation noise model and its (3, 3) covariance over
    (dx, dz, dyaw) (``mapless.sim.actuation_noise``: t = m (t0, t1), dx = t1, dz = -(amount + t0), yaw
    +-(turn + m r), each truncated at 3 sd), plus ``collision_allowance``. STOP: zero motion, zero covariance."""
    mean = noiseless_egomotion(action, motion)
    if action == STOP:
        return OdometryEstimate(mean, np.zeros((3, 3)))
    m = actuation.multiplier
    controller = PYROBOT_NOISE_MODELS[actuation.robot][actuation.controller]
    model = controller.linear_motion if action == MOVE_FORWARD else controller.rotational_motion
    yaw_sign = 1.0 if mean[3] >= 0 else -1.0
    mean = mean + m * np.array([model.linear_mean[1], 0.0, -model.linear_mean[0], yaw_sign * model.rotation_mean])
    var = m**2 * truncated_variance_factor() * np.array(
        [model.linear_var[1], model.linear_var[0], model.rotation_var])
    return OdometryEstimate(mean, np.diag(var) + collision_allowance(action, collision_sd_m))


def collision_allowance(action: int, collision_sd_m: float) -> np.ndarray:
    """(3, 3) covariance over (dx, dz, dyaw) a collision adds to a prior of the commanded step: ``collision_sd_m``^2
    along the heading for MOVE_FORWARD (the step stops anywhere between 0 and forward_m), zeros otherwise."""
    allowance = np.zeros((3, 3))
    if action == MOVE_FORWARD:
        allowance[1, 1] = collision_sd_m**2
    return allowance


class IcpRefiner:
    """The shared ICP machinery: clouds of the last two frames (cached by value) and the refinement with its
    fallbacks (module docstring)."""

    def __init__(self, config: Config, calibration: DepthCalibration | None = None) -> None:
        self.config = config
        self.calibration = calibration if calibration is not None else DepthCalibration.from_spec(
            config.odometry.calibration, config.sensor_noise, config.odometry.calibration_layout)
        self._cache: list[tuple[np.ndarray, PlanarCloud, cKDTree]] = []

    def cloud(self, observations: dict[str, np.ndarray]) -> tuple[PlanarCloud, cKDTree]:
        """The frame's wall points and their k-d tree (recomputed unless the depth equals a cached frame's)."""
        depth = observations["depth"]
        for cached, cloud, tree in self._cache:
            if cached.shape == depth.shape and np.array_equal(cached, depth):
                return cloud, tree
        c = self.config
        cloud = frame_cloud(depth, c.camera, c.sensor_noise, self.calibration, c.odometry)
        tree = cKDTree(cloud.points)
        self._cache = [*self._cache[-1:], (np.array(depth, copy=True), cloud, tree)]
        return cloud, tree

    def refine(self, before: dict[str, np.ndarray], after: dict[str, np.ndarray], prior: OdometryEstimate,
               gate_covariance: np.ndarray) -> OdometryEstimate:
        """The MAP ICP estimate started at and regularised by ``prior`` (whose covariance must be set), or
        ``prior`` with status 'prior:<reason>'; the gate measures the distance from the prior with
        ``gate_covariance`` (3, 3)."""
        oc = self.config.odometry
        target, tree = self.cloud(before)
        source, _ = self.cloud(after)
        if min(len(target), len(source)) < oc.min_points:
            return OdometryEstimate(prior.motion, prior.covariance, "prior:few_points")
        mean = prior.motion[PLANAR]
        result = planar_icp(target, tree, source, mean, prior.covariance, oc)
        if result.matches < oc.min_points:
            return OdometryEstimate(prior.motion, prior.covariance, "prior:few_points")
        if not (np.all(np.isfinite(result.motion)) and np.all(np.isfinite(result.covariance))
                and np.all(np.linalg.eigvalsh(result.covariance) > 0)):
            return OdometryEstimate(prior.motion, prior.covariance, "prior:diverged")
        delta = result.motion - mean
        gate = gate_covariance + PRIOR_VARIANCE_FLOOR * np.eye(3)
        if delta @ np.linalg.solve(gate, delta) > oc.gate_sigmas**2:
            return OdometryEstimate(prior.motion, prior.covariance, "prior:gate")
        motion = np.array([result.motion[0], 0.0, result.motion[1], result.motion[2]])
        return OdometryEstimate(motion, result.covariance, "icp")


class GeometricOdometry:
    """Depth ICP whose prior is the action's mean motion with the actuation noise's covariance (``action_prior``).

    ``calibration`` defaults to ``config.odometry.calibration``; STOP returns zero motion without ICP.
    """

    def __init__(self, config: Config, calibration: DepthCalibration | None = None) -> None:
        self.config = config
        self.icp = IcpRefiner(config, calibration)

    def reset(self, observations: dict[str, np.ndarray]) -> None:
        """Compute the first frame's cloud (the next ``estimate`` reuses it)."""
        self.icp.cloud(observations)

    def estimate(self, before: dict[str, np.ndarray], after: dict[str, np.ndarray], action: int) -> OdometryEstimate:
        """The ICP estimate of the step (or the action prior, with its fallback reason)."""
        c = self.config
        prior = action_prior(action, c.motion, c.actuation, c.odometry.collision_sd_m)
        if action == STOP:
            return prior
        return self.icp.refine(before, after, prior, prior.covariance)


class FusedOdometry:
    """Depth ICP started at ``prior``'s estimate (e.g. the learned VO's) and regularised by its covariance; a
    prior estimate without a covariance is given the actuation noise's (``action_prior``), dy is set to 0."""

    def __init__(self, prior: Odometry, config: Config, calibration: DepthCalibration | None = None) -> None:
        self.prior = prior
        self.config = config
        self.icp = IcpRefiner(config, calibration)

    def reset(self, observations: dict[str, np.ndarray]) -> None:
        """Reset the prior odometry and compute the first frame's cloud."""
        self.prior.reset(observations)
        self.icp.cloud(observations)

    def estimate(self, before: dict[str, np.ndarray], after: dict[str, np.ndarray], action: int) -> OdometryEstimate:
        """The fused estimate of the step, or the prior's own (with the fallback reason); a prior estimate that is
        not finite is replaced by the action prior (status 'action:<ICP status>')."""
        first = self.prior.estimate(before, after, action)
        if action == STOP:
            return first
        c = self.config
        motion = np.array(first.motion, dtype=np.float64)
        motion[1] = 0.0
        covariance = first.covariance
        fallback = action_prior(action, c.motion, c.actuation, c.odometry.collision_sd_m)
        if covariance is None:
            covariance = fallback.covariance
        if not (np.all(np.isfinite(motion)) and np.all(np.isfinite(covariance))):
            est = self.icp.refine(before, after, fallback, fallback.covariance)
            return OdometryEstimate(est.motion, est.covariance, "action:" + est.status)
        allowance = collision_allowance(action, c.odometry.collision_sd_m)
        est = self.icp.refine(before, after, OdometryEstimate(motion, covariance, first.status), covariance + allowance)
        if est.status != "prior:gate" or not c.odometry.gate_retry:
            return est
        # The walls pulled the estimate farther from the VO's than its covariance allows: the VO may be the one
        # that is wrong (a heading off by many of its sds happens). Retry from the VO's estimate with its
        # covariance widened by the actuation noise's (what the step can physically be), so the walls can correct
        # what they constrain (mostly the heading) and the VO keeps what they do not.
        wide = covariance + fallback.covariance
        retry = self.icp.refine(before, after, OdometryEstimate(motion, wide, first.status), wide + allowance)
        if retry.status == "icp":
            return OdometryEstimate(retry.motion, retry.covariance, "retry:icp")
        return est
