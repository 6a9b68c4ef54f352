"""Report tables from synthetic ``mapless eval`` result JSONs: seed grouping and intervals checked by hand, row
selection (in-domain, transfer, fine-tuned, preset majority), markdown / PNG output, directions, and bad files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from mapless.cli import main
from mapless.errors import MaplessError
from mapless.eval.report import (
    directions,
    load_results,
    t975,
    table1,
    table2,
    to_markdown,
    write_report,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def episodes(success_rate: float, spl: float, n: int = 50, loc_m: float | None = None) -> list[dict]:
    """n episodes whose success mean is exactly ``success_rate`` and whose SPL / SoftSPL are constant."""
    k = round(success_rate * n)
    out = []
    for i in range(n):
        e = {"episode_id": str(i), "scene_id": "procedural/apartment/1100003", "success": int(i < k), "spl": spl,
             "soft_spl": spl + 0.05}
        if loc_m is not None:
            e["localization_error_m"] = loc_m
        out.append(e)
    return out


def result(agent: str, success_rate: float, spl: float, *, family: str | None = "apartment", preset: str = "cpu",
           seed: int = 0, vo: dict | None = None, ci: tuple[float, float] = (0.0, 1.0)) -> dict:
    """A result dict shaped like ``mapless eval``'s, with a hand-set aggregate success interval ``ci``."""
    eps = episodes(success_rate, spl, loc_m=None if agent in ("planner", "oracle") else 0.3)
    r = {"agent": agent, "preset": preset, "seed": seed, "num_episodes": len(eps), "episodes": eps,
         "aggregate": {"success": {"mean": success_rate, "ci95_low": ci[0], "ci95_high": ci[1]},
                       "spl": {"mean": spl, "ci95_low": spl - 0.01, "ci95_high": spl + 0.01},
                       "soft_spl": {"mean": spl + 0.05, "ci95_low": spl + 0.04, "ci95_high": spl + 0.06}},
         "episodes_family": family}
    if vo is not None:
        base = {"checkpoint": f"vo_{seed}.pt", "encoder": "resnet18", "modalities": "rgbd", "embedding": "fc2",
                "fc_layers": 2, "flip_p": 0.5, "swap_p": 0.0, "tta": agent == "vo-tta", "train_pairs": 500_000,
                "families": ["apartment"], "init": None, "seed": seed, "step": 100}
        r["vo"] = {**base, **vo}
        r["policy"] = {"checkpoint": "policy.pt", "stage": "ppo", "env_steps": 1000, "encoder": "tiny", "seed": 0}
    return r


def write(tmp_path: Path, results: list[dict]) -> list[Path]:
    paths = []
    for i, r in enumerate(results):
        p = tmp_path / f"r{i:02d}_{r['agent']}.json"
        p.write_text(json.dumps(r))
        paths.append(p)
    return paths


def ablation() -> list[dict]:
    """Three seeds of a base VO variant, one seed each of +swap and of +tta, a planner reference, an oracle on
    the other family (skipped), a tiny-preset result (skipped), and a base-variant transfer / fine-tune set."""
    base = [result("vo", s, 0.70 + 0.01 * i, seed=i, vo={}) for i, s in enumerate((0.90, 0.92, 0.94))]
    swap = result("vo", 0.80, 0.65, seed=0, vo={"swap_p": 0.5, "checkpoint": "swap.pt"}, ci=(0.70, 0.88))
    tta = result("vo-tta", 0.96, 0.75, seed=0, vo={}, ci=(0.91, 0.99))
    planner = result("planner", 0.98, 0.84, ci=(0.95, 0.995))
    oracle_office = result("oracle", 1.0, 0.9, family="office")
    tiny = result("vo", 0.5, 0.4, preset="tiny", vo={})
    transfer = [result("vo", s, 0.6, seed=i, family="office", vo={}) for i, s in enumerate((0.70, 0.74))]
    fine = result("vo", 0.86, 0.66, family="office", vo={"families": ["office"], "init": "vo_0.pt",
                                                           "init_families": ["apartment"], "checkpoint": "ft.pt"})
    return base + [swap, tta, planner, oracle_office, tiny] + transfer + [fine]


def test_table1_groups_seeds_with_a_t_interval(tmp_path):
    t = table1(load_results(write(tmp_path, ablation())))
    labels = [d["label"] for d in t.data]
    assert labels == ["planner", "resnet18 2FC Flip 500k", "resnet18 2FC Flip TTA 500k",
                      "resnet18 2FC Flip Swap 500k"]  # reference first, then sorted by (.., flip, swap, tta)
    row = t.data[1]
    assert row["seeds"] == 3
    half = 4.302653 * 0.02 / math.sqrt(3)  # sd of (0.90, 0.92, 0.94) = 0.02; t(0.975, 2) = 4.303
    assert row["success"]["mean"] == pytest.approx(0.92)
    assert row["success"]["sd"] == pytest.approx(0.02)
    assert row["success"]["ci95_low"] == pytest.approx(0.92 - half, abs=1e-6)
    assert row["success"]["ci95_high"] == pytest.approx(0.92 + half, abs=1e-6)
    assert row["spl"]["mean"] == pytest.approx(0.71)
    assert t.rows[1][7:9] == ["3", f"92.0 [{100 * (0.92 - half):.1f}, {100 * (0.92 + half):.1f}]"]
    assert t.rows[1][11] == "0.30 [0.30, 0.30]"
    assert [row[0] for row in t.rows] == ["planner", "1", "2", "3"]
    # The out-of-domain, fine-tuned, other-family reference and other-preset results are named in the notes.
    notes = "\n".join(t.notes)
    for skipped, why in (("r06_oracle", "office"), ("r07_vo", "preset 'tiny'"), ("r08_vo", "out of domain"),
                         ("r09_vo", "out of domain"), ("r10_vo", "fine-tuned")):
        assert any(skipped in n and why in n for n in t.notes), (skipped, notes)


def test_single_seed_mean_and_interval_come_from_its_episodes(tmp_path):
    """One seed: the cell's mean and its 95 % interval both from the per-episode values (the stored aggregate
    of these fixtures says [0.70, 0.88]; an edited file once showed one source's mean in the other's interval)."""
    t = table1(load_results(write(tmp_path, ablation())))
    swap = next(d for d in t.data if d.get("swap") is True)
    assert swap["seeds"] == 1
    assert (swap["success"]["mean"], swap["success"]["ci95_low"], swap["success"]["ci95_high"]) == pytest.approx(
        (0.80, 0.6696, 0.8876), abs=1e-4)
    planner = t.rows[0]
    assert planner[:8] == ["planner", "—", "—", "—", "—", "—", "—", "1"]
    assert planner[8] == "98.0 [89.5, 99.6]"
    assert planner[11] == "—"  # no localization error without an estimate


def test_few_seeds_keep_rates_inside_0_1(tmp_path):
    results = [result("vo", s, 0.5, seed=i, vo={}) for i, s in enumerate((0.9, 1.0))]
    stat = table1(load_results(write(tmp_path, results))).data[0]["success"]
    assert stat["mean"] == pytest.approx(0.95) and stat["ci95_high"] == 1.0
    assert stat["ci95_low"] == pytest.approx(0.95 - 12.706205 * math.sqrt(0.005) / math.sqrt(2), abs=1e-5)


def test_t975_is_students_quantile():
    # Table values of t(0.975, df).
    for df, value in ((1, 12.706205), (2, 4.302653), (10, 2.228139), (30, 2.042272), (120, 1.979930)):
        assert t975(df) == pytest.approx(value, abs=1e-5), df
    with pytest.raises(ValueError, match="df >= 1"):
        t975(0)


def test_localization_error_interval_is_clipped_at_zero(tmp_path):
    # Two seeds of 0.05 m and 0.55 m: mean 0.3, sd 0.3536, half = 12.706 * 0.3536 / sqrt(2) = 3.18 m; the low end
    # would be -2.88 m.
    results = [result("vo", 0.9, 0.7, seed=i, vo={}) for i in range(2)]
    for r, loc in zip(results, (0.05, 0.55)):
        for e in r["episodes"]:
            e["localization_error_m"] = loc
    stat = table1(load_results(write(tmp_path, results))).data[0]["localization_error_m"]
    assert stat["mean"] == pytest.approx(0.3)
    assert stat["ci95_low"] == 0.0
    assert stat["ci95_high"] == pytest.approx(0.3 + 12.706205 * math.sqrt(0.125) / math.sqrt(2), abs=1e-4)


def test_single_seed_interval_from_an_old_result_is_clipped_to_the_range(tmp_path):
    # A result written before intervals were bounded: its aggregate localization interval goes below 0.
    r = result("vo", 0.9, 0.7, vo={})
    r["aggregate"]["localization_error_m"] = {"mean": 0.3, "ci95_low": -0.1, "ci95_high": 0.7}
    for e in r["episodes"]:  # no per-episode values: the stored aggregate is all there is
        e.pop("localization_error_m", None)
    stat = table1(load_results(write(tmp_path, [r]))).data[0]["localization_error_m"]
    assert (stat["ci95_low"], stat["ci95_high"]) == (0.0, 0.7)


def test_table2_groups_by_families_eval_and_fine_tuning(tmp_path):
    t = table2(load_results(write(tmp_path, ablation())))
    got = [(d["label"], d["fine_tuned"], d["seeds"]) for d in t.data]
    # Only the base variant has transfer results; its in-domain row comes first so the drop is visible.
    assert got == [("apartment → apartment", False, 3), ("apartment → office", False, 2),
                   ("apartment, fine-tuned on office → office", True, 1)]
    assert t.data[1]["success"]["mean"] == pytest.approx(0.72)
    assert t.data[2]["init"] == ["vo_0.pt"]
    assert [row[2] for row in t.rows] == ["", "", "✓"]
    assert any("r04_vo-tta" in n and "no transfer result" in n for n in t.notes)


def test_markdown_has_header_and_cells(tmp_path):
    t = table1(load_results(write(tmp_path, ablation())))
    md = to_markdown(t)
    assert "| Row | Encoder | Emb. | Flip | Swap | TTA | Pairs | Seeds | Success | SPL | SoftSPL | Loc. err (m) |" in md
    assert "| 1 | resnet18 | 2FC | ✓ |  |  | 500k | 3 | 92.0 [" in md
    assert "98.0 [89.5, 99.6]" in md
    assert md.startswith("## Table 1")


def test_directions_finds_exactly_the_one_attribute_pairs(tmp_path):
    results = load_results(write(tmp_path, ablation()))
    dirs = directions(results)
    # base vs +tta and base vs +swap differ in one attribute; +tta vs +swap differ in two.
    assert sorted((d["attribute"], d["from"], d["to"]) for d in dirs) == [("swap", "off", "on"),
                                                                          ("tta", "off", "on")]
    swap = next(d for d in dirs if d["attribute"] == "swap")
    assert swap["delta_success"] == pytest.approx(0.80 - 0.92)
    assert swap["delta_spl"] == pytest.approx(0.65 - 0.71)
    # base [0.870, 0.970] vs swap [0.70, 0.88] overlap; SPL base [0.660, 0.760] vs swap [0.64, 0.66] touch.
    assert swap["success_ci_overlap"] is True
    tta = next(d for d in dirs if d["attribute"] == "tta")
    assert tta["success_ci_overlap"] is True and tta["delta_success"] == pytest.approx(0.04)


def test_embedding_values_are_separate_rows(tmp_path):
    results = [result("vo", 0.7, 0.5, vo={"embedding": "fc1", "checkpoint": "a.pt"}),
               result("vo", 0.8, 0.6, vo={"embedding": "fc2", "checkpoint": "b.pt"}),
               result("vo", 0.6, 0.4, vo={"embedding": "fc2", "fc_layers": 1, "checkpoint": "c.pt"})]
    t = table1(load_results(write(tmp_path, results)))
    assert [(d["embedding"], d["seeds"]) for d in t.data] == [("fc1", 2), ("fc2", 1)]  # fc2 with 1 FC is fc1
    assert [d["attribute"] for d in directions(load_results(write(tmp_path, results)))] == ["embedding"]


def test_bad_files_name_the_file(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    with pytest.raises(MaplessError, match="broken.json"):
        load_results([bad])
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps({"agent": "vo", "episodes": []}))
    with pytest.raises(MaplessError, match=r"partial.json.*'aggregate'"):
        load_results([partial])
    with pytest.raises(MaplessError, match="missing.json"):
        load_results([tmp_path / "missing.json"])


def test_write_report_and_cli(tmp_path, capsys):
    paths = write(tmp_path, ablation())
    out = tmp_path / "report"
    assert main(["report", *map(str, paths), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"non-standard {c}"))
    for name in ("table1.md", "table2.md", "report.md"):
        assert (out / name).read_text().strip(), name
    for name in ("table1.png", "table2.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    assert not list(out.glob(".mapless-tmp-*"))
    report = (out / "report.md").read_text()
    assert "## Table 1" in report and "## Table 2" in report and "## Table 1 directions" in report
    assert summary["preset"] == "cpu" and summary["results"] == len(paths)
    assert summary["table1"]["rows"][1]["success"]["mean"] == pytest.approx(0.92)
    assert len(summary["directions"]) == 2
    assert write_report(paths[:1], tmp_path / "one")["table1"]["rows"][0]["seeds"] == 1


@pytest.mark.parametrize(
    ("patch", "problem"),
    [
        ({"agent": "vo-typo"}, "unknown agent 'vo-typo'"),
        ({"episodes": []}, "'episodes' is empty"),
        ({"episodes": [1, 2]}, "episode 0 is not an object"),
        ({"episodes": [{"success": "yes", "spl": 0.5, "soft_spl": 0.5}]}, "episode 0: 'success' must be a number"),
        ({"episodes": [{"success": 1, "spl": 1.5, "soft_spl": 0.5}]}, "episode 0: 'spl' must be a number in [0, 1]"),
        ({"episodes": [{"success": 1, "spl": 0.5}]}, "episode 0: 'soft_spl' must be a number"),
        ({"episodes": [{"success": 1, "spl": 0.5, "soft_spl": 0.5, "steps": "many"}]}, "'steps' must be a number"),
        ({"aggregate": {"success": 3}}, "aggregate 'success' must be an object"),
        ({"aggregate": {"spl": {"mean": "high"}}}, "aggregate 'spl': 'mean' must be a number"),
        ({"num_episodes": 7}, "'num_episodes' is 7 but 'episodes' holds 50"),
    ],
    ids=["agent", "no-episodes", "episode-not-object", "success-str", "spl-range", "soft-spl-missing", "steps-str",
         "aggregate-number", "aggregate-mean-str", "num-episodes"],
)
def test_report_fails_on_an_invalid_result_naming_it(tmp_path, capsys, patch, problem):
    good, bad = result("planner", 0.9, 0.8), {**result("planner", 0.7, 0.6, seed=1), **patch}
    paths = write(tmp_path, [good, bad])
    out = tmp_path / "report"
    assert main(["report", *map(str, paths), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mapless: error: ") and "Traceback" not in err[0]
    assert str(paths[1]) in err[0] and problem in err[0]
    assert not out.exists()  # nothing written from the valid one alone


def test_every_agent_has_a_row_and_a_file_no_table_takes_is_listed_with_its_reason(tmp_path, capsys):
    """The README's five rows: planner, GT policy, the paper's VO agent (its VO fine-tuned from a checkpoint of its
    own family), geometric and fused odometry; plus one result of another preset, which no table takes."""
    own_family = {"init": "vo_prev.pt", "init_families": ["apartment"]}
    rows = [result("planner", 0.99, 0.82), result("gt-policy", 0.99, 0.72),
            result("vo-tta", 0.73, 0.54, vo=own_family), result("vo-geometric", 0.57, 0.43),
            result("vo-fused-tta", 0.96, 0.70, vo={**own_family, "tta": True}),
            result("planner", 0.9, 0.8, preset="tiny")]
    paths = write(tmp_path, rows)
    assert main(["report", *map(str, paths), "--out", str(tmp_path / "r"), "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    placed = {f for t in ("table1", "table2", "beyond") for row in summary[t]["rows"] for f in row["files"]}
    assert placed == set(map(str, paths[:5]))
    assert [r["label"] for r in summary["table1"]["rows"]] == ["planner", "gt-policy", "resnet18 2FC Flip TTA 500k"]
    assert [r["agent"] for r in summary["beyond"]["rows"]] == ["vo-geometric", "vo-fused-tta"]
    assert summary["beyond"]["rows"][1]["vo"] == "resnet18 2FC Flip TTA 500k"
    assert summary["table2"]["rows"] == []  # fine-tuning within its family is no transfer
    assert summary["skipped"] == [{"file": str(paths[5]),
                                   "reasons": ["preset 'tiny', the majority of results is 'cpu'"]}]
    assert f"left out {paths[5]}: preset 'tiny'" in captured.err
    assert "Beyond the paper" in (tmp_path / "r" / "report.md").read_text()
    assert (tmp_path / "r" / "beyond.png").read_bytes().startswith(PNG_MAGIC)


def test_the_demos_result_alone_is_a_beyond_the_paper_row(tmp_path, capsys):
    """``report outputs/demo/result.json`` (the fused agent with TTA) exited 0 with empty tables."""
    paths = write(tmp_path, [result("vo-fused-tta", 0.875, 0.62, vo={})])
    assert main(["report", str(paths[0]), "--out", str(tmp_path / "r"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [row["files"] for row in summary["beyond"]["rows"]] == [[str(paths[0])]] and summary["skipped"] == []


def test_a_report_with_no_row_is_refused_naming_each_file_and_writes_nothing(tmp_path, monkeypatch):
    """Every valid result has a table today; should none fit (a table's rule changed), nothing is written and
    the error lists each file with its reason."""
    from mapless.eval import report

    paths = write(tmp_path, [result("planner", 0.9, 0.8), result("gt-policy", 0.9, 0.7)])
    for name in ("table1", "table2", "beyond_table"):
        monkeypatch.setattr(report, name, lambda results, name=name: report.Table(name, ["x"], [], notes=[]))
    with pytest.raises(MaplessError, match=r"none of the 2 result files fits a table \(.*r00_planner.json: fits no "
                                           r"table; .*r01_gt-policy.json: fits no table\)"):
        write_report(paths, tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_every_agent_name_the_evaluation_writes_is_a_valid_result():
    import itertools

    from mapless.agent import AGENTS as KINDS
    from mapless.agent import ODOMETRIES, AgentSpec
    from mapless.eval.result import AGENTS

    names = set()
    for kind, odometry, tta in itertools.product(KINDS, ODOMETRIES, (False, True)):
        spec = object.__new__(AgentSpec)  # only the name: building a VO agent needs checkpoints
        spec.kind, spec.odometry, spec.tta = kind, odometry if kind == "vo" else None, tta
        names.add(spec.name)
    assert names == set(AGENTS)
