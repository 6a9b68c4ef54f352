"""Policy training with ground-truth localization: behaviour cloning and DAgger from the oracle, then (DD-)PPO.

One loop serves the three stages (``STAGES``); each update reads top to bottom:

1. **rollout**: ``rollout_steps`` steps of the ``num_envs`` environments of this rank (``VectorPointNavEnv``). The
   policy sees depth and the goal tracked from the true egomotion of each step (``info["egomotion"]``, the
   ground-truth localization of the paper's policy training); the executed action is the expert's
   (``bc``), the expert's with probability beta and else the learner's sample (``dagger``, beta decaying linearly
   over the stage from ``dagger_beta_start`` to ``dagger_beta_end``), or the learner's sample (``ppo``). The expert
   is an oracle on the true state running in the env workers (``infos[i]["expert_action"]``).
2. **returns**: GAE(gamma, lambda) of the env reward (HL NavRLEnv: -delta geodesic - 0.01, +2.5 Success or SPL).
3. **update**: ``bc`` / ``dagger``: cross-entropy to the expert's action at every step (plus, with
   ``il_value_loss``, the critic's value loss) for ``il_epochs`` passes over the last ``il_buffer_rollouts``
   rollouts (DAgger's aggregation, bounded); ``ppo``: ``ppo_epochs`` passes of clipped PPO. Mini-batches split
   the environments (``num_mini_batches``), so every sequence runs whole from its stored start state.
4. **log** (JSON lines ``log.jsonl`` + TensorBoard ``tb/`` + tqdm): losses, finished episodes' success / SPL,
   env steps per second.
5. **checkpoint** ``last.pt`` every ``checkpoint_every`` updates and at the stage end (atomic; weights, Adam,
   config, stage, update, env steps, RNG states, and the collection: every env's state, the tracked goals, the
   recurrent state, the imitation buffer). Re-running the same command resumes from it bit for bit: after SIGTERM
   or SIGKILL the resumed run's weights equal the uninterrupted run's, and its log holds each update once. A stage
   that reached its step budget returns at once. ``init`` starts a stage from another stage's weights.

DD-PPO (Wijmans et al. 2020): under ``torchrun`` every rank steps its own environments (seeds offset by rank) and
gradients are averaged by ``DistributedDataParallel``; a rank that finishes its rollout counts itself in the
process group's store, and once ``sync_frac`` of the ranks have, the others cut their rollouts short (after at
least a quarter of ``rollout_steps``): stragglers do not hold up the update. Only rank 0 writes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from mapless.checkpoint import (
    DivergedError,
    all_rng_states,
    checkpoint_config,
    load_optimizer,
    load_weights,
    nonfinite_weights,
    resume_or_start,
    save_checkpoint,
    save_weights_only,
    seed_everything,
    set_rng_state,
)
from mapless.config import Config
from mapless.distributed import DistInfo, mean_over_ranks, setup_distributed
from mapless import names
from mapless.plain import json_safe
from mapless.provenance import init_reference, provenance, stages_of
from mapless.provenance import stage as provenance_stage
from mapless.policy.auxiliary import AuxiliaryHeads
from mapless.policy.goal import GoalTracker
from mapless.policy.model import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_KEYS,
    PolicyCheckpointError,
    PolicyNet,
    build_policy,
    preprocess,
    read_policy_checkpoint,
)
from mapless.policy.ppo import compute_gae, explained_variance, ppo_loss
from mapless.run_control import RunLog, StopRequest
from mapless.scenes.catalog import SceneError, load_scene
from mapless.scenes.procedural import parse_scene_id
from mapless.task.episodes import Episode, EpisodeError, check_episode
from mapless.task.vector_env import VectorPointNavEnv

STAGES = names.STAGES
"""Training stages, in order: behaviour cloning, DAgger, PPO."""

COLLECTION_FORMAT = "mapless.policy.collection/1"
"""The ``format`` of a checkpoint's ``collection`` entry: every rank's env, collector, imitation-buffer and
recent-episode state, from which a resume continues bit for bit."""

RESUMABLE_FIELDS = ("bc_steps", "dagger_steps", "ppo_steps", "checkpoint_every", "log_every", "train_episodes",
                    "linear_lr_decay", "torch_threads", "update_threads")
"""``PolicyTrainConfig`` fields a resume may change (budgets, reporting, switching the PPO lr decay on, threads)."""

@dataclass
class Rollout:
    """One update's experience of N envs over T steps (time-major). Step t holds the policy's input at t and
    what followed it."""

    visual: torch.Tensor
    """(T, N, C, h, w) float32 preprocessed frames."""
    goal: torch.Tensor
    """(T, N, 2) float32 [rho m, phi rad], the tracked goal the policy saw."""
    prev_action: torch.Tensor
    """(T, N) long, the action executed at t - 1 (-1 at an episode start)."""
    masks: torch.Tensor
    """(T, N) float32, 0 where step t starts an episode."""
    actions: torch.Tensor
    """(T, N) long, executed actions."""
    expert: torch.Tensor
    """(T, N) long, the expert's action for the step's observation (-1 without an expert)."""
    log_probs: torch.Tensor
    """(T, N) float32, the acting policy's log-probability of ``actions``."""
    values: torch.Tensor
    """(T, N) float32, the critic's value of step t's input."""
    rewards: torch.Tensor
    """(T, N) float32."""
    dones: torch.Tensor
    """(T, N) bool, the episode ended at step t."""
    state0: torch.Tensor
    """(2L, N, hidden) recurrent state before step 0."""
    last_value: torch.Tensor
    """(N,) value of the input after the last step (bootstrap)."""
    expert_set: torch.Tensor | None = None
    """(T, N) long, the actions the expert accepts as a bitmask over action ids (0 without a label); None when the
    envs give no sets (``teacher_margin_m`` 0)."""

    @property
    def steps(self) -> int:
        return self.masks.shape[0]

    def envs(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """The sequences of the envs ``index`` as the model's keyword inputs."""
        return {"visual": self.visual[:, index], "goal": self.goal[:, index], "prev_action": self.prev_action[:, index],
                "masks": self.masks[:, index], "state": self.state0[:, index]}


class Collector:
    """Steps a ``VectorPointNavEnv`` with a policy and keeps what crosses updates: the current observation, the
    tracked goals, previous actions, masks and the recurrent state."""

    def __init__(self, envs: VectorPointNavEnv, model: PolicyNet, config: Config, device: torch.device,
                 generator: torch.Generator) -> None:
        self.envs = envs
        self.model = model
        self.config = config
        self.device = device
        self.generator = generator
        self.num_envs = envs.num_envs

    def reset(self, seed: int) -> None:
        obs, infos = self.envs.reset(seed=seed)
        n = self.num_envs
        self.goals = GoalTracker(n)
        self.noisy = np.zeros(n, dtype=bool)
        for i, pointgoal in enumerate(obs["pointgoal"]):
            self._start_goal(i, pointgoal)
        self.prev_action = torch.full((n,), -1, dtype=torch.long)
        self.masks = torch.zeros(n)
        self.state = self.model.initial_state(n, self.device)
        self.expert, self.expert_set = self._expert(infos)
        self.visual = self._visual(obs)

    def _visual(self, obs: dict[str, np.ndarray]) -> torch.Tensor:
        rgb = torch.from_numpy(obs["rgb"]) if self.config.policy.modalities == "rgbd" else None
        return preprocess(torch.from_numpy(obs["depth"]), self.config.policy, rgb)

    def _goal(self) -> torch.Tensor:
        return torch.from_numpy(self.goals.polar())

    def _start_goal(self, index: int, pointgoal: np.ndarray) -> None:
        """A new episode of env ``index``: its goal, and whether odometry noise moves it (``goal_noise_fraction``;
        nothing is drawn when that is 0, so the sampling stream is the noise-free one)."""
        self.goals.start(index, pointgoal)
        fraction = self.config.policy_train.goal_noise_fraction
        if fraction > 0:
            self.noisy[index] = float(torch.rand((), generator=self.generator)) < fraction

    def _move_goal(self, index: int, egomotion: np.ndarray) -> None:
        """Env ``index`` moved by the true ``egomotion`` (dx, dy, dz, dyaw); a noisy episode's goal moves by it
        plus Gaussian (x, z, yaw) noise of ``goal_noise_sd``."""
        if self.noisy[index]:
            noise = torch.randn(3, generator=self.generator, dtype=torch.float64).numpy()
            noise *= np.asarray(self.config.policy_train.goal_noise_sd)
            egomotion = np.asarray(egomotion, dtype=np.float64) + np.array([noise[0], 0.0, noise[1], noise[2]])
        self.goals.move(index, egomotion)

    def get_state(self) -> dict[str, Any]:
        """What crosses updates, for a checkpoint: every env's state and the collector's own (tracked goals, noisy
        flags, previous actions, masks, recurrent state). The current frames and expert labels are not kept:
        ``set_state`` renders them again, identically."""
        return {"envs": self.envs.get_state(), "goal_xz": torch.from_numpy(self.goals.goal_xz.copy()),
                "noisy": torch.from_numpy(self.noisy.copy()), "prev_action": self.prev_action.clone(),
                "masks": self.masks.clone(), "state": self.state.detach().cpu().clone()}

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue from ``get_state``'s dict (in place of ``reset``): the next ``collect`` is the one the saving run
        would have made."""
        obs, infos = self.envs.set_state(state["envs"])
        self.goals = GoalTracker(self.num_envs)
        self.goals.goal_xz[...] = state["goal_xz"].numpy()
        self.noisy = state["noisy"].numpy().copy()
        self.prev_action = state["prev_action"].clone()
        self.masks = state["masks"].clone()
        self.state = state["state"].to(self.device)
        self.expert, self.expert_set = self._expert(infos)
        self.visual = self._visual(obs)

    @staticmethod
    def _expert(infos: list[dict[str, Any]]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The experts' actions (-1 without one) and accepted sets (bitmasks; None when the envs give none)."""
        actions = torch.tensor([int(info.get("expert_action", -1)) for info in infos], dtype=torch.long)
        if not any("expert_set" in info for info in infos):
            return actions, None
        return actions, torch.tensor([int(info.get("expert_set", 0)) for info in infos], dtype=torch.long)

    @torch.no_grad()
    def collect(self, steps: int, beta: float,
                stop_early: Callable[[int], bool] | None = None) -> tuple[Rollout, list[dict[str, Any]]]:
        """Up to ``steps`` steps; the expert's action is executed with probability ``beta`` (needs expert labels),
        else the learner's sample. ``stop_early(t)`` is asked after each step t >= 1 (DD-PPO
        pre-emption). Returns the rollout and the final infos of the episodes that ended."""
        n, dev = self.num_envs, self.device
        rec: dict[str, list[torch.Tensor]] = {k: [] for k in (
            "visual", "goal", "prev_action", "masks", "actions", "expert", "log_probs", "values",
            "rewards", "dones", "expert_set")}
        state0 = self.state.clone()
        finished: list[dict[str, Any]] = []
        for t in range(steps):
            goal = self._goal()
            actions, log_probs, values, _, self.state = self.model.act(
                self.visual.to(dev), goal.to(dev), self.prev_action.to(dev), self.masks.to(dev), self.state,
                generator=self.generator)
            actions, log_probs, values = actions.cpu(), log_probs.cpu(), values.cpu()
            use_expert = torch.rand(n, generator=self.generator) < beta
            if bool((use_expert & (self.expert < 0)).any()):
                raise RuntimeError("the collector executes expert actions but the envs give no expert labels")
            executed = torch.where(use_expert, self.expert, actions)
            obs, rewards, terminated, truncated, infos = self.envs.step(executed.numpy())
            dones = torch.from_numpy(terminated | truncated)
            for key, value in (("visual", self.visual), ("goal", goal), ("prev_action", self.prev_action),
                               ("masks", self.masks), ("actions", executed),
                               ("expert", self.expert), ("log_probs", log_probs), ("values", values),
                               ("rewards", torch.from_numpy(rewards).float()), ("dones", dones),
                               ("expert_set", self.expert_set)):
                if value is not None:
                    rec[key].append(value)
            for i, info in enumerate(infos):
                if dones[i]:
                    finished.append({**info["final_info"], "noisy_goal": bool(self.noisy[i])})
                    self._start_goal(i, obs["pointgoal"][i])
                else:
                    self._move_goal(i, info["egomotion"])
            self.prev_action = executed
            self.masks = (~dones).float()
            self.expert, self.expert_set = self._expert(infos)
            self.visual = self._visual(obs)
            if stop_early is not None and t + 1 < steps and stop_early(t + 1):
                break
        _, _, last_value, _, _ = self.model.act(self.visual.to(dev), self._goal().to(dev), self.prev_action.to(dev),
                                                self.masks.to(dev), self.state, generator=self.generator)
        stacked = {k: torch.stack(v) for k, v in rec.items() if v}
        return Rollout(**stacked, state0=state0, last_value=last_value.cpu()), finished


class Preemption:
    """DD-PPO's straggler rule for one update: ranks count their finished rollouts in a shared store; a rank still
    collecting stops once ``ceil(sync_frac * world)`` ranks have finished, but not before a quarter of
    ``rollout_steps`` (HL ``ddppo_trainer.py``). Called with the steps taken so far; ``finished()`` counts this rank.
    """

    def __init__(self, store: dist.Store, update: int, world: int, tc: Any) -> None:
        self.store = store
        self.key = f"done/{update}"  # one counter per update: nothing to reset between updates
        self.needed = math.ceil(tc.sync_frac * world)
        self.min_steps = max(1, tc.rollout_steps // 4)

    def __call__(self, steps: int) -> bool:
        return steps >= self.min_steps and int(self.store.add(self.key, 0)) >= self.needed

    def finished(self) -> None:
        self.store.add(self.key, 1)


# ----------------------------------------------------------------------------------------------------------------
# Losses


def expert_cross_entropy(logits: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean cross-entropy of ``logits`` (..., 4) to the expert's ``labels`` (...) over the labelled steps (label
    >= 0; 0 with gradients when none is), and the argmax's accuracy on them."""
    valid = labels >= 0
    if not bool(valid.any()):
        return logits.sum() * 0, torch.tensor(math.nan)
    ce = F.cross_entropy(logits[valid], labels[valid])
    return ce, (logits.argmax(-1)[valid] == labels[valid]).float().mean().detach()


def expert_set_cross_entropy(logits: torch.Tensor, sets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean of -log (the policy's probability of the expert's accepted set) over the labelled steps: ``logits``
    (..., A), ``sets`` (...) bitmasks over the A action ids (0: no label, skipped; 0 with gradients when none is
    labelled); and the share of labelled steps whose argmax lies in the set."""
    valid = sets > 0
    if not bool(valid.any()):
        return logits.sum() * 0, torch.tensor(math.nan)
    bits = torch.arange(logits.shape[-1], device=logits.device)
    accepted = (sets[valid][:, None] >> bits) & 1 == 1
    chosen = logits[valid]
    loss = torch.logsumexp(chosen, -1) - torch.logsumexp(chosen.masked_fill(~accepted, -math.inf), -1)
    hit = accepted.gather(-1, chosen.argmax(-1, keepdim=True)).float().mean().detach()
    return loss.mean(), hit


def _forward(model: torch.nn.Module, rollout: Rollout, index: torch.Tensor, aux: AuxiliaryHeads | None,
             generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """The policy on the sequences of envs ``index``: logits, values and (with ``aux``) each auxiliary loss."""
    if aux is None:
        logits, values, _ = model(**rollout.envs(index))
        return logits, values, {}
    logits, values, _, belief, visual = model(**rollout.envs(index), return_features=True)
    return logits, values, aux(belief, visual, rollout.actions[:, index], rollout.masks[:, index], generator)


def _add_aux(out: dict[str, torch.Tensor], aux_losses: dict[str, torch.Tensor], coef: float) -> None:
    for name, loss in aux_losses.items():
        out["total"] = out["total"] + coef * loss
        out[f"aux_{name}"] = loss


def imitation_loss(model: torch.nn.Module, rollout: Rollout, index: torch.Tensor, returns: torch.Tensor | None,
                   value_coef: float, aux: AuxiliaryHeads | None = None, aux_coef: float = 0.0,
                   generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """Cross-entropy of the policy to the expert's actions of envs ``index`` (steps without a label are skipped),
    plus ``value_coef`` x 0.5 MSE of the critic to ``returns`` (T, N) when given, plus ``aux_coef`` x each
    auxiliary loss of ``aux``."""
    logits, values, aux_losses = _forward(model, rollout, index, aux, generator)
    ce, accuracy = expert_cross_entropy(logits, rollout.expert[:, index])
    out = {"imitation": ce, "accuracy": accuracy}
    total = ce
    if returns is not None:
        value_loss = 0.5 * (values - returns[:, index]).pow(2).mean()
        total = total + value_coef * value_loss
        out["value"] = value_loss
    out["total"] = total
    _add_aux(out, aux_losses, aux_coef)
    return out


def teacher_weight(tc: Any, env_steps: int) -> float:
    """The teacher term's weight after ``env_steps`` of the stage: ``teacher_coef``, moving linearly to
    ``teacher_coef_end`` over ``teacher_anneal_steps`` (0: constant), then kept; 0 without a teacher."""
    if tc.teacher == "none":
        return 0.0
    if tc.teacher_anneal_steps <= 0:
        return tc.teacher_coef
    frac = min(1.0, env_steps / tc.teacher_anneal_steps)
    return tc.teacher_coef + (tc.teacher_coef_end - tc.teacher_coef) * frac


def ppo_minibatch_loss(model: torch.nn.Module, rollout: Rollout, index: torch.Tensor, advantages: torch.Tensor,
                       returns: torch.Tensor, tc: Any, teacher_coef: float = 0.0, aux: AuxiliaryHeads | None = None,
                       generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """Habitat's clipped PPO loss on the sequences of envs ``index``, plus ``teacher_coef`` x the cross-entropy
    to the teacher's actions (``rollout.expert``, at the student's own states) when > 0, plus ``tc.aux_coef`` x each
    auxiliary loss of ``aux``."""
    logits, values, aux_losses = _forward(model, rollout, index, aux, generator)
    log_all = torch.log_softmax(logits, dim=-1)
    actions = rollout.actions[:, index]
    new_log_probs = log_all.gather(-1, actions[..., None]).squeeze(-1)
    entropy = -(log_all.exp() * log_all).sum(-1)
    out = ppo_loss(new_log_probs.flatten(), rollout.log_probs[:, index].flatten(), advantages[:, index].flatten(),
                   values.flatten(), rollout.values[:, index].flatten(), returns[:, index].flatten(),
                   entropy.flatten(), clip=tc.clip, value_coef=tc.value_coef, entropy_coef=tc.entropy_coef,
                   normalize_advantage=tc.normalize_advantage)
    if teacher_coef > 0:
        if tc.teacher_margin_m > 0:
            if rollout.expert_set is None:
                raise RuntimeError("a set-valued teacher (teacher_margin_m > 0) needs the envs' expert_set labels")
            ce, accuracy = expert_set_cross_entropy(logits, rollout.expert_set[:, index])
        else:
            ce, accuracy = expert_cross_entropy(logits, rollout.expert[:, index])
        out["total"] = out["total"] + teacher_coef * ce
        out.update(teacher=ce, teacher_accuracy=accuracy)
    _add_aux(out, aux_losses, tc.aux_coef)
    return out


# ----------------------------------------------------------------------------------------------------------------
# Checkpoints


def export_weights(checkpoint: str | Path, out: str | Path, fp16: bool = False) -> Path:
    """A small shippable copy of a checkpoint: weights, config, stage, update and env steps, no optimizer;
    ``fp16`` stores the weights as float16 (loading restores float32 parameters)."""
    state = read_policy_checkpoint(checkpoint)
    # what is shipped must load: the network its config describes takes every weight, by name and shape
    load_weights(build_policy(checkpoint_config(state, checkpoint, PolicyCheckpointError)), state["model"], checkpoint,
                 "policy", PolicyCheckpointError)
    small = {k: state[k] for k in CHECKPOINT_KEYS}
    small.update(format=CHECKPOINT_FORMAT, history=state.get("history", []))
    if "provenance" in state:
        small["provenance"] = state["provenance"]
    return save_weights_only(out, small, fp16)


# ----------------------------------------------------------------------------------------------------------------
# Training


def shard_episodes(episodes: list[Episode], num_shards: int, shard: int, offset: int) -> list[Episode]:
    """Contiguous block ``shard`` of ``num_shards`` (so an env stays in a house for its consecutive episodes),
    rotated by ``offset`` episodes so a resumed run does not replay the episodes it has seen."""
    if len(episodes) < num_shards:
        raise ValueError(f"{len(episodes)} training episodes cannot feed {num_shards} environments")
    lo, hi = shard * len(episodes) // num_shards, (shard + 1) * len(episodes) // num_shards
    block = episodes[lo:hi]
    k = offset % len(block)
    return block[k:] + block[:k]


def stage_expert(tc: Any, stage: str) -> str | None:
    """The oracle the env workers run beside the envs: the imitated expert in bc / dagger, the teacher in ppo
    (``VectorPointNavEnv``'s name for it), None for plain PPO."""
    if stage != "ppo":
        return tc.expert
    return {"none": None, "oracle": "follower", "planner": "planner"}[tc.teacher]


def stage_budget(config: Config, stage: str) -> int:
    """Env steps (all ranks) of ``stage``."""
    tc = config.policy_train
    return {"bc": tc.bc_steps, "dagger": tc.dagger_steps, "ppo": tc.ppo_steps}[stage]


def stage_lr(tc: Any, stage: str, env_steps: int, budget: int) -> float:
    """Adam rate of the update that starts after ``env_steps`` of the stage's ``budget``: ``il_lr`` for imitation,
    ``lr`` for PPO, times ``1 - env_steps / budget`` (never below 0) when ``linear_lr_decay`` is on."""
    if stage != "ppo":
        return tc.il_lr
    if not tc.linear_lr_decay or budget <= 0:
        return tc.lr
    return tc.lr * max(0.0, 1.0 - env_steps / budget)


@dataclass
class _PolicyRun:
    """One policy training run's objects and counters (``update``, ``env_steps`` are saved in its checkpoints)."""

    config: Config
    stage: str
    info: DistInfo
    model: PolicyNet
    ddp_model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    generator: torch.Generator
    """Action sampling, expert mixing and mini-batch order."""
    run_log: RunLog
    last_path: Path
    update: int = 0
    env_steps: int = 0
    aux: AuxiliaryHeads | None = None
    """The auxiliary heads (``policy_train.aux_tasks``), trained beside the policy and saved as ``aux``."""
    ddp_aux: torch.nn.Module | None = None
    saved_collection: dict[str, Any] | None = None
    """The resumed checkpoint's ``collection`` entry (None when starting, or for checkpoints written before it)."""
    env_offset: int = 0
    """The episode rotation the envs were built with (``shard_episodes``), kept in the checkpoint."""
    episodes_sha256: str = ""
    """``episodes_digest`` of the training episodes (a saved collection resumes only on the same list)."""
    provenance_stages: tuple[list[dict[str, Any]], dict[str, Any]] | None = None
    """(earlier stages, this run's stage) of the checkpoints' ``provenance`` (``mapless.provenance``)."""

    def save(self, collection: dict[str, Any] | None = None) -> None:
        """Checkpoint this moment to ``last_path`` (rank 0 writes; every rank takes part in the gathers).
        ``collection``: this rank's ``_collection_state``, saved so that a resume continues bit for bit."""
        world = self.info.world_size
        ckpt = {"format": CHECKPOINT_FORMAT, "model": self.model.state_dict(),
                "optimizer": self.optimizer.state_dict(), "config": self.config.to_dict(), "stage": self.stage,
                "update": self.update, "env_steps": self.env_steps,
                "rng": all_rng_states(world, {"sampling": self.generator}), "world_size": world,
                "seed": self.config.policy_train.seed}
        if self.aux is not None:
            ckpt["aux"] = self.aux.state_dict()
        if self.provenance_stages is not None:
            ckpt["provenance"] = provenance(*self.provenance_stages, self.env_steps)
        if collection is not None:
            ranks: list[Any] = [collection]
            if world > 1:
                ranks = [None] * world
                dist.all_gather_object(ranks, collection)
            ckpt["collection"] = {"format": COLLECTION_FORMAT, "env_offset": self.env_offset,
                                  "num_envs": self.config.policy_train.num_envs, "world_size": world,
                                  "episodes_sha256": collection["episodes_sha256"], "ranks": ranks}
        bad = nonfinite_weights({**ckpt["model"], **{f"aux.{k}": v for k, v in ckpt.get("aux", {}).items()}})
        if bad:  # identical on every rank (DDP averages the gradients), so every rank stops here
            raise DivergedError(f"policy train: {len(bad)} weight tensors became NaN or infinite by update "
                                f"{self.update} (lr {self.config.policy_train.lr:g}); not saved, {self.last_path} "
                                "keeps the last good checkpoint")
        if self.info.is_main:
            save_checkpoint(self.last_path, ckpt)


def check_policy_run(config: Config, stage: str, out_dir: str | Path, *, resume: bool = True,
                     init: str | Path | None = None) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The checks ``train_policy`` runs first, alone: ``out_dir/last.pt`` (when resuming) must be a policy checkpoint
    of this stage and config (apart from ``RESUMABLE_FIELDS``), ``init`` one of the same network (blindness aside:
    a blind run may start from a sighted policy's weights), else
    PolicyCheckpointError naming the file and the differing fields. Returns (resumed state, init state), either
    None. The CLI calls it before it spends minutes generating training episodes."""
    ignore = [f"policy_train.{name}" for name in RESUMABLE_FIELDS] + ["vo", "vo_train", "vo_data", "odometry"]
    return resume_or_start(Path(out_dir) / "last.pt", read_policy_checkpoint, config.to_dict(), ignore,
                           resume=resume, init=init, init_section="policy", init_what="policy network",
                           error=PolicyCheckpointError, identity={"stage": stage}, init_ignore=["blind"])


def _start_policy_run(config: Config, stage: str, out_dir: Path, info: DistInfo, *, resume: bool,
                      init: str | Path | None, episodes: list[Episode]) -> tuple[_PolicyRun, bool]:
    """Build (or restore from ``out_dir/last.pt``) the run on ``episodes``; returns it and whether it resumed.
    Every check runs before anything is written."""
    tc, last_path = config.policy_train, out_dir / "last.pt"
    state, init_state = check_policy_run(config, stage, out_dir, resume=resume, init=init)
    _use_threads(tc.torch_threads)
    seed_everything(tc.seed + info.rank)
    generator = torch.Generator().manual_seed(tc.seed + info.rank)
    model = build_policy(config).to(info.device)
    aux = build_aux_heads(config)
    params = list(model.parameters()) + (list(aux.parameters()) if aux is not None else [])
    optimizer = torch.optim.Adam(params, lr=stage_lr(tc, stage, 0, stage_budget(config, stage)), eps=tc.adam_eps)
    if init_state is not None:
        load_weights(model, init_state["model"], init, "policy", PolicyCheckpointError)
    update = env_steps = 0
    if state is not None:
        load_weights(model, state["model"], last_path, "policy", PolicyCheckpointError)
        if aux is not None:
            if not isinstance(state.get("aux"), dict):
                raise PolicyCheckpointError(f"{last_path}: holds no auxiliary heads' weights for {tc.aux_tasks}")
            load_weights(aux, state["aux"], last_path, "auxiliary heads", PolicyCheckpointError)
        load_optimizer(optimizer, state, last_path, PolicyCheckpointError)
        update, env_steps = state["update"], state["env_steps"]
        if state["world_size"] == info.world_size:
            set_rng_state(state["rng"][info.rank], {"sampling": generator})
    ddp_model = DistributedDataParallel(model) if info.world_size > 1 else model
    ddp_aux = DistributedDataParallel(aux) if aux is not None and info.world_size > 1 else aux
    run_log = RunLog(out_dir, append=state is not None, purge_step=update, enabled=info.is_main,
                     purge_key="update")
    saved = state.get("collection") if state is not None else None
    run = _PolicyRun(config, stage, info, model, ddp_model, optimizer, generator, run_log, last_path, update,
                     env_steps, aux=aux, ddp_aux=ddp_aux, saved_collection=saved if isinstance(saved, dict) else None)
    run.episodes_sha256 = episodes_digest(episodes)
    run.provenance_stages = _provenance_stages(config, stage, info, state, init, init_state, episodes,
                                               run.episodes_sha256)
    return run, state is not None


def _provenance_stages(config: Config, stage: str, info: DistInfo, state: dict[str, Any] | None,
                       init: str | Path | None, init_state: dict[str, Any] | None, episodes: list[Episode],
                       digest: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(earlier stages, this run's stage): a resumed run keeps its checkpoint's; a new one takes its init's stages
    and describes itself (data: the training episodes; the options that set the stage apart)."""
    saved = stages_of(state)
    if saved:
        return saved[:-1], saved[-1]
    tc = config.policy_train
    options = {"lr": tc.lr if stage == "ppo" else tc.il_lr, "linear_lr_decay": tc.linear_lr_decay,
               "terminal_reward": config.task.terminal_reward_measure, "expert": stage_expert(tc, stage),
               "teacher": tc.teacher, "teacher_coef": tc.teacher_coef, "teacher_anneal_steps": tc.teacher_anneal_steps,
               "teacher_margin_m": tc.teacher_margin_m, "aux_tasks": list(tc.aux_tasks), "aux_coef": tc.aux_coef,
               "goal_noise_fraction": tc.goal_noise_fraction,
               "blind": config.policy.blind, "num_envs": tc.num_envs, "world_size": info.world_size}
    data = {"split": "train", "episodes": len(episodes), "scenes": len({e.scene_id for e in episodes}),
            "episodes_sha256": digest}
    current = provenance_stage(f"policy {stage}", preset=config.name, seed=tc.seed, data=data,
                               init=init_reference(init, init_state), options=options)
    return stages_of(init_state) if state is None else [], current


def build_aux_heads(config: Config) -> AuxiliaryHeads | None:
    """The auxiliary heads of ``config.policy_train.aux_tasks`` for ``config``'s policy (None without tasks)."""
    tc = config.policy_train
    if not tc.aux_tasks:
        return None
    return AuxiliaryHeads(tc.aux_tasks, config.policy.rnn_hidden, config.policy.hidden_size, tc.aux_hidden,
                          tc.cpc_steps)


def _use_threads(threads: int) -> None:
    """Set torch's intra-op threads to ``threads`` (0: leave them)."""
    if threads and torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def _learn(run: _PolicyRun, rollout: Rollout, advantages: torch.Tensor, returns: torch.Tensor,
           buffer: deque[tuple[Rollout, torch.Tensor]], teacher_coef: float = 0.0) -> dict[str, list[float]]:
    """The update's gradient steps: ``ppo_epochs`` passes of clipped PPO over ``rollout``, or ``il_epochs`` passes of
    imitation over the rollouts in ``buffer`` (this one appended); mini-batches split the environments. Returns
    each loss term and the gradient norm per mini-batch."""
    tc = run.config.policy_train
    run.model.train()
    params = list(run.model.parameters()) + (list(run.aux.parameters()) if run.aux is not None else [])
    stats: dict[str, list[float]] = {}
    if run.stage == "ppo":
        passes = [(rollout, advantages, returns)] * tc.ppo_epochs
    else:
        buffer.append((rollout, returns))
        passes = [(r, None, ret) for r, ret in buffer] * tc.il_epochs
    for r, adv, ret in passes:
        order = torch.randperm(r.masks.shape[1], generator=run.generator)
        for index in order.chunk(tc.num_mini_batches):
            if run.stage == "ppo":
                losses = ppo_minibatch_loss(run.ddp_model, r, index, adv, ret, tc, teacher_coef, run.ddp_aux,
                                            run.generator)
            else:
                losses = imitation_loss(run.ddp_model, r, index, ret if tc.il_value_loss else None, tc.value_coef,
                                        run.ddp_aux, tc.aux_coef, run.generator)
            if run.info.world_size == 1 and not bool(torch.isfinite(losses["total"].detach())):
                loss = float(losses["total"].detach())
                raise DivergedError(f"policy train: the {run.stage} loss is {loss:g} at update {run.update + 1} (lr "
                                    f"{tc.lr:g}); stopped before that step, {run.last_path} keeps the last checkpoint")
            run.optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(params, tc.max_grad_norm)
            run.optimizer.step()
            for k, v in losses.items():
                stats.setdefault(k, []).append(float(v.detach()))
            stats.setdefault("grad_norm", []).append(float(grad_norm))
    return stats


def episodes_digest(episodes: list[Episode]) -> str:
    """SHA-256 of the training episodes' (scene, id) sequence: a saved collection resumes only on the same list."""
    digest = hashlib.sha256()
    for e in episodes:
        digest.update(f"{e.scene_id}\0{e.episode_id}\n".encode())
    return digest.hexdigest()


def _start_collection(run: _PolicyRun, envs: VectorPointNavEnv, saved: dict[str, Any] | None, why_not: str | None,
                      ) -> tuple[Collector, deque[tuple[Rollout, torch.Tensor]], deque[dict[str, Any]]]:
    """The collector, imitation buffer and recent episodes: where the checkpoint left them (bit for bit), or fresh
    (a new run, or, with ``why_not``, a checkpoint without the state resumed on fresh episodes past those already
    seen). ``saved, why_not``: ``_resumable_collection``'s answer."""
    tc = run.config.policy_train
    collector = Collector(envs, run.model, run.config, run.info.device, run.generator)
    buffer: deque[tuple[Rollout, torch.Tensor]] = deque(maxlen=tc.il_buffer_rollouts)
    recent: deque[dict[str, Any]] = deque(maxlen=100)
    if saved is not None:
        _restore_collection(saved, collector, buffer, recent)
    else:
        if why_not is not None:
            run.run_log.event("inexact_resume", update=run.update, reason=why_not)
        collector.reset(seed=tc.seed + 1000 * run.info.rank + 7919 * run.update)
    return collector, buffer, recent


def _resumable_collection(run: _PolicyRun, resumed: bool) -> tuple[dict[str, Any] | None, str | None]:
    """This rank's saved collection state when the run resumes a checkpoint holding one for its envs, else
    (None, why; why is None for a run that does not resume)."""
    if not resumed:
        return None, None
    saved, tc = run.saved_collection, run.config.policy_train
    if saved is None:
        return None, "the checkpoint holds no environment state (written by an older version)"
    if saved.get("format") != COLLECTION_FORMAT:
        return None, f"its environment state is of format {saved.get('format')!r}"
    if saved["world_size"] != run.info.world_size or saved["num_envs"] != tc.num_envs:
        return None, (f"it was written by {saved['world_size']} rank(s) x {saved['num_envs']} envs, this run has "
                      f"{run.info.world_size} x {tc.num_envs}")
    if saved["episodes_sha256"] != run.episodes_sha256:
        return None, "its training episodes differ from this run's"
    return saved["ranks"][run.info.rank], None


def _collection_state(collector: Collector, buffer: deque[tuple[Rollout, torch.Tensor]],
                      recent: deque[dict[str, Any]], digest: str) -> dict[str, Any]:
    """What a checkpoint keeps of this rank's collection: envs and collector, the imitation buffer, the recent
    episodes of the logged statistics."""
    return {"collector": collector.get_state(), "episodes_sha256": digest,
            "buffer": [({f.name: getattr(r, f.name) for f in dataclasses.fields(r)}, ret) for r, ret in buffer],
            "recent": list(recent)}


def _restore_collection(saved: dict[str, Any], collector: Collector, buffer: deque[tuple[Rollout, torch.Tensor]],
                        recent: deque[dict[str, Any]]) -> None:
    collector.set_state(saved["collector"])
    buffer.extend((Rollout(**fields), ret) for fields, ret in saved["buffer"])
    recent.extend(saved["recent"])


def _episode_record(info: dict[str, Any]) -> dict[str, Any]:
    """The measures of a finished episode the logged statistics use (plain numbers, checkpointed)."""
    return {"success": float(info["success"]), "spl": float(info["spl"]), "collisions": int(info["collisions"]),
            "noisy_goal": bool(info["noisy_goal"])}


def check_oracle_scenes(config: Config, stage: str, episodes: list[Episode], scenes_dir: str | Path | None,
                        scene_cache: str | Path | bool | None) -> None:
    """When the stage runs an oracle (the bc / dagger expert, the ppo teacher), every mesh scene of ``episodes``
    must give it geodesics: SceneError naming the scene (and the oracle) unless the scene prepares and each of its
    episodes has start and goal on one navigable island. Run before any environment starts; procedural houses are
    generated navigable and skipped."""
    expert = stage_expert(config.policy_train, stage)
    if expert is None:
        return
    who = f"policy train --stage {stage}: the {'teacher' if stage == 'ppo' else 'expert'} ({expert})"
    by_scene: dict[str, list[Episode]] = {}
    for e in episodes:
        if parse_scene_id(e.scene_id) is None:
            by_scene.setdefault(e.scene_id, []).append(e)
    for sid, scene_episodes in tqdm(by_scene.items(), desc=f"{who}: mesh scenes checked", unit="scene",
                                    file=sys.stderr, disable=len(by_scene) < 2):  # prepared once, then cached
        try:
            scene = load_scene(sid, config, scenes_dir=scenes_dir, floor_y=scene_episodes[0].start_position[1],
                               scene_cache=scene_cache)
            for e in scene_episodes:
                check_episode(e, scene, f"scene {sid!r}")
        except (SceneError, EpisodeError) as err:
            raise SceneError(f"{who} needs geodesics in scene {sid!r}, which has none usable: {err}") from err


def _make_envs(run: _PolicyRun, episodes: list[Episode], scenes_dir: str | Path | None,
               scene_cache: str | Path | bool | None, saved: dict[str, Any] | None) -> VectorPointNavEnv:
    """This rank's vector env: ``num_envs`` contiguous shards of the episodes, rotated past those already seen (or,
    resuming a ``saved`` collection, rotated as the saving run's were, so the saved env states apply)."""
    tc, rank = run.config.policy_train, run.info.rank
    total_envs = tc.num_envs * run.info.world_size
    if saved is not None:
        run.env_offset = int(run.saved_collection["env_offset"])
    else:  # ~ episodes already run per env (episodes average ~50-100 steps)
        run.env_offset = run.update * tc.rollout_steps // 50
    offset = run.env_offset
    shards = [shard_episodes(episodes, total_envs, rank * tc.num_envs + i, offset) for i in range(tc.num_envs)]
    return VectorPointNavEnv(run.config, shards, envs_per_worker=tc.envs_per_worker, seed=tc.seed + 1000 * rank,
                             expert=stage_expert(tc, run.stage), scenes_dir=scenes_dir, scene_cache=scene_cache,
                             expert_margin_m=tc.teacher_margin_m if run.stage == "ppo" else 0.0)


def train_policy(
    config: Config,
    stage: str,
    episodes: list[Episode],
    out_dir: str | Path,
    *,
    init: str | Path | None = None,
    resume: bool = True,
    max_updates: int | None = None,
    device: str | torch.device | None = None,
    progress: bool = True,
    scenes_dir: str | Path | None = None,
    scene_cache: str | Path | bool | None = True,
) -> dict[str, Any]:
    """Run ``stage`` ('bc', 'dagger', 'ppo') of ``config.policy_train`` on ``episodes`` (training episodes) until its
    env-step budget, writing ``out_dir/last.pt``, ``log.jsonl`` and ``tb/``; returns a JSON-able summary.

    ``init``: a policy checkpoint whose weights start a fresh run (e.g. the bc stage's for dagger); ignored when
    resuming. ``resume`` continues ``out_dir/last.pt`` (same config apart from ``RESUMABLE_FIELDS`` and the same
    stage, else PolicyCheckpointError naming the file, which stays untouched). ``max_updates`` stops (after a
    checkpoint) once this many updates have run in total: the next call continues. SIGINT / SIGTERM (``StopRequest``)
    stop it after the current update, checkpointed; the summary's ``signal`` names the signal (else None).
    ``scene_cache``: where scenes' preparation is kept (a folder, True: the default, False: none).
    """
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; expected one of {', '.join(STAGES)}")
    tc, out_dir = config.policy_train, Path(out_dir)
    info, owns_group = setup_distributed(device)
    run = envs = None
    stop = StopRequest()
    try:
        run, resumed = _start_policy_run(config, stage, out_dir, info, resume=resume, init=init, episodes=episodes)
        budget = stage_budget(config, stage)
        run.run_log.event("resume" if resumed else "start", stage=stage, update=run.update, env_steps=run.env_steps,
                          world_size=info.world_size, init=None if init is None else str(init),
                          config=config.to_dict())
        if run.env_steps >= budget or (max_updates is not None and run.update >= max_updates):
            return _summary(stage, run.update, run.env_steps, budget, run.last_path, info.is_main, [], None)
        check_oracle_scenes(config, stage, episodes, scenes_dir, scene_cache)
        saved, why_not = _resumable_collection(run, resumed)
        envs = _make_envs(run, episodes, scenes_dir, scene_cache, saved)
        collector, buffer, recent = _start_collection(run, envs, saved, why_not)
        store = dist.PrefixStore("ddppo", info.store) if info.world_size > 1 else None
        bar = tqdm(total=budget, initial=min(run.env_steps, budget), unit="step", file=sys.stderr,
                   disable=not (progress and info.is_main), desc=f"policy {stage}", dynamic_ncols=True)
        last: dict[str, float] = {}
        stop.install()
        signalled = False
        while run.env_steps < budget and (max_updates is None or run.update < max_updates) and not signalled:
            t0, cpu0, env_cpu0 = time.perf_counter(), time.process_time(), envs.cpu_breakdown()
            frac = min(1.0, run.env_steps / budget) if budget else 1.0
            beta = {"bc": 1.0, "ppo": 0.0}.get(
                stage, tc.dagger_beta_start + (tc.dagger_beta_end - tc.dagger_beta_start) * frac)
            lr = stage_lr(tc, stage, run.env_steps, budget)
            for group in run.optimizer.param_groups:
                group["lr"] = lr
            preemption = Preemption(store, run.update, info.world_size, tc) if store is not None else None
            run.model.eval()
            _use_threads(tc.torch_threads)
            rollout, finished = collector.collect(tc.rollout_steps, beta, stop_early=preemption)
            if preemption is not None:
                preemption.finished()
            t_collect, cpu_collect = time.perf_counter() - t0, time.process_time() - cpu0
            advantages, returns = compute_gae(rollout.rewards, rollout.values, rollout.dones, rollout.last_value,
                                              tc.gamma, tc.gae_lambda)
            recent.extend(_episode_record(f) for f in finished)
            _use_threads(tc.update_threads or tc.torch_threads)
            teacher_coef = teacher_weight(tc, run.env_steps) if stage == "ppo" else 0.0
            stats = _learn(run, rollout, advantages, returns, buffer, teacher_coef)
            steps_all = int(mean_over_ranks(torch.tensor(float(rollout.steps * tc.num_envs)), info.world_size)
                            * info.world_size)
            run.update += 1
            run.env_steps += steps_all
            bar.update(steps_all)
            if run.update % tc.log_every == 0:
                last = {k: float(np.mean(v)) for k, v in stats.items()}
                last.update(beta=beta, lr=lr, teacher_coef=teacher_coef, rollout_steps=rollout.steps,
                            env_steps_per_s=steps_all / (time.perf_counter() - t0), collect_s=t_collect,
                            update_s=time.perf_counter() - t0 - t_collect,
                            **_cpu_stats(cpu0, cpu_collect, env_cpu0, envs.cpu_breakdown()),
                            explained_variance=explained_variance(rollout.values.flatten(), returns.flatten()),
                            **_recent_stats(recent))
                _log_update(run, last, bar)
            signalled = stop.requested(info.world_size, info.device)
            if (run.update % tc.checkpoint_every == 0 or run.env_steps >= budget or run.update == max_updates
                    or signalled):
                run.save(_collection_state(collector, buffer, recent, run.episodes_sha256))
        bar.close()
        summary = _summary(stage, run.update, run.env_steps, budget, run.last_path, info.is_main, list(recent), last,
                           stop.signal_name)
        run.run_log.event("end", **{k: v for k, v in summary.items() if k != "recent"})
        return summary
    finally:
        stop.restore()
        if envs is not None:
            envs.close()
        if run is not None:
            run.run_log.close()
        if owns_group:
            dist.destroy_process_group()


def _cpu_stats(cpu0: float, cpu_collect: float, env_cpu0: tuple[float, float, float],
               env_cpu1: tuple[float, float, float]) -> dict[str, float]:
    """The update's CPU seconds: this process while collecting (inference, preprocessing, bookkeeping) and while
    learning (GAE, gradient steps), and the env workers' (busy: serving steps; total: with their polling; expert:
    the part of busy the expert or teacher took)."""
    return {"collect_cpu_s": cpu_collect, "update_cpu_s": time.process_time() - cpu0 - cpu_collect,
            "env_busy_cpu_s": env_cpu1[0] - env_cpu0[0], "env_cpu_s": env_cpu1[1] - env_cpu0[1],
            "expert_cpu_s": env_cpu1[2] - env_cpu0[2]}


def _recent_stats(recent: deque[dict[str, Any]]) -> dict[str, float]:
    """Episodes finished in the last 100 and their mean success, SPL and collisions (NaN when none)."""
    def mean(key: str) -> float:
        return float(np.mean([f[key] for f in recent])) if recent else math.nan

    stats = {"episodes": len(recent), "success": mean("success"), "spl": mean("spl"),
             "collisions": mean("collisions")}
    noisy = [f for f in recent if f.get("noisy_goal")]
    if noisy:  # with goal_noise_fraction > 0: the share and the SPL of the episodes tracked with noise
        stats.update(noisy_goal=len(noisy) / len(recent), noisy_spl=float(np.mean([f["spl"] for f in noisy])))
    return stats


def _log_update(run: _PolicyRun, last: dict[str, float], bar: tqdm) -> None:
    """One ``update`` JSON line, its TensorBoard scalars and the progress bar's numbers."""
    run.run_log.event("update", stage=run.stage, update=run.update, env_steps=run.env_steps, **last)
    for k, v in last.items():
        run.run_log.scalar(f"{run.stage}/{k}", v, run.env_steps)
    bar.set_postfix(success=f"{last['success']:.2f}", spl=f"{last['spl']:.2f}", sps=f"{last['env_steps_per_s']:.0f}")


def _summary(stage: str, update: int, env_steps: int, budget: int, last_path: Path, is_main: bool,
             recent: list[dict[str, Any]], last: dict[str, float] | None,
             signal: str | None = None) -> dict[str, Any]:
    return json_safe({
        "stage": stage, "update": update, "env_steps": env_steps, "budget": budget, "finished": env_steps >= budget,
        "last_checkpoint": str(last_path) if is_main and last_path.exists() else None,
        "recent_success": float(np.mean([f["success"] for f in recent])) if recent else None,
        "recent_spl": float(np.mean([f["spl"] for f in recent])) if recent else None,
        "last_update": last,
        "signal": signal,
    })
