"""Atomic file writes: a crash, a full disk or a second writer of the same path never leaves a truncated file.

Each write goes to a temporary file with a unique name in the destination's folder (``tempfile.mkstemp``, so two
processes writing one path never share a temporary), is flushed and fsynced, then renamed over the destination
(``os.replace``, atomic on POSIX). On any error (ENOSPC included) the temporary file is removed and the
destination is left as it was.

What is already at the destination decides how it is written:

* nothing, or a regular file: the atomic rename above;
* a symbolic link: it is followed; its target is written atomically and the link stays a link (a rename over the
  link would replace the link itself and leave its target stale);
* a device, FIFO or socket (``/dev/null``, ``/dev/stdout``, a named pipe): written through, in place, never
  replaced (as root, a rename would have replaced ``/dev/null`` with a regular file);
* a folder: an error naming it.

``check_distinct`` refuses an output that is one of the command's inputs.
"""

from __future__ import annotations

import errno
import functools
import os
import stat
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

TEMP_PREFIX = ".mapless-tmp-"
"""Name prefix of the temporary files (``.mapless-tmp-<name>-<random><suffix>``); left-overs of a killed process
can be deleted."""


@functools.cache
def _umask_mode() -> int:
    """The permissions a plain ``open()`` would give a new file (0o666 less the process's umask, read once: reading
    it means setting it); ``mkstemp`` alone gives 0o600."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _naming(err: OSError, path: Path) -> OSError:
    """``err`` re-aimed at the destination ``path``: a failure to create or rename the temporary file is the
    user's output's failure (a folder where the file should go, a read-only folder), so the message names it."""
    return type(err)(err.errno, err.strerror, str(path)) if err.errno is not None else err


def _temporary(path: Path) -> tuple[int, Path]:
    """A unique temporary file next to ``path`` (same suffix), with the permissions of an ordinary new file."""
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f"{TEMP_PREFIX}{path.stem}-", suffix=path.suffix, dir=path.parent)
    except OSError as err:
        raise _naming(err, path) from err
    os.fchmod(fd, _umask_mode())
    return fd, Path(tmp_name)


def _replace(tmp: Path, path: Path) -> None:
    """``os.replace(tmp, path)``, its error naming ``path``."""
    try:
        os.replace(tmp, path)
    except OSError as err:
        raise _naming(err, path) from err


def _destination(path: Path) -> tuple[Path, bool]:
    """(the file to write, whether to write it through in place): a link's target; a device, FIFO or socket in
    place; an existing folder is an error naming it (see the module docstring)."""
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):  # nothing there yet (or a file in the way, found later)
        return path, False
    except OSError as err:
        raise _naming(err, path) from err
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(errno.EISDIR, "is a folder, expected a file", str(path))
    return path, not stat.S_ISREG(mode)


@contextmanager
def atomic_file(path: str | Path, mode: str = "wb", *, encoding: str | None = None) -> Iterator[IO]:
    """Open a temporary file next to ``path`` for writing; on a clean exit it is fsynced and renamed to ``path``,
    on an exception it is removed. ``mode`` is 'wb' or 'w' (text, ``encoding`` default utf-8). The temporary keeps
    ``path``'s suffix, so writers that pick a format from the name (matplotlib, PIL) still do. A link is followed,
    a device or FIFO written through (module docstring)."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_file mode must be 'wb' or 'w', got {mode!r}")
    path, through = _destination(Path(path))
    if through:
        try:
            with open(path, mode, encoding=(encoding or "utf-8") if mode == "w" else None) as f:
                yield f
        except OSError as err:
            raise _naming(err, path) from err
        return
    fd, tmp = _temporary(path)
    try:
        with os.fdopen(fd, mode, encoding=(encoding or "utf-8") if mode == "w" else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        _replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_file(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (utf-8) to ``path`` atomically."""
    with atomic_file(path, "w") as f:
        f.write(text)


def atomic_save(path: str | Path, save: Callable[[Path], None]) -> None:
    """Atomically write what ``save(tmp_path)`` writes to a path (for libraries that want a file name, such as
    ``matplotlib.Figure.savefig`` or ``PIL.Image.save``): ``save`` gets a unique temporary path with ``path``'s
    suffix, which is then fsynced and renamed over ``path``; on error it is removed."""
    path, through = _destination(Path(path))
    if through:  # the library writes a temporary regular file, copied into the device or FIFO
        fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=path.suffix)
        os.close(fd)
        try:
            save(Path(tmp))
            with atomic_file(path, "wb") as f:
                f.write(Path(tmp).read_bytes())
        finally:
            os.unlink(tmp)
        return
    fd, tmp = _temporary(path)
    os.close(fd)
    try:
        save(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        _replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def fsync_dir(directory: str | Path) -> None:
    """Flush a folder's entries (after a rename into it), where the OS allows opening a folder."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def check_distinct(output: str | Path | None, inputs: dict[str, str | Path | None]) -> None:
    """Raise ``MaplessError`` when ``output`` is one of ``inputs`` ({what it is: path}), the same file after links
    are resolved (or a hard link of it): writing the output would destroy the input it was computed from."""
    from mapless.errors import MaplessError

    if output is None or str(output) == "-":
        return
    out = Path(output)
    for what, given in inputs.items():
        if given is None or str(given) == "-":
            continue
        src = Path(given)
        try:
            same = os.path.samefile(out, src) if out.exists() and src.exists() else \
                os.path.realpath(out) == os.path.realpath(src)
        except OSError:
            same = False
        if same:
            raise MaplessError(f"{output}: is also the {what} ({given}); write the output to another file")


def check_writable(path: str | Path) -> None:
    """Raise ``MaplessError`` naming ``path`` unless a file can be written there: it must not be a folder, its
    folder (created if missing) must not be a file and must accept a new file. Run before long work whose result
    goes to ``path``, so nothing is computed to be lost."""
    from mapless.errors import MaplessError

    path = Path(path)
    if path.is_dir():
        raise MaplessError(f"{path}: is a folder; give a file name for the output")
    try:
        target, through = _destination(path)
    except OSError as err:
        raise MaplessError(f"{path}: cannot write here ({err.strerror or err})") from err
    if through:  # a device or FIFO is written in place: it only has to accept writes
        if not os.access(target, os.W_OK):
            raise MaplessError(f"{path}: cannot write here (not writable)")
        return
    path = target
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f"{TEMP_PREFIX}probe-", dir=path.parent)
    except FileExistsError as err:
        raise MaplessError(f"{path}: cannot write here: {err.filename} is a file, not a folder") from err
    except NotADirectoryError as err:
        raise MaplessError(f"{path}: cannot write here: a parent of it is a file, not a folder") from err
    except OSError as err:
        raise MaplessError(f"{path}: cannot write here ({err.strerror or err})") from err
    os.close(fd)
    os.unlink(probe)
