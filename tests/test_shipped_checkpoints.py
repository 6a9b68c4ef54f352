"""The trained cpu checkpoints shipped in mapless/checkpoints/ (what `mapless demo` and warm starts use): present,
small enough for git, of the cpu preset, and navigating exactly as they did when they were measured.

The recorded numbers are those of the shipped pair's 200-episode `test` evaluation (`mapless eval --agent
gt-policy` / `--agent vo --tta`, README "Results"): a change to the simulator, the goal tracking, the networks or
the checkpoints that alters what the agents do makes these fail. ``scripts/golden_values.py`` prints the values
for a new pair to ship."""

from __future__ import annotations

import pytest
import torch

from mapless.agent import AgentSpec
from mapless.checkpoints import SHIPPED
from mapless.errors import MaplessError
from mapless.checkpoints import shipped_path
from mapless.config import CPU
from mapless.eval.runner import evaluate_agent
from mapless.policy.model import read_policy_checkpoint
from mapless.task.episodes import generate_split_episodes
from mapless.vo.model import read_vo_checkpoint

MAX_BYTES = 50 * 2**20

GT_POLICY = [  # test-0-0, test-0-1: steps, collisions, SPL
    (35, 6, 0.717870125391801),
    (36, 9, 0.6675776452650732),
]
"""The shipped policy with ground-truth egomotion on the first two test episodes."""

LEARNED_VO_AGENT = [  # test-0-0, test-0-1: steps, collisions, SPL, final localization error (m)
    (38, 6, 0.6947881578365585, 0.14056612827676548),
    (36, 9, 0.6675776452650732, 0.07367592943102895),
]
"""The paper's agent (the shipped policy localized by the shipped VO with TTA) on the same episodes."""


@pytest.mark.parametrize("kind", sorted(SHIPPED))
def test_shipped_checkpoint_is_present_small_and_float16(kind):
    path = shipped_path(kind)
    assert path is not None, f"mapless/checkpoints/{SHIPPED[kind]} is missing"
    assert path.stat().st_size <= MAX_BYTES
    state = read_vo_checkpoint(path) if kind == "vo" else read_policy_checkpoint(path)
    assert state["optimizer"] == {} and state["rng"] == []
    assert {v.dtype for v in state["model"].values() if v.is_floating_point()} == {torch.float16}
    assert state["config"]["name"] == "cpu"


@pytest.fixture(scope="module")
def first_test_episodes():
    return generate_split_episodes("test", 2, CPU)


def test_the_shipped_policy_navigates_the_first_test_episodes_as_measured(first_test_episodes, one_thread):
    spec = AgentSpec("gt-policy", CPU, policy_checkpoint=shipped_path("policy"))
    result = evaluate_agent(spec, first_test_episodes, source="procedural apartment test", progress=False)
    got = [(e["steps"], e["collisions"], e["spl"]) for e in result.episodes]
    assert [e["episode_id"] for e in result.episodes] == ["test-0-0", "test-0-1"]
    assert [(s, c) for s, c, _ in got] == [(s, c) for s, c, _ in GT_POLICY]
    assert [spl for *_, spl in got] == pytest.approx([spl for *_, spl in GT_POLICY], abs=1e-9)


@pytest.mark.slow
def test_the_paper_agent_with_the_shipped_pair_navigates_as_measured(first_test_episodes, one_thread):
    spec = AgentSpec("vo", CPU, policy_checkpoint=shipped_path("policy"), vo_checkpoint=shipped_path("vo"),
                     tta=True, odometry="learned")
    result = evaluate_agent(spec, first_test_episodes, source="procedural apartment test", progress=False)
    got = [(e["steps"], e["collisions"], e["spl"], e["localization_error_m"]) for e in result.episodes]
    assert [(s, c) for s, c, *_ in got] == [(s, c) for s, c, *_ in LEARNED_VO_AGENT]
    assert [x for g in got for x in g[2:]] == pytest.approx([x for w in LEARNED_VO_AGENT for x in w[2:]], abs=1e-6)
    assert result.agent == "vo-tta" and result.odometry["kind"] == "learned" and not result.odometry["beyond_paper"]


def test_shipped_finds_the_checkpoints_from_any_working_directory(tmp_path, monkeypatch):
    from mapless.checkpoints import demo_checkpoints, shipped

    monkeypatch.chdir(tmp_path)  # the README's snippet runs from anywhere, not only the repo root
    for kind in ("vo", "policy"):
        assert shipped(kind).is_file() and shipped(kind).is_absolute()
    assert demo_checkpoints("cpu") == (shipped("vo"), shipped("policy"), "shipped")
    assert demo_checkpoints("tiny")[:2] == (None, None) and "preset 'cpu'" in demo_checkpoints("tiny")[2]
    with pytest.raises(MaplessError, match="unknown checkpoint kind"):
        shipped("map")
    with pytest.raises(MaplessError, match="both --vo-checkpoint and --policy-checkpoint"):
        demo_checkpoints("cpu", vo="x.pt")
