"""Every command that writes files fails on an output it cannot write with one line ``mapless: error: <path>:
...`` and exit status 2 (no traceback), before doing its work where the output is known upfront; a finished
evaluation whose result cannot be written is kept elsewhere and the message says where."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import pytest

from mapless.atomic import TEMP_PREFIX
from mapless.checkpoints import shipped_path
from mapless.cli import main


def _one_error_line(capsys) -> str:
    """The one ``mapless: error:`` line on stderr (progress bars of work that ran may precede it)."""
    err = capsys.readouterr().err
    errors = [line for line in err.replace("\r", "\n").splitlines() if line.startswith("mapless: error: ")]
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0]


@pytest.fixture
def blocker(tmp_path) -> Path:
    """A plain file where a folder is expected."""
    path = tmp_path / "blocker"
    path.write_text("not a folder")
    return path


CASES = {
    "eval --json into a folder": (lambda t, b: ["eval", "--preset", "tiny", "--agent", "planner", "--episodes", "1",
                                                 "--json", str(t)], "is a folder"),
    "eval --json under a file": (lambda t, b: ["eval", "--preset", "tiny", "--agent", "planner", "--episodes", "1",
                                                "--json", str(b / "r.json")], "cannot write here"),
    "report --out under a file": (None, "a file is in the way of a folder"),
    "scenes show --out into a folder": (lambda t, b: ["scenes", "show", "--preset", "tiny", "procedural/apartment/3",
                                                       "--out", str(t)], "is a folder"),
    "scenes generate --out under a file": (lambda t, b: ["scenes", "generate", "--preset", "tiny", "--out",
                                                          str(b / "houses")], "a file is in the way of a folder"),
    "episodes generate --out into a folder": (lambda t, b: ["episodes", "generate", "--preset", "tiny", "--count",
                                                             "1", "--out", str(t)], "is a folder"),
    "vo collect --out under a file": (lambda t, b: ["vo", "collect", "--preset", "tiny", "--pairs", "1", "--workers",
                                                     "0", "--out", str(b)], "a file is in the way of a folder"),
    "vo export into a folder": (lambda t, b: ["vo", "export", str(shipped_path("vo")), str(t)],
                                "is a folder"),
    "policy export under a file": (lambda t, b: ["policy", "export", str(shipped_path("policy")),
                                                 str(b / "p.pt")], "is a file, not a folder"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_an_output_that_cannot_be_written_is_one_error_line_and_exit_2(case, tmp_path, blocker, capsys):
    make, expected = CASES[case]
    if make is None:  # report needs a result file to read first
        assert main(["eval", "--preset", "tiny", "--agent", "planner", "--episodes", "1", "--json",
                     str(tmp_path / "r.json")]) == 0
        capsys.readouterr()
        argv = ["report", str(tmp_path / "r.json"), "--out", str(blocker / "report")]
    else:
        argv = make(tmp_path / "out_dir" if "folder" in case and "under" not in case else tmp_path, blocker)
        if "into a folder" in case:
            Path(argv[-1]).mkdir(exist_ok=True)
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert expected in line, line
    assert str(Path(argv[-1]).parent if "under" in case else argv[-1]).split("/")[-1] in line
    assert TEMP_PREFIX not in line, line  # the user's path, not the atomic writer's temporary file


def test_a_bad_eval_output_fails_before_the_first_episode(tmp_path, capsys):
    (tmp_path / "r.json").mkdir()
    assert main(["eval", "--preset", "tiny", "--agent", "planner", "--episodes", "1", "--json",
                 str(tmp_path / "r.json")]) == 2
    captured = capsys.readouterr()
    assert "eval planner" not in captured.err  # no episode ran (no progress bar)


def test_a_finished_result_that_cannot_be_written_is_kept_and_the_message_says_where(tmp_path, capsys, monkeypatch):
    import mapless.plain

    real = mapless.plain.atomic_write_text
    target = tmp_path / "r.json"

    def full_disk(path, text):
        if Path(path) == target:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, text)

    monkeypatch.setattr(mapless.plain, "atomic_write_text", full_disk)
    assert main(["eval", "--preset", "tiny", "--agent", "planner", "--episodes", "1", "--json", str(target)]) == 2
    line = _one_error_line(capsys)
    assert str(target) in line and "No space left" in line and "kept in" in line
    kept = Path(line.rsplit("kept in ", 1)[1].strip())
    try:
        assert json.loads(kept.read_text())["agent"] == "planner"
    finally:
        kept.unlink()
    assert not target.exists()


@pytest.mark.parametrize("argv", [["eval", "--agent", "planner", "--seed", "-1"],
                                  ["eval", "--agent", "planner", "--episodes", "0"],
                                  ["vo", "collect", "--pairs", "1", "--seed", "-3"],
                                  ["episodes", "generate", "--out", "x.json.gz", "--episode-seed", "-1"]])
def test_numeric_arguments_are_checked_before_any_work(argv, capsys):
    assert main(argv) == 2
    assert "must be >=" in _one_error_line(capsys)


def test_an_odometry_that_needs_a_vo_checkpoint_without_one_fails_before_any_episode(tmp_path, capsys):
    policy = tmp_path / "p.pt"
    assert main(["policy", "export", str(shipped_path("policy")), str(policy)]) == 0
    capsys.readouterr()
    assert main(["eval", "--agent", "vo", "--odometry", "fused", "--policy-checkpoint", str(policy),
                 "--episodes", "1"]) == 2
    line = _one_error_line(capsys)
    assert "odometry fused needs a VO checkpoint" in line


def test_a_bad_calibration_table_is_one_error_naming_the_file(tmp_path, capsys):
    import numpy as np

    table = tmp_path / "table.npy"
    np.save(table, np.zeros((3, 3), dtype=np.float32))
    assert main(["eval", "--agent", "vo", "--odometry", "geometric", "--policy-checkpoint",
                 str(shipped_path("policy")), "--depth-calibration", str(table), "--episodes", "1"]) == 2
    assert "table.npy" in _one_error_line(capsys)
