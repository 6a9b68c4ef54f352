"""bench_ppo smoke test on TINY: both rates measured in one run, the ratio consistent with them."""

from __future__ import annotations

import json
import statistics

import pytest

from mapless.bench.ppo import bench_ppo


@pytest.mark.slow
def test_bench_ppo_tiny_reports_both_rates_and_their_ratio():
    result = json.loads(json.dumps(bench_ppo("tiny", updates=3, repeats=2)))
    assert result["preset"] == "tiny" and result["target_ratio"] == 0.5
    assert len(result["vector_env_runs"]) == 2 and all(r > 0 for r in result["vector_env_runs"])
    assert len(result["ppo_updates"]) == 3  # 3 timed updates after an excluded warm-up update
    assert result["ppo_env_steps_per_s"] == statistics.median(result["ppo_updates"])
    assert abs(result["ratio"] - result["ppo_env_steps_per_s"] / result["vector_env_steps_per_s"]) < 1e-12
    assert result["ppo_collect_s_median"] > 0 and result["ppo_update_s_median"] > 0
    cpu = result["cpu_ms_per_env_step"]
    for part in ("worker", "main", "core_use"):
        assert cpu["vector_env"][part] > 0
    for part in ("env", "inference", "learn"):
        assert cpu["ppo"][part] > 0
    assert cpu["ppo"]["teacher"] == 0.0
    assert cpu["ppo"]["total"] == cpu["ppo"]["env"] + cpu["ppo"]["inference"] + cpu["ppo"]["learn"]
    assert result["cpu_bound_ratio"] == cpu["vector_env"]["total"] / cpu["ppo"]["total"]
    # the loop's own work (a forward per step, gradient steps) costs more CPU than sending actions does
    assert cpu["ppo"]["total"] > cpu["vector_env"]["total"]


@pytest.mark.slow
def test_bench_ppo_times_the_teacher_and_the_auxiliary_heads_beside_plain_ppo():
    result = json.loads(json.dumps(bench_ppo("tiny", updates=2, repeats=1, teacher="planner",
                                             aux_tasks=("inverse_dynamics", "cpc_a"))))
    variants = result["variants"]
    assert list(variants) == ["ppo", "aux", "teacher", "both"]
    assert variants["ppo"]["cpu_ms_per_env_step"] == result["cpu_ms_per_env_step"]["ppo"]
    assert variants["ppo"]["cpu_ms_per_env_step"]["teacher"] == 0.0 == variants["aux"]["cpu_ms_per_env_step"]["teacher"]
    assert variants["teacher"]["cpu_ms_per_env_step"]["teacher"] > 0
    assert variants["both"]["cpu_ms_per_env_step"]["teacher"] > 0
    added = result["added_cpu_ms_per_env_step"]
    assert added["teacher"]["teacher"] == variants["teacher"]["cpu_ms_per_env_step"]["teacher"]
    assert added["aux"]["learn"] == pytest.approx(variants["aux"]["cpu_ms_per_env_step"]["learn"]
                                                  - variants["ppo"]["cpu_ms_per_env_step"]["learn"])
