"""The odometry seam: what the agent, ``vo eval`` and drift evaluation call to localize (DESIGN.md "Odometry").

An odometry sees the observation before a step, the one after it and the action, and returns the step's planar
egomotion with, where it knows it, a covariance. Implementations: ``TrueOdometry``
(``mapless.odometry.ground_truth``: the env's true egomotion, for the ground-truth-localization agent),
``LearnedOdometry`` (``mapless.odometry.learned``: the VO model, with its checkpoint's error model),
``GeometricOdometry`` (``mapless.odometry.geometric``: depth ICP with the action's mean motion as prior) and
``FusedOdometry`` (the same module: ICP started from and regularised by another odometry's estimate).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True, eq=False)
class OdometryEstimate:
    """One step's egomotion estimate.

    ``motion``: (4,) float64 (dx, dy=0, dz, dyaw), metres and radians, the pose after the step in the agent frame
    before it (``mapless.geometry``); ``covariance``: (3, 3) float64 over (dx, dz, dyaw), or None where unknown;
    ``status``: how it was made: 'true' (the env's egomotion), 'learned' (the VO's estimate), 'icp', 'retry:icp'
    (a fused odometry's ICP run again from the VO's estimate after its gate rejected the first, and accepted),
    'prior' (the prior itself: an estimator that has no measurement) or 'prior:<reason>' when the ICP fell back to
    its prior ('few_points', 'diverged', 'gate'), prefixed by 'action:' where a fused odometry's prior was unusable
    (not finite) and the action prior stood in.
    """

    motion: np.ndarray
    covariance: np.ndarray | None
    status: str = "prior"


class Odometry(Protocol):
    """An egomotion estimator; observations are env observation dicts (``rgb`` (H, W, 3) uint8, ``depth``
    (H, W, 1) float32 as observed); actions are env ids (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT)."""

    def reset(self, observations: dict[str, np.ndarray]) -> None:
        """Start an episode at ``observations``, its first observation."""

    def estimate(self, before: dict[str, np.ndarray], after: dict[str, np.ndarray], action: int) -> OdometryEstimate:
        """The egomotion of the step ``action`` that led from ``before`` to ``after``."""
