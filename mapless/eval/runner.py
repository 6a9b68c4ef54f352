"""Evaluation: run an agent on an episode set, collect per-episode metrics, aggregate, write JSON and figures.

Each episode ``i`` runs from ``env.reset(seed=seed + i, options={"episode_index": i})``, so any episode replays
alone and results do not depend on which episodes ran before. The result JSON holds the config, seed, software
versions, per-episode metrics (success, spl, soft_spl, distance_to_goal, geodesic_distance, path_length, steps,
collisions) and their means with 95 % intervals.

``evaluate_agent(..., workers=N)`` spreads the episodes over N spawned processes (blocks of consecutive episodes,
so a worker keeps its house loaded; no GL context is inherited, as in ``mapless.task.vector_env``), each with its
own env and agent built from the same ``AgentSpec``: the result is the one process's, episode for episode.
"""

from __future__ import annotations

import functools
import math
import multiprocessing as mp
import platform
import re
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from mapless.agent import AgentSpec, build_agent
from mapless.config import Config
from mapless.errors import MaplessError
from mapless.eval.result import EvalResult
from mapless.geometry import compose
from mapless.task.env import PointNavEnv
from mapless.task.episodes import Episode
from mapless.task.metrics import mean_ci95

METRICS = ("success", "spl", "soft_spl", "distance_to_goal", "geodesic_distance", "path_length", "steps",
           "collisions")


MAX_MAPS = 12
"""Top-down maps an evaluation with a figures folder draws: those of its first episodes."""

UNIT_METRICS = ("success", "spl", "soft_spl")
"""Metrics in [0, 1]: their intervals are clipped to it."""


class Agent(Protocol):
    """The shape of ``habitat.Agent``."""

    def reset(self) -> None: ...

    def act(self, observations: dict[str, np.ndarray]) -> int: ...


@dataclass
class EpisodeRecord:
    """Metrics and trajectory of one evaluated episode."""

    metrics: dict[str, Any]
    positions_xz: np.ndarray
    """(T + 1, 2) true x-z positions, start included."""
    estimated_xz: np.ndarray | None = None
    """(K, 2) the agent's own estimate of its positions in the world frame (agents that estimate their pose)."""
    frames: list[dict[str, np.ndarray]] = field(default_factory=list)
    """With ``record_frames``: the observations of every step, the first included (for GIFs)."""
    actions: list[int] = field(default_factory=list)
    """The actions taken, in order."""
    collided: np.ndarray | None = None
    """(T,) bool: step t + 1 was blocked by an obstacle (the env's ``info["collided"]``)."""
    distances_m: list[float] = field(default_factory=list)
    """Geodesic distance to the goal at the start and after every step."""


def run_episode(env: PointNavEnv, agent: Agent, index: int, seed: int, *,
                record_frames: bool = False) -> EpisodeRecord:
    """Run episode ``index`` from ``env.reset(seed=seed + index)`` to its end; returns its metrics, true
    trajectory, actions and (``record_frames``) observations."""
    obs, info = env.reset(seed=seed + index, options={"episode_index": index})
    agent.reset()
    reseed = getattr(agent, "reseed", None)
    if reseed is not None:  # an agent that samples: its draws depend on the episode, not on the ones before
        reseed(seed + index)
    positions = [info["pose"][[0, 2]]]
    frames = [obs] if record_frames else []
    actions: list[int] = []
    collided: list[bool] = []
    distances = [float(info["distance_to_goal"])]
    start_yaw = float(info["pose"][3])
    done = False
    while not done:
        action = int(agent.act(obs))
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        collided.append(bool(info["collided"]))
        distances.append(float(info["distance_to_goal"]))
        positions.append(info["pose"][[0, 2]])
        if record_frames:
            frames.append(obs)
        done = terminated or truncated
    metrics = {
        "episode_id": info["episode_id"],
        "scene_id": info["scene_id"],
        "success": info["success"],
        "spl": info["spl"],
        "soft_spl": info["soft_spl"],
        "distance_to_goal": info["distance_to_goal"],
        "geodesic_distance": info["geodesic_distance"],
        "path_length": info["path_length"],
        "steps": info["steps"],
        "collisions": info["collisions"],
    }
    status = getattr(agent, "odometry_status", None)
    if status:  # how each step's egomotion was estimated ('icp', 'learned', 'prior:gate', ...)
        metrics["odometry_status"] = dict(sorted(status.items()))
    unstuck = getattr(agent, "unstuck_steps", None)
    if unstuck is not None:  # argmax forwards turned into turns (decode.unstick_after)
        metrics["unstuck_steps"] = unstuck
    estimated = getattr(agent, "estimated_trajectory_xz", None)
    if estimated is not None:
        # The agent's estimate lives in its start frame (start at the origin, yaw 0): place it in the world.
        start = np.array([positions[0][0], 0.0, positions[0][1], start_yaw])
        est = np.array([compose(start, [p[0], 0.0, p[1], 0.0])[[0, 2]] for p in estimated])
        # Estimate k is the agent's belief at its k-th act() call, i.e. at true position k; the last step (after
        # the last act) is never estimated.
        metrics["localization_error_m"] = float(np.linalg.norm(est[-1] - positions[len(est) - 1]))
        estimated = est
    return EpisodeRecord(metrics=metrics, positions_xz=np.array(positions), estimated_xz=estimated, frames=frames,
                         actions=actions, collided=np.array(collided, dtype=bool), distances_m=distances)


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean and 95 % interval of every metric over episodes (and of the localization error when the agent
    estimates its own trajectory)."""
    out = {m: mean_ci95([e[m] for e in episodes], upper=1.0 if m in UNIT_METRICS else math.inf) for m in METRICS}
    if episodes and all("localization_error_m" in e for e in episodes):
        out["localization_error_m"] = mean_ci95([e["localization_error_m"] for e in episodes])
    return out


def software_versions() -> dict[str, str]:
    import gymnasium
    import moderngl
    import torch

    from mapless import __version__

    return {
        "mapless": __version__,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "moderngl": moderngl.__version__,
        "platform": platform.platform(),
    }


def evaluate(
    env: PointNavEnv,
    agent: Agent,
    *,
    agent_name: str,
    count: int | None = None,
    seed: int = 0,
    figures_dir: str | Path | None = None,
    max_maps: int = MAX_MAPS,
    progress: bool = True,
) -> EvalResult:
    """Evaluate ``agent`` on the first ``count`` episodes of ``env`` (all by default). With ``figures_dir``, the
    result names top-down maps of the first ``max_maps`` episodes and a success-vs-distance plot there, which
    ``result.write_figures()`` writes: after the result itself, so that no figure can lose it. Map file names
    hold the episode's index and its id reduced to a safe slug (``figure_name``): ids come from data, never paths."""
    n = len(env.episodes) if count is None else min(count, len(env.episodes))
    records = []
    maps = []
    bar = tqdm(range(n), desc=f"eval {agent_name}", file=sys.stderr, disable=not progress)
    for i in bar:
        rec = run_episode(env, agent, i, seed)
        records.append(rec.metrics)
        if figures_dir is not None and i < max_maps:
            maps.append(_map_of(env, rec))
        _show_running(bar, records)
    return _result(env.config, agent_name, seed, records, maps, figures_dir)


def _map_of(env: PointNavEnv, rec: EpisodeRecord) -> tuple:
    """What an episode's top-down map needs: its record (without frames), the house's grid and the goal."""
    return (replace(rec, frames=[]), env.scene.navgrid, env.goal_position[[0, 2]].copy())


def _show_running(bar: tqdm, records: list[dict[str, Any]]) -> None:
    if records:
        bar.set_postfix(success=f"{np.mean([r['success'] for r in records]):.3f}",
                        spl=f"{np.mean([r['spl'] for r in records]):.3f}")


def _result(config: Config, agent_name: str, seed: int, records: list[dict[str, Any]], maps: list[tuple],
            figures_dir: str | Path | None) -> EvalResult:
    """The result of ``records`` (episode order), naming the figures its ``write_figures`` will draw: the maps'
    episodes, then success vs distance. Figures are written only after the result itself (and only once every
    episode has run), so a failed run leaves earlier figures untouched and no figure can lose a result."""
    from mapless.eval.figures import plot_success_vs_distance, plot_topdown

    jobs = []
    for i, (rec, grid, goal_xz) in enumerate(maps):
        path = Path(figures_dir) / figure_name(i, rec.metrics["episode_id"])
        jobs.append((str(path), functools.partial(
            plot_topdown, grid, path, true_xz=rec.positions_xz, estimated_xz=rec.estimated_xz,
            start_xz=rec.positions_xz[0], goal_xz=goal_xz, success_distance_m=config.task.success_distance_m,
            episode=rec.metrics, agent_name=agent_name, collided=rec.collided)))
    if figures_dir is not None and records:
        path = Path(figures_dir) / "success_vs_distance.png"
        jobs.append((str(path), functools.partial(plot_success_vs_distance, records, path, agent_name=agent_name)))
    return EvalResult(agent=agent_name, preset=config.name, seed=seed, num_episodes=len(records),
                      aggregate=aggregate(records), episodes=records, figures=[p for p, _ in jobs],
                      config=config.to_dict(), versions=software_versions(), figure_jobs=jobs)


# A worker process's env and agent (``evaluate_agent`` with workers > 1), built once by its pool initializer.
_worker: dict[str, Any] = {}


def _worker_start(spec: AgentSpec, episodes: list[Episode], scenes_dir: str | Path | None, source: str,
                  threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    try:
        env = PointNavEnv(spec.config, episodes, scenes_dir=scenes_dir, sensors=spec.needs_sensors, source=source)
        _worker.update(env=env, agent=build_agent(spec, env))
    except Exception as error:  # raised by the first job: an initializer that raises makes the pool respawn forever
        _worker["error"] = error


def _worker_run(job: tuple[range, int, int]) -> list[tuple[dict[str, Any], tuple | None]]:
    """Episodes ``indices`` in order: each one's metrics, and its map's inputs where its index < ``max_maps``."""
    indices, seed, max_maps = job
    if "error" in _worker:
        raise _worker["error"]
    env, agent = _worker["env"], _worker["agent"]
    out = []
    for i in indices:
        rec = run_episode(env, agent, i, seed)
        out.append((rec.metrics, _map_of(env, rec) if i < max_maps else None))
    return out


def _evaluate_parallel(spec: AgentSpec, episodes: list[Episode], *, workers: int, scenes_dir: str | Path | None,
                       source: str, seed: int, figures_dir: str | Path | None, max_maps: int,
                       progress: bool) -> EvalResult:
    n = len(episodes)
    block = max(1, math.ceil(n / (8 * workers)))  # ~8 blocks per worker: short idle tails, few house loads
    jobs = [(range(s, min(n, s + block)), seed, max_maps if figures_dir is not None else 0)
            for s in range(0, n, block)]
    import torch

    threads = max(1, min(torch.get_num_threads(), (mp.cpu_count() or 1) // workers))
    records: list[dict[str, Any]] = []
    maps = []
    with (tqdm(total=n, desc=f"eval {spec.name} ({workers} workers)", file=sys.stderr, disable=not progress) as bar,
          mp.get_context("spawn").Pool(workers, initializer=_worker_start,
                                       initargs=(spec, episodes, scenes_dir, source, threads)) as pool):
        for done in pool.imap(_worker_run, jobs):  # in order: the records keep the episodes' order
            for metrics, map_inputs in done:
                records.append(metrics)
                if map_inputs is not None:
                    maps.append(map_inputs)
            bar.update(len(done))
            _show_running(bar, records)
    return _result(spec.config, spec.name, seed, records, maps, figures_dir)


FIGURE_ID_CHARS = 40
"""At most this many characters of an episode id go into a figure's file name."""


def figure_name(index: int, episode_id: Any) -> str:
    """``episode_<index>_<slug>.png``: the id's letters, digits, '_' and '-' (other runs of characters become one
    '-'), at most ``FIGURE_ID_CHARS`` of them; the index alone keeps names distinct. An id such as
    ``../../victim`` or one with a NUL byte can never name a path outside the figures folder."""
    slug = re.sub(r"[^A-Za-z0-9_-]+", "-", str(episode_id)).strip("-")[:FIGURE_ID_CHARS].strip("-")
    return f"episode_{index:03d}_{slug}.png" if slug else f"episode_{index:03d}.png"


def evaluate_agent(
    spec: AgentSpec,
    episodes: list[Episode],
    *,
    source: str,
    family: str | None = None,
    scenes_dir: str | Path | None = None,
    seed: int = 0,
    figures_dir: str | Path | None = None,
    progress: bool = True,
    workers: int = 1,
) -> EvalResult:
    """Build the env and ``spec``'s agent for ``episodes`` and evaluate it (``evaluate``); the result records the
    episodes' ``source`` (and procedural ``family``) and describes the agent's checkpoints. ``workers`` > 1: the
    episodes run in that many spawned processes, each with its own env and agent (torch threads: this process's,
    at most the CPU count / ``workers`` each), with the same result; spawned, so a calling script needs Python's
    usual ``if __name__ == "__main__":`` guard. What ``mapless eval`` runs; benchmarks call it directly."""
    if workers < 1:
        raise MaplessError(f"evaluate_agent: workers must be >= 1, got {workers}")
    if workers > 1 and len(episodes) > 1:
        result = _evaluate_parallel(spec, episodes, workers=min(workers, len(episodes)), scenes_dir=scenes_dir,
                                    source=source, seed=seed, figures_dir=figures_dir, max_maps=MAX_MAPS,
                                    progress=progress)
    else:
        env = PointNavEnv(spec.config, episodes, scenes_dir=scenes_dir, sensors=spec.needs_sensors, source=source)
        try:
            result = evaluate(env, build_agent(spec, env), agent_name=spec.name, seed=seed,
                              figures_dir=figures_dir, progress=progress)
        finally:
            env.close()
    result.episodes_source = source
    result.episodes_family = family
    described = spec.describe()
    result.checkpoints, result.policy, result.vo = described["checkpoints"], described["policy"], described["vo"]
    result.odometry = described["odometry"]
    return result
