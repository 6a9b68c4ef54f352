"""VO model: shapes of every variant, the frozen action embedding, dropout placement, stack_pair order, saving."""

from __future__ import annotations

import io
import itertools
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from mapless.config import CPU, PAPER, TINY, VOModelConfig, config_from_dict
from mapless.nets.resnet import count_parameters
from mapless.vo.model import VOModel, pair_channels, stack_pair, vo_action

SMALL = VOModelConfig(encoder="tiny", base_planes=8, input_height=40, input_width=72, fc_width=32)
"""A fast model on a non-square input whose feature map (2, 3) needs rounding up."""


def _inputs(config: VOModelConfig, batch: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pair = torch.rand(batch, config.in_channels, config.input_height, config.input_width, generator=g)
    action = torch.arange(batch) % config.num_actions
    return pair, action


@pytest.mark.parametrize(
    "encoder,modalities,embedding,fc_layers",
    list(itertools.product(("resnet18", "resnet50", "tiny"), ("rgbd", "depth", "rgb"), ("none", "fc1", "fc2"), (1, 2))),
)
def test_every_variant_gives_b_by_4(encoder, modalities, embedding, fc_layers):
    config = replace(SMALL, encoder=encoder, modalities=modalities, embedding=embedding, fc_layers=fc_layers)
    model = VOModel(config).eval()
    pair, action = _inputs(config)
    assert pair.shape[1] == {"rgbd": 8, "depth": 2, "rgb": 6}[modalities]
    out = model(pair, None if embedding == "none" else action)
    assert out.shape == (3, 4) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    assert len(model.fc) == fc_layers
    assert model.fc[-1].out_features == 4


def test_preset_models_and_compression_rule():
    assert VOModel(TINY.vo).encoder.out_channels == 64
    cpu = VOModel.from_config(CPU)  # the cpu VO de-rotates turns: it needs the camera
    assert cpu.feature_hw == (3, 5)
    assert cpu.compression[0].out_channels == round(2048 / 15)  # habitat's rule: 137 channels, 2055 features
    assert cpu.fc[0].in_features == 2055 + 16
    assert cpu(*_inputs(CPU.vo, batch=1)).shape == (1, 4)
    assert isinstance(cpu.compression[1], nn.GroupNorm) and cpu.compression[1].num_groups == 1


def test_official_head_reproduces_paper_sizes():
    # PAPER.md Table 1 "Size(M)": 4.2 (R18), 7.6 (R50). The official configs (180x320 input, 35 compression
    # channels, hidden sizes [512, 512] = 3 Linear layers, embedding on every FC) give those totals.
    official = replace(PAPER.vo, fc_layers=3, compression_channels=35)
    assert round(count_parameters(VOModel(replace(official, encoder="resnet18"))) / 1e6, 1) == 4.2
    assert round(count_parameters(VOModel(official)) / 1e6, 1) == 7.6


def test_embedding_is_a_frozen_buffer():
    model = VOModel(SMALL)
    assert "action_embedding" in dict(model.named_buffers())
    assert "action_embedding" in model.state_dict()
    assert all("action_embedding" not in name for name, _ in model.named_parameters())
    assert model.action_embedding.shape == (3, 16) and not model.action_embedding.requires_grad
    before = model.action_embedding.clone()
    pair, action = _inputs(SMALL)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    model(pair, action).square().sum().backward()
    optimizer.step()
    assert model.action_embedding.grad is None
    assert torch.equal(model.action_embedding, before)


@pytest.mark.parametrize("embedding", ["fc1", "fc2"])
def test_action_changes_the_output(embedding):
    # One pair three times: with an embedding the action moves the output far more than the batch rows' rounding
    # (~1e-7: the kernels need not sum each row in the same order), without one the rows agree up to that rounding.
    torch.manual_seed(0)
    config = replace(SMALL, embedding=embedding)
    model = VOModel(config).eval()
    pair = _inputs(config, batch=1)[0].expand(3, -1, -1, -1)
    out = model(pair, torch.tensor([0, 1, 2]))
    assert (out[0] - out[1]).abs().max() > 1e-3 and (out[1] - out[2]).abs().max() > 1e-3
    none = VOModel(replace(config, embedding="none")).eval()
    out = none(pair)
    torch.testing.assert_close(out[0], out[1], rtol=0, atol=1e-6)
    torch.testing.assert_close(out[1], out[2], rtol=0, atol=1e-6)


def test_missing_action_raises():
    with pytest.raises(ValueError, match="needs the action"):
        VOModel(SMALL)(_inputs(SMALL)[0])


def test_linear_inputs_per_embedding_mode():
    flat = VOModel(replace(SMALL, embedding="none")).flat_features
    assert flat == round(2048 / 6) * 2 * 3  # habitat's rule on SMALL's (2, 3) map: 341 channels

    def fc(**changes):
        return [m.in_features for m in VOModel(replace(SMALL, **changes)).fc]

    assert fc(embedding="none") == [flat, 32]
    assert fc(embedding="fc1") == [flat + 16, 32]
    assert fc(embedding="fc2") == [flat + 16, 32 + 16]
    assert fc(embedding="fc2", fc_layers=3) == [flat + 16, 32 + 16, 32 + 16]
    assert fc(embedding="fc2", fc_layers=1) == [flat + 16]
    assert fc(embedding="fc1", embedding_dim=5) == [flat + 5, 32]


def _fc_inputs(model: VOModel, pair: torch.Tensor, action: torch.Tensor) -> list[torch.Tensor]:
    seen: list[torch.Tensor] = []
    hooks = [fc.register_forward_pre_hook(lambda _m, args: seen.append(args[0].detach().clone())) for fc in model.fc]
    model(pair, action)
    for h in hooks:
        h.remove()
    return seen


def test_dropout_only_between_fcs_and_never_on_the_embedding():
    config = replace(SMALL, embedding="fc2", dropout=0.5)
    model = VOModel(config).train()
    pair, action = _inputs(config, batch=4)
    first, second = _fc_inputs(model, pair, action), _fc_inputs(model, pair, action)
    emb = model.action_embedding[action]
    # FC1 input: features untouched by dropout (GroupNorm has no train/eval difference) and the embedding.
    assert torch.equal(first[0], second[0])
    assert torch.equal(first[0][:, -16:], emb)
    # FC2 input: dropped-out hidden activations, but the embedding arrives intact.
    hidden1, hidden2 = first[1][:, :-16], second[1][:, :-16]
    assert not torch.equal(hidden1, hidden2)
    assert (hidden1 == 0).float().mean() > 0.3
    assert torch.equal(first[1][:, -16:], emb) and torch.equal(second[1][:, -16:], emb)
    model.eval()
    assert torch.equal(model(pair, action), model(pair, action))
    # With one FC there is nothing between FCs: train mode is deterministic.
    single = VOModel(replace(config, fc_layers=1)).train()
    assert torch.equal(single(pair, action), single(pair, action))


def test_embedding_is_deterministic_per_seed():
    torch.manual_seed(1)
    a = VOModel(SMALL).action_embedding
    torch.manual_seed(2)
    b = VOModel(SMALL).action_embedding
    c = VOModel(replace(SMALL, seed=1)).action_embedding
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    expected = torch.randn(3, 16, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, expected)  # N(0, 1) drawn from the config seed


def test_backward_gives_gradients_to_all_parameters():
    config = replace(SMALL, embedding="fc2", dropout=0.0)
    model = VOModel(config).train()
    pair, action = _inputs(config, batch=4)
    model(pair, action).square().mean().backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert torch.count_nonzero(p.grad) > 0, name


def test_batchnorm_encoder_injection():
    model = VOModel(SMALL, norm_layer=nn.BatchNorm2d)
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.encoder.modules())
    assert not any(isinstance(m, nn.GroupNorm) for m in model.encoder.modules())
    pair, action = _inputs(SMALL)
    assert model.train()(pair, action).shape == (3, 4)
    assert model.eval()(pair, action).shape == (3, 4)


def test_state_dict_round_trip_with_weights_only():
    model = VOModel(SMALL).eval()
    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, map_location="cpu", weights_only=True)
    other = VOModel(replace(SMALL, seed=7)).eval()  # different weights and embedding until loaded
    pair, action = _inputs(SMALL)
    assert not torch.allclose(other(pair, action), model(pair, action))
    other.load_state_dict(state)
    assert torch.equal(other.action_embedding, model.action_embedding)
    assert torch.equal(other(pair, action), model(pair, action))


def _obs(batch, h, w, rgb_values, depth_value):
    rgb = np.empty((batch, h, w, 3), dtype=np.uint8)
    rgb[...] = np.array(rgb_values, dtype=np.uint8)
    depth = np.full((batch, h, w, 1), depth_value, dtype=np.float32)
    return {"rgb": rgb, "depth": depth}


def test_stack_pair_channel_order():
    obs_t, obs_t1 = _obs(2, 6, 10, (10, 20, 30), 0.25), _obs(2, 6, 10, (40, 50, 60), 0.75)
    expected = {
        "rgbd": [10, 20, 30, None, 40, 50, 60, None],
        "depth": [None, None],
        "rgb": [10, 20, 30, 40, 50, 60],
    }
    for modalities, values in expected.items():
        pair = stack_pair(obs_t, obs_t1, modalities)
        assert pair.shape == (2, len(values), 6, 10) and pair.dtype == torch.float32
        depths = iter([0.25, 0.75])
        want = [v / 255.0 if v is not None else next(depths) for v in values]
        got = pair.mean(dim=(0, 2, 3))
        assert torch.allclose(got, torch.tensor(want)), modalities
        assert len(pair_channels(modalities)) == len(values)
    assert pair_channels("rgbd") == ("rgb_t.r", "rgb_t.g", "rgb_t.b", "depth_t",
                                     "rgb_t1.r", "rgb_t1.g", "rgb_t1.b", "depth_t1")


def test_stack_pair_keeps_pixels_and_accepts_torch():
    rng = np.random.default_rng(0)
    obs_t = {"rgb": rng.integers(0, 256, (1, 4, 5, 3), dtype=np.uint8),
             "depth": rng.random((1, 4, 5, 1), dtype=np.float32)}
    obs_t1 = {k: torch.from_numpy(v.copy()) for k, v in obs_t.items()}
    pair = stack_pair(obs_t, obs_t1, "rgbd")
    assert pair[0, 1, 2, 3].item() == pytest.approx(obs_t["rgb"][0, 2, 3, 1] / 255.0, rel=1e-6)
    assert pair[0, 3, 2, 3] == obs_t["depth"][0, 2, 3, 0]
    assert torch.equal(pair[:, :4], pair[:, 4:])


def _naive_stack_pair(obs_t, obs_t1, modalities):
    """The reference: every sensor to float32 NCHW (rgb / 255), concatenated frame t then frame t+1."""
    sensors = {"rgbd": ("rgb", "depth"), "rgb": ("rgb",), "depth": ("depth",)}[modalities]
    parts = []
    for obs in (obs_t, obs_t1):
        for sensor in sensors:
            x = torch.as_tensor(obs[sensor]).permute(0, 3, 1, 2).to(torch.float32)
            parts.append(x / 255.0 if sensor == "rgb" else x)
    return torch.cat(parts, dim=1)


@pytest.mark.parametrize("modalities", ["rgbd", "rgb", "depth"])
def test_stack_pair_equals_the_naive_concatenation_bit_for_bit(modalities):
    rng = np.random.default_rng(3)
    obs_t = {"rgb": rng.integers(0, 256, (3, 9, 16, 3), dtype=np.uint8), "depth": rng.random((3, 9, 16, 1))}
    obs_t1 = {"rgb": torch.from_numpy(rng.integers(0, 256, (3, 9, 16, 3), dtype=np.uint8)),
              "depth": torch.from_numpy(rng.random((3, 9, 16, 1), dtype=np.float32))}
    pair = stack_pair(obs_t, obs_t1, modalities)
    assert pair.is_contiguous() and pair.dtype == torch.float32
    assert torch.equal(pair, _naive_stack_pair(obs_t, obs_t1, modalities))


def test_stack_pair_resizes_area_down_and_bilinear_up():
    depth = np.zeros((1, 4, 4, 1), dtype=np.float32)
    depth[0, :2, :2, 0] = 1.0  # top-left 2x2 block
    obs = {"depth": depth}
    down = stack_pair(obs, obs, "depth", size=(2, 2))
    assert down.shape == (1, 2, 2, 2)
    assert torch.allclose(down[0, 0], torch.tensor([[1.0, 0.0], [0.0, 0.0]]))
    half = stack_pair(_obs(1, 360, 640, (0, 0, 0), 0.5), _obs(1, 360, 640, (255, 255, 255), 0.1), "rgbd",
                      size=(PAPER.vo.input_height, PAPER.vo.input_width))
    assert half.shape == (1, 8, 180, 320)
    assert torch.allclose(half.mean(dim=(0, 2, 3)), torch.tensor([0, 0, 0, 0.5, 1, 1, 1, 0.1]))
    up = stack_pair(obs, obs, "depth", size=(8, 8))
    assert up.shape == (1, 2, 8, 8) and 0.0 <= up.min() and up.max() <= 1.0
    assert up[0, 0, 0, 0] == 1.0 and up[0, 0, 7, 7] == 0.0  # bilinear, corners kept
    assert torch.equal(stack_pair(obs, obs, "depth", size=(4, 4))[0, 0], torch.from_numpy(depth[0, :, :, 0]))


def test_stack_pair_rejects_bad_inputs():
    obs = _obs(1, 4, 4, (0, 0, 0), 0.5)
    with pytest.raises(ValueError, match="'rgb'"):
        stack_pair({"depth": obs["depth"]}, obs, "rgbd")
    with pytest.raises(ValueError, match="must be"):
        stack_pair({"depth": obs["depth"][0]}, {"depth": obs["depth"][0]}, "depth")
    with pytest.raises(ValueError, match="differ"):
        stack_pair(obs, _obs(1, 4, 6, (0, 0, 0), 0.5), "rgbd")
    with pytest.raises(ValueError):
        stack_pair(obs, obs, "rgbdx")


def test_vo_action_maps_env_actions():
    assert vo_action(np.array([1, 2, 3])).tolist() == [0, 1, 2]
    assert vo_action(2).item() == 1 and vo_action(torch.tensor([3])).dtype == torch.int64
    with pytest.raises(ValueError, match="1..3"):
        vo_action([0, 1])
    with pytest.raises(ValueError):
        vo_action(4)


def test_config_validation_and_round_trip():
    assert TINY.vo.in_channels == 8 and replace(TINY.vo, modalities="depth").in_channels == 2
    assert (CPU.vo.encoder, CPU.vo.input_height, CPU.vo.input_width) == ("resnet18", 90, 160)
    assert (PAPER.vo.encoder, PAPER.vo.input_height, PAPER.vo.input_width) == ("resnet50", 180, 320)
    assert config_from_dict(PAPER.to_dict()) == PAPER
    for bad in [dict(encoder="resnet34"), dict(modalities="d"), dict(embedding="fc3"), dict(fc_layers=0),
                dict(dropout=1.0), dict(base_planes=7), dict(compression_channels=0), dict(input_height=4)]:
        with pytest.raises(ValueError):
            VOModelConfig(**bad)
