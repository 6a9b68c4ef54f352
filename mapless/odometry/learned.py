"""The learned odometry: the VO model's estimate of each step (the paper's agent), with the covariance of the VO's
own error model (``mapless.vo.error_model``, stored in its checkpoint) so a fused odometry can weigh it."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from torch import nn

from mapless.actions import STOP
from mapless.config import Config
from mapless.odometry.interface import OdometryEstimate
from mapless.vo.error_model import CONSERVATIVE_ERROR_MODEL, covariance
from mapless.vo.predict import VOPredictor


class LearnedOdometry:
    """A ``VOModel``'s estimate of each step from the RGB-D frames around it (``tta``: the paper's test-time
    ensembling); dy is set to 0 (the agent stays on its floor). The covariance is ``error_model``'s for the action
    (the VO checkpoint's measured error, with or without TTA as it runs). STOP is zero motion."""

    def __init__(self, model: nn.Module, config: Config, *, tta: bool = False,
                 error_model: Mapping[str, Any] | None = None) -> None:
        """``error_model``: default the model's own (``VOModel.error_model``, its checkpoint's); a VO without one
        is weighed with ``CONSERVATIVE_ERROR_MODEL``, with a warning."""
        self.predict = VOPredictor(model, tta=tta)
        self.config = config
        self.tta = tta
        if error_model is None:
            error_model = getattr(model, "error_model", None)
        if error_model is None:
            warnings.warn("LearnedOdometry: the VO has no error model (not loaded from a checkpoint that stores one); "
                          "using the conservative default", stacklevel=2)
            error_model = CONSERVATIVE_ERROR_MODEL
        self.error_model = error_model
        self.covariances = {a: covariance(error_model, a, tta) for a in (1, 2, 3)}

    def reset(self, observations: dict[str, np.ndarray]) -> None:
        """Nothing to record: each estimate needs only the frames of its step."""

    def estimate(self, before: dict[str, np.ndarray], after: dict[str, np.ndarray], action: int) -> OdometryEstimate:
        if action == STOP:
            return OdometryEstimate(np.zeros(4), np.zeros((3, 3)), "prior")
        motion = self.predict(before, after, action)
        motion[1] = 0.0
        return OdometryEstimate(motion, self.covariances[action].copy(), "learned")
