"""VO training: it learns a synthetic egomotion; an interrupted and resumed run is bitwise the uninterrupted one (map-
style and iterable data); best.pt is the val-loss argmin; early stopping; wrong-config and corrupt checkpoints fail
naming the file and leave it untouched; Table S1's per-action MAE against hand-computed values (with and without
test-time ensembling); two-process gloo DDP gives the full-batch gradient and the single-process step."""

from __future__ import annotations

import copy
import hashlib
import json
import os
import signal
import socket
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import torch.nn.functional as F
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import IterableDataset

from mapless.config import TINY
from mapless.actions import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from mapless.checkpoint import CheckpointError
from mapless.distributed import setup_distributed
from mapless.vo.batching import collate_pairs, epoch_indices
from mapless.vo.metrics import evaluate_vo
from mapless.vo.model import VOModel, load_vo_checkpoint
from mapless.vo.model import read_vo_checkpoint as read_checkpoint
from mapless.vo.train import egomotion_loss, export_vo_weights, train

FAST = replace(
    TINY,
    vo_train=replace(TINY.vo_train, batch_size=8, log_every=2, checkpoint_every=3, flip_p=0.5, swap_p=0.5),
)
"""TINY (dropout 0.2) with batch 8 and both augmentations on, so a resume must restore every RNG stream."""

NO_DROPOUT = replace(
    TINY, vo=replace(TINY.vo, dropout=0.0), vo_train=replace(TINY.vo_train, flip_p=0.0, swap_p=0.0)
)
"""TINY without randomness in the step (GroupNorm, no dropout, no augmentation): DDP must equal one process."""


def _pairs(n: int, seed: int, size: int = 64) -> list[dict]:
    """Pairs whose frame t+1 is frame t rolled by s columns (s in -4..4) of a blocky texture; the egomotion is
    (0.02 s, 0, -0.25 if forward else 0, 0.05 s): consistent with Flip (s -> -s) and, turns having dz 0, Swap."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        rgb = (np.kron(rng.random((8, 8, 3)), np.ones((size // 8, size // 8, 1))) * 255).astype(np.uint8)
        depth = rgb[..., :1].astype(np.float32) / 255.0
        shift, action = int(rng.integers(-4, 5)), int(rng.integers(MOVE_FORWARD, TURN_RIGHT + 1))
        egomotion = np.array([0.02 * shift, 0.0, -0.25 if action == MOVE_FORWARD else 0.0, 0.05 * shift], np.float32)
        out.append(
            dict(rgb_t=rgb, depth_t=depth, rgb_t1=np.roll(rgb, shift, 1), depth_t1=np.roll(depth, shift, 1),
                 action=action, egomotion=egomotion, scene_id=0, episode_id=i)
        )
    return out


class _EpochStream(IterableDataset):
    """An iterable dataset reshuffled per epoch by its own seed (set_epoch), as shard readers are."""

    def __init__(self, samples: list[dict], seed: int) -> None:
        self.samples, self.seed, self.epoch = samples, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self):
        for i in np.random.default_rng((self.seed, self.epoch)).permutation(len(self.samples)):
            yield self.samples[i]


@pytest.fixture
def deterministic():
    previous = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    yield
    torch.use_deterministic_algorithms(previous)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _assert_identical(a, b, where: str = "state") -> None:
    """Bitwise equality of nested checkpoint contents (tensors by torch.equal, dtype included)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), where
        for key in a:
            _assert_identical(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_identical(x, y, f"{where}[{i}]")
    else:
        assert a == b or (a != a and b != b), f"{where}: {a!r} != {b!r}"


def _val_events(out_dir: Path) -> list[dict]:
    lines = [json.loads(line) for line in (out_dir / "log.jsonl").read_text().splitlines()]
    return [e for e in lines if e["event"] == "val"]


# ----------------------------------------------------------------------------------------------------------------


def test_collate_pairs_stacks_in_pair_channels_order_and_maps_actions():
    samples = _pairs(3, seed=0)
    samples[1] = dict(samples[1], depth_t=samples[1]["depth_t"][..., 0], depth_t1=samples[1]["depth_t1"][..., 0])
    pair, action, egomotion = collate_pairs(samples, "rgbd")
    assert pair.shape == (3, 8, 64, 64) and pair.dtype == torch.float32
    s = samples[2]
    assert torch.equal(pair[2, :3], torch.from_numpy(s["rgb_t"]).permute(2, 0, 1).float() / 255.0)
    assert torch.equal(pair[2, 3], torch.from_numpy(s["depth_t"][..., 0]))
    assert torch.equal(pair[2, 4:7], torch.from_numpy(s["rgb_t1"]).permute(2, 0, 1).float() / 255.0)
    assert torch.equal(pair[1, 7], torch.from_numpy(samples[1]["depth_t1"]))
    assert action.tolist() == [x["action"] - 1 for x in samples] and action.dtype == torch.int64
    assert torch.equal(egomotion, torch.from_numpy(np.stack([x["egomotion"] for x in samples])))
    assert collate_pairs(samples, "depth", size=(32, 32))[0].shape == (3, 2, 32, 32)
    with pytest.raises(ValueError, match="'rgb_t'"):
        collate_pairs([{k: v for k, v in s.items() if k != "rgb_t"}], "rgb")
    with pytest.raises(ValueError, match="1..3"):
        collate_pairs([dict(s, action=0)], "rgbd")


def test_epoch_indices_are_disjoint_rank_shards_of_one_seeded_permutation():
    shards = [epoch_indices(10, seed=3, epoch=1, rank=r, world_size=2) for r in (0, 1)]
    assert sorted(shards[0] + shards[1]) == list(range(10))
    assert shards[0] == epoch_indices(10, seed=3, epoch=1, rank=0, world_size=2)
    assert epoch_indices(10, 3, 2, 0, 1) != epoch_indices(10, 3, 1, 0, 1)
    assert sorted(epoch_indices(10, 3, 2, 0, 1)) == list(range(10))


def test_training_for_fifty_steps_learns_the_shift(tmp_path):
    config = replace(TINY, vo_train=replace(TINY.vo_train, batch_size=16, lr=3e-4, log_every=10))
    train_data, val_data = _pairs(160, seed=0), _pairs(64, seed=100)
    torch.manual_seed(config.vo_train.seed)  # train() initialises the same model from this seed
    untrained = evaluate_vo(VOModel(config.vo), val_data)["loss"]
    summary = train(config, train_data, val_data, tmp_path, epochs=5, progress=False)
    assert summary["step"] == 50 and summary["epochs_completed"] == 5 and not summary["stopped_early"]
    targets = np.stack([s["egomotion"] for s in val_data])
    constant_predictor = float(targets.var(axis=0).mean())  # the best MSE of any input-independent prediction
    losses = [h["val"]["loss"] for h in summary["history"]]
    assert losses[-1] < 0.25 * untrained
    assert losses[-1] < 0.9 * constant_predictor, (losses, constant_predictor)
    events = [json.loads(line)["event"] for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert events[0] == "start" and events.count("train") == 5 and events.count("val") == 5 and events[-1] == "end"
    assert any(p.name.startswith("events.out.tfevents") for p in (tmp_path / "tb").iterdir())


@pytest.mark.parametrize("stream", [False, True], ids=["map-style", "iterable"])
@pytest.mark.parametrize("stop_at", [4, 5], ids=["mid-epoch", "epoch-end"])
def test_interrupted_and_resumed_run_is_bitwise_the_uninterrupted_one(tmp_path, deterministic, stream, stop_at):
    """40 pairs / batch 8 = 5 steps per epoch, 2 epochs; checkpoint_every 3 makes the resume point (step 4 or 5)
    differ from the last periodic checkpoint. Step 5 ends epoch 0: map-style data (known length) validates it before
    stopping, a stream (length unknown) stops before its validation and the resume runs it."""
    samples, val_data = _pairs(40, seed=1), _pairs(12, seed=2)
    data = (lambda: _EpochStream(samples, seed=7)) if stream else (lambda: samples)
    whole = train(FAST, data(), val_data, tmp_path / "whole", epochs=2, progress=False)
    first = train(FAST, data(), val_data, tmp_path / "split", epochs=2, max_steps=stop_at, progress=False)
    assert first["interrupted"] and first["step"] == stop_at
    assert len(first["history"]) == (1 if stop_at == 5 and not stream else 0)
    resumed = train(FAST, data(), val_data, tmp_path / "split", epochs=2, progress=False)
    assert resumed["step"] == whole["step"] == 10 and not resumed["interrupted"]
    for name in ("last.pt", "best.pt"):
        _assert_identical(read_checkpoint(tmp_path / "whole" / name), read_checkpoint(tmp_path / "split" / name), name)
    assert resumed["history"] == whole["history"]


class _ShiftingVal(IterableDataset):
    """Validation pairs whose dz target moves by ``offsets[k]`` metres on the k-th pass: a val-loss curve chosen by
    the test (the offsets dwarf the model's error), so its argmin is known in advance."""

    def __init__(self, samples: list[dict], offsets: list[float], passes: int = 0) -> None:
        self.samples, self.offsets, self.passes = samples, offsets, passes

    def __iter__(self):
        offset = np.array([0.0, 0.0, self.offsets[self.passes], 0.0], np.float32)
        self.passes += 1
        for s in self.samples:
            yield dict(s, egomotion=s["egomotion"] + offset)


def test_best_checkpoint_is_the_argmin_of_the_validation_loss(tmp_path):
    offsets = [3.0, 1.0, 2.0, 0.5, 4.0, 5.0]  # val loss about offset^2 / 4: lowest after epoch 3, not the last
    samples = _pairs(8, seed=4)
    config = replace(FAST, vo_train=replace(FAST.vo_train, patience=10))
    # after the 6 validations, the error models of best.pt and last.pt take 4 passes (with and without TTA)
    summary = train(config, _pairs(16, seed=3), _ShiftingVal(samples, offsets + [1.0] * 4), tmp_path, epochs=6,
                    progress=False)
    losses = [e["loss"] for e in _val_events(tmp_path)]
    assert len(losses) == 6 and int(np.argmin(losses)) == 3 == summary["best_epoch"]
    assert summary["best_val_loss"] == min(losses)
    best = read_checkpoint(tmp_path / "best.pt")
    assert best["epoch"] == 4 and best["step"] == 4 * 2 and best["best_epoch"] == 3
    model, _ = load_vo_checkpoint(tmp_path / "best.pt")
    again = evaluate_vo(model, _ShiftingVal(samples, offsets, passes=3), batch_size=8)["loss"]
    assert again == pytest.approx(losses[3], rel=1e-9, abs=0)  # best.pt holds the weights validated at epoch 3
    assert read_checkpoint(tmp_path / "last.pt")["step"] == 6 * 2


def test_early_stopping_after_patience_epochs_without_improvement(tmp_path):
    config = replace(FAST, vo_train=replace(FAST.vo_train, lr=0.0, patience=2))  # lr 0: val loss never improves
    data, val_data = _pairs(16, seed=5), _pairs(8, seed=6)
    summary = train(config, data, val_data, tmp_path, epochs=10, progress=False)
    assert summary["stopped_early"] and summary["epochs_completed"] == 3 and summary["best_epoch"] == 0
    assert summary["step"] == 3 * 2
    assert [json.loads(line)["event"] for line in (tmp_path / "log.jsonl").read_text().splitlines()][-2:] == [
        "early_stop", "end"]
    again = train(config, data, val_data, tmp_path, epochs=10, progress=False)  # a finished run stays finished
    assert again["step"] == 6 and again["stopped_early"] and again["history"] == summary["history"]


def test_resume_with_another_config_fails_naming_the_file_and_keeps_it(tmp_path):
    data, val_data = _pairs(16, seed=7), _pairs(8, seed=8)
    train(FAST, data, val_data, tmp_path, epochs=1, progress=False)
    last = tmp_path / "last.pt"
    before = _digest(last)
    other_model = replace(FAST, vo=replace(FAST.vo, fc_width=32))
    with pytest.raises(CheckpointError, match="vo.fc_width") as err:
        train(other_model, data, val_data, tmp_path, epochs=2, progress=False)
    assert str(last) in str(err.value)
    with pytest.raises(CheckpointError, match=r"name: 'tiny' in the checkpoint, 'cpu' now"):
        train(replace(FAST, name="cpu"), data, val_data, tmp_path, epochs=2, progress=False)
    with pytest.raises(CheckpointError, match="vo_train.flip_p"):
        train(replace(FAST, vo_train=replace(FAST.vo_train, flip_p=0.25)), data, val_data, tmp_path, epochs=2,
              progress=False)
    assert _digest(last) == before and not list(tmp_path.glob(".mapless-tmp-*"))
    more = train(FAST, data, val_data, tmp_path, epochs=2, progress=False)  # epochs is a resumable field
    assert more["step"] == 4 and more["epochs_completed"] == 2


def test_resume_with_a_lower_learning_rate_applies_it_and_logs_the_change(tmp_path):
    data, val_data = _pairs(16, seed=7), _pairs(8, seed=8)
    train(FAST, data, val_data, tmp_path, epochs=1, progress=False)
    before = read_checkpoint(tmp_path / "last.pt")
    frozen = replace(FAST, vo_train=replace(FAST.vo_train, lr=0.0))  # Adam with rate 0 leaves every weight as it is
    more = train(frozen, data, val_data, tmp_path, epochs=2, progress=False)
    after = read_checkpoint(tmp_path / "last.pt")
    assert more["step"] == 4 and after["config"]["vo_train"]["lr"] == 0.0
    assert all(group["lr"] == 0.0 for group in after["optimizer"]["param_groups"])
    assert after["optimizer"]["state"], "the Adam moments carried over"
    for name, value in before["model"].items():
        assert torch.equal(after["model"][name], value), name
    events = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    resume = next(e for e in events if e["event"] == "resume")
    assert resume["lr_from"] == FAST.vo_train.lr and resume["lr"] == 0.0


class _Evil:
    """Pickles to a call that creates ``marker``: what weights_only loading must refuse to run."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_corrupt_or_unsafe_checkpoints_fail_naming_the_file(tmp_path):
    data, val_data = _pairs(16, seed=9), _pairs(8, seed=10)
    run = tmp_path / "run"
    train(FAST, data, val_data, run, epochs=1, progress=False)
    last = run / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])  # a torn write (what os.replace prevents)
    before = _digest(last)
    with pytest.raises(CheckpointError, match="corrupt or truncated") as err:
        train(FAST, data, val_data, run, epochs=2, progress=False)
    assert str(last) in str(err.value) and _digest(last) == before

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "mapless.vo.checkpoint/1", "model": _Evil(marker)}, evil)
    with pytest.raises(CheckpointError, match="pickled objects or code") as err:
        load_vo_checkpoint(evil)
    assert str(evil) in str(err.value) and not marker.exists()

    cases = {"empty.pt": b"", "text.pt": b"not a checkpoint at all"}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(CheckpointError, match=name):
            load_vo_checkpoint(tmp_path / name)
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="foreign.pt: not a mapless VO checkpoint"):
        load_vo_checkpoint(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="missing.pt: cannot read"):
        load_vo_checkpoint(tmp_path / "missing.pt")


def test_egomotion_loss_weights_only_the_yaw_term():
    pred = torch.tensor([[0.1, 0.0, -0.2, 0.03], [0.0, 0.01, -0.25, -0.5]])
    target = torch.tensor([[0.0, 0.0, -0.25, 0.0], [0.02, 0.0, -0.25, -0.48]])
    assert torch.equal(egomotion_loss(pred, target), F.mse_loss(pred, target))  # 1: the paper's MSE, same bits
    by_hand = ((0.01 + 0.0025 + 4 * 0.0009) + (0.0004 + 0.0001 + 4 * 0.0004)) / 8
    assert egomotion_loss(pred, target, 4.0).item() == pytest.approx(by_hand, rel=1e-6)
    with pytest.raises(ValueError, match="rotation_weight=0.0"):
        replace(FAST.vo_train, rotation_weight=0.0)


def test_a_weighted_run_validates_and_keeps_its_best_on_the_weighted_loss(tmp_path):
    val_data = _pairs(8, seed=12)
    config = replace(FAST, vo_train=replace(FAST.vo_train, rotation_weight=8.0))
    summary = train(config, _pairs(16, seed=11), val_data, tmp_path, epochs=1, seed=5, progress=False)
    model, saved = load_vo_checkpoint(tmp_path / "last.pt")
    assert saved.vo_train.rotation_weight == 8.0
    weighted, plain = (evaluate_vo(model, val_data, rotation_weight=w)["loss"] for w in (8.0, 1.0))
    assert summary["val"]["loss"] == pytest.approx(weighted, rel=1e-9, abs=0) and weighted > plain


def test_bf16_on_a_cpu_that_emulates_it_warns_and_still_trains(tmp_path, monkeypatch):
    import warnings

    import mapless.vo.train as vo_train

    config = replace(FAST, vo_train=replace(FAST.vo_train, bf16=True))
    monkeypatch.setattr(vo_train, "cpu_has_native_bf16", lambda: False)
    with pytest.warns(UserWarning, match="bf16 autocast on a CPU without AVX512-BF16 or AMX"):
        summary = train(config, _pairs(4, seed=11), _pairs(2, seed=12), tmp_path / "a", epochs=1, progress=False)
    assert summary["epochs_completed"] == 1
    monkeypatch.setattr(vo_train, "cpu_has_native_bf16", lambda: True)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*bf16.*")
        train(config, _pairs(4, seed=11), _pairs(2, seed=12), tmp_path / "b", epochs=1, progress=False)


def test_load_vo_checkpoint_returns_the_trained_model_and_config(tmp_path):
    val_data = _pairs(8, seed=12)
    summary = train(FAST, _pairs(16, seed=11), val_data, tmp_path, epochs=1, seed=5, progress=False)
    model, config = load_vo_checkpoint(tmp_path / "last.pt")
    assert not model.training and config == replace(FAST, vo_train=replace(FAST.vo_train, seed=5, epochs=1))
    assert evaluate_vo(model, val_data)["loss"] == pytest.approx(summary["val"]["loss"], rel=1e-9, abs=0)



def test_exported_weights_load_as_the_same_model_and_are_smaller(tmp_path):
    train(FAST, _pairs(16, seed=11), _pairs(8, seed=12), tmp_path, epochs=1, progress=False)
    small = export_vo_weights(tmp_path / "last.pt", tmp_path / "ship" / "vo.pt")
    full, config = load_vo_checkpoint(tmp_path / "last.pt")
    shipped, shipped_config = load_vo_checkpoint(small)
    assert shipped_config == config and small.stat().st_size < (tmp_path / "last.pt").stat().st_size
    for p, q in zip(full.state_dict().values(), shipped.state_dict().values()):
        assert torch.equal(p, q)


def test_fp16_export_halves_the_weights_and_predicts_within_half_precision(tmp_path):
    train(FAST, _pairs(16, seed=11), _pairs(8, seed=12), tmp_path, epochs=1, progress=False)
    fp32 = export_vo_weights(tmp_path / "last.pt", tmp_path / "fp32.pt")
    fp16 = export_vo_weights(tmp_path / "last.pt", tmp_path / "fp16.pt", fp16=True)
    assert all(v.dtype != torch.float32 for v in read_checkpoint(fp16)["model"].values())
    assert fp16.stat().st_size < 0.6 * fp32.stat().st_size
    full, _ = load_vo_checkpoint(fp32)
    half, _ = load_vo_checkpoint(fp16)
    assert all(p.dtype == torch.float32 for p in half.parameters())
    pair, action, _ = collate_pairs(_pairs(4, seed=3), FAST.vo.modalities, (FAST.vo.input_height, FAST.vo.input_width))
    with torch.no_grad():
        want, got = full(pair, action), half(pair, action)
    assert not torch.equal(want, got)
    torch.testing.assert_close(got, want, rtol=0, atol=2e-3 * float(want.abs().max()) + 1e-5)


def test_export_of_several_checkpoints_holds_their_mean_weights_and_refuses_another_network(tmp_path):
    train(FAST, _pairs(16, seed=11), _pairs(8, seed=12), tmp_path / "a", epochs=1, progress=False)
    train(FAST, _pairs(16, seed=13), _pairs(8, seed=12), tmp_path / "b", epochs=1, seed=1, progress=False)
    paths = [tmp_path / "a" / "last.pt", tmp_path / "b" / "last.pt"]
    mean = export_vo_weights(paths, tmp_path / "mean.pt")
    a, b, got = (read_checkpoint(p)["model"] for p in (*paths, mean))
    assert not torch.equal(a["fc.0.weight"], b["fc.0.weight"])
    for key in a:
        assert got[key].dtype == a[key].dtype
        torch.testing.assert_close(got[key], (a[key] + b[key]) / 2, rtol=0, atol=1e-7)
    state = read_checkpoint(mean)
    assert state["averaged_from"] == [{"path": "last.pt", "step": 2}, {"path": "last.pt", "step": 2}]
    assert state["step"] == 2 and state["optimizer"] == {}
    load_vo_checkpoint(mean)  # loads as an ordinary shipped VO

    wider = replace(FAST, vo=replace(FAST.vo, fc_width=FAST.vo.fc_width * 2))
    train(wider, _pairs(16, seed=11), _pairs(8, seed=12), tmp_path / "c", epochs=1, progress=False)
    with pytest.raises(CheckpointError, match=r"a/last.pt: cannot average with .*c/last.pt, another network: "
                                              r"fc_width"):
        export_vo_weights([paths[0], tmp_path / "c" / "last.pt"], tmp_path / "bad.pt")
    assert not (tmp_path / "bad.pt").exists()


def test_init_starts_from_another_checkpoint_and_is_recorded(tmp_path):
    val_data = _pairs(8, seed=12)
    train(FAST, _pairs(16, seed=11), val_data, tmp_path / "a", epochs=1, progress=False)
    first, _ = load_vo_checkpoint(tmp_path / "a" / "last.pt")
    office = replace(FAST, vo_data=replace(FAST.vo_data, families=("office",)))  # fine-tuning on another family
    summary = train(office, _pairs(16, seed=11), val_data, tmp_path / "b", epochs=1, progress=False,
                    init=tmp_path / "a" / "last.pt", max_steps=1)
    state = read_checkpoint(tmp_path / "b" / "last.pt")
    assert summary["step"] == 1 and state["init"] == "last.pt" and state["train_pairs"] == 16  # a name, not a path
    first_state = read_checkpoint(tmp_path / "a" / "last.pt")
    stages = state["provenance"]["stages"]
    assert [s["kind"] for s in stages] == ["vo train", "vo train"] and stages[-1]["steps"] == 1
    assert stages[-1]["init"] == {"file": "last.pt", "model_sha256": first_state["model_sha256"]}
    assert stages[0] == first_state["provenance"]["stages"][0] and stages[0]["init"] is None
    assert stages[-1]["data"]["families"] == ["office"] and stages[-1]["data"]["pairs"] == 16
    assert str(tmp_path) not in json.dumps(state["provenance"])  # no path of this machine
    assert state["init_families"] == list(FAST.vo_data.families) == ["apartment"]
    assert list(state["config"]["vo_data"]["families"]) == ["office"] and read_checkpoint(tmp_path / "a" / "last.pt")[
        "init_families"] is None
    tuned, _ = load_vo_checkpoint(tmp_path / "b" / "last.pt")
    # One Adam step of lr 1e-4 from the init weights: every weight within ~lr of them.
    for p, q in zip(first.parameters(), tuned.parameters()):
        assert torch.allclose(p, q, rtol=0, atol=2e-4)
    resumed = train(office, _pairs(16, seed=11), val_data, tmp_path / "b", epochs=1, progress=False, max_steps=2)
    assert resumed["step"] == 2 and read_checkpoint(tmp_path / "b" / "last.pt")["init_families"] == ["apartment"]
    derotating = replace(FAST, vo=replace(FAST.vo, derotate=True))  # changes no weight: may seed a fine-tune
    summary = train(derotating, _pairs(16, seed=11), val_data, tmp_path / "d", epochs=1, progress=False,
                    init=tmp_path / "a" / "last.pt", max_steps=1)
    assert summary["step"] == 1 and load_vo_checkpoint(tmp_path / "d" / "last.pt")[0].config.derotate
    other = replace(FAST, vo=replace(FAST.vo, embedding="none"))
    with pytest.raises(CheckpointError, match="a/last.pt.*VO model differs"):
        train(other, _pairs(16, seed=11), val_data, tmp_path / "c", epochs=1, progress=False,
              init=tmp_path / "a" / "last.pt")


# ----------------------------------------------------------------------------------------------------------------
# Table S1 metrics


class _TableModel(nn.Module):
    """Predicts a fixed (dx, dy, dz, dyaw) per VO action, whatever the pair."""

    def __init__(self, table: list[list[float]]) -> None:
        super().__init__()
        self.config = TINY.vo
        self.table = nn.Parameter(torch.tensor(table, dtype=torch.float32))

    def forward(self, pair: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        assert pair.shape[1:] == (8, 64, 64)
        return self.table[action]


def _samples(rows: list[tuple[int, list[float]]]) -> list[dict]:
    blank = dict(rgb_t=np.zeros((64, 64, 3), np.uint8), depth_t=np.zeros((64, 64, 1), np.float32))
    blank.update(rgb_t1=blank["rgb_t"], depth_t1=blank["depth_t"])
    return [dict(blank, action=a, egomotion=np.array(e, np.float32)) for a, e in rows]


def test_per_action_mae_is_table_s1_on_hand_computed_values():
    table = [[0.0, 0.0, -0.25, 0.0], [0.0, 0.0, 0.0, 0.5], [0.0, 0.0, 0.0, -0.5]]
    data = _samples([
        (MOVE_FORWARD, [0.01, 0.0, -0.25, 0.0]),    # err (-0.01, 0, 0, 0): |t| 0.01, |r| 0
        (MOVE_FORWARD, [-0.02, 0.0, -0.24, 0.01]),  # err (0.02, 0, -0.01, -0.01): |t| 0.03, |r| 0.01
        (TURN_LEFT, [0.0, 0.0, 0.0, 0.52]),         # err (0, 0, 0, -0.02): |t| 0, |r| 0.02
        (TURN_RIGHT, [0.01, 0.0, 0.0, -0.5]),       # err (-0.01, 0, 0, 0): |t| 0.01, |r| 0
    ])
    m = evaluate_vo(_TableModel(table), data, batch_size=3)
    expected = {"forward": (2.0, 0.5, 2), "left": (0.0, 2.0, 1), "right": (1.0, 0.0, 1), "total": (1.25, 0.75, 4)}
    for name, (t_cm, r_crad, count) in expected.items():
        assert m[name]["translation_cm"] == pytest.approx(t_cm, abs=1e-5), name
        assert m[name]["rotation_crad"] == pytest.approx(r_crad, abs=1e-5), name
        assert m[name]["count"] == count
    assert m["loss"] == pytest.approx((1e-4 + 6e-4 + 4e-4 + 1e-4) / 16, rel=1e-5) and m["count"] == 4
    weighted = evaluate_vo(_TableModel(table), data, batch_size=3, rotation_weight=10.0)
    assert weighted["loss"] == pytest.approx((1e-4 + (5e-4 + 10 * 1e-4) + 10 * 4e-4 + 1e-4) / 16, rel=1e-5)
    assert weighted["forward"] == m["forward"] and weighted["left"] == m["left"]  # the MAEs are unweighted
    pairs = evaluate_vo(_TableModel(table), data, batch_size=3, per_pair=True)["pairs"]
    assert pairs["action"] == [0, 0, 1, 2]  # VO action indices (forward, left, right), in the data's order
    np.testing.assert_allclose(pairs["translation_cm"], [1.0, 3.0, 0.0, 1.0], atol=1e-5)
    np.testing.assert_allclose(pairs["rotation_crad"], [0.0, 1.0, 2.0, 0.0], atol=1e-5)
    only_forward = evaluate_vo(_TableModel(table), data[:2])
    assert only_forward["right"]["count"] == 0 and np.isnan(only_forward["right"]["translation_cm"])
    assert only_forward["total"]["translation_cm"] == pytest.approx(2.0, abs=1e-5)


def test_evaluate_vo_shows_a_bar_of_pairs_on_stderr_only_when_asked(capsys):
    table = [[0.0, 0.0, -0.25, 0.0], [0.0, 0.0, 0.0, 0.5], [0.0, 0.0, 0.0, -0.5]]
    data = _samples([(MOVE_FORWARD, [0.0, 0.0, -0.25, 0.0])] * 5)
    quiet = evaluate_vo(_TableModel(table), data, batch_size=2)
    assert capsys.readouterr().err == ""
    shown = evaluate_vo(_TableModel(table), data, batch_size=2, progress=True)
    captured = capsys.readouterr()
    assert "VO pairs" in captured.err and "5/5" in captured.err and captured.out == ""
    assert shown == quiet


def test_per_action_mae_with_test_time_ensembling():
    """Forward: mean of orig and Flip^-1(flip) = (0, dy, dz, 0) of the forward row. Left: mean of p_L, Flip^-1 of
    p_R, Swap^-1 of p_R and (Flip Swap)^-1 of p_L = (0.01, 0, 0, 0.48); right, by symmetry, (-0.01, 0, 0, -0.48)."""
    table = [[0.04, 0.02, -0.25, 0.06], [0.02, 0.0, 0.01, 0.5], [0.0, 0.01, 0.0, -0.46]]
    data = _samples([
        (MOVE_FORWARD, [0.0, 0.0, -0.25, 0.0]),  # TTA pred (0, 0.02, -0.25, 0): |t| 0.02, |r| 0
        (TURN_LEFT, [0.0, 0.0, 0.0, 0.5]),       # TTA pred (0.01, 0, 0, 0.48): |t| 0.01, |r| 0.02
        (TURN_RIGHT, [0.0, 0.0, 0.0, -0.5]),     # TTA pred (-0.01, 0, 0, -0.48): |t| 0.01, |r| 0.02
    ])
    m = evaluate_vo(_TableModel(table), data, tta=True)
    expected = {"forward": (2.0, 0.0), "left": (1.0, 2.0), "right": (1.0, 2.0), "total": (4.0 / 3, 4.0 / 3)}
    for name, (t_cm, r_crad) in expected.items():
        assert m[name]["translation_cm"] == pytest.approx(t_cm, abs=1e-5), name
        assert m[name]["rotation_crad"] == pytest.approx(r_crad, abs=1e-5), name
    plain = evaluate_vo(_TableModel(table), data, tta=False)
    assert plain["forward"]["translation_cm"] == pytest.approx(100 * (0.04 + 0.02), abs=1e-5)


# ----------------------------------------------------------------------------------------------------------------
# DDP

B = 4
"""Pairs per rank in the DDP test (2B in the single-process reference)."""


def _ddp_worker(rank: int, port: int, out_dir: str) -> None:
    """One of two gloo ranks: DDP gradients of half batches, then train() for one step on 2B pairs."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank),
                      WORLD_SIZE="2")
    torch.set_num_threads(1)
    info, created = setup_distributed("cpu")
    assert created and info.rank == rank and info.world_size == 2
    try:
        torch.manual_seed(0)
        model = VOModel(NO_DROPOUT.vo)
        reference = copy.deepcopy(model)
        pair, action, egomotion = collate_pairs(_pairs(2 * B, seed=20), "rgbd")
        half = slice(rank * B, (rank + 1) * B)
        ddp = DistributedDataParallel(model)
        F.mse_loss(ddp(pair[half], action[half]), egomotion[half]).backward()
        F.mse_loss(reference(pair, action), egomotion).backward()
        grad_diff = max((p.grad - q.grad).abs().max().item() for p, q in zip(model.parameters(),
                                                                             reference.parameters()))
        grad_scale = max(q.grad.abs().max().item() for q in reference.parameters())

        config = replace(NO_DROPOUT, vo_train=replace(NO_DROPOUT.vo_train, batch_size=B, log_every=1))
        summary = train(config, _pairs(2 * B, seed=21), _pairs(7, seed=22), Path(out_dir) / f"rank{rank}",
                        epochs=1, progress=False)
        result = {"grad_diff": grad_diff, "grad_scale": grad_scale, "summary": summary}
        (Path(out_dir) / f"result{rank}.json").write_text(json.dumps(result))
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_process_ddp_matches_one_process_with_the_full_batch(tmp_path):
    mp.spawn(_ddp_worker, args=(_free_port(), str(tmp_path)), nprocs=2, join=True)
    results = [json.loads((tmp_path / f"result{r}.json").read_text()) for r in (0, 1)]
    for r in results:
        assert r["grad_diff"] < 1e-6 and r["grad_scale"] > 1e-3  # averaged half-batch gradients = full batch
    s0, s1 = results[0]["summary"], results[1]["summary"]
    assert s0["world_size"] == 2 and s0["step"] == 1 and s0["val"] == s1["val"]  # all-reduced metrics
    assert not (tmp_path / "rank1").exists()  # only rank 0 writes
    assert {"last.pt", "best.pt", "log.jsonl"} <= {p.name for p in (tmp_path / "rank0").iterdir()}

    ddp_model, _ = load_vo_checkpoint(tmp_path / "rank0" / "last.pt")
    val_data = _pairs(7, seed=22)
    full = evaluate_vo(ddp_model, val_data)  # one process on all 7 pairs: the ranks evaluated 4 + 3
    assert full["count"] == s0["val"]["count"] == 7
    assert full["loss"] == pytest.approx(s0["val"]["loss"], rel=1e-6)
    assert full["total"]["rotation_crad"] == pytest.approx(s0["val"]["total"]["rotation_crad"], rel=1e-6)

    config = replace(NO_DROPOUT, vo_train=replace(NO_DROPOUT.vo_train, batch_size=2 * B, log_every=1))
    single = train(config, _pairs(2 * B, seed=21), val_data, tmp_path / "single", epochs=1, progress=False)
    assert single["step"] == 1
    single_model, _ = load_vo_checkpoint(tmp_path / "single" / "last.pt")
    # One Adam step moves each weight by lr g / (|g| + eps) (about lr = 1e-4): the same gradient gives the same
    # step up to rounding, amplified where |g| is near eps = 1e-8 (seen: 4e-7); a half-batch gradient moves many
    # weights by ~lr the other way. The strict 1e-6 equality is the gradient check above.
    lr = config.vo_train.lr
    for (name, p), q in zip(single_model.named_parameters(), ddp_model.parameters()):
        assert torch.allclose(p, q, rtol=0, atol=0.05 * lr), name


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:vo train. bf16 autocast on a CPU without:UserWarning")
def test_bf16_autocast_trains_close_to_float32(tmp_path):
    """bf16 changes the rounding of each step, not the optimisation: 20 steps land near the float32 run."""
    data, val = _pairs(64, seed=30), _pairs(16, seed=31)
    base = replace(TINY, vo=replace(TINY.vo, dropout=0.0), vo_train=replace(TINY.vo_train, batch_size=16, lr=3e-4))
    fp32 = train(base, data, val, tmp_path / "fp32", epochs=5, progress=False)
    bf16 = train(replace(base, vo_train=replace(base.vo_train, bf16=True)), data, val, tmp_path / "bf16", epochs=5,
                 progress=False)
    assert fp32["step"] == bf16["step"] == 20
    assert bf16["val"]["loss"] == pytest.approx(fp32["val"]["loss"], rel=0.1)
    assert bf16["val"]["loss"] < bf16["history"][0]["val"]["loss"]  # it learns


class _SignalAt(IterableDataset):
    """``samples`` in order, sending ``signum`` to this process just before yielding sample ``at`` (once)."""

    def __init__(self, samples: list[dict], at: int, signum: int = signal.SIGTERM) -> None:
        self.samples, self.at, self.signum, self.sent = samples, at, signum, False

    def __iter__(self):
        for i, sample in enumerate(self.samples):
            if i == self.at and not self.sent:
                self.sent = True
                os.kill(os.getpid(), self.signum)
            yield sample


class _Plain(IterableDataset):
    def __init__(self, samples: list[dict]) -> None:
        self.samples = samples

    def __iter__(self):
        yield from self.samples


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_vo_train_checkpoints_at_the_signalled_step_and_resumes_exactly(tmp_path, deterministic, signum):
    """Batch 8, 40 pairs, 2 epochs: the signal arrives while batch 4 is read (sample 25), so step 4 is the last one
    trained and checkpointed (not a periodic checkpoint: those are every 3 steps)."""
    handler = signal.getsignal(signum)
    samples, val_data = _pairs(40, seed=1), _pairs(12, seed=2)
    whole = train(FAST, _Plain(samples), val_data, tmp_path / "whole", epochs=2, progress=False)
    first = train(FAST, _SignalAt(samples, at=25, signum=signum), val_data, tmp_path / "split", epochs=2,
                  progress=False)
    assert first["interrupted"] and first["signal"] == signal.Signals(signum).name
    assert first["step"] == 4 and read_checkpoint(tmp_path / "split" / "last.pt")["step"] == 4
    resumed = train(FAST, _Plain(samples), val_data, tmp_path / "split", epochs=2, progress=False)
    assert resumed["step"] == whole["step"] == 10 and resumed["signal"] is None
    _assert_identical(read_checkpoint(tmp_path / "whole" / "last.pt"), read_checkpoint(tmp_path / "split" / "last.pt"),
                      "last.pt")
    assert signal.getsignal(signum) == handler


class _Counted(_Plain):
    """An iterable that says how many pairs an epoch yields, as PairShardDataset does."""

    @property
    def num_pairs(self) -> int:
        return len(self.samples)


def test_max_steps_on_the_last_batch_of_a_counted_iterable_validates_that_epoch(tmp_path):
    data, val_data = _Counted(_pairs(20, seed=7)), _pairs(8, seed=8)  # batch 8: 3 steps per epoch, the last of 4
    stopped = train(FAST, data, val_data, tmp_path / "stopped", epochs=3, max_steps=6, progress=False)
    assert stopped["interrupted"] and stopped["epochs_completed"] == 2
    assert [h["step"] for h in stopped["history"]] == [3, 6]
    mid = train(FAST, data, val_data, tmp_path / "mid", epochs=3, max_steps=5, progress=False)
    assert mid["epochs_completed"] == 1 and [h["step"] for h in mid["history"]] == [3]
    uncounted = train(FAST, _Plain(_pairs(20, seed=7)), val_data, tmp_path / "plain", epochs=3, max_steps=6,
                      progress=False)
    assert uncounted["epochs_completed"] == 1  # an epoch's end is only seen when the iterator runs out


def test_max_steps_on_an_epochs_last_batch_validates_that_epoch(tmp_path):
    data, val_data = _pairs(16, seed=7), _pairs(8, seed=8)  # batch 8: 2 steps per epoch
    stopped = train(FAST, data, val_data, tmp_path / "stopped", epochs=3, max_steps=4, progress=False)
    assert stopped["interrupted"] and stopped["step"] == 4 and stopped["epochs_completed"] == 2
    assert [h["step"] for h in stopped["history"]] == [2, 4] and (tmp_path / "stopped" / "best.pt").exists()
    whole = train(FAST, data, val_data, tmp_path / "whole", epochs=3, progress=False)
    resumed = train(FAST, data, val_data, tmp_path / "stopped", epochs=3, progress=False)
    assert resumed["step"] == whole["step"] == 6 and len(resumed["history"]) == 3
    _assert_identical(read_checkpoint(tmp_path / "whole" / "last.pt"),
                      read_checkpoint(tmp_path / "stopped" / "last.pt"), "last.pt")
