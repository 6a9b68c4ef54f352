"""Learning curves of policy training: rolling Success, SPL and collisions per episode against env steps, read
from the ``log.jsonl`` files ``mapless policy train`` writes (one per stage; stages are drawn one after another)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402

from mapless.atomic import atomic_save  # noqa: E402
from mapless.errors import MaplessError  # noqa: E402

CURVES = (("success", "Success"), ("spl", "SPL"), ("collisions", "collisions / episode"))
"""``update`` log fields drawn, and their axis labels."""


def read_updates(path: str | Path) -> list[dict[str, Any]]:
    """The ``update`` events of a training log (JSON lines); MaplessError names the file and line that is bad."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise MaplessError(f"{path}: cannot read the training log ({err.strerror or err})") from err
    updates = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            event = json.loads(line)
        except json.JSONDecodeError as err:
            raise MaplessError(f"{path}: line {number} is not JSON ({err.msg})") from err
        if isinstance(event, dict) and event.get("event") == "update":
            updates.append(event)
    if not updates:
        raise MaplessError(f"{path}: no 'update' events (is it a 'mapless policy train' log.jsonl?)")
    return updates


def _steps_label(steps: float, _position: int) -> str:
    """Axis label of an env-step count: 384k, 1.75M."""
    if abs(steps) >= 1e6:
        return f"{steps / 1e6:.2f}M"
    return f"{steps / 1e3:.0f}k" if abs(steps) >= 1e3 else f"{steps:.0f}"


def plot_learning_curves(logs: list[str | Path], out: str | Path, *, labels: list[str] | None = None,
                         start_steps: int = 0, until: int | None = None) -> dict:
    """Draw each log's rolling (last 100 episodes) Success, SPL and collisions per episode against cumulative env
    steps to the PNG ``out``; logs after the first continue from where the previous one ended (the stages of one
    policy, in order). ``start_steps``: env steps the first log's policy had already trained (its ``--init``);
    ``until``: drop the last log's updates after this many of its own env steps (where a shipped checkpoint was
    taken). Returns the final values of each curve per log."""
    labels = labels or [Path(p).parent.name for p in logs]
    fig, axes = plt.subplots(len(CURVES), 1, figsize=(8, 7.5), sharex=True)
    offset, summary = start_steps, []
    for number, (path, label) in enumerate(zip(logs, labels), 1):
        updates = read_updates(path)
        if until is not None and number == len(logs):
            updates = [u for u in updates if u["env_steps"] <= until] or updates[:1]
        start = updates[0]["env_steps"] - (updates[1]["env_steps"] - updates[0]["env_steps"] if len(updates) > 1
                                            else 0)
        steps = [offset + u["env_steps"] - start for u in updates]
        for ax, (key, name) in zip(axes, CURVES):
            points = [(s, u[key]) for s, u in zip(steps, updates) if u.get(key) is not None]
            if points:
                ax.plot(*zip(*points), label=f"{label} ({updates[0]['stage']})", linewidth=1.2)
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
        summary.append({"log": str(path), "label": label, "stage": updates[0]["stage"],
                        "env_steps": updates[-1]["env_steps"],
                        **{key: updates[-1].get(key) for key, _ in CURVES}})
        offset = steps[-1]
    axes[0].set_title("Policy training (ground-truth localization): rolling mean over the last 100 episodes")
    axes[0].legend(fontsize=8, loc="lower right")
    axes[1].set_ylim(0, 1)
    axes[0].set_ylim(0, 1.02)
    axes[-1].xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(_steps_label))
    axes[-1].set_xlabel("environment steps (all stages, in order)" if not start_steps else
                        f"environment steps (the first log continues a policy trained {start_steps:,} steps)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_save(out, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))
    finally:
        plt.close(fig)
    return {"png": str(out), "logs": summary}
