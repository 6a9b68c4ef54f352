"""The auxiliary losses and the teacher term of policy training against hand-computed cases, the teacher's labels
against the oracle on the true state, and the bad-input check of a teacher on a scene without geodesics."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from mapless.config import TINY
from mapless.policy import train as policy_train
from mapless.policy.auxiliary import (
    CPCA,
    AuxiliaryHeads,
    cpc_a_loss,
    episode_starts,
    future_valid,
    inverse_dynamics_loss,
    sample_temporal_pairs,
    temporal_distance_loss,
)
from mapless.policy.model import build_policy
from mapless.policy.train import (
    Rollout,
    check_oracle_scenes,
    expert_cross_entropy,
    ppo_minibatch_loss,
    stage_expert,
    teacher_weight,
)
from mapless.scenes.catalog import SceneError
from mapless.task.episodes import Episode

pytestmark = pytest.mark.filterwarnings("ignore:Converting a tensor with requires_grad")

MASKS = torch.tensor([[0, 1], [1, 1], [1, 1], [0, 1], [1, 1]], dtype=torch.float32)
"""(T=5, N=2): env 0 starts episodes at steps 0 and 3; env 1 runs one episode from before the rollout."""


def _linear(weight, bias):
    layer = nn.Linear(len(weight[0]), len(weight))
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(weight, dtype=torch.float32))
        layer.bias.copy_(torch.tensor(bias, dtype=torch.float32))
    return layer


def test_episode_starts_and_future_validity_never_cross_an_episode_start():
    assert episode_starts(MASKS).tolist() == [[0, 0], [0, 0], [0, 0], [3, 0], [3, 0]]
    assert future_valid(MASKS, 1).tolist() == [[True, True], [True, True], [False, True], [True, True],
                                               [False, False]]
    assert future_valid(MASKS, 2).tolist() == [[True, True], [False, True], [False, True], [False, False],
                                               [False, False]]
    assert not future_valid(MASKS, 5).any()


def test_inverse_dynamics_is_cross_entropy_over_valid_next_steps():
    belief = torch.zeros(5, 2, 1)
    actions = torch.tensor([[1, 3], [2, 3], [3, 2], [1, 1], [0, 2]])
    visual = torch.zeros(5, 2, 4)
    # visual[t + 1] is the one-hot of the action at t; the head reads the visual part only
    for t in range(4):
        for n in range(2):
            visual[t + 1, n, actions[t, n]] = 1.0
    head = _linear([[0, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]], [0, 0, 0, 0])
    expected = -math.log(math.e / (math.e + 3))  # the right action scores 1, the other three 0
    assert float(inverse_dynamics_loss(head, belief, visual, actions, MASKS)) == pytest.approx(expected, rel=1e-6)
    # a constant head: the mean of -log softmax(bias)[a] over the 7 valid steps (env 0: t = 0, 1, 3; env 1: 0..3)
    bias = [1.0, 2.0, 3.0, 4.0]
    const = _linear([[0.0] * 5] * 4, bias)
    log_z = math.log(sum(math.exp(b) for b in bias))
    labels = [1, 2, 1, 3, 3, 2, 1]
    expected = sum(log_z - bias[a] for a in labels) / len(labels)
    assert float(inverse_dynamics_loss(const, belief, visual, actions, MASKS)) == pytest.approx(expected, rel=1e-6)


def test_temporal_pairs_lie_in_their_episode_and_the_loss_is_their_squared_error():
    g = torch.Generator().manual_seed(0)
    t, n, i, j, target = sample_temporal_pairs(MASKS, g)
    # (t, n) with at least one earlier step of their episode in the rollout: env 0 t = 1, 2, 4; env 1 t = 1..4
    assert sorted(zip(t.tolist(), n.tolist())) == [(1, 0), (1, 1), (2, 0), (2, 1), (3, 1), (4, 0), (4, 1)]
    starts = episode_starts(MASKS)
    for tt, nn_, ii, jj, y in zip(t.tolist(), n.tolist(), i.tolist(), j.tolist(), target.tolist()):
        s = int(starts[tt, nn_])
        assert s <= ii <= tt and s <= jj <= tt
        assert y == pytest.approx((jj - ii) / (tt - s))
    belief = torch.zeros(5, 2, 1)
    visual = torch.arange(5, dtype=torch.float32).view(5, 1, 1).expand(5, 2, 1).contiguous()  # visual[i] = i
    head = _linear([[0.0, -1.0, 1.0]], [0.0])  # predicts visual[j] - visual[i] = j - i
    expected = np.mean([((jj - ii) - y) ** 2 for ii, jj, y in zip(i.tolist(), j.tolist(), target.tolist())])
    got = temporal_distance_loss(head, belief, visual, t, n, i, j, target)
    assert float(got) == pytest.approx(expected, rel=1e-6)


def test_cpc_a_scores_the_true_future_against_the_given_negatives():
    torch.manual_seed(0)
    module = CPCA(belief_dim=3, visual_dim=1, hidden=4, steps=2)
    module.score = _linear([[0.0, 0.0, 0.0, 1.0]], [0.0])  # the score is the visual value itself
    belief = torch.randn(5, 2, 3)
    visual = torch.randn(5, 2, 1)
    actions = torch.randint(0, 4, (5, 2))
    negatives = torch.randint(0, 10, (2, 5, 2))
    flat = visual.flatten(0, 1)[:, 0]
    pos, neg = [], []
    for k in (1, 2):  # a naive loop over (t, n, k) whose steps t + 1 .. t + k are all in t's episode
        for t in range(5):
            for n in range(2):
                if t + k < 5 and all(MASKS[t + d, n] > 0 for d in range(1, k + 1)):
                    pos.append(float(visual[t + k, n, 0]))
                    neg.append(float(flat[negatives[k - 1, t, n]]))
    softplus = lambda x: math.log1p(math.exp(x))  # noqa: E731
    expected = 0.5 * (np.mean([softplus(-p) for p in pos]) + np.mean([softplus(q) for q in neg]))
    got = cpc_a_loss(module, belief, visual, actions, MASKS, negatives)
    assert float(got) == pytest.approx(expected, rel=1e-5)


def test_cpc_a_prediction_k_reads_only_the_next_k_actions():
    torch.manual_seed(0)
    module = CPCA(belief_dim=3, visual_dim=1, hidden=4, steps=3)
    belief = torch.randn(6, 1, 3)
    actions = torch.randint(0, 4, (6, 1))
    base = module.predictions(belief, actions)
    changed = actions.clone()
    changed[3, 0] = (changed[3, 0] + 1) % 4  # the action at t + 2 for t = 1
    other = module.predictions(belief, changed)
    assert torch.equal(base[0, 1], other[0, 1]) and torch.equal(base[1, 1], other[1, 1])  # k = 1, 2 from t = 1
    assert not torch.equal(base[2, 1], other[2, 1])  # k = 3 reads it


def test_aux_losses_are_zero_with_gradients_when_nothing_is_valid():
    heads = AuxiliaryHeads(("inverse_dynamics", "temporal_distance", "cpc_a"), 3, 2, hidden=4, cpc_steps=2)
    masks = torch.zeros(3, 2)  # every step starts an episode
    belief = torch.randn(3, 2, 3, requires_grad=True)
    losses = heads(belief, torch.randn(3, 2, 2), torch.zeros(3, 2, dtype=torch.long), masks, torch.Generator())
    assert set(losses) == {"inverse_dynamics", "temporal_distance", "cpc_a"}
    total = sum(losses.values())
    assert float(total) == 0.0
    total.backward()  # every head takes part in autograd (DDP needs a gradient for each)
    assert all(p.grad is not None for p in heads.parameters())


def test_teacher_weight_anneals_linearly_then_stays():
    tc = replace(TINY.policy_train, teacher="planner", teacher_coef=0.5, teacher_coef_end=0.1,
                 teacher_anneal_steps=200)
    assert [teacher_weight(tc, s) for s in (0, 100, 200, 900)] == pytest.approx([0.5, 0.3, 0.1, 0.1])
    assert teacher_weight(replace(tc, teacher_anneal_steps=0), 900) == 0.5
    assert teacher_weight(replace(tc, teacher="none"), 0) == 0.0
    assert stage_expert(tc, "ppo") == "planner" and stage_expert(replace(tc, teacher="oracle"), "ppo") == "follower"
    assert stage_expert(replace(tc, teacher="none"), "ppo") is None and stage_expert(tc, "dagger") == tc.expert


def _rollout(t=6, n=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    model = build_policy(TINY)
    h, w = model.input_hw
    masks = (torch.rand(t, n, generator=g) > 0.2).float()
    expert = torch.randint(0, 4, (t, n), generator=g)
    expert[0, 0] = -1  # an unlabelled step
    return model, Rollout(
        visual=torch.rand(t, n, 1, h, w, generator=g), goal=torch.rand(t, n, 2, generator=g),
        prev_action=torch.randint(-1, 4, (t, n), generator=g), masks=masks,
        actions=torch.randint(0, 4, (t, n), generator=g), expert=expert,
        log_probs=-torch.rand(t, n, generator=g) - 1, values=torch.randn(t, n, generator=g),
        rewards=torch.randn(t, n, generator=g), dones=masks.roll(-1, 0) == 0,
        state0=torch.randn(4, n, 32, generator=g), last_value=torch.randn(n, generator=g))


def test_the_teacher_term_adds_its_weight_times_the_cross_entropy_to_its_labels():
    torch.manual_seed(0)
    model, r = _rollout()
    index = torch.arange(2)
    adv, ret = torch.randn(6, 2), torch.randn(6, 2)
    tc = TINY.policy_train
    plain = ppo_minibatch_loss(model, r, index, adv, ret, tc)
    taught = ppo_minibatch_loss(model, r, index, adv, ret, tc, teacher_coef=0.7)
    logits, _, _ = model(**r.envs(index))
    log_p = torch.log_softmax(logits, -1)
    terms = [-float(log_p[t, n, r.expert[t, n]]) for t in range(6) for n in range(2) if r.expert[t, n] >= 0]
    ce = sum(terms) / len(terms)  # 11 labelled steps
    assert float(taught["teacher"]) == pytest.approx(ce, rel=1e-5)
    assert float(taught["total"] - plain["total"]) == pytest.approx(0.7 * ce, rel=1e-5)
    assert float(taught["policy"]) == float(plain["policy"])


def test_acceptable_actions_on_hand_made_values():
    from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
    from mapless.task.oracles import acceptable_actions

    values = {MOVE_FORWARD: 2.00, TURN_LEFT: 2.03, TURN_RIGHT: math.inf}  # right: every primitive blocked
    assert acceptable_actions(MOVE_FORWARD, values, 0.05) == (1 << MOVE_FORWARD) | (1 << TURN_LEFT)
    assert acceptable_actions(MOVE_FORWARD, values, 0.0) == 1 << MOVE_FORWARD  # no margin: ties only
    assert acceptable_actions(TURN_LEFT, values, 0.01) == (1 << MOVE_FORWARD) | (1 << TURN_LEFT)  # its own, + best
    assert acceptable_actions(STOP, values, 10.0) == 1 << STOP
    assert acceptable_actions(TURN_RIGHT, {}, 10.0) == 1 << TURN_RIGHT  # the pair search decided: its action alone


def test_the_set_valued_teacher_term_is_minus_log_the_probability_of_the_set():
    logits = torch.tensor([[0.0, math.log(2.0), 0.0, 0.0], [0.0, 0.0, 5.0, 0.0], [1.0, 2.0, 3.0, 4.0]])
    sets = torch.tensor([0b0110, 0b0010, 0])  # {forward, left}; {forward}; no label (skipped)
    loss, hit = policy_train.expert_set_cross_entropy(logits, sets)
    first = -math.log(3 / 5)  # p(forward) + p(left) = (2 + 1) / (1 + 2 + 1 + 1)
    second = -math.log(1 / (3 + math.exp(5)))
    assert float(loss) == pytest.approx((first + second) / 2, rel=1e-6)
    assert float(hit) == 0.5  # row 0's argmax (forward) is in its set, row 1's (left) is not
    one = torch.tensor([0b0010, 0b0100, 0])
    assert float(policy_train.expert_set_cross_entropy(logits, one)[0]) == pytest.approx(
        float(expert_cross_entropy(logits[:2], torch.tensor([1, 2]))[0]), rel=1e-6)  # a one-action set: plain CE
    none, _ = policy_train.expert_set_cross_entropy(logits, torch.zeros(3, dtype=torch.long))
    assert float(none) == 0.0


def test_the_ppo_loss_uses_the_set_with_a_margin_and_refuses_rollouts_without_sets():
    torch.manual_seed(0)
    model, r = _rollout()
    index = torch.arange(2)
    adv, ret = torch.randn(6, 2), torch.randn(6, 2)
    tc = replace(TINY.policy_train, teacher="planner", teacher_margin_m=0.05)
    with pytest.raises(RuntimeError, match="expert_set"):
        ppo_minibatch_loss(model, r, index, adv, ret, tc, teacher_coef=0.7)
    r = replace(r, expert_set=torch.where(r.expert >= 0, (1 << r.expert.clamp(min=0)) | 0b0010, 0))
    out = ppo_minibatch_loss(model, r, index, adv, ret, tc, teacher_coef=0.7)
    logits, _, _ = model(**r.envs(index))
    assert float(out["teacher"]) == pytest.approx(float(policy_train.expert_set_cross_entropy(logits, r.expert_set)[0]),
                                                  rel=1e-6)
    with pytest.raises(ValueError, match="teacher_margin_m"):
        replace(TINY.policy_train, teacher_margin_m=0.05)  # no teacher


def test_aux_losses_enter_the_ppo_total_with_their_weight():
    torch.manual_seed(0)
    model, r = _rollout()
    index = torch.arange(2)
    adv, ret = torch.randn(6, 2), torch.randn(6, 2)
    tc = replace(TINY.policy_train, aux_tasks=("inverse_dynamics", "cpc_a"), aux_coef=0.25)
    heads = policy_train.build_aux_heads(replace(TINY, policy_train=tc))
    plain = ppo_minibatch_loss(model, r, index, adv, ret, tc)
    out = ppo_minibatch_loss(model, r, index, adv, ret, tc, aux=heads, generator=torch.Generator().manual_seed(1))
    added = 0.25 * (out["aux_inverse_dynamics"] + out["aux_cpc_a"])
    assert float(out["total"] - plain["total"]) == pytest.approx(float(added), rel=1e-5)


def test_the_teacher_acts_on_the_true_state_not_on_observations(tmp_path):
    from mapless.task.env import PointNavEnv
    from mapless.task.episodes import generate_split_episodes
    from mapless.task.oracles import HeuristicPlanner, ShortestPathFollower

    env = PointNavEnv(TINY, generate_split_episodes("train", 2, TINY))
    obs, _ = env.reset(seed=0)
    for oracle in (HeuristicPlanner(env), ShortestPathFollower(env)):
        blank = {k: np.zeros_like(v) for k, v in obs.items()}
        assert oracle.act(obs) == oracle.act(blank) == oracle.act(None)
    env.close()


def test_a_teacher_on_a_scene_without_geodesics_fails_naming_it_before_any_env(tmp_path, monkeypatch):
    wall = tmp_path / "wall.obj"  # one vertical quad: no floor, so no navigable area and no geodesic
    wall.write_text("v 0 0 0\nv 1 0 0\nv 1 2 0\nv 0 2 0\nf 1 2 3\nf 1 3 4\n")
    episodes = [Episode(episode_id="0", scene_id=str(wall), start_position=(0.5, 0.0, 0.5),
                        start_rotation=(0.0, 0.0, 0.0, 1.0), goal_position=(0.5, 0.0, 1.5), geodesic_distance=1.0)]
    config = replace(TINY, policy_train=replace(TINY.policy_train, teacher="planner"))
    with pytest.raises(SceneError, match=r"teacher \(planner\).*wall\.obj"):
        check_oracle_scenes(config, "ppo", episodes, None, False)
    check_oracle_scenes(replace(config, policy_train=replace(config.policy_train, teacher="none")), "ppo",
                        episodes, None, False)  # plain PPO needs no geodesics from the trainer

    def no_envs(*args, **kwargs):
        raise AssertionError("an environment started before the check")

    monkeypatch.setattr(policy_train, "VectorPointNavEnv", no_envs)
    with pytest.raises(SceneError, match="wall.obj"):
        policy_train.train_policy(config, "ppo", episodes, tmp_path / "run", progress=False, scene_cache=False)


def _blind_config(blind: bool):
    return replace(TINY, policy=replace(TINY.policy, blind=blind))


def _save_ppo_checkpoint(path, config_dict: dict) -> dict:
    """A fresh tiny policy's PPO checkpoint at update 0, its config given as a dict (as a file holds it)."""
    state = {"format": policy_train.CHECKPOINT_FORMAT, "model": build_policy(TINY).state_dict(), "optimizer": {},
             "config": config_dict, "stage": "ppo", "update": 0, "env_steps": 0, "rng": [], "world_size": 1}
    torch.save(state, path)
    return state


def test_a_blind_network_ignores_its_visual_input_and_a_sighted_one_does_not():
    torch.manual_seed(0)
    model = build_policy(_blind_config(True)).eval()
    h, w = model.input_hw
    visuals = torch.rand(2, 1, 3, 1, h, w)  # two different (T=1, N=3) depth batches
    goal, prev, masks = torch.rand(1, 3, 2), torch.zeros(1, 3, dtype=torch.long), torch.ones(1, 3)
    state = model.initial_state(3)
    blind = [model(v, goal, prev, masks, state)[0] for v in visuals]
    assert torch.equal(blind[0], blind[1])
    sighted = build_policy(_blind_config(False)).eval()
    sighted.load_state_dict(model.state_dict())  # the same weights: blindness is no parameter
    assert not torch.allclose(*(sighted(v, goal, prev, masks, state)[0] for v in visuals))


def test_a_blind_checkpoint_is_blind_wherever_it_is_loaded_even_one_written_with_the_training_flag(tmp_path):
    from mapless.config import upgrade_config_dict
    from mapless.policy.model import load_policy_checkpoint

    config = _blind_config(False)
    old = config.to_dict()
    del old["policy"]["blind"]
    old["policy_train"]["blind"] = True  # where the flag lived when the blind row's first snapshots were written
    _save_ppo_checkpoint(tmp_path / "old_blind.pt", old)
    model, loaded = load_policy_checkpoint(tmp_path / "old_blind.pt")
    assert model.config.blind and loaded.policy.blind
    with pytest.raises(ValueError, match="policy_train.blind=True and policy.blind=False"):
        upgrade_config_dict({"policy_train": {"blind": True}, "policy": {"blind": False}})


def test_blind_training_starts_from_a_sighted_policy_and_resumes_only_blind(tmp_path):
    from mapless.cli import apply_overrides, build_parser
    from mapless.policy.model import PolicyCheckpointError

    sighted = _blind_config(False)
    state = _save_ppo_checkpoint(tmp_path / "sighted.pt", sighted.to_dict())
    args = build_parser().parse_args(["policy", "train", "--preset", "tiny", "--stage", "ppo", "--out", "x", "--blind"])
    blind = apply_overrides(TINY, args)
    assert blind.policy.blind and blind == _blind_config(True)
    _, init_state = policy_train.check_policy_run(blind, "ppo", tmp_path / "run", init=tmp_path / "sighted.pt")
    assert init_state is not None
    (tmp_path / "run").mkdir()
    torch.save(state, tmp_path / "run" / "last.pt")  # a sighted run's checkpoint does not resume as a blind one
    with pytest.raises(PolicyCheckpointError, match="policy.blind: False in the checkpoint, True now"):
        policy_train.check_policy_run(blind, "ppo", tmp_path / "run")
