"""The on-disk cache of prepared scenes: navigation grids and corner graphs, keyed by content.

Preparing a scene (``navgrid.build_navgrid``: the band outline, the clearance classes; then the corner graph of
``geodesic``) costs seconds for a house and up to minutes for a furnished mesh or a scan; every later process that
enters the same scene reads the result back in milliseconds. Entries are named by a sha256 of everything the build
reads (the mesh's vertices and faces, the requested floor level, the agent's height and the ``NavGridConfig``)
and of the source code that builds them, so a changed mesh, setting or algorithm never reads a stale entry. Files
are written atomically; an unreadable entry is rebuilt, an unwritable folder only warns.

Where: ``scene_cache`` arguments take a folder, ``True`` for the default folder, or ``False`` / ``None`` for no
cache. The default folder is ``$MAPLESS_SCENE_CACHE`` if set (``off`` disables the cache), else
``$XDG_CACHE_HOME/mapless/scenes``, else ``~/.cache/mapless/scenes`` (the platform's user cache folder on Linux).
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import sys
import zipfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from mapless.atomic import atomic_write_bytes

CACHE_FORMAT = 1
"""Version of the cached files' layout; part of every key."""
OFF_VALUES = ("", "0", "off", "no", "false", "none")


def default_scene_cache() -> Path | None:
    """The default cache folder (see the module docstring), or None when ``MAPLESS_SCENE_CACHE`` turns it off."""
    env = os.environ.get("MAPLESS_SCENE_CACHE")
    if env is not None:
        return None if env.strip().lower() in OFF_VALUES else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mapless" / "scenes"


def resolve_scene_cache(scene_cache: str | Path | bool | None) -> Path | None:
    """A ``scene_cache`` argument as a folder: True -> ``default_scene_cache()``, False / None -> None."""
    if scene_cache is True:
        return default_scene_cache()
    if scene_cache is False or scene_cache is None:
        return None
    return Path(scene_cache)


@functools.lru_cache(maxsize=1)
def code_digest() -> bytes:
    """A digest of the source that prepares a scene (navgrid, outline, planar, geodesic, this module)."""
    from mapless.scenes import geodesic, navgrid, outline, planar

    h = hashlib.sha256()
    for module in (navgrid, outline, planar, geodesic, sys.modules[__name__]):
        h.update(Path(module.__file__).read_bytes())
    return h.digest()


def content_key(kind: str, *arrays: np.ndarray, values: object = ()) -> str:
    """The hex sha256 naming a cache entry of ``kind``: its input ``arrays`` (dtypes, shapes and bytes), its
    JSON-able ``values``, the cache format and the preparing code."""
    h = hashlib.sha256(f"{kind} {CACHE_FORMAT} {json.dumps(values, sort_keys=True, default=repr)}".encode())
    h.update(code_digest())
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def navgrid_key(vertices: np.ndarray, faces: np.ndarray, floor_y: float, height_m: float, navgrid_cfg) -> str:
    """The key of a mesh's navigation grid: the mesh, the height of its floor level (as the mesh gives it, not as a
    start position asks for it), the agent's height, the config."""
    return content_key("navgrid", vertices, faces,
                       values={"floor_y": floor_y, "height_m": height_m, "navgrid": asdict(navgrid_cfg)})


def save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` (an uncompressed ``.npz``, atomically, its folder created); a folder that
    cannot be written is a warning on stderr, not an error (the scene was prepared; only the reuse is lost)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, buf.getvalue())
    except OSError as err:
        _warn_once(f"mapless: warning: cannot write the scene cache {path.parent} ({err.strerror or err}); "
                   "scenes are prepared anew each run (set MAPLESS_SCENE_CACHE to a writable folder, or off)")


def load_arrays(path: Path, names: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    """The arrays ``save_arrays`` wrote to ``path``; None when the file is missing, unreadable or lacks one of
    ``names`` (an entry is rebuilt, never trusted half-written)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {n: data[n] for n in names}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None


@functools.lru_cache(maxsize=None)
def _warn_once(message: str) -> None:
    print(message, file=sys.stderr)
