"""Checkpoints: weights as safetensors (no pickle) beside a JSON meta (nanochat style).

A checkpoint ``NAME`` in a directory is three files:

* ``NAME.safetensors``: the model weights (fp32 while training; fp16 for committed artifacts);
* ``NAME.json``: the meta: ``config``, ``data_hash``, ``metrics``, ``git_commit``, ``step`` and
  anything the trainer adds, plus the sha256 of the weights file, so a meta never describes
  weights other than its own;
* ``NAME.train.safetensors`` (optional): what resuming needs beyond the weights: optimizer
  states, RNG state, flattened to tensors, with the non-tensor parts in its metadata.

Files are written to a temporary name and renamed, and the meta last, so a run killed mid-save
leaves the previous checkpoint whole.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from avatar_runtime.errors import AvatarError
from training.provenance import git_commit


class CheckpointError(AvatarError):
    """A checkpoint is missing, incomplete, or does not match its meta."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _atomic_save(tensors: dict[str, torch.Tensor], path: Path, metadata: dict[str, str]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, tmp, metadata)
    os.replace(tmp, path)


def save_checkpoint(
    directory: str | Path,
    name: str,
    weights: dict[str, torch.Tensor],
    meta: dict[str, Any],
    *,
    train_state: dict[str, Any] | None = None,
    dtype: torch.dtype | None = None,
) -> Path:
    """Write checkpoint ``name`` and return its meta path.

    Args:
        directory: where the files go (created).
        name: the file stem.
        weights: a ``state_dict``.
        meta: JSON-ready data; ``git_commit`` and ``weights_sha256`` are added.
        train_state: ``{"optimizers": {name: optimizer.state_dict()}, "rng": tensor, ...}``;
            tensors go into ``NAME.train.safetensors``, the rest into its metadata.
        dtype: cast floating-point weights to this (``torch.float16`` for artifacts).
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    if dtype is not None:
        weights = {k: v.to(dtype) if v.is_floating_point() else v for k, v in weights.items()}
    wpath = d / f"{name}.safetensors"
    _atomic_save(weights, wpath, {"format": "pt"})
    if train_state is not None:
        tensors: dict[str, torch.Tensor] = {}
        rest = _flatten(train_state, "", tensors)
        _atomic_save(tensors, d / f"{name}.train.safetensors", {"state": json.dumps(rest)})
    doc = {**meta, "git_commit": git_commit() or "unknown", "weights_sha256": _sha256(wpath)}
    mpath = d / f"{name}.json"
    tmp = mpath.with_name(mpath.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True))
    os.replace(tmp, mpath)
    return mpath


def load_checkpoint(
    directory: str | Path, name: str, *, train_state: bool = False
) -> tuple[dict[str, torch.Tensor], dict[str, Any], dict[str, Any] | None]:
    """``(weights, meta, train_state)`` of checkpoint ``name`` (train_state when asked for).

    Raises:
        CheckpointError: a file is missing or the weights do not match the meta's sha256.
    """
    d = Path(directory)
    mpath, wpath = d / f"{name}.json", d / f"{name}.safetensors"
    if not mpath.is_file() or not wpath.is_file():
        raise CheckpointError(f"no checkpoint {name!r} in {d} (need {mpath.name}, {wpath.name})")
    meta = json.loads(mpath.read_text())
    if meta.get("weights_sha256") != _sha256(wpath):
        raise CheckpointError(f"{wpath} does not match the sha256 in {mpath.name}")
    weights = load_file(wpath)
    state = None
    if train_state:
        tpath = d / f"{name}.train.safetensors"
        if not tpath.is_file():
            raise CheckpointError(f"{tpath} is missing: this checkpoint cannot resume training")
        from safetensors import safe_open

        with safe_open(tpath, framework="pt") as f:
            rest = json.loads(f.metadata()["state"])
        state = _unflatten(rest, load_file(tpath))
    return weights, meta, state


def has_checkpoint(directory: str | Path, name: str) -> bool:
    """Whether ``directory`` holds a complete checkpoint ``name`` (its meta is written last)."""
    d = Path(directory)
    return (d / f"{name}.json").is_file() and (d / f"{name}.safetensors").is_file()


# Nested dicts/lists with tensors -> JSON with {"__tensor__": key} leaves, tensors by key.
def _flatten(obj: Any, prefix: str, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(obj, torch.Tensor):
        tensors[prefix] = obj
        return {"__tensor__": prefix}
    if isinstance(obj, dict):
        # Optimizer state dicts key parameters by int; JSON keys are strings, so mark them.
        return {
            "__dict__": [[k, _flatten(v, f"{prefix}.{k}", tensors)] for k, v in obj.items()]
        }
    if isinstance(obj, list | tuple):
        return [_flatten(v, f"{prefix}.{i}", tensors) for i, v in enumerate(obj)]
    return obj


def _unflatten(obj: Any, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(obj, dict) and "__tensor__" in obj:
        return tensors[obj["__tensor__"]]
    if isinstance(obj, dict) and "__dict__" in obj:
        return {k: _unflatten(v, tensors) for k, v in obj["__dict__"]}
    if isinstance(obj, list):
        return [_unflatten(v, tensors) for v in obj]
    return obj
