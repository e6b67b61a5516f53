"""Costmap model files, training checkpoints and the shipped-model registry.

A **model file** (``.pt``) is a dict of plain values and tensors, loadable with
``torch.load(..., weights_only=True)``::

    {"format": "trailblazer-costmap-model", "version": 1,
     "state_dict": {...},                      # CostmapNet weights
     "config": CostmapNetConfig.to_dict(),
     "normalization": FeatureNormalization.to_dict(),
     "lethal_semantic": [2, 4, 5],             # codes planners treat as impassable
     "max_slope_deg": 25.0,                    # steeper cells impassable (None: no rule)
     "metadata": {...}}                        # training data, command, seed, metrics

A **checkpoint** (written every epoch by ``trailblazer train``) holds the
trainer's full state (:meth:`trailblazer.training.trainer.Trainer.checkpoint`).

**Shipped models** live in ``trailblazer/data/models/<name>.pt`` with a model
card ``<name>.md`` beside each; ``sim`` is the default. ``--model`` takes a
shipped name or a path.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trailblazer.errors import InputFileError, ModelFileError
from trailblazer.features.normalize import FeatureNormalization
from trailblazer.io.atomic import atomic_path
from trailblazer.resources import package_data

__all__ = [
    "MODEL_FORMAT",
    "CHECKPOINT_FORMAT",
    "DEFAULT_MODEL",
    "ShippedModel",
    "save_model_file",
    "load_model_file",
    "load_costmap_model",
    "save_checkpoint",
    "load_checkpoint",
    "shipped_models",
    "resolve_model",
    "load_released_msfcn",
    "read_model_card",
    "write_training_log",
    "write_json",
]

MODEL_FORMAT = "trailblazer-costmap-model"
CHECKPOINT_FORMAT = "trailblazer-checkpoint"
#: Name of the model used when ``--model`` is omitted.
DEFAULT_MODEL = "sim"


def _torch_load(path: Path) -> Any:
    import torch

    if not path.is_file():
        raise ModelFileError(path, "model file does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise ModelFileError(
            path,
            "refused: the file holds objects other than tensors and "
            f"plain values, which are not loaded safely ({exc})".splitlines()[0],
        ) from exc
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ModelFileError(path, f"not a readable torch file ({exc})".splitlines()[0]) from exc


def _torch_save(obj: Any, path: str | os.PathLike[str], overwrite: bool) -> Path:
    import torch

    with atomic_path(path, overwrite) as tmp:
        torch.save(obj, tmp)
    return Path(path)


def save_model_file(
    path: str | os.PathLike[str],
    state_dict: dict[str, Any],
    *,
    config: dict[str, Any],
    normalization: dict[str, Any],
    lethal_semantic: list[int],
    metadata: dict[str, Any] | None = None,
    max_slope_deg: float | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a model file atomically (see the module docstring)."""
    doc = {
        "format": MODEL_FORMAT,
        "version": 1,
        "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()},
        "config": dict(config),
        "normalization": dict(normalization),
        "lethal_semantic": [int(c) for c in lethal_semantic],
        "max_slope_deg": None if max_slope_deg is None else float(max_slope_deg),
        "metadata": dict(metadata or {}),
    }
    return _torch_save(doc, path, overwrite)


def load_model_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate a model file.

    Raises
    ------
    ModelFileError
        If the file is missing, not a torch file, refused by ``weights_only``,
        or not a Trailblazer costmap model.
    """
    p = Path(path)
    doc = _torch_load(p)
    if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
        hint = ""
        if isinstance(doc, dict) and "model_state_dict" in doc:
            hint = " (it looks like a released MSFCN checkpoint: use load_released_msfcn)"
        elif isinstance(doc, dict) and doc.get("format") == CHECKPOINT_FORMAT:
            hint = " (it is a training checkpoint, not a model file)"
        raise ModelFileError(p, "not a Trailblazer costmap model file" + hint)
    for key in ("state_dict", "config", "normalization"):
        if key not in doc:
            raise ModelFileError(p, f"model file lacks {key!r}")
    return doc


def load_costmap_model(
    name_or_path: str | os.PathLike[str] | None = None, device: str = "cpu"
) -> tuple[Any, Any, dict[str, Any]]:
    """The network (eval mode), its feature normalisation and the model file's dict.

    Parameters
    ----------
    name_or_path : str or path, optional
        A shipped model's name, a model file, or None for the default model.
    device : str

    Returns
    -------
    (CostmapNet, FeatureNormalization, dict)
    """
    from trailblazer.models.costmap_net import build_model

    path = resolve_model(name_or_path)
    doc = load_model_file(path)
    try:
        net = build_model(doc["config"])
        net.load_state_dict(doc["state_dict"])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise ModelFileError(
            path, f"weights do not fit the network ({exc})".splitlines()[0]
        ) from exc
    net.to(device).eval()
    return net, FeatureNormalization.from_dict(doc["normalization"]), doc


def save_checkpoint(ckpt: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write a training checkpoint atomically (replacing the previous one)."""
    return _torch_save(ckpt, path, overwrite=True)


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a training checkpoint.

    Raises
    ------
    ModelFileError
        If it is not a Trailblazer training checkpoint.
    """
    p = Path(path)
    doc = _torch_load(p)
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
        raise ModelFileError(p, "not a Trailblazer training checkpoint")
    return dict(doc)


@dataclass(frozen=True)
class ShippedModel:
    """A model shipped in the package."""

    name: str
    path: Path
    card: Path | None
    default: bool


def _models_dir() -> Path:
    return package_data("models")


def shipped_models() -> list[ShippedModel]:
    """The models shipped in ``trailblazer/data/models`` (sorted by name)."""
    d = _models_dir()
    out = []
    for p in sorted(d.glob("*.pt")) if d.is_dir() else []:
        card = p.with_suffix(".md")
        out.append(
            ShippedModel(p.stem, p, card if card.is_file() else None, p.stem == DEFAULT_MODEL)
        )
    return out


def resolve_model(name_or_path: str | os.PathLike[str] | None) -> Path:
    """Path of a model given by shipped name or path (None: the default model).

    Raises
    ------
    ModelFileError
        If it is neither an existing file nor a shipped model's name.
    """
    if name_or_path is None:
        name_or_path = DEFAULT_MODEL
    s = str(name_or_path)
    p = Path(s)
    if p.is_file():
        return p
    for m in shipped_models():
        if m.name == s:
            return m.path
    names = ", ".join(m.name for m in shipped_models()) or "none"
    raise ModelFileError(p, f"no such model file, and not a shipped model (shipped: {names})")


def load_released_msfcn(path: str | os.PathLike[str]) -> Any:
    """The original released MSFCN weights as a ``ReleasedMSFCN`` (eval mode).

    Raises
    ------
    ModelFileError
        If the file is not such a checkpoint.
    """
    from trailblazer.models.costmap_net import ReleasedMSFCN

    p = Path(path)
    doc = _torch_load(p)
    if not isinstance(doc, dict):
        raise ModelFileError(p, "not a checkpoint dict")
    return ReleasedMSFCN.from_checkpoint(doc, source=str(p)).eval()


def read_model_card(model: ShippedModel) -> str:
    """Text of a shipped model's card ('' without one)."""
    if model.card is None:
        return ""
    try:
        return model.card.read_text()
    except OSError as exc:  # pragma: no cover
        raise InputFileError(model.card, f"unreadable model card ({exc})") from exc


def write_training_log(history: list[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Write the per-epoch history as CSV (atomically, replacing the previous log)."""
    import csv

    cols = ["epoch", "train_loss", "val_loss", "lr", "epoch_s", "elapsed_s"]
    with atomic_path(path, overwrite=True) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for row in history:
            w.writerow(row)
    return Path(path)


def write_json(doc: Any, path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Write JSON atomically; non-finite floats become null (strict JSON)."""
    import json
    import math

    def clean(v: Any) -> Any:
        if isinstance(v, float):
            return v if math.isfinite(v) else None
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(json.dumps(clean(doc), indent=1, allow_nan=False))
    return Path(path)
