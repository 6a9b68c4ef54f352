"""VO inference: the egomotion of frame pairs from a trained ``VOModel``, optionally with the paper's test-time
ensembling (Flip + Swap, ``mapless.vo.augment.tta_predict``): ``predict_batch`` on stacked pair batches (what
``mapless.vo.metrics.evaluate_vo`` and the benchmarks run) and ``VOPredictor`` on single steps.

This is what the agent and the odometry estimators run at every step; it imports no training code.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import nn

from mapless.actions import MOVE_FORWARD
from mapless.vo.augment import tta_predict
from mapless.vo.model import stack_pair, vo_action


def predict_batch(model: nn.Module, pair: torch.Tensor, action: torch.Tensor, *, tta: bool = False) -> torch.Tensor:
    """(B, 4) egomotion of ``model`` for a stacked pair batch (B, C, H, W) (``stack_pair`` order) and its VO action
    indices (B,) (``vo_action``); ``tta`` averages the paper's test-time ensemble. Gradients are not disabled."""
    if not tta:
        return model(pair, action)

    def model_fn(frames_t: torch.Tensor, frames_t1: torch.Tensor, env_action: torch.Tensor) -> torch.Tensor:
        return model(torch.cat([frames_t, frames_t1], dim=1), vo_action(env_action))

    half = pair.shape[1] // 2
    return tta_predict(model_fn, pair[:, :half], pair[:, half:], action + MOVE_FORWARD)


class VOPredictor:
    """``predictor(obs_t, obs_t1, action) -> (4,)`` float64 egomotion (dx, dy, dz, dyaw) of one step, metres and
    radians, from the observations before and after it (dicts with 'rgb' (H, W, 3) uint8 and 'depth' (H, W, 1)
    float32; other keys are ignored) and the env action (1..3). Runs ``model`` (a ``VOModel``; put in eval mode) on
    its parameters' device, batch 1, under ``torch.no_grad``; ``tta`` averages the paper's test-time ensemble."""

    def __init__(self, model: nn.Module, *, tta: bool = False) -> None:
        self.model = model.eval()
        self.tta = tta
        self.config = model.config
        self.device = next(model.parameters()).device
        self.size = (self.config.input_height, self.config.input_width)

    @torch.no_grad()
    def __call__(self, obs_t: Mapping[str, np.ndarray], obs_t1: Mapping[str, np.ndarray], action: int) -> np.ndarray:
        pair = stack_pair({k: v[None] for k, v in obs_t.items() if k in ("rgb", "depth")},
                          {k: v[None] for k, v in obs_t1.items() if k in ("rgb", "depth")},
                          self.config.modalities, self.size).to(self.device)
        pred = predict_batch(self.model, pair, vo_action(torch.tensor([action], device=self.device)), tta=self.tta)
        return pred[0].detach().cpu().numpy().astype(np.float64)
