"""Print the recorded values of tests/test_shipped_checkpoints.py for a policy / VO pair about to be shipped.

Runs the test's own two evaluations (the first two `test` episodes, cpu preset, one thread): the policy with
ground-truth egomotion, and the paper's agent (the policy localized by the VO with TTA, learned odometry), and
prints ``GT_POLICY`` and ``LEARNED_VO_AGENT`` as Python literals to paste over the test's. Run it after exporting
the new fp16 checkpoint(s) to mapless/checkpoints/ (defaults), or name others::

    .venv/bin/python scripts/golden_values.py [--policy mapless/checkpoints/policy_cpu.pt]
        [--vo mapless/checkpoints/vo_cpu.pt]
"""

from __future__ import annotations

import argparse

import torch

from mapless.agent import AgentSpec
from mapless.checkpoints import shipped_path
from mapless.config import CPU
from mapless.eval.runner import evaluate_agent
from mapless.task.episodes import generate_split_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default=str(shipped_path("policy")))
    parser.add_argument("--vo", default=str(shipped_path("vo")))
    args = parser.parse_args()
    torch.set_num_threads(1)
    episodes = generate_split_episodes("test", 2, CPU)
    gt = evaluate_agent(AgentSpec("gt-policy", CPU, policy_checkpoint=args.policy), episodes,
                        source="procedural apartment test", progress=False)
    vo = evaluate_agent(AgentSpec("vo", CPU, policy_checkpoint=args.policy, vo_checkpoint=args.vo, tta=True,
                                  odometry="learned"), episodes, source="procedural apartment test", progress=False)
    ids = ", ".join(e["episode_id"] for e in gt.episodes)
    print(f"GT_POLICY = [  # {ids}: steps, collisions, SPL")
    for e in gt.episodes:
        print(f"    ({e['steps']}, {e['collisions']}, {e['spl']!r}),")
    print("]")
    print(f"LEARNED_VO_AGENT = [  # {ids}: steps, collisions, SPL, final localization error (m)")
    for e in vo.episodes:
        print(f"    ({e['steps']}, {e['collisions']}, {e['spl']!r}, {e['localization_error_m']!r}),")
    print("]")


if __name__ == "__main__":
    main()
