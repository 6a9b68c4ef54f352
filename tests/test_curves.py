"""Learning curves from policy training logs: every stage's curves are drawn in order, the final values are
reported, and a file that is not a training log is one clear error."""

from __future__ import annotations

import json

import pytest

from mapless.cli import main
from mapless.errors import MaplessError
from mapless.eval.curves import plot_learning_curves, read_updates


def _log(path, stage, steps, spl0):
    lines = [{"event": "start", "stage": stage}]
    lines += [{"event": "update", "stage": stage, "update": k + 1, "env_steps": s, "success": 0.5 + 0.01 * k,
               "spl": spl0 + 0.01 * k, "collisions": 10.0 - k} for k, s in enumerate(steps)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    return path


def test_two_stages_are_drawn_in_order_and_their_last_values_reported(tmp_path, capsys):
    bc = _log(tmp_path / "bc" / "log.jsonl", "bc", [384, 768, 1152], 0.2)
    ppo = _log(tmp_path / "ppo" / "log.jsonl", "ppo", [384, 768], 0.4)
    out = tmp_path / "curves.png"
    assert main(["policy", "curves", str(bc), str(ppo), "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [s["stage"] for s in summary["logs"]] == ["bc", "ppo"]
    assert summary["logs"][0]["spl"] == pytest.approx(0.22) and summary["logs"][1]["collisions"] == 9.0


def test_until_ends_the_last_log_where_the_shipped_checkpoint_was_taken(tmp_path):
    ppo = _log(tmp_path / "ppo" / "log.jsonl", "ppo", [384, 768, 1152, 1536], 0.4)
    summary = plot_learning_curves([ppo], tmp_path / "c.png", start_steps=1_000_000, until=800)
    assert summary["logs"][0]["env_steps"] == 768 and summary["logs"][0]["spl"] == pytest.approx(0.41)


def test_a_file_without_updates_or_with_a_bad_line_is_one_error_naming_it(tmp_path):
    empty = tmp_path / "empty.jsonl"
    empty.write_text(json.dumps({"event": "start"}) + "\n")
    with pytest.raises(MaplessError, match="empty.jsonl: no 'update' events"):
        read_updates(empty)
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"event": "update"}\nnot json\n')
    with pytest.raises(MaplessError, match="bad.jsonl: line 2 is not JSON"):
        plot_learning_curves([bad], tmp_path / "x.png")
