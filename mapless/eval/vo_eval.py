"""``mapless vo eval``: a VO checkpoint's per-action error on collected pairs (Table S1's units), with and without
test-time ensembling; the geometric and fused odometries' error on the same pairs; and optionally the pose drift
along whole planner trajectories.

Errors per action group ('forward', 'left', 'right', 'total'): ``translation_cm`` = mean of 100 (|dx err| + |dy err|
+ |dz err|), ``rotation_crad`` = mean of 100 |dyaw err| (``mapless.vo.metrics.evaluate_vo``), ``count``; the
odometry sections also give ``over_15cm`` (fraction of pairs whose translation error exceeds 15 cm),
``mean_error`` and ``second_moment`` (E[e e^T] over (dx, dz, dyaw), row-major: the covariance a prior centred on
the estimate should carry; the learned VO's, measured on val pairs, is its checkpoint's ``error_model``), the count of
each estimate status (ICP, or which fallback) and the median milliseconds of the ICP part per pair.
"""

from __future__ import annotations

import math
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from mapless.config import Config
from mapless.eval.drift import odometry_drift, vo_drift
from mapless.eval.figures import plot_drift
from mapless.odometry.calibration import DepthCalibration
from mapless.odometry.geometric import FusedOdometry, GeometricOdometry
from mapless.odometry.interface import OdometryEstimate
from mapless.odometry.learned import LearnedOdometry
from mapless.task.episodes import generate_split_episodes
from mapless.vo.datasets import InMemoryPairs, PairShardDataset
from mapless.vo.metrics import evaluate_vo
from mapless.vo.model import load_vo_checkpoint
from mapless.vo.shards import load_manifest

ODOMETRY_SECTIONS = ("geometric", "fused")
"""Odometries ``vo eval --odometry`` can add beside the learned VO's ``no_tta`` / ``tta`` sections."""

ACTION_GROUPS = {1: "forward", 2: "left", 3: "right"}
"""Env action ids and their metric groups."""

BIG_ERROR_CM = 15.0
"""Pairs whose translation error exceeds this are counted apart (``over_15cm``)."""


def error_table(pred: np.ndarray, truth: np.ndarray, actions: np.ndarray) -> dict[str, Any]:
    """Per action group (and 'total') the error of ``pred`` against ``truth``, both (N, 4) float64 egomotions
    (dx, dy, dz, dyaw); fields as in the module docstring."""
    err = pred - truth
    err[:, 3] = (err[:, 3] + math.pi) % (2 * math.pi) - math.pi
    trans_cm = 100.0 * np.abs(err[:, :3]).sum(1)
    out: dict[str, Any] = {}
    groups = [(name, actions == a) for a, name in ACTION_GROUPS.items()] + [("total", np.ones(len(err), bool))]
    for name, rows in groups:
        e, n = err[rows][:, [0, 2, 3]], int(rows.sum())
        out[name] = {
            "translation_cm": float(trans_cm[rows].mean()) if n else math.nan,
            "rotation_crad": float(100.0 * np.abs(e[:, 2]).mean()) if n else math.nan,
            "over_15cm": float(np.mean(trans_cm[rows] > BIG_ERROR_CM)) if n else math.nan,
            "mean_error": e.mean(0).tolist() if n else [math.nan] * 3,
            "second_moment": (e.T @ e / n).reshape(-1).tolist() if n else [math.nan] * 9,
            "count": n,
        }
    return out


def pair_steps(data: InMemoryPairs) -> Iterator[tuple[dict, dict, int, np.ndarray]]:
    """(observations before, after, env action, true egomotion (4,) float64) of every pair of ``data``."""
    for i in range(len(data)):
        before = {"rgb": data.rgb_t[i].numpy(), "depth": data.depth_t[i].numpy()}
        after = {"rgb": data.rgb_t1[i].numpy(), "depth": data.depth_t1[i].numpy()}
        yield before, after, int(data.action[i]), data.egomotion[i].numpy().astype(np.float64)


class _Replay:
    """An odometry answering with the estimate it was last given: the learned one, computed once per pair and
    shared by the learned and fused sections."""

    def __init__(self) -> None:
        self.last: OdometryEstimate | None = None

    def reset(self, observations: dict[str, np.ndarray]) -> None:
        """Nothing to reset."""

    def estimate(self, before: dict, after: dict, action: int) -> OdometryEstimate:
        return self.last


def evaluate_odometries(model: Any, config: Config, data: InMemoryPairs, names: tuple[str, ...], *, tta: bool,
                        calibration: DepthCalibration, progress: bool = True) -> dict[str, Any]:
    """Per odometry of ``names`` ('learned', 'geometric', 'fused'), ``error_table`` on every pair of ``data`` and the
    count of each estimate status; the ICP odometries also ``icp_ms_median`` (both frames' clouds, the k-d tree and
    the ICP of one pair; the fused one replays the learned estimate, so its time excludes the VO)."""
    learned = LearnedOdometry(model, config, tta=tta) if model is not None else None
    replay = _Replay()
    preds = {n: [] for n in names}
    status = {n: Counter() for n in names}
    icp_ms = {n: [] for n in names if n != "learned"}
    truth, actions = [], []
    for before, after, action, egomotion in tqdm(pair_steps(data), total=len(data), desc="odometry pairs",
                                                 unit="pair", file=sys.stderr, disable=not progress):
        if learned is not None:
            replay.last = learned.estimate(before, after, action)
        fresh = {"geometric": lambda: GeometricOdometry(config, calibration),  # fresh: no frame cached
                 "fused": lambda: FusedOdometry(replay, config, calibration)}
        for name in names:
            if name == "learned":
                est = replay.last
            else:
                odometry = fresh[name]()
                start = time.perf_counter()
                est = odometry.estimate(before, after, action)
                icp_ms[name].append(1000.0 * (time.perf_counter() - start))
            preds[name].append(est.motion)
            status[name][est.status] += 1
        truth.append(egomotion)
        actions.append(action)
    out = {}
    for name in names:
        out[name] = {**error_table(np.array(preds[name]), np.array(truth), np.array(actions)),
                     "status": dict(status[name])}
        if name in icp_ms:
            out[name]["icp_ms_median"] = float(np.median(icp_ms[name]))
    return out


def evaluate_vo_checkpoint(
    checkpoint: str | Path | None,
    data: str | Path,
    split: str,
    *,
    tta: bool = False,
    odometry: tuple[str, ...] = (),
    depth_calibration: str | None = None,
    config: Config | None = None,
    families: tuple[str, ...] | None = None,
    redwood_table: str | None = None,
    drift_episodes: int = 0,
    drift_max_steps: int | None = None,
    seed: int = 0,
    figures_dir: str | Path | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """The checkpoint's error on ``data/split`` (``evaluate_vo``: ``no_tta`` and, with ``tta``, ``tta``); with
    ``odometry`` ('geometric', 'fused') those odometries' sections on the same pairs (the fused one's VO with TTA
    when ``tta``); with ``drift_episodes``, drift on that many planner episodes of ``split`` (plots to
    ``figures_dir``). ``families`` replaces the house families (the data's and the drift episodes': a transfer
    evaluation); ``depth_calibration`` the table the ICP undoes (default the config's, the sensor's table);
    ``redwood_table`` the table the pairs were rendered with, when not the package's fit.
    ``checkpoint`` may be None with ``odometry == ('geometric',)`` (then ``config`` gives the preset).
    ``progress`` shows bars of the pairs and drift episodes evaluated on stderr."""
    model = None
    if checkpoint is not None:
        model, config = load_vo_checkpoint(checkpoint)
    if families:
        config = replace(config, vo_data=replace(config.vo_data, families=tuple(families)))
    if depth_calibration is not None:
        config = replace(config, odometry=replace(config.odometry, calibration=depth_calibration))
    if redwood_table is not None:
        config = replace(config, sensor_noise=replace(config.sensor_noise, redwood_table_path=str(redwood_table)))
    result: dict[str, Any] = {"checkpoint": None if checkpoint is None else str(checkpoint), "split": split,
                              "preset": config.name, "families": list(config.vo_data.families)}
    if model is not None:
        pairs = PairShardDataset(data, split, config=config, shuffle_buffer=1)
        result["no_tta"] = evaluate_vo(model, pairs, progress=progress)
        if tta:
            result["tta"] = evaluate_vo(model, pairs, tta=True, progress=progress)
    if odometry:
        calibration = DepthCalibration.from_spec(config.odometry.calibration, config.sensor_noise,
                                                 config.odometry.calibration_layout)
        result["calibration"] = calibration.source
        result["data_seed"] = load_manifest(Path(data) / split)["seed"]
        result.update(evaluate_odometries(model, config, InMemoryPairs(data, split, config=config), odometry,
                                          tta=tta, calibration=calibration, progress=progress))
    if drift_episodes and model is not None:
        episodes = generate_split_episodes(split, drift_episodes, config, family=config.vo_data.families[0],
                                           seed=seed)
        result["drift"] = {"no_tta": vo_drift(model, config, episodes, seed=seed, max_steps=drift_max_steps,
                                              progress=progress)}
        if tta:
            result["drift"]["tta"] = vo_drift(model, config, episodes, tta=True, seed=seed,
                                              max_steps=drift_max_steps, progress=progress)
        for name in odometry:
            result["drift"][name] = odometry_drift(
                lambda env, name=name: _odometry(name, model, config, tta, calibration), config, episodes, seed=seed,
                max_steps=drift_max_steps, progress=progress, desc=f"drift {name}")
        if figures_dir:
            for name, drift in result["drift"].items():
                plot_drift(drift, Path(figures_dir) / f"vo_drift_{name}.png")
    return result


def measure_error_model(checkpoint: str | Path, data: str | Path, out: str | Path, *, split: str = "val",
                        max_pairs: int | None = None, progress: bool = False) -> dict[str, Any]:
    """Measure a VO checkpoint's error model (``mapless.vo.error_model``) on the collected pairs ``data/split``
    (the first ``max_pairs``, whole shards), with and without TTA, and write a copy of the checkpoint holding it as
    ``error_model`` to ``out`` (atomically; the weights unchanged). Returns the error model."""
    import warnings

    from mapless.checkpoint import save_checkpoint
    from mapless.vo import error_model
    from mapless.vo.model import read_vo_checkpoint, vo_from_state

    state = read_vo_checkpoint(checkpoint)
    with warnings.catch_warnings():  # no error model yet is why we are here: not worth a warning
        warnings.simplefilter("ignore")
        model, config = vo_from_state(state, checkpoint)
    pairs = PairShardDataset(data, split, config=config, shuffle_buffer=1, max_pairs=max_pairs)
    plain = evaluate_vo(model, pairs, progress=progress)
    ensembled = evaluate_vo(model, pairs, tta=True, progress=progress)
    manifest = load_manifest(Path(data) / split)
    measured_on = {"split": split, "pairs": plain["count"], "families": list(config.vo_data.families),
                   "data_seed": manifest.get("seed"), "step": state.get("step"), "by": "mapless vo error-model"}
    state["error_model"] = error_model.from_metrics(plain, ensembled, measured_on)
    save_checkpoint(Path(out), state)
    return state["error_model"]


def _odometry(name: str, model: Any, config: Config, tta: bool, calibration: DepthCalibration) -> Any:
    """The geometric or fused odometry of a drift run, undoing the ``calibration`` already read for the pairs."""
    if name == "geometric":
        return GeometricOdometry(config, calibration)
    return FusedOdometry(LearnedOdometry(model, config, tta=tta), config, calibration)
