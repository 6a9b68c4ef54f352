"""ResNet builders: torchvision parameter counts, output shapes, GroupNorm defaults, norm injection, zero init."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from mapless.nets.resnet import (
    BasicBlock,
    Bottleneck,
    ResNet,
    feature_size,
    group_norm,
    resnet18,
    resnet50,
    resnet_tiny,
)

BUILDERS = [resnet18, resnet50, resnet_tiny]


def _count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def test_full_width_matches_torchvision_parameter_counts():
    # torchvision resnet18 / resnet50 (3 input channels) have 11,689,512 / 25,557,032 parameters, of which the
    # classifier takes 512*1000+1000 / 2048*1000+1000; BatchNorm and GroupNorm both hold 2 parameters per channel.
    assert _count(resnet18(3, base_planes=64, norm_layer=nn.BatchNorm2d)) == 11_689_512 - 513_000
    assert _count(resnet50(3, base_planes=64, norm_layer=nn.BatchNorm2d)) == 25_557_032 - 2_049_000
    assert _count(resnet18(3, base_planes=64)) == 11_689_512 - 513_000


@pytest.mark.parametrize("builder", BUILDERS)
@pytest.mark.parametrize("hw", [(64, 64), (90, 160), (41, 75)])
def test_output_shape_is_feature_size(builder, hw):
    model = builder(5, base_planes=8)
    out = model(torch.randn(2, 5, *hw))
    expansion = 4 if builder is resnet50 else 1
    assert model.out_channels == 8 * 8 * expansion
    assert out.shape == (2, model.out_channels, *feature_size(*hw))
    assert out.dtype == torch.float32


def test_feature_size_is_about_one_32nd():
    assert feature_size(256, 256) == (8, 8)
    assert feature_size(180, 320) == (6, 10)
    assert feature_size(90, 160) == (3, 5)
    assert feature_size(1, 1) == (1, 1)


def test_half_width_resnet_widths():
    assert resnet18(8).out_channels == 256
    assert resnet50(8).out_channels == 1024
    assert resnet_tiny(8).out_channels == 64


@pytest.mark.parametrize("builder,groups", [(resnet18, 16), (resnet50, 16), (resnet_tiny, 4)])
def test_default_norm_is_groupnorm_with_half_base_groups(builder, groups):
    norms = [m for m in builder(4).modules() if isinstance(m, (nn.GroupNorm, nn.BatchNorm2d))]
    assert norms and all(isinstance(m, nn.GroupNorm) and m.num_groups == groups for m in norms)


@pytest.mark.parametrize("builder", BUILDERS)
def test_batchnorm_injection_builds_and_runs(builder):
    model = builder(4, base_planes=8, norm_layer=nn.BatchNorm2d)
    assert not any(isinstance(m, nn.GroupNorm) for m in model.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())
    x = torch.randn(3, 4, 48, 64)
    model.train()
    model(x)
    assert model.layer1[0].norm1.num_batches_tracked.item() == 1
    model.eval()
    assert model(x).shape == (3, model.out_channels, 2, 2)


def test_group_norm_factory():
    norm = group_norm(4)(32)
    assert isinstance(norm, nn.GroupNorm) and norm.num_groups == 4 and norm.num_channels == 32
    with pytest.raises(ValueError):
        group_norm(0)
    with pytest.raises(ValueError):
        resnet_tiny(3, base_planes=8, norm_layer=group_norm(3))  # 8 channels in 3 groups


@pytest.mark.parametrize("builder", BUILDERS)
@pytest.mark.parametrize("norm_layer", [None, nn.BatchNorm2d])
def test_zero_init_residual_zeroes_last_norm_of_each_block(builder, norm_layer):
    blocks = [m for m in builder(3, base_planes=8, norm_layer=norm_layer, zero_init_residual=True).modules()
              if isinstance(m, (BasicBlock, Bottleneck))]
    assert len(blocks) == {resnet18: 8, resnet50: 16, resnet_tiny: 4}[builder]
    for block in blocks:
        last = block.norm3 if isinstance(block, Bottleneck) else block.norm2
        assert torch.all(last.weight == 0)
        assert torch.all(block.norm1.weight == 1)
    plain = [m for m in builder(3, base_planes=8, norm_layer=norm_layer).modules()
             if isinstance(m, (BasicBlock, Bottleneck))]
    assert all(torch.all(b.last_norm().weight == 1) for b in plain)


def test_zero_init_blocks_are_identity_after_the_downsample():
    # With the residual branch zeroed, a block without downsample returns relu(x) = x for a non-negative input.
    model = resnet_tiny(3, base_planes=8, zero_init_residual=True)
    block = model.layer1[0]
    assert block.downsample is None
    x = torch.rand(2, 8, 10, 10)
    assert torch.allclose(block(x), x)


def test_invalid_arguments_raise():
    with pytest.raises(ValueError):
        ResNet(BasicBlock, [1, 1, 1], 3)
    with pytest.raises(ValueError):
        BasicBlock(8, 8, stride=3)
    with pytest.raises(ValueError):
        resnet18(3, norm_layer=lambda c: nn.GroupNorm(1, c, affine=False), zero_init_residual=True)


def test_backward_reaches_every_parameter():
    model = resnet18(3, base_planes=8)
    model(torch.randn(2, 3, 64, 64)).square().mean().backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.count_nonzero(p.grad) > 0, name
