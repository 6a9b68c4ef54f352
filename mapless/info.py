"""``mapless info CKPT``: what a VO or policy checkpoint is and where it comes from, read from the file alone.

``checkpoint_info`` returns the kind, format, preset, network, training counters, the content hashes, the
``provenance`` (``mapless.provenance``: code version, training data, stages and steps, the init by name and hash)
and, for a VO, its error model (``mapless.vo.error_model``: per-action standard deviations and what they were
measured on, or that it has none).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mapless.checkpoint import CheckpointError, check_checkpoint, load_raw
from mapless.policy.model import POLICY_CHECKPOINT
from mapless.vo.error_model import describe, stored_error_model
from mapless.vo.model import VO_CHECKPOINT


def checkpoint_info(path: str | Path) -> dict[str, Any]:
    """The description of the checkpoint at ``path`` (see the module docstring); CheckpointError naming the file
    when it is neither kind or cannot be read."""
    path = Path(path)
    raw = load_raw(path)
    fmt = raw.get("format") if isinstance(raw, dict) else None
    kinds = {VO_CHECKPOINT.format: ("vo", VO_CHECKPOINT), POLICY_CHECKPOINT.format: ("policy", POLICY_CHECKPOINT)}
    if fmt not in kinds:
        raise CheckpointError(f"{path}: not a mapless VO or policy checkpoint (format {fmt!r})")
    kind, spec = kinds[fmt]
    state = check_checkpoint(raw, path, spec.format, spec.keys, spec.name, spec.error)
    config = state["config"]
    info: dict[str, Any] = {"file": str(path), "kind": kind, "format": fmt, "preset": config.get("name"),
                            "model_sha256": state.get("model_sha256"), "meta_sha256": state.get("meta_sha256"),
                            "tensors": len(state["model"]),
                            "parameters": int(sum(t.numel() for t in state["model"].values())),
                            "dtype": sorted({str(t.dtype).replace("torch.", "") for t in state["model"].values()})}
    if kind == "vo":
        vo = config.get("vo", {})
        info["network"] = {k: vo.get(k) for k in ("encoder", "modalities", "embedding", "derotate", "refine",
                                                   "input_height", "input_width")}
        info["training"] = {"step": state.get("step"), "epoch": state.get("epoch"),
                            "train_pairs": state.get("train_pairs"), "init": state.get("init"),
                            "init_families": state.get("init_families"),
                            "families": list(config.get("vo_data", {}).get("families", []))}
        model = stored_error_model(state, path)
        info["error_model"] = describe(model) if model is not None else None
    else:
        policy = config.get("policy", {})
        info["network"] = {k: policy.get(k) for k in ("encoder", "modalities", "hidden_size", "rnn_layers",
                                                       "rnn_hidden")}
        info["training"] = {"stage": state.get("stage"), "update": state.get("update"),
                            "env_steps": state.get("env_steps"), "seed": config.get("policy_train", {}).get("seed")}
    info["provenance"] = state.get("provenance")
    return info
