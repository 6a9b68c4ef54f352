"""Which parts of each step's egomotion a VO checkpoint resolves: per action and output, its predictions against the
truth on collected pairs.

For every action (forward, left, right) and output (dx, dz, dyaw) it prints the spread of the truth (``true_sd``)
and of the predictions (``pred_sd``), their correlation, the least-squares slope of prediction on truth (1: the
deviation from the action's mean is fully seen; 0: the model predicts a constant), the model's MAE and the MAE of
predicting the action's mean (what a model that sees nothing of that output would get). Units: metres, radians.
With ``--tta`` the predictions are the paper's test-time ensemble (Flip + Swap). Prints one JSON object.

    .venv/bin/python experiments/vo_resolve.py --checkpoint mapless/checkpoints/vo_cpu.pt \\
        --data outputs/vo_val_fresh --split val --tta
"""

from __future__ import annotations

import argparse
import json
from functools import partial

import numpy as np
import torch

from mapless.actions import MOVE_FORWARD
from mapless.vo.batching import collate_pairs
from mapless.vo.datasets import InMemoryPairs
from mapless.vo.metrics import ACTION_NAMES
from mapless.vo.model import load_vo_checkpoint
from mapless.vo.predict import predict_batch

OUTPUTS = {"dx": 0, "dz": 2, "dyaw": 3}
"""Reported egomotion outputs and their columns (dy is 0 on a flat floor)."""


def resolution(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Spreads, correlation, slope and MAEs of one output's predictions ``pred`` against ``truth`` (1-D)."""
    centred = truth - truth.mean()
    slope = float((centred * (pred - pred.mean())).sum() / (centred ** 2).sum()) if centred.any() else float("nan")
    corr = float(np.corrcoef(pred, truth)[0, 1]) if pred.std() > 0 and truth.std() > 0 else float("nan")
    return {"true_sd": float(truth.std()), "pred_sd": float(pred.std()), "corr": corr, "slope": slope,
            "mae": float(np.abs(pred - truth).mean()), "mae_of_mean": float(np.abs(centred).mean())}


@torch.no_grad()
def predict(model: torch.nn.Module, data: InMemoryPairs, tta: bool, batch_size: int = 64) -> np.ndarray:
    """(N, 4) predictions of ``model`` on every pair of ``data``, in order."""
    config = model.config
    collate = partial(collate_pairs, modalities=config.modalities, size=(config.input_height, config.input_width))

    out = []
    for start in range(0, len(data), batch_size):
        pair, action, _ = collate([data[i] for i in range(start, min(start + batch_size, len(data)))])
        out.append(predict_batch(model, pair, action, tta=tta).numpy())
    return np.concatenate(out).astype(np.float64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data", required=True, help="dataset root (vo collect --out)")
    parser.add_argument("--split", default="val")
    parser.add_argument("--tta", action="store_true", help="predict with test-time ensembling (Flip + Swap)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model, config = load_vo_checkpoint(args.checkpoint)
    data = InMemoryPairs(args.data, args.split, config=config)
    pred = predict(model, data, args.tta)
    truth = data.egomotion.numpy().astype(np.float64)
    actions = data.action.numpy() - MOVE_FORWARD
    result = {"checkpoint": args.checkpoint, "data": args.data, "split": args.split, "tta": args.tta}
    for index, name in enumerate(ACTION_NAMES):
        rows = actions == index
        result[name] = {"count": int(rows.sum()),
                        **{out: resolution(pred[rows, col], truth[rows, col]) for out, col in OUTPUTS.items()}}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
