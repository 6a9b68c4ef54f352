"""PyRobot noisy actuation of the LoCoBot, as habitat-sim applies it (HABITAT_FACTS section 2).

Source: HS ``habitat_sim/agent/controls/pyrobot_noisy_controls.py`` (same numbers and logic in the 2020 and 2021
challenge builds), selected by HL's ``pyrobotnoisy`` action space; the challenge uses LoCoBot / Proportional with
noise multiplier 0.5. The numbers (``PYROBOT_NOISE_MODELS``, ``TRUNCATION_SD``, ``MIN_COMMAND_FRACTION``) and the
commanded motion (``noiseless_egomotion``) are in ``mapless.devices``, which the odometry's priors read too.

Model. Every action of a (robot, controller) pair has a noise model for its motion type: ``linear_motion`` for
MOVE_FORWARD, ``rotational_motion`` for the turns. Each holds a 2-D translation Gaussian ``[along the heading,
lateral (right)]`` in metres and a 1-D rotation Gaussian in radians, with diagonal covariances; the table numbers
are the **means and variances** (sd = sqrt(var)). Each dimension is drawn independently from its normal truncated to
mean +- 3 sd, in the order translation dim 0, dim 1, rotation. Forward moves tighten the lower bound of the raw
translation dim 0 to ``-0.95 * |forward_m|`` and turns that of the raw rotation to ``-0.95 * |turn rad|`` (the robot
always moves at least 5 % of the command). The multiplier scales each sample *after* truncation (means by m,
variances by m^2). With ``t = m * (t0, t1)`` and ``r = m * r_raw``:

- MOVE_FORWARD: translate by forward ``(forward_m + t0)`` and right ``t1`` along the pre-step heading, then yaw ``r``.
- TURN_LEFT / TURN_RIGHT: translate forward ``t0`` and right ``t1``, then yaw ``+-turn + sign * r``, where
  ``sign = sign(rotate_amount + 1e-8)``, so a turn overshoots on average in its own direction.

In the egomotion convention of ``mapless/geometry.py`` (x right, z backward, yaw left-positive) a step is
``(dx, dy, dz, dyaw) = (t1, 0, -(amount + t0), yaw)`` with amount = ``forward_m`` for MOVE_FORWARD and 0 for turns.

Randomness comes from the caller's ``np.random.Generator`` (HS uses NumPy's global state through
``scipy.stats.truncnorm``); the truncated normals are drawn exactly, by rejection of standard normal draws. STOP and
multiplier 0 draw nothing, so they leave the generator untouched.
"""

from __future__ import annotations

import math

import numpy as np

from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.config import ActuationNoiseConfig, MotionConfig
from mapless.devices import MIN_COMMAND_FRACTION, PYROBOT_NOISE_MODELS, TRUNCATION_SD, noiseless_egomotion


def sample_truncated_normal(mean: float, var: float, rng: np.random.Generator, lo: float | None = None) -> float:
    """One draw of N(mean, var) truncated to [mean - 3 sd, mean + 3 sd], and to [lo, inf) if ``lo`` is given.

    Exact: standard normal draws are rejected until one falls inside the standardized bounds
    a = max((lo - mean) / sd, -3), b = 3, as HS passes them to ``scipy.stats.truncnorm``. A zero variance returns
    the mean without drawing (scipy's answer for scale 0). Fast while [a, 3] keeps most of the mass, which holds for
    every table entry (all means >= 0 and lo <= 0, so a <= 0 and over 49 % of draws are accepted).
    """
    if var == 0.0:
        return mean
    sd = math.sqrt(var)
    a = -TRUNCATION_SD if lo is None else max((lo - mean) / sd, -TRUNCATION_SD)
    if a >= TRUNCATION_SD:
        raise ValueError(f"truncation bound lo={lo} is above mean + 3 sd = {mean + TRUNCATION_SD * sd}")
    while True:
        z = rng.standard_normal()
        if a <= z <= TRUNCATION_SD:
            return mean + sd * z


def _sign(value: float) -> float:
    """np.sign for a float: -1, 0 or +1."""
    return float((value > 0.0) - (value < 0.0))


def sample_egomotion(
    action: int, motion: MotionConfig, noise: ActuationNoiseConfig, rng: np.random.Generator
) -> np.ndarray:
    """Noisy egomotion (dx, dy, dz, dyaw) float64 of one action, in the agent frame before the step.

    ``action``: 0 STOP (zeros), 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT. Draws three truncated normals from
    ``rng`` (translation dim 0, dim 1, rotation) unless the action is STOP or ``noise.multiplier`` is 0, which
    return the exact noiseless motion. dy is always 0.
    """
    m = noise.multiplier
    if action == STOP or m == 0.0:
        return noiseless_egomotion(action, motion)
    controller = PYROBOT_NOISE_MODELS[noise.robot][noise.controller]
    if action == MOVE_FORWARD:
        translate_amount = motion.forward_m
        rotate_amount_rad = 0.0
        model = controller.linear_motion
        t0_lo = -(1.0 - MIN_COMMAND_FRACTION) * abs(translate_amount)
        r_lo = None
    elif action == TURN_LEFT or action == TURN_RIGHT:
        translate_amount = 0.0
        rotate_amount_rad = math.radians(motion.turn_deg if action == TURN_LEFT else -motion.turn_deg)
        model = controller.rotational_motion
        t0_lo = None
        r_lo = -(1.0 - MIN_COMMAND_FRACTION) * abs(rotate_amount_rad)
    else:
        raise ValueError(f"unknown action {action!r}; expected 0 (STOP) .. 3 (TURN_RIGHT)")
    t0 = m * sample_truncated_normal(model.linear_mean[0], model.linear_var[0], rng, t0_lo)
    t1 = m * sample_truncated_normal(model.linear_mean[1], model.linear_var[1], rng)
    r = m * sample_truncated_normal(model.rotation_mean, model.rotation_var, rng, r_lo)
    t_sign = _sign(translate_amount + 1e-8)
    r_sign = _sign(rotate_amount_rad + 1e-8)
    return np.array(
        [t_sign * t1, 0.0, -(translate_amount + t_sign * t0), rotate_amount_rad + r_sign * r],
        dtype=np.float64,
    )
