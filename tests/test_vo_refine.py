"""VO refinement pass: the planar camera motion against the cameras' world transforms, the torch composition
against ``mapless.geometry.compose``, the general warp on a rendered step (a turn with slip) and as the identity;
the refining model starts as its first pass, keeps it frozen and perturbs its estimate only in training; a run
seeds it from a plain checkpoint and refuses starts that would silently mislead it."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from rendered_rooms import START, render_pairs

from mapless.actions import MOVE_FORWARD, TURN_RIGHT
from mapless.checkpoint import CheckpointError
from mapless.config import CPU, TINY
from mapless.geometry import camera_to_world, compose
from mapless.vo.model import VOModel, camera_motion, compose_egomotion, load_vo_checkpoint
from mapless.vo.train import export_vo_weights, refine_init_weights, train

CAMERA = CPU.camera
DEROTATING = replace(CPU, vo=replace(CPU.vo, derotate=True))
REFINING = replace(CPU, vo=replace(CPU.vo, derotate=True, refine=True))
STEP = np.array([0.04, 0.0, -0.12, math.radians(-17.0)])
"""A right turn with 4 cm of slip sideways and 12 cm backwards-forwards: every component of a planar step."""


def test_compose_egomotion_matches_geometry_compose():
    rng = np.random.default_rng(0)
    scale = np.array([0.3, 0.01, 0.3, 0.6])
    first, then = rng.normal(size=(16, 4)) * scale, rng.normal(size=(16, 4)) * scale
    out = compose_egomotion(torch.from_numpy(first), torch.from_numpy(then)).numpy()
    np.testing.assert_allclose(out, compose(first, then), atol=1e-12)


@pytest.mark.parametrize("pitch_deg", [0.0, -20.0])
def test_camera_motion_maps_the_later_camera_into_the_earlier_one(pitch_deg):
    """A point at Y in the camera after the step, taken to the world by that camera's transform and back by the
    earlier camera's, lands at rotation @ Y + offset (a commanded forward step's: tests/test_vo_derotate.py)."""
    before_pose, after_pose = START, compose(START, STEP)
    world_from_before = camera_to_world(before_pose, 0.88, pitch_deg)
    world_from_after = camera_to_world(after_pose, 0.88, pitch_deg)
    points = np.random.default_rng(1).normal(size=(10, 3))
    world = points @ world_from_after[:3, :3].T + world_from_after[:3, 3]
    expected = (world - world_from_before[:3, 3]) @ world_from_before[:3, :3]
    rotation, offset = camera_motion(torch.from_numpy(STEP[None]), pitch_deg)
    np.testing.assert_allclose(points @ rotation[0].numpy().T + offset[0].numpy(), expected, atol=1e-12)


@pytest.fixture(scope="module")
def step_pairs():
    """Noise-free frames at START and after ``STEP``."""
    return render_pairs({"step": compose(START, STEP)})["step"]


def test_warp_by_the_true_step_aligns_the_rendered_frames(step_pairs):
    """Warped by the true step, frame t matches frame t+1 (RGB, and z-depth re-expressed on the moved camera's
    axis) where it sees it, to a small fraction of the raw difference; 5 cm off, the residual is plainly larger;
    the zero step is the identity (pixel centres sample themselves)."""
    model = VOModel.from_config(REFINING)
    pair = step_pairs
    before = pair.clone()
    out = model.warp(pair, torch.from_numpy(STEP[None]).float())
    torch.testing.assert_close(pair, before, rtol=0, atol=0)
    torch.testing.assert_close(out[:, 4:], pair[:, 4:], rtol=0, atol=0)  # frame t+1 as it was
    seen = (out[0, 3] > 0) & (out[0, 3] < 1) & (pair[0, 7] > 0) & (pair[0, 7] < 1)
    assert 0.6 < seen.float().mean() < 0.9  # a 17 deg turn of a 70 deg view, and the slip

    def error(frames, t, t1):
        return (frames[0, t1] - frames[0, t]).abs().mean(0)[seen].mean().item()

    rgb, depth = (slice(0, 3), slice(4, 7)), (slice(3, 4), slice(7, 8))
    assert error(out, *rgb) < 0.2 * error(pair, *rgb)
    assert error(out, *depth) < 0.1 * error(pair, *depth)
    wrong = model.warp(pair, torch.from_numpy((STEP + [0.05, 0.0, 0.0, 0.0])[None]).float())
    assert error(wrong, *depth) > 3 * error(out, *depth)
    torch.testing.assert_close(model.warp(pair, torch.zeros(1, 4)), pair, rtol=0, atol=1e-5)


def test_refining_model_starts_as_its_first_pass_and_keeps_it_frozen():
    torch.manual_seed(0)
    plain = VOModel.from_config(DEROTATING).eval()
    model = VOModel.from_config(REFINING)
    model.load_state_dict(refine_init_weights(plain.state_dict()))
    assert set(model.state_dict()) == set(plain.state_dict()) | {f"base.{k}" for k in plain.state_dict()}
    g = torch.Generator().manual_seed(2)
    pair = torch.rand(4, 8, CAMERA.height, CAMERA.width, generator=g)
    action = torch.tensor([0, 1, 2, 0])
    model.eval()
    with torch.no_grad():
        torch.testing.assert_close(model(pair, action), plain(pair, action), rtol=0, atol=0)
    model.train()
    assert not model.base.training and model.training
    first, second = model(pair, action), model(pair, action)
    assert not torch.allclose(first, second)  # the first estimate is perturbed in training
    (first - torch.zeros_like(first)).square().mean().backward()
    assert all(p.grad is None for p in model.base.parameters())
    assert model.fc[-1].weight.grad is not None and model.fc[-1].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="refine needs depth"):
        replace(CPU.vo, refine=True, modalities="rgb")
    with pytest.raises(ValueError, match="VOModelConfig.refine needs the camera"):
        VOModel(REFINING.vo)


def _pairs(n: int, seed: int) -> list[dict]:
    """64x64 pairs of a blocky texture (depth its red channel) rolled by a few columns, egomotion to match."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        rgb = (np.kron(rng.random((8, 8, 3)), np.ones((8, 8, 1))) * 255).astype(np.uint8)
        depth = rgb[..., :1].astype(np.float32) / 255.0
        shift, action = int(rng.integers(-3, 4)), int(rng.integers(MOVE_FORWARD, TURN_RIGHT + 1))
        egomotion = np.array([0.02 * shift, 0.0, -0.25 if action == MOVE_FORWARD else 0.0, 0.05 * shift], np.float32)
        out.append(dict(rgb_t=rgb, depth_t=depth, rgb_t1=np.roll(rgb, shift, 1), depth_t1=np.roll(depth, shift, 1),
                        action=action, egomotion=egomotion, scene_id=0, episode_id=i))
    return out


def test_refine_run_seeds_from_a_plain_checkpoint_and_refuses_misleading_starts(tmp_path):
    train_data, val_data = _pairs(16, 3), _pairs(8, 4)
    train(TINY, train_data, val_data, tmp_path / "plain", epochs=1, progress=False)
    plain, _ = load_vo_checkpoint(tmp_path / "plain" / "last.pt")
    refining = replace(TINY, vo=replace(TINY.vo, refine=True))
    summary = train(refining, train_data, val_data, tmp_path / "refine", epochs=1, progress=False,
                    init=tmp_path / "plain" / "last.pt")
    assert summary["step"] == 1 and summary["val"]["loss"] > 0
    export_vo_weights(tmp_path / "refine" / "last.pt", tmp_path / "shipped.pt", fp16=True)
    model, config = load_vo_checkpoint(tmp_path / "shipped.pt")
    assert config.vo.refine and isinstance(model.base, VOModel)
    for p, q in zip(plain.parameters(), model.base.parameters()):  # the first pass did not move
        torch.testing.assert_close(p.half().float(), q, rtol=0, atol=0)
    with pytest.raises(CheckpointError, match="shipped.pt: a refining VO .* seeds only a refining run"):
        train(TINY, train_data, val_data, tmp_path / "plain2", epochs=1, progress=False, init=tmp_path / "shipped.pt")
    with pytest.raises(CheckpointError, match="give it as --init"):
        train(refining, train_data, val_data, tmp_path / "scratch", epochs=1, progress=False)
    with pytest.raises(CheckpointError, match=r"plain/last.pt: .*vo.derotate=False"):
        train(replace(refining, vo=replace(refining.vo, derotate=True)), train_data, val_data, tmp_path / "d",
              epochs=1, progress=False, init=tmp_path / "plain" / "last.pt")
