"""Broken weights never load, export or evaluate, and a diverging run stops at once keeping its last good
checkpoint: all-NaN weights, a flipped byte, wrong shapes, missing tensors, an invalid config, ``model`` as a
string; a learning rate that blows the loss up. Each case through ``mapless.cli.main`` or the library."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from mapless.checkpoint import CheckpointError, DivergedError, save_checkpoint, weights_digest
from mapless.checkpoints import shipped_path
from mapless.cli import main
from mapless.config import TINY
from mapless.policy.model import PolicyCheckpointError, load_policy_checkpoint
from mapless.vo.model import load_vo_checkpoint


def _state(kind: str) -> dict:
    return torch.load(shipped_path(kind), map_location="cpu", weights_only=True)


def _one_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("mapless: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _broken(kind: str, how: str) -> dict:
    """The shipped checkpoint broken as ``how`` says, written without a content hash (as another tool, or a damaged
    run, might write it) except for 'edited', which keeps the hash of the weights it changes."""
    state = _state(kind)
    state.pop("meta_sha256", None)
    if how != "edited":
        state.pop("model_sha256")
    model = dict(state["model"])
    first = next(k for k, v in model.items() if v.is_floating_point())
    if how == "nan":
        model = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in model.items()}
    elif how == "shape":
        model[first] = torch.zeros(3, 1)
    elif how == "edited":
        model[first] = model[first] + 1
    elif how == "missing":
        model.pop(first)
    elif how == "string":
        model = "weights"
    elif how == "config":
        state = {**state, "config": {**state["config"], "vo": {"encoder": "resnet9000"},
                                     "policy": {"hidden_size": -1}}}
    elif how == "config-string":
        state = {**state, "config": "cpu"}
    return {**state, "model": model}


CASES = {
    "edited": "do not match the content hash",
    "nan": "hold NaN or infinity",
    "shape": "do not fit",
    "missing": "do not fit",
    "string": "'model' entry is a str",
    "config": "config is invalid",
    "config-string": "'config' entry is a str",
}


@pytest.mark.parametrize("kind", ["policy", "vo"])
@pytest.mark.parametrize("how", sorted(CASES))
def test_export_refuses_broken_weights(kind, how, tmp_path, capsys):
    src = tmp_path / "broken.pt"
    torch.save(_broken(kind, how), src)  # as another tool (or a damaged run) might write it: no hash
    assert main([kind, "export", str(src), str(tmp_path / "out.pt")]) == 2
    line = _one_error(capsys)
    assert CASES[how] in line and str(src) in line, line
    assert not (tmp_path / "out.pt").exists()


def test_nan_weights_do_not_evaluate(tmp_path, capsys):
    """All-NaN policy weights once evaluated with exit 0 (the policy STOPs at once)."""
    src = tmp_path / "nan.pt"
    torch.save(_broken("policy", "nan"), src)
    assert main(["eval", "--preset", "tiny", "--agent", "gt-policy", "--policy-checkpoint", str(src),
                 "--episodes", "1", "--json", str(tmp_path / "r.json")]) == 2
    assert "hold NaN or infinity" in _one_error(capsys)
    assert not (tmp_path / "r.json").exists()


def _reader(kind: str, bad: Path, raw: bytearray):
    """Write the damaged bytes ``raw`` to ``bad``; the loader of ``kind`` and the error it raises."""
    bad.write_bytes(bytes(raw))
    if kind == "policy":
        return load_policy_checkpoint, PolicyCheckpointError
    return load_vo_checkpoint, CheckpointError


@pytest.mark.parametrize("kind", ["policy", "vo"])
def test_a_flipped_byte_in_the_weights_is_caught_by_the_content_hash(kind, tmp_path):
    """A copy of ``vo_cpu.pt`` with one flipped byte once loaded: the hash written at save now catches it."""
    good = tmp_path / "good.pt"
    save_checkpoint(good, _state(kind))
    state = torch.load(good, weights_only=True)
    assert state["model_sha256"] == weights_digest(state["model"])
    name, tensor = max(state["model"].items(), key=lambda kv: kv[1].numel())
    raw = bytearray(good.read_bytes())
    needle = tensor.contiguous().reshape(-1)[:64].view(torch.uint8).numpy().tobytes()
    at = bytes(raw).find(needle)
    assert at > 0  # the tensor's bytes as stored
    raw[at + 7] ^= 0x10
    load, error = _reader(kind, tmp_path / "bad.pt", raw)
    with pytest.raises(error, match="do not match the content hash"):
        load(tmp_path / "bad.pt")
    load(good)  # the intact copy loads


@pytest.mark.parametrize("kind", ["policy", "vo"])
def test_a_flipped_byte_in_the_config_is_caught_by_the_metadata_hash(kind, tmp_path):
    """A bit flipped in the pickled config (``odometry.huber_sigmas`` 1.5 -> 0.0059) once loaded silently: the
    weights' hash does not cover it, ``meta_sha256`` does."""
    import struct

    good = tmp_path / "good.pt"
    save_checkpoint(good, _state(kind))
    value = torch.load(good, weights_only=True)["config"]["odometry"]["huber_sigmas"]
    raw = bytearray(good.read_bytes())
    at = bytes(raw).find(b"G" + struct.pack(">d", value))  # pickle's BINFLOAT opcode and the double
    assert at > 0
    raw[at + 1] ^= 0x01  # the exponent's top byte: a very different value
    load, error = _reader(kind, tmp_path / "bad.pt", raw)
    with pytest.raises(error, match="config or other entries do not match the content hash"):
        load(tmp_path / "bad.pt")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a VO without an error model warns; not this test's concern
        load(good)


def test_weights_that_do_not_fit_name_the_tensor(tmp_path):
    state = _state("policy")
    name = next(iter(state["model"]))
    state["model"][name] = state["model"][name][..., :1].clone()
    save_checkpoint(tmp_path / "shape.pt", state)
    with pytest.raises(PolicyCheckpointError, match=f"size mismatch for {name}"):
        load_policy_checkpoint(tmp_path / "shape.pt")


def test_shipped_checkpoints_carry_their_content_hash():
    for kind in ("policy", "vo"):
        state = _state(kind)
        assert state["model_sha256"] == weights_digest(state["model"]), kind


def test_a_diverging_vo_run_stops_at_the_first_non_finite_loss_keeping_its_last_checkpoint(tmp_path):
    from test_vo_train import _pairs as pairs  # synthetic shifted-texture pairs (pytest puts tests/ on sys.path)

    from mapless.vo.train import train

    config = replace(TINY, vo_train=replace(TINY.vo_train, batch_size=8, lr=1e30, checkpoint_every=1))
    data = pairs(64, seed=0)
    with pytest.raises(DivergedError, match=r"vo train: .* (at step \d+|by step \d+)"):
        train(config, data, pairs(16, seed=1), tmp_path, epochs=2, progress=False)
    last = tmp_path / "last.pt"
    if last.exists():  # whatever was saved before the blow-up loads: it is finite
        load_vo_checkpoint(last)


@pytest.mark.slow
def test_a_diverging_ppo_run_stops_at_the_first_non_finite_loss_keeping_its_last_checkpoint(tmp_path, monkeypatch):
    from mapless.policy import train as policy_train
    from mapless.task.episodes import generate_split_episodes

    episodes = generate_split_episodes("train", 8, TINY)
    config = replace(TINY, policy_train=replace(TINY.policy_train, ppo_steps=160, checkpoint_every=1))
    policy_train.train_policy(config, "ppo", episodes, tmp_path, progress=False, max_updates=2)
    before = (tmp_path / "last.pt").read_bytes()
    real = policy_train.ppo_minibatch_loss

    def blows_up(*args, **kwargs):
        out = real(*args, **kwargs)
        return {**out, "total": out["total"] * float("nan")}

    monkeypatch.setattr(policy_train, "ppo_minibatch_loss", blows_up)
    with pytest.raises(DivergedError, match=r"policy train: the ppo loss is nan at update 3"):
        policy_train.train_policy(config, "ppo", episodes, tmp_path, progress=False)
    assert (tmp_path / "last.pt").read_bytes() == before  # the last good checkpoint, untouched


def test_a_checkpoint_whose_model_is_a_string_is_refused_by_eval_and_init(tmp_path, capsys):
    state = _state("policy")
    state.pop("meta_sha256")
    state.pop("model_sha256")
    torch.save({**state, "model": "weights"}, tmp_path / "s.pt")
    assert main(["eval", "--agent", "gt-policy", "--policy-checkpoint", str(tmp_path / "s.pt"), "--episodes",
                 "1"]) == 2
    assert "'model' entry is a str" in _one_error(capsys)
    assert main(["policy", "train", "--preset", "tiny", "--stage", "ppo", "--init", str(tmp_path / "s.pt"),
                 "--out", str(tmp_path / "run")]) == 2
    assert "'model' entry is a str" in _one_error(capsys)


def test_vo_train_refuses_an_infinite_learning_rate(tmp_path, capsys):
    assert main(["vo", "train", "--preset", "tiny", "--online", "--lr", "inf", "--out", str(tmp_path / "r")]) == 2
    assert "--lr: must be a finite number" in _one_error(capsys)
