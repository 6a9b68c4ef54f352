"""``docs/API.md`` is generated from the code by ``scripts/api_docs.py``: the committed page must equal the
script's output (a changed signature or docstring fails here until the page is regenerated), and every example
on it runs (slow)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script():
    """``scripts/api_docs.py`` as a module (scripts/ is not a package)."""
    if "api_docs" not in sys.modules:
        spec = importlib.util.spec_from_file_location("api_docs", ROOT / "scripts" / "api_docs.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["api_docs"] = module  # dataclasses look their module up while the file runs
        spec.loader.exec_module(module)
    return sys.modules["api_docs"]


def test_committed_api_page_is_the_scripts_output():
    api_docs = _script()
    assert (ROOT / "docs" / "API.md").read_text(encoding="utf-8") == api_docs.render(), (
        "docs/API.md is out of date: run python scripts/api_docs.py")


def test_the_page_documents_every_listed_object_and_names_no_address():
    api_docs = _script()
    page = api_docs.render()
    for section in api_docs.SECTIONS:
        assert f"## {section.title}" in page
        for dotted in section.objects:
            assert f"`{dotted}`" in page, dotted
    assert " at 0x" not in page and "object at" not in page


def test_check_mode_fails_on_a_stale_page(tmp_path):
    stale = tmp_path / "API.md"
    stale.write_text("# old\n")
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "api_docs.py"), "--check", "--out", str(stale)],
                         capture_output=True, text=True, check=False)
    assert run.returncode == 1 and "out of date" in run.stderr


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(_script().SECTIONS)))
def test_each_example_runs(tmp_path, monkeypatch, index):
    section = _script().SECTIONS[index]
    monkeypatch.chdir(tmp_path)
    code = compile(section.example, f"<docs/API.md: {section.title}>", "exec")
    exec(code, {"__name__": "__example__"})  # noqa: S102  (the page's own example, the point of the test)
