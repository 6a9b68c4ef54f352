"""experiments/policy_recipes.py's recipe comparison on hand-computed cases: paired SPL differences on the same
val episodes, per seed and averaged over seeds, against plain PPO and against the start policy."""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
T975_DF1 = 12.706205  # t(0.975, 1 degree of freedom), from a t table


def _recipes():
    spec = importlib.util.spec_from_file_location("policy_recipes", ROOT / "experiments" / "policy_recipes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_paired_spl_averages_each_episode_over_seeds_and_checks_the_sign_per_seed():
    runs = {0: {"a": 0.9, "b": 0.5, "c": 0.1}, 1: {"a": 0.7, "b": 0.7, "c": 0.9}}
    ppo = {0: {"a": 0.8, "b": 0.2, "c": 0.2}, 1: {"a": 0.8, "b": 0.8, "c": 0.5}}  # "c" left out below
    got = _recipes().paired_spl({s: {k: v for k, v in r.items() if k != "c"} for s, r in runs.items()}, ppo)
    assert got["episodes"] == 2 and got["seeds"] == [0, 1]
    # seed 0: +0.1, +0.3 -> mean 0.2, sd sqrt(0.02), half t(0.975, 1) sd / sqrt(2) = 12.706 * 0.1
    assert got["per_seed"][0]["mean"] == pytest.approx(0.2)
    assert got["per_seed"][0]["ci95_low"] == pytest.approx(0.2 - T975_DF1 * 0.1, abs=1e-5)
    assert got["per_seed"][1]["mean"] == pytest.approx(-0.1)  # -0.1, -0.1: no spread
    assert got["per_seed"][1]["ci95_low"] == pytest.approx(-0.1)
    # each episode averaged over the seeds: (0.1 - 0.1) / 2 = 0, (0.3 - 0.1) / 2 = 0.1
    assert got["mean_over_seeds"]["mean"] == pytest.approx(0.05)
    assert got["mean_over_seeds"]["ci95_high"] == pytest.approx(0.05 + T975_DF1 * math.sqrt(0.005) / math.sqrt(2),
                                                                abs=1e-5)
    assert got["holds_every_seed"] is False


def test_paired_spl_against_one_start_serves_every_seed_and_needs_common_episodes():
    recipes = _recipes()
    got = recipes.paired_spl({0: {"a": 1.0, "b": 0.0}, 3: {"a": 1.0, "b": 0.0}}, {-1: {"a": 0.0, "b": 1.0}})
    assert got["mean_over_seeds"]["mean"] == 0.0 and got["holds_every_seed"] is False  # 0 on both: no sign
    worse = recipes.paired_spl({0: {"a": 0.1, "b": 0.2}, 1: {"a": 0.0, "b": 0.3}}, {-1: {"a": 0.5, "b": 0.5}})
    assert worse["holds_every_seed"] is True  # below the start on both seeds
    assert got["per_seed"][3]["ci95_low"] < -1.0  # +1, -1: Student-t, not Wilson on a signed difference
    with pytest.raises(ValueError, match="no episode in common"):
        recipes.paired_spl({0: {"a": 1.0}}, {0: {"b": 1.0}})


def _val(path: Path, spl: dict[str, float]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"episodes": [{"episode_id": k, "spl": v, "success": v > 0} for k, v in spl.items()]}))


def test_comparisons_pair_each_recipe_with_ppo_at_equal_steps_and_with_the_start(tmp_path):
    recipes = _recipes()
    _val(tmp_path / "start.val.json", {"a": 0.5, "b": 0.5})
    _val(tmp_path / "ppo-s0" / "snap-u00130.val.json", {"a": 0.4, "b": 0.6})
    _val(tmp_path / "teacher-s0" / "snap-u00130.val.json", {"a": 0.6, "b": 0.8})
    _val(tmp_path / "teacher-s1" / "snap-u00130.val.json", {"a": 0.0, "b": 0.0})  # no ppo-s1: not against ppo
    _val(tmp_path / "teacher-s0" / "snap-u00999.val.json", {"a": 0.0, "b": 0.0})  # another schedule: left out
    got = recipes.comparisons(recipes.collect(tmp_path, {130}))
    steps = 130 * recipes.STEPS_PER_UPDATE
    assert set(got) == {"ppo - start", "teacher - start", "teacher - ppo"}
    assert got["teacher - ppo"][steps]["seeds"] == [0]
    assert got["teacher - ppo"][steps]["mean_over_seeds"]["mean"] == pytest.approx(0.2)
    assert got["teacher - start"][steps]["seeds"] == [0, 1]
    assert got["teacher - start"][steps]["mean_over_seeds"]["mean"] == pytest.approx((0.2 - 0.5) / 2)


def test_the_record_outlives_the_run_directories_and_new_evaluations_replace_recorded_ones(tmp_path):
    recipes = _recipes()
    out, record = tmp_path / "out", tmp_path / "results" / "record.json"
    _val(out / "start.val.json", {"a": 0.5, "b": 0.5})
    _val(out / "ppo-s0" / "snap-u00130.val.json", {"a": 0.4, "b": 0.6})
    _val(out / "teacher-s0" / "snap-u00130.val.json", {"a": 0.6, "b": 0.8})
    before = recipes.summary(recipes.collect(out, {130}))
    recipes.write_record(record, out, {130})
    for path in sorted(out.rglob("*"), reverse=True):  # outputs/ lost
        path.unlink() if path.is_file() else path.rmdir()
    after = recipes.summary(recipes.write_record(record, out, {130}))
    assert json.dumps(after, sort_keys=True) == json.dumps(before, sort_keys=True)
    assert after["runs"]["teacher-s0"][0]["spl"] == pytest.approx(0.7)
    assert after["paired_spl"]["teacher - ppo"][130 * recipes.STEPS_PER_UPDATE]["mean_over_seeds"]["mean"] == \
        pytest.approx(0.2)
    _val(out / "ppo-s0" / "snap-u00130.val.json", {"a": 0.0, "b": 0.2})  # re-evaluated: replaces the recorded one
    _val(out / "ppo-s1" / "snap-u00260.val.json", {"a": 1.0, "b": 1.0})  # a new run: added beside the recorded
    merged = recipes.write_record(record, out, {130, 260})
    assert merged["runs"]["ppo-s0"][130] == {"a": [0, 0.0], "b": [1, 0.2]}
    assert set(merged["runs"]) == {"ppo-s0", "ppo-s1", "teacher-s0"} and merged["start"]["a"] == [1, 0.5]
    assert recipes.read_record(record) == merged and not list(record.parent.glob(".mapless-tmp-*"))
    record.write_text('{"start": null}')
    with pytest.raises(SystemExit, match="record.json: not a recipe record"):
        recipes.read_record(record)


def test_keep_best_keeps_the_best_val_snapshot_above_the_start_atomically(tmp_path):
    recipes = _recipes()
    _val(tmp_path / "start.val.json", {"a": 0.5, "b": 0.5})
    _val(tmp_path / "both-s0" / "snap-u00130.val.json", {"a": 0.4, "b": 0.5})  # below the start
    (tmp_path / "both-s0" / "snap-u00130.pt").write_bytes(b"first")
    kept = tmp_path / "kept" / "policy.pt"
    assert recipes.keep_best(tmp_path, {130, 260}, kept) is None and not kept.exists()
    _val(tmp_path / "both-s0" / "snap-u00260.val.json", {"a": 0.7, "b": 0.6})  # 0.65: the best
    (tmp_path / "both-s0" / "snap-u00260.pt").write_bytes(b"second")
    _val(tmp_path / "both-s0" / "snap-u00999.val.json", {"a": 1.0, "b": 1.0})  # another schedule: never kept
    got = recipes.keep_best(tmp_path, {130, 260}, kept)
    assert got["env_steps"] == 260 * recipes.STEPS_PER_UPDATE and got["val"]["spl"] == pytest.approx(0.65)
    assert kept.read_bytes() == b"second"
    assert json.loads((tmp_path / "kept" / "policy.pt.json").read_text())["run"] == "both-s0"
    _val(tmp_path / "both-s0" / "snap-u00390.val.json", {"a": 0.6, "b": 0.7})  # a tie: the earlier one stays
    (tmp_path / "both-s0" / "snap-u00390.pt").write_bytes(b"third")
    assert recipes.keep_best(tmp_path, {130, 260, 390}, kept)["snapshot"].endswith("snap-u00260.pt")
    assert kept.read_bytes() == b"second" and not list(kept.parent.glob(".mapless-tmp-*"))


def test_common_options_are_the_grids_unless_the_long_run_sets_its_rate():
    recipes = _recipes()
    grid = recipes.common(argparse.Namespace(lr=1e-4, linear_lr_decay=False))
    assert grid[grid.index("--lr") + 1] == "0.0001" and "--linear-lr-decay" not in grid
    assert "--linear-lr-decay" in recipes.common(argparse.Namespace(lr=5e-5, linear_lr_decay=True))


def test_every_recipe_is_a_valid_policy_train_command_and_the_floor_teacher_keeps_its_weight():
    from mapless.cli import apply_overrides, build_parser
    from mapless.config import CPU
    from mapless.policy.train import teacher_weight

    recipes = _recipes()
    grid = recipes.common(argparse.Namespace(lr=1e-4, linear_lr_decay=False))
    for name, extra in recipes.RECIPES.items():
        args = build_parser().parse_args(["policy", "train", *grid, *extra, "--teacher-anneal-steps", "200000",
                                          "--out", "x"])
        tc = apply_overrides(CPU, args).policy_train
        if name == "teacher_floor":  # 0.5 at the start, 0.3 half-way through the anneal, 0.1 from its end on
            assert [teacher_weight(tc, s) for s in (0, 100_000, 200_000, 300_000)] == pytest.approx([0.5, 0.3, 0.1,
                                                                                                  0.1])
        elif "--teacher" in extra:
            assert teacher_weight(tc, 300_000) == 0.0
