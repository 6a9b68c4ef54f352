"""PointNav episodes: generation with Habitat's rules, and Habitat's PointNav dataset files (``.json.gz``).

Generation follows HL ``pointnav_generator.py``: a goal is a random navigable point on an island of radius at
least ``island_radius_min_m``; up to ``starts_per_goal`` starts are sampled on the same island; a pair is rejected
if the heights differ by more than ``max_height_diff_m``, if the geodesic distance is infinite or outside
[min_geodesic_m, max_geodesic_m]; pairs with geodesic/euclidean ratio below ``ratio_keep_threshold`` are kept
only with probability 20 (ratio - 0.98)^2; the start yaw is uniform in [0, 2 pi).

File format (HL PointNav-v1 datasets, as used by Gibson v2 / the challenge): a gzipped JSON object
``{"episodes": [...]}``, each episode with ``episode_id``, ``scene_id``, ``start_position`` [x, y, z],
``start_rotation`` quaternion [x, y, z, w], ``goals`` [{"position": [x, y, z], "radius": r}] and
``info.geodesic_distance``. A split file with no episodes and a ``content/`` folder beside it (the challenge
layout) is read as the union of ``content/*.json.gz``.
"""

from __future__ import annotations

import gzip
import json
import math
import multiprocessing as mp
import sys
import unicodedata
import warnings
import zlib
from collections.abc import Iterator
from contextlib import closing, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from mapless.atomic import atomic_file
from mapless.config import Config, EpisodeGenConfig
from mapless.errors import MaplessError
from mapless.geometry import quaternion_to_yaw, yaw_to_quaternion
from mapless.scenes.catalog import (
    Scene,
    load_scene,
    outside_scenes_dir,
    split_scene_ids,
)
from mapless.task.json_stream import ObjectArrayReader, StreamJSONError


class EpisodeError(MaplessError):
    """A malformed episodes file or an episode that does not fit its scene; the message names both."""


MAX_SCENE_EPISODES = 100_000
"""The most episodes ``generate_scene_episodes`` makes in one scene (``episodes generate --scene``): far more than
any PointNav split holds per scene, few enough that a mistyped count fails at once instead of running for days."""


@dataclass(frozen=True)
class Episode:
    """One PointNav episode (world frame of ``mapless.geometry``)."""

    episode_id: str
    scene_id: str
    start_position: tuple[float, float, float]
    start_rotation: tuple[float, float, float, float]
    """Quaternion (x, y, z, w), yaw-only."""
    goal_position: tuple[float, float, float]
    geodesic_distance: float
    """Geodesic start-goal distance when generated (``info.geodesic_distance``); metrics recompute it."""
    goal_radius: float = 0.2

    @property
    def start_yaw(self) -> float:
        return quaternion_to_yaw(self.start_rotation)

    def to_habitat(self) -> dict[str, Any]:
        """The episode as a Habitat PointNav JSON object."""
        return {
            "episode_id": self.episode_id,
            "scene_id": self.scene_id,
            "start_position": list(self.start_position),
            "start_rotation": list(self.start_rotation),
            "info": {"geodesic_distance": self.geodesic_distance},
            "goals": [{"position": list(self.goal_position), "radius": self.goal_radius}],
            "shortest_paths": None,
        }


# ------------------------------------------------------------------------------------------------ generation
def generate_scene_episodes(
    scene: Scene, count: int, cfg: EpisodeGenConfig, island_radius_min_m: float, rng: np.random.Generator,
    id_prefix: str = "",
) -> list[Episode]:
    """``count`` episodes in one scene by Habitat's generator rules (raises EpisodeError if the scene cannot
    give them within a generous number of tries, or if ``count`` is outside [1, ``MAX_SCENE_EPISODES``])."""
    if count < 1:
        raise EpisodeError(f"{scene.scene_id}: asked for {count} episodes; need at least 1")
    if count > MAX_SCENE_EPISODES:
        raise EpisodeError(f"{scene.scene_id}: asked for {count} episodes in one scene; at most {MAX_SCENE_EPISODES}")
    grid = scene.navgrid
    good = [i for i in range(1, len(grid.island_radius)) if grid.island_radius[i] >= island_radius_min_m]
    if not good:
        raise EpisodeError(f"{scene.scene_id}: no island of radius >= {island_radius_min_m} m to place episodes on")
    sizes = np.array([(grid.islands == i).sum() for i in good], dtype=np.float64)
    out: list[Episode] = []
    tries = 0
    while len(out) < count:
        tries += 1
        if tries > 200 * count + 200:
            raise EpisodeError(f"{scene.scene_id}: found only {len(out)} of {count} valid episodes")
        island = good[int(rng.choice(len(good), p=sizes / sizes.sum()))]
        goal = grid.sample_navigable(rng, island)
        for _ in range(cfg.starts_per_goal):
            start = grid.sample_navigable(rng, island)
            if abs(start[1] - goal[1]) > cfg.max_height_diff_m:
                continue
            geo = grid.geodesic_distance(start, goal)
            if not math.isfinite(geo) or not cfg.min_geodesic_m <= geo <= cfg.max_geodesic_m:
                continue
            euclid = float(np.linalg.norm(start - goal))
            ratio = geo / max(euclid, 1e-9)
            if ratio < cfg.ratio_keep_threshold and rng.random() > 20.0 * (ratio - 0.98) ** 2:
                continue
            yaw = float(rng.uniform(0.0, 2.0 * math.pi))
            out.append(
                Episode(
                    episode_id=f"{id_prefix}{len(out)}",
                    scene_id=scene.scene_id,
                    start_position=tuple(float(v) for v in start),
                    start_rotation=tuple(float(v) for v in yaw_to_quaternion(yaw)),
                    goal_position=tuple(float(v) for v in goal),
                    geodesic_distance=geo,
                )
            )
            break
    return out


def generate_split_episodes(
    split: str, count: int, config: Config, family: str = "apartment", seed: int = 0, *, progress: bool = False,
    scene_cache: str | Path | bool | None = True, workers: int = 1,
) -> list[Episode]:
    """``count`` episodes over the procedural scenes of ``split``, ``episodes_per_scene`` per house in seed
    order; deterministic in (split, count, config, family, seed), whatever ``workers``. ``progress`` shows a bar of
    houses on stderr; ``scene_cache`` (a folder, True: the default one, False: none; ``mapless.scenes.scene_cache``)
    keeps each scene's preparation for the envs that later run the episodes. ``workers`` > 1 prepares the houses in
    that many spawned processes (each house's episodes come from its own random stream, so the result is the same
    episode for episode; a calling script needs Python's ``if __name__ == "__main__":`` guard). EpisodeError before
    any work if ``count`` is below 1 or above what the split holds (its houses, ``HouseConfig.split_seeds``, times
    ``episodes_per_scene``), or ``workers`` is below 1."""
    if count < 1:
        raise EpisodeError(f"asked for {count} episodes; need at least 1")
    if workers < 1:
        raise EpisodeError(f"generate_split_episodes: workers must be >= 1, got {workers}")
    per = config.episodes.episodes_per_scene
    start, stop = config.houses.seed_range(split)
    if count > (stop - start) * per:
        raise EpisodeError(f"asked for {count} episodes of split {split!r}, which holds at most {(stop - start) * per} "
                           f"({stop - start} houses of {per} episodes each, preset {config.name!r})")
    scene_ids = split_scene_ids(split, math.ceil(count / per), config, family)
    jobs = [(k, sid, min(per, count - k * per), split, config, seed, scene_cache) for k, sid in enumerate(scene_ids)]
    bar = tqdm(total=len(jobs), desc=f"{split} episodes ({per} per house)", unit="house", file=sys.stderr,
               disable=not progress)
    parallel = workers > 1 and len(jobs) > 1
    episodes: list[Episode] = []
    with closing(bar), (mp.get_context("spawn").Pool(min(workers, len(jobs))) if parallel else nullcontext()) as pool:
        for got in (pool.imap if parallel else map)(_house_episodes, jobs):  # in house order
            episodes += got
            bar.update()
    return episodes


def _house_episodes(job: tuple) -> list[Episode]:
    """One house's episodes of ``generate_split_episodes`` (house k draws from its own stream [seed, k, 7])."""
    k, sid, n, split, config, seed, scene_cache = job
    scene = load_scene(sid, config, scene_cache=scene_cache)
    return generate_scene_episodes(scene, n, config.episodes, config.navgrid.island_radius_min_m,
                                   np.random.default_rng([seed, k, 7]), id_prefix=f"{split}-{k}-")


# --------------------------------------------------------------------------------------------------- files
def save_episodes(episodes: list[Episode], path: str | Path) -> None:
    """Write a Habitat PointNav ``.json.gz`` atomically (``mapless.atomic``: unique temporary file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as raw, gzip.open(raw, "wt", encoding="utf-8") as f:
        json.dump({"episodes": [e.to_habitat() for e in episodes]}, f)


ROTATION_NORM_TOLERANCE = 1e-3
"""A start rotation whose quaternion norm differs from 1 by more than this is normalised with a warning."""

ROTATION_TILT_TOLERANCE_RAD = 1e-3
"""A start rotation that tilts the agent's up axis by more than this off +y is refused (PointNav starts upright:
yaw-only rotations)."""


def load_episodes(
    path: str | Path,
    *,
    limit: int | None = None,
    allow_outside_scenes_dir: bool = False,
    progress: bool = False,
) -> list[Episode]:
    """Read a Habitat PointNav dataset file (or the split file of a ``content/`` layout); EpisodeError on any
    malformed content, naming the file and the episode.

    ``limit``: only the first ``limit`` episodes; the file is read incrementally and only as far as the
    ``limit``-th episode (a million-episode file is not parsed whole for one episode), so a file malformed
    after it is not noticed. Without a limit the whole file is read and checked as ``json.load`` would.
    A mesh ``scene_id`` must be a relative path that stays inside the scenes folder (``--scenes-dir``), as
    Habitat's are; an absolute one or one climbing out with '..' is an EpisodeError unless
    ``allow_outside_scenes_dir``. A start rotation must be yaw-only (``ROTATION_TILT_TOLERANCE_RAD``); one that is
    not a unit quaternion (``ROTATION_NORM_TOLERANCE``) is normalised with one ``UserWarning`` per file.

    Types are checked, never converted: positions, rotations, ``goals[0].radius`` (positive; default 0.2) and
    ``info.geodesic_distance`` (null: unknown) must be JSON numbers, not strings or booleans, and finite; an
    integer with more digits than Python converts (``sys.get_int_max_str_digits``) is an EpisodeError naming it.
    ``episode_id`` must be a string (an integer is read as its decimal text) and ``scene_id`` a string, neither
    holding a control character such as NUL (ids name figure files and log lines); a wrong type is an
    EpisodeError. Ids that occur more than once in one file are kept,
    with one ``UserWarning`` per file (results and logs name episodes by id, so those are ambiguous); files of a
    ``content/`` folder may reuse each other's ids. JSON nested deeper than Python decodes is an EpisodeError.
    ``progress`` shows a bar of the compressed bytes read on stderr (when reading takes over a second)."""
    if limit is not None and limit < 1:
        raise EpisodeError(f"{path}: asked for {limit} episodes; need at least 1")
    path = Path(path)
    episodes: list[Episode] = []
    unnormalised: dict[Path, list[tuple[str, float]]] = {}
    duplicates: dict[Path, list[tuple[str, int, int]]] = {}
    with closing(_iter_episodes(path, allow_outside_scenes_dir, progress, limit is None, unnormalised,
                                duplicates)) as stream:
        for episode in stream:
            episodes.append(episode)
            if limit is not None and len(episodes) >= limit:
                break
    for file, bad in unnormalised.items():
        warnings.warn(f"{file}: {len(bad)} episode(s) with a start_rotation that is not a unit quaternion (first: "
                      f"episode {bad[0][0]!r}, norm {bad[0][1]:.6g}); normalised", UserWarning, stacklevel=2)
    for file, dups in duplicates.items():
        warnings.warn(f"{file}: {len(dups)} episode(s) reuse an earlier episode's id (first: {dups[0][0]!r}, "
                      f"episodes {dups[0][1]} and {dups[0][2]}); results and logs name episodes by id, so these are "
                      "ambiguous", UserWarning, stacklevel=2)
    return episodes


def _iter_episodes(path: Path, allow_outside: bool, progress: bool, read_all: bool,
                   unnormalised: dict[Path, list[tuple[str, float]]],
                   duplicates: dict[Path, list[tuple[str, int, int]]]) -> Iterator[Episode]:
    """The episodes of ``path``, then those of its ``content/`` folder if it has none itself; (episode id,
    quaternion norm) of every start rotation that is not a unit one goes to ``unnormalised[file]``, (id, first
    index, index) of every id seen before in the same file to ``duplicates[file]``. ``read_all``:
    the caller reads to the end, so a bad episode is reported only once the rest of the file is known to be
    valid JSON (else the JSON error, as ``json.load`` would)."""
    if not path.is_file():
        raise EpisodeError(f"{path}: no such episodes file")
    count = 0
    first_index: dict[str, int] = {}
    bar = tqdm(total=path.stat().st_size, desc=f"reading {path.name}", unit="B", unit_scale=True, file=sys.stderr,
               disable=not progress, delay=1.0, mininterval=0.5)
    with open(path, "rb") as raw, gzip.open(raw, "rt", encoding="utf-8") as text, bar:
        reader = ObjectArrayReader(text, "episodes", on_read=lambda _: bar.update(raw.tell() - bar.n),
                                   parse_int=_parse_int)
        try:
            items = reader.items()
            for index, item in enumerate(items):
                try:
                    episode, norm = _parse_episode(item, path, index)
                    if not allow_outside:
                        _check_inside_scenes_dir(episode, path)
                except EpisodeError:
                    if read_all:  # json.load's order: a syntax error anywhere in the file comes first
                        for _ in items:
                            pass
                    raise
                if abs(norm - 1.0) > ROTATION_NORM_TOLERANCE:
                    unnormalised.setdefault(path, []).append((episode.episode_id, norm))
                if episode.episode_id in first_index:
                    duplicates.setdefault(path, []).append((episode.episode_id, first_index[episode.episode_id],
                                                            index))
                else:
                    first_index[episode.episode_id] = index
                count += 1
                yield episode
        except (OSError, EOFError, zlib.error) as err:
            raise EpisodeError(f"{path}: not a gzip file ({err})") from err
        except (StreamJSONError, UnicodeDecodeError) as err:
            raise EpisodeError(f"{path}: not valid JSON ({err})") from err
    if reader.found != "array":
        raise EpisodeError(f"{path}: not a PointNav dataset (no 'episodes' list)")
    content = path.parent / "content"
    if not count and content.is_dir():
        for sub in sorted(content.glob("*.json.gz")):
            yield from _iter_episodes(sub, allow_outside, progress, read_all, unnormalised, duplicates)


def _check_inside_scenes_dir(episode: Episode, path: Path) -> None:
    why = outside_scenes_dir(episode.scene_id)
    if why is not None:
        raise EpisodeError(f"{path}: episode {episode.episode_id!r}: scene_id {episode.scene_id!r} {why}: outside "
                           "the scenes folder (Habitat's scene ids are relative to --scenes-dir); pass "
                           "--allow-outside-scenes-dir (allow_outside_scenes_dir=True) to read it anyway")


class _OversizedInt:
    """An integer literal with more digits than Python converts (``sys.get_int_max_str_digits``), kept as its digit
    count so that the check of the episode holding it can name the episode."""

    def __init__(self, digits: int) -> None:
        self.digits = digits

    def __repr__(self) -> str:
        return f"<an integer of {self.digits} digits>"


def _parse_int(text: str) -> int | _OversizedInt:
    try:
        return int(text)
    except ValueError:
        return _OversizedInt(len(text.lstrip("-")))


def _short(value: Any, chars: int = 60) -> str:
    """``repr(value)``, cut to ``chars`` characters for a one-line message."""
    text = repr(value)
    return text if len(text) <= chars else text[: chars - 3] + "..."


def _number(value: Any, what: str, where: str) -> float:
    """A JSON number as a float; EpisodeError for another type (strings and booleans included), an integer too
    long to read or a value that is not finite."""
    if isinstance(value, _OversizedInt):
        raise EpisodeError(f"{where}: '{what}' holds an integer of {value.digits} digits (Python reads at most "
                           f"{sys.get_int_max_str_digits() or 'unlimited'})")
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise EpisodeError(f"{where}: '{what}' must be a number, got {type(value).__name__} {_short(value)}")
    try:
        out = float(value)
    except OverflowError:  # an integer beyond float's range
        out = math.inf
    if not math.isfinite(out):
        raise EpisodeError(f"{where}: '{what}' has a non-finite value")
    return out


def _vector(value: Any, n: int, what: str, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise EpisodeError(f"{where}: '{what}' must be a list of {n} numbers, got {_short(value)}")
    return tuple(_number(v, f"{what}[{i}]", where) for i, v in enumerate(value))


def _text_id(value: Any, what: str, where: str, *, integer_ok: bool) -> str:
    """A string id (an integer one as its decimal text if ``integer_ok``); EpisodeError for another type or a
    control character (NUL, newline, ...)."""
    if integer_ok and isinstance(value, int) and not isinstance(value, bool):
        value = str(value)
    if not isinstance(value, str):
        raise EpisodeError(f"{where}: '{what}' must be a string, got {type(value).__name__} {_short(value)}")
    bad = next((c for c in value if unicodedata.category(c) == "Cc"), None)
    if bad is not None:
        name = "NUL" if bad == "\0" else f"U+{ord(bad):04X}"
        raise EpisodeError(f"{where}: '{what}' {_short(value)} holds a control character ({name}); ids name figure "
                           "files and log lines")
    return value


def _parse_episode(e: Any, path: Path, index: int) -> tuple[Episode, float]:
    """The episode and the norm its start rotation had (``_yaw_rotation``)."""
    where = f"{path}: episode {index}"
    if not isinstance(e, dict):
        raise EpisodeError(f"{where} is not an object")
    for key in ("episode_id", "scene_id", "start_position", "start_rotation", "goals"):
        if key not in e:
            raise EpisodeError(f"{where} has no '{key}'")
    episode_id = _text_id(e["episode_id"], "episode_id", where, integer_ok=True)
    where = f"{path}: episode {episode_id!r}"
    scene_id = _text_id(e["scene_id"], "scene_id", where, integer_ok=False)
    goals = e["goals"]
    if not isinstance(goals, list) or not goals or not isinstance(goals[0], dict) or "position" not in goals[0]:
        raise EpisodeError(f"{where}: 'goals' must be a non-empty list of objects with a 'position'")
    rotation, norm = _yaw_rotation(e["start_rotation"], where)
    info = e.get("info")
    if info is not None and not isinstance(info, dict):
        raise EpisodeError(f"{where}: 'info' must be an object, got {type(info).__name__} {_short(info)}")
    geo = (info or {}).get("geodesic_distance")
    geo = math.nan if geo is None else _number(geo, "info.geodesic_distance", where)
    radius = goals[0].get("radius")
    radius = 0.2 if radius is None else _number(radius, "goals[0].radius", where)
    if radius <= 0:
        raise EpisodeError(f"{where}: 'goals[0].radius' must be positive, got {radius}")
    return Episode(
        episode_id=episode_id,
        scene_id=scene_id,
        start_position=_vector(e["start_position"], 3, "start_position", where),
        start_rotation=rotation,
        goal_position=_vector(goals[0]["position"], 3, "goals[0].position", where),
        geodesic_distance=geo,
        goal_radius=radius,
    ), norm


def _yaw_rotation(value: Any, where: str) -> tuple[tuple[float, float, float, float], float]:
    """The quaternion (x, y, z, w) of a yaw-only start rotation (normalised if its norm is off 1 by more than
    ``ROTATION_NORM_TOLERANCE``, else exactly as read) and the norm it had; EpisodeError for a zero quaternion or
    one that tilts the up axis by more than ``ROTATION_TILT_TOLERANCE_RAD``."""
    x, y, z, w = _vector(value, 4, "start_rotation", where)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 1e-6:
        raise EpisodeError(f"{where}: 'start_rotation' is a zero quaternion")
    # The rotated +y axis has y component 1 - 2 (x^2 + z^2) / norm^2: the cosine of the tilt off the vertical.
    tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + z * z) / (norm * norm))))
    if tilt > ROTATION_TILT_TOLERANCE_RAD:
        raise EpisodeError(f"{where}: 'start_rotation' {list(value)} is not a rotation about +y (it tilts the agent "
                           f"{math.degrees(tilt):.2f} deg off upright); PointNav start rotations are yaw-only "
                           "[0, sin(yaw/2), 0, cos(yaw/2)]")
    if abs(norm - 1.0) > ROTATION_NORM_TOLERANCE:
        x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return (x, y, z, w), norm


def check_episode(episode: Episode, scene: Scene, source: str = "episodes", tolerance_m: float = 0.3) -> Episode:
    """The episode with start and goal snapped onto the scene's navigation grid; EpisodeError if either lies more
    than ``tolerance_m`` off the navigable area or they are on different islands."""
    grid = scene.navgrid
    where = f"{source}: episode {episode.episode_id!r} in {episode.scene_id}"
    start = grid.snap(np.array(episode.start_position), tolerance_m)
    if start is None:
        raise EpisodeError(f"{where}: start {list(episode.start_position)} is off the navigable area")
    goal = grid.snap(np.array(episode.goal_position), tolerance_m)
    if goal is None:
        raise EpisodeError(f"{where}: goal {list(episode.goal_position)} is off the navigable area")
    if grid.island_of(start) != grid.island_of(goal):
        raise EpisodeError(f"{where}: start and goal are on different islands (unreachable)")
    return Episode(
        episode_id=episode.episode_id,
        scene_id=episode.scene_id,
        start_position=tuple(float(v) for v in start),
        start_rotation=episode.start_rotation,
        goal_position=tuple(float(v) for v in goal),
        geodesic_distance=episode.geodesic_distance,
        goal_radius=episode.goal_radius,
    )
