"""VO de-rotation (``VOModelConfig.derotate``) and the depth warp of a forward step (``VOModel.warp``, the refining
pass's re-projection): the warps against analytic rays and against rendered steps, the other action's rows
untouched, Flip equivariance (so test-time ensembling stays consistent), checkpoints unchanged."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from rendered_rooms import START, render_pairs

from mapless.config import CPU, MotionConfig, config_from_dict, upgrade_config_dict
from mapless.geometry import forward_vector, right_vector
from mapless.vo.augment import flip
from mapless.vo.model import VOModel, derotation_grids

CAMERA = CPU.camera
PLAIN_VO = replace(CPU.vo, derotate=False)
"""The cpu VO without de-rotation (the preset's, like the shipped VO's, de-rotates turns)."""
DEROTATING = replace(CPU, vo=replace(PLAIN_VO, derotate=True))


def test_grids_match_analytic_rays_without_pitch():
    """Camera level: the centre ray of frame t after a left turn by a lies tan(a) / tan(hfov/2) right of frame t+1's
    centre at z-depth cos(a) (scale 1 / cos a); the right turn mirrors it; a ray turned out of view samples zeros."""
    grid, scale = derotation_grids(9, 9, 70.0, 0.0, 30.0)
    a, half = math.radians(30.0), math.radians(35.0)
    assert grid.shape == (2, 9, 9, 2) and scale.shape == (2, 9, 9)
    np.testing.assert_allclose(grid[0, 4, 4].numpy(), [math.tan(a) / math.tan(half), 0.0], atol=1e-6)
    np.testing.assert_allclose(grid[1, 4, 4].numpy(), [-math.tan(a) / math.tan(half), 0.0], atol=1e-6)
    np.testing.assert_allclose(scale[:, 4, 4].numpy(), [1 / math.cos(a)] * 2, rtol=1e-6)
    # Right edge column after a left turn: 35 deg + 30 deg off frame t+1's axis, beyond its 35 deg half-view.
    assert (grid[0, :, -1, 0] > 1.0).all() and (grid[0, :, 0, 0].abs() < 1.0).all()
    # No turn: the identity grid (pixel centres in align_corners=False coordinates), scale 1.
    still, ones = derotation_grids(9, 16, 70.0, -20.0, 0.0)
    cols = (2 * torch.arange(16) + 1) / 16 - 1
    rows = (2 * torch.arange(9) + 1) / 9 - 1
    torch.testing.assert_close(still[0, ..., 0], cols.expand(9, 16), atol=1e-6, rtol=0)
    torch.testing.assert_close(still[0, ..., 1], rows[:, None].expand(9, 16), atol=1e-6, rtol=0)
    torch.testing.assert_close(ones, torch.ones(2, 9, 16), atol=1e-6, rtol=0)


@pytest.fixture(scope="module")
def turn_pairs():
    """Noise-free frames at START and after an exact 30 deg turn left (action 1) and right (action 2)."""
    return render_pairs({action: START + np.array([0.0, 0.0, 0.0, sign * math.radians(30.0)])
                         for action, sign in ((1, 1.0), (2, -1.0))})


@pytest.mark.parametrize("action", [1, 2])
def test_derotated_turn_frame_matches_the_frame_before(turn_pairs, action):
    """A pure 30 deg turn de-rotated: frame t+1 equals frame t where both see the scene (RGB and z-depth), to a
    small fraction of the raw pair's difference; without the z-depth rescaling depth would be off by far more."""
    model = VOModel.from_config(DEROTATING)
    pair = turn_pairs[action]
    before = pair.clone()
    out = model.derotate(pair, torch.tensor([action]))
    torch.testing.assert_close(pair, before, rtol=0, atol=0)  # the input is not modified
    torch.testing.assert_close(out[:, :4], pair[:, :4], rtol=0, atol=0)  # frame t as it was
    inside = (model.derotation_grid[action - 1].abs() < 0.95).all(-1)
    assert 0.45 < inside.float().mean() < 0.65  # 40 of 70 deg of the view overlap
    for t, t1 in ((slice(0, 3), slice(4, 7)), (slice(3, 4), slice(7, 8))):
        warped = (out[0, t1] - pair[0, t]).abs().mean(0)[inside].mean()
        raw = (pair[0, t1] - pair[0, t]).abs().mean(0)[inside].mean()
        assert warped < 0.1 * raw
    depth_error = (out[0, 7] - pair[0, 3]).abs()[inside].mean()
    model.derotation_depth_scale.fill_(1.0)
    unscaled = (model.derotate(pair, torch.tensor([action]))[0, 7] - pair[0, 3]).abs()[inside].mean()
    assert depth_error < 0.1 * unscaled


def test_forward_rows_untouched_and_flip_equivariant():
    model = VOModel.from_config(DEROTATING).eval()
    g = torch.Generator().manual_seed(0)
    pair = torch.rand(6, 8, CAMERA.height, CAMERA.width, generator=g)
    forward = torch.zeros(6, dtype=torch.int64)
    assert model.derotate(pair, forward) is pair
    action = torch.tensor([0, 1, 2, 1, 0, 2])
    out = model.derotate(pair, action)
    torch.testing.assert_close(out[action == 0], pair[action == 0], rtol=0, atol=0)
    assert not torch.allclose(out[action > 0, 4:], pair[action > 0, 4:])
    # Flip (mirror the frames, exchange left and right) commutes with de-rotation: test-time ensembling and the
    # Flip augmentation see the de-rotated mirror image of the de-rotated pair.
    mirrored = flip(pair[:, :4], pair[:, 4:], action + 1)
    derotated_mirror = model.derotate(torch.cat([mirrored.frames_t, mirrored.frames_t1], 1), mirrored.action - 1)
    torch.testing.assert_close(derotated_mirror, out.flip(-1), rtol=0, atol=1e-4)  # float32 grids
    with torch.no_grad():
        plain = VOModel(PLAIN_VO).eval()
        plain.load_state_dict(model.state_dict())
        torch.testing.assert_close(model(pair[action == 0], action[action == 0]),
                                   plain(pair[action == 0], action[action == 0]))
        assert not torch.allclose(model(pair, action), plain(pair, action))


def test_state_dict_config_and_errors():
    """The warp is not saved (plain and derotating checkpoints share their weights); the config round-trips;
    a derotating model without the camera is one clear error, as is a missing action."""
    assert VOModel.from_config(DEROTATING).state_dict().keys() == VOModel(PLAIN_VO).state_dict().keys()
    plain = replace(CPU, vo=PLAIN_VO)
    assert config_from_dict(DEROTATING.to_dict()).vo.derotate and not config_from_dict(plain.to_dict()).vo.derotate
    with pytest.raises(ValueError, match="needs the camera and motion"):
        VOModel(DEROTATING.vo)
    model = VOModel(DEROTATING.vo, camera=CAMERA, motion=MotionConfig(turn_deg=15.0))
    assert model.derotation_grid[0, 45, 80, 0] < VOModel.from_config(DEROTATING).derotation_grid[0, 45, 80, 0]
    with pytest.raises(ValueError, match="de-rotation needs the action"):
        replace_embedding = VOModel(replace(DEROTATING.vo, embedding="none"), camera=CAMERA, motion=DEROTATING.motion)
        replace_embedding(torch.zeros(1, 8, CAMERA.height, CAMERA.width))


def forward_offset(pitch_deg: float, forward_m: float) -> np.ndarray:
    """Frame t+1's camera centre in frame t's camera coordinates after a commanded forward step (the agent moves
    along its -z; the camera, pitched about x, translates by P^T (0, 0, -forward_m))."""
    a = math.radians(pitch_deg)
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    return pitch.T @ np.array([0.0, 0.0, -forward_m])


FORWARD = torch.tensor([[0.0, 0.0, -CPU.motion.forward_m, 0.0]])
"""The commanded forward step as an egomotion (dx, dy, dz, dyaw)."""


def test_forward_offset_is_the_camera_motion_of_a_forward_step():
    from mapless.vo.model import camera_motion

    np.testing.assert_allclose(forward_offset(0.0, 0.25), [0.0, 0.0, -0.25], atol=1e-12)
    for pitch in (0.0, -20.0):
        rotation, offset = camera_motion(FORWARD.double(), pitch)
        np.testing.assert_allclose(offset[0].numpy(), forward_offset(pitch, 0.25), atol=1e-12)
        np.testing.assert_allclose(rotation[0].numpy(), np.eye(3), atol=1e-12)


def test_warp_by_a_forward_step_against_analytic_rays():
    """Level camera: frame t+1's centre is forward_m further along -z; a plane at z-depth D in frame t+1 is seen by
    frame t at D + forward_m, so every ray's grid position shrinks towards the centre by D / (D + forward_m)."""
    camera = replace(CAMERA, pitch_deg=0.0)
    config = replace(PLAIN_VO, refine=True)
    model = VOModel(config, camera=camera, motion=CPU.motion)
    h, w = config.input_height, config.input_width
    depth_m = 2.0
    pair = torch.zeros(1, 8, h, w)
    pair[:, 7] = (depth_m - camera.min_depth_m) / (camera.max_depth_m - camera.min_depth_m)
    cols = torch.arange(w, dtype=torch.float32)
    pair[:, 0] = ((cols + 0.5) / w)[None, :].expand(h, w)  # frame t's red channel: its normalized column
    pair[:, 3] = (2.5 - camera.min_depth_m) / (camera.max_depth_m - camera.min_depth_m)
    out = model.warp(pair, FORWARD)
    # Frame t sampled where frame t+1's column appears: x_t = x_t1 * D / (D + f), in [0, 1] units u = (x + 1) / 2.
    x_t1 = (2 * cols + 1) / w - 1
    expect = (x_t1 * depth_m / (depth_m + 0.25) + 1) / 2
    inner = slice(2, w - 2)  # bilinear sampling is exact for a linear ramp away from the border
    torch.testing.assert_close(out[0, 0, h // 2, inner], expect[inner], atol=1e-5, rtol=0)
    # Frame t's 2.5 m is re-expressed on frame t+1's axis: 2.25 m.
    centre = out[0, 3, h // 2 - 2 : h // 2 + 2, w // 2 - 2 : w // 2 + 2]
    metres = camera.min_depth_m + centre * (camera.max_depth_m - camera.min_depth_m)
    torch.testing.assert_close(metres, torch.full_like(metres, 2.25), atol=1e-4, rtol=0)


@pytest.fixture(scope="module")
def forward_pairs():
    """Noise-free frames at START and after an exact forward step, and after one with 5 cm of slip to the right."""
    step = forward_vector(START[3]) * CPU.motion.forward_m
    exact = START + np.array([step[0], 0.0, step[2], 0.0])
    slip = right_vector(START[3]) * 0.05
    return render_pairs({"exact": exact, "slip": exact + np.array([slip[0], 0.0, slip[2], 0.0])})


def test_warp_by_the_true_forward_step_matches_the_frame_after(forward_pairs):
    """An exact forward step warped away: frame t re-projected equals frame t+1 (RGB and z-depth) to a fraction of
    the raw pair's difference, and the depth re-expression is needed; 5 cm of slip stays visible."""
    model = VOModel.from_config(replace(CPU, vo=replace(PLAIN_VO, refine=True)))
    pair = forward_pairs["exact"]
    before = pair.clone()
    out = model.warp(pair, FORWARD)
    torch.testing.assert_close(pair, before, rtol=0, atol=0)
    torch.testing.assert_close(out[:, 4:], pair[:, 4:], rtol=0, atol=0)  # frame t+1 as it was

    def error(frames, t, t1):
        return (frames[0, t1] - frames[0, t]).abs().mean().item()

    rgb, depth = (slice(0, 3), slice(4, 7)), (slice(3, 4), slice(7, 8))
    assert error(out, *rgb) < 0.25 * error(pair, *rgb)
    assert error(out, *depth) < 0.1 * error(pair, *depth)
    # Frame t's depth as sampled, not re-expressed on frame t+1's axis: forward_m cos(pitch) too far.
    span = CAMERA.max_depth_m - CAMERA.min_depth_m
    valid = (out[0, 3] > 0) & (out[0, 3] < 1)
    sampled = out[0, 3] - forward_offset(CAMERA.pitch_deg, CPU.motion.forward_m)[2] / span
    assert error(out, *depth) < 0.2 * (sampled - pair[0, 7]).abs()[valid].mean().item()
    slipped = forward_pairs["slip"]
    assert error(model.warp(slipped, FORWARD), *depth) > 3 * error(out, *depth)


def test_a_checkpoint_config_that_compensated_forward_steps_is_refused():
    """Forward compensation was measured and not kept: a config written with it off reads as today's; one that
    used it cannot run the same network and is refused, naming the field."""
    old = CPU.to_dict()
    old["vo"] = {**old["vo"], "compensate_forward": False}
    assert config_from_dict(upgrade_config_dict(old)) == CPU
    old["vo"]["compensate_forward"] = True
    with pytest.raises(ValueError, match="vo.compensate_forward=True: forward compensation was measured"):
        upgrade_config_dict(old)
