"""PPO maths (``mapless.policy.ppo``) against a plain-loop GAE, hand-computed GAE and PPO losses, autograd checks of
where the clip cuts the gradient, and explained variance on cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mapless.policy.ppo import compute_gae, explained_variance, ppo_loss


def _gae_reference(rewards, values, dones, last_values, gamma, lam):
    """GAE by a plain Python double loop over envs and steps, in float64."""
    T, N = rewards.shape
    advantages = np.zeros((T, N))
    for i in range(N):
        next_advantage = 0.0
        for t in reversed(range(T)):
            next_value = last_values[i] if t == T - 1 else values[t + 1, i]
            not_done = 0.0 if dones[t, i] else 1.0
            delta = rewards[t, i] + gamma * next_value * not_done - values[t, i]
            next_advantage = delta + gamma * lam * not_done * next_advantage
            advantages[t, i] = next_advantage
    return advantages, advantages + values


def _random_rollout(seed: int, T: int = 7, N: int = 3):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(T, N)).astype(np.float32)
    values = rng.normal(size=(T, N)).astype(np.float32)
    dones = rng.random((T, N)) < 0.3
    last_values = rng.normal(size=N).astype(np.float32)
    return rewards, values, dones, last_values


def _as_torch(rewards, values, dones, last_values):
    return torch.from_numpy(rewards), torch.from_numpy(values), torch.from_numpy(dones), torch.from_numpy(last_values)


# ----------------------------------------------------------------------------------------------- GAE
@pytest.mark.parametrize("gamma", [0.0, 0.9, 0.99, 1.0])
@pytest.mark.parametrize("lam", [0.0, 0.5, 0.95, 1.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gae_matches_plain_double_loop(gamma, lam, seed):
    rollout = _random_rollout(seed)
    assert rollout[2].any() and not rollout[2].all()  # the rollout mixes done and not-done steps
    advantages, returns = compute_gae(*_as_torch(*rollout), gamma, lam)
    expected_adv, expected_ret = _gae_reference(*rollout, gamma, lam)
    assert advantages.shape == returns.shape == (7, 3)
    assert advantages.dtype == returns.dtype == torch.float32
    np.testing.assert_allclose(advantages.numpy(), expected_adv, rtol=0, atol=1e-6)
    np.testing.assert_allclose(returns.numpy(), expected_ret, rtol=0, atol=1e-6)


def test_gae_hand_computed_single_final_reward():
    # T = 4 steps, reward 1 at the last step only, V = 0.5 everywhere, gamma = 0.9.
    # env 0: the episode ends at the last step (no bootstrap); env 1: it goes on, last_values = 0.5.
    rewards = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    values = torch.full((4, 2), 0.5)
    dones = torch.tensor([[False, False], [False, False], [False, False], [True, False]])
    last_values = torch.tensor([0.5, 0.5])

    # lambda = 1: A_t = (discounted return) - V_t.
    # env 0: G = 0.9^3, 0.9^2, 0.9, 1 = 0.729, 0.81, 0.9, 1.0 -> A = 0.229, 0.31, 0.4, 0.5.
    # env 1: G_3 = 1 + 0.9 * 0.5 = 1.45, G_2 = 0.9 * 1.45 = 1.305, G_1 = 1.1745, G_0 = 1.05705 -> A = G - 0.5.
    advantages, returns = compute_gae(rewards, values, dones, last_values, gamma=0.9, lam=1.0)
    expected_adv = torch.tensor([[0.229, 0.55705], [0.31, 0.6745], [0.4, 0.805], [0.5, 0.95]])
    expected_ret = torch.tensor([[0.729, 1.05705], [0.81, 1.1745], [0.9, 1.305], [1.0, 1.45]])
    assert torch.allclose(advantages, expected_adv, rtol=0, atol=1e-6)
    assert torch.allclose(returns, expected_ret, rtol=0, atol=1e-6)

    # lambda = 0: A_t = delta_t = r_t + 0.9 * V_{t+1} * (1 - done_t) - V_t.
    # t < 3: 0 + 0.45 - 0.5 = -0.05; t = 3: env 0 1 - 0.5 = 0.5, env 1 1 + 0.45 - 0.5 = 0.95.
    advantages, returns = compute_gae(rewards, values, dones, last_values, gamma=0.9, lam=0.0)
    expected_adv = torch.tensor([[-0.05, -0.05], [-0.05, -0.05], [-0.05, -0.05], [0.5, 0.95]])
    expected_ret = torch.tensor([[0.45, 0.45], [0.45, 0.45], [0.45, 0.45], [1.0, 1.45]])
    assert torch.allclose(advantages, expected_adv, rtol=0, atol=1e-6)
    assert torch.allclose(returns, expected_ret, rtol=0, atol=1e-6)


def test_gae_done_mid_rollout_stops_bootstrapping():
    rewards, values, _, last_values = _as_torch(*_random_rollout(3))
    dones = torch.zeros((7, 3), dtype=torch.bool)
    dones[3] = True  # every episode ends at step 3; steps 4..6 belong to the next episodes
    before, _ = compute_gae(rewards, values, dones, last_values, 0.99, 0.95)

    changed_values = values.clone()
    changed_values[4:] += 10.0
    after, _ = compute_gae(rewards, changed_values, dones, last_values + 10.0, 0.99, 0.95)
    assert torch.equal(after[:4], before[:4])  # nothing after the done leaks back
    assert not torch.allclose(after[4:], before[4:])  # the change did reach the later steps

    # Without the done the same change does reach the earlier steps (so the first assertion could fail).
    no_dones = torch.zeros_like(dones)
    before, _ = compute_gae(rewards, values, no_dones, last_values, 0.99, 0.95)
    after, _ = compute_gae(rewards, changed_values, no_dones, last_values + 10.0, 0.99, 0.95)
    assert not torch.allclose(after[:4], before[:4])


def test_gae_returns_carry_no_gradient():
    rewards, values, dones, last_values = _as_torch(*_random_rollout(4))
    values.requires_grad_(True)
    advantages, returns = compute_gae(rewards, values, dones, last_values, 0.99, 0.95)
    assert not advantages.requires_grad and not returns.requires_grad


@pytest.mark.parametrize(
    ("values_shape", "dones_shape", "last_shape", "bad"),
    [((7, 2), (7, 3), (3,), "values"), ((7, 3), (6, 3), (3,), "dones"), ((7, 3), (7, 3), (7, 3), "last_values")],
)
def test_gae_rejects_mismatched_shapes(values_shape, dones_shape, last_shape, bad):
    with pytest.raises(ValueError, match=bad):
        compute_gae(
            torch.zeros(7, 3),
            torch.zeros(values_shape),
            torch.zeros(dones_shape, dtype=torch.bool),
            torch.zeros(last_shape),
            0.99,
            0.95,
        )


def test_gae_rejects_float_dones():
    with pytest.raises(ValueError, match="bool"):
        compute_gae(torch.zeros(7, 3), torch.zeros(7, 3), torch.zeros(7, 3), torch.zeros(3), 0.99, 0.95)


# ----------------------------------------------------------------------------------------------- PPO loss
def _hand_case():
    # ratio = 1.5, 1.0, 0.5 (new = old + log ratio); clip 0.2.
    old_log_probs = torch.tensor([-1.0, -0.5, -2.0])
    new_log_probs = old_log_probs + torch.log(torch.tensor([1.5, 1.0, 0.5]))
    return dict(
        new_log_probs=new_log_probs,
        old_log_probs=old_log_probs,
        advantages=torch.tensor([2.0, -1.0, 1.0]),
        new_values=torch.tensor([1.0, 0.9, 0.3]),
        old_values=torch.tensor([0.5, 1.0, -0.2]),
        returns=torch.tensor([0.6, 1.5, 0.3]),
        entropy=torch.tensor([1.0, 0.8, 1.2]),
    )


def test_ppo_loss_hand_computed():
    out = ppo_loss(**_hand_case())
    # surrogate: s0 min(1.5 * 2, 1.2 * 2) = min(3.0, 2.4) = 2.4 (clipped); s1 min(-1, -1) = -1;
    #            s2 min(0.5 * 1, 0.8 * 1) = 0.5 (unclipped) -> policy = -(2.4 - 1 + 0.5) / 3 = -1.9 / 3.
    assert out["policy"].item() == pytest.approx(-1.9 / 3, abs=1e-6)
    # value: s0 V - V_old = 0.5 -> V_clip = 0.7, max(0.4^2, 0.1^2) = 0.16;
    #        s1 -0.1 (inside) -> V_clip = 0.9, max(0.36, 0.36) = 0.36;
    #        s2 0.5 -> V_clip = 0.0, max(0.0^2, 0.3^2) = 0.09 -> value = 0.5 * 0.61 / 3 = 0.61 / 6.
    assert out["value"].item() == pytest.approx(0.61 / 6, abs=1e-6)
    # entropy = (1.0 + 0.8 + 1.2) / 3 = 1.0
    assert out["entropy"].item() == pytest.approx(1.0, abs=1e-6)
    # total = 0.5 * 0.61 / 6 - 1.9 / 3 - 0.01 * 1.0 = (0.61 - 7.6 - 0.12) / 12 = -7.11 / 12 = -0.5925
    assert out["total"].item() == pytest.approx(-0.5925, abs=1e-6)
    # approx_kl = mean(-log ratio) = -(log 1.5 + 0 + log 0.5) / 3 = -log(0.75) / 3 = 0.0958940...
    assert out["approx_kl"].item() == pytest.approx(-math.log(0.75) / 3, abs=1e-6)
    # |ratio - 1| = 0.5, 0, 0.5 -> 2 of 3 beyond 0.2
    assert out["clip_fraction"].item() == pytest.approx(2 / 3, abs=1e-6)
    assert all(v.ndim == 0 for v in out.values())


def test_ppo_loss_unclipped_value_is_half_mse():
    case = _hand_case()
    out = ppo_loss(**case, clipped_value_loss=False)
    # 0.5 * (0.4^2 + 0.6^2 + 0.0^2) / 3 = 0.5 * 0.52 / 3
    assert out["value"].item() == pytest.approx(0.52 / 6, abs=1e-6)
    half_mse = 0.5 * torch.nn.functional.mse_loss(case["new_values"], case["returns"])
    assert torch.allclose(out["value"], half_mse, rtol=0, atol=1e-7)


def test_ppo_loss_gradient_vanishes_exactly_where_clip_is_active():
    # ratio and advantage per sample, clip 0.2:
    #   s0 r = 1.5, A = +1: min(1.5, 1.2) -> clipped, no gradient
    #   s1 r = 0.5, A = +1: min(0.5, 0.8) -> unclipped, gradient
    #   s2 r = 0.5, A = -1: min(-0.5, -0.8) -> clipped, no gradient
    #   s3 r = 1.5, A = -1: min(-1.5, -1.2) -> unclipped, gradient
    #   s4 r = 1.1, A = +1: inside the range, gradient
    ratio = torch.tensor([1.5, 0.5, 0.5, 1.5, 1.1])
    advantages = torch.tensor([1.0, 1.0, -1.0, -1.0, 1.0])
    old_log_probs = torch.full((5,), -1.0)
    new_log_probs = (old_log_probs + torch.log(ratio)).requires_grad_(True)
    zeros = torch.zeros(5)
    out = ppo_loss(new_log_probs, old_log_probs, advantages, zeros, zeros, zeros, zeros)
    (grad,) = torch.autograd.grad(out["policy"], new_log_probs)

    clipped = torch.tensor([True, False, True, False, False])
    assert torch.all(grad[clipped] == 0.0)
    # d/d(new) of -mean(ratio * A) = -ratio * A / B where the unclipped term is the minimum
    expected = -ratio * advantages / 5
    assert torch.allclose(grad[~clipped], expected[~clipped], rtol=0, atol=1e-6)
    assert torch.all(grad[~clipped] != 0.0)


def test_normalize_advantage_makes_policy_loss_affine_invariant():
    rng = np.random.default_rng(5)
    B = 16
    old_log_probs = torch.from_numpy(rng.normal(-1.0, 0.3, B).astype(np.float32))
    new_log_probs = old_log_probs + torch.from_numpy(rng.normal(0.0, 0.3, B).astype(np.float32))
    advantages = torch.from_numpy(rng.normal(0.0, 1.0, B).astype(np.float32))
    values = torch.zeros(B)

    def policy(adv, normalize):
        out = ppo_loss(new_log_probs, old_log_probs, adv, values, values, values, values, normalize_advantage=normalize)
        return out["policy"].item()

    base = policy(advantages, True)
    for a, b in [(3.0, -7.0), (0.5, 2.0), (10.0, 0.0)]:
        # The 1e-5 added to the std makes the invariance approximate: relative error ~1e-5 / std, hence 1e-4.
        assert policy(a * advantages + b, True) == pytest.approx(base, abs=1e-4)
        assert policy(a * advantages + b, False) != pytest.approx(base, abs=1e-2)  # without it the loss moves


def test_ppo_loss_rejects_mismatched_shapes():
    case = _hand_case()
    for name in ("old_log_probs", "advantages", "new_values", "old_values", "returns", "entropy"):
        bad = dict(case, **{name: torch.zeros(4)})
        with pytest.raises(ValueError, match=name):
            ppo_loss(**bad)
    with pytest.raises(ValueError, match="new_log_probs"):
        ppo_loss(**dict(case, new_log_probs=case["new_log_probs"][:, None]))
    with pytest.raises(ValueError, match="old_log_probs"):
        ppo_loss(**dict(case, old_log_probs=case["old_log_probs"][:, None]))  # (3, 1) would broadcast silently


# ----------------------------------------------------------------------------------------------- explained variance
def test_explained_variance_known_cases():
    returns = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(returns.clone(), returns) == pytest.approx(1.0, abs=1e-12)
    assert explained_variance(torch.full((4,), 2.5), returns) == pytest.approx(0.0, abs=1e-12)
    # R - V = 0, 0, 0, 1: Var = 0.1875; Var[R] = 1.25 -> 1 - 0.15 = 0.85
    assert explained_variance(torch.tensor([1.0, 2.0, 3.0, 3.0]), returns) == pytest.approx(0.85, abs=1e-12)
    assert math.isnan(explained_variance(torch.tensor([0.0, 1.0]), torch.tensor([2.0, 2.0])))
