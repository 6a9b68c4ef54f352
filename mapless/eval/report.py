"""Paper-style tables from ``mapless eval`` result JSONs: Table 1 (VO ablation), Table 2 (transfer) and the agents
beyond the paper (geometric and fused odometry).

Only result files are read, never checkpoints, so a report can be rebuilt anywhere the JSONs are. Several results
that share a table row are seeds: a cell is the mean over seeds of each seed's episode mean, with a 95 % interval
that is a Student-t interval over the seed means for two or more seeds and, for one seed, the interval over its
episodes (``mean_ci95``, as the evaluation computes its ``aggregate``). Mean and interval always come from the
same numbers, the per-episode values; the stored ``aggregate`` is used only for a metric no episode holds.
Success, SPL and SoftSPL are shown in percent like the paper ("94.0 [92.1, 95.9]"), the localization error in
metres.

Rows and what goes where:

* Table 1 holds one row per VO variant, keyed by (encoder, embedding, flip_p > 0, swap_p > 0, tta, train_pairs),
  from VO results evaluated in-domain (``episodes_family`` among the VO's training families) whose VO was not
  fine-tuned across families (a VO fine-tuned from a checkpoint of its own families is in Table 1 like any other),
  after reference rows for the oracle, planner and gt-policy agents. The embedding is keyed by its value ('fc1' /
  'fc2', the paper's 1FC / 2FC), not only by whether there is one, so that rows 2 and 3 of the paper stay apart.
* Table 2 holds, for every VO variant with at least one transfer result (evaluated out of domain, or fine-tuned
  from a checkpoint of other families), one row per (training families, eval family, fine-tuned), in-domain rows
  included so the drop is visible.
* "Beyond the paper" holds the agents whose localization the paper does not have: ``vo-geometric`` (depth ICP)
  and ``vo-fused`` / ``vo-fused-tta`` (ICP started from and regularised by the learned VO), one row per (agent, VO
  variant, eval episodes).

Every result lands in at least one table or is listed as skipped with its reasons (``report --json``:
``skipped``); a report with no row at all is refused (MaplessError, exit 2).

Every input must be a valid result (``EvalResult.from_dict``) whose entries the tables read have their types
(``config`` an object, ``preset`` a string, ``vo`` / ``policy`` objects with string checkpoints, numeric ``flip_p``,
...; ``load_results``): a file that is not one stops the report, naming it.
Valid results of another preset than the majority, duplicates and rows that do not fit a table are skipped with
a note naming the file.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import t as t_dist

from mapless.atomic import atomic_save, atomic_write_text
from mapless.errors import MaplessError
from mapless.eval.result import VO_AGENTS, EvalResult
from mapless.plain import json_safe
from mapless.task.metrics import mean_ci95

REFERENCE_AGENTS = ("oracle", "planner", "gt-policy")
"""Agents with ground-truth localization, shown as Table 1 reference rows in this order."""
BEYOND_AGENTS = ("vo-geometric", "vo-fused", "vo-fused-tta")
"""Agents whose odometry goes beyond the paper, in the "beyond the paper" table in this order."""
BEYOND_HEADER = ["Agent", "Odometry", "VO", "Eval on", "Seeds", "Success", "SPL", "SoftSPL", "Loc. err (m)"]
ODOMETRY_LABEL = {"vo-geometric": "depth ICP, no training", "vo-fused": "ICP + learned VO (fused)",
                  "vo-fused-tta": "ICP + learned VO with TTA (fused)"}
ENCODER_ORDER = ("tiny", "resnet18", "resnet50")
EMBEDDING_ORDER = ("none", "fc1", "fc2")
EMBEDDING_LABEL = {"none": "", "fc1": "1FC", "fc2": "2FC"}
CHECK = "✓"
DASH = "—"
TABLE1_HEADER = ["Row", "Encoder", "Emb.", "Flip", "Swap", "TTA", "Pairs", "Seeds", "Success", "SPL", "SoftSPL",
                 "Loc. err (m)"]
TABLE2_HEADER = ["Train → eval", "VO", "Fine-tuned", "Seeds", "Success", "SPL"]
DIRECTION_ATTRIBUTES = ("encoder", "embedding", "flip", "swap", "tta", "train_pairs")
"""The Table 1 key fields, in key order; a direction compares two rows that differ in exactly one."""

@dataclass
class Table:
    """A rendered table: string cells for markdown / PNG, and the numbers behind each row for JSON summaries."""

    title: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)
    data: list[dict[str, Any]] = field(default_factory=list)
    """One JSON-serialisable dict per row (same order as ``rows``): its attributes, seeds and metric intervals."""


# ------------------------------------------------------------------------------------------------ loading
def load_results(paths: list[str | Path]) -> list[dict[str, Any]]:
    """Read result JSONs written by ``mapless eval``; each result's dict gets ``_file`` (its path) for notes.
    ``MaplessError`` naming the file when it cannot be read, is not JSON (nesting too deep and integers too long
    for Python included), is not a result (``EvalResult.from_dict``) or has an entry the tables read of another
    type (``_check_types``)."""
    return [_load_result(Path(path)) for path in paths]


def _load_result(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise MaplessError(f"{path}: cannot read result file ({err.strerror or err})") from err
    except RecursionError:
        raise MaplessError(f"{path}: not a valid result JSON (nested deeper than Python's JSON decoder "
                           "reads)") from None
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError, or an integer of too many digits
        raise MaplessError(f"{path}: not a valid result JSON ({str(err).split(';')[0]})") from err
    if isinstance(data, dict):
        _check_types(data, str(path), TOP_TYPES, "")
    result = EvalResult.from_dict(data, str(path)).to_dict()
    for block, types in (("vo", VO_TYPES), ("policy", POLICY_TYPES)):
        if isinstance(result.get(block), dict):
            _check_types(result[block], str(path), types, f"{block}.")
    for i, e in enumerate(result["episodes"]):
        loc = e.get("localization_error_m")
        if loc is not None and loc < 0:
            raise MaplessError(f"{path}: episode {i}: 'localization_error_m' must be >= 0, got {loc!r}")
    return {**result, "_file": str(path)}


_TEXT, _INT, _NUMBER, _FLAG = "a string", "an integer", "a number", "true or false"
_OBJECT, _TEXTS = "an object", "a list of strings"
TOP_TYPES = {"config": _OBJECT, "preset": _TEXT, "seed": _INT, "episodes_family": _TEXT, "episodes_source": _TEXT,
             "vo": _OBJECT, "policy": _OBJECT}
"""The types of the result entries the tables read (each may also be null or absent)."""
VO_TYPES = {"checkpoint": _TEXT, "encoder": _TEXT, "embedding": _TEXT, "modalities": _TEXT, "fc_layers": _INT,
            "flip_p": _NUMBER, "swap_p": _NUMBER, "tta": _FLAG, "train_pairs": _INT, "families": _TEXTS,
            "init": _TEXT, "init_families": _TEXTS, "seed": _INT}
"""The types of the ``vo`` block's entries the tables read."""
POLICY_TYPES = {"checkpoint": _TEXT}
"""The types of the ``policy`` block's entries the tables read."""


def _has_type(value: Any, kind: str) -> bool:
    if kind == _TEXTS:
        return isinstance(value, list) and all(isinstance(v, str) for v in value)
    if kind in (_INT, _NUMBER) and isinstance(value, bool):
        return False
    return isinstance(value, {_TEXT: str, _INT: int, _NUMBER: (int, float), _FLAG: bool, _OBJECT: dict}[kind])


def _check_types(data: dict[str, Any], source: str, types: dict[str, str], prefix: str) -> None:
    """MaplessError naming ``source`` and the entry unless each entry of ``types`` in ``data`` is null or of its
    type (``config.name`` a string as well: it stands in for a missing ``preset``)."""
    for key, kind in types.items():
        value = data.get(key)
        if value is not None and not _has_type(value, kind):
            text = repr(value)
            text = text if len(text) <= 60 else text[:57] + "..."
            raise MaplessError(f"{source}: '{prefix}{key}' must be {kind}, got {type(value).__name__} {text}")
    config = data.get("config")
    if not prefix and isinstance(config, dict) and config.get("name") is not None:
        _check_types(config, source, {"name": _TEXT}, "config.")


def _name(result: dict[str, Any], index: int) -> str:
    return str(result.get("_file", f"result #{index}"))


# ------------------------------------------------------------------------------------------------ statistics
def t975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` >= 1 degrees of freedom."""
    if df < 1:
        raise ValueError(f"t quantile needs df >= 1, got {df}")
    return float(t_dist.ppf(0.975, df))


def _seed_stat(result: dict[str, Any], metric: str, bounds: tuple[float, float]) -> dict[str, float] | None:
    """One result's mean of ``metric`` and its 95 % interval, both from the same numbers: its episodes' finite
    values (``mean_ci95``, the evaluation's own aggregate, clipped to ``bounds``) or, when no episode holds the
    metric, its ``aggregate`` entry (clipped too: results written before intervals were bounded may hold a
    negative end; NaN ends where it has none). None when neither has a mean; MaplessError naming the file for an
    aggregate whose mean lies outside its own interval."""
    values = [e[metric] for e in result["episodes"] if isinstance(e, dict) and e.get(metric) is not None]
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x):
        stat = mean_ci95(x, lower=None)
    else:
        agg = result["aggregate"].get(metric)
        if not (isinstance(agg, dict) and agg.get("mean") is not None and math.isfinite(agg["mean"])):
            return None
        stat = {k: math.nan if agg.get(k) is None else float(agg[k]) for k in ("mean", "ci95_low", "ci95_high")}
        if not stat["ci95_low"] <= stat["mean"] <= stat["ci95_high"] and not math.isnan(stat["ci95_low"] +
                                                                                        stat["ci95_high"]):
            raise MaplessError(f"{result.get('_file', 'a result')}: aggregate {metric!r}: the mean {agg['mean']!r} "
                               f"is outside its interval [{agg.get('ci95_low')!r}, {agg.get('ci95_high')!r}]")
    return {"mean": float(stat["mean"]), "ci95_low": max(bounds[0], float(stat["ci95_low"])),
            "ci95_high": min(bounds[1], float(stat["ci95_high"]))}


def seed_interval(results: list[dict[str, Any]], metric: str,
                  bounds: tuple[float, float] = (-math.inf, math.inf)) -> dict[str, Any] | None:
    """Mean over seeds of each seed's episode mean of ``metric``, with a 95 % interval; None if no seed has it.

    Two or more seeds: mean +- t(0.975, n - 1) * sd / sqrt(n) over the seed means (sd with ddof 1), clipped to
    ``bounds`` (a rate cannot leave [0, 1], a distance cannot go below 0, however few the seeds). One seed: the
    interval over its episodes (``_seed_stat``), clipped to ``bounds`` as well. A seed's mean and its interval come
    from the same numbers, its episodes' values, so an edited ``aggregate`` cannot put a cell's mean outside its
    interval.
    """
    have = [(r, stat) for r in results if (stat := _seed_stat(r, metric, bounds)) is not None]
    if not have:
        return None
    means = np.array([stat["mean"] for _, stat in have], dtype=np.float64)
    n = len(means)
    mean = float(means.mean())
    if n >= 2:
        sd = float(means.std(ddof=1))
        half = t975(n - 1) * sd / math.sqrt(n)
        return {"mean": mean, "ci95_low": max(bounds[0], mean - half), "ci95_high": min(bounds[1], mean + half),
                "seeds": n, "sd": sd,
                "seed_means": means.tolist(), "interval": "t over seeds"}
    stat = have[0][1]
    return {"mean": mean, "ci95_low": stat["ci95_low"], "ci95_high": stat["ci95_high"], "seeds": 1,
            "sd": None, "seed_means": means.tolist(), "interval": "aggregate over episodes"}


def _pct(stat: dict[str, Any] | None) -> str:
    if stat is None:
        return DASH
    return f"{100 * stat['mean']:.1f} [{100 * stat['ci95_low']:.1f}, {100 * stat['ci95_high']:.1f}]"


def _metres(stat: dict[str, Any] | None) -> str:
    if stat is None:
        return DASH
    return f"{stat['mean']:.2f} [{stat['ci95_low']:.2f}, {stat['ci95_high']:.2f}]"


# ------------------------------------------------------------------------------------------------ selection
def _vo_key(result: dict[str, Any]) -> tuple:
    """Table 1 variant key: (encoder, embedding, flip, swap, tta, train_pairs)."""
    vo = result["vo"]
    embedding = vo.get("embedding") or "none"
    if embedding == "fc2" and vo.get("fc_layers") == 1:
        embedding = "fc1"  # one FC layer: fc2 is the same network as fc1 (see VOConfig.embedding)
    tta = vo.get("tta")
    if tta is None:
        tta = result["agent"] == "vo-tta"
    return (str(vo.get("encoder")), embedding, (vo.get("flip_p") or 0) > 0, (vo.get("swap_p") or 0) > 0,
            bool(tta), vo.get("train_pairs"))


def _key_sort(key: tuple) -> tuple:
    """Sort order (encoder, pairs, emb, flip, swap, tta), encoders small to large, unknown pairs first."""
    encoder, embedding, flip, swap, tta, pairs = key
    enc = ENCODER_ORDER.index(encoder) if encoder in ENCODER_ORDER else len(ENCODER_ORDER)
    emb = EMBEDDING_ORDER.index(embedding) if embedding in EMBEDDING_ORDER else len(EMBEDDING_ORDER)
    return (enc, encoder, -1 if pairs is None else pairs, emb, embedding, flip, swap, tta)


def _families(result: dict[str, Any]) -> tuple[str, ...]:
    return tuple(result["vo"].get("families") or ())


def _in_domain(result: dict[str, Any]) -> bool:
    family = result.get("episodes_family")
    return family is not None and family in _families(result)


def _fine_tuned(result: dict[str, Any]) -> bool:
    return result["vo"].get("init") is not None


def _across_families(result: dict[str, Any]) -> bool:
    """Fine-tuned from a checkpoint trained on other families than this VO's (the paper's Table 2 fine-tuning)."""
    origin = tuple(result["vo"].get("init_families") or ())
    return _fine_tuned(result) and bool(origin) and set(origin) != set(_families(result))


def _identity(result: dict[str, Any]) -> tuple:
    """What makes two results the same run: agent, checkpoints, eval seed, episodes and preset."""
    vo, policy = result.get("vo") or {}, result.get("policy") or {}
    return (result["agent"], vo.get("checkpoint"), vo.get("seed"), policy.get("checkpoint"), result.get("seed"),
            result.get("episodes_family"), result.get("episodes_source"), result.get("num_episodes"),
            result.get("preset"))


def _common(results: list[dict[str, Any]]) -> tuple[list[tuple[int, dict[str, Any]]], list[str], Any]:
    """Results of the majority preset, known agents, without duplicates; the notes on the rest; the preset."""
    notes = []
    presets = Counter(r.get("preset") for r in results)
    preset = presets.most_common(1)[0][0] if presets else None
    kept, seen = [], {}
    for i, r in enumerate(results):
        name = _name(r, i)
        if r.get("preset") != preset:
            notes.append(f"skipped {name}: preset {r.get('preset')!r}, the majority of results is {preset!r}")
        elif r["agent"] not in REFERENCE_AGENTS + VO_AGENTS + BEYOND_AGENTS:
            notes.append(f"skipped {name}: agent {r['agent']!r} has no row in any table")
        elif _identity(r) in seen:
            notes.append(f"skipped {name}: the same run as {seen[_identity(r)]} (not another seed)")
        else:
            seen[_identity(r)] = name
            kept.append((i, r))
    return kept, notes, preset


def _mixing_notes(label: str, group: list[dict[str, Any]]) -> list[str]:
    """Notes for a row whose seeds differ in settings the row does not show."""
    notes = []
    checks = {"num_episodes": lambda r: r.get("num_episodes"),
              "flip_p": lambda r: (r.get("vo") or {}).get("flip_p"),
              "swap_p": lambda r: (r.get("vo") or {}).get("swap_p"),
              "modalities": lambda r: (r.get("vo") or {}).get("modalities")}
    for what, get in checks.items():
        values = sorted({str(get(r)) for r in group})
        if len(values) > 1:
            notes.append(f"row {label}: seeds differ in {what} ({', '.join(values)})")
    return notes


def _stats(group: list[dict[str, Any]]) -> dict[str, Any]:
    rates = {m: seed_interval(group, m, (0.0, 1.0)) for m in ("success", "spl", "soft_spl")}
    return {**rates, "localization_error_m": seed_interval(group, "localization_error_m", (0.0, math.inf))}


def _pairs_label(pairs: int | None) -> str:
    if pairs is None:
        return "?"
    if pairs >= 1_000_000:
        return f"{pairs / 1e6:g}M"
    if pairs >= 1_000:
        return f"{pairs / 1e3:g}k"
    return str(pairs)


def _variant_label(key: tuple) -> str:
    encoder, embedding, flip, swap, tta, pairs = key
    parts = [encoder, EMBEDDING_LABEL.get(embedding, embedding), "Flip" if flip else "", "Swap" if swap else "",
             "TTA" if tta else "", _pairs_label(pairs)]
    return " ".join(p for p in parts if p)


def _table1_groups(results: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[str]]:
    """Reference groups then VO variant groups (sorted), each {label, key, results, files}; and notes."""
    kept, notes, _ = _common(results)
    vo_in, refs = [], []
    for i, r in kept:
        name = _name(r, i)
        if r["agent"] in BEYOND_AGENTS:
            continue  # the "beyond the paper" table's
        if r["agent"] in REFERENCE_AGENTS:
            refs.append((name, r))
        elif _across_families(r):
            notes.append(f"skipped {name}: VO fine-tuned on {'+'.join(_families(r))} from a "
                         f"{'+'.join(r['vo'].get('init_families') or ())} checkpoint (across families: Table 2 only)")
        elif not _in_domain(r):
            notes.append(f"skipped {name}: VO trained on {'+'.join(_families(r)) or '?'} evaluated on "
                         f"{r.get('episodes_family') or 'an episodes file'} (out of domain, Table 2 only)")
        else:
            vo_in.append((name, r))
    # One eval family for the whole table, so reference rows and VO rows are measured on the same houses.
    families = Counter(r.get("episodes_family") for _, r in (vo_in or refs))
    family = families.most_common(1)[0][0] if families else None
    groups = []
    for agent in REFERENCE_AGENTS:
        members = []
        for name, r in refs:
            if r["agent"] != agent:
                continue
            if r.get("episodes_family") != family:
                notes.append(f"skipped {name}: {agent} evaluated on {r.get('episodes_family') or 'an episodes file'}"
                             f", Table 1 is on {family or 'an episodes file'}")
            else:
                members.append((name, r))
        if members:
            groups.append({"label": agent, "key": None, "agent": agent, "results": [r for _, r in members],
                           "files": [n for n, _ in members]})
    by_key: dict[tuple, list] = {}
    for name, r in vo_in:
        if r.get("episodes_family") != family:
            notes.append(f"skipped {name}: in-domain on {r.get('episodes_family')}, Table 1 is on {family}")
        else:
            by_key.setdefault(_vo_key(r), []).append((name, r))
    for key in sorted(by_key, key=_key_sort):
        members = by_key[key]
        groups.append({"label": _variant_label(key), "key": key, "agent": "vo", "results": [r for _, r in members],
                       "files": [n for n, _ in members]})
    for g in groups:
        notes.extend(_mixing_notes(g["label"], g["results"]))
    if family is not None:
        notes.insert(0, f"evaluated on the {family} family")
    return groups, notes


# ------------------------------------------------------------------------------------------------ tables
def _yes(flag: bool) -> str:
    return CHECK if flag else ""


def table1(results: list[dict[str, Any]]) -> Table:
    """Table 1, the VO ablation: reference rows (ground-truth localization), then one row per VO variant."""
    groups, notes = _table1_groups(results)
    rows, data = [], []
    number = 0  # VO rows are numbered 1, 2, ... like the paper's; reference rows carry their agent name
    for g in groups:
        stats = _stats(g["results"])
        if g["key"] is None:
            cells = [g["label"]] + [DASH] * 6
            attrs: dict[str, Any] = {"agent": g["agent"]}
        else:
            encoder, embedding, flip, swap, tta, pairs = g["key"]
            number += 1
            cells = [str(number), encoder, EMBEDDING_LABEL.get(embedding, embedding), _yes(flip), _yes(swap),
                     _yes(tta), _pairs_label(pairs)]
            attrs = {"agent": "vo", "encoder": encoder, "embedding": embedding, "flip": flip, "swap": swap,
                     "tta": tta, "train_pairs": pairs}
        cells += [str(len(g["results"])), _pct(stats["success"]), _pct(stats["spl"]), _pct(stats["soft_spl"]),
                  _metres(stats["localization_error_m"])]
        rows.append(cells)
        data.append({"label": g["label"], **attrs, "seeds": len(g["results"]), "files": g["files"], **stats})
    return Table(title="Table 1 — VO ablation (in-domain, mean over seeds with 95 % interval, ×100)",
                 header=list(TABLE1_HEADER), rows=rows, notes=notes, data=data)


def table2(results: list[dict[str, Any]]) -> Table:
    """Table 2, transfer: for each VO variant with a transfer result, train → eval family rows, fine-tuned or not."""
    kept, notes, _ = _common(results)
    vo = [(_name(r, i), r) for i, r in kept if r["agent"] in VO_AGENTS]
    others = Counter(r["agent"] for _, r in kept if r["agent"] not in VO_AGENTS)
    if others:
        notes.append("not in Table 2 (no learned-VO agent): " + ", ".join(f"{n} {a}" for a, n in
                                                                         sorted(others.items())))
    transfer = {_vo_key(r) for _, r in vo if not _in_domain(r) or _across_families(r)}
    by_group: dict[tuple, list] = {}
    for name, r in vo:
        if _vo_key(r) not in transfer:
            notes.append(f"not in Table 2: {name} (variant {_variant_label(_vo_key(r))} has no transfer result)")
            continue
        eval_label = r.get("episodes_family") or Path(str(r.get("episodes_source") or "episodes file")).name
        group = (_vo_key(r), _families(r), eval_label, _in_domain(r), _across_families(r))
        by_group.setdefault(group, []).append((name, r))
    if not transfer:
        notes.append("no transfer results (a VO evaluated out of domain, or fine-tuned from other families)")

    def order(group: tuple) -> tuple:
        key, fams, eval_label, in_domain, fine = group
        return (_key_sort(key), fams, fine, not in_domain, eval_label)

    rows, data = [], []
    for group in sorted(by_group, key=order):
        key, fams, eval_label, in_domain, fine = group
        members = by_group[group]
        stats = _stats([r for _, r in members])
        label = f"{'+'.join(fams) or '?'} → {eval_label}"
        origins = {tuple(r["vo"].get("init_families") or ()) for _, r in members} if fine else set()
        if len(origins) == 1 and (origin := origins.pop()):
            label = f"{'+'.join(origin)}, fine-tuned on {'+'.join(fams) or '?'} → {eval_label}"
        rows.append([label, _variant_label(key), _yes(fine), str(len(members)), _pct(stats["success"]),
                     _pct(stats["spl"])])
        data.append({"label": label, "vo": _variant_label(key), "train_families": list(fams), "eval": eval_label,
                     "in_domain": in_domain, "fine_tuned": fine,
                     "init": sorted({str(r["vo"].get("init")) for _, r in members}) if fine else [],
                     "seeds": len(members), "files": [n for n, _ in members],
                     "success": stats["success"], "spl": stats["spl"]})
        notes.extend(_mixing_notes(label, [r for _, r in members]))
    return Table(title="Table 2 — transfer across house families (mean over seeds with 95 % interval, ×100)",
                 header=list(TABLE2_HEADER), rows=rows, notes=notes, data=data)


def _eval_label(result: dict[str, Any]) -> str:
    return result.get("episodes_family") or Path(str(result.get("episodes_source") or "episodes file")).name


def beyond_table(results: list[dict[str, Any]]) -> Table:
    """The agents beyond the paper (``BEYOND_AGENTS``): one row per (agent, VO variant, eval episodes)."""
    kept, notes, _ = _common(results)
    by_group: dict[tuple, list] = {}
    for i, r in kept:
        if r["agent"] not in BEYOND_AGENTS:
            continue
        vo = r.get("vo") or {}
        variant = _variant_label(_vo_key(r)) if vo.get("encoder") else DASH
        group = (BEYOND_AGENTS.index(r["agent"]), r["agent"], variant, _eval_label(r))
        by_group.setdefault(group, []).append((_name(r, i), r))
    rows, data = [], []
    for group in sorted(by_group):
        _, agent, variant, eval_label = group
        members = by_group[group]
        stats = _stats([r for _, r in members])
        rows.append([agent, ODOMETRY_LABEL[agent], variant, eval_label, str(len(members)), _pct(stats["success"]),
                     _pct(stats["spl"]), _pct(stats["soft_spl"]), _metres(stats["localization_error_m"])])
        data.append({"label": f"{agent} {variant} on {eval_label}", "agent": agent, "odometry": ODOMETRY_LABEL[agent],
                     "vo": variant, "eval": eval_label, "seeds": len(members), "files": [n for n, _ in members],
                     **stats})
        notes.extend(_mixing_notes(f"{agent} {variant}", [r for _, r in members]))
    if not rows:
        notes.append("no results of the geometric or fused odometry agents")
    return Table(title="Beyond the paper — geometric and fused odometry (mean over seeds with 95 % interval, ×100)",
                 header=list(BEYOND_HEADER), rows=rows, notes=notes, data=data)


def _skipped(results: list[dict[str, Any]], tables: list[Table]) -> list[dict[str, Any]]:
    """Every input in no table's rows, with the reasons of the tables' "skipped FILE: reason" notes on it."""
    placed = {f for t in tables for row in t.data for f in row["files"]}
    notes = [n for t in tables for n in t.notes]
    out = []
    for i, r in enumerate(results):
        name = _name(r, i)
        if name not in placed:
            prefix = f"skipped {name}: "
            reasons = sorted({n[len(prefix):] for n in notes if n.startswith(prefix)})
            out.append({"file": name, "reasons": reasons or ["fits no table"]})
    return out


def _overlap(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool | None:
    if a is None or b is None:
        return None
    return bool(a["ci95_low"] <= b["ci95_high"] and b["ci95_low"] <= a["ci95_high"])


def _attr_value(attribute: str, value: Any) -> Any:
    if attribute in ("flip", "swap", "tta"):
        return "on" if value else "off"
    return value


def directions(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each pair of Table 1 VO rows that differ in exactly one attribute (encoder, embedding, flip, swap, tta,
    train_pairs): the attribute, from → to (in sort order), Δsuccess and ΔSPL (to minus from, fractions), and
    whether the two rows' 95 % intervals overlap."""
    groups = [g for g in _table1_groups(results)[0] if g["key"] is not None]
    stats = [_stats(g["results"]) for g in groups]
    out = []
    for i in range(len(groups)):
        for j in range(i + 1, len(groups)):
            a, b = groups[i]["key"], groups[j]["key"]
            differ = [k for k in range(len(a)) if a[k] != b[k]]
            if len(differ) != 1:
                continue
            k = differ[0]
            sa, sb = stats[i], stats[j]
            delta = {m: (sb[m]["mean"] - sa[m]["mean"] if sa[m] and sb[m] else None) for m in ("success", "spl")}
            out.append({"attribute": DIRECTION_ATTRIBUTES[k], "from": _attr_value(DIRECTION_ATTRIBUTES[k], a[k]),
                        "to": _attr_value(DIRECTION_ATTRIBUTES[k], b[k]), "from_row": groups[i]["label"],
                        "to_row": groups[j]["label"], "seeds": [len(groups[i]["results"]), len(groups[j]["results"])],
                        "delta_success": delta["success"], "delta_spl": delta["spl"],
                        "success_ci_overlap": _overlap(sa["success"], sb["success"]),
                        "spl_ci_overlap": _overlap(sa["spl"], sb["spl"])})
    return out


# ------------------------------------------------------------------------------------------------ rendering
def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def _md_grid(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(_md_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    return lines


def to_markdown(table: Table) -> str:
    """The table as a markdown section: '## title', the grid (or '(no rows)'), then its notes as a list."""
    lines = [f"## {table.title}", ""]
    lines += _md_grid(table.header, table.rows) if table.rows else ["(no rows)"]
    if table.notes:
        lines += ["", "Notes:"] + [f"- {n}" for n in table.notes]
    return "\n".join(lines) + "\n"


def _directions_markdown(dirs: list[dict[str, Any]]) -> str:
    def pp(x: float | None) -> str:
        return DASH if x is None else f"{100 * x:+.1f}"

    def yn(x: bool | None) -> str:
        return DASH if x is None else ("yes" if x else "no")

    lines = ["## Table 1 directions", "",
             "Pairs of Table 1 rows that differ in one attribute; Δ = to − from in percentage points; 'overlap' "
             "says whether the two 95 % intervals overlap (success / SPL).", ""]
    rows = [[d["attribute"], f"{d['from']} → {d['to']}", f"{d['from_row']} → {d['to_row']}", pp(d["delta_success"]),
             pp(d["delta_spl"]), f"{yn(d['success_ci_overlap'])} / {yn(d['spl_ci_overlap'])}"] for d in dirs]
    lines += _md_grid(["Attribute", "From → to", "Rows", "ΔSuccess", "ΔSPL", "Overlap"], rows) if rows else [
        "(no pairs of rows differ in exactly one attribute)"]
    return "\n".join(lines) + "\n"


def save_png(table: Table, path: str | Path) -> None:
    """Draw the table as a plain matplotlib figure (title above, header row shaded); written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cells = table.rows or [["(no rows)"] + [""] * (len(table.header) - 1)]
    widths = [max(len(str(c)) for c in col) for col in zip(table.header, *cells)]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.11 * sum(widths) + 1.0), 0.6 + 0.3 * (len(cells) + 1)))
    ax.axis("off")
    grid = ax.table(cellText=cells, colLabels=table.header, loc="center", cellLoc="center",
                    colWidths=[w / sum(widths) for w in widths])
    grid.auto_set_font_size(False)
    grid.set_fontsize(8)
    for (r, _), cell in grid.get_celld().items():
        if r == 0:
            cell.set_facecolor("#dddddd")
    ax.set_title(table.title, fontsize=9)
    try:
        atomic_save(path, lambda tmp: fig.savefig(tmp, dpi=130, bbox_inches="tight", format="png"))
    finally:
        plt.close(fig)


def write_report(paths: list[str | Path], out_dir: str | Path) -> dict[str, Any]:
    """Read result JSONs and write ``out_dir``/table1.md, table1.png, table2.md, table2.png, beyond.md, beyond.png
    and report.md (the three tables and the Table 1 directions); returns a JSON-serialisable summary with the
    numbers and files of every row and every input left out of all tables with its reasons (``skipped``).
    MaplessError naming the first invalid file, or listing every file's reason when no table has a row (nothing is
    written then)."""
    results = load_results(paths)
    t1, t2, t3, dirs = table1(results), table2(results), beyond_table(results), directions(results)
    skipped = _skipped(results, [t1, t2, t3])
    if not (t1.rows or t2.rows or t3.rows):
        reasons = "; ".join(f"{s['file']}: {', '.join(s['reasons'])}" for s in skipped)
        raise MaplessError(f"report: none of the {len(results)} result files fits a table ({reasons})")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    for name, table in (("table1", t1), ("table2", t2), ("beyond", t3)):
        atomic_write_text(out / f"{name}.md", to_markdown(table))
        save_png(table, out / f"{name}.png")
        files[f"{name}_md"], files[f"{name}_png"] = str(out / f"{name}.md"), str(out / f"{name}.png")
    report = "\n".join(["# mapless report", "", f"From {len(results)} result files.", "", to_markdown(t1),
                        to_markdown(t2), to_markdown(t3), _directions_markdown(dirs)])
    atomic_write_text(out / "report.md", report)
    files["report_md"] = str(out / "report.md")
    preset = _common(results)[2]
    summary = {"preset": preset, "results": len(results), "skipped": skipped, "files": files,
               "table1": {"title": t1.title, "rows": t1.data, "notes": t1.notes},
               "table2": {"title": t2.title, "rows": t2.data, "notes": t2.notes},
               "beyond": {"title": t3.title, "rows": t3.data, "notes": t3.notes},
               "directions": dirs}
    return json_safe(summary)
