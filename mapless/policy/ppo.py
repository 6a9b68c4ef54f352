"""The maths of PPO as habitat-lab's DD-PPO uses it: GAE returns, the clipped PPO loss and explained variance.

Pure tensor functions, no env and no model: the trainer gathers a rollout, calls ``compute_gae`` once, then
``ppo_loss`` on each minibatch of each PPO epoch.

Habitat's conventions (habitat-lab: ``habitat_baselines/common/rollout_storage.py`` ``compute_returns``,
``habitat_baselines/rl/ppo/ppo.py`` ``PPO.update``), kept here:

* Rollout layout is time-major, ``(T, N)``: step ``t`` of env ``i``. ``values[t]`` is V(o_t), the value of the
  observation the action of step ``t`` was chosen from; ``last_values`` is V(o_T), the observation after the last
  step, used to bootstrap an unfinished episode.
* ``dones[t, i]`` is True when env ``i``'s episode ended at step ``t``. Habitat stores ``masks = 1 - done`` and
  multiplies both the bootstrap value and the carried advantage by it. Termination and truncation (the step limit)
  are both terminal: DD-PPO does not bootstrap across a timeout, and neither do we.
* GAE(gamma, lambda) with Habitat's names ``gamma`` and ``tau`` (here ``lam``); DD-PPO's PointNav defaults are
  gamma 0.99, tau 0.95. Returns are ``advantages + values`` (the lambda-return), the value target.
* Loss: clipped surrogate, clipped value loss (``use_clipped_value_loss``) with the *same* ``clip`` as the ratio,
  ``0.5 *`` the squared error, ``total = value_coef * value + policy - entropy_coef * entropy``; defaults clip 0.2,
  value_loss_coef 0.5, entropy_coef 0.01.
* Advantage normalisation (``use_normalized_advantage``, off in DD-PPO's PointNav config) is
  ``(A - mean) / (std + 1e-5)`` with the unbiased std. Habitat applies it once over the whole rollout; here
  ``normalize_advantage=True`` applies it over the batch passed to ``ppo_loss`` (a caller wanting Habitat's exact
  behaviour normalises the rollout's advantages itself and leaves the flag off).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

ADVANTAGE_EPS = 1e-5
"""Added to the advantage std before dividing (Habitat's ``EPS_PPO``)."""


def _check_shape(name: str, tensor: Tensor, shape: tuple[int, ...], ref: str) -> None:
    if tuple(tensor.shape) != shape:
        raise ValueError(f"{name} has shape {tuple(tensor.shape)}, expected {shape} (as {ref})")


@torch.no_grad()
def compute_gae(
    rewards: Tensor,
    values: Tensor,
    dones: Tensor,
    last_values: Tensor,
    gamma: float,
    lam: float,
) -> tuple[Tensor, Tensor]:
    """Generalised advantage estimates and lambda-returns of a rollout, computed backwards in time.

    ``delta_t = r_t + gamma * V_{t+1} * (1 - done_t) - V_t`` and
    ``A_t = delta_t + gamma * lam * (1 - done_t) * A_{t+1}``, with ``V_T = last_values`` and ``A_T = 0``.
    Vectorised over envs, a loop over time; computed without autograd (the results are targets).

    Args:
        rewards: (T, N) float32, reward received at step t.
        values: (T, N) float32, V(o_t) from the rollout.
        dones: (T, N) bool, True where the episode ended (terminated or truncated) at step t.
        last_values: (N,) float32, V(o_T) of the observation after the last step.
        gamma: discount in [0, 1].
        lam: GAE lambda (Habitat's ``tau``) in [0, 1].

    Returns:
        (advantages, returns), both (T, N) with the dtype of ``rewards``; ``returns = advantages + values``.
    """
    if rewards.ndim != 2:
        raise ValueError(f"rewards must be (T, N), got shape {tuple(rewards.shape)}")
    shape = tuple(rewards.shape)
    _check_shape("values", values, shape, "rewards")
    _check_shape("dones", dones, shape, "rewards")
    _check_shape("last_values", last_values, shape[1:], "rewards' env axis")
    if dones.dtype != torch.bool:
        raise ValueError(f"dones must be a bool tensor, got {dones.dtype}")
    if not (0.0 <= gamma <= 1.0 and 0.0 <= lam <= 1.0):
        raise ValueError(f"gamma and lam must lie in [0, 1], got gamma={gamma}, lam={lam}")

    not_done = (~dones).to(rewards.dtype)
    values = values.to(rewards.dtype)
    advantages = torch.empty_like(rewards)
    next_value = last_values.to(rewards.dtype)
    next_advantage = torch.zeros_like(next_value)
    for t in range(shape[0] - 1, -1, -1):
        delta = rewards[t] + gamma * next_value * not_done[t] - values[t]
        next_advantage = delta + gamma * lam * not_done[t] * next_advantage
        advantages[t] = next_advantage
        next_value = values[t]
    return advantages, advantages + values


def ppo_loss(
    new_log_probs: Tensor,
    old_log_probs: Tensor,
    advantages: Tensor,
    new_values: Tensor,
    old_values: Tensor,
    returns: Tensor,
    entropy: Tensor,
    *,
    clip: float = 0.2,
    value_coef: float = 0.5,
    entropy_coef: float = 0.01,
    clipped_value_loss: bool = True,
    normalize_advantage: bool = False,
) -> dict[str, Tensor]:
    """Habitat's PPO loss on one minibatch of B samples.

    ``ratio = exp(new_log_probs - old_log_probs)``; policy loss ``-mean(min(ratio * A, clamp(ratio, 1 - clip,
    1 + clip) * A))``; value loss ``0.5 * mean(max((V - R)^2, (V_clip - R)^2))`` with
    ``V_clip = V_old + clamp(V - V_old, -clip, clip)`` (or ``0.5 * mean((V - R)^2)`` unclipped);
    ``total = value_coef * value + policy - entropy_coef * entropy``.

    Args:
        new_log_probs: (B,) float32, log pi(a|o) under the current policy (carries the gradient).
        old_log_probs: (B,) float32, log pi(a|o) recorded in the rollout.
        advantages: (B,) float32, GAE advantages.
        new_values: (B,) float32, V(o) under the current network (carries the gradient).
        old_values: (B,) float32, V(o) recorded in the rollout.
        returns: (B,) float32, value targets (``compute_gae``'s returns).
        entropy: (B,) float32, entropy of the current policy's action distribution per sample, nats.
        clip: PPO clip range epsilon, used for the ratio and the value clip.
        value_coef: weight of the value loss in ``total``.
        entropy_coef: weight of the entropy bonus in ``total``.
        clipped_value_loss: Habitat's ``use_clipped_value_loss``.
        normalize_advantage: standardise ``advantages`` over this batch first (needs B >= 2).

    Returns:
        Scalar tensors: ``total``, ``policy``, ``value``, ``entropy`` (mean entropy; these four carry gradients),
        and, detached, ``approx_kl`` (``mean(old - new)`` log-prob) and ``clip_fraction`` (fraction of samples with
        ``|ratio - 1| > clip``).
    """
    if new_log_probs.ndim != 1:
        raise ValueError(f"new_log_probs must be 1-D (B,), got shape {tuple(new_log_probs.shape)}")
    shape = tuple(new_log_probs.shape)
    for name, tensor in (
        ("old_log_probs", old_log_probs),
        ("advantages", advantages),
        ("new_values", new_values),
        ("old_values", old_values),
        ("returns", returns),
        ("entropy", entropy),
    ):
        _check_shape(name, tensor, shape, "new_log_probs")
    if normalize_advantage and shape[0] < 2:
        raise ValueError(f"normalize_advantage needs at least 2 samples, got {shape[0]}")

    if normalize_advantage:
        advantages = (advantages - advantages.mean()) / (advantages.std() + ADVANTAGE_EPS)

    ratio = torch.exp(new_log_probs - old_log_probs)
    surrogate = torch.min(ratio * advantages, torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * advantages)
    policy = -surrogate.mean()

    if clipped_value_loss:
        values_clipped = old_values + torch.clamp(new_values - old_values, -clip, clip)
        value = 0.5 * torch.max((new_values - returns) ** 2, (values_clipped - returns) ** 2).mean()
    else:
        value = 0.5 * ((new_values - returns) ** 2).mean()

    mean_entropy = entropy.mean()
    total = value_coef * value + policy - entropy_coef * mean_entropy
    with torch.no_grad():
        approx_kl = (old_log_probs - new_log_probs).mean()
        clip_fraction = ((ratio - 1.0).abs() > clip).to(ratio.dtype).mean()
    return {
        "total": total,
        "policy": policy,
        "value": value,
        "entropy": mean_entropy,
        "approx_kl": approx_kl,
        "clip_fraction": clip_fraction,
    }


def explained_variance(values: Tensor, returns: Tensor) -> float:
    """``1 - Var[R - V] / Var[R]`` over all elements: 1 for perfect prediction, 0 for predicting the mean.

    Args:
        values: any shape, predicted values.
        returns: same shape as ``values``, targets.

    Returns:
        A Python float (computed in float64); nan when ``Var[R] == 0``.
    """
    _check_shape("values", values, tuple(returns.shape), "returns")
    v = values.detach().reshape(-1).to(torch.float64)
    r = returns.detach().reshape(-1).to(torch.float64)
    var_r = torch.var(r, correction=0).item()
    if var_r == 0.0:
        return math.nan
    return 1.0 - torch.var(r - v, correction=0).item() / var_r
