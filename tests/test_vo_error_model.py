"""A VO's error model lives in its checkpoint: measured on val pairs by ``vo train`` (with TTA once training ends)
and by ``mapless vo error-model``, checked on load, read by the learned and fused odometries; a VO without one gets
the conservative default and a warning, never another checkpoint's numbers."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest
import torch

from mapless.checkpoint import CheckpointError, save_checkpoint
from mapless.cli import main
from mapless.config import TINY
from mapless.odometry.learned import LearnedOdometry
from mapless.vo import error_model
from mapless.vo.metrics import evaluate_vo
from mapless.vo.model import VOModel, load_vo_checkpoint, read_vo_checkpoint
from mapless.vo.train import train
from tests.test_vo_train import _pairs

NO_AUGMENT = replace(TINY, vo_train=replace(TINY.vo_train, batch_size=8, flip_p=0.0, swap_p=0.0))


def test_evaluate_vo_second_moment_is_the_mean_outer_product_of_the_errors():
    torch.manual_seed(0)
    model = VOModel.from_config(TINY).eval()
    data = _pairs(40, seed=1)
    metrics = evaluate_vo(model, data, batch_size=5)
    from mapless.vo.batching import collate_pairs
    from mapless.vo.predict import predict_batch

    pair, action, truth = collate_pairs(data, modalities=TINY.vo.modalities, size=(64, 64))
    with torch.no_grad():
        err = (predict_batch(model, pair, action) - truth).double().numpy()[:, [0, 2, 3]]
    for a, name in enumerate(("forward", "left", "right")):
        rows = err[action.numpy() == a]
        assert len(rows) >= 3
        expected = (rows.T @ rows / len(rows)).reshape(-1)
        np.testing.assert_allclose(metrics[name]["second_moment"], expected, rtol=1e-6, atol=1e-12)


def test_a_trained_vo_stores_its_error_model_with_and_without_tta(tmp_path):
    val = _pairs(10, seed=4)
    train(NO_AUGMENT, _pairs(16, seed=3), val, tmp_path, epochs=2, progress=False)
    for name in ("best.pt", "last.pt"):
        state = read_vo_checkpoint(tmp_path / name)
        stored = error_model.check_error_model(state["error_model"], name)
        assert stored["tta"] is not None and stored["measured_on"]["split"] == "val"
        assert stored["measured_on"]["pairs"] == 10 and stored["measured_on"]["step"] == state["step"]
        model, config = load_vo_checkpoint(tmp_path / name)
        again = evaluate_vo(model, val, tta=True)
        np.testing.assert_allclose(stored["tta"]["left"], again["left"]["second_moment"], rtol=1e-6, atol=1e-12)
        odometry = LearnedOdometry(model, config, tta=True)
        np.testing.assert_allclose(odometry.covariances[2], np.reshape(stored["tta"]["left"], (3, 3)))
        plain = LearnedOdometry(model, config, tta=False)
        np.testing.assert_allclose(plain.covariances[1], np.reshape(stored["no_tta"]["forward"], (3, 3)))


def test_a_vo_without_an_error_model_gets_the_conservative_one_and_a_warning(tmp_path):
    train(NO_AUGMENT, _pairs(16, seed=3), _pairs(8, seed=4), tmp_path, epochs=1, progress=False)
    state = read_vo_checkpoint(tmp_path / "last.pt")
    del state["error_model"]  # as written before error models existed
    save_checkpoint(tmp_path / "old.pt", state)
    with pytest.warns(UserWarning, match=r"old\.pt: this VO checkpoint stores no error model"):
        model, config = load_vo_checkpoint(tmp_path / "old.pt")
    odometry = LearnedOdometry(model, config, tta=True)
    np.testing.assert_allclose(np.diag(odometry.covariances[1]), np.square(error_model.CONSERVATIVE_SD))
    with pytest.warns(UserWarning, match="no error model"):
        LearnedOdometry(VOModel.from_config(TINY), TINY)


def test_a_damaged_error_model_is_refused_naming_the_file(tmp_path):
    train(NO_AUGMENT, _pairs(16, seed=3), _pairs(8, seed=4), tmp_path, epochs=1, progress=False)
    state = read_vo_checkpoint(tmp_path / "last.pt")
    for damage in ({"no_tta": None}, {"format": "x"}, {"tta": {"forward": [1.0] * 9}},
                   {"no_tta": {**state["error_model"]["no_tta"], "left": [float("nan")] * 9}},
                   {"no_tta": {**state["error_model"]["no_tta"], "right": [1, 2, 3, 4, 5, 6, 7, 8, 9]}}):
        save_checkpoint(tmp_path / "bad.pt", {**state, "error_model": {**state["error_model"], **damage}})
        with pytest.raises(CheckpointError, match=r"bad\.pt: .*error_model"):
            load_vo_checkpoint(tmp_path / "bad.pt")


def test_covariance_falls_back_to_no_tta_and_refuses_stop():
    model = {**error_model.CONSERVATIVE_ERROR_MODEL,
             "tta": {k: list(np.eye(3).reshape(-1) * 2) for k in error_model.ACTION_KEYS}}
    assert error_model.covariance(model, 1, tta=True)[0, 0] == 2.0
    assert error_model.covariance(model, 1, tta=False)[0, 0] == pytest.approx(0.0025)
    assert error_model.covariance(error_model.CONSERVATIVE_ERROR_MODEL, 3, tta=True)[2, 2] == pytest.approx(0.0025)
    with pytest.raises(ValueError):
        error_model.covariance(model, 0, tta=False)


@pytest.mark.slow
def test_vo_error_model_command_measures_an_older_checkpoint_on_collected_pairs(tmp_path, capsys):
    from mapless.vo.shards import collect

    collect(tmp_path / "data", "val", 20, TINY, seed=0, workers=0)
    train(NO_AUGMENT, _pairs(16, seed=3), _pairs(8, seed=4), tmp_path / "run", epochs=1, progress=False)
    state = read_vo_checkpoint(tmp_path / "run" / "last.pt")
    del state["error_model"]
    save_checkpoint(tmp_path / "old.pt", state)
    assert main(["vo", "error-model", str(tmp_path / "old.pt"), "--data", str(tmp_path / "data"), "--out",
                 str(tmp_path / "old.pt")]) == 2  # the output would replace its input
    capsys.readouterr()
    assert main(["vo", "error-model", str(tmp_path / "old.pt"), "--data", str(tmp_path / "data"), "--out",
                 str(tmp_path / "new.pt")]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["error_model"]["measured_on"]["pairs"] == 20
    new = read_vo_checkpoint(tmp_path / "new.pt")
    assert all(torch.equal(new["model"][k], state["model"][k]) for k in state["model"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # it has one now
        model, _ = load_vo_checkpoint(tmp_path / "new.pt")
    assert model.error_model["measured_on"]["by"] == "mapless vo error-model"


def test_mapless_info_prints_the_shipped_checkpoints_provenance_and_error_model(capsys, tmp_path):
    from importlib.resources import files

    shipped = files("mapless") / "checkpoints"
    assert main(["info", str(shipped / "vo_cpu.pt"), str(shipped / "policy_cpu.pt")]) == 0
    vo, policy = json.loads(capsys.readouterr().out)
    assert vo["kind"] == "vo" and policy["kind"] == "policy"
    assert vo["error_model"]["measured_on"]["split"] == "val" and vo["error_model"]["tta"]["forward"][0] < 3.0
    for info in (vo, policy):
        stages = info["provenance"]["stages"]
        assert stages and all(s["kind"].startswith(("vo", "policy")) for s in stages)
        assert "/" not in json.dumps([s["init"] for s in stages])  # files by name, never a path
    assert vo["training"]["init"] == "vo_cpu.pt"
    (tmp_path / "x.pt").write_bytes(b"not a checkpoint")
    assert main(["info", str(tmp_path / "x.pt")]) == 2
    assert "x.pt" in capsys.readouterr().err
