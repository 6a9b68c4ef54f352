"""CLI smoke tests on TINY through ``mapless.cli.main``: every subcommand runs and writes what it says, and bad
input ends with exit status 2 and one ``mapless: error:`` line naming the file, leaving earlier outputs intact."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import trimesh

from mapless import __version__
from mapless.cli import _taken, apply_overrides, build_parser, main
from mapless.config import TINY
from mapless.eval.figures import describe_map_key, gif_map_key
from mapless.eval.runner import METRICS

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EPISODE_KEYS = {"success", "spl", "soft_spl", "distance_to_goal", "geodesic_distance", "path_length", "steps",
                "collisions"}


def strict_json(text: str):
    """Parse JSON, rejecting the NaN / Infinity extensions Python would otherwise accept."""
    def reject(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def assert_one_error_line(capsys, *names: str) -> str:
    """stderr holds exactly one line, 'mapless: error: ...' naming every string in ``names``; returns it."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("mapless: error:"), line
    assert "Traceback" not in err
    for name in names:
        assert name in line, (name, line)
    return line


def write_vertical_quad(path: Path) -> Path:
    """A single 2 m x 2 m wall (the x-y plane, y up): triangles, but nothing to walk on."""
    quad = trimesh.Trimesh(vertices=[[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], faces=[[0, 1, 2], [0, 2, 3]],
                           process=False)
    quad.export(str(path))
    return path


@pytest.fixture(scope="module")
def episodes_file(tmp_path_factory) -> Path:
    """Three generated TINY test-split episodes, written by ``episodes generate``."""
    path = tmp_path_factory.mktemp("eps") / "e.json.gz"
    assert main(["episodes", "generate", "--preset", "tiny", "--count", "3", "--out", str(path)]) == 0
    return path


# -------------------------------------------------------------------------------------------- smoke tests
def test_eval_planner_writes_result_json_and_figures(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes", "2", "--json", str(out)]) == 0
    result = strict_json(out.read_text())
    assert not list(tmp_path.glob(".mapless-tmp-*"))
    assert result["agent"] == "planner" and result["preset"] == "tiny" and result["num_episodes"] == 2
    assert "seed" in result and "config" in result and "versions" in result
    assert set(result["aggregate"]) == set(METRICS) == EPISODE_KEYS
    for name, agg in result["aggregate"].items():
        assert {"mean", "ci95_low", "ci95_high", "n"} <= set(agg), name
        assert agg["n"] == 2 and agg["ci95_low"] <= agg["mean"] <= agg["ci95_high"]
    assert len(result["episodes"]) == 2
    for ep in result["episodes"]:
        assert EPISODE_KEYS <= set(ep)
        assert ep["success"] == 1.0  # the planner on TINY (see test_oracles)
    assert result["figures"]
    for fig in result["figures"]:
        assert Path(fig).read_bytes()[:8] == PNG_MAGIC
    assert any(Path(f).name == "success_vs_distance.png" for f in result["figures"])
    err = capsys.readouterr().err
    assert "planner on 2 episodes" in err  # the human summary goes to stderr
    assert ("mapless eval: ran 2 episodes of procedural apartment test: the first 2 in seed order, 10 per house, so 1 "
            "house (procedural/apartment/1100000), 2 of its 10\n") in err
    assert f"mapless eval: wrote the result JSON {out}; 3 figures in {tmp_path / 'r_figures'}\n" in err


def test_eval_json_to_stdout_is_one_object(capsys):
    assert main(["eval", "--agent", "oracle", "--preset", "tiny", "--episodes", "1"]) == 0
    captured = capsys.readouterr()
    result = strict_json(captured.out)  # one object and nothing else on stdout
    assert result["agent"] == "oracle" and result["num_episodes"] == 1
    assert EPISODE_KEYS <= set(result["episodes"][0])
    assert "mapless eval: printed the result JSON on stdout; figures skipped (" in captured.err


def test_eval_says_which_episodes_and_houses_it_takes():
    """``--episodes N`` takes the split's first N, 10 per house: ``--episodes 20`` is two houses, not twenty."""
    args = build_parser().parse_args(["eval", "--agent", "planner", "--episodes", "25"])
    episodes = [SimpleNamespace(scene_id=f"house-{i // 10}") for i in range(25)]
    line = _taken(episodes, "procedural apartment test", args, 10)
    assert line == ("25 episodes of procedural apartment test: the first 25 in seed order, 10 per house, so 3 houses "
                    "(house-0 ... house-2), the last with 5")
    assert _taken(episodes[:20], "procedural apartment test", args, 10).endswith("so 2 houses (house-0 ... house-1)")
    help_text = build_parser().commands["eval"][0].format_help()
    assert "first N in seed order, 10 per house, so ceil(N/10)" in " ".join(help_text.split())
    assert "default: 200, the first 20 houses" in " ".join(help_text.split())


@pytest.mark.parametrize("argv, suggestion", [
    (["eval", "--agent", "planner", "--max-steps", "5"], "; did you mean --max-episode-steps? (see 'mapless eval"),
    (["policy", "train", "--stage", "bc", "--out", "x", "--max-steps=5"], "--max-updates?"),
    (["eval", "--agent", "planner", "--max-stepz", "--seeed", "1"],
     "did you mean --max-episode-steps (for --max-stepz), --seed"),
])
def test_an_unrecognized_option_suggests_the_closest_of_its_command(argv, suggestion, capsys):
    assert main(argv) == 2
    line = assert_one_error_line(capsys, "unrecognized arguments: ", suggestion)
    assert line.startswith(f"mapless: error: {argv[0]}")


def test_an_unrecognized_word_gets_no_suggestion(capsys):
    assert main(["eval", "--agent", "planner", "extra"]) == 2
    assert "did you mean" not in assert_one_error_line(capsys, "unrecognized arguments: extra")


def test_scenes_show_writes_a_png_and_prints_json(tmp_path, capsys):
    out = tmp_path / "s.png"
    assert main(["scenes", "show", "procedural/apartment/1100000", "--preset", "tiny", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    info = strict_json(capsys.readouterr().out)
    assert info["scene"] == "procedural/apartment/1100000"
    assert info["triangles"] > 0 and info["navigable_m2"] > 1.0 and info["islands"] >= 1


def test_scenes_generate_then_show_the_exported_mesh(tmp_path, capsys):
    out_dir = tmp_path / "scenes"
    out_dir.mkdir()
    assert main(["scenes", "generate", "--preset", "tiny", "--count", "1", "--out", str(out_dir)]) == 0
    written = strict_json(capsys.readouterr().out)["scenes"]
    assert len(written) == 1 and Path(written[0]).is_file()
    png = tmp_path / "mesh.png"
    assert main(["scenes", "show", written[0], "--preset", "tiny", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert strict_json(capsys.readouterr().out)["navigable_m2"] > 1.0


def test_scenes_generate_creates_its_output_folder(tmp_path, capsys):
    out_dir = tmp_path / "new" / "scenes"
    assert main(["scenes", "generate", "--preset", "tiny", "--count", "1", "--out", str(out_dir)]) == 0
    assert len(list(out_dir.glob("*.glb"))) == 1


def test_episodes_generate_then_eval_on_the_file(episodes_file, tmp_path, capsys):
    with gzip.open(episodes_file, "rt", encoding="utf-8") as f:
        ids = [e["episode_id"] for e in json.load(f)["episodes"]]
    assert len(ids) == 3
    out = tmp_path / "r.json"
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(episodes_file),
                 "--json", str(out)]) == 0
    result = strict_json(out.read_text())
    assert result["num_episodes"] == 3
    assert [e["episode_id"] for e in result["episodes"]] == ids
    assert result["episodes_source"] == str(episodes_file)
    assert f"mapless eval: ran 3 episodes of {episodes_file} (all; 1 scene)" in capsys.readouterr().err


def test_episodes_generate_prints_a_summary(tmp_path, capsys):
    out = tmp_path / "sub" / "e.json.gz"
    assert main(["episodes", "generate", "--preset", "tiny", "--count", "3", "--out", str(out)]) == 0
    info = strict_json(capsys.readouterr().out)
    assert info["episodes"] == 3 and info["file"] == str(out)
    assert 1.0 <= info["geodesic_min_m"] <= info["geodesic_mean_m"] <= info["geodesic_max_m"] <= 30.0


def test_episodes_generate_on_a_mesh_scene_then_eval(tmp_path, capsys):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    assert main(["scenes", "generate", "--preset", "tiny", "--count", "1", "--out", str(scenes)]) == 0
    glb = strict_json(capsys.readouterr().out)["scenes"][0]
    name = Path(glb).name
    eps = tmp_path / "mesh.json.gz"  # Habitat's layout: scene ids relative to the scenes folder
    assert main(["episodes", "generate", "--preset", "tiny", "--scene", name, "--scenes-dir", str(scenes),
                 "--count", "2", "--out", str(eps)]) == 0
    capsys.readouterr()
    out = tmp_path / "r.json"
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(eps),
                 "--scenes-dir", str(scenes), "--json", str(out)]) == 0
    result = strict_json(out.read_text())
    assert [e["scene_id"] for e in result["episodes"]] == [name, name]
    assert all(e["success"] == 1.0 for e in result["episodes"])


def test_an_absolute_scene_id_is_refused_unless_allowed(tmp_path, capsys):
    assert main(["scenes", "generate", "--preset", "tiny", "--count", "1", "--out", str(tmp_path)]) == 0
    glb = strict_json(capsys.readouterr().out)["scenes"][0]
    eps = tmp_path / "abs.json.gz"
    assert main(["episodes", "generate", "--preset", "tiny", "--scene", glb, "--count", "1", "--out", str(eps)]) == 0
    assert "--allow-outside-scenes-dir" in capsys.readouterr().err  # said when the file is written
    out = tmp_path / "r.json"
    args = ["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(eps), "--json", str(out)]
    assert main(args) == 2
    line = assert_one_error_line(capsys, str(eps), repr(glb), "episode '0'", "--allow-outside-scenes-dir")
    assert "absolute" in line and not out.exists()
    assert main([*args, "--allow-outside-scenes-dir"]) == 0
    assert strict_json(out.read_text())["episodes"][0]["success"] == 1.0


def test_demo_writes_result_and_figures(tmp_path, capsys):
    assert main(["demo", "--preset", "tiny", "--episodes", "1", "--out", str(tmp_path / "demo")]) == 0
    result = strict_json((tmp_path / "demo" / "result.json").read_text())
    assert result["num_episodes"] == 1 and result["agent"] == "planner" and result["preset"] == "tiny"
    assert EPISODE_KEYS <= set(result["episodes"][0])
    assert result["figures"] and all(Path(f).read_bytes()[:8] == PNG_MAGIC for f in result["figures"])
    assert all(Path(f).parent == tmp_path / "demo" / "figures" for f in result["figures"])
    assert (tmp_path / "demo" / "episode_000.gif").read_bytes()[:4] == b"GIF8"
    err = capsys.readouterr().err
    # The closing line's colours are the GIF's key; the planner has no estimate to show.
    assert f"(noisy RGB | depth | map: {describe_map_key(gif_map_key('planner'))})" in err
    assert "red goal and success circle" in err and "estimate" not in err.splitlines()[-1]


@pytest.mark.slow
def test_demo_runs_the_vo_agent_with_given_checkpoints(tmp_path, capsys):
    out = tmp_path / "bc"
    assert main(["policy", "train", "--preset", "tiny", "--stage", "bc", "--out", str(out), "--max-updates", "1",
                 "--episodes-file", str(tmp_path / "train.json.gz")]) == 0
    vo = _untrained_vo_checkpoint(tmp_path / "vo.pt")
    assert main(["demo", "--preset", "tiny", "--episodes", "1", "--out", str(tmp_path / "demo"),
                 "--vo-checkpoint", str(vo), "--policy-checkpoint", str(out / "last.pt"),
                 "--max-episode-steps", "40"]) == 0  # an untrained policy would walk the task's 500 steps
    result = strict_json((tmp_path / "demo" / "result.json").read_text())
    assert result["episodes"][0]["steps"] <= 40 and result["config"]["task"]["max_episode_steps"] == 40
    assert result["agent"] == "vo-fused-tta" and "localization_error_m" in result["episodes"][0]  # demo: fused
    assert result["odometry"] == {"kind": "fused", "tta": True, "calibration": "fit", "beyond_paper": True}
    from PIL import Image

    gif = Image.open(tmp_path / "demo" / "episode_000.gif")
    assert gif.size[0] > 2 * 64  # RGB | depth | map panels
    capsys.readouterr()
    assert main(["demo", "--preset", "tiny", "--vo-checkpoint", str(vo)]) == 2
    assert_one_error_line(capsys, "--policy-checkpoint")


# -------------------------------------------------------------------------------------------- bad input
def test_missing_mesh_is_one_error_line(tmp_path, capsys):
    path = tmp_path / "missing.glb"
    assert main(["scenes", "show", str(path), "--preset", "tiny", "--out", str(tmp_path / "s.png")]) == 2
    assert_one_error_line(capsys, str(path))
    assert not (tmp_path / "s.png").exists()


def test_garbage_glb_is_one_error_line(tmp_path, capsys):
    path = tmp_path / "garbage.glb"
    path.write_bytes(bytes(range(256)) * 4)
    assert main(["scenes", "show", str(path), "--preset", "tiny", "--out", str(tmp_path / "s.png")]) == 2
    assert_one_error_line(capsys, str(path))


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_mesh_without_walkable_floor_is_one_error_line(tmp_path, capsys, suffix):
    path = write_vertical_quad(tmp_path / f"wall{suffix}")
    assert main(["scenes", "show", str(path), "--preset", "tiny", "--out", str(tmp_path / "s.png")]) == 2
    line = assert_one_error_line(capsys, str(path))
    assert "floor" in line


def test_episodes_generate_on_a_floorless_mesh_keeps_the_existing_file(tmp_path, episodes_file, capsys):
    wall = write_vertical_quad(tmp_path / "wall.ply")
    out = tmp_path / "e.json.gz"
    out.write_bytes(episodes_file.read_bytes())
    before = out.read_bytes()
    assert main(["episodes", "generate", "--preset", "tiny", "--scene", str(wall), "--count", "2",
                 "--out", str(out)]) == 2
    assert_one_error_line(capsys, str(wall))
    assert out.read_bytes() == before


@pytest.mark.parametrize("kind", ["not-gzip", "not-json", "no-episodes", "no-goals", "short-vector"])
def test_malformed_episodes_file_is_one_error_line(tmp_path, episodes_file, capsys, kind):
    path = tmp_path / "bad.json.gz"
    with gzip.open(episodes_file, "rt", encoding="utf-8") as f:
        good = json.load(f)["episodes"][0]
    if kind == "not-gzip":
        path.write_text('{"episodes": []}')
    elif kind == "not-json":
        path.write_bytes(gzip.compress(b"{episodes: oops"))
    elif kind == "no-episodes":
        path.write_bytes(gzip.compress(json.dumps({"data": [good]}).encode()))
    elif kind == "no-goals":
        path.write_bytes(gzip.compress(json.dumps({"episodes": [{k: v for k, v in good.items() if k != "goals"}]})
                                       .encode()))
    else:
        path.write_bytes(gzip.compress(json.dumps({"episodes": [{**good, "start_position": [1.0, 2.0]}]}).encode()))
    out = tmp_path / "r.json"
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(path),
                 "--json", str(out)]) == 2
    assert_one_error_line(capsys, str(path))
    assert not out.exists()


def test_a_missing_scene_late_in_the_episodes_file_fails_before_any_episode_runs(tmp_path, episodes_file, capsys,
                                                                                 monkeypatch):
    from mapless.eval import runner

    with gzip.open(episodes_file, "rt", encoding="utf-8") as f:
        episodes = json.load(f)["episodes"]
    missing = {**episodes[0], "episode_id": "late", "scene_id": "data/scene_datasets/gibson/Nowhere.glb"}
    path = tmp_path / "late.json.gz"
    path.write_bytes(gzip.compress(json.dumps({"episodes": [*episodes, missing]}).encode()))
    ran = []
    original = runner.run_episode
    monkeypatch.setattr(runner, "run_episode", lambda *a, **k: ran.append(1) or original(*a, **k))
    out = tmp_path / "r.json"
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(path), "--json",
                 str(out)]) == 2
    assert_one_error_line(capsys, str(path), "Nowhere.glb", "no such scene file")
    assert ran == [] and not out.exists()


def test_unknown_preset_is_one_error_line(capsys):
    assert main(["eval", "--agent", "planner", "--preset", "huge", "--episodes", "1"]) == 2
    line = assert_one_error_line(capsys, "'huge'")
    assert "tiny" in line  # names the known presets


def test_episodes_generate_with_zero_count_is_one_error_line(tmp_path, capsys):
    out = tmp_path / "e.json.gz"
    assert main(["episodes", "generate", "--preset", "tiny", "--count", "0", "--out", str(out)]) == 2
    assert_one_error_line(capsys)
    assert not out.exists()


def test_eval_with_a_negative_episode_count_is_rejected(episodes_file, capsys):
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(episodes_file),
                 "--episodes", "-1"]) == 2


# ---------------------------------------------------------------------------------- nothing written is lost
def _file_with_missing_second_scene(episodes_file: Path, path: Path) -> Path:
    """Episode 0 of ``episodes_file`` followed by one whose scene file does not exist: eval fails mid-run."""
    with gzip.open(episodes_file, "rt", encoding="utf-8") as f:
        eps = json.load(f)["episodes"]
    ghost = {**eps[1], "episode_id": "ghost", "scene_id": "scenes/ghost.glb"}
    path.write_bytes(gzip.compress(json.dumps({"episodes": [eps[0], ghost]}).encode()))
    return path


def test_an_eval_with_workers_that_fails_mid_run_is_one_error_line(tmp_path, episodes_file, capsys):
    bad = _file_with_missing_second_scene(episodes_file, tmp_path / "mid.json.gz")
    out = tmp_path / "r.json"
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(bad), "--workers", "2",
                 "--json", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].startswith("mapless: error:") and "ghost.glb" in err
    assert "Traceback" not in err and not out.exists()


def test_eval_with_workers_writes_the_one_process_result(tmp_path, episodes_file, capsys):
    results = []
    for workers in ("1", "2"):
        out = tmp_path / f"r{workers}.json"
        assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(episodes_file),
                     "--workers", workers, "--json", str(out)]) == 0
        results.append(strict_json(out.read_text()))
    assert results[1]["episodes"] == results[0]["episodes"] and results[1]["num_episodes"] == 3
    assert sorted(p.name for p in (tmp_path / "r2_figures").iterdir()) == \
        sorted(p.name for p in (tmp_path / "r1_figures").iterdir())


def test_failed_eval_leaves_an_existing_result_json_untouched(tmp_path, episodes_file, capsys):
    out = tmp_path / "r.json"
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(episodes_file),
                 "--json", str(out)]) == 0
    before = out.read_bytes()
    capsys.readouterr()
    bad = _file_with_missing_second_scene(episodes_file, tmp_path / "mid.json.gz")
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(bad),
                 "--json", str(out), "--seed", "5"]) == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]  # after the progress bar of the episode that did run
    assert last.startswith("mapless: error:") and "ghost.glb" in last and "Traceback" not in err
    assert out.read_bytes() == before
    assert not list(tmp_path.glob(".mapless-tmp-*"))
    assert strict_json(out.read_text())["num_episodes"] == 3


def test_failed_eval_leaves_the_previous_figures_untouched(tmp_path, episodes_file, capsys):
    out = tmp_path / "r.json"
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(episodes_file),
                 "--json", str(out)]) == 0
    figures = {Path(f): Path(f).read_bytes() for f in strict_json(out.read_text())["figures"]}
    bad = _file_with_missing_second_scene(episodes_file, tmp_path / "mid.json.gz")
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(bad),
                 "--json", str(out), "--seed", "5"]) == 2
    for path, data in figures.items():
        assert path.read_bytes() == data, path.name


@pytest.mark.slow
def test_policy_train_export_then_eval_gt_policy(tmp_path, capsys):
    episodes = tmp_path / "train.json.gz"
    out = tmp_path / "bc"
    assert main(["policy", "train", "--preset", "tiny", "--stage", "bc", "--out", str(out),
                 "--episodes-file", str(episodes)]) == 0
    summary = strict_json(capsys.readouterr().out)
    assert summary["finished"] and summary["stage"] == "bc" and episodes.exists()
    assert main(["policy", "export", str(out / "last.pt"), str(tmp_path / "ship.pt")]) == 0
    capsys.readouterr()
    result_path = tmp_path / "gt.json"
    assert main(["eval", "--preset", "tiny", "--agent", "gt-policy", "--checkpoint", str(tmp_path / "ship.pt"),
                 "--episodes", "2", "--json", str(result_path)]) == 0
    result = strict_json(result_path.read_text())
    assert result["agent"] == "gt-policy" and result["num_episodes"] == 2
    assert set(result["aggregate"]) == set(METRICS) | {"localization_error_m"}


def test_gt_policy_needs_a_valid_checkpoint_of_the_same_preset(tmp_path, capsys):
    assert main(["eval", "--preset", "tiny", "--agent", "gt-policy", "--episodes", "1"]) == 2
    assert_one_error_line(capsys, "--policy-checkpoint")
    bad = tmp_path / "policy.pt"
    bad.write_bytes(b"\x00" * 10)
    assert main(["eval", "--preset", "tiny", "--agent", "gt-policy", "--checkpoint", str(bad), "--episodes", "1"]) == 2
    assert_one_error_line(capsys, str(bad))


def test_policy_train_refuses_another_networks_checkpoint_before_generating_episodes(tmp_path, capsys):
    import torch

    from mapless.policy.model import CHECKPOINT_FORMAT, build_policy

    out = tmp_path / "ppo"
    out.mkdir()
    torch.save({"format": CHECKPOINT_FORMAT, "model": build_policy(TINY).state_dict(), "optimizer": {},
                "config": TINY.to_dict(), "stage": "ppo", "update": 3, "env_steps": 96, "rng": [], "world_size": 1},
               out / "last.pt")
    before = (out / "last.pt").read_bytes()
    episodes = tmp_path / "train.json.gz"
    assert main(["policy", "train", "--preset", "cpu", "--stage", "ppo", "--out", str(out),
                 "--episodes-file", str(episodes)]) == 2
    assert_one_error_line(capsys, str(out / "last.pt"), "another configuration", "name: 'tiny' in the checkpoint",
                          "policy.hidden_size: 32 in the checkpoint, 256 now", "more")
    assert not episodes.exists()  # refused before the 10,000 training episodes were generated
    assert (out / "last.pt").read_bytes() == before


@pytest.mark.slow
def test_policy_train_refuses_a_checkpoint_of_another_preset(tmp_path, capsys):
    out = tmp_path / "bc"
    episodes = tmp_path / "train.json.gz"
    assert main(["policy", "train", "--preset", "tiny", "--stage", "bc", "--out", str(out), "--max-updates", "1",
                 "--episodes-file", str(episodes)]) == 0
    capsys.readouterr()
    before = (out / "last.pt").read_bytes()
    assert main(["policy", "train", "--preset", "cpu", "--stage", "bc", "--out", str(out),
                 "--episodes-file", str(episodes)]) == 2
    assert_one_error_line(capsys, str(out / "last.pt"), "another configuration")
    assert (out / "last.pt").read_bytes() == before


def _untrained_vo_checkpoint(path: Path) -> Path:
    import torch

    from mapless.vo.model import CHECKPOINT_FORMAT, VOModel

    state = {"format": CHECKPOINT_FORMAT, "model": VOModel(TINY.vo).state_dict(), "optimizer": {},
             "config": TINY.to_dict(), "epoch": 0, "batches_done": 0, "step": 0, "best_val_loss": float("inf"),
             "rng": []}
    torch.save(state, path)
    return path


@pytest.mark.slow
def test_eval_vo_agent_reports_localization_error_and_gt_has_none(tmp_path, capsys):
    out = tmp_path / "bc"
    assert main(["policy", "train", "--preset", "tiny", "--stage", "bc", "--out", str(out), "--max-updates", "1",
                 "--episodes-file", str(tmp_path / "train.json.gz")]) == 0
    vo = _untrained_vo_checkpoint(tmp_path / "vo.pt")
    capsys.readouterr()
    for agent, extra, name in (("gt-policy", [], "gt-policy"),
                               ("vo", ["--vo-checkpoint", str(vo), "--tta", "--odometry", "learned"], "vo-tta"),
                               ("vo", ["--vo-checkpoint", str(vo), "--tta"], "vo-fused-tta")):
        path = tmp_path / f"{name}.json"
        assert main(["eval", "--preset", "tiny", "--agent", agent, "--policy-checkpoint", str(out / "last.pt"),
                     *extra, "--episodes", "2", "--json", str(path), "--max-episode-steps", "60"]) == 0
        result = strict_json(path.read_text())
        assert max(e["steps"] for e in result["episodes"]) <= 60
        errors = [e["localization_error_m"] for e in result["episodes"]]
        assert "localization_error_m" in result["aggregate"]
        if agent == "gt-policy":
            assert max(errors) < 1e-5  # true egomotion: the estimate is the trajectory
        else:
            assert result["agent"] == name and result["checkpoints"]["vo"] == str(vo)
            assert result["odometry"]["beyond_paper"] == (name != "vo-tta")
    capsys.readouterr()
    assert main(["eval", "--preset", "tiny", "--agent", "vo", "--odometry", "learned", "--policy-checkpoint",
                 str(out / "last.pt"), "--episodes", "1"]) == 2
    assert_one_error_line(capsys, "--vo-checkpoint")
    assert main(["eval", "--preset", "cpu", "--agent", "vo", "--policy-checkpoint", str(out / "last.pt"),
                 "--vo-checkpoint", str(vo), "--episodes", "1"]) == 2
    assert_one_error_line(capsys, str(out / "last.pt"), "tiny")


def test_policy_train_with_an_invalid_beta_is_one_error_line(tmp_path, capsys):
    assert main(["policy", "train", "--preset", "tiny", "--stage", "dagger", "--out", str(tmp_path / "d"),
                 "--beta-start", "1.5"]) == 2
    assert_one_error_line(capsys, "beta")
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_vo_train_lr_override_is_recorded_and_a_bad_lr_is_refused(tmp_path, capsys):
    from mapless.vo.model import read_vo_checkpoint as read_checkpoint

    data = tmp_path / "pairs"
    assert main(["vo", "collect", "--preset", "tiny", "--split", "train", "--pairs", "8", "--workers", "0",
                 "--out", str(data)]) == 0
    assert main(["vo", "collect", "--preset", "tiny", "--split", "val", "--pairs", "4", "--workers", "0",
                 "--out", str(data)]) == 0
    capsys.readouterr()
    out = tmp_path / "vo"
    assert main(["vo", "train", "--preset", "tiny", "--data", str(data), "--out", str(out), "--lr", "3e-4",
                 "--max-steps", "1"]) == 0
    assert read_checkpoint(out / "last.pt")["config"]["vo_train"]["lr"] == 3e-4
    # The resume lowers the rate (a step decay) and reads the shards with a spawned worker.
    assert main(["vo", "train", "--preset", "tiny", "--data", str(data), "--out", str(out), "--lr", "1e-4",
                 "--workers", "1", "--max-steps", "2"]) == 0
    resumed = read_checkpoint(out / "last.pt")
    assert resumed["step"] == 2 and resumed["config"]["vo_train"]["lr"] == 1e-4
    assert resumed["config"]["vo_train"]["num_workers"] == 1
    assert [g["lr"] for g in resumed["optimizer"]["param_groups"]] == [1e-4]
    capsys.readouterr()
    assert main(["vo", "train", "--preset", "tiny", "--data", str(data), "--out", str(out), "--lr", "0"]) == 2
    assert "--lr: must be a positive number" in assert_one_error_line(capsys, "--lr")
    assert main(["vo", "train", "--preset", "tiny", "--data", str(data), "--out", str(out), "--workers", "-1"]) == 2
    assert "--workers: must be >= 0, got -1" in assert_one_error_line(capsys, "--workers")
    # --train-pairs takes whole shards of the train split (this one has a single shard of 8 pairs).
    assert main(["vo", "train", "--preset", "tiny", "--data", str(data), "--out", str(tmp_path / "vo4"),
                 "--train-pairs", "4", "--max-steps", "1"]) == 2
    assert "take whole shards (8 pairs)" in assert_one_error_line(capsys, "manifest.json", "first 4 pairs")
    assert not (tmp_path / "vo4").exists()
    assert main(["vo", "train", "--preset", "tiny", "--online", "--out", str(tmp_path / "vo4"),
                 "--train-pairs", "8"]) == 2
    assert_one_error_line(capsys, "--train-pairs", "--online")


def test_vo_eval_on_another_house_family_needs_families(tmp_path, capsys):
    """A VO trained on apartments is evaluated on office pairs (Table 2 transfer) only when asked: without
    --families the data/config mismatch is one error line naming the manifest."""
    apartments, offices, out = tmp_path / "apartment", tmp_path / "office", tmp_path / "vo"
    for split, pairs in (("train", "8"), ("val", "4")):
        assert main(["vo", "collect", "--preset", "tiny", "--split", split, "--pairs", pairs, "--workers", "0",
                     "--out", str(apartments)]) == 0
    assert main(["vo", "collect", "--preset", "tiny", "--split", "val", "--pairs", "4", "--workers", "0",
                 "--families", "office", "--out", str(offices)]) == 0
    assert main(["vo", "train", "--preset", "tiny", "--data", str(apartments), "--out", str(out),
                 "--max-steps", "1"]) == 0
    capsys.readouterr()
    checkpoint = str(out / "last.pt")
    assert main(["vo", "eval", "--checkpoint", checkpoint, "--data", str(offices)]) == 2
    assert "families" in assert_one_error_line(capsys, "manifest.json")
    result_path = tmp_path / "transfer.json"
    assert main(["vo", "eval", "--checkpoint", checkpoint, "--data", str(offices), "--families", "office",
                 "--json", str(result_path)]) == 0
    result = json.loads(result_path.read_text())
    assert result["families"] == ["office"] and result["no_tta"]["forward"]["count"] + result["no_tta"]["left"][
        "count"] + result["no_tta"]["right"]["count"] == 4


def test_python_dash_m_mapless_runs_the_cli():
    ok = subprocess.run([sys.executable, "-m", "mapless", "--version"], capture_output=True, text=True, check=False)
    assert ok.returncode == 0 and ok.stdout.strip() == f"mapless {__version__}"
    bad = subprocess.run([sys.executable, "-m", "mapless", "eval", "--agent", "planner", "--seed", "-1"],
                         capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and bad.stderr.startswith("mapless: error: eval: ") and "--seed" in bad.stderr
    assert "Traceback" not in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_start_rotations_a_non_unit_one_is_one_warning_line_a_tilted_one_an_error(tmp_path, episodes_file, capsys):
    with gzip.open(episodes_file, "rt", encoding="utf-8") as f:
        good = json.load(f)["episodes"][0]
    out = tmp_path / "r.json"
    scaled = tmp_path / "scaled.json.gz"
    scaled.write_bytes(gzip.compress(json.dumps({"episodes": [
        {**good, "episode_id": "big-q", "start_rotation": [2 * v for v in good["start_rotation"]]}]}).encode()))
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(scaled),
                 "--json", str(out)]) == 0
    warned = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warned) == 1 and warned[0].startswith("mapless: warning: ") and str(scaled) in warned[0]
    assert "'big-q'" in warned[0] and "normalised" in warned[0]
    tilted = tmp_path / "tilted.json.gz"
    tilted.write_bytes(gzip.compress(json.dumps({"episodes": [
        {**good, "episode_id": "tilt-1", "start_rotation": [0.2, 0.0, 0.0, 0.98]}]}).encode()))
    assert main(["eval", "--agent", "planner", "--preset", "tiny", "--episodes-file", str(tilted),
                 "--json", str(out)]) == 2
    assert "yaw-only" in assert_one_error_line(capsys, str(tilted), "'tilt-1'", "start_rotation")


@pytest.mark.parametrize("sid, words", [
    ("procedural/offfice/1", ["unknown house family 'offfice'", "apartment, office"]),
    ("procedural/office/x", ["seed 'x' is not a non-negative integer"]),
    ("procedural/office", ["procedural/<family>/<seed>", "apartment, office"]),
])
def test_a_mistyped_procedural_scene_id_says_what_is_wrong(tmp_path, capsys, sid, words):
    assert main(["scenes", "show", sid, "--preset", "tiny", "--out", str(tmp_path / "s.png")]) == 2
    assert_one_error_line(capsys, sid, "not a scene file, nor a procedural house", *words)
    assert not (tmp_path / "s.png").exists()


def test_policy_train_flags_override_their_config_fields():
    args = build_parser().parse_args(["policy", "train", "--preset", "tiny", "--stage", "ppo", "--out", "x",
                                      "--entropy-coef", "0.002", "--lr", "5e-5", "--linear-lr-decay",
                                      "--num-envs", "4", "--envs-per-worker", "2"])
    tc = apply_overrides(TINY, args).policy_train
    assert (tc.entropy_coef, tc.lr, tc.linear_lr_decay, tc.num_envs, tc.envs_per_worker) == (0.002, 5e-5, True, 4, 2)
    assert apply_overrides(TINY, build_parser().parse_args(["policy", "train", "--stage", "ppo", "--out", "x"])) == TINY
