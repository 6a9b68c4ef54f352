"""``mapless demo``: an agent on one episode in each of the first N test houses, with its result JSON, a top-down
map per episode and a GIF of the first episode (what the agent saw, and where it thought it was)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mapless.agent import AgentSpec, build_agent
from mapless.eval.figures import describe_map_key, gif_map_key, map_frames, write_episode_gif
from mapless.eval.result import EvalResult
from mapless.eval.runner import evaluate_agent, run_episode
from mapless.task.env import PointNavEnv
from mapless.task.episodes import Episode, generate_split_episodes


def demo_episodes(houses: int, spec: AgentSpec) -> list[Episode]:
    """The first episode of each of the first ``houses`` test houses: the same episodes ``mapless eval --split
    test`` runs first in each house, spread over houses of every size rather than several in one."""
    per = spec.config.episodes.episodes_per_scene
    return generate_split_episodes("test", houses * per, spec.config)[::per]


def run_demo(spec: AgentSpec, houses: int, out: Path) -> EvalResult:
    """Evaluate ``spec``'s agent on ``demo_episodes``; write ``out/result.json``, ``out/figures/`` and
    ``out/episode_000.gif``, saying on stderr what ran and where it went."""
    episodes = demo_episodes(houses, spec)
    geodesic = [e.geodesic_distance for e in episodes]
    print(f"mapless demo: {len(episodes)} test episodes, one in each of {len(episodes)} houses "
          f"({episodes[0].scene_id} ... {episodes[-1].scene_id}), geodesic {np.mean(geodesic):.1f} m mean "
          f"[{min(geodesic):.1f}, {max(geodesic):.1f}]", file=sys.stderr)
    result = evaluate_agent(spec, episodes, source="procedural apartment test (demo: first episode per house)",
                            family="apartment", figures_dir=out / "figures")
    result.write(out / "result.json")
    print(result.summary(), file=sys.stderr)
    for failure in result.write_figures():
        print(f"mapless demo: warning: {failure}", file=sys.stderr)
    gif = out / "episode_000.gif"
    _episode_gif(spec, episodes[0], gif)
    print(f"wrote {out / 'result.json'}, {len(result.figures)} figures in {out / 'figures'} and {gif} "
          f"(noisy RGB | depth | map: {describe_map_key(gif_map_key(spec.name))})", file=sys.stderr)
    return result


def _episode_gif(spec: AgentSpec, episode: Episode, path: Path) -> None:
    """Episode 0 of the demo again (same seed, so the same run), recording what the agent saw."""
    env = PointNavEnv(spec.config, [episode], source="procedural test")
    try:
        record = run_episode(env, build_agent(spec, env), 0, seed=0, record_frames=True)
        maps = map_frames(env.scene.navgrid, record.positions_xz, spec.config.camera.height,
                          estimated_xz=record.estimated_xz, goal_xz=env.goal_position[[0, 2]],
                          success_distance_m=spec.config.task.success_distance_m, collided=record.collided)
    finally:
        env.close()
    write_episode_gif([f["rgb"] for f in record.frames], [f["depth"] for f in record.frames], path, maps=maps,
                      actions=record.actions, distances_m=record.distances_m, map_key=gif_map_key(spec.name))
