"""PointNav episodes: the Habitat ``.json.gz`` format (round trip, field names and shapes, the challenge's
``content/`` layout, a hand-written file over a mesh scene), Habitat's generator rules (HABITAT_FACTS section 1),
determinism, disjoint splits, and one EpisodeError naming the file and the episode for every kind of bad input."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from mapless.config import TINY
from mapless.errors import MaplessError
from mapless.scenes.catalog import load_scene, split_scene_ids
from mapless.scenes.mesh_io import save_mesh_glb
from mapless.task.env import PointNavEnv
from mapless.task.episodes import (
    Episode,
    EpisodeError,
    check_episode,
    generate_scene_episodes,
    generate_split_episodes,
    load_episodes,
    save_episodes,
)
from mapless.task.oracles import HeuristicPlanner

HOUSE = "procedural/apartment/1100000"
"""The first test-split house of TINY (one island)."""


# ------------------------------------------------------------------------------------------------ helpers
def write_json_gz(path: Path, data) -> Path:
    """Write ``data`` as gzipped JSON by hand (not through save_episodes)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wt", encoding="utf-8") as f:
        json.dump(data, f)
    return path


def habitat_episode(episode_id, scene_id, start, goal, yaw=0.0, geodesic=None) -> dict:
    """One episode object exactly as Habitat's PointNav-v1 files hold it."""
    return {
        "episode_id": episode_id,
        "scene_id": scene_id,
        "start_position": [float(v) for v in start],
        "start_rotation": [0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)],
        "info": {"geodesic_distance": geodesic},
        "goals": [{"position": [float(v) for v in goal], "radius": 0.2}],
        "shortest_paths": None,
    }


def write_rooms_glb(path: Path, rooms: int) -> Path:
    """``rooms`` closed 3 m x 3 m rooms in a row along +x (floor at y = 0, 2.5 m walls, a full wall between
    neighbours), so each room is its own island. Room k spans x in [3k, 3k + 3], z in [0, 3]."""
    size, height, t = 3.0, 2.5, 0.1
    width = rooms * size
    floor = trimesh.Trimesh(vertices=[[0, 0, 0], [width, 0, 0], [width, 0, size], [0, 0, size]],
                            faces=[[0, 2, 1], [0, 3, 2]], process=False)
    walls = [
        trimesh.creation.box(extents=[width, height, t], transform=trimesh.transformations.translation_matrix(
            [width / 2, height / 2, z])) for z in (-t / 2, size + t / 2)
    ] + [
        trimesh.creation.box(extents=[t, height, size], transform=trimesh.transformations.translation_matrix(
            [k * size, height / 2, size / 2])) for k in range(rooms + 1)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(trimesh.Scene([floor, *walls]).export(file_type="glb"))
    return path


def sample_pair(grid, rng, lo_m: float, hi_m: float) -> tuple[np.ndarray, np.ndarray, float]:
    """A start and goal on the grid with geodesic distance in [lo_m, hi_m]."""
    for _ in range(1000):
        start, goal = grid.sample_navigable(rng), grid.sample_navigable(rng)
        geo = grid.geodesic_distance(start, goal)
        if lo_m <= geo <= hi_m:
            return start, goal, geo
    raise AssertionError("no start/goal pair in range")


@pytest.fixture(scope="module")
def val_episodes() -> list[Episode]:
    """Generated episodes over two TINY validation houses (10 per house)."""
    return generate_split_episodes("val", 14, TINY, seed=3)


@pytest.fixture(scope="module")
def good_episode(val_episodes) -> Episode:
    return val_episodes[0]


# ------------------------------------------------------------------------------------------ round trip
def test_save_load_round_trip_is_exact(tmp_path, val_episodes):
    path = tmp_path / "val.json.gz"
    save_episodes(val_episodes, path)
    assert load_episodes(path) == val_episodes
    assert not list(tmp_path.glob(".mapless-tmp-*"))  # the atomic write leaves no temporary behind


def test_saved_file_has_habitat_field_names_and_shapes(tmp_path, val_episodes):
    path = tmp_path / "val.json.gz"
    save_episodes(val_episodes, path)
    with gzip.open(path, "rt", encoding="utf-8") as f:  # a plain gzip + JSON reader, as Habitat uses
        raw = json.load(f)
    assert list(raw) == ["episodes"]
    assert len(raw["episodes"]) == len(val_episodes)
    for obj, ep in zip(raw["episodes"], val_episodes):
        assert {"episode_id", "scene_id", "start_position", "start_rotation", "info", "goals"} <= set(obj)
        assert obj["episode_id"] == ep.episode_id and obj["scene_id"] == ep.scene_id
        assert isinstance(obj["start_position"], list) and len(obj["start_position"]) == 3
        assert isinstance(obj["start_rotation"], list) and len(obj["start_rotation"]) == 4
        x, y, z, w = obj["start_rotation"]  # xyzw: a yaw-only rotation has x = z = 0 and the angle in y, w
        assert x == 0.0 and z == 0.0
        assert math.atan2(y, w) * 2 == pytest.approx(ep.start_yaw % (2 * math.pi))
        assert isinstance(obj["goals"], list) and len(obj["goals"]) == 1
        assert obj["goals"][0]["position"] == list(ep.goal_position) and len(obj["goals"][0]["position"]) == 3
        assert obj["goals"][0]["radius"] == pytest.approx(0.2)
        assert obj["info"]["geodesic_distance"] == ep.geodesic_distance


def test_challenge_content_layout_loads_the_union_of_content_files(tmp_path, val_episodes):
    # HC-2021 val_mini: val_mini.json.gz holds {"episodes": []} and the episodes are in content/<scene>.json.gz.
    split = write_json_gz(tmp_path / "val_mini" / "val_mini.json.gz", {"episodes": []})
    by_scene: dict[str, list[Episode]] = {}
    for ep in val_episodes:
        by_scene.setdefault(ep.scene_id, []).append(ep)
    assert len(by_scene) == 2
    expected = []
    for k, (sid, eps) in enumerate(sorted(by_scene.items())):
        write_json_gz(tmp_path / "val_mini" / "content" / f"scene{k}.json.gz",
                      {"episodes": [e.to_habitat() for e in eps]})
        expected += eps
    assert load_episodes(split) == expected


# ------------------------------------------------------------------------------------------- generation
def test_generated_episodes_follow_habitat_generator_rules(val_episodes):
    cfg = TINY.episodes
    assert len(val_episodes) == 14
    assert len({e.episode_id for e in val_episodes}) == 14
    scenes = {sid: load_scene(sid, TINY) for sid in {e.scene_id for e in val_episodes}}
    assert len(scenes) == 2
    for ep in val_episodes:
        grid = scenes[ep.scene_id].navgrid
        start, goal = np.array(ep.start_position), np.array(ep.goal_position)
        assert cfg.min_geodesic_m <= ep.geodesic_distance <= cfg.max_geodesic_m
        assert (cfg.min_geodesic_m, cfg.max_geodesic_m) == (1.0, 30.0)
        island = grid.island_of(start)
        assert island > 0 and grid.island_of(goal) == island
        assert grid.island_radius[island] >= TINY.navgrid.island_radius_min_m
        assert grid.geodesic_distance(start, goal) == pytest.approx(ep.geodesic_distance, rel=1e-9)
        x, y, z, w = ep.start_rotation
        assert x == 0.0 and z == 0.0
        assert math.hypot(y, w) == pytest.approx(1.0, abs=1e-12)
        assert y >= 0.0  # yaw uniform in [0, 2 pi): half-angle in [0, pi), so sin >= 0
        assert abs(start[1] - goal[1]) <= cfg.max_height_diff_m


def test_generation_is_deterministic_per_seed(val_episodes):
    assert generate_split_episodes("val", 14, TINY, seed=3) == val_episodes
    other = generate_split_episodes("val", 14, TINY, seed=4)
    assert other != val_episodes
    assert [e.scene_id for e in other] == [e.scene_id for e in val_episodes]  # same houses, new episodes


def test_houses_prepared_in_worker_processes_give_the_same_episodes(val_episodes):
    assert generate_split_episodes("val", 14, TINY, seed=3, workers=2) == val_episodes  # 3 houses over 2 processes
    with pytest.raises(MaplessError, match="workers must be >= 1"):
        generate_split_episodes("val", 14, TINY, workers=0)


def test_generate_scene_episodes_rejects_a_scene_without_a_large_island(tmp_path):
    # One closed 3 m room is one island; its radius is measured, and a limit just above it must reject the scene.
    scene = load_scene(str(write_rooms_glb(tmp_path / "room.glb", rooms=1)), TINY, floor_y=0.0)
    radius = float(scene.navgrid.island_radius.max())
    rng = np.random.default_rng(0)
    with pytest.raises(EpisodeError, match="island"):
        generate_scene_episodes(scene, 2, TINY.episodes, island_radius_min_m=radius + 0.1, rng=rng)
    eps = generate_scene_episodes(scene, 2, TINY.episodes, island_radius_min_m=radius - 0.1, rng=rng)
    assert len(eps) == 2 and all(e.scene_id == scene.scene_id for e in eps)


def test_train_val_test_scene_ids_are_disjoint():
    ids = {split: set(split_scene_ids(split, 500, TINY)) for split in ("train", "val", "test")}
    assert all(len(v) == 500 for v in ids.values())
    assert not ids["train"] & ids["val"] and not ids["train"] & ids["test"] and not ids["val"] & ids["test"]
    ranges = sorted(TINY.houses.seed_range(s) for s in ("train", "val", "test"))
    for (_, stop), (start, _) in zip(ranges, ranges[1:]):
        assert stop <= start  # the whole seed ranges, not only their first 500, are disjoint
    eps = {s: {e.scene_id for e in generate_split_episodes(s, 12, TINY)} for s in ("train", "val", "test")}
    assert not eps["train"] & eps["val"] and not eps["train"] & eps["test"] and not eps["val"] & eps["test"]


# ------------------------------------------------------------------------------ a hand-made mesh episode
def test_hand_written_habitat_file_with_a_mesh_scene_runs_to_success(tmp_path, monkeypatch):
    house = load_scene(HOUSE, TINY).house
    (tmp_path / "scenes").mkdir()
    save_mesh_glb(house.mesh, tmp_path / "scenes" / "house.glb")
    grid = load_scene("scenes/house.glb", TINY, scenes_dir=tmp_path, floor_y=0.0).navgrid
    start, goal, geo = sample_pair(grid, np.random.default_rng(5), 2.0, 6.0)
    path = write_json_gz(tmp_path / "episodes" / "house.json.gz", {"episodes": [
        habitat_episode("house-0", "scenes/house.glb", start, goal, yaw=1.0, geodesic=geo)]})
    monkeypatch.chdir(tmp_path / "episodes")  # the relative scene id must resolve through scenes_dir alone

    episodes = load_episodes(path)
    assert [e.scene_id for e in episodes] == ["scenes/house.glb"]
    env = PointNavEnv(TINY, episodes, scenes_dir=tmp_path, source=str(path))
    try:
        obs, info = env.reset(seed=0)
        assert info["geodesic_distance"] == pytest.approx(geo, abs=1e-6)
        assert obs["depth"].max() > 0  # the mesh is rendered
        planner = HeuristicPlanner(env)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(planner.act(obs))
            done = terminated or truncated
    finally:
        env.close()
    assert terminated and info["success"] == 1.0
    assert info["distance_to_goal"] < TINY.task.success_distance_m


# ------------------------------------------------------------------------------------ malformed files
def _valid_raw(good_episode: Episode) -> dict:
    return good_episode.to_habitat()


def test_not_gzip_is_an_episode_error_naming_the_file(tmp_path):
    path = tmp_path / "plain.json.gz"
    path.write_text(json.dumps({"episodes": []}))
    with pytest.raises(EpisodeError, match="gzip") as err:
        load_episodes(path)
    assert str(path) in str(err.value)


def test_truncated_gzip_is_an_episode_error_naming_the_file(tmp_path, good_episode):
    path = tmp_path / "cut.json.gz"
    path.write_bytes(gzip.compress(json.dumps({"episodes": [_valid_raw(good_episode)]}).encode())[:-12])
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    assert str(path) in str(err.value)


def test_not_json_is_an_episode_error_naming_the_file(tmp_path):
    path = tmp_path / "text.json.gz"
    path.write_bytes(gzip.compress(b"episodes: [1, 2"))
    with pytest.raises(EpisodeError, match="JSON") as err:
        load_episodes(path)
    assert str(path) in str(err.value)


def test_missing_file_is_an_episode_error_naming_it(tmp_path):
    path = tmp_path / "nope.json.gz"
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("data", [{"episode": []}, [1, 2], {"episodes": {"a": 1}}])
def test_missing_episodes_list_is_an_episode_error_naming_the_file(tmp_path, data):
    path = write_json_gz(tmp_path / "noeps.json.gz", data)
    with pytest.raises(EpisodeError, match="'episodes'") as err:
        load_episodes(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("key", ["goals", "start_position", "start_rotation", "scene_id", "episode_id"])
def test_episode_missing_a_field_names_the_file_the_episode_and_the_field(tmp_path, good_episode, key):
    ok = _valid_raw(good_episode)
    bad = dict(ok)
    del bad[key]
    path = write_json_gz(tmp_path / "missing.json.gz", {"episodes": [ok, bad]})
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    msg = str(err.value)
    assert str(path) in msg and f"'{key}'" in msg
    assert "episode 1" in msg  # the second episode (index 1) is the bad one


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("start_position", [1.0, 0.0]),
        ("start_position", [1.0, 0.0, 2.0, 3.0]),
        ("start_position", "1 0 2"),
        ("start_position", [1.0, "a", 2.0]),
        ("start_rotation", [0.0, 0.0, 1.0]),
        ("start_rotation", [0.0, 0.0, 0.0, 0.0]),
        ("start_rotation", [0.0, 0.0, 0.0, float("nan")]),
        ("goals", []),
        ("goals", [{"radius": 0.2}]),
        ("goals", [{"position": [1.0, 0.0]}]),
    ],
)
def test_bad_vector_or_goal_names_the_file_and_the_episode(tmp_path, good_episode, field, value):
    bad = _valid_raw(good_episode)
    bad[field] = value
    bad["episode_id"] = "bad-17"
    path = write_json_gz(tmp_path / "vec.json.gz", {"episodes": [_valid_raw(good_episode), bad]})
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    msg = str(err.value)
    assert str(path) in msg and "'bad-17'" in msg
    assert field.split("[")[0] in msg


@pytest.mark.parametrize(
    "patch",
    [
        {"info": {"geodesic_distance": "far"}},
        {"info": {"geodesic_distance": [3.0]}},
        {"goals": [{"position": [1.0, 0.0, 1.0], "radius": "wide"}]},
    ],
    ids=["geodesic-str", "geodesic-list", "radius-str"],
)
def test_non_numeric_info_or_radius_is_an_episode_error(tmp_path, good_episode, patch):
    bad = {**_valid_raw(good_episode), **patch, "episode_id": "bad-3"}
    path = write_json_gz(tmp_path / "num.json.gz", {"episodes": [bad]})
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    assert str(path) in str(err.value) and "'bad-3'" in str(err.value)


# ------------------------------------------------------------------------ episodes that do not fit a scene
@pytest.fixture(scope="module")
def house_scene():
    return load_scene(HOUSE, TINY)


def _episode(start, goal, scene_id=HOUSE, episode_id="ep-x") -> Episode:
    return Episode(episode_id=episode_id, scene_id=scene_id, start_position=tuple(float(v) for v in start),
                   start_rotation=(0.0, 0.0, 0.0, 1.0), goal_position=tuple(float(v) for v in goal),
                   geodesic_distance=float("nan"))


def test_check_episode_keeps_a_navigable_episode(house_scene):
    rng = np.random.default_rng(0)
    start, goal, _ = sample_pair(house_scene.navgrid, rng, 1.0, 30.0)
    ep = _episode(start, goal)
    checked = check_episode(ep, house_scene)
    assert checked.start_position == pytest.approx(ep.start_position)
    assert checked.goal_position == pytest.approx(ep.goal_position)


@pytest.mark.parametrize("which", ["start", "goal"])
def test_check_episode_rejects_a_point_off_the_navigable_area(house_scene, which):
    inside = house_scene.navgrid.sample_navigable(np.random.default_rng(1))
    outside = np.array([-5.0, 0.0, -5.0])  # 5 m outside the house's corner
    ep = _episode(outside, inside) if which == "start" else _episode(inside, outside)
    with pytest.raises(EpisodeError) as err:
        check_episode(ep, house_scene, source="my_episodes.json.gz")
    msg = str(err.value)
    assert "my_episodes.json.gz" in msg and "'ep-x'" in msg and which in msg and "navigable" in msg


def test_check_episode_and_reset_reject_start_and_goal_on_different_islands(tmp_path):
    write_rooms_glb(tmp_path / "two_rooms.glb", rooms=2)
    scene = load_scene("two_rooms.glb", TINY, scenes_dir=tmp_path, floor_y=0.0)
    start, goal = np.array([1.5, 0.0, 1.5]), np.array([4.5, 0.0, 1.5])  # centres of rooms 0 and 1
    assert scene.navgrid.island_of(start) > 0 and scene.navgrid.island_of(goal) > 0
    assert scene.navgrid.island_of(start) != scene.navgrid.island_of(goal)
    ep = _episode(start, goal, scene_id="two_rooms.glb", episode_id="split-7")
    with pytest.raises(EpisodeError, match="island") as err:
        check_episode(ep, scene)
    assert "'split-7'" in str(err.value)

    path = write_json_gz(tmp_path / "two.json.gz", {"episodes": [
        habitat_episode("split-7", "two_rooms.glb", start, goal, geodesic=3.0)]})
    env = PointNavEnv(TINY, load_episodes(path), scenes_dir=tmp_path, sensors=False, source=str(path))
    with pytest.raises(EpisodeError, match="island") as err:
        env.reset(seed=0)
    assert str(path) in str(err.value) and "'split-7'" in str(err.value)


def test_reset_rejects_an_episode_off_the_navigable_area_naming_file_and_episode(tmp_path, house_scene):
    inside = house_scene.navgrid.sample_navigable(np.random.default_rng(2))
    path = write_json_gz(tmp_path / "off.json.gz", {"episodes": [
        habitat_episode("far-away", HOUSE, [40.0, 0.0, 40.0], inside, geodesic=3.0)]})
    env = PointNavEnv(TINY, load_episodes(path), sensors=False, source=str(path))
    with pytest.raises(EpisodeError, match="navigable") as err:
        env.reset(seed=0)
    assert str(path) in str(err.value) and "'far-away'" in str(err.value)


def test_episodes_for_a_missing_scene_raise_a_mapless_error_naming_the_scene_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = write_json_gz(tmp_path / "ghost.json.gz", {"episodes": [
        habitat_episode("g0", "scenes/ghost.glb", [1.0, 0.0, 1.0], [3.0, 0.0, 1.0], geodesic=2.0)]})
    episodes = load_episodes(path)  # the file itself is well formed
    with pytest.raises(MaplessError) as err:  # before any episode: the env checks its scene files upfront
        PointNavEnv(TINY, episodes, scenes_dir=tmp_path, sensors=False, source=str(path))
    assert "ghost.glb" in str(err.value) and str(path) in str(err.value)


# ------------------------------------------------------------------------- reading only what is needed
def test_a_limit_reads_the_first_episodes_and_stops_before_later_damage(tmp_path, val_episodes):
    good = ", ".join(json.dumps(e.to_habitat()) for e in val_episodes[:3])
    path = tmp_path / "damaged.json.gz"
    path.write_bytes(gzip.compress(('{"episodes": [' + good + ', {"episode_id": oops').encode()))
    assert load_episodes(path, limit=3) == val_episodes[:3]
    with pytest.raises(EpisodeError, match="not valid JSON") as err:
        load_episodes(path)  # read to the end, the damage is found
    assert str(path) in str(err.value)


def test_a_limit_gives_the_head_of_the_whole_file_across_content_files(tmp_path, val_episodes):
    full = tmp_path / "full.json.gz"
    save_episodes(val_episodes, full)
    for n in (1, 5, len(val_episodes), len(val_episodes) + 10):
        assert load_episodes(full, limit=n) == val_episodes[:n]
    split = write_json_gz(tmp_path / "val_mini" / "val_mini.json.gz", {"episodes": []})
    for k in range(2):
        write_json_gz(tmp_path / "val_mini" / "content" / f"s{k}.json.gz",
                      {"episodes": [e.to_habitat() for e in val_episodes[7 * k: 7 * k + 7]]})
    assert load_episodes(split, limit=9) == val_episodes[:9]
    with pytest.raises(EpisodeError, match="at least 1"):
        load_episodes(full, limit=0)


@pytest.mark.parametrize("text", ['{"episodes": [1, 2', '{"episodes": [{"a": 1} {"b": 2}]}', '{"episodes": []} []',
                                  '{"episodes": [{"episode_id": "x", "scene_id": "a\nb"}]}', "", "{'episodes': []}"])
def test_malformed_json_gives_json_loads_own_error(tmp_path, text):
    path = tmp_path / "bad.json.gz"
    path.write_bytes(gzip.compress(text.encode()))
    with pytest.raises(json.JSONDecodeError) as expected:
        json.loads(text)
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    assert str(err.value) == f"{path}: not valid JSON ({expected.value})"


# ------------------------------------------------------------------ scene ids outside the scenes folder
@pytest.mark.parametrize(("scene_id", "why"), [("/data/scenes/house.glb", "absolute"),
                                               ("../elsewhere/house.glb", "'..'"),
                                               ("scenes/../../house.glb", "'..'")])
def test_a_scene_id_outside_the_scenes_folder_is_refused_unless_allowed(tmp_path, scene_id, why):
    path = write_json_gz(tmp_path / "out.json.gz", {"episodes": [
        habitat_episode("in-0", "scenes/house.glb", [1.0, 0.0, 1.0], [2.0, 0.0, 1.0], geodesic=1.0),
        habitat_episode("out-1", scene_id, [1.0, 0.0, 1.0], [2.0, 0.0, 1.0], geodesic=1.0)]})
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    msg = str(err.value)
    assert str(path) in msg and "'out-1'" in msg and repr(scene_id) in msg and why in msg
    assert "--allow-outside-scenes-dir" in msg
    assert [e.scene_id for e in load_episodes(path, allow_outside_scenes_dir=True)] == ["scenes/house.glb", scene_id]
    assert len(load_episodes(path, limit=1)) == 1  # the episodes before it are not refused


def test_relative_scene_ids_inside_the_folder_and_procedural_ids_are_read(tmp_path):
    ids = ["house.glb", "gibson/Pablo.glb", "a/../b/house.glb", "./house.glb", HOUSE]
    path = write_json_gz(tmp_path / "in.json.gz", {"episodes": [
        habitat_episode(str(i), sid, [1.0, 0.0, 1.0], [2.0, 0.0, 1.0], geodesic=1.0) for i, sid in enumerate(ids)]})
    assert [e.scene_id for e in load_episodes(path)] == ids


# ---------------------------------------------------------------------------------- start rotations
def _with_rotation(good_episode: Episode, rotations: list[list[float]]) -> list[dict]:
    return [{**good_episode.to_habitat(), "episode_id": f"rot-{i}", "start_rotation": q}
            for i, q in enumerate(rotations)]


def test_a_non_unit_start_rotation_is_normalised_with_one_warning_naming_file_and_episode(tmp_path, good_episode):
    yaw = 0.7
    unit = [0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)]
    path = write_json_gz(tmp_path / "norm.json.gz", {"episodes": _with_rotation(good_episode, [
        unit, [2 * v for v in unit], [1.0000001 * v for v in unit], [0.5 * v for v in unit]])})
    with pytest.warns(UserWarning) as record:
        episodes = load_episodes(path)
    assert len(record) == 1
    msg = str(record[0].message)
    assert str(path) in msg and "'rot-1'" in msg and "2 episode(s)" in msg and "norm 2" in msg
    for ep in episodes:
        assert math.sqrt(sum(v * v for v in ep.start_rotation)) == pytest.approx(1.0, abs=1e-6)
        assert ep.start_yaw == pytest.approx(yaw)
    assert episodes[0].start_rotation == tuple(unit)  # within the tolerance: kept exactly as written


def test_unit_rotations_within_the_tolerance_give_no_warning(tmp_path, good_episode, recwarn):
    tilt = 1e-5  # float noise: a rotation about x by 1e-5 rad composed with a yaw
    q = [math.sin(tilt / 2) * math.cos(0.35), math.sin(0.35), 0.0, math.cos(0.35)]
    path = write_json_gz(tmp_path / "ok.json.gz", {"episodes": _with_rotation(good_episode, [q])})
    assert len(load_episodes(path)) == 1
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


@pytest.mark.parametrize("rotation", [[math.sin(0.1), 0.0, 0.0, math.cos(0.1)],  # 11.5 deg about x
                                      [0.0, 0.0, 1.0, 0.0],  # upside down
                                      [0.01, 0.7, 0.01, 0.7]])  # yaw with a 1.6 deg tilt
def test_a_start_rotation_that_is_not_about_y_is_refused_naming_file_and_episode(tmp_path, good_episode, rotation):
    path = write_json_gz(tmp_path / "tilt.json.gz", {"episodes": _with_rotation(good_episode, [rotation])})
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    msg = str(err.value)
    assert str(path) in msg and "'rot-0'" in msg and "start_rotation" in msg and "yaw-only" in msg
