"""bench_vo smoke test on TINY: the JSON has every documented key and positive, consistent numbers."""

from __future__ import annotations

import json

import pytest

from mapless.bench.vo import WARMUP_STEPS, bench_vo


@pytest.mark.slow
def test_bench_vo_tiny_keys_and_positive_numbers():
    result = json.loads(json.dumps(bench_vo("tiny", steps=2, repeats=2, num_workers=1)))
    for key in ("mapless_version", "torch", "cpu_count", "torch_threads", "preset", "batch_size", "steps", "repeats",
                "num_workers", "shuffle_buffer", "seed", "config"):
        assert key in result
    assert result["preset"] == "tiny" and result["steps"] == 2 and result["repeats"] == 2
    assert result["num_workers"] == 1 and result["warmup_steps"] == WARMUP_STEPS and result["warmup_excluded"]
    assert result["batch_size"] == result["config"]["vo_train"]["batch_size"] and result["torch_threads"] >= 1
    assert result["static_num_workers"] == result["config"]["vo_train"]["num_workers"]
    assert result["compression"] == result["config"]["vo_data"]["compression"]
    for key in ("in_memory_samples_per_s", "static_samples_per_s", "static_workers_samples_per_s",
                "online_samples_per_s", "read_samples_per_s"):
        runs, median = result[key]["runs"], result[key]["median"]
        assert len(runs) == 2 and all(r > 0 for r in runs)
        assert min(runs) <= median <= max(runs)
    for mode in ("static", "static_workers", "online"):
        ratio = result[f"ratio_{mode}_to_in_memory"]
        assert ratio > 0
        expected = result[f"{mode}_samples_per_s"]["median"] / result["in_memory_samples_per_s"]["median"]
        assert abs(ratio - expected) < 1e-9
