"""The package's shape: short functions; an inference path (agent, evaluation, models, predictors) that never
imports training code, so a reader or a deployment needs none of it; and an odometry that takes the sensor's and
robot's device models from ``mapless.devices``, never from the simulator."""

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


def _imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every module ``source`` (the text of ``module``) imports anywhere in its body, relative imports resolved:
    for ``from a import b`` both ``a`` and ``a.b`` (``b`` may be a submodule)."""
    package = module if is_package else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(parent + ([node.module] if node.module else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    return found


def _sim_imports(source: str, module: str, is_package: bool = False) -> list[str]:
    return sorted(m for m in _imported_modules(source, module, is_package)
                  if m == "mapless.sim" or m.startswith("mapless.sim."))


ODOMETRY_MODULES = sorted(m for m in MODULES if m == "mapless.odometry" or m.startswith("mapless.odometry."))


@pytest.mark.parametrize("module", ODOMETRY_MODULES)
def test_odometry_imports_nothing_from_the_simulator(module):
    """The odometry inverts the sensor's and robot's device models, which live in ``mapless.devices``, not in the
    simulator's modules (``ground_truth`` still reads the env's pose, through ``mapless.task``)."""
    path = MODULES[module]
    sim = _sim_imports(path.read_text(), module, path.name == "__init__.py")
    assert not sim, f"{module} imports {sim}"


def test_the_sim_import_check_sees_every_form_of_import():
    forms = ["import mapless.sim", "import mapless.sim.renderer as r", "from mapless import sim",
             "from mapless.sim.actuation_noise import TRUNCATION_SD", "from ..sim import sensor_noise",
             "from ..sim.redwood_table import load_redwood_table", "from .. import sim",
             "def f():\n    from mapless.sim import renderer"]
    for source in forms:
        assert _sim_imports(source, "mapless.odometry.geometric"), source
        assert _sim_imports(source, "mapless.odometry", is_package=True), source
    clean = "from mapless.devices import TRUNCATION_SD\nfrom . import icp\nfrom .sim import x\nfrom ..task import env"
    assert not _sim_imports(clean, "mapless.odometry.geometric")
    assert not _sim_imports("import mapless.simulation", "mapless.odometry")


def test_the_device_models_sit_below_the_simulator_and_the_odometry():
    """``mapless.devices`` is what both import, so it reaches no stage package (only top-level modules such as
    ``actions`` and ``config``) and loads no torch."""
    import subprocess
    import sys

    stages = sorted(m for m in _reachable("mapless.devices") if m.count(".") > 1 or MODULES[m].name == "__init__.py")
    assert not stages, f"mapless.devices reaches {stages}"
    code = "import sys\nimport mapless.devices\nprint('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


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


def _string_tuples(tree: ast.AST) -> list[tuple[int, tuple[str, ...]]]:
    """(line, strings) of every tuple or list literal of two or more string constants in a module."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List)) and len(node.elts) >= 2 and all(
                isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
            out.append((node.lineno, tuple(e.value for e in node.elts)))
    return out


def test_every_name_list_is_declared_once_in_mapless_names():
    """Odometry kinds, agent names, families, splits, stages...: the library and the CLI import them from
    ``mapless.names``; a literal with the same names anywhere else is a second declaration that can drift."""
    import mapless.names as names

    lists = {key: value for key, value in vars(names).items() if key.isupper() and isinstance(value, tuple)}
    assert {"ODOMETRIES", "AGENT_KINDS", "FAMILIES", "SPLITS", "STAGES"} <= set(lists)
    root = Path(names.__file__).parent
    coincidences = {("mapless/eval/report.py", ("success", "spl"))}  # the metrics of a row difference
    again = []
    for path in sorted(root.rglob("*.py")):
        if path.name == "names.py" and path.parent == root:
            continue
        for line, strings in _string_tuples(ast.parse(path.read_text())):
            for key, value in lists.items():
                if set(strings) == set(value) and (str(path.relative_to(root.parent)), strings) not in coincidences:
                    again.append(f"{path.relative_to(root.parent)}:{line} repeats mapless.names.{key}")
    assert not again, again


def test_the_name_list_check_sees_a_repeated_list():
    tree = ast.parse('X = ("learned", "geometric", "fused")\nf(choices=["fused", "learned", "geometric"])\n')
    assert [strings for _, strings in _string_tuples(tree)] == [("learned", "geometric", "fused"),
                                                                ("fused", "learned", "geometric")]
