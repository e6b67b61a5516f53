"""Saving and loading segmentation models (a directory) and training checkpoints.

A model directory holds

- ``config.json`` and ``model.safetensors``: the SegFormer, as written by
  ``transformers``' ``save_pretrained`` (loaded back offline, never from a hub);
- ``trailblazer.json``: ``kind`` (``"trailblazer-segformer"``), the bands the
  network was trained on (in order), their normalisation, the encoder preset,
  the superclass-table version and a training summary.

Files are written under temporary names and renamed, ``trailblazer.json``
last, so a directory is never left looking complete when it is not.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from trailblazer.errors import ModelFileError, OutputExistsError
from trailblazer.io.atomic import atomic_path
from trailblazer.segmentation.model import Segmenter, build_segformer
from trailblazer.segmentation.superclasses import TABLE_VERSION

__all__ = [
    "CHECKPOINT_FORMAT",
    "MODEL_KIND",
    "save_segmenter",
    "load_segmenter",
    "save_checkpoint",
    "load_checkpoint",
    "segmenter_from_checkpoint",
]

#: ``kind`` recorded in ``trailblazer.json``.
MODEL_KIND = "trailblazer-segformer"
#: ``format`` entry of a training checkpoint.
CHECKPOINT_FORMAT = "trailblazer-segformer-checkpoint-v1"
_META = "trailblazer.json"
_WEIGHTS = "model.safetensors"


def save_segmenter(
    segmenter: Any, directory: str | os.PathLike[str], *, overwrite: bool = False
) -> Path:
    """Save a :class:`~trailblazer.segmentation.model.Segmenter` to a directory.

    Parameters
    ----------
    segmenter : Segmenter
    directory : path-like
        Created if missing; other files in it (e.g. checkpoints) are kept.
    overwrite : bool
        Replace a model already saved there.

    Raises
    ------
    OutputExistsError
        If the directory already holds a model and ``overwrite`` is false.
    """

    d = Path(directory)
    if (d / _META).exists() and not overwrite:
        raise OutputExistsError(f"{d}: a model is already saved here (use --overwrite)")
    if d.exists() and not d.is_dir():
        raise ModelFileError(d, "exists and is not a directory")
    d.mkdir(parents=True, exist_ok=True)
    meta = {
        "kind": MODEL_KIND,
        "format_version": 1,
        "bands": list(segmenter.bands),
        "mean": list(segmenter.mean),
        "std": list(segmenter.std),
        "preset": segmenter.preset,
        "superclass_table": segmenter.table_version or TABLE_VERSION,
        "num_labels": int(segmenter.model.config.num_labels),
        "label_codes": "network channel k = semantic code k + 1",
        "info": segmenter.info,
    }
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-model-", dir=d))
    try:
        # The module's own state dict, as is (save_pretrained may rename keys to a legacy
        # layout); config.json is the usual transformers config.
        from safetensors.torch import save_file

        segmenter.model.config.to_json_file(str(tmp / "config.json"))
        state = {k: v.detach().contiguous().cpu() for k, v in segmenter.model.state_dict().items()}
        save_file(state, str(tmp / _WEIGHTS), metadata={"format": "pt"})
        (tmp / _META).write_text(json.dumps(meta, indent=2, default=str))
        names = [*sorted(p.name for p in tmp.iterdir() if p.name != _META), _META]
        for name in names:
            os.replace(tmp / name, d / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return d


def _read_meta(d: Path) -> dict[str, Any]:
    if not d.is_dir():
        raise ModelFileError(d, "is not a model directory")
    meta_path = d / _META
    if not meta_path.is_file():
        raise ModelFileError(d, f"not a Trailblazer segmentation model (no {_META})")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(meta_path, f"unreadable model description ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("kind") != MODEL_KIND:
        kind = meta.get("kind") if isinstance(meta, dict) else None
        raise ModelFileError(
            d, f"model kind is {kind!r}, expected {MODEL_KIND!r} (not a segmentation model)"
        )
    for key in ("bands", "mean", "std"):
        if not isinstance(meta.get(key), list):
            raise ModelFileError(meta_path, f"missing or malformed {key!r}")
    return meta


def load_segmenter(directory: str | os.PathLike[str], *, device: Any = "cpu") -> Any:
    """Load a model directory written by :func:`save_segmenter` (offline, weights only).

    Returns
    -------
    Segmenter

    Raises
    ------
    ModelFileError
        If the directory is not a Trailblazer segmentation model, or its config or
        weights are missing or do not fit together.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file
    from transformers import SegformerConfig

    d = Path(directory)
    meta = _read_meta(d)
    try:
        config = SegformerConfig.from_json_file(str(d / "config.json"))
    except (OSError, ValueError) as exc:
        raise ModelFileError(d / "config.json", f"unreadable SegFormer config ({exc})") from exc
    if getattr(config, "model_type", None) != "segformer":
        raise ModelFileError(d / "config.json", "config is not a SegFormer config")
    model = build_segformer(config)
    try:
        state = load_file(str(d / _WEIGHTS))
    except (OSError, SafetensorError) as exc:
        raise ModelFileError(d / _WEIGHTS, f"cannot load weights ({exc})") from exc
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        # Weights written by transformers' save_pretrained use its saved-key layout: let
        # transformers map them (local files only, nothing is downloaded).
        model = _from_pretrained_local(d, exc)
    model.eval()
    try:
        seg = Segmenter(
            model,
            tuple(meta["bands"]),
            tuple(meta["mean"]),
            tuple(meta["std"]),
            preset=str(meta.get("preset", "")),
            table_version=str(meta.get("superclass_table", "")),
            info=dict(meta.get("info") or {}),
        )
    except ValueError as exc:
        raise ModelFileError(d / _META, str(exc)) from exc
    return seg.to(device)


def _from_pretrained_local(d: Path, first_error: Exception) -> Any:
    from transformers import SegformerForSemanticSegmentation

    try:
        model = SegformerForSemanticSegmentation.from_pretrained(str(d), local_files_only=True)
    except (OSError, ValueError, RuntimeError) as exc:
        raise ModelFileError(d / _WEIGHTS, f"cannot load weights ({first_error})") from exc
    return model


def save_checkpoint(state: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write a training checkpoint atomically (replacing the previous one)."""
    import torch

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p, overwrite=True) as tmp:
        torch.save(state, tmp)
    return p


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` (``weights_only=True``).

    Raises
    ------
    ModelFileError
        If the file is unreadable or not a Trailblazer segmentation checkpoint.
    """
    import pickle

    import torch

    p = Path(path)
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, pickle.UnpicklingError, EOFError) as exc:
        raise ModelFileError(p, f"cannot read checkpoint ({exc})") from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ModelFileError(p, "not a Trailblazer segmentation checkpoint")
    return state


def segmenter_from_checkpoint(state: dict[str, Any], *, device: Any = "cpu") -> Any:
    """Rebuild the :class:`Segmenter` a checkpoint was made from (with its weights)."""
    from transformers import SegformerConfig

    cfg = json.loads(state["model_config"])
    meta = json.loads(state["meta"])
    model = build_segformer(SegformerConfig.from_dict(cfg))
    model.load_state_dict(state["model_state"])
    return Segmenter(
        model,
        tuple(meta["bands"]),
        tuple(meta["mean"]),
        tuple(meta["std"]),
        preset=meta["preset"],
        table_version=meta["table_version"],
    ).to(device)
