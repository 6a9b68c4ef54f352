"""Policy network: shapes per preset, preprocessing as HL's transforms, and the masked sequence forward equal to a
step-by-step loop that zeroes the state at episode starts (habitat-lab test_rnn_state_encoder.py)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from mapless.config import CPU, PAPER, TINY, PolicyModelConfig
from mapless.policy.model import PolicyNet, area_resize, area_weights, encode_goal, preprocess
from mapless.policy.model import build_policy


@pytest.mark.parametrize("config", [TINY, CPU, PAPER], ids=lambda c: c.name)
def test_forward_shapes(config):
    model = build_policy(config)
    t, n = (3, 2) if config is not PAPER else (2, 1)
    h, w = model.input_hw
    logits, values, state = model(torch.rand(t, n, 1, h, w), torch.rand(t, n, 2), torch.zeros(t, n, dtype=torch.long),
                                  torch.ones(t, n), model.initial_state(n))
    assert logits.shape == (t, n, 4) and values.shape == (t, n)
    assert state.shape == (2 * config.policy.rnn_layers, n, config.policy.rnn_hidden)


def test_paper_input_is_habitats_128x128_and_cpu_keeps_16_by_9():
    assert PAPER.policy.input_size(PAPER.camera.height, PAPER.camera.width) == (128, 128)
    assert CPU.policy.input_size(CPU.camera.height, CPU.camera.width) == (64, 113)


def test_preprocess_matches_resize_crop_pool_by_hand():
    cfg = PolicyModelConfig(resize_shortest_edge=8, center_crop=(8, 8), avg_pool=2)
    depth = torch.rand(2, 9, 16, 1)
    out = preprocess(depth, cfg)
    # 9x16 -> scale 8/9 -> int(9*8/9)=8, int(16*8/9)=14; crop 8x8 at columns 14//2 - 4 = 3..10; pool 2 -> 4x4.
    resized = F.interpolate(depth.permute(0, 3, 1, 2), size=(8, 14), mode="area")
    expected = F.avg_pool2d(resized[:, :, :, 3:11], 2)
    assert out.shape == (2, 1, 4, 4)
    torch.testing.assert_close(out, expected)


@pytest.mark.parametrize("size_in, size_out", [((90, 160), (64, 113)), ((360, 640), (256, 455)), ((64, 64), (32, 32)),
                                               ((7, 5), (3, 4)), ((9, 16), (8, 14)), ((5, 5), (5, 5))])
def test_area_resize_equals_adaptive_average_pooling(size_in, size_out):
    x = torch.rand(3, 2, *size_in, generator=torch.Generator().manual_seed(0))
    expected = F.interpolate(x, size=size_out, mode="area")
    torch.testing.assert_close(area_resize(x, size_out), expected, rtol=0, atol=1e-6)
    rows = area_weights(size_in[0], size_out[0])
    torch.testing.assert_close(rows.sum(1), torch.ones(size_out[0]))  # each output a mean of its window


def test_rgbd_preprocess_scales_rgb_and_puts_depth_last():
    cfg = PolicyModelConfig(modalities="rgbd", resize_shortest_edge=8, center_crop=None, avg_pool=1)
    rgb = torch.full((1, 8, 8, 3), 255, dtype=torch.uint8)
    depth = torch.full((1, 8, 8, 1), 0.25)
    out = preprocess(depth, cfg, rgb)
    assert out.shape == (1, 4, 8, 8)
    assert torch.all(out[:, :3] == 1.0) and torch.all(out[:, 3] == 0.25)
    with pytest.raises(ValueError, match="rgb"):
        preprocess(depth, cfg)


def test_goal_encoding_is_rho_cos_sin():
    g = encode_goal(torch.tensor([[2.0, 0.5]]))
    torch.testing.assert_close(g, torch.tensor([[2.0, torch.cos(torch.tensor(0.5)), torch.sin(torch.tensor(0.5))]]))


def test_masked_sequence_forward_equals_step_by_step():
    torch.manual_seed(0)
    model = build_policy(TINY).eval()
    t, n = 9, 3
    h, w = model.input_hw
    visual, goal = torch.rand(t, n, 1, h, w), torch.rand(t, n, 2)
    prev = torch.randint(-1, 4, (t, n))
    masks = torch.ones(t, n)
    masks[0, 1] = 0
    masks[3, 0] = 0
    masks[3, 2] = 0
    masks[6, 1] = 0
    state0 = torch.randn(*model.state_shape[:1], n, model.state_shape[1])
    with torch.no_grad():
        logits, values, state = model(visual, goal, prev, masks, state0)
        s = state0
        for step in range(t):
            lo, va, s = model(visual[step:step + 1], goal[step:step + 1], prev[step:step + 1], masks[step:step + 1], s)
            torch.testing.assert_close(lo[0], logits[step], atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(va[0], values[step], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(s, state, atol=1e-5, rtol=1e-5)


def test_episode_start_forgets_the_past():
    """A zero mask makes the output independent of the earlier state and of the previous action."""
    torch.manual_seed(1)
    model = build_policy(TINY).eval()
    h, w = model.input_hw
    visual, goal = torch.rand(1, 1, 1, h, w), torch.rand(1, 1, 2)
    masks = torch.zeros(1, 1)
    with torch.no_grad():
        a = model(visual, goal, torch.tensor([[2]]), masks, torch.randn(4, 1, 32))[0]
        b = model(visual, goal, torch.tensor([[0]]), masks, torch.randn(4, 1, 32))[0]
        c = model(visual, goal, torch.tensor([[0]]), torch.ones(1, 1), torch.randn(4, 1, 32))[0]
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)


def test_act_deterministic_is_argmax_and_sampling_is_seeded():
    model = build_policy(TINY).eval()
    h, w = model.input_hw
    args = (torch.rand(5, 1, h, w), torch.rand(5, 2), torch.zeros(5, dtype=torch.long), torch.ones(5),
            model.initial_state(5))
    actions, log_probs, _, logits, _ = model.act(*args, deterministic=True)
    assert torch.equal(actions, logits.argmax(-1))
    torch.testing.assert_close(log_probs, torch.log_softmax(logits, -1).gather(-1, actions[:, None])[:, 0])
    a1 = model.act(*args, generator=torch.Generator().manual_seed(3))[0]
    a2 = model.act(*args, generator=torch.Generator().manual_seed(3))[0]
    assert torch.equal(a1, a2)


def test_actor_starts_near_uniform():
    model = build_policy(CPU)
    assert model.actor.weight.abs().max() < 0.05  # orthogonal, gain 0.01


def test_bad_config_values_are_rejected():
    with pytest.raises(ValueError, match="encoder"):
        PolicyModelConfig(encoder="vit")
    with pytest.raises(ValueError, match="modalities"):
        PolicyModelConfig(modalities="semantic")
    assert PolicyNet(TINY.policy, (32, 32)).input_hw == (32, 32)
