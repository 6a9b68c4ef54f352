"""Hostile or mistyped inputs end in one ``mapless: error: ...`` line and exit status 2 (a duplicate episode id in
a ``mapless: warning: ...`` line), never a traceback, a hang or a crash: JSON nested too deeply, integers too long
for Python, control characters in ids, values of the wrong JSON type, counts beyond what a split or the machine
can give, non-finite floats, and result files whose entries have the wrong types or whose aggregate disagrees
with their episodes."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from mapless.cli import MAX_PAIRS, MAX_THREADS, main
from mapless.config import TINY
from mapless.task.episodes import generate_split_episodes, save_episodes

HUGE = str(10**12)


def raw_episode(episode_id="ep-0", **fields) -> dict:
    """A well-formed Habitat PointNav episode (positions not checked against any scene at load time)."""
    episode = {"episode_id": episode_id, "scene_id": "procedural/apartment/1100000", "start_position": [1.0, 0.0, 1.0],
               "start_rotation": [0.0, 0.0, 0.0, 1.0], "info": {"geodesic_distance": 1.5},
               "goals": [{"position": [2.0, 0.0, 2.0], "radius": 0.2}]}
    return {**episode, **fields}


def write_gz(path: Path, text: str) -> Path:
    path.write_bytes(gzip.compress(text.encode("utf-8")))
    return path


def episodes_file(path: Path, episodes: list[dict]) -> Path:
    return write_gz(path, json.dumps({"episodes": episodes}))


def error_line(capsys) -> str:
    """The one stderr line, which must be 'mapless: error: ...' with no traceback."""
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("mapless: error: "), err
    assert "Traceback" not in err
    return lines[0]


def eval_file(path: Path, tmp_path: Path) -> int:
    return main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(path),
                 "--json", str(tmp_path / "result.json")])


def result_json(success: list[int], **fields) -> dict:
    """A planner result as 'mapless eval' writes it (tiny preset), with per-episode ``success`` values."""
    episodes = [{"episode_id": str(i), "success": s, "spl": 0.8 * s, "soft_spl": 0.5 + 0.4 * s,
                 "distance_to_goal": 0.1} for i, s in enumerate(success)]
    rate = sum(success) / len(success)
    return {"agent": "planner", "preset": "tiny", "seed": 0, "num_episodes": len(episodes), "episodes": episodes,
            "aggregate": {"success": {"mean": rate, "ci95_low": rate, "ci95_high": rate},
                          "spl": {"mean": 0.8 * rate, "ci95_low": 0.8 * rate, "ci95_high": 0.8 * rate},
                          "soft_spl": {"mean": 0.5, "ci95_low": 0.5, "ci95_high": 0.9}},
            "episodes_family": "apartment", "config": {"name": "tiny"}, **fields}


# ------------------------------------------------------------------------------------------------ cases
def test_deeply_nested_json_is_an_error_naming_the_file_for_every_reader(tmp_path, capsys):
    depth = 100_000
    nested = "[" * depth + "]" * depth
    path = write_gz(tmp_path / "deep.json.gz", '{"episodes": [' + json.dumps(raw_episode())[:-1]
                    + f', "extra": {nested}' + "}]}")
    assert eval_file(path, tmp_path) == 2
    assert f"{path}: not valid JSON (Nesting too deep" in error_line(capsys)
    assert main(["policy", "train", "--preset", "tiny", "--stage", "bc", "--out", str(tmp_path / "run"),
                 "--episodes-file", str(path)]) == 2
    assert f"{path}: not valid JSON (Nesting too deep" in error_line(capsys)
    result = tmp_path / "deep_result.json"
    result.write_text(json.dumps(result_json([1, 0]))[:-1] + f', "figures": {nested}' + "}")
    assert main(["report", str(result), "--out", str(tmp_path / "report")]) == 2
    assert f"{result}: not a valid result JSON (nested deeper than" in error_line(capsys)


def test_an_integer_of_5000_digits_names_the_file_and_the_episode(tmp_path, capsys):
    text = json.dumps({"episodes": [raw_episode("big-0", start_position=[0.0, 0.0, 0.0])]})
    path = write_gz(tmp_path / "big.json.gz", text.replace("[0.0, 0.0, 0.0]", "[" + "7" * 5000 + ", 0.0, 1.0]"))
    assert eval_file(path, tmp_path) == 2
    assert (f"{path}: episode 'big-0': 'start_position[0]' holds an integer of 5000 digits"
            in error_line(capsys))


def test_a_nul_byte_in_an_episode_id_is_refused_at_load_time(tmp_path, capsys):
    path = episodes_file(tmp_path / "nul.json.gz", [raw_episode("a\x00b")])
    assert eval_file(path, tmp_path) == 2
    assert f"{path}: episode 0: 'episode_id' 'a\\x00b' holds a control character (NUL)" in error_line(capsys)
    assert not (tmp_path / "result.json").exists()


def test_wrong_json_types_are_errors_and_duplicate_ids_a_warning(tmp_path, capsys):
    path = episodes_file(tmp_path / "str.json.gz", [raw_episode("s-1", start_position=["1", True, 0])])
    assert eval_file(path, tmp_path) == 2
    assert f"{path}: episode 's-1': 'start_position[0]' must be a number, got str '1'" in error_line(capsys)
    path = episodes_file(tmp_path / "bool.json.gz", [raw_episode("b-1", start_position=[1.0, True, 0])])
    assert eval_file(path, tmp_path) == 2
    assert f"{path}: episode 'b-1': 'start_position[1]' must be a number, got bool True" in error_line(capsys)
    path = episodes_file(tmp_path / "dict.json.gz", [raw_episode({"id": 3})])
    assert eval_file(path, tmp_path) == 2
    assert f"{path}: episode 0: 'episode_id' must be a string, got dict" in error_line(capsys)
    # Duplicate ids: kept, with one warning line naming the file and the id.
    episodes = generate_split_episodes("test", 2, TINY)
    path = tmp_path / "dup.json.gz"
    save_episodes(episodes, path)
    raw = json.loads(gzip.decompress(path.read_bytes()))
    for e in raw["episodes"]:
        e["episode_id"] = "same"
    episodes_file(path, raw["episodes"])
    assert main(["eval", "--agent", "oracle", "--preset", "tiny", "--episodes-file", str(path), "--max-episode-steps",
                 "3", "--json", str(tmp_path / "dup_result.json")]) == 0
    err = capsys.readouterr().err
    assert (f"mapless: warning: {path}: 1 episode(s) reuse an earlier episode's id (first: 'same', episodes 0 and 1)"
            in err) and "Traceback" not in err
    assert json.loads((tmp_path / "dup_result.json").read_text())["num_episodes"] == 2


def test_huge_counts_fail_upfront(tmp_path, capsys):
    out = str(tmp_path / "e.json.gz")
    cases = [
        (["eval", "--agent", "planner", "--preset", "tiny", "--episodes", HUGE],
         (f"asked for {HUGE} episodes of split 'test', which holds at most 1000000 (100000 houses of 10 episodes "
          "each, preset 'tiny')")),
        (["episodes", "generate", "--preset", "tiny", "--count", HUGE, "--out", out],
         f"asked for {HUGE} episodes of split 'test', which holds at most 1000000"),
        (["episodes", "generate", "--preset", "tiny", "--scene", "procedural/apartment/1100000", "--count", HUGE,
          "--out", out], f"procedural/apartment/1100000: asked for {HUGE} episodes in one scene; at most 100000"),
        (["demo", "--preset", "tiny", "--houses", HUGE, "--out", str(tmp_path / "demo")],
         f"argument --houses/--episodes: must be <= 100000 (the test split's houses), got {HUGE}"),
        (["vo", "eval", "--odometry", "geometric", "--drift-episodes", HUGE],
         f"argument --drift-episodes: must be <= 100000, got {HUGE}"),
        (["vo", "collect", "--preset", "tiny", "--pairs", HUGE, "--out", str(tmp_path / "pairs")],
         f"argument --pairs: must be <= {MAX_PAIRS}, got {HUGE}"),
        (["eval", "--agent", "planner", "--preset", "tiny", "--threads", "1000000"],
         f"argument --threads: must be <= {MAX_THREADS} (this machine's CPU count), got 1000000"),
        (["scenes", "generate", "--preset", "tiny", "--count", HUGE, "--out", str(tmp_path / "houses")],
         f"scenes generate: split 'test' has only 100000 scenes, asked for {HUGE}"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in error_line(capsys), argv
    assert not Path(out).exists() and not (tmp_path / "pairs").exists()


def test_more_envs_than_training_episodes_fails_before_any_env_starts(tmp_path, capsys):
    path = episodes_file(tmp_path / "twenty.json.gz", [raw_episode(f"t-{i}") for i in range(20)])
    run = tmp_path / "run"
    assert main(["policy", "train", "--preset", "tiny", "--stage", "bc", "--out", str(run), "--episodes-file",
                 str(path), "--num-envs", "21"]) == 2
    assert (f"{path}: 20 training episodes cannot feed 21 environments (--num-envs 21)"
            in error_line(capsys))
    assert not (run / "last.pt").exists()


def test_float_options_reject_nan_and_inf(tmp_path, capsys):
    train = ["policy", "train", "--preset", "tiny", "--stage", "ppo", "--out", str(tmp_path / "run")]
    for value, message in (("inf", "must be a finite number, got inf"), ("nan", "must be a finite number, got nan"),
                           ("1e30", "must be at most 1 (an Adam learning rate")):
        assert main([*train, "--lr", value]) == 2
        assert f"argument --lr: {message}" in error_line(capsys)
    others = [
        (["vo", "train", "--preset", "tiny", "--rotation-weight", "inf"], "--rotation-weight"),
        ([*train, "--beta-start", "nan"], "--beta-start"),
        ([*train, "--entropy-coef=-inf"], "--entropy-coef"),
        (["scenes", "show", "--preset", "tiny", "procedural/apartment/0", "--floor-y", "nan"], "--floor-y"),
    ]
    for argv, flag in others:
        assert main(argv) == 2, argv
        assert f"argument {flag}: must be a finite number" in error_line(capsys), argv
    assert not (tmp_path / "run").exists()


def test_report_refuses_entries_of_the_wrong_type_naming_the_file(tmp_path, capsys):
    path = tmp_path / "config_str.json"
    path.write_text(json.dumps({k: v for k, v in result_json([1, 1]).items() if k != "preset"} | {"config": "tiny"}))
    assert main(["report", str(path), "--out", str(tmp_path / "report")]) == 2
    assert f"{path}: 'config' must be an object, got str 'tiny'" in error_line(capsys)
    path = tmp_path / "seed_list.json"
    path.write_text(json.dumps(result_json([1, 1], seed=[0])))
    assert main(["report", str(path), "--out", str(tmp_path / "report")]) == 2
    assert f"{path}: 'seed' must be an integer, got list [0]" in error_line(capsys)
    vo = {"checkpoint": "vo.pt", "encoder": "tiny", "flip_p": "high", "families": ["apartment"]}
    path = tmp_path / "vo_flip.json"
    path.write_text(json.dumps(result_json([1, 1], agent="vo", vo=vo)))
    assert main(["report", str(path), "--out", str(tmp_path / "report")]) == 2
    assert f"{path}: 'vo.flip_p' must be a number, got str 'high'" in error_line(capsys)


def test_report_takes_mean_and_interval_from_the_same_episodes(tmp_path, capsys):
    # Edited: every episode failed, but the stored aggregate still says 50 % [9.5, 90.5].
    data = result_json([0] * 10)
    data["aggregate"]["success"] = {"mean": 0.5, "ci95_low": 0.095, "ci95_high": 0.905}
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    assert main(["report", str(path), "--out", str(tmp_path / "report"), "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["table1"]["rows"][0]
    assert row["success"]["mean"] == 0.0 and row["success"]["ci95_low"] == 0.0
    assert row["success"]["ci95_high"] == pytest.approx(0.2775, abs=1e-4)  # Wilson interval of 0 / 10
    table = (tmp_path / "report" / "table1.md").read_text()
    assert "| 0.0 [0.0, 27.8] |" in table and "9.5" not in table
