"""How often does a policy act as the heuristic planner would, at the policy's own states: its argmax against the
planner's one action, and against the planner's accepted set at several margins (``--teacher-margin``)?

The policy drives (ground-truth localization, the cpu preset's full noise) on ``--episodes`` episodes of
``--split``; at every step the planner, on the env's true state, names its action and its accepted set
(``mapless.task.oracles.acceptable_actions``: its own action and every motion whose best "turns, then forward"
primitive ends within the margin of the best one's geodesic distance). Prints one JSON object: the share of steps
whose policy action is the planner's (``hard_agreement``) or inside its set (``in_set``, per margin), the sets' mean
size, and the episodes' mean SPL. A hard teacher pushes on every step outside ``hard_agreement``; a set-valued one
only outside ``in_set``.

    .venv/bin/python experiments/teacher_agreement.py --episodes 30
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

from mapless.agent import AgentSpec, build_agent
from mapless.checkpoints import shipped_path
from mapless.config import get_preset
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes
from mapless.task.oracles import HeuristicPlanner


def agreement(policy: str, split: str, episodes: int, margins: list[float], preset: str = "cpu") -> dict:
    config = get_preset(preset)
    env = PointNavEnv(config, generate_split_episodes(split, episodes, config))
    spec = AgentSpec("gt-policy", config, policy_checkpoint=policy)
    counts: Counter = Counter()
    sizes: Counter = Counter()
    spl = 0.0
    for i in range(episodes):
        obs, info = env.reset(seed=i, options={"episode_index": i})
        agent, planner = build_agent(spec, env), HeuristicPlanner(env)
        agent.reset()
        done = False
        while not done:
            action, expert = int(agent.act(obs)), planner.act()
            counts["steps"] += 1
            counts["hard"] += action == expert
            for m in margins:
                mask = planner.acceptable(expert, m)
                counts[m] += mask >> action & 1
                sizes[m] += mask.bit_count()
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        spl += info["spl"]
    env.close()
    steps = counts["steps"]
    return {"policy": policy, "split": split, "episodes": episodes, "steps": steps, "spl": spl / episodes,
            "hard_agreement": counts["hard"] / steps,
            "in_set": {str(m): counts[m] / steps for m in margins},
            "mean_set_size": {str(m): sizes[m] / steps for m in margins}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default=str(shipped_path("policy")))
    parser.add_argument("--split", default="val")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--margins", type=float, nargs="+", default=[0.0, 0.02, 0.05, 0.1, 0.25])
    args = parser.parse_args()
    print(json.dumps(agreement(args.policy, args.split, args.episodes, args.margins), indent=2))


if __name__ == "__main__":
    main()
