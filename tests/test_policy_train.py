"""Policy training: the imitation / PPO losses on a synthetic rollout, the 2-process gloo DD-PPO gradient, and a
TINY run of each stage through the real vector env (resume, bad checkpoints, expert labels, export)."""

from __future__ import annotations

import copy
import json
import os
import signal
import socket
from collections import deque
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torch.nn.parallel import DistributedDataParallel

from mapless.config import CPU, TINY
from mapless.distributed import setup_distributed
from mapless.policy import train as policy_train
from mapless.policy.goal import GoalTracker
from mapless.policy.model import PolicyCheckpointError, build_policy, load_policy_checkpoint, read_policy_checkpoint
from mapless.policy.train import (
    Preemption,
    Rollout,
    export_weights,
    imitation_loss,
    ppo_minibatch_loss,
    shard_episodes,
    stage_lr,
    train_policy,
)
from mapless.policy.ppo import compute_gae
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes
from mapless.task.oracles import HeuristicPlanner
from mapless.task.vector_env import VectorPointNavEnv


def _rollout(t: int = 6, n: int = 4, seed: int = 0) -> Rollout:
    g = torch.Generator().manual_seed(seed)
    model = build_policy(TINY)
    h, w = model.input_hw
    masks = (torch.rand(t, n, generator=g) > 0.2).float()
    return Rollout(
        visual=torch.rand(t, n, 1, h, w, generator=g), goal=torch.rand(t, n, 2, generator=g),
        prev_action=torch.randint(-1, 4, (t, n), generator=g), masks=masks,
        actions=torch.randint(0, 4, (t, n), generator=g),
        expert=torch.randint(0, 4, (t, n), generator=g), log_probs=-torch.rand(t, n, generator=g) - 1,
        values=torch.randn(t, n, generator=g), rewards=torch.randn(t, n, generator=g),
        dones=masks.roll(-1, 0) == 0, state0=torch.randn(4, n, 32, generator=g), last_value=torch.randn(n, generator=g))


def test_imitation_loss_is_cross_entropy_to_the_expert_and_skips_unlabelled_steps():
    torch.manual_seed(0)
    model = build_policy(TINY)
    r = _rollout()
    r.expert[0, :] = -1
    index = torch.arange(4)
    logits, _, _ = model(**r.envs(index))
    keep = r.expert >= 0
    expected = torch.nn.functional.cross_entropy(logits[keep], r.expert[keep])
    out = imitation_loss(model, r, index, None, 0.5)
    torch.testing.assert_close(out["imitation"], expected)
    assert "value" not in out
    returns = torch.zeros(r.steps, 4)
    with_value = imitation_loss(model, r, index, returns, 0.5)
    _, values, _ = model(**r.envs(index))
    torch.testing.assert_close(with_value["total"], expected + 0.5 * 0.5 * values.pow(2).mean())


def test_ppo_loss_of_the_acting_policy_has_ratio_one():
    """Log-probs recomputed by the same weights equal the stored ones: no clipping, approx_kl 0."""
    torch.manual_seed(0)
    model = build_policy(TINY).eval()
    r = _rollout()
    with torch.no_grad():
        logits, values, _ = model(**r.envs(torch.arange(4)))
    r.log_probs = torch.log_softmax(logits, -1).gather(-1, r.actions[..., None])[..., 0]
    r.values = values
    adv, ret = compute_gae(r.rewards, r.values, r.dones, r.last_value, 0.99, 0.95)
    out = ppo_minibatch_loss(model, r, torch.arange(4), adv, ret, CPU.policy_train)
    assert abs(float(out["approx_kl"])) < 1e-6 and float(out["clip_fraction"]) == 0.0
    torch.testing.assert_close(out["policy"], -adv.mean(), atol=1e-6, rtol=1e-5)


def _ddp_worker(rank: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank),
                      WORLD_SIZE="2")
    torch.set_num_threads(1)
    info, created = setup_distributed("cpu")
    try:
        torch.manual_seed(0)
        model = build_policy(TINY)
        reference = copy.deepcopy(model)
        r = _rollout()
        adv, ret = compute_gae(r.rewards, r.values, r.dones, r.last_value, 0.99, 0.95)
        tc = CPU.policy_train
        ddp = DistributedDataParallel(model)  # held: a collected DDP object takes its backward hooks with it
        ppo_minibatch_loss(ddp, r, torch.arange(2 * rank, 2 * rank + 2), adv, ret, tc)["total"].backward()
        ppo_minibatch_loss(reference, r, torch.arange(4), adv, ret, tc)["total"].backward()
        diff = max((p.grad - q.grad).abs().max().item() for p, q in zip(model.parameters(), reference.parameters()))
        scale = max(q.grad.abs().max().item() for q in reference.parameters())
        with open(f"{out}/rank{rank}.json", "w") as f:
            json.dump({"diff": diff, "scale": scale}, f)
    finally:
        dist.destroy_process_group()


@pytest.mark.slow
def test_two_process_ddp_gradients_equal_one_process_on_all_envs(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_worker, args=(port, str(tmp_path)), nprocs=2, join=True)
    for rank in (0, 1):
        r = json.loads((tmp_path / f"rank{rank}.json").read_text())
        assert r["diff"] < 1e-6 and r["scale"] > 1e-4


def test_shards_are_contiguous_rotated_and_cover_everything():
    episodes = list(range(10))
    shards = [shard_episodes(episodes, 3, i, 0) for i in range(3)]
    assert shards == [[0, 1, 2], [3, 4, 5], [6, 7, 8, 9]]
    assert shard_episodes(episodes, 3, 2, 5) == [7, 8, 9, 6]
    with pytest.raises(ValueError, match="cannot feed"):
        shard_episodes(episodes[:2], 3, 0, 0)


@pytest.fixture(scope="module")
def tiny_episodes():
    return generate_split_episodes("train", 8, TINY)


@pytest.mark.slow
def test_vector_env_expert_labels_are_the_planners(tiny_episodes):
    env = PointNavEnv(TINY, tiny_episodes[:2], sensors=False)
    planner = HeuristicPlanner(env)
    env.reset(seed=5)
    expected = [planner.act()]
    actions = []
    for _ in range(12):
        actions.append(expected[-1])
        _, _, term, trunc, _ = env.step(actions[-1])
        if term or trunc:
            break
        expected.append(planner.act())
    env.close()
    with VectorPointNavEnv(TINY, [tiny_episodes[:2]], seed=5, expert="planner") as venv:
        _, infos = venv.reset()
        got = [infos[0]["expert_action"]]
        for a in actions[:-1]:
            _, _, _, _, infos = venv.step(np.array([a]))
            got.append(infos[0]["expert_action"])
    assert got == expected[:len(got)]
    with pytest.raises(ValueError, match="expert"):
        VectorPointNavEnv(TINY, [tiny_episodes[:1]], expert="human")
    with pytest.raises(ValueError, match="expert_margin_m"):
        VectorPointNavEnv(TINY, [tiny_episodes[:1]], expert_margin_m=0.1)  # a margin needs an expert


def test_the_set_valued_teacher_gives_its_action_and_every_motion_within_the_margin(tiny_episodes):
    env = PointNavEnv(TINY, tiny_episodes[:2], sensors=False)
    planner = HeuristicPlanner(env)
    env.reset(seed=5)
    expected = []
    for _ in range(6):
        action = planner.act()
        values = dict(planner.first_action_values)
        expected.append((action, planner.acceptable(action, 0.05), values))
        env.step(action)
    env.close()
    for action, mask, values in expected:
        assert mask >> action & 1  # its own action is always accepted
        if values:
            best = min(values.values())
            assert all(bool(mask >> a & 1) == (a == action or v <= best + 0.05) for a, v in values.items())
    with VectorPointNavEnv(TINY, [tiny_episodes[:2]], seed=5, expert="planner", expert_margin_m=0.05) as venv:
        _, infos = venv.reset()
        got = [(infos[0]["expert_action"], infos[0]["expert_set"])]
        for action, _, _ in expected[:-1]:
            _, _, _, _, infos = venv.step(np.array([action]))
            got.append((infos[0]["expert_action"], infos[0]["expert_set"]))
    assert got == [(a, m) for a, m, _ in expected]  # the workers' labels are the oracle's, step for step


@pytest.mark.slow
def test_tiny_stages_run_resume_and_refuse_bad_checkpoints(tiny_episodes, tmp_path):
    bc = train_policy(TINY, "bc", tiny_episodes, tmp_path / "bc", progress=False)
    assert bc["finished"] and bc["env_steps"] >= TINY.policy_train.bc_steps
    state = read_policy_checkpoint(tmp_path / "bc" / "last.pt")
    assert state["stage"] == "bc" and state["update"] == bc["update"]
    events = [json.loads(line)["event"] for line in (tmp_path / "bc" / "log.jsonl").read_text().splitlines()]
    assert events[0] == "start" and "update" in events and events[-1] == "end"

    again = train_policy(TINY, "bc", tiny_episodes, tmp_path / "bc", progress=False)  # finished: returns at once
    assert again["update"] == bc["update"]

    before = (tmp_path / "bc" / "last.pt").read_bytes()
    other = replace(TINY, policy=replace(TINY.policy, rnn_hidden=16))
    with pytest.raises(PolicyCheckpointError, match="last.pt.*another configuration"):
        train_policy(other, "bc", tiny_episodes, tmp_path / "bc", progress=False)
    with pytest.raises(PolicyCheckpointError, match="stage"):
        train_policy(TINY, "ppo", tiny_episodes, tmp_path / "bc", progress=False)
    assert (tmp_path / "bc" / "last.pt").read_bytes() == before

    ppo = train_policy(TINY, "ppo", tiny_episodes, tmp_path / "ppo", init=tmp_path / "bc" / "last.pt",
                       progress=False, max_updates=1, scene_cache=tmp_path / "graphs")
    assert ppo["update"] == 1 and not ppo["finished"]
    assert list((tmp_path / "graphs").glob("*.npz"))  # the env workers kept the houses' graphs
    resumed = train_policy(TINY, "ppo", tiny_episodes, tmp_path / "ppo", progress=False)
    assert resumed["finished"] and resumed["update"] > 1
    kinds = [json.loads(line)["event"] for line in (tmp_path / "ppo" / "log.jsonl").read_text().splitlines()]
    assert kinds.count("resume") == 1

    bc_state, ppo_state = (read_policy_checkpoint(tmp_path / d / "last.pt") for d in ("bc", "ppo"))
    stages = ppo_state["provenance"]["stages"]  # the init's stages, then its own
    assert [s["kind"] for s in stages] == ["policy bc", "policy ppo"] and stages[0] == bc_state["provenance"][
        "stages"][0]
    assert stages[1]["init"] == {"file": "last.pt", "model_sha256": bc_state["model_sha256"]}
    assert stages[1]["steps"] == ppo_state["env_steps"] and stages[1]["data"]["episodes"] == len(tiny_episodes)
    assert str(tmp_path) not in json.dumps(ppo_state["provenance"])

    small = export_weights(tmp_path / "ppo" / "last.pt", tmp_path / "ship.pt")
    assert read_policy_checkpoint(small)["provenance"] == ppo_state["provenance"]
    model, config = load_policy_checkpoint(small)
    assert config.name == "tiny" and small.stat().st_size < (tmp_path / "ppo" / "last.pt").stat().st_size
    half = export_weights(tmp_path / "ppo" / "last.pt", tmp_path / "ship16.pt", fp16=True)
    assert half.stat().st_size < 0.6 * small.stat().st_size
    half_model, _ = load_policy_checkpoint(half)
    for (name, p), q in zip(model.state_dict().items(), half_model.state_dict().values()):
        assert q.dtype == p.dtype and torch.allclose(p, q, rtol=1e-3, atol=1e-4), name


def test_corrupt_and_foreign_checkpoints_name_the_file(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(PolicyCheckpointError, match="bad.pt"):
        read_policy_checkpoint(bad)
    vo_like = tmp_path / "vo.pt"
    torch.save({"format": "mapless.vo.checkpoint/1"}, vo_like)
    with pytest.raises(PolicyCheckpointError, match="vo.pt.*not a mapless policy checkpoint"):
        read_policy_checkpoint(vo_like)


def test_preemption_waits_for_sync_frac_of_ranks_and_a_quarter_rollout():
    tc = replace(CPU.policy_train, rollout_steps=64, sync_frac=0.6)
    store = dist.HashStore()
    p = Preemption(store, update=3, world=4, tc=tc)  # needs ceil(0.6 * 4) = 3 finished ranks, >= 16 steps
    assert p.needed == 3 and p.min_steps == 16
    p.finished()
    p.finished()
    assert not p(40)
    p.finished()
    assert not p(15) and p(16)
    assert not Preemption(store, update=4, world=4, tc=tc)(40)  # a fresh counter per update


@pytest.mark.slow
def test_torchrun_restarts_a_killed_worker_from_the_last_checkpoint(tiny_episodes, tmp_path):
    """DD-PPO under torchrun (2 gloo ranks, --max-restarts 1): SIGKILL one rank after the first checkpoint; the
    job restarts both ranks, which resume from last.pt and finish the stage."""
    import signal
    import subprocess
    import sys
    import time

    from mapless.task.episodes import save_episodes

    episodes, out = tmp_path / "train.json.gz", tmp_path / "ppo"
    save_episodes(tiny_episodes, episodes)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "--max-restarts",
           "1", "-m", "mapless.cli", "policy", "train", "--preset", "tiny", "--stage", "ppo", "--out", str(out),
           "--episodes-file", str(episodes), "--steps", str(4 * 64), "--checkpoint-every", "1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        while not (out / "last.pt").exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-2000:]
            time.sleep(0.05)
        ranks = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        assert len(ranks) == 2, ranks
        os.kill(int(ranks[1]), signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr[-3000:]
    summaries = [line for line in stdout.splitlines() if line.startswith("{")]
    assert len(summaries) == 1, stdout  # rank 0 alone prints it (two ranks' lines could interleave)
    summary = json.loads(summaries[0])
    assert summary["finished"] and summary["env_steps"] >= 4 * 64
    events = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    resumes = [e for e in events if e["event"] == "resume"]
    assert len(resumes) == 1 and resumes[0]["update"] >= 1 and resumes[0]["world_size"] == 2


@pytest.mark.slow
def test_policy_train_checkpoints_after_the_signalled_update_and_resumes(tiny_episodes, tmp_path, monkeypatch):
    config = replace(TINY, policy_train=replace(TINY.policy_train, ppo_steps=160))  # 5 updates of 2 envs x 16
    original = policy_train.Collector.collect
    calls = []

    def collect(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # arrives while update 2 collects its rollout
        return original(self, *args, **kwargs)

    monkeypatch.setattr(policy_train.Collector, "collect", collect)
    first = train_policy(config, "ppo", tiny_episodes, tmp_path, progress=False)
    assert first["signal"] == "SIGTERM" and first["update"] == 2 and not first["finished"]
    assert read_policy_checkpoint(tmp_path / "last.pt")["update"] == 2
    monkeypatch.setattr(policy_train.Collector, "collect", original)
    resumed = train_policy(config, "ppo", tiny_episodes, tmp_path, progress=False)
    assert resumed["finished"] and resumed["update"] == 5 and resumed["signal"] is None


def test_stage_lr_is_constant_or_decays_linearly_to_zero():
    tc = replace(CPU.policy_train, lr=2e-4, il_lr=5e-4)
    assert stage_lr(tc, "ppo", 500, 1000) == 2e-4 and stage_lr(tc, "dagger", 500, 1000) == 5e-4
    decaying = replace(tc, linear_lr_decay=True)
    assert stage_lr(decaying, "ppo", 0, 1000) == 2e-4
    assert stage_lr(decaying, "ppo", 250, 1000) == pytest.approx(1.5e-4)
    assert stage_lr(decaying, "ppo", 1200, 1000) == 0.0
    assert stage_lr(decaying, "bc", 250, 1000) == 5e-4  # imitation keeps its rate


@pytest.mark.slow
def test_ppo_resumed_with_linear_lr_decay_runs_each_update_at_the_decayed_rate(tiny_episodes, tmp_path):
    config = replace(TINY, policy_train=replace(TINY.policy_train, ppo_steps=160))  # 5 updates of 32 env steps
    train_policy(config, "ppo", tiny_episodes, tmp_path, progress=False, max_updates=2)
    decaying = replace(config, policy_train=replace(config.policy_train, linear_lr_decay=True))
    done = train_policy(decaying, "ppo", tiny_episodes, tmp_path, progress=False)
    assert done["finished"] and done["update"] == 5
    updates = [e for e in map(json.loads, (tmp_path / "log.jsonl").read_text().splitlines()) if e["event"] == "update"]
    lr = config.policy_train.lr
    assert [u["lr"] for u in updates[:2]] == [lr, lr]
    assert [u["lr"] for u in updates[2:]] == pytest.approx([lr * (1 - s / 160) for s in (64, 96, 128)])
    state = read_policy_checkpoint(tmp_path / "last.pt")
    assert state["optimizer"]["param_groups"][0]["lr"] == pytest.approx(lr * (1 - 128 / 160))
    assert state["config"]["policy_train"]["linear_lr_decay"] is True


class _NoEnvs:
    num_envs = 1


def _noise_collector(fraction: float, sd: tuple[float, float, float], seed: int = 0) -> policy_train.Collector:
    config = replace(TINY, policy_train=replace(TINY.policy_train, goal_noise_fraction=fraction, goal_noise_sd=sd))
    collector = policy_train.Collector(_NoEnvs(), build_policy(TINY), config, torch.device("cpu"),
                                       torch.Generator().manual_seed(seed))
    collector.goals = GoalTracker(1)
    collector.noisy = np.zeros(1, dtype=bool)
    return collector


def test_goal_noise_off_draws_nothing_and_tracks_the_true_egomotion():
    collector = _noise_collector(0.0, (0.1, 0.1, 0.1))
    state = collector.generator.get_state()
    clean = GoalTracker(1)
    ego = np.array([0.01, 0.0, -0.25, 0.05])
    for tracker in (collector.goals, clean):
        tracker.start(0, np.array([4.0, 0.3]))
    collector._start_goal(0, np.array([4.0, 0.3]))
    for _ in range(10):
        collector._move_goal(0, ego)
        clean.move(0, ego)
    assert torch.equal(collector.generator.get_state(), state)  # the noise-free sampling stream is untouched
    np.testing.assert_array_equal(collector.goals.goal_xz, clean.goal_xz)


def test_goal_noise_picks_its_share_of_episodes_and_adds_noise_of_its_sd():
    collector = _noise_collector(0.3, (0.03, 0.02, 0.01))
    picked = []
    for _ in range(4000):
        collector._start_goal(0, np.array([2.0, 0.0]))
        picked.append(bool(collector.noisy[0]))
    share = np.mean(picked)
    assert abs(share - 0.3) < 4 * np.sqrt(0.3 * 0.7 / 4000)

    collector = _noise_collector(1.0, (0.03, 0.02, 0.01))
    errors = []
    for _ in range(3000):  # one step from a goal at the origin: the goal moves by -(dx, dz) of the noisy motion
        collector._start_goal(0, np.array([0.0, 0.0]))
        collector._move_goal(0, np.zeros(4))
        errors.append(-collector.goals.goal_xz[0])
    errors = np.array(errors)
    np.testing.assert_allclose(errors.std(0), [0.03, 0.02], rtol=0.06)
    assert np.all(np.abs(errors.mean(0)) < 4 * np.array([0.03, 0.02]) / np.sqrt(3000))

    collector = _noise_collector(1.0, (0.0, 0.0, 0.01))  # yaw noise alone turns a goal 5 m ahead
    turns = []
    for _ in range(3000):
        collector._start_goal(0, np.array([5.0, 0.0]))
        collector._move_goal(0, np.zeros(4))
        turns.append(collector.goals.polar()[0, 1])
    assert abs(np.std(turns) - 0.01) < 0.06 * 0.01


def test_recent_stats_report_the_noisy_episodes_apart():
    recent = [{"success": 1.0, "spl": 0.8, "collisions": 0, "noisy_goal": False},
              {"success": 0.0, "spl": 0.0, "collisions": 4, "noisy_goal": True},
              {"success": 1.0, "spl": 0.5, "collisions": 2, "noisy_goal": True},
              {"success": 1.0, "spl": 0.9, "collisions": 0, "noisy_goal": False}]
    stats = policy_train._recent_stats(deque(recent))
    assert stats["episodes"] == 4 and stats["spl"] == pytest.approx(0.55) and stats["collisions"] == 1.5
    assert stats["noisy_goal"] == 0.5 and stats["noisy_spl"] == pytest.approx(0.25)
    assert "noisy_spl" not in policy_train._recent_stats(deque(r | {"noisy_goal": False} for r in recent))


def test_a_resume_reads_fields_its_checkpoint_predates_as_their_defaults(tmp_path):
    config = replace(TINY, policy_train=replace(TINY.policy_train, ppo_steps=10_000))
    model = build_policy(config)
    state = {"format": policy_train.CHECKPOINT_FORMAT, "model": model.state_dict(), "optimizer": {},
             "config": config.to_dict(), "stage": "ppo", "update": 0, "env_steps": 0, "rng": [], "world_size": 1}
    del state["config"]["policy_train"]["goal_noise_fraction"]  # written before the field existed
    torch.save(state, tmp_path / "last.pt")
    resumed, _ = policy_train.check_policy_run(config, "ppo", tmp_path)
    assert resumed is not None
    noisy = replace(config, policy_train=replace(config.policy_train, goal_noise_fraction=0.5))
    with pytest.raises(PolicyCheckpointError, match=r"last.pt.*goal_noise_fraction: 0.0 in the checkpoint, 0.5 now"):
        policy_train.check_policy_run(noisy, "ppo", tmp_path)
    wider = replace(config, policy=replace(config.policy, rnn_hidden=64), name="other")
    expected = r"last.pt.*name: .tiny. in the checkpoint.*policy.rnn_hidden: 32 in the checkpoint, 64 now"
    with pytest.raises(PolicyCheckpointError, match=expected):
        policy_train.check_policy_run(wider, "ppo", tmp_path)
