"""Auxiliary losses on the policy's recurrent belief (Ye et al., "Auxiliary Tasks Speed Up Learning PointGoal
Navigation", CoRL 2020), added to the RL loss to get more learning signal per env step.

Each task reads the rollout's per-step LSTM output ``belief`` (T, N, B) and visual embedding ``visual`` (T, N, V)
(the policy's ``visual_fc`` output: what the encoder made of the frame alone), with the executed ``actions`` and
the ``masks`` (0 where step t starts an episode), and never looks across an episode start or past the rollout:

* ``inverse_dynamics``: from ``belief[t]`` and ``visual[t + 1]``, classify the action taken at t (cross-entropy);
  ``belief[t]`` has seen actions up to t - 1 only, so the action must be read from how the view changed.
* ``temporal_distance``: for each step t, two steps i, j drawn uniformly from its episode so far (within the
  rollout, s <= i, j <= t, s the episode's first step in it); from ``belief[t]``, ``visual[i]`` and ``visual[j]``
  regress ``(j - i) / (t - s)`` in [-1, 1] (squared error).
* ``cpc_a`` (action-conditional CPC, Guo et al. 2018): a GRU started from ``belief[t]`` reads the embeddings of the
  next ``cpc_steps`` actions; its output after k of them must tell the true ``visual[t + k]`` from one drawn from
  anywhere in the batch (binary cross-entropy of a scoring MLP, one positive and one negative per (t, k)).

Ye et al. give each task its own belief and fuse them by attention; here they share the policy's one LSTM (no
extra recurrent cost at acting time). Every loss is a mean over its valid elements (0, with gradients, where none
is valid), so its weight does not depend on how many episodes a rollout cuts.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mapless.actions import NUM_ACTIONS
from mapless.names import check_aux_tasks

def _mlp(inputs: int, hidden: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, outputs))


def _zero(reference: Tensor) -> Tensor:
    """A zero loss that still takes part in autograd (DDP expects every head to get a gradient)."""
    return reference.sum() * 0.0


# ----------------------------------------------------------------------------------------------------------------
# Which elements each task may use


def episode_starts(masks: Tensor) -> Tensor:
    """(T, N) long: for each step, the index of the first step of its episode within the rollout (the last t' <= t
    with ``masks[t'] == 0``, else 0)."""
    t_len = masks.shape[0]
    steps = torch.arange(t_len, device=masks.device).view(-1, 1).expand_as(masks)
    marks = torch.where(masks == 0, steps, torch.zeros_like(steps))
    return torch.cummax(marks, dim=0).values


def future_valid(masks: Tensor, k: int) -> Tensor:
    """(T, N) bool: step t + k exists in the rollout and lies in step t's episode (no start in t + 1 .. t + k)."""
    t_len = masks.shape[0]
    valid = torch.zeros_like(masks, dtype=torch.bool)
    if k < t_len:
        same = torch.ones_like(masks[: t_len - k], dtype=torch.bool)
        for d in range(1, k + 1):
            same &= masks[d: t_len - k + d] > 0
        valid[: t_len - k] = same
    return valid


# ----------------------------------------------------------------------------------------------------------------
# The losses, each a pure function of its head and the rollout's tensors


def inverse_dynamics_loss(head: nn.Module, belief: Tensor, visual: Tensor, actions: Tensor,
                          masks: Tensor) -> Tensor:
    """Cross-entropy of ``head([belief[t], visual[t + 1]])`` (logits over the actions) to ``actions[t]``, over the
    steps t whose next step is in the same episode."""
    valid = future_valid(masks, 1)[:-1]
    if not bool(valid.any()):
        return _zero(head(torch.cat([belief[:1, :1], visual[:1, :1]], -1)))
    x = torch.cat([belief[:-1][valid], visual[1:][valid]], dim=-1)
    return F.cross_entropy(head(x), actions[:-1][valid])


def sample_temporal_pairs(masks: Tensor, generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """For every (t, n) whose episode has at least two steps in the rollout by t: steps i, j drawn uniformly from
    s..t (s its first step in the rollout) and the target (j - i) / (t - s). Returns flat (M,) tensors t, n, i, j
    (long) and target (float32)."""
    starts = episode_starts(masks)
    t_len, n = masks.shape
    steps = torch.arange(t_len).view(-1, 1).expand(t_len, n)
    span = steps - starts
    t_idx, n_idx = torch.nonzero(span >= 1, as_tuple=True)
    s, width = starts[t_idx, n_idx], span[t_idx, n_idx]
    draws = torch.rand(2, t_idx.numel(), generator=generator)
    i = s + torch.floor(draws[0] * (width + 1)).long().clamp(max=width)
    j = s + torch.floor(draws[1] * (width + 1)).long().clamp(max=width)
    return t_idx, n_idx, i, j, ((j - i).float() / width.float())


def temporal_distance_loss(head: nn.Module, belief: Tensor, visual: Tensor, t: Tensor, n: Tensor, i: Tensor,
                           j: Tensor, target: Tensor) -> Tensor:
    """Mean squared error of ``head([belief[t, n], visual[i, n], visual[j, n]])`` to ``target`` (the samples of
    ``sample_temporal_pairs``)."""
    if t.numel() == 0:
        return _zero(head(torch.cat([belief[:1, 0], visual[:1, 0], visual[:1, 0]], -1)))
    x = torch.cat([belief[t, n], visual[i, n], visual[j, n]], dim=-1)
    return F.mse_loss(head(x).squeeze(-1), target)


class CPCA(nn.Module):
    """Action-conditional CPC: a GRU from the belief over the next actions' embeddings, and a scoring MLP of
    (GRU output, visual embedding) pairs."""

    def __init__(self, belief_dim: int, visual_dim: int, hidden: int, steps: int, action_dim: int = 32) -> None:
        super().__init__()
        self.steps = steps
        self.action_embedding = nn.Embedding(NUM_ACTIONS, action_dim)
        self.gru = nn.GRU(action_dim, belief_dim)
        self.score = _mlp(belief_dim + visual_dim, hidden, 1)

    def predictions(self, belief: Tensor, actions: Tensor) -> Tensor:
        """(K, T, N, B): the GRU's output after reading actions t .. t + k - 1 from ``belief[t]``, k = 1..K (actions
        past the rollout read as 0; those predictions are never valid)."""
        t_len, n, b = belief.shape
        k = self.steps
        padded = torch.cat([actions, actions.new_zeros(k, n)], dim=0)
        windows = torch.stack([padded[d: d + t_len] for d in range(k)])  # (K, T, N): action t + d
        out, _ = self.gru(self.action_embedding(windows).flatten(1, 2), belief.reshape(1, t_len * n, b).contiguous())
        return out.view(k, t_len, n, b)


def cpc_a_loss(module: CPCA, belief: Tensor, visual: Tensor, actions: Tensor, masks: Tensor,
               negatives: Tensor) -> Tensor:
    """Binary cross-entropy of ``module.score`` telling ``visual[t + k]`` (label 1) from ``visual`` at the flat
    (T * N) index ``negatives[k - 1, t, n]`` (label 0), from the GRU's k-th output, over the valid (t, n, k).
    ``negatives``: (K, T, N) long (``sample_negatives``)."""
    predictions = module.predictions(belief, actions)
    flat_visual = visual.flatten(0, 1)
    positives, scores_neg = [], []
    for k in range(1, module.steps + 1):
        valid = future_valid(masks, k)
        if not bool(valid.any()):
            continue
        z = predictions[k - 1][valid]
        target = torch.roll(visual, -k, dims=0)[valid]  # visual[t + k] where valid
        positives.append(module.score(torch.cat([z, target], -1)).squeeze(-1))
        scores_neg.append(module.score(torch.cat([z, flat_visual[negatives[k - 1][valid]]], -1)).squeeze(-1))
    if not positives:
        return _zero(predictions) + _zero(module.score(torch.cat([belief[:1, 0], visual[:1, 0]], -1)))
    pos, neg = torch.cat(positives), torch.cat(scores_neg)
    return 0.5 * (F.softplus(-pos).mean() + F.softplus(neg).mean())


def sample_negatives(steps: int, shape: tuple[int, int], generator: torch.Generator) -> Tensor:
    """(K, T, N) long flat indices into the (T * N) steps of a batch, uniform."""
    t_len, n = shape
    return torch.randint(0, t_len * n, (steps, t_len, n), generator=generator)


# ----------------------------------------------------------------------------------------------------------------


class AuxiliaryHeads(nn.Module):
    """The heads of the chosen ``tasks`` (``mapless.names.AUX_TASKS``) for a belief of ``belief_dim`` and a visual
    embedding of ``visual_dim``; calling it computes each task's loss on a (T, N) batch of sequences."""

    def __init__(self, tasks: Sequence[str], belief_dim: int, visual_dim: int, hidden: int = 128,
                 cpc_steps: int = 4) -> None:
        super().__init__()
        self.tasks = check_aux_tasks(tasks)
        if cpc_steps < 1:
            raise ValueError(f"cpc_steps={cpc_steps} < 1")
        if "inverse_dynamics" in self.tasks:
            self.inverse_dynamics = _mlp(belief_dim + visual_dim, hidden, NUM_ACTIONS)
        if "temporal_distance" in self.tasks:
            self.temporal_distance = _mlp(belief_dim + 2 * visual_dim, hidden, 1)
        if "cpc_a" in self.tasks:
            self.cpc_a = CPCA(belief_dim, visual_dim, hidden, cpc_steps)

    def forward(self, belief: Tensor, visual: Tensor, actions: Tensor, masks: Tensor,
                generator: torch.Generator) -> dict[str, Tensor]:
        """{task: loss} for (T, N) sequences: ``belief`` (T, N, B), ``visual`` (T, N, V), ``actions`` (T, N) long,
        ``masks`` (T, N); ``generator`` draws the temporal pairs and the CPC negatives."""
        out: dict[str, Tensor] = {}
        if "inverse_dynamics" in self.tasks:
            out["inverse_dynamics"] = inverse_dynamics_loss(self.inverse_dynamics, belief, visual, actions, masks)
        if "temporal_distance" in self.tasks:
            out["temporal_distance"] = temporal_distance_loss(self.temporal_distance, belief, visual,
                                                              *sample_temporal_pairs(masks, generator))
        if "cpc_a" in self.tasks:
            negatives = sample_negatives(self.cpc_a.steps, tuple(masks.shape), generator)
            out["cpc_a"] = cpc_a_loss(self.cpc_a, belief, visual, actions, masks, negatives)
        return out
