"""Atomic writes: concurrent writers of one path never collide or leave a mixed file, and a failed write (a full
disk) leaves the old file and no temporary behind."""

from __future__ import annotations

import errno
import os
import threading

import pytest

from mapless.atomic import (
    TEMP_PREFIX,
    atomic_file,
    atomic_save,
    atomic_write_bytes,
    atomic_write_text,
    check_writable,
)
from mapless.errors import MaplessError


def test_concurrent_writers_of_one_path_all_succeed_and_one_whole_write_wins(tmp_path):
    path = tmp_path / "result.json"
    texts = [f"writer {i} " * 200 for i in range(8)]
    failures = []

    def write(text: str) -> None:
        for _ in range(250):
            try:
                atomic_write_text(path, text)
            except OSError as err:  # a fixed temporary name made 16 of 2000 such writes fail
                failures.append(err)

    threads = [threading.Thread(target=write, args=(t,)) for t in texts]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures
    assert path.read_text() in texts
    assert not list(tmp_path.glob(f"{TEMP_PREFIX}*"))


def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    path = tmp_path / "episodes.json"
    path.write_text("old")
    with pytest.raises(OSError, match="No space"):
        with atomic_file(path, "w") as f:
            f.write("half of the new")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert path.read_text() == "old"
    assert not list(tmp_path.glob(f"{TEMP_PREFIX}*"))

    def broken_save(tmp):
        tmp.write_bytes(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(OSError):
        atomic_save(path, broken_save)
    assert path.read_text() == "old" and not list(tmp_path.glob(f"{TEMP_PREFIX}*"))


def test_atomic_save_keeps_the_suffix_for_writers_that_pick_a_format_by_name(tmp_path):
    seen = []
    atomic_save(tmp_path / "map.png", lambda tmp: (seen.append(tmp.suffix), tmp.write_bytes(b"x")))
    assert seen == [".png"] and (tmp_path / "map.png").read_bytes() == b"x"


def test_check_writable_names_the_path_and_the_problem(tmp_path):
    (tmp_path / "folder").mkdir()
    (tmp_path / "afile").write_text("x")
    with pytest.raises(MaplessError, match="folder: is a folder"):
        check_writable(tmp_path / "folder")
    with pytest.raises(MaplessError, match="afile/out.json: cannot write here"):
        check_writable(tmp_path / "afile" / "out.json")
    check_writable(tmp_path / "new" / "out.json")  # creates the folder
    assert (tmp_path / "new").is_dir() and not list((tmp_path / "new").iterdir())


def test_written_files_get_the_permissions_of_an_ordinary_new_file(tmp_path):
    atomic_write_text(tmp_path / "result.json", "{}")
    open(tmp_path / "plain.json", "w").close()
    assert (tmp_path / "result.json").stat().st_mode & 0o777 == (tmp_path / "plain.json").stat().st_mode & 0o777


def test_a_folder_in_the_way_is_reported_under_the_destinations_name(tmp_path):
    target = tmp_path / "out.pt"
    target.mkdir()
    with pytest.raises(IsADirectoryError) as info:
        atomic_write_bytes(target, b"x")
    assert info.value.filename == str(target)
    assert [p.name for p in tmp_path.iterdir()] == ["out.pt"]  # the temporary is gone


def test_a_folder_that_refuses_new_files_is_reported_under_the_destinations_name(tmp_path, monkeypatch):
    import tempfile

    def refuse(*args, dir=None, **kwargs):  # what mkstemp does in a read-only folder (root ignores chmod here)
        raise PermissionError(13, "Permission denied", f"{dir}/.mapless-tmp-out-abc.pt")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(PermissionError) as info:
        atomic_write_bytes(tmp_path / "out.pt", b"x")
    assert info.value.filename == str(tmp_path / "out.pt")
