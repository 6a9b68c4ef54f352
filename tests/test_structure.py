"""The package's shape: short functions, and an inference path (agent, evaluation, models, predictors) that never
imports training code, so a reader or a deployment needs none of it."""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "mapless"
MAX_FUNCTION_LINES = 100

INFERENCE_MODULES = ("mapless.agent", "mapless.eval.runner", "mapless.eval.report", "mapless.eval.result",
                     "mapless.eval.demo", "mapless.vo.model", "mapless.vo.predict", "mapless.policy.model",
                     "mapless.policy.goal", "mapless.odometry.learned", "mapless.odometry.geometric",
                     "mapless.odometry.ground_truth", "mapless.eval.drift", "mapless.eval.vo_eval")
"""Modules a trained agent runs or reports with: none may reach a ``train`` module, even lazily."""

SIM_FREE_MODULES = ("mapless.vo.model", "mapless.vo.augment")
"""The VO network and its augmentations work on tensors alone: nothing from the simulator."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PACKAGE.rglob("*.py")}


@cache
def _imports(module: str) -> frozenset[str]:
    """mapless modules ``module`` imports anywhere in its body (functions included)."""
    tree = ast.parse(MODULES[module].read_text())
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        found.update(n for n in names if n in MODULES)
    return frozenset(found)


def _reachable(module: str) -> set[str]:
    seen, todo = set(), [module]
    while todo:
        for dep in _imports(todo.pop()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def test_no_function_in_the_package_is_longer_than_100_lines():
    long = []
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{name}.{node.name}: {lines} lines")
    assert not long, long


@pytest.mark.parametrize("module", INFERENCE_MODULES)
def test_the_inference_path_imports_no_training_code(module):
    assert module in MODULES
    training = sorted(m for m in _reachable(module) if m.rsplit(".", 1)[-1] == "train" or m.startswith("mapless.bench"))
    assert not training, f"{module} reaches {training}"


@pytest.mark.parametrize("module", SIM_FREE_MODULES)
def test_the_vo_network_and_augmentations_import_nothing_from_the_simulator(module):
    sim = sorted(m for m in _reachable(module) if m == "mapless.sim" or m.startswith("mapless.sim."))
    assert not sim, f"{module} reaches {sim}"


def test_the_structure_checks_can_fail():
    """The import walk sees lazy imports inside functions, and the length check counts a long function."""
    assert "mapless.vo.train" in _reachable("mapless.bench.ppo") or "mapless.policy.train" in _reachable(
        "mapless.bench.ppo")
    tree = ast.parse("def f():\n" + "    x = 1\n" * 120)
    node = tree.body[0]
    assert node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES


WORKER_MODULES = ("mapless.task.vector_env", "mapless.vo.shards", "mapless.cli")
"""What a spawned env or collection worker (or the CLI before it dispatches) imports: none may load torch or
trimesh at import time (~1.4 s and ~0.8 s of start-up per process)."""
HEAVY_PACKAGES = ("torch", "trimesh")


def test_env_and_collection_workers_start_without_torch_or_trimesh():
    import subprocess
    import sys

    code = (f"import sys\nfor m in {WORKER_MODULES!r}: __import__(m)\n"
            f"print(','.join(p for p in {HEAVY_PACKAGES!r} if p in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"importing {WORKER_MODULES} loads {out.stdout.strip()}"
    # the check can fail: a module that does import torch at its top is seen
    probe = subprocess.run([sys.executable, "-c", code.replace(repr(WORKER_MODULES), "('mapless.vo.model',)")],
                           capture_output=True, text=True, check=True)
    assert "torch" in probe.stdout
