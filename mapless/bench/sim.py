"""Simulator throughput: raw render FPS, single-env steps/s and vector-env aggregate steps/s per preset.

For each preset, on one typical procedural test house (the one of median triangle count among the first
``CANDIDATE_SCENES`` test houses) and ``N_EPISODES`` episodes generated in it:

* ``raw_render_fps``: ``Renderer.render_clean`` at a new random navigable pose every frame (uniform yaw), numpy
  readback included;
* ``single_env_steps_per_s``: one in-process ``PointNavEnv`` with the preset's full actuation and sensor noise,
  random actions among MOVE_FORWARD / TURN_LEFT / TURN_RIGHT (no STOP); episodes that hit the step limit are reset
  inside the timed loop (the reset time counts, only steps are counted);
* ``vector_env_steps_per_s``: a ``VectorPointNavEnv`` of ``n_envs`` worker processes hosting ``envs_per_worker``
  envs each (``ceil(steps / total envs)`` batched steps, so about ``steps`` env steps per run), all envs counted,
  returned observation copies included.

Raw render and single env run in **one** spawned helper process under one ``LP_NUM_THREADS`` setting
(``single_lp_num_threads``; None leaves it as inherited, and unset means Mesa's default of one rasterizer thread per
core, the fair choice for a single process that may use every core); their runs alternate so machine drift hits
both alike. The helper is a fresh process so that the setting holds even when the caller already made a GL
context. The vector env has its own setting (``vector_lp_num_threads``, default 0: each worker rasterizes in its own
thread, the processes give the parallelism). Each figure is the median of ``repeats`` timed runs, all runs
reported, after a short warm-up.

``bench_sim`` is the single entry point (the CLI prints ``json.dumps`` of its result); progress goes to stderr.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

import numpy as np

from mapless import __version__
from mapless.config import Config, get_preset
from mapless.scenes.catalog import Scene, load_scene
from mapless.scenes.procedural import House, generate_house
from mapless.sim.renderer import Renderer
from mapless.task.env import PointNavEnv
from mapless.task.episodes import Episode, generate_scene_episodes
from mapless.task.vector_env import VectorPointNavEnv

CANDIDATE_SCENES = 9
"""The benchmark house is the median-triangle-count one of this many first test houses (the very first is a
two-room house, not typical)."""
N_EPISODES = 4
"""Episodes per env, all in the benchmark house."""
WARMUP_FRAMES = 20
"""Untimed frames (or steps) before the timed runs: shader JIT and first-use allocations."""


def bench_sim(
    preset_names: tuple[str, ...] | list[str] = ("cpu", "paper"),
    steps: int = 300,
    repeats: int = 3,
    *,
    n_envs: int = 2,
    envs_per_worker: int = 2,
    single_lp_num_threads: int | None = None,
    vector_lp_num_threads: int | None = 0,
    seed: int = 0,
) -> dict[str, Any]:
    """Benchmark each preset (module docstring) and return one JSON-serialisable dict: machine and version
    facts, arguments, and per preset the medians, all runs, the ratios env/raw and vector/single, resolution,
    triangle count, renderer string and the LP_NUM_THREADS of each measurement (a string, or None where it was
    unset: Mesa's default, one rasterizer thread per core). Raises ValueError on an unknown preset or a count < 1."""
    if steps < 1 or repeats < 1 or n_envs < 1 or envs_per_worker < 1:
        raise ValueError(f"steps={steps}, repeats={repeats}, n_envs={n_envs}, envs_per_worker={envs_per_worker}: "
                         "each must be >= 1")
    configs = [get_preset(name) for name in preset_names]
    result: dict[str, Any] = {
        "mapless_version": __version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)),
        "steps": steps,
        "repeats": repeats,
        "n_envs": n_envs,
        "envs_per_worker": envs_per_worker,
        "seed": seed,
        "presets": {},
    }
    for config in configs:
        result["presets"][config.name] = _bench_preset(
            config, steps, repeats, n_envs, envs_per_worker, single_lp_num_threads, vector_lp_num_threads, seed
        )
    return result


def benchmark_house(config: Config) -> tuple[Scene, list[House]]:
    """The loaded benchmark house (median triangle count among the first ``CANDIDATE_SCENES`` test houses) and
    the candidate houses, fewest triangles first."""
    start, _ = config.houses.seed_range("test")
    houses = sorted((generate_house(s, config.houses) for s in range(start, start + CANDIDATE_SCENES)),
                    key=lambda h: (len(h.mesh.faces), h.seed))
    return load_scene(houses[len(houses) // 2].scene_id, config), houses


def _bench_preset(
    config: Config, steps: int, repeats: int, n_envs: int, per_worker: int, single_lp: int | None,
    vector_lp: int | None, seed: int,
) -> dict[str, Any]:
    cam = config.camera
    _log(f"[bench_sim] {config.name}: picking the benchmark house among {CANDIDATE_SCENES} test houses")
    scene, houses = benchmark_house(config)
    episodes = generate_scene_episodes(scene, N_EPISODES, config.episodes, config.navgrid.island_radius_min_m,
                                       np.random.default_rng([seed, 0]), id_prefix="bench-")
    _log(f"[bench_sim] {config.name} {cam.width}x{cam.height}: raw render + single env ({repeats} x {steps})")
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        single = pool.submit(_measure_single_process, config, episodes, steps, repeats, seed, single_lp).result()
    _log(f"[bench_sim] {config.name}: {n_envs}-process vector env, {per_worker} envs each ({repeats} x {steps})")
    vector_runs = _measure_vector(config, episodes, steps, repeats, n_envs, per_worker, vector_lp, seed)
    raw = _summary(single["raw_render_fps"])
    env = _summary(single["single_env_steps_per_s"])
    vec = _summary(vector_runs)
    return {
        "resolution": {"width": cam.width, "height": cam.height},
        "scene_id": scene.scene_id,
        "triangles": single["triangles"],
        "candidate_scene_triangles": {h.scene_id: len(h.mesh.faces) for h in houses},
        "gl_renderer": single["gl_renderer"],
        "gl_version": single["gl_version"],
        "single_process_LP_NUM_THREADS": single["LP_NUM_THREADS"],
        "raw_render_fps": raw,
        "single_env_steps_per_s": env,
        "vector_env_steps_per_s": {**vec, "n_processes": n_envs, "envs_per_worker": per_worker,
                                   "LP_NUM_THREADS": _lp_string(vector_lp)},
        "ratio_env_to_raw": env["median"] / raw["median"],
        "ratio_vector_to_single": vec["median"] / env["median"],
        "config": config.to_dict(),
    }


def _measure_single_process(
    config: Config, episodes: list[Episode], steps: int, repeats: int, seed: int, lp_num_threads: int | None
) -> dict[str, Any]:
    """Runs in the spawned helper: alternating timed runs of raw rendering and of one env, same GL context."""
    if lp_num_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(lp_num_threads)  # before the first context is made
    rng = np.random.default_rng([seed, 1])
    env = PointNavEnv(config, episodes)
    env.reset(seed=seed)
    scene = env.scene
    renderer = Renderer(config.camera, config.sensor_noise)
    renderer.set_scene(scene.mesh)
    poses = np.array(
        [[*scene.navgrid.sample_navigable(rng), rng.uniform(-math.pi, math.pi)] for _ in range(steps)]
    )
    actions = rng.integers(1, 4, size=steps)

    def raw_run(n: int) -> float:
        start = time.perf_counter()
        for pose in poses[:n]:
            renderer.render_clean(pose)
        return n / (time.perf_counter() - start)

    def env_run(n: int) -> float:
        start = time.perf_counter()
        for action in actions[:n]:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return n / (time.perf_counter() - start)

    warm = min(WARMUP_FRAMES, steps)
    raw_run(warm)
    env_run(warm)
    raw_runs, env_runs = [], []
    for _ in range(repeats):
        raw_runs.append(raw_run(steps))
        env_runs.append(env_run(steps))
    out = {
        "raw_render_fps": raw_runs,
        "single_env_steps_per_s": env_runs,
        "triangles": int(renderer.triangles),
        "gl_renderer": renderer.ctx.info["GL_RENDERER"],
        "gl_version": renderer.ctx.info["GL_VERSION"],
        "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS"),
    }
    renderer.release()
    env.close()
    return out


def _measure_vector(
    config: Config, episodes: list[Episode], steps: int, repeats: int, n_processes: int, per_worker: int,
    lp_num_threads: int | None, seed: int,
) -> list[float]:
    n_envs = n_processes * per_worker
    calls = math.ceil(steps / n_envs)
    rng = np.random.default_rng([seed, 2])
    actions = rng.integers(1, 4, size=(calls, n_envs))
    with VectorPointNavEnv(config, [episodes] * n_envs, lp_num_threads=lp_num_threads, seed=seed,
                           envs_per_worker=per_worker) as venv:
        venv.reset()
        for batch in actions[: max(1, WARMUP_FRAMES // n_envs)]:
            venv.step(batch)
        runs = []
        for _ in range(repeats):
            start = time.perf_counter()
            for batch in actions:
                venv.step(batch)
            runs.append(calls * n_envs / (time.perf_counter() - start))
    return runs


def _summary(runs: list[float]) -> dict[str, Any]:
    return {"median": statistics.median(runs), "runs": runs}


def _lp_string(lp_num_threads: int | None) -> str | None:
    """The LP_NUM_THREADS a spawned worker sees: the given value, else the inherited one (None: unset)."""
    return str(lp_num_threads) if lp_num_threads is not None else os.environ.get("LP_NUM_THREADS")


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)
