"""VO error in the paper's units (Table S1): per action, mean translation error in cm and rotation error in crad.

``evaluate_vo`` runs a ``VOModel`` over pair data (with or without test-time ensembling); training validates with
it every epoch and ``mapless vo eval`` reports it.
"""

from __future__ import annotations

import math
import sys
from functools import partial
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from mapless.names import VO_ACTIONS
from mapless.vo.batching import collate_pairs, is_map_style, make_loader
from mapless.vo.predict import predict_batch

ACTION_NAMES = VO_ACTIONS
"""Metric groups of the VO action indices 0, 1, 2 (MOVE_FORWARD, TURN_LEFT, TURN_RIGHT)."""



@torch.no_grad()
def evaluate_vo(model: nn.Module, data: Any, tta: bool = False, *, batch_size: int = 32,
                num_workers: int = 0, progress: bool = False, rotation_weight: float = 1.0,
                distributed: bool | None = None, per_pair: bool = False) -> dict[str, Any]:
    """VO error on ``data`` (samples as in the module docstring), per action as Table S1 defines it.

    Returns ``{'loss': MSE over all 4 outputs (metres / radians; the dyaw term weighted by ``rotation_weight``,
    the training objective ``mapless.vo.train.egomotion_loss``; 1 is the plain MSE), 'count': pairs, 'forward' |
    'left' | 'right' | 'total': {'translation_cm': mean over pairs of 100 (|dx err| + |dy err| + |dz err|),
    'rotation_crad': mean over pairs of 100 |dyaw err|, 'second_moment': E[e e^T] of the (dx, dz, dyaw) error,
    3x3 row-major (m^2, m rad, rad^2: the covariance a prior centred on the estimate carries,
    ``mapless.vo.error_model``), 'count': pairs}}``; 'total' pools all pairs; a group without pairs reads NaN.
    ``tta`` predicts with the paper's test-time ensembling (Flip + Swap, ``tta_predict``); the loss is then that
    of the ensembled prediction. The model runs in eval mode (restored afterwards) on its parameters' device.
    Under torch.distributed each rank evaluates ``range(rank, n, world)`` of map-style data (an iterable shards
    itself) and the sums are all-reduced, so every rank gets the full-set metrics (``distributed=False``: this
    process alone evaluates every pair). ``progress`` shows a bar of the pairs
    evaluated on stderr (rank 0 only). ``per_pair`` adds ``'pairs': {'action', 'translation_cm', 'rotation_crad'}``,
    one list entry per pair in the data's order (the errors the means above average; for paired comparisons of two
    models on the same pairs); not under torch.distributed.
    """
    module = model.module if isinstance(model, DistributedDataParallel) else model
    config = module.config
    device = next(module.parameters()).device
    if distributed is None:
        distributed = dist.is_available() and dist.is_initialized()
    rank, world = (dist.get_rank(), dist.get_world_size()) if distributed else (0, 1)
    if per_pair and world > 1:
        raise ValueError("evaluate_vo: per_pair errors are not gathered across ranks; evaluate in one process")
    pairs: dict[str, list] = {"action": [], "translation_cm": [], "rotation_crad": []}
    indices = range(rank, len(data), world) if is_map_style(data) else None
    collate = partial(collate_pairs, modalities=config.modalities, size=(config.input_height, config.input_width))
    loader = make_loader(data, batch_size, collate, num_workers, indices, seed=0)

    # Per action: pairs, sum |translation err| (m), sum |yaw err| (rad), sum of (weighted) squared errors.
    sums = torch.zeros(config.num_actions, 4, dtype=torch.float64, device=device)
    moments = torch.zeros(config.num_actions, 9, dtype=torch.float64, device=device)  # sum of e e^T, (dx, dz, dyaw)
    was_training = module.training
    module.eval()
    total = len(indices) if indices is not None else (len(data) if hasattr(data, "__len__") else None)
    bar = tqdm(total=total, desc=f"VO pairs{' (TTA)' if tta else ''}", unit="pair", file=sys.stderr,
               disable=not progress or rank != 0)
    try:
        for pair, action, egomotion in loader:
            bar.update(len(action))
            pair, action, egomotion = pair.to(device), action.to(device), egomotion.to(device)
            pred = predict_batch(module, pair, action, tta=tta)
            err = (pred - egomotion).to(torch.float64)
            squared = err[:, :3].square().sum(1) + rotation_weight * err[:, 3].square()
            rows = torch.stack([torch.ones_like(err[:, 0]), err[:, :3].abs().sum(1), err[:, 3].abs(), squared], dim=1)
            sums.index_add_(0, action, rows)
            e = err[:, [0, 2, 3]]
            moments.index_add_(0, action, (e[:, :, None] * e[:, None, :]).flatten(1))
            if per_pair:
                pairs["action"] += action.tolist()
                pairs["translation_cm"] += (100.0 * rows[:, 1]).tolist()
                pairs["rotation_crad"] += (100.0 * rows[:, 2]).tolist()
    finally:
        module.train(was_training)
        bar.close()
    if distributed:
        dist.all_reduce(sums)
        dist.all_reduce(moments)
    sums, moments = sums.cpu(), moments.cpu()
    groups = list(zip(ACTION_NAMES, sums, moments)) + [("total", sums.sum(0), moments.sum(0))]
    out: dict[str, Any] = {}
    for name, (count, trans, rot, _), moment in groups:
        n = int(count.item())
        out[name] = {
            "translation_cm": 100.0 * trans.item() / n if n else math.nan,
            "rotation_crad": 100.0 * rot.item() / n if n else math.nan,
            "second_moment": (moment / n).tolist() if n else [math.nan] * 9,
            "count": n,
        }
    total = int(sums[:, 0].sum().item())
    out["loss"] = sums[:, 3].sum().item() / (4 * total) if total else math.nan
    out["count"] = total
    if per_pair:
        out["pairs"] = pairs
    return out
