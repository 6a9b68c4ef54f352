"""``VectorPointNavEnv``: N ``PointNavEnv`` instances in spawned worker processes, stepped in lockstep.

Each worker hosts ``envs_per_worker`` environments and steps them one after the other per command, which
amortizes the inter-process round trip (on small VMs a pipe wake-up costs ~0.1-0.3 ms, a quarter of a 160x90
step) over several env steps. Between commands a worker polls its pipe for ``spin_wait_s`` (yielding the CPU)
before it blocks, so that a command arriving soon does not pay the wake-up of a sleeping process.

The batched API mirrors Gymnasium's ``AsyncVectorEnv`` (``reset`` -> ``(obs, infos)``, ``step`` -> ``(obs, rewards,
terminated, truncated, infos)``, ``single_observation_space`` / ``observation_space``), with two differences:
``infos`` is a list of N per-env info dicts rather than a dict of arrays, and the final observation of a finished
episode is not returned (PointNav ends on STOP or on the step limit, and the DD-PPO recipe treats both as done).

**Observations**: a dict of stacked arrays ``rgb`` (N, H, W, 3) uint8, ``depth`` (N, H, W, 1) float32,
``pointgoal`` (N, 2) float32. Each worker writes its row into one ``multiprocessing.shared_memory`` buffer per key;
only actions, rewards, flags and info dicts travel over the pipes. ``reset`` and ``step`` return copies, so a
returned batch stays valid after the next call.

**Autoreset, same-step** (Gymnasium's ``AutoresetMode.SAME_STEP``): when env i's episode ends in ``step``,
``rewards[i]``, ``terminated[i]`` and ``truncated[i]`` are those of the finished episode's last step, the worker has
already reset the env, ``obs[i]`` is the first observation of the next episode and ``infos[i]`` is the reset info
of that episode plus ``infos[i]["final_info"]``, the info of the finished episode's last step (its measures:
``success``, ``spl``, ``soft_spl``, ...). The next ``step`` action of env i therefore acts in the new episode.

**Seeds**: env i is seeded ``seed + i``. The first ``reset()`` uses the constructor's ``seed``; ``reset(seed=s)``
reseeds with ``s + i`` (rewinding each env to its first episode); a later ``reset()`` continues each env's stream
and moves it to its next episode, like ``PointNavEnv.reset``.

**Processes**: workers use the ``spawn`` start method, so no GL context is ever inherited (a forked child of a
process that made one hangs, RENDERER_FACTS), and set ``LP_NUM_THREADS`` (llvmpipe rasterizer threads, read at
context creation) before their env creates a renderer. A worker exception, a worker that dies, or one that does
not answer within ``timeout_s`` (of the parent's waiting while it runs: time the process group spends stopped, by
Ctrl-Z or SIGSTOP, does not count) raises ``RuntimeError`` in the parent naming the worker; the vector env is then
closed. ``close()`` (also run on garbage collection and at interpreter exit) stops the workers and unlinks the
shared memory.

**Checkpoints**: ``get_state()`` returns every env's state (episode cursor, true pose, noise generators, measures:
``PointNavEnv.get_state``) and ``set_state(states)`` on a vector env of the same episode shards continues them bit
for bit, so a training run resumed from a checkpoint steps exactly as the uninterrupted run would have.

**Expert labels**: with ``expert='planner'`` or ``'follower'`` each worker runs that oracle beside each env on the
ground-truth state and puts its action for the returned observation in ``infos[i]["expert_action"]`` (after an
autoreset: for the new episode's first observation), for behaviour cloning and DAgger. With ``expert_margin_m``
> 0 the worker also puts the set of actions the oracle accepts (``oracles.acceptable_actions``: its own, and every
motion whose best primitive ends within the margin of the best one's geodesic distance) as a bitmask over action ids
in ``infos[i]["expert_set"]``, for a set-valued teacher.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback
import weakref
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from mapless.run_control import leave_stop_signals_to_parent
from mapless.config import Config
from mapless.scenes.catalog import check_scene_files
from mapless.task.env import PointNavEnv
from mapless.task.episodes import Episode
from mapless.task.oracles import HeuristicPlanner, ShortestPathFollower

EXPERTS = {"planner": HeuristicPlanner, "follower": ShortestPathFollower}
"""Oracles a worker can run beside each env (``expert=``): their action for the returned observation goes into
``infos[i]["expert_action"]`` (imitation learning labels)."""

_SHUTDOWN_JOIN_S = 5.0
"""How long ``close`` waits for a worker to exit on its own before terminating it."""


_POLL_SLICE_S = 1.0
"""The parent waits for a worker's answer in slices of this many seconds, counting each as its length only."""


class VectorPointNavEnv:
    """N ``PointNavEnv`` in spawned worker processes (``envs_per_worker`` each); see the module docstring for
    observations, autoreset and seeds. ``episode_shards[i]`` is the episode list of env i."""

    def __init__(
        self,
        config: Config,
        episode_shards: list[list[Episode]],
        *,
        sensors: bool = True,
        lp_num_threads: int | None = 0,
        scenes_dir: str | Path | None = None,
        seed: int = 0,
        timeout_s: float = 120.0,
        envs_per_worker: int = 1,
        spin_wait_s: float = 0.003,
        expert: str | None = None,
        expert_margin_m: float = 0.0,
        scene_cache: str | Path | bool | None = True,
    ) -> None:
        if not episode_shards:
            raise ValueError("VectorPointNavEnv needs at least one episode shard")
        for i, shard in enumerate(episode_shards):
            check_scene_files((e.scene_id for e in shard), scenes_dir, f"episode shard {i}")
            if not shard:
                raise ValueError(f"episode shard {i} is empty")
        if lp_num_threads is not None and lp_num_threads < 0:
            raise ValueError(f"lp_num_threads={lp_num_threads} < 0")
        if envs_per_worker < 1:
            raise ValueError(f"envs_per_worker={envs_per_worker} < 1")
        if expert not in (None, *EXPERTS):
            raise ValueError(f"unknown expert {expert!r}; expected None or one of {', '.join(EXPERTS)}")
        if not expert_margin_m >= 0 or (expert_margin_m > 0 and expert is None):
            raise ValueError(f"expert_margin_m={expert_margin_m} must be >= 0, and > 0 only with an expert")
        self.num_envs = len(episode_shards)
        self.envs_per_worker = envs_per_worker
        self._groups = [list(range(start, min(start + envs_per_worker, self.num_envs)))
                        for start in range(0, self.num_envs, envs_per_worker)]
        self.config = config
        self.lp_num_threads = lp_num_threads
        self.seed = seed
        self.timeout_s = timeout_s
        self._needs_reset = True
        self._seeded = False
        # The finalizer owns these containers; it must not reference self.
        self._processes: list[BaseProcess] = []
        self._conns: list[Connection] = []
        self._shms: list[SharedMemory] = []
        self._arrays: dict[str, np.ndarray] = {}
        self._finalizer = weakref.finalize(self, _shutdown, self._processes, self._conns, self._shms, self._arrays)

        ctx = mp.get_context("spawn")
        for w, group in enumerate(self._groups):
            parent_conn, child_conn = ctx.Pipe()
            proc = ctx.Process(
                target=_worker,
                args=(w, group, config, [list(episode_shards[i]) for i in group], sensors, lp_num_threads,
                      scenes_dir, spin_wait_s, expert, expert_margin_m, scene_cache, child_conn),
                name=f"VectorPointNavEnv-worker-{w}",
                daemon=True,
            )
            proc.start()
            child_conn.close()  # the parent keeps only its end, so a dead worker reads as EOF
            self._processes.append(proc)
            self._conns.append(parent_conn)

        ready = [self._receive(w) for w in range(len(self._groups))]
        self.single_observation_space, self.single_action_space = ready[0]
        for i, (obs_space, act_space) in enumerate(ready[1:], start=1):
            if obs_space != self.single_observation_space or act_space != self.single_action_space:
                self.close()
                raise RuntimeError(f"worker {i}: its spaces differ from worker 0's")
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        layout = {}
        for key, space in self.single_observation_space.spaces.items():
            if not isinstance(space, spaces.Box):
                self.close()
                raise RuntimeError(f"observation {key!r} is a {type(space).__name__}; only Box spaces are shared")
            shape = (self.num_envs, *space.shape)
            nbytes = int(np.prod(shape)) * space.dtype.itemsize
            shm = SharedMemory(create=True, size=max(nbytes, 1))
            self._shms.append(shm)
            self._arrays[key] = np.ndarray(shape, dtype=space.dtype, buffer=shm.buf)
            layout[key] = (shm.name, shape, space.dtype.str)
        self._broadcast([("attach", layout)] * len(self._groups))

    # ------------------------------------------------------------------------------------------------- API
    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
        """Reset every env (seeds in the module docstring); observations (N, ...) and N reset infos."""
        if seed is None and not self._seeded:
            seed = self.seed
        self._seeded = True
        seeds = [None] * self.num_envs if seed is None else [seed + i for i in range(self.num_envs)]
        infos = self._gather([("reset", [seeds[i] for i in group]) for group in self._groups])
        self._needs_reset = False
        return self._observations(), infos

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """One step of every env with ``actions`` (N,) ints in Discrete(4); returns observations (N, ...),
        rewards (N,) float64, terminated (N,) bool, truncated (N,) bool and N infos, with same-step autoreset."""
        if self.closed:
            raise RuntimeError("VectorPointNavEnv is closed")
        if self._needs_reset:
            raise RuntimeError("step() called before reset()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"actions has shape {actions.shape}, expected ({self.num_envs},)")
        if not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be integers, got dtype {actions.dtype}")
        results = self._gather([("step", [int(actions[i]) for i in group]) for group in self._groups])
        rewards = np.array([r[0] for r in results], dtype=np.float64)
        terminated = np.array([r[1] for r in results], dtype=bool)
        truncated = np.array([r[2] for r in results], dtype=bool)
        infos = [r[3] for r in results]
        return self._observations(), rewards, terminated, truncated, infos

    def get_state(self) -> list[dict[str, Any]]:
        """Every env's ``PointNavEnv.get_state`` in env order (for a checkpoint; after a reset)."""
        if self._needs_reset:
            raise RuntimeError("get_state() called before reset()")
        return self._gather([("get_state", None) for _ in self._groups])

    def set_state(self, states: list[dict[str, Any]]) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
        """Continue from ``get_state``'s list (envs of the same episode shards): every env takes its state and
        renders its current observation; returns the observations (N, ...) and infos holding the experts' actions
        (``expert_action``, with an expert), as a step would. The next ``step`` continues bit for bit."""
        if len(states) != self.num_envs:
            raise ValueError(f"{len(states)} saved environment states for {self.num_envs} environments")
        infos = self._gather([("set_state", [states[i] for i in group]) for group in self._groups])
        self._needs_reset = False
        self._seeded = True
        return self._observations(), infos

    def cpu_seconds(self) -> tuple[float, float]:
        """CPU seconds the workers have used so far, summed over workers: (busy, total). ``busy`` counts only the
        time spent serving commands (stepping, rendering, the experts), ``total`` adds the polling between commands
        (``spin_wait_s``). Differences of two calls give a stretch's cost, whatever its wall time."""
        busy, total, _ = self.cpu_breakdown()
        return busy, total

    def cpu_breakdown(self) -> tuple[float, float, float]:
        """``cpu_seconds`` and, third, the part of ``busy`` the experts took (their ``act`` calls)."""
        answers = self._broadcast([("cpu", None)] * len(self._groups))
        return tuple(float(sum(a[k] for a in answers)) for k in range(3))  # type: ignore[return-value]

    def close(self) -> None:
        """Stop the workers and unlink the shared memory (idempotent)."""
        self._needs_reset = True
        self._finalizer()

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def __enter__(self) -> VectorPointNavEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------------------------------------- plumbing
    def _observations(self) -> dict[str, np.ndarray]:
        return {key: array.copy() for key, array in self._arrays.items()}

    def _gather(self, messages: list[tuple[str, Any]]) -> list[Any]:
        """Send message w to worker w and return the per-env answers (lists, one item per hosted env) flattened in
        env order."""
        return [item for answer in self._broadcast(messages) for item in answer]

    def _broadcast(self, messages: list[tuple[str, Any]]) -> list[Any]:
        """Send message w to worker w, then collect every answer (raising on the first failure)."""
        if self.closed:
            raise RuntimeError("VectorPointNavEnv is closed")
        for i, message in enumerate(messages):
            try:
                self._conns[i].send(message)
            except (BrokenPipeError, ConnectionResetError) as err:
                raise self._failure(i, f"cannot send to the worker ({err}); {self._exit_status(i)}") from err
        return [self._receive(w) for w in range(len(messages))]

    def _receive(self, index: int) -> Any:
        conn = self._conns[index]
        waited = 0.0
        while not conn.poll(min(_POLL_SLICE_S, self.timeout_s - waited)):
            # Time this process spent stopped (Ctrl-Z, SIGSTOP) does not count: a slice counts at most its length.
            waited += _POLL_SLICE_S
            if waited >= self.timeout_s:
                raise self._failure(index, f"no answer within {self.timeout_s:g} s")
        try:
            status, payload = conn.recv()
        except EOFError as err:
            raise self._failure(index, self._exit_status(index)) from err
        if status == "error":
            message, worker_traceback = payload
            failure = self._failure(index, message)
            failure.add_note(f"worker {index} traceback:\n{worker_traceback}")
            raise failure
        return payload

    def _exit_status(self, index: int) -> str:
        proc = self._processes[index]
        proc.join(timeout=1.0)
        return f"the worker exited with code {proc.exitcode}" if proc.exitcode is not None else "the worker hung up"

    def _failure(self, index: int, message: str) -> RuntimeError:
        """Close everything (the other workers' state is no longer in step) and build the error to raise."""
        self.close()
        return RuntimeError(f"VectorPointNavEnv worker {index}: {message}")


def _shutdown(
    processes: list[BaseProcess], conns: list[Connection], shms: list[SharedMemory], arrays: dict[str, np.ndarray]
) -> None:
    """Ask the workers to exit, terminate those that do not, and free the shared memory."""
    for conn, proc in zip(conns, processes):
        if proc.is_alive():
            try:
                conn.send(("close", None))
            except (BrokenPipeError, ConnectionResetError):
                continue  # already gone; join below reaps it
    for proc in processes:
        proc.join(timeout=_SHUTDOWN_JOIN_S)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=_SHUTDOWN_JOIN_S)
        if proc.is_alive():
            proc.kill()
            proc.join()
    for conn in conns:
        conn.close()
    arrays.clear()  # drop the views first: a SharedMemory with exported buffers cannot close
    for shm in shms:
        shm.close()
        try:
            shm.unlink()
        except FileNotFoundError:
            continue  # unlinked by someone else; nothing left to free
    processes.clear()
    conns.clear()
    shms.clear()


class _Hosted:
    """The environments one worker hosts (global indices ``env_indices``), their experts and their rows of the
    shared observation buffers; one method per parent command."""

    def __init__(self, envs: list[PointNavEnv], experts: list[Any], env_indices: list[int],
                 expert_margin_m: float = 0.0) -> None:
        self.envs, self.experts, self.env_indices = envs, experts, env_indices
        self.expert_margin_m = expert_margin_m
        self.shms: list[SharedMemory] = []
        self.buffers: dict[str, np.ndarray] = {}
        self.rows: list[dict[str, np.ndarray]] = []
        self.expert_s = 0.0
        """CPU seconds spent in the experts' ``act``."""

    def attach(self, data: dict[str, tuple[str, tuple[int, ...], str]]) -> None:
        """Map the parent's shared buffers {key: (name, shape, dtype)}; this worker writes rows ``env_indices``."""
        for key, (name, shape, dtype) in data.items():
            shm = SharedMemory(name=name)
            self.shms.append(shm)
            self.buffers[key] = np.ndarray(shape, dtype=np.dtype(dtype), buffer=shm.buf)
        self.rows = [{key: array[i] for key, array in self.buffers.items()} for i in self.env_indices]

    def _observe(self, row: dict[str, np.ndarray], obs: dict[str, np.ndarray], info: dict[str, Any],
                 oracle: Any) -> None:
        _write(row, obs)
        if oracle is not None:
            start = time.process_time()
            info["expert_action"] = action = oracle.act(obs)
            if self.expert_margin_m > 0:
                info["expert_set"] = oracle.acceptable(action, self.expert_margin_m)
            self.expert_s += time.process_time() - start

    def reset(self, seeds: list[int | None]) -> list[dict[str, Any]]:
        infos = []
        for env, row, seed, oracle in zip(self.envs, self.rows, seeds, self.experts):
            obs, info = env.reset(seed=seed)
            self._observe(row, obs, info, oracle)
            infos.append(info)
        return infos

    def step(self, actions: list[int]) -> list[tuple[float, bool, bool, dict[str, Any]]]:
        """Step every env; an episode that ends is reset at once (same-step autoreset, ``final_info``)."""
        results = []
        for env, row, action, oracle in zip(self.envs, self.rows, actions, self.experts):
            obs, reward, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                final_info = info
                obs, info = env.reset()
                info["final_info"] = final_info
            self._observe(row, obs, info, oracle)
            results.append((reward, terminated, truncated, info))
        return results

    def get_state(self, _: None) -> list[dict[str, Any]]:
        return [env.get_state() for env in self.envs]

    def set_state(self, states: list[dict[str, Any]]) -> list[dict[str, Any]]:
        infos = []
        for env, row, state, oracle in zip(self.envs, self.rows, states, self.experts):
            env.set_state(state)
            info: dict[str, Any] = {}
            self._observe(row, env.observation(), info, oracle)
            infos.append(info)
        return infos

    def close(self) -> None:
        self.rows.clear()
        self.buffers.clear()  # drop the views first: a SharedMemory with exported buffers cannot close
        for shm in self.shms:
            shm.close()
        for env in self.envs:
            env.close()


def _build_hosted(env_indices: list[int], config: Config, shards: list[list[Episode]], sensors: bool,
                  scenes_dir: str | Path | None, expert: str | None, expert_margin_m: float,
                  scene_cache: str | Path | bool | None, conn: Connection) -> _Hosted | None:
    """Build the worker's envs and report their spaces, or report why they could not be built (then None)."""
    envs: list[PointNavEnv] = []
    try:
        for i, shard in zip(env_indices, shards):
            envs.append(PointNavEnv(config, shard, scenes_dir=scenes_dir, sensors=sensors,
                                    source=f"vector env shard {i}", scene_cache=scene_cache))
        experts = [EXPERTS[expert](env) for env in envs] if expert is not None else [None] * len(envs)
        conn.send(("ok", (envs[0].observation_space, envs[0].action_space)))
        return _Hosted(envs, experts, env_indices, expert_margin_m)
    except Exception as err:  # forwarded to the parent, which raises it
        for env in envs:
            env.close()
        conn.send(("error", (f"{type(err).__name__}: {err}", traceback.format_exc())))
        return None


def _worker(
    index: int,
    env_indices: list[int],
    config: Config,
    shards: list[list[Episode]],
    sensors: bool,
    lp_num_threads: int | None,
    scenes_dir: str | Path | None,
    spin_wait_s: float,
    expert: str | None,
    expert_margin_m: float,
    scene_cache: str | Path | bool | None,
    conn: Connection,
) -> None:
    """Worker loop: build the envs (global indices ``env_indices``), report their spaces, attach the shared
    buffers, then serve attach / reset / step / get_state / set_state (one item per hosted env) and cpu (its own
    CPU seconds, busy and total) until 'close' or the parent hangs up.
    Every exception is sent back as ("error", (message, traceback))."""
    # Ctrl-C and SIGTERM to the process group are the parent's to handle (a trainer finishes its update, checkpoints
    # and closes us); a parent that dies instead hangs up, and the loop below returns.
    leave_stop_signals_to_parent()
    if lp_num_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(lp_num_threads)  # before the env's renderer creates the GL context
    hosted = _build_hosted(env_indices, config, shards, sensors, scenes_dir, expert, expert_margin_m, scene_cache,
                           conn)
    busy_s = 0.0  # CPU seconds spent in command handlers (``VectorPointNavEnv.cpu_seconds``)
    try:
        while True:
            try:
                _poll_briefly(conn, spin_wait_s)
                command, data = conn.recv()
            except EOFError:
                return  # the parent is gone
            if command == "close":
                return
            if command == "cpu":
                conn.send(("ok", (busy_s, time.process_time(), hosted.expert_s if hosted is not None else 0.0)))
                continue
            start = time.process_time()
            try:
                if hosted is None:
                    raise RuntimeError("the environment failed to build")
                handlers = {"attach": hosted.attach, "reset": hosted.reset, "step": hosted.step,
                            "get_state": hosted.get_state, "set_state": hosted.set_state}
                if command not in handlers:
                    raise RuntimeError(f"unknown command {command!r}")
                conn.send(("ok", handlers[command](data)))
            except Exception as err:  # forwarded to the parent, which raises it
                conn.send(("error", (f"{type(err).__name__}: {err}", traceback.format_exc())))
            busy_s += time.process_time() - start
    finally:
        if hosted is not None:
            hosted.close()
        conn.close()


def _poll_briefly(conn: Connection, seconds: float) -> None:
    """Poll ``conn`` without sleeping for up to ``seconds``, yielding the CPU between polls."""
    end = time.perf_counter() + seconds
    while not conn.poll(0) and time.perf_counter() < end:
        os.sched_yield()


def _write(rows: dict[str, np.ndarray], obs: dict[str, np.ndarray]) -> None:
    for key, row in rows.items():
        row[...] = obs[key]
