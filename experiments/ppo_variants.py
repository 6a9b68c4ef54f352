"""What pays in the PPO loop on this CPU, side by side in one run: loop layouts and network-level options.

1. **Loop variants** (``mapless.bench.ppo.bench_ppo`` with ``PolicyTrainConfig`` overrides, the bare vector env of
   the same layout timed in the same call): the preset as it is; ``update_threads`` 1 vs 2 (the gradient step on
   both cores while the env workers are idle); 12 envs (6 per worker) instead of 6, which amortizes the per-step
   inference (its cost barely grows with the batch on 2 cores: the LSTM and FC weights are read once per call).
2. **Network options** on one thread, medians of repeated calls: one inference step (``act``) at 6 and 12 envs, and
   one PPO mini-batch forward + backward (64 steps x 3 envs) for the eager float32 model, bfloat16 autocast,
   ``torch.compile`` of the encoder (inductor; compile time reported), and smaller inputs (shortest edge 48 and 32
   instead of 64) that would need a retrained policy.

Prints one JSON object. Stop background training first (the figures are wall-clock rates on shared cores)::

    .venv/bin/python experiments/ppo_variants.py --updates 6 > outputs/bench/ppo_variants.json
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import torch

from mapless.bench.ppo import bench_ppo
from mapless.config import get_preset
from mapless.policy.model import build_policy

LOOP_VARIANTS = {
    "preset": {},
    "update_threads_1": {"update_threads": 1},
    "update_threads_2": {"update_threads": 2},
    "envs_12": {"num_envs": 12, "envs_per_worker": 6, "update_threads": 1},
    "envs_12_update_threads_2": {"num_envs": 12, "envs_per_worker": 6, "update_threads": 2},
}


def median_ms(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after ``warmup``, milliseconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def attempt(measure: Callable[[], float]) -> float | str:
    """``measure()``, or the error it raised as text: an option that fails on this CPU is a result too."""
    try:
        return measure()
    except Exception as err:  # noqa: BLE001 - backends fail in many ways (oneDNN, inductor); each is reported
        return f"fails: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"


def network_options(preset: str, repeats: int) -> dict[str, Any]:
    """Inference and mini-batch times of the preset's policy network and its variants, one thread."""
    torch.set_num_threads(1)
    config = get_preset(preset)
    generator = torch.Generator().manual_seed(0)

    def inputs(model: torch.nn.Module, steps: int, envs: int) -> tuple[torch.Tensor, ...]:
        h, w = model.input_hw
        return (torch.rand(steps, envs, model.config.in_channels, h, w, generator=generator),
                torch.rand(steps, envs, 2, generator=generator), torch.randint(0, 4, (steps, envs)),
                torch.ones(steps, envs), model.initial_state(envs))

    def act_ms(model: torch.nn.Module, envs: int) -> float:
        x = inputs(model, 1, envs)
        with torch.no_grad():
            return median_ms(lambda: model(*x), repeats)

    def minibatch_ms(model: torch.nn.Module, autocast: bool = False) -> float:
        x = inputs(model, 64, 3)

        def step() -> None:
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
                logits, values, _ = model(*x)
            (logits.float().sum() + values.float().sum()).backward()
        return median_ms(step, max(3, repeats // 10))

    model = build_policy(config).train()
    out: dict[str, Any] = {"act_ms_6_envs": act_ms(model, 6), "act_ms_12_envs": act_ms(model, 12),
                           "minibatch_ms_eager": minibatch_ms(model),
                           "minibatch_ms_bf16_autocast": attempt(lambda: minibatch_ms(model, autocast=True))}
    compiled = copy.deepcopy(model)  # the encoder compiled (the LSTM's masked stretches do not trace)
    compiled.encoder = torch.compile(compiled.encoder)
    t0 = time.perf_counter()
    out["minibatch_ms_compiled_encoder"] = attempt(lambda: minibatch_ms(compiled))
    out["compile_and_run_s"] = time.perf_counter() - t0
    for edge in (48, 32):
        small = build_policy(replace(config, policy=replace(config.policy, resize_shortest_edge=edge))).train()
        out[f"input_{edge}"] = {"input_hw": list(small.input_hw), "act_ms_6_envs": act_ms(small, 6),
                                "minibatch_ms_eager": minibatch_ms(small)}
    out["input_hw"] = list(model.input_hw)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--updates", type=int, default=6, help="PPO updates per loop variant (first one excluded)")
    parser.add_argument("--repeats", type=int, default=40, help="calls per network timing")
    parser.add_argument("--variants", default=",".join(LOOP_VARIANTS), help="loop variants, comma-separated")
    args = parser.parse_args()
    loops = {}
    for name in args.variants.split(","):
        result = bench_ppo(args.preset, updates=args.updates, overrides=LOOP_VARIANTS[name])
        loops[name] = {k: result[k] for k in ("num_envs", "update_threads", "vector_env_steps_per_s",
                                              "ppo_env_steps_per_s", "ratio", "ppo_collect_s_median",
                                              "ppo_update_s_median")}
    print(json.dumps({"benchmark": "ppo_variants", "preset": args.preset, "loops": loops,
                      "network": network_options(args.preset, args.repeats)}, indent=2))


if __name__ == "__main__":
    main()
