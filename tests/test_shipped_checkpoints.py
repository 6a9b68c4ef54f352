"""The trained cpu checkpoints shipped in mapless/checkpoints/ (what `mapless demo` and warm starts use): present,
small enough for git, of the cpu preset, and a working VO agent together."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mapless.agent import PolicyAgent, VOEgomotion
from mapless.cli import SHIPPED, shipped_checkpoint
from mapless.config import CPU
from mapless.policy.train import load_policy_checkpoint, read_policy_checkpoint
from mapless.vo.train import load_vo_checkpoint, read_checkpoint

MAX_BYTES = 50 * 2**20


@pytest.mark.parametrize("kind", sorted(SHIPPED))
def test_shipped_checkpoint_is_present_small_and_float16(kind):
    path = shipped_checkpoint(kind)
    assert path is not None, f"mapless/checkpoints/{SHIPPED[kind]} is missing"
    assert path.stat().st_size <= MAX_BYTES
    state = read_checkpoint(path) if kind == "vo" else read_policy_checkpoint(path)
    assert state["optimizer"] == {} and state["rng"] == []
    assert {v.dtype for v in state["model"].values() if v.is_floating_point()} == {torch.float16}


def test_shipped_pair_is_a_cpu_vo_agent_that_acts():
    policy, policy_config = load_policy_checkpoint(shipped_checkpoint("policy"))
    vo, vo_config = load_vo_checkpoint(shipped_checkpoint("vo"))
    assert policy_config.name == vo_config.name == "cpu"
    assert policy_config.camera == vo_config.camera == CPU.camera
    rng = np.random.default_rng(0)
    h, w = CPU.camera.height, CPU.camera.width

    def frame() -> dict[str, np.ndarray]:
        return {"rgb": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                "depth": rng.random((h, w, 1), dtype=np.float32),
                "pointgoal": np.array([5.0, 0.3], dtype=np.float32)}

    agent = PolicyAgent(policy, CPU, VOEgomotion(vo, tta=True))
    agent.reset()
    actions = [agent.act(frame()) for _ in range(3)]
    assert all(a in (0, 1, 2, 3) for a in actions)
