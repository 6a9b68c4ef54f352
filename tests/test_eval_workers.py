"""``evaluate_agent(..., workers=N)`` against the one-process evaluation (the naive reference): the same records,
episode for episode, and the same figures; a sampling policy's episode does not depend on the episodes before it."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapless.agent import AgentSpec
from mapless.checkpoints import shipped_path
from mapless.config import CPU
from mapless.errors import MaplessError
from mapless.eval.runner import evaluate_agent
from mapless.task.episodes import generate_split_episodes


@pytest.fixture(scope="module")
def episodes():
    return generate_split_episodes("test", 3, CPU)


def _sampling_policy() -> AgentSpec:
    return AgentSpec("gt-policy", CPU, policy_checkpoint=shipped_path("policy"), deterministic=False, seed=5)


def test_two_workers_give_the_one_process_result_episode_for_episode(episodes, one_thread, tmp_path):
    spec = _sampling_policy()
    one = evaluate_agent(spec, episodes, source="test", seed=5, progress=False, figures_dir=tmp_path / "one")
    two = evaluate_agent(spec, episodes, source="test", seed=5, progress=False, figures_dir=tmp_path / "two",
                         workers=2)
    assert [e["episode_id"] for e in two.episodes] == ["test-0-0", "test-0-1", "test-0-2"]
    assert two.episodes == one.episodes  # steps, collisions, SPL, ... bit for bit
    assert two.aggregate == one.aggregate and two.num_episodes == 3
    assert [Path(p).name for p in two.figures] == [Path(p).name for p in one.figures]
    assert len(two.figures) == 4  # three maps and success vs distance
    two.write_figures()
    assert all(Path(p).stat().st_size > 0 for p in two.figures)
    assert two.policy == one.policy and two.checkpoints == one.checkpoints


def test_a_sampled_episode_does_not_depend_on_the_episodes_run_before_it(episodes, one_thread):
    spec = _sampling_policy()
    all_three = evaluate_agent(spec, episodes, source="test", seed=5, progress=False)
    # episode 2 alone, with the seed it had as index 2 of the run above (seed + index)
    alone = evaluate_agent(spec, episodes[2:], source="test", seed=7, progress=False)
    assert alone.episodes[0] == all_three.episodes[2]
    other_seed = evaluate_agent(spec, episodes[2:], source="test", seed=8, progress=False)
    assert other_seed.episodes[0]["steps"] != alone.episodes[0]["steps"] or \
        other_seed.episodes[0]["path_length"] != alone.episodes[0]["path_length"]  # the seed does reach the draws


def test_workers_below_one_are_refused(episodes):
    with pytest.raises(MaplessError, match="workers must be >= 1"):
        evaluate_agent(AgentSpec("planner", CPU), episodes, source="test", workers=0, progress=False)


@pytest.mark.slow
def test_two_workers_give_the_fused_agent_its_one_process_result(episodes, one_thread):
    spec = AgentSpec("vo", CPU, policy_checkpoint=shipped_path("policy"), vo_checkpoint=shipped_path("vo"),
                     tta=True)  # the README's fused agent: VO + ICP, state carried across steps, reset per episode
    one = evaluate_agent(spec, episodes[:2], source="test", progress=False)
    two = evaluate_agent(spec, episodes[:2], source="test", progress=False, workers=2)
    assert two.episodes == one.episodes and "localization_error_m" in two.episodes[0]
    assert two.odometry == one.odometry
