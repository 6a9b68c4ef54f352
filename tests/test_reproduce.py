"""The recipe that rebuilds what is shipped: its stages in order, resumable, each stage's CPU-hours recorded; run
here for its first stages at the tiny preset. And the cpu preset is the shipped checkpoints' configuration."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mapless.checkpoints import shipped_path
from mapless.config import CPU
from mapless.policy.model import read_policy_checkpoint
from mapless.vo.model import read_vo_checkpoint

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "reproduce.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=600)


def test_the_recipe_lists_every_stage_in_order():
    out = _run("--list").stdout.splitlines()
    names = [line.split(":")[0] for line in out]
    assert names[:3] == ["vo-collect-train", "vo-collect-val", "vo-first"]
    assert names.index("vo-refine") < names.index("vo-export") < names.index("eval-fused")
    assert names.index("policy-bc") < names.index("policy-dagger") < names.index("policy-ppo-spl")
    assert "--refine --lr 5e-5" in out[names.index("vo-refine")] and "--terminal-reward spl" in out[
        names.index("policy-ppo-spl")]


@pytest.mark.slow
def test_the_first_stages_run_at_tiny_scale_record_their_cpu_and_resume(tmp_path):
    first = _run("--preset", "tiny", "--out", str(tmp_path), "--until", "vo-first")
    assert first.returncode == 0, first.stderr[-2000:]
    summary = json.loads(first.stdout)
    assert [s["stage"] for s in summary["stages"]] == ["vo-collect-train", "vo-collect-val", "vo-first"]
    assert all(s["cpu_hours"] > 0 for s in summary["stages"])
    assert summary["cpu_hours"] == pytest.approx(sum(s["cpu_hours"] for s in summary["stages"]))
    assert "CPU-hours" in first.stderr and (tmp_path / "vo_first" / "best.pt").exists()
    again = _run("--preset", "tiny", "--out", str(tmp_path), "--until", "vo-first")
    assert again.returncode == 0 and "reproduce: vo-first:" not in again.stderr  # finished stages are skipped
    assert json.loads(again.stdout) == summary


def test_the_cpu_preset_is_the_shipped_checkpoints_configuration():
    vo = read_vo_checkpoint(shipped_path("vo"))["config"]  # configs upgraded to today's fields
    policy = read_policy_checkpoint(shipped_path("policy"))["config"]
    preset = CPU.to_dict()
    shipped_vo = {k: v for k, v in vo["vo"].items() if k != "refine"}  # refine: the recipe's second VO stage
    assert shipped_vo == {k: v for k, v in preset["vo"].items() if k in shipped_vo}
    assert vo["vo"]["refine"] and not preset["vo"]["refine"]
    assert {k: v for k, v in policy["policy"].items()} == {k: v for k, v in preset["policy"].items()
                                                          if k in policy["policy"]}
    assert policy["task"] == {k: v for k, v in preset["task"].items() if k in policy["task"]}
    for section in ("camera", "motion", "actuation", "agent"):
        assert vo[section] == {k: v for k, v in preset[section].items() if k in vo[section]}, section
