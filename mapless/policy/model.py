"""The navigation policy: habitat's ``PointNavResNetPolicy`` (HABITAT_FACTS section 5e) as one ``nn.Module``.

Per step: the visual input (depth, or rgb / 255 and depth, resized and cropped by ``preprocess``) goes through a
GroupNorm ResNet, a 3x3 compression conv (+ GroupNorm(1) + ReLU) to about 2048 flattened features and a Linear +
ReLU to ``hidden_size``; the goal ``(rho, phi)`` is encoded as ``(rho, cos phi, sin phi)`` -> Linear(3, 32) and the
previous action as ``nn.Embedding(5, 32)`` of ``prev_action + 1`` (index 0 = episode start). Their concatenation
feeds an LSTM (``rnn_layers`` x ``rnn_hidden``, orthogonal weights, zero biases); the actor head (Linear, orthogonal
gain 0.01) gives the logits of Discrete(4) and the critic head (Linear, orthogonal) the value.

Recurrent state: one tensor ``(2 * rnn_layers, N, rnn_hidden)``, the LSTM's h stacked on c (habitat's
``num_recurrent_layers = 4`` for 2 layers). ``masks[t, i] = 0`` marks step t as the first of a new episode for env
i: its state is zeroed before the step and its previous action reads as the start token. ``forward`` runs a (T, N)
sequence in as few LSTM calls as the masks allow (one per stretch without an episode start), which equals a loop
over the steps (``tests/test_policy_model.py``).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from mapless.actions import NUM_ACTIONS
from mapless.checkpoint import CheckpointError, CheckpointKind, checkpoint_config, load_weights, read_checkpoint
from mapless.config import Config, PolicyModelConfig
from mapless.nets.resnet import ResNet, build_resnet, compression_head, feature_size

CHECKPOINT_FORMAT = "mapless.policy.checkpoint/1"
"""The ``format`` entry of every policy checkpoint."""

CHECKPOINT_KEYS = ("model", "optimizer", "config", "stage", "update", "env_steps", "rng", "world_size")
"""Entries every policy checkpoint has (a shipped one keeps them, with the optimizer and RNG states emptied)."""

class PolicyCheckpointError(CheckpointError):
    """A policy checkpoint that cannot be used; the message names the file."""


def build_encoder(config: PolicyModelConfig) -> ResNet:
    """The policy's ResNet for ``config.encoder`` on ``config.in_channels`` channels."""
    return build_resnet(config.encoder, config.in_channels, config.base_planes)


def preprocess(depth: torch.Tensor, config: PolicyModelConfig, rgb: torch.Tensor | None = None) -> torch.Tensor:
    """Camera frames -> the encoder's input, as HL's ResizeShortestEdge + CenterCropper + avg_pool2d.

    ``depth``: (B, H, W, 1) float32 in [0, 1]; ``rgb``: (B, H, W, 3) uint8 (needed for 'rgbd'). Returns
    (B, in_channels, h, w) float32 with ``(h, w) = config.input_size(H, W)``; rgb is scaled to [0, 1].
    """
    x = depth.permute(0, 3, 1, 2).float()
    if config.modalities == "rgbd":
        if rgb is None:
            raise ValueError("the 'rgbd' policy needs rgb frames")
        x = torch.cat([rgb.permute(0, 3, 1, 2).float() / 255.0, x], dim=1)
    h, w = x.shape[-2:]
    scale = config.resize_shortest_edge / min(h, w)
    size = (int(h * scale), int(w * scale))
    if size != (h, w):
        x = area_resize(x, size)
    if config.center_crop is not None:
        ch, cw = min(config.center_crop[0], size[0]), min(config.center_crop[1], size[1])
        top, left = size[0] // 2 - ch // 2, size[1] // 2 - cw // 2
        x = x[:, :, top:top + ch, left:left + cw]
    if config.avg_pool > 1:
        x = F.avg_pool2d(x, config.avg_pool)
    return x.contiguous()


@functools.lru_cache(maxsize=16)
def area_weights(n_in: int, n_out: int) -> torch.Tensor:
    """(n_out, n_in) float32 matrix of ``F.interpolate(mode='area')`` (adaptive average pooling) along one axis:
    output i is the mean of inputs floor(i * n_in / n_out) .. ceil((i + 1) * n_in / n_out) - 1."""
    weights = torch.zeros(n_out, n_in)
    for i in range(n_out):
        lo, hi = (i * n_in) // n_out, -((-(i + 1) * n_in) // n_out)
        weights[i, lo:hi] = 1.0 / (hi - lo)
    return weights


def area_resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``F.interpolate(x, size, mode='area')`` for (B, C, H, W) float32 as two matrix products (the window means
    are separable): equal to float32 rounding and ~10x faster on 160x90 frames (adaptive pooling's kernel is slow
    for non-integer ratios)."""
    rows = area_weights(x.shape[-2], size[0])
    cols = area_weights(x.shape[-1], size[1])
    return torch.matmul(torch.matmul(rows, x), cols.t())


def encode_goal(goal: torch.Tensor) -> torch.Tensor:
    """(..., 2) ``[rho m, phi rad]`` -> (..., 3) ``[rho, cos phi, sin phi]``."""
    return torch.stack([goal[..., 0], torch.cos(goal[..., 1]), torch.sin(goal[..., 1])], dim=-1)


class PolicyNet(nn.Module):
    """Actor-critic ResNet + LSTM policy; see the module docstring. ``input_hw`` is the encoder's input size
    (``config.input_size(camera height, camera width)``)."""

    def __init__(self, config: PolicyModelConfig, input_hw: tuple[int, int]) -> None:
        super().__init__()
        self.config = config
        self.input_hw = tuple(input_hw)
        self.encoder = build_encoder(config)
        fh, fw = feature_size(*self.input_hw)
        self.compression = compression_head(self.encoder.out_channels, (fh, fw))
        flat = self.compression[0].out_channels * fh * fw
        self.visual_fc = nn.Sequential(nn.Linear(flat, config.hidden_size), nn.ReLU(inplace=True))
        self.goal_fc = nn.Linear(3, config.goal_embedding_dim)
        self.action_embedding = nn.Embedding(NUM_ACTIONS + 1, config.action_embedding_dim)
        rnn_in = config.hidden_size + config.goal_embedding_dim + config.action_embedding_dim
        self.rnn = nn.LSTM(rnn_in, config.rnn_hidden, config.rnn_layers)
        for name, param in self.rnn.named_parameters():
            if "weight" in name:
                nn.init.orthogonal_(param)
            else:
                nn.init.zeros_(param)
        self.actor = nn.Linear(config.rnn_hidden, NUM_ACTIONS)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)
        nn.init.zeros_(self.actor.bias)
        self.critic = nn.Linear(config.rnn_hidden, 1)
        nn.init.orthogonal_(self.critic.weight)
        nn.init.zeros_(self.critic.bias)
        # Channels-last convolutions: measured 1.5-1.8x faster forward + backward of the cpu encoder on one
        # thread (oneDNN's NHWC kernels, and max-pool avoids its slow NCHW path).
        self.encoder.to(memory_format=torch.channels_last)
        self.compression.to(memory_format=torch.channels_last)

    @property
    def state_shape(self) -> tuple[int, int]:
        """(2 * rnn_layers, rnn_hidden): the recurrent state of one env is ``(*state_shape[:1], N, state_shape[1])``."""
        return 2 * self.config.rnn_layers, self.config.rnn_hidden

    def initial_state(self, num_envs: int, device: torch.device | str = "cpu") -> torch.Tensor:
        """Zeros (2 * rnn_layers, num_envs, rnn_hidden)."""
        layers2, hidden = self.state_shape
        return torch.zeros(layers2, num_envs, hidden, device=device)

    def features(self, visual: torch.Tensor, goal: torch.Tensor, prev_action: torch.Tensor,
                 masks: torch.Tensor) -> torch.Tensor:
        """Per-step LSTM inputs (B, rnn_in) of flat batches: visual (B, C, h, w), goal (B, 2), prev_action (B,)
        long in -1..3 (-1 = none), masks (B,) float (0 at an episode start). A ``blind`` network sees zeros
        instead of ``visual``."""
        if self.config.blind:
            visual = torch.zeros_like(visual)
        visual = visual.contiguous(memory_format=torch.channels_last)
        v = self.visual_fc(torch.flatten(self.compression(self.encoder(visual)), 1))
        g = self.goal_fc(encode_goal(goal))
        index = ((prev_action.long() + 1) * masks.long()).clamp(min=0)
        a = self.action_embedding(index)
        return torch.cat([v, g, a], dim=1)

    def forward(
        self,
        visual: torch.Tensor,
        goal: torch.Tensor,
        prev_action: torch.Tensor,
        masks: torch.Tensor,
        state: torch.Tensor,
        return_features: bool = False,
    ) -> tuple[torch.Tensor, ...]:
        """A (T, N) sequence: visual (T, N, C, h, w) float32, goal (T, N, 2) [rho, phi], prev_action (T, N) long,
        masks (T, N) float32, state (2L, N, hidden) at the sequence start. Returns logits (T, N, 4), values (T, N)
        and the state after the last step; with ``return_features`` also the LSTM's outputs (T, N, rnn_hidden),
        the belief, and the visual embeddings (T, N, hidden_size) (the auxiliary losses' inputs)."""
        t_len, n = masks.shape
        x = self.features(visual.flatten(0, 1), goal.flatten(0, 1), prev_action.flatten(), masks.flatten())
        x = x.view(t_len, n, -1)
        out, state = self.run_rnn(x, masks, state)
        if return_features:
            return self.actor(out), self.critic(out).squeeze(-1), state, out, x[..., :self.config.hidden_size]
        return self.actor(out), self.critic(out).squeeze(-1), state

    def run_rnn(self, x: torch.Tensor, masks: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """LSTM over x (T, N, in) with state resets where masks (T, N) are 0; one call per stretch of steps with no
        episode start in any env."""
        layers = self.config.rnn_layers
        starts = [0] + [t for t in range(1, masks.shape[0]) if bool((masks[t] == 0).any())] + [masks.shape[0]]
        outputs = []
        for a, b in zip(starts[:-1], starts[1:]):
            state = state * masks[a].view(1, -1, 1)
            out, (h, c) = self.rnn(x[a:b], (state[:layers].contiguous(), state[layers:].contiguous()))
            state = torch.cat([h, c], dim=0)
            outputs.append(out)
        return torch.cat(outputs, dim=0), state

    @torch.no_grad()
    def act(
        self,
        visual: torch.Tensor,
        goal: torch.Tensor,
        prev_action: torch.Tensor,
        masks: torch.Tensor,
        state: torch.Tensor,
        *,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step for N envs (visual (N, C, h, w), goal (N, 2), prev_action (N,), masks (N,)): returns actions
        (N,) long (argmax if ``deterministic`` else sampled with ``generator``), their log-probs (N,), values (N,),
        logits (N, 4) and the new state."""
        logits, values, state = self(visual[None], goal[None], prev_action[None], masks[None], state)
        logits, values = logits[0], values[0]
        if deterministic:
            actions = logits.argmax(dim=-1)
        else:
            actions = torch.multinomial(torch.softmax(logits, dim=-1), 1, generator=generator).squeeze(-1)
        log_probs = torch.log_softmax(logits, dim=-1).gather(-1, actions[:, None]).squeeze(-1)
        return actions, log_probs, values, logits, state


POLICY_CHECKPOINT = CheckpointKind("policy", CHECKPOINT_FORMAT, CHECKPOINT_KEYS, PolicyCheckpointError)
"""Policy checkpoints, for ``mapless.checkpoint.read_checkpoint``."""


def read_policy_checkpoint(path: str | Path) -> dict[str, Any]:
    """``read_checkpoint(path, POLICY_CHECKPOINT)``: the state dict, weights-only, hashes checked, config upgraded;
    PolicyCheckpointError names the file."""
    return read_checkpoint(path, POLICY_CHECKPOINT)


def build_policy(config: Config) -> PolicyNet:
    """``PolicyNet`` for ``config``'s policy and camera."""
    return PolicyNet(config.policy, config.policy.input_size(config.camera.height, config.camera.width))


def load_policy_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[PolicyNet, Config]:
    """The policy (eval mode, on ``device``) and the full Config of a policy checkpoint."""
    return policy_from_state(read_policy_checkpoint(path), path, device)


def policy_from_state(state: dict[str, Any], path: str | Path,
                      device: str | torch.device = "cpu") -> tuple[PolicyNet, Config]:
    """The policy and Config of a checkpoint state already read (``path`` names it in messages)."""
    config = checkpoint_config(state, path, PolicyCheckpointError)
    model = build_policy(config)
    load_weights(model, state["model"], path, "policy", PolicyCheckpointError)
    return model.to(device).eval(), config
