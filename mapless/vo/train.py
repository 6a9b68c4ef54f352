"""Training of the visual odometry model (PAPER.md section 2.3) and its evaluation in Table S1's units.

``train`` reads top to bottom: data -> (resume) -> epochs of [augment -> MSE -> Adam step -> log -> checkpoint]
-> validation -> best checkpoint / early stopping. The objective is the paper's: Adam (lr 1e-4), batch 32, and a
plain MSE over the four outputs ``(dx, dy, dz, dyaw)`` in metres and radians (the paper states only "MSE on
translation and rotation"); ``VOTrainConfig.rotation_weight`` weights the dyaw term (``egomotion_loss``; 1, the
default, is the paper's). Flip / Swap augment each training pair with the
probabilities of ``VOTrainConfig`` (``mapless.vo.augment.random_augment``).

Data: any map-style ``Dataset`` (``__len__`` + ``__getitem__``, e.g. a list), ``IterableDataset`` or re-iterable
of sample dicts ``{'rgb_t' (H, W, 3) uint8, 'depth_t' (H, W, 1) float32, 'rgb_t1', 'depth_t1', 'action' (env id
1..3), 'egomotion' (4,) float32, ...}`` (numpy or torch); ``collate_pairs`` batches them into the model's input.

Checkpoints (``out_dir/last.pt`` every ``checkpoint_every`` steps and at each epoch end, ``out_dir/best.pt`` at each
new best validation loss) hold weights, Adam state, the config (``asdict``), epoch, batches consumed in that epoch,
step, best metric, history and the RNG states of every rank (torch, CUDA, numpy, python ``random``, augmentation
generator). They are written atomically (tmp + fsync + ``os.replace``) and read with ``weights_only=True``.

Resume exactness: resuming from ``last.pt`` replays the uninterrupted run bit for bit (same weights, optimizer state
and logs from that step on) when it runs on the same device type, torch build, thread count, WORLD_SIZE and
num_workers, with deterministic kernels (``torch.use_deterministic_algorithms(True)``; CPU kernels are), and:

* map-style data: ``__getitem__`` is deterministic, or (num_workers 0) draws only from the checkpointed global RNGs.
  The epoch's order is ``DistributedSampler(seed, epoch)``'s permutation, so a resume skips exactly the
  ``batches_done * batch_size`` consumed indices without loading them;
* iterable data: each epoch yields the same sequence (the dataset's ``set_epoch(epoch)`` is called if it has one,
  and its randomness must come from its own seed, not the global RNGs); a resume reads and discards the
  ``batches_done`` consumed batches.

Resuming with another WORLD_SIZE continues but is not exact (other shards, fresh RNG streams on new ranks).

DDP: run under ``torchrun``; RANK / LOCAL_RANK / WORLD_SIZE are read as in nanoGPT, gloo on CPU, nccl on CUDA,
single-process when unset. Map-style data is split by ``DistributedSampler`` (every rank the same number of
batches, the last padded by repeats); an iterable dataset must shard itself by rank (``torch.distributed.get_rank``)
and, with workers, by ``get_worker_info``; ranks stop an epoch together when any runs out. Shuffling uses the base
seed on every rank (so the shards are disjoint); model init, dropout and augmentation use ``seed + rank``.
Validation metrics are summed over ranks (each rank evaluates ``range(rank, n, world)`` of map-style data). Only
rank 0 writes checkpoints and logs (TensorBoard in ``out_dir/tb``, JSON lines in ``out_dir/log.jsonl``, tqdm on
stderr).
"""

from __future__ import annotations

import itertools
import math
import sys
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from mapless.actions import MOVE_FORWARD
from mapless.checkpoint import (
    CheckpointError,
    DivergedError,
    all_rng_states,
    average_weights,
    checkpoint_config,
    load_optimizer,
    load_weights,
    nonfinite_weights,
    resume_or_start,
    save_checkpoint,
    save_weights_only,
    seed_everything,
    set_rng_state,
)
from mapless.config import Config
from mapless.distributed import DistInfo, mean_over_ranks, setup_distributed
from mapless.plain import config_differences, json_safe
from mapless.run_control import RunLog, StopRequest
from mapless.vo.augment import PairBatch, random_augment
from mapless.vo.batching import collate_pairs, epoch_batches, is_map_style, split_pair
from mapless.provenance import init_reference, provenance, stage, stages_of
from mapless.vo import error_model
from mapless.vo.metrics import evaluate_vo
from mapless.vo.model import CHECKPOINT_FORMAT, VOModel, read_vo_checkpoint, vo_action

RESUMABLE_FIELDS = ("epochs", "patience", "min_delta", "val_tta", "checkpoint_every", "log_every", "num_workers",
                    "bf16", "lr")
"""``VOTrainConfig`` fields a resume may change: they bound, stop, report or speed up the run (bf16 changes only the
rounding of its steps), or lower the learning rate for the rest of it (a step decay by hand: resume with ``lr``
lowered; the Adam moments carry over, the ``resume`` log event records the old and new rate)."""

OTHER_STAGES = ("policy", "policy_train", "odometry")
"""Config sections VO training does not read: a VO checkpoint's resume ignores them."""


# ----------------------------------------------------------------------------------------------------------------
# Checkpoints


def export_vo_weights(checkpoint: str | Path | Sequence[str | Path], out: str | Path, fp16: bool = False) -> Path:
    """A small shippable copy of a VO checkpoint: weights, config, step, history, no optimizer or RNG state;
    ``fp16`` stores the weights as float16 (loading restores float32 parameters).

    Several checkpoints (e.g. a run's epoch-end ``last.pt`` copies) are averaged (``average_weights``): the copy
    holds their mean weights, the last one's other entries, and ``averaged_from`` (each file's name and step).
    Their networks (config section ``vo``) must be the same; CheckpointError names the first that differs."""
    paths = [checkpoint] if isinstance(checkpoint, (str, Path)) else list(checkpoint)
    if not paths:
        raise CheckpointError("vo export: no checkpoint given")
    states = [read_vo_checkpoint(path) for path in paths]
    state = states[-1]
    if len(states) > 1:
        for other, path in zip(states[:-1], paths[:-1]):
            diff = config_differences(other["config"].get("vo", {}), state["config"].get("vo", {}),
                                      saved_name=f"in {path}", current_name=f"in {paths[-1]}")
            if diff:
                raise CheckpointError(f"{path}: cannot average with {paths[-1]}, another network: {diff[0]}")
        names = [str(path) for path in paths]
        state = {**state, "model": average_weights([s["model"] for s in states], names),
                 "averaged_from": [{"path": Path(path).name, "step": int(s["step"])} for path, s in zip(paths, states)]}
    # what is shipped must load: the network its config describes takes every weight, by name and shape
    load_weights(VOModel.from_config(checkpoint_config(state, paths[-1])), state["model"], paths[-1], "VO model")
    return save_weights_only(out, state, fp16)


INIT_IGNORES = ("derotate", "refine", "refine_noise_m", "refine_noise_rad")
"""``config.vo`` fields a run may change from its ``--init`` checkpoint: they change what the network sees, not
its weights (a plain VO seeds a derotating fine-tune), or (``refine``) add a refining pass that a plain VO's
weights seed (``refine_init_weights``)."""


def refine_init_weights(weights: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A refining model's state dict from a plain VO's ``weights``: they become the frozen first pass
    (``base.*``) and seed the refining pass, whose last Linear layer is zeroed, so the refined model starts out
    predicting exactly the first pass's estimate (``compose_egomotion`` with a zero residual)."""
    last = max(int(name.split(".")[1]) for name in weights if name.startswith("fc."))
    head = {name: (torch.zeros_like(value) if name.startswith(f"fc.{last}.") else value.clone())
            for name, value in weights.items()}
    return {**head, **{f"base.{name}": value for name, value in weights.items()}}


def resume_ignores() -> list[str]:
    """Dotted config names a VO resume may change: the ``RESUMABLE_FIELDS`` of ``vo_train`` and ``OTHER_STAGES``."""
    return [f"vo_train.{name}" for name in RESUMABLE_FIELDS] + list(OTHER_STAGES)


def _scalars(prefix: str, metrics: Mapping[str, Any]) -> Iterator[tuple[str, float]]:
    """Flat (tag, value) pairs of an ``evaluate_vo`` dict for TensorBoard."""
    for key, value in metrics.items():
        if isinstance(value, Mapping):
            yield from _scalars(f"{prefix}/{key}", value)
        elif isinstance(value, float) and key != "count":
            yield f"{prefix}/{key}", value


# ----------------------------------------------------------------------------------------------------------------
# Training


@dataclass
class _Progress:
    """Where a VO run stands; every field is saved in its checkpoints and restored on resume."""

    epoch: int = 0
    batches_done: int = 0
    """Batches of ``epoch`` already trained on."""
    step: int = 0
    best_val_loss: float = math.inf
    best_epoch: int | None = None
    epochs_since_best: int = 0
    stopped_early: bool = False
    history: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> _Progress:
        return cls(state["epoch"], state["batches_done"], state["step"], state["best_val_loss"], state["best_epoch"],
                   state["epochs_since_best"], state["stopped_early"], list(state["history"]))


@dataclass
class _Run:
    """One VO training run's objects: the model (and its DDP wrapper), optimizer, augmentation generator, progress,
    logs and where it writes."""

    config: Config
    info: DistInfo
    model: VOModel
    ddp_model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    aug_rng: torch.Generator
    progress: _Progress
    run_log: RunLog
    stop: StopRequest
    last_path: Path
    best_path: Path
    extra: dict[str, Any]
    """Further checkpoint entries: train_pairs, init, init_families (fixed for the run) and error_model (the last
    validation's, ``mapless.vo.error_model``)."""
    provenance_stages: tuple[list[dict[str, Any]], dict[str, Any]] = ([], {})
    """(earlier stages, this run's stage) of the checkpoints' ``provenance`` (``mapless.provenance``)."""

    def snapshot(self) -> dict[str, Any]:
        """The checkpoint of this moment; a collective under DDP (every rank's RNG states go to rank 0)."""
        p = self.progress
        return {"format": CHECKPOINT_FORMAT, "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "config": self.config.to_dict(), "epoch": p.epoch, "batches_done": p.batches_done, "step": p.step,
                "best_val_loss": p.best_val_loss, "best_epoch": p.best_epoch,
                "epochs_since_best": p.epochs_since_best, "stopped_early": p.stopped_early, "history": p.history,
                "rng": all_rng_states(self.info.world_size, {"augment": self.aug_rng}),
                "world_size": self.info.world_size, "seed": self.config.vo_train.seed, **self.extra,
                "provenance": provenance(*self.provenance_stages, p.step)}

    def save(self, *paths: Path) -> None:
        """Write this moment's checkpoint to ``paths`` (rank 0 only; every rank takes part in the snapshot)."""
        ckpt = self.snapshot()
        bad = nonfinite_weights(ckpt["model"])
        if bad:  # identical on every rank (DDP averages the gradients), so every rank stops here
            raise DivergedError(f"vo train: {len(bad)} weight tensors became NaN or infinite by step "
                                f"{self.progress.step} (lr {self.config.vo_train.lr:g}); not saved, "
                                f"{self.last_path} keeps the last good checkpoint")
        if self.info.is_main:
            for path in paths:
                save_checkpoint(path, ckpt)


def _start_run(config: Config, train_data: Any, out_dir: Path, info: DistInfo, *, resume: bool,
               init: str | Path | None) -> tuple[_Run, dict[str, Any] | None, dict[str, Any]]:
    """Build (or restore from ``out_dir/last.pt``) the run; returns it, the RNG state the resumed epoch restores
    once its batches are set up (None if there is none to restore exactly), and the ``start`` / ``resume`` log
    event's fields. Every check runs before anything is written."""
    tc = config.vo_train
    last_path, best_path = out_dir / "last.pt", out_dir / "best.pt"
    state, init_state = resume_or_start(last_path, read_vo_checkpoint, config.to_dict(), resume_ignores(),
                                        resume=resume, init=init, init_section="vo", init_what="VO model",
                                        error=CheckpointError, init_ignore=INIT_IGNORES)
    if config.vo.refine and state is None and init_state is None:
        raise CheckpointError(f"{out_dir}: a refining VO run (vo.refine) starts from its first pass's checkpoint: "
                              "give it as --init")
    # Seeds: the global RNGs (model init, dropout, data code) and the augmentation generator get seed + rank;
    # shuffling (epoch_indices) uses tc.seed on every rank.
    seed_everything(tc.seed + info.rank)
    aug_rng = torch.Generator().manual_seed(tc.seed + info.rank)
    model = VOModel.from_config(config).to(info.device)
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=tc.lr)
    progress, pending_rng, lr_change = _Progress(), None, {}
    if init_state is not None:
        weights, init_vo = init_state["model"], init_state["config"].get("vo", {})
        if config.vo.refine and not init_vo.get("refine", False):
            if bool(init_vo.get("derotate", False)) != config.vo.derotate:
                raise CheckpointError(f"{init}: the refining run's first pass is this network, trained with "
                                      f"vo.derotate={init_vo.get('derotate', False)}; run with the same (vo train "
                                      "--derotate or --no-derotate)")
            weights = refine_init_weights(weights)
        elif init_vo.get("refine", False) and not config.vo.refine:
            raise CheckpointError(f"{init}: a refining VO (vo.refine) seeds only a refining run: add --refine")
        load_weights(model, weights, init, "VO model")
    if state is not None:
        load_weights(model, state["model"], last_path, "VO model")
        load_optimizer(optimizer, state, last_path)
        lr_change = {"lr_from": optimizer.param_groups[0]["lr"], "lr": tc.lr}
        for group in optimizer.param_groups:  # the resuming config's rate wins (RESUMABLE_FIELDS)
            group["lr"] = tc.lr
        progress = _Progress.from_state(state)
        if state["world_size"] == info.world_size:
            pending_rng = state["rng"][info.rank]
    init_families = (state.get("init_families") if state is not None else
                     list(init_state["config"].get("vo_data", {}).get("families", [])) or None
                     if init_state is not None else None)
    extra = {"train_pairs": getattr(train_data, "total_pairs", None)
             or (len(train_data) if is_map_style(train_data) else None),
             "init": (state.get("init") if state is not None else None) or (Path(init).name if init is not None
                                                                             else None),
             "init_families": init_families,
             "error_model": state.get("error_model") if state is not None else None}
    ddp_model = (DistributedDataParallel(model, device_ids=[info.device.index] if info.device.type == "cuda" else None)
                 if info.world_size > 1 else model)
    # Logs (rank 0 only): JSON lines appended on resume; TensorBoard drops events past the resumed step.
    if info.is_main and state is None:
        best_path.unlink(missing_ok=True)
    run_log = RunLog(out_dir, append=state is not None, purge_step=progress.step, enabled=info.is_main,
                     purge_key="step")
    run = _Run(config, info, model, ddp_model, optimizer, aug_rng, progress, run_log, StopRequest(), last_path,
               best_path, extra, _provenance_stages(config, train_data, state, init, init_state, extra))
    event = {"event": "resume" if state is not None else "start", "exact": state is None or pending_rng is not None,
             **lr_change}
    return run, pending_rng, event


def _provenance_stages(config: Config, train_data: Any, state: dict[str, Any] | None, init: str | Path | None,
                       init_state: dict[str, Any] | None,
                       extra: dict[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(earlier stages, this run's stage): a resumed run keeps its checkpoint's; a new one takes its init's stages
    and describes itself (data: families, split, pairs and the collection's seed)."""
    saved = stages_of(state)
    if saved:
        return saved[:-1], saved[-1]
    manifest = getattr(train_data, "manifest", None)
    data = {"families": list(config.vo_data.families), "split": "train", "pairs": extra["train_pairs"],
            "collection_seed": manifest.get("seed") if isinstance(manifest, dict) else None}
    vo = config.vo
    options = {"lr": config.vo_train.lr, "epochs": config.vo_train.epochs, "encoder": vo.encoder,
               "derotate": vo.derotate, "refine": vo.refine, "bf16": config.vo_train.bf16}
    current = stage("vo train", preset=config.name, seed=config.vo_train.seed, data=data,
                    init=init_reference(init, init_state), options=options)
    return stages_of(init_state) if state is None else [], current


def cpu_has_native_bf16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (AVX512-BF16 or AMX-BF16); elsewhere (e.g. AVX2 only) oneDNN
    emulates it and a bf16 autocast step is many times slower than float32. True when torch cannot tell."""
    probes = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    if any(probe is None for probe in probes):
        return True
    return any(probe() for probe in probes)


def egomotion_loss(pred: torch.Tensor, target: torch.Tensor, rotation_weight: float = 1.0) -> torch.Tensor:
    """The training objective on (B, 4) ``(dx, dy, dz, dyaw)``: the MSE over the four outputs with the dyaw
    squared error weighted by ``rotation_weight`` (``VOTrainConfig.rotation_weight``); 1 is ``F.mse_loss``
    itself (the paper's plain MSE, the same bits)."""
    if rotation_weight == 1.0:
        return F.mse_loss(pred, target)
    weights = torch.ones(pred.shape[-1], dtype=pred.dtype, device=pred.device)
    weights[-1] = rotation_weight
    return ((pred - target).square() * weights).mean()


def _synced(batches: Iterator, world_size: int, device: torch.device) -> Iterator:
    """Yield batches while every rank still has one (iterable shards may differ in length; DDP needs lockstep)."""
    for batch in batches if world_size == 1 else itertools.chain(batches, [None]):
        if world_size > 1:
            flag = torch.tensor([batch is not None], dtype=torch.int32, device=device)
            dist.all_reduce(flag, op=dist.ReduceOp.MIN)
            if not flag.item():
                return
        yield batch


def _train_epoch(run: _Run, train_data: Any, max_steps: int | None, bar: tqdm,
                 pending_rng: dict[str, Any] | None) -> tuple[bool, bool, int | None]:
    """Train ``run``'s current epoch from its ``batches_done`` on: augment -> MSE -> Adam step -> log -> checkpoint.
    Returns (interrupted by ``max_steps`` or a stop signal, signalled, the epoch's batch count or None)."""
    config, tc, p, info = run.config, run.config.vo_train, run.progress, run.info
    world, device = info.world_size, info.device
    collate = partial(collate_pairs, modalities=config.vo.modalities,
                      size=(config.vo.input_height, config.vo.input_width))
    run.ddp_model.train()
    batches, n_batches = epoch_batches(train_data, tc, collate, p.epoch, p.batches_done, info.rank, world)
    if pending_rng is not None:
        set_rng_state(pending_rng, {"augment": run.aug_rng})
    bar.reset(total=n_batches)
    bar.update(p.batches_done)
    bar.set_description(f"vo epoch {p.epoch}")
    running_loss, running_steps, running_time = torch.zeros((), device=device), 0, time.perf_counter()
    signalled = False
    for pair, action, egomotion in _synced(batches, world if not is_map_style(train_data) else 1, device):
        pair, action, egomotion = pair.to(device), action.to(device), egomotion.to(device)
        aug = random_augment(PairBatch(*split_pair(pair), action + MOVE_FORWARD, egomotion), run.aug_rng,
                             tc.flip_p, tc.swap_p)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=tc.bf16):
            pred = run.ddp_model(torch.cat([aug.frames_t, aug.frames_t1], dim=1), vo_action(aug.action))
        loss = egomotion_loss(pred.float(), aug.egomotion, tc.rotation_weight)
        if world == 1 and not bool(torch.isfinite(loss.detach())):  # (with ranks: the weights' check in save)
            raise DivergedError(f"vo train: the loss is {float(loss.detach()):g} at step {p.step + 1} (lr {tc.lr:g});"
                                f" stopped before that update, {run.last_path} keeps the last checkpoint")
        run.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        run.optimizer.step()
        p.step += 1
        p.batches_done += 1
        running_loss += loss.detach()
        running_steps += 1
        bar.update()
        if p.step % tc.log_every == 0:
            mean_loss = mean_over_ranks(running_loss / running_steps, world)
            rate = running_steps * tc.batch_size * world / (time.perf_counter() - running_time)
            run.run_log.event("train", step=p.step, epoch=p.epoch, loss=mean_loss, pairs_per_s=rate)
            run.run_log.scalar("train/loss", mean_loss, p.step)
            run.run_log.scalar("train/pairs_per_s", rate, p.step)
            bar.set_postfix(loss=f"{mean_loss:.4g}")
            running_loss, running_steps, running_time = torch.zeros((), device=device), 0, time.perf_counter()
        signalled = run.stop.requested(world, device)
        if p.step % tc.checkpoint_every == 0 or p.step == max_steps or signalled:
            run.save(run.last_path)
        if signalled or (max_steps is not None and p.step >= max_steps):
            return True, signalled, n_batches
    return False, signalled, n_batches


def _measured_on(run: _Run, metrics: Mapping[str, Any]) -> dict[str, Any]:
    return {"split": "val", "pairs": metrics["count"], "families": list(run.config.vo_data.families),
            "step": run.progress.step, "by": "vo train"}


def _complete_error_models(run: _Run, val_data: Any) -> None:
    """Once training ends: ``best.pt`` and ``last.pt`` get the error model of their own weights, measured on the val
    pairs with and without TTA (a validation without ``val_tta`` measured only the latter, and ``best.pt`` holds
    the model of its epoch, not the last one). Rank 0 alone, on every val pair (the files are its own)."""
    if not run.info.is_main:
        return
    kwargs = {**_eval_kwargs(run.config.vo_train), "distributed": False}
    measured: dict[str, dict[str, Any]] = {}  # by model_sha256: best.pt and last.pt often hold the same weights
    for path in (run.best_path, run.last_path):
        if not path.exists():
            continue
        state = read_vo_checkpoint(path)
        stored = state.get("error_model")
        if stored is not None and stored.get("tta") is not None:
            continue
        digest = state["model_sha256"]
        if digest not in measured:
            model = VOModel.from_config(run.config).to(run.info.device)
            load_weights(model, state["model"], path, "VO model")
            plain = evaluate_vo(model, val_data, tta=False, **kwargs)
            ensembled = evaluate_vo(model, val_data, tta=True, **kwargs)
            measured[digest] = error_model.from_metrics(plain, ensembled,
                                                        {**_measured_on(run, plain), "step": state["step"]})
        state["error_model"] = measured[digest]
        save_checkpoint(path, state)


def _eval_kwargs(tc: Any) -> dict[str, Any]:
    """``evaluate_vo``'s settings of a run: its batch, loader workers and loss weighting."""
    return {"batch_size": tc.batch_size, "num_workers": tc.num_workers, "rotation_weight": tc.rotation_weight}


def _validate_epoch(run: _Run, val_data: Any) -> None:
    """Validate the finished epoch, keep the best checkpoint, count towards early stopping, checkpoint."""
    tc, p = run.config.vo_train, run.progress
    kwargs = _eval_kwargs(tc)
    metrics = evaluate_vo(run.model, val_data, tta=False, **kwargs)
    if tc.val_tta:
        metrics["tta"] = evaluate_vo(run.model, val_data, tta=True, **kwargs)
    improved = metrics["loss"] < p.best_val_loss - tc.min_delta
    if improved:
        p.best_val_loss, p.best_epoch, p.epochs_since_best = metrics["loss"], p.epoch, 0
    else:
        p.epochs_since_best += 1
    p.stopped_early = p.epochs_since_best >= tc.patience
    p.history.append({"epoch": p.epoch, "step": p.step, "val": metrics, "best": improved})
    run.extra["error_model"] = error_model.from_metrics(metrics, metrics.get("tta"), _measured_on(run, metrics))
    run.run_log.event("val", step=p.step, epoch=p.epoch, best=improved, best_epoch=p.best_epoch, **metrics)
    for tag, value in _scalars("val", metrics):
        run.run_log.scalar(tag, value, p.step)
    p.epoch += 1
    p.batches_done = 0
    run.save(*((run.best_path, run.last_path) if improved else (run.last_path,)))
    if p.stopped_early:
        run.run_log.event("early_stop", step=p.step, epoch=p.epoch - 1, best_epoch=p.best_epoch,
                          best_val_loss=p.best_val_loss)


def train(
    config: Config,
    train_data: Any,
    val_data: Any,
    out_dir: str | Path,
    *,
    epochs: int | None = None,
    resume: bool = True,
    seed: int | None = None,
    max_steps: int | None = None,
    device: str | torch.device | None = None,
    progress: bool = True,
    init: str | Path | None = None,
) -> dict[str, Any]:
    """Train ``VOModel(config.vo)`` with ``config.vo_train`` on ``train_data``, validating on ``val_data`` after
    every epoch; returns a summary dict (JSON-serialisable).

    ``epochs`` and ``seed`` override ``config.vo_train`` (the checkpoint records the config that ran). ``resume``
    continues ``out_dir/last.pt`` if it exists (weights, Adam, step, epoch, batches consumed, best metric, patience
    counter, RNG states); its config must equal ``config`` apart from ``RESUMABLE_FIELDS``, else CheckpointError
    names the file and leaves it untouched. ``resume=False`` starts afresh and overwrites the directory's
    checkpoints and ``log.jsonl``. ``max_steps`` stops after that many optimizer steps in total (counting those
    before a resume), writing ``last.pt`` first: an interruption a later call resumes exactly (when the step is an
    epoch's last batch, of data of known length, that epoch is validated first, as in the uninterrupted run). A run
    that stopped early or finished its epochs returns at once on resume.
    ``init``: a VO checkpoint whose weights start a fresh run (fine-tuning, e.g. on another house family; its
    model config must equal ``config.vo``); recorded in the checkpoints with the house families it was trained on
    (``init_families``, for Table 2), ignored when resuming.

    Summary: ``step``, ``epochs_completed``, ``best_epoch`` (0-based, None before a validation), ``best_val_loss``,
    ``stopped_early``, ``interrupted`` (max_steps reached or a stop signal), ``signal`` (the SIGINT / SIGTERM that
    stopped it after checkpointing, see ``StopRequest``, else None), ``val`` (last validation metrics), ``history``
    (one entry per epoch), ``last_checkpoint``, ``best_checkpoint``, ``seed``, ``world_size``, ``config``.
    """
    overrides = {"epochs": epochs, "seed": seed}
    config = replace(config, vo_train=replace(config.vo_train, **{k: v for k, v in overrides.items() if v is not None}))
    tc, out_dir = config.vo_train, Path(out_dir)
    info, owns_group = setup_distributed(device)
    if tc.bf16 and info.device.type == "cpu" and not cpu_has_native_bf16():
        warnings.warn("vo train: bf16 autocast on a CPU without AVX512-BF16 or AMX (this one: "
                      f"{torch.backends.cpu.get_cpu_capability()}) is emulated, ~14x slower per step than float32 on "
                      "a 2-core AVX2 EPYC (measured); train without --bf16 (vo_train.bf16) here", stacklevel=2)
    run = None
    try:
        run, pending_rng, start = _start_run(config, train_data, out_dir, info, resume=resume, init=init)
        p = run.progress
        run.run_log.event(start.pop("event"), step=p.step, epoch=p.epoch, batches_done=p.batches_done,
                          world_size=info.world_size, seed=tc.seed, **start, config=config.to_dict())
        interrupted = max_steps is not None and p.step >= max_steps
        run.stop.install()
        bar = tqdm(file=sys.stderr, disable=not (info.is_main and progress), unit="step", dynamic_ncols=True)
        while p.epoch < tc.epochs and not p.stopped_early and not interrupted:
            interrupted, signalled, n_batches = _train_epoch(run, train_data, max_steps, bar, pending_rng)
            pending_rng = None
            if interrupted and (signalled or n_batches is None or p.batches_done < n_batches):
                break  # mid-epoch; max_steps on an epoch's last batch still validates that epoch
            _validate_epoch(run, val_data)
        bar.close()
        if not interrupted and (p.epoch >= tc.epochs or p.stopped_early):
            _complete_error_models(run, val_data)
        summary = {
            "step": p.step, "epochs_completed": p.epoch, "best_epoch": p.best_epoch,
            "best_val_loss": p.best_val_loss if math.isfinite(p.best_val_loss) else None,
            "stopped_early": p.stopped_early, "interrupted": interrupted, "signal": run.stop.signal_name,
            "val": p.history[-1]["val"] if p.history else None, "history": p.history,
            "last_checkpoint": str(run.last_path) if info.is_main and run.last_path.exists() else None,
            "best_checkpoint": str(run.best_path) if info.is_main and run.best_path.exists() else None,
            "seed": tc.seed, "world_size": info.world_size, "config": config.to_dict(),
        }
        run.run_log.event("end", **{k: v for k, v in summary.items() if k not in ("history", "config")})
        return json_safe(summary)
    finally:
        if run is not None:
            run.stop.restore()
            run.run_log.close()
        if owns_group:
            dist.destroy_process_group()
