"""Checkpoint files shared by the training stages (VO, policy): atomic writes, weights-only reads, RNG states, and
the resume-or-start both trainers use.

A checkpoint is a plain dict of tensors and containers with a ``format`` string naming its kind. It is written to a
unique temporary file, fsynced and renamed over its path (``mapless.atomic``), so a crash leaves the old file or the
new one, never a truncated one; it is read on CPU with ``torch.load(weights_only=True)``, so a file holding pickled
objects or code is refused. Its weights (``model``) carry a content hash (``model_sha256``, written at save) that
every read verifies, and a read refuses weights that are not a dict of tensors or hold NaN or infinity: a damaged
file or a diverged run never loads and evaluates.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import random
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from mapless.atomic import atomic_file
from mapless.config import Config, config_from_dict, upgrade_config_dict
from mapless.errors import MaplessError
from mapless.plain import config_differences


class CheckpointError(MaplessError):
    """A checkpoint that cannot be read, is not of the expected kind, or does not belong to the run using it."""


class DivergedError(MaplessError):
    """A training run whose loss or weights became NaN or infinite; its last good checkpoint is kept."""


def weights_digest(weights: Mapping[str, torch.Tensor]) -> str:
    """The hex sha256 of a state dict's names, dtypes, shapes and bytes (the ``model_sha256`` of a checkpoint)."""
    h = hashlib.sha256()
    for name in sorted(weights):
        t = weights[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def nonfinite_weights(weights: Mapping[str, torch.Tensor]) -> list[str]:
    """The names of the floating-point tensors of ``weights`` holding a NaN or an infinity."""
    return [name for name, t in weights.items()
            if isinstance(t, torch.Tensor) and t.is_floating_point() and not bool(torch.isfinite(t).all())]


META_UNHASHED = ("model", "optimizer", "rng", "collection", "aux", "model_sha256", "meta_sha256")
"""Checkpoint entries ``meta_digest`` leaves out: the weights (``model_sha256`` covers them), training state that
only a resume reads, and the hashes themselves."""


def meta_digest(state: Mapping[str, Any]) -> str:
    """The hex sha256 of a checkpoint's other entries (config, counters, provenance, error model, ...): each entry
    not in ``META_UNHASHED`` that is plain JSON, serialised with sorted keys (``meta_sha256``)."""
    h = hashlib.sha256()
    for key in sorted(k for k in state if isinstance(k, str) and k not in META_UNHASHED):
        try:
            text = json.dumps(state[key], sort_keys=True, allow_nan=True)
        except (TypeError, ValueError):
            continue  # tensors and other non-JSON values: not metadata
        h.update(f"{key}={text}\n".encode())
    return h.hexdigest()


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (unique temporary + fsync + ``os.replace``, ``mapless.atomic``), its
    ``model`` weights' content hash added as ``model_sha256`` and the other entries' as ``meta_sha256``."""
    if isinstance(state.get("model"), Mapping):
        state = {**state, "model_sha256": weights_digest(state["model"])}
    state = {**state, "meta_sha256": meta_digest(state)}
    with atomic_file(path, "wb") as f:
        torch.save(state, f)


def check_weights(state: Mapping[str, Any], path: str | Path, kind: str,
                  error: type[CheckpointError] = CheckpointError) -> None:
    """Raise ``error`` naming ``path`` unless ``state['model']`` is a dict of tensors, every floating-point one
    finite, matching the ``model_sha256`` stored at save (checkpoints written before the hash existed have none)."""
    weights = state.get("model")
    if not isinstance(weights, Mapping) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                                   for k, v in weights.items()):
        raise error(f"{path}: its 'model' entry is a {type(weights).__name__}, not a dict of {kind} weight tensors")
    bad = nonfinite_weights(weights)
    if bad:
        raise error(f"{path}: {len(bad)} of {len(weights)} weight tensors hold NaN or infinity (first: {bad[0]}); "
                    "the run that wrote it diverged, or the file is damaged")
    stored = state.get("model_sha256")
    if stored is not None and stored != weights_digest(weights):
        raise error(f"{path}: its weights do not match the content hash written with them: the file is damaged")


@dataclass(frozen=True)
class CheckpointKind:
    """What a kind of checkpoint is: its name in messages ('VO', 'policy'), its ``format`` entry, the entries every
    one has, and the error its reader raises (``mapless.vo.model.VO_CHECKPOINT``,
    ``mapless.policy.model.POLICY_CHECKPOINT``)."""

    name: str
    format: str
    keys: tuple[str, ...]
    error: type[CheckpointError] = CheckpointError


def read_checkpoint(path: str | Path, kind: CheckpointKind) -> dict[str, Any]:
    """The one checkpoint reader: ``load_checkpoint`` for ``kind``, the stored config upgraded to today's names
    (``mapless.config.upgrade_config_dict``, once, here)."""
    return load_checkpoint(path, kind.format, kind.keys, kind.name, kind.error)


def load_checkpoint(path: str | Path, fmt: str, required: Iterable[str], kind: str,
                    error: type[CheckpointError] = CheckpointError) -> dict[str, Any]:
    """The state dict at ``path``, loaded on CPU with ``weights_only=True``; raises ``error`` naming the file when it
    cannot be read, holds pickled code, is corrupt or truncated, is not of format ``fmt``, lacks ``required``
    keys, fails a content hash or holds a config an upgrade cannot read; its config is upgraded to today's names
    (``mapless.config.upgrade_config_dict``). ``kind`` names the checkpoint in messages ('VO', 'policy')."""
    return check_checkpoint(load_raw(path, error), path, fmt, required, kind, error)


def load_raw(path: str | Path, error: type[CheckpointError] = CheckpointError) -> Any:
    """What ``torch.load(path, weights_only=True)`` gives, on CPU; ``error`` naming the file when it cannot be read,
    holds pickled code, or is corrupt or truncated. Nothing is checked: ``check_checkpoint`` does that."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except OSError as err:
        raise error(f"{path}: cannot read checkpoint: {err.strerror or err}") from err
    except pickle.UnpicklingError as err:
        raise error(
            f"{path}: not a weights-only checkpoint (it holds pickled objects or code, or is corrupt); refusing it"
        ) from err
    except (RuntimeError, EOFError, KeyError, ValueError) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise error(f"{path}: corrupt or truncated checkpoint ({reason})") from err
    return state


def check_checkpoint(state: Any, path: str | Path, fmt: str, required: Iterable[str], kind: str,
                     error: type[CheckpointError] = CheckpointError) -> dict[str, Any]:
    """``load_checkpoint``'s checks and config upgrade on a state ``load_raw`` read from ``path``."""
    if not isinstance(state, dict) or state.get("format") != fmt:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise error(f"{path}: not a mapless {kind} checkpoint (format {found!r}, expected {fmt!r})")
    missing = [key for key in required if key not in state]
    if missing:
        raise error(f"{path}: {kind} checkpoint lacks {', '.join(missing)}")
    stored_meta = state.get("meta_sha256")
    if stored_meta is not None and stored_meta != meta_digest(state):
        raise error(f"{path}: its config or other entries do not match the content hash written with them: the file "
                    "is damaged")
    if "model" in state:
        check_weights(state, path, kind, error)
    if "config" in state and not isinstance(state["config"], Mapping):
        raise error(f"{path}: its 'config' entry is a {type(state['config']).__name__}, not a config dict")
    if isinstance(state.get("config"), dict):
        try:
            upgrade_config_dict(state["config"])
        except ValueError as err:
            raise error(f"{path}: {err}") from err
    return state


def checkpoint_config(state: Mapping[str, Any], path: str | Path,
                      error: type[CheckpointError] = CheckpointError) -> Config:
    """The ``Config`` a checkpoint's state records (read by ``read_checkpoint``, which upgraded it); ``error`` names
    the file when the stored config is invalid."""
    try:
        return config_from_dict(dict(state["config"]), source=str(path))
    except (TypeError, ValueError, AttributeError) as err:
        raise error(f"{path}: its config is invalid: {err}") from err


def save_weights_only(path: str | Path, state: Mapping[str, Any], fp16: bool = False) -> Path:
    """Write a shippable copy of a training checkpoint ``state`` to ``path`` (folders created, atomically): the same
    entries with the optimizer and RNG states emptied, and with ``fp16`` the model weights stored as float16."""
    small = dict(state)
    small.update(optimizer={}, rng=[])
    if fp16:
        small["model"] = half_weights(small["model"])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, small)
    return path


def average_weights(weights: Sequence[Mapping[str, torch.Tensor]], names: Sequence[str],
                    error: type[CheckpointError] = CheckpointError) -> dict[str, torch.Tensor]:
    """The element-wise mean of several state dicts of one network (checkpoint averaging: the mean of a run's late
    checkpoints is often better than any of them), computed in float64 and stored in the first's dtypes. Every one
    must have the same entries and shapes, and equal non-float entries; ``names`` (the files) name the one that
    differs in ``error``."""
    first = weights[0]
    for other, name in zip(weights[1:], names[1:]):
        if other.keys() != first.keys():
            diff = sorted(set(other) ^ set(first))[:3]
            raise error(f"{name}: cannot average with {names[0]}: different weights ({', '.join(diff)})")
        for key, value in first.items():
            if other[key].shape != value.shape:
                raise error(f"{name}: cannot average with {names[0]}: {key} has shape {tuple(other[key].shape)}, "
                            f"not {tuple(value.shape)}")
            if not value.is_floating_point() and not torch.equal(other[key], value):
                raise error(f"{name}: cannot average with {names[0]}: integer entry {key} differs")
    return {key: (torch.stack([w[key].double() for w in weights]).mean(0).to(value.dtype)
                  if value.is_floating_point() else value.clone())
            for key, value in first.items()}


def half_weights(weights: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``weights`` with every float32/float64 tensor stored as float16 (half the bytes of a shipped checkpoint).
    ``load_state_dict`` copies them back into the model's float32 parameters; integer tensors are kept."""
    return {k: v.to(torch.float16) if v.is_floating_point() and v.dtype != torch.float16 else v
            for k, v in weights.items()}


def rng_state(generators: Mapping[str, torch.Generator] | None = None) -> dict[str, Any]:
    """This process's global RNG states (torch, CUDA, numpy, python ``random``) and those of ``generators``, in
    weights-only-loadable form."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)],
        "python": [version, list(internal), gauss],
        **{name: g.get_state() for name, g in (generators or {}).items()},
    }


def set_rng_state(state: Mapping[str, Any], generators: Mapping[str, torch.Generator] | None = None) -> None:
    """Restore what ``rng_state`` saved."""
    torch.set_rng_state(state["torch"])
    if torch.cuda.is_available() and state["cuda"]:
        torch.cuda.set_rng_state_all(state["cuda"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    for name, g in (generators or {}).items():
        g.set_state(state[name])


def all_rng_states(world_size: int, generators: Mapping[str, torch.Generator] | None = None) -> list[dict[str, Any]]:
    """Every rank's ``rng_state`` in rank order (a collective when world_size > 1), for a checkpoint."""
    mine = rng_state(generators)
    if world_size == 1:
        return [mine]
    states: list[Any] = [None] * world_size
    dist.all_gather_object(states, mine)
    return states




def seed_everything(seed: int) -> None:
    """Seed the global torch, numpy and python ``random`` RNGs (model init, dropout, data code)."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def resume_or_start(
    last_path: Path,
    read: Callable[[str | Path], dict[str, Any]],
    config: Mapping[str, Any],
    ignore: Iterable[str],
    *,
    resume: bool,
    init: str | Path | None,
    init_section: str,
    init_what: str,
    error: type[CheckpointError],
    identity: Mapping[str, Any] | None = None,
    init_ignore: Iterable[str] = (),
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The checkpoint a training run continues, or the one it starts from, validated before anything is written.

    With ``resume`` and an existing ``last_path`` returns ``(state, None)``; its config must equal ``config``
    apart from the dotted names in ``ignore``, and its entries named in ``identity`` (e.g. the policy stage) must
    equal those values, else ``error`` names the file and the first differences (a field the stored config lacks,
    written before the field existed, reads as its default). Otherwise returns ``(None,
    init_state)``: ``init`` (or None) read with ``read``, whose ``init_section`` of the config (the network:
    'vo' or 'policy') must equal ``config``'s apart from the names in ``init_ignore`` (fields of that section that
    change no weight, e.g. 'derotate')."""
    if resume and last_path.exists():
        state = read(last_path)
        diffs = [f"{key}: {state.get(key)!r} in the checkpoint, {value!r} now"
                 for key, value in (identity or {}).items() if state.get(key) != value]
        found = config_differences(checkpoint_config(state, last_path, error).to_dict(), config, ignore)
        # The preset's name and the network's shape first: they are what a user most needs to see.
        found.sort(key=lambda d: not d.startswith(("name:", f"{init_section}.")))
        diffs += found
        if diffs:
            more = f"; and {len(diffs) - 5} more" if len(diffs) > 5 else ""
            raise error(f"{last_path}: written by another configuration ({'; '.join(diffs[:5])}{more}); resume "
                        "with its config or use another out_dir")
        return state, None
    if init is None:
        return None, None
    init_state = read(init)
    diffs = config_differences(checkpoint_config(init_state, init, error).to_dict()[init_section], config[init_section],
                               init_ignore)
    if diffs:
        raise error(f"{init}: its {init_what} differs ({'; '.join(diffs[:4])})")
    return None, init_state


def load_weights(model: torch.nn.Module, weights: Mapping[str, torch.Tensor], path: str | Path, what: str,
                 error: type[CheckpointError] = CheckpointError) -> None:
    """``model.load_state_dict(weights)``; weights that do not fit raise ``error`` naming ``path`` and ``what``
    the config describes ('VO model', 'policy')."""
    try:
        model.load_state_dict(weights)
    except RuntimeError as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        detail = lines[1] if len(lines) > 1 else lines[0] if lines else type(err).__name__
        detail = detail if len(detail) <= 300 else detail[:297] + "..."
        raise error(f"{path}: weights do not fit the config's {what}: {detail}") from err


def load_optimizer(optimizer: torch.optim.Optimizer, state: Mapping[str, Any], path: str | Path,
                   error: type[CheckpointError] = CheckpointError) -> None:
    """Restore ``optimizer`` from a checkpoint's ``state['optimizer']``; a mismatch raises ``error`` naming ``path``."""
    try:
        optimizer.load_state_dict(state["optimizer"])
    except (ValueError, KeyError) as err:
        raise error(f"{path}: optimizer state does not fit the model: {err}") from err
