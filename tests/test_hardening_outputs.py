"""Outputs that must not harm what is already there: ids from data never become paths, a write never replaces a
device, FIFO or the target of a link, an output never overwrites an input, and a finished evaluation is never
lost to a figure. Each case through ``mapless.cli.main`` (exit code and message) or the atomic writer."""

from __future__ import annotations

import gzip
import json
import os
import stat
import threading
from pathlib import Path

import pytest

from mapless.atomic import atomic_save, atomic_write_text, check_distinct
from mapless.cli import main
from mapless.errors import MaplessError
from mapless.eval.runner import FIGURE_ID_CHARS, figure_name


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> list[dict]:
    """Two TINY test episodes as Habitat dicts."""
    path = tmp_path_factory.mktemp("eps") / "e.json.gz"
    assert main(["episodes", "generate", "--preset", "tiny", "--count", "2", "--out", str(path)]) == 0
    with gzip.open(path, "rt") as f:
        return json.load(f)["episodes"]


def _write_episodes(path: Path, episodes: list[dict]) -> Path:
    with gzip.open(path, "wt") as f:
        json.dump({"episodes": episodes}, f)
    return path


def _errors(capsys) -> list[str]:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return [line for line in err.replace("\r", "\n").splitlines() if line.startswith("mapless: error: ")]


@pytest.mark.parametrize("episode_id", ["../../../victim", "/etc/" + "x" * 300, "a/../../b", "..", "tab\tand space"])
def test_figure_names_are_slugs_inside_the_figures_folder(episode_id):
    name = figure_name(7, episode_id)
    assert "/" not in name and ".." not in name and name.startswith("episode_007")
    assert name.endswith(".png") and len(name) <= len("episode_007_.png") + FIGURE_ID_CHARS
    assert figure_name(7, "") == figure_name(7, "///") == "episode_007.png"


def test_an_episode_id_that_climbs_out_writes_no_file_outside_the_figures_folder(tmp_path, episodes, capsys):
    """An id '../../../victim' once replaced a file above the figures folder: now the figure is named by a slug
    inside it and the file above is untouched."""
    work = tmp_path / "a" / "b" / "c"
    work.mkdir(parents=True)
    victim = tmp_path / "victim.png"
    victim.write_text("keep me")
    path = _write_episodes(tmp_path / "e.json.gz", [{**episodes[0], "episode_id": "../../../victim"}])
    assert main(["eval", "--preset", "tiny", "--agent", "planner", "--episodes-file", str(path),
                 "--json", str(work / "r.json")]) == 0
    assert victim.read_text() == "keep me"
    result = json.loads((work / "r.json").read_text())
    assert all(Path(f).parent == work / "r_figures" for f in result["figures"])
    assert all(Path(f).is_file() for f in result["figures"])
    assert "mapless eval: wrote" in capsys.readouterr().err


def test_a_symlinked_output_is_followed_and_stays_a_link(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink() and target.read_text() == "new"


def test_a_device_is_written_through_never_replaced():
    """Before, as root, ``--json /dev/null`` replaced /dev/null with a regular file."""
    before = os.stat("/dev/null")
    atomic_write_text("/dev/null", "{}")
    atomic_save("/dev/null", lambda p: Path(p).write_bytes(b"png"))
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_rdev == before.st_rdev


def test_a_fifo_gets_the_bytes_and_stays_a_fifo(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = {}
    reader = threading.Thread(target=lambda: got.setdefault("data", fifo.read_bytes()))
    reader.start()
    atomic_write_text(fifo, '{"ok": 1}')
    reader.join(timeout=10)
    assert got["data"] == b'{"ok": 1}' and stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_an_output_equal_to_an_input_is_refused_and_the_input_kept(tmp_path, episodes, capsys):
    """``eval --episodes-file X --json X`` overwrote the episodes file."""
    path = _write_episodes(tmp_path / "e.json.gz", episodes)
    before = path.read_bytes()
    assert main(["eval", "--preset", "tiny", "--agent", "planner", "--episodes-file", str(path),
                 "--json", str(path)]) == 2
    (line,) = _errors(capsys)
    assert "is also the episodes file" in line and str(path) in line
    assert path.read_bytes() == before
    link = tmp_path / "alias.json.gz"
    link.symlink_to(path)
    with pytest.raises(MaplessError, match="is also the episodes file"):
        check_distinct(link, {"episodes file": path})
    check_distinct(tmp_path / "other.json", {"episodes file": path})  # a different file passes


@pytest.mark.parametrize("kind", ["policy", "vo"])
def test_export_onto_its_own_checkpoint_is_refused(kind, tmp_path, capsys):
    import shutil

    from mapless.checkpoints import shipped_path

    ckpt = tmp_path / "c.pt"
    shutil.copy(shipped_path(kind), ckpt)
    before = ckpt.read_bytes()
    assert main([kind, "export", str(ckpt), str(ckpt)]) == 2
    (line,) = _errors(capsys)
    assert "is also the checkpoint" in line and ckpt.read_bytes() == before


def test_a_figure_that_fails_does_not_lose_the_finished_result(tmp_path, episodes, capsys):
    """The figures folder under a plain file: every figure write fails after the run; the result JSON is written
    first, each failed figure is its own error line naming its file, and the exit code is 2."""
    path = _write_episodes(tmp_path / "e.json.gz", episodes)
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where the figures folder would go")
    out = tmp_path / "r.json"
    code = main(["eval", "--preset", "tiny", "--agent", "planner", "--episodes-file", str(path), "--json", str(out),
                 "--figures", str(blocker / "figs")])
    lines = _errors(capsys)
    assert code == 2
    result = json.loads(out.read_text())
    assert result["num_episodes"] == 2 and len(result["figures"]) == 3
    assert len(lines) == 3 and all("cannot write the figure" in line for line in lines)
    assert {line.split(": ")[2] for line in lines} == set(result["figures"])


def test_a_resumed_log_drops_the_lines_past_its_checkpoint(tmp_path):
    """After SIGKILL between checkpoints, ``log.jsonl`` held update 21 twice once the run resumed from update 20:
    the resumed run's log keeps what its checkpoint covers, drops the rest and a torn last line, and appends."""
    from mapless.run_control import RunLog

    log = tmp_path / "log.jsonl"
    lines = [{"event": "start", "update": 0}] + [{"event": "update", "update": u} for u in range(1, 6)]
    log.write_text("".join(json.dumps(line) + "\n" for line in lines) + '{"event": "upd')
    run_log = RunLog(tmp_path, append=True, purge_step=3, purge_key="update")
    run_log.event("resume", update=3)
    run_log.event("update", update=4)
    run_log.close()
    got = [json.loads(line) for line in log.read_text().splitlines()]
    assert [(e["event"], e["update"]) for e in got] == [("start", 0), ("update", 1), ("update", 2), ("update", 3),
                                                        ("resume", 3), ("update", 4)]
