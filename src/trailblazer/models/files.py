"""Costmap model files, training checkpoints and the shipped-model registry.

A **model file** (``.pt``) is a dict of plain values and tensors, loadable with
``torch.load(..., weights_only=True)`` (every loader here passes it; a file holding
other Python objects is refused, and its code never runs)::

    {"format": "trailblazer-costmap-model", "version": 1,
     "state_dict": {...},                      # CostmapNet weights
     "config": CostmapNetConfig.to_dict(),
     "normalization": FeatureNormalization.to_dict(),
     "lethal_semantic": [2, 4, 5],             # codes planners treat as impassable
     "max_slope_deg": 25.0,                    # steeper cells impassable (None: no rule)
     "bands": ["semantic", "height", ...],     # stack bands read, in channel order
     "cell_size_m": 2.0,                       # resolution trained at (None: any)
     "metadata": {...}}                        # training data, command, seed, metrics

``bands`` (version 2) names the feature-stack bands the network reads, one input
channel each, in order (any of :data:`~trailblazer.features.normalize.INPUT_BANDS`;
``config["in_channels"]`` equals their number); a version-1 file has none and reads
:data:`~trailblazer.features.normalize.NETWORK_BANDS`. ``cell_size_m`` is the ground
resolution in metres the network was trained at: :func:`trailblazer.models.predict.predict_costmap`
resamples a stack of another cell size to it. None (and every version-1 file) means any
resolution.

A **checkpoint** (written every epoch by ``trailblazer train``) holds the
trainer's full state (:meth:`trailblazer.training.trainer.Trainer.checkpoint`).

Loading validates every field (types, ranges, that the weights fit the network
the config describes exactly and are finite): a damaged, foreign or hostile file
raises :class:`~trailblazer.errors.ModelFileError` naming the file and the field,
never another exception.

**Shipped models** live in ``trailblazer/data/models/<name>.pt`` with a model
card ``<name>.md`` beside each; ``sim`` is the default. ``--model`` takes a
shipped name or a path.
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Any

from trailblazer.devices import torch_device
from trailblazer.errors import InputError, InputFileError, ModelFileError
from trailblazer.features.normalize import (
    NETWORK_BANDS,
    FeatureNormalization,
    check_bands,
)
from trailblazer.io.atomic import atomic_path
from trailblazer.io.torch_files import load_weights_only
from trailblazer.resources import package_data
from trailblazer.semantic import LETHAL_SEMANTIC, SemanticClass

__all__ = [
    "MODEL_FORMAT",
    "MODEL_VERSION",
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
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
#: Newest model-file version this code reads (and the one it writes); 2 added ``bands`` and
#: ``cell_size_m``, version-1 files are read with their defaults.
MODEL_VERSION = 2
#: Newest training-checkpoint version this code reads (and the one it writes).
CHECKPOINT_VERSION = 1
#: The fields of a model file (see the module docstring).
_MODEL_FIELDS = (
    "format",
    "version",
    "state_dict",
    "config",
    "normalization",
    "lethal_semantic",
    "max_slope_deg",
    "bands",
    "cell_size_m",
    "metadata",
)
#: Name of the model used when ``--model`` is omitted.
DEFAULT_MODEL = "sim"


#: What to do with a model file that holds Python objects.
_MODEL_FIX = "re-save it with trailblazer (trailblazer train, or models.files.save_model_file)"
#: What to do with a file that is no model file at all (damaged, truncated, another format).
_MODEL_DAMAGED_FIX = (
    "use a model file written by trailblazer train, or a shipped model (trailblazer models list)"
)
#: What to do with a training checkpoint that is refused or unreadable.
_CHECKPOINT_FIX = "start the run again (trailblazer train ... --overwrite)"
#: What to do with weights that do not fit the network their config describes.
_WEIGHTS_FIX = "use the file trailblazer wrote with these weights and their config"


def _torch_load(
    path: Path,
    what: str = "model file",
    fix: str = _MODEL_FIX,
    damaged_fix: str = _MODEL_DAMAGED_FIX,
) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU; every failure a ModelFileError.

    See :func:`trailblazer.io.torch_files.load_weights_only`.
    """
    if not path.is_file():
        raise ModelFileError(path, f"{what} does not exist")
    return load_weights_only(
        path,
        what,
        fix,
        lambda exc: f"not a Trailblazer {what}: {_unreadable(path, exc)}; {damaged_fix}",
    )


def _unreadable(path: Path, exc: BaseException) -> str:
    """Why torch could not read ``path``, in words (for a file that is no torch file)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as err:
        return f"it cannot be read ({err.strerror or err})"
    if size == 0:
        return "the file is empty (0 bytes)"
    if head != b"PK\x03\x04":
        return "it is not a torch file (torch.save writes a zip archive; this is not one)"
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        return "it is a truncated or damaged zip archive"
    if not any(n.endswith("/data.pkl") for n in names):
        return "it is a zip archive but not a torch file (no data.pkl in it)"
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return f"it is a damaged torch file ({first.split('. ')[0][:120]})"


def _few(names: Sequence[str], n: int = 3) -> str:
    """Up to ``n`` names, and how many more."""
    shown = ", ".join(names[:n])
    return shown + (f" and {len(names) - n} more" if len(names) > n else "")


def _check_state_dict(
    source: object, state: Any, own: Mapping[str, Any], what: str = "weights"
) -> None:
    """Check that ``state`` fits a network whose own state dict is ``own``, exactly.

    Every key of ``own`` and no other; each a dense CPU tensor of the same shape and
    kind (floating point or not); every floating-point value finite.

    Parameters
    ----------
    source : str or path
        The file, named in error messages.
    state : object
        The state dict read from the file.
    own : mapping of str to torch.Tensor
        The network's own state dict (tensors on the ``meta`` device will do).
    what : str
        What ``state`` is, in messages (``"weights"``, ``"best weights"``...).

    Raises
    ------
    ModelFileError
        Naming the missing, unexpected or ill-shaped keys, or the first tensor in
        the file's order with a NaN or infinite value.
    """
    import torch

    if not isinstance(state, Mapping) or not all(isinstance(k, str) for k in state):
        raise ModelFileError(
            source, f"{what} must be a dict of named tensors, got {type(state).__name__}"
        )
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        parts = [f"missing {_few(missing)}"] if missing else []
        parts += [f"unexpected {_few(unexpected)}"] if unexpected else []
        raise ModelFileError(
            source,
            f"{what} do not fit the network its config describes ({'; '.join(parts)}): "
            f"they belong to another architecture or the file is damaged; {_WEIGHTS_FIX}",
        )
    for k, ref in own.items():
        t = state[k]
        if not isinstance(t, torch.Tensor) or t.layout != torch.strided or t.device.type != "cpu":
            kind = type(t).__name__ if not isinstance(t, torch.Tensor) else f"{t.layout} tensor"
            raise ModelFileError(
                source,
                f"{what} entry {k!r} is not a dense CPU tensor ({kind}); {_WEIGHTS_FIX}",
            )
        if t.is_complex() or t.is_floating_point() != ref.is_floating_point():
            raise ModelFileError(
                source,
                f"{what} entry {k!r} has dtype {t.dtype}, the network's is {ref.dtype}; "
                + _WEIGHTS_FIX,
            )
        if tuple(t.shape) != tuple(ref.shape):
            raise ModelFileError(
                source,
                f"{what} entry {k!r} has shape {tuple(t.shape)}, the network's is "
                f"{tuple(ref.shape)} (another architecture's weights?); {_WEIGHTS_FIX}",
            )
    for k, t in state.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise ModelFileError(
                source,
                f"{what} entry {k!r} holds {bad} non-finite value(s) (NaN or inf) of "
                f"{t.numel()}: the network is broken (a diverged training run?); "
                "retrain it or use another model file",
            )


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
    bands: Sequence[str] = NETWORK_BANDS,
    cell_size_m: float | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a model file atomically (see the module docstring).

    Parameters
    ----------
    bands : sequence of str
        The stack bands the network reads, in channel order (as many as
        ``config["in_channels"]``).
    cell_size_m : float, optional
        The ground resolution in metres it was trained at (None: any).

    Raises
    ------
    InputError
        If ``bands`` or ``cell_size_m`` would be refused when the file is loaded
        (nothing is written).
    """
    problem = _bands_problem(bands, config.get("in_channels")) or _cell_size_problem(cell_size_m)
    if problem is not None:
        raise InputError(f"{path}: model file not written: {problem}")
    doc = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()},
        "config": dict(config),
        "normalization": dict(normalization),
        "lethal_semantic": [int(c) for c in lethal_semantic],
        "max_slope_deg": None if max_slope_deg is None else float(max_slope_deg),
        "bands": list(bands),
        "cell_size_m": None if cell_size_m is None else float(cell_size_m),
        "metadata": dict(metadata or {}),
    }
    return _torch_save(doc, path, overwrite)


def _bands_problem(bands: Any, in_channels: Any) -> str | None:
    """What is wrong with a model's ``bands`` for a network of ``in_channels``; None if fine.

    The one check of the field, on saving and on loading.
    """
    if not isinstance(bands, (list, tuple)):
        return f"field 'bands' must be a list of band names, got {_short(bands)}"
    try:
        check_bands(bands, "field 'bands'")
    except InputError as exc:
        return str(exc)
    if in_channels != len(bands):
        return (
            f"field 'bands' names {len(bands)} band(s) ({', '.join(bands)}) but the network "
            f"reads {in_channels} input layers (config in_channels): one band per layer"
        )
    return None


def _cell_size_problem(v: Any) -> str | None:
    """What is wrong with a model's ``cell_size_m`` (None, or a positive finite number)."""
    if v is None or (_is_number(v) and v > 0):
        return None
    return (
        "field 'cell_size_m' must be None (any resolution) or a positive number of metres, "
        f"got {_short(v)}"
    )


def load_model_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate a model file.

    Every field is checked (see the module docstring): the config builds a
    :class:`~trailblazer.models.costmap_net.CostmapNet` whose state dict the
    weights fit exactly, every weight is finite, the normalisation's parameters
    are positive numbers, ``lethal_semantic`` holds semantic codes,
    ``max_slope_deg`` is an angle, ``bands`` names one known band per input channel and
    ``cell_size_m`` is None or a positive number of metres.

    Returns
    -------
    dict
        The file's fields, with the optional ones filled in (``lethal_semantic``
        defaults to :data:`~trailblazer.semantic.LETHAL_SEMANTIC`, ``max_slope_deg``
        to None, ``metadata`` to ``{}``) and ``config`` and ``normalization`` in
        their full dict forms.

    Raises
    ------
    ModelFileError
        If the file is missing, not a torch file, refused by ``weights_only``,
        not a Trailblazer costmap model, or any field is wrong (the message
        names the file and the field).
    """
    p = Path(path)
    doc = _torch_load(p)
    _check_model_fields(p, doc)
    return _model_doc(p, doc)


def _check_model_fields(p: Path, doc: Any) -> None:
    """The format, the version and the set of fields of a model file."""
    if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
        hint = ""
        if isinstance(doc, dict) and "model_state_dict" in doc:
            hint = " (it looks like a released MSFCN checkpoint: use load_released_msfcn)"
        elif isinstance(doc, dict) and doc.get("format") == CHECKPOINT_FORMAT:
            hint = " (it is a training checkpoint, not a model file)"
        raise ModelFileError(p, f"not a Trailblazer costmap model file{hint}; {_MODEL_DAMAGED_FIX}")
    version = doc.get("version", MODEL_VERSION)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ModelFileError(
            p, f"model file version must be a positive integer, got {version!r}; {_MODEL_FIX}"
        )
    if version > MODEL_VERSION:
        raise ModelFileError(
            p,
            f"model file version {version} is newer than this Trailblazer reads "
            f"({MODEL_VERSION}): upgrade Trailblazer",
        )
    unknown = sorted(str(k) for k in doc if k not in _MODEL_FIELDS)
    if unknown:
        raise ModelFileError(
            p,
            f"model file has unknown field(s) {unknown} (known: {list(_MODEL_FIELDS)}); "
            "re-save the model with trailblazer",
        )
    for key in ("state_dict", "config", "normalization"):
        if key not in doc:
            raise ModelFileError(p, f"model file lacks {key!r}; re-save it with trailblazer")


def _model_doc(p: Path, doc: dict[str, Any]) -> dict[str, Any]:
    """The validated fields of a model file (see :func:`load_model_file`)."""
    import torch

    from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig

    config = CostmapNetConfig.from_dict(doc["config"], source=p)
    norm = _normalization(p, doc["normalization"])
    lethal = _lethal_codes(p, doc.get("lethal_semantic", list(LETHAL_SEMANTIC)))
    max_slope = _max_slope(p, doc.get("max_slope_deg"))
    bands = doc.get("bands", list(NETWORK_BANDS))
    cell_size = doc.get("cell_size_m")
    problem = _bands_problem(bands, config.in_channels) or _cell_size_problem(cell_size)
    if problem is not None:
        raise ModelFileError(p, f"model file {problem}; re-save the model with trailblazer")
    metadata = doc.get("metadata", {})
    if not isinstance(metadata, dict) or not all(isinstance(k, str) for k in metadata):
        raise ModelFileError(
            p, f"model file field 'metadata' must be a dict, got {type(metadata).__name__}"
        )
    with torch.device("meta"):  # shapes only: nothing is allocated
        own = CostmapNet(config).state_dict()
    _check_state_dict(p, doc["state_dict"], own, "weights")
    return {
        **doc,
        "version": doc.get("version", MODEL_VERSION),
        "state_dict": dict(doc["state_dict"]),
        "config": config.to_dict(),
        "normalization": norm.to_dict(),
        "lethal_semantic": lethal,
        "max_slope_deg": max_slope,
        "bands": [str(b) for b in bands],
        "cell_size_m": None if cell_size is None else float(cell_size),
        "metadata": metadata,
    }


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _normalization(p: Path, d: Any) -> FeatureNormalization:
    """The model file's ``normalization``: known parameters, each a positive number."""
    names = [f.name for f in dataclass_fields(FeatureNormalization)]
    if not isinstance(d, dict) or d.get("kind", "FeatureNormalization") != "FeatureNormalization":
        raise ModelFileError(
            p,
            f"model file field 'normalization' must be a FeatureNormalization dict "
            f"(parameters {names}), got {_short(d)}; re-save the model with trailblazer",
        )
    unknown = sorted(str(k) for k in d if k != "kind" and k not in names)
    if unknown:
        raise ModelFileError(
            p,
            f"normalization has unknown parameter(s) {unknown} (known: {names}); "
            "re-save the model with trailblazer",
        )
    for k, v in d.items():
        if k != "kind" and not (_is_number(v) and v > 0):
            raise ModelFileError(
                p,
                f"normalization parameter {k!r} must be a positive number, got {_short(v)}; "
                "re-save the model with trailblazer",
            )
    return FeatureNormalization(**{k: float(v) for k, v in d.items() if k != "kind"})


def _lethal_codes(p: Path, codes: Any) -> list[int]:
    """The model file's ``lethal_semantic``: a list of semantic codes, sorted, unique."""
    known = {int(c): c.label for c in SemanticClass}
    ok = isinstance(codes, (list, tuple)) and all(
        isinstance(c, int) and not isinstance(c, bool) and c in known for c in codes
    )
    if not ok:
        table = ", ".join(f"{c} {name}" for c, name in known.items())
        raise ModelFileError(
            p,
            f"model file field 'lethal_semantic' must be a list of semantic codes ({table}), "
            f"got {_short(codes)}; re-save the model with trailblazer",
        )
    return sorted({int(c) for c in codes})


def _max_slope(p: Path, v: Any) -> float | None:
    """The model file's ``max_slope_deg``: None or an angle in (0, 90) degrees."""
    if v is None:
        return None
    if not (_is_number(v) and 0 < v < 90):
        raise ModelFileError(
            p,
            "model file field 'max_slope_deg' must be None or an angle between 0 and 90 "
            f"degrees, got {_short(v)}; re-save the model with trailblazer",
        )
    return float(v)


def _short(v: Any, limit: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= limit else r[: limit - 3] + "..."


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
        The dict is :func:`load_model_file`'s.

    Raises
    ------
    ModelFileError
        If the model is not found or its file is refused (see :func:`load_model_file`).
    InputError
        If ``device`` is not one this torch runs on (:func:`trailblazer.devices.torch_device`).
    """
    from trailblazer.models.costmap_net import build_model

    dev = torch_device(device)  # before the file is read
    path = resolve_model(name_or_path)
    doc = load_model_file(path)
    try:
        net = build_model(doc["config"])
        net.load_state_dict(doc["state_dict"])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise ModelFileError(
            path, f"weights do not fit the network ({exc})".splitlines()[0]
        ) from exc
    net.to(dev).eval()
    return net, FeatureNormalization.from_dict(doc["normalization"]), doc


def save_checkpoint(ckpt: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write a training checkpoint atomically (replacing the previous one)."""
    return _torch_save(ckpt, path, overwrite=True)


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate a training checkpoint.

    Everything :meth:`~trailblazer.training.trainer.Trainer.from_checkpoint` reads
    is checked: ``net_config`` builds a network whose state dict ``model`` (and
    ``best_state``) fit exactly, with finite weights; ``config['net']`` describes
    the same network; the optimizer state matches the network's parameters; the
    epoch, history, best validation loss and random state have their types.

    Raises
    ------
    ModelFileError
        If it is not a Trailblazer training checkpoint, or a field is wrong.
    """
    p = Path(path)
    doc = _torch_load(p, "training checkpoint", _CHECKPOINT_FIX, _CHECKPOINT_FIX)
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
        raise ModelFileError(p, f"not a Trailblazer training checkpoint; {_CHECKPOINT_FIX}")
    version = doc.get("version", CHECKPOINT_VERSION)
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version:
        raise ModelFileError(
            p, f"checkpoint version must be a positive integer, got {version!r}; {_CHECKPOINT_FIX}"
        )
    if version > CHECKPOINT_VERSION:
        raise ModelFileError(
            p, f"checkpoint version {version} is newer than this Trailblazer reads: upgrade it"
        )
    missing = [k for k in _CHECKPOINT_FIELDS if k not in doc]
    if missing:
        raise ModelFileError(p, f"training checkpoint lacks {_few(missing)}; {_CHECKPOINT_FIX}")
    _check_checkpoint_fields(p, doc)
    return dict(doc)


#: The fields :meth:`Trainer.checkpoint` writes (``best_state`` may be None).
_CHECKPOINT_FIELDS = (
    "config",
    "net_config",
    "epoch",
    "model",
    "optimizer",
    "history",
    "best_val",
    "best_state",
    "torch_rng",
)


def _check_checkpoint_fields(p: Path, doc: dict[str, Any]) -> None:
    """The fields of a training checkpoint (see :func:`load_checkpoint`)."""
    import torch

    from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig

    def bad(field: str, want: str, got: Any) -> ModelFileError:
        return ModelFileError(
            p, f"checkpoint field {field!r} must be {want}, got {_short(got)}; {_CHECKPOINT_FIX}"
        )

    net = CostmapNetConfig.from_dict(doc["net_config"], source=p)
    cfg = doc["config"]
    plain = (bool, int, float, str, type(None))
    if not isinstance(cfg, dict) or not all(
        isinstance(k, str) and (isinstance(v, plain) or k == "net") for k, v in cfg.items()
    ):
        raise bad("config", "a dict of training options", cfg)
    if "net" in cfg:
        if not isinstance(cfg["net"], dict):
            raise bad("config['net']", "a dict", cfg["net"])
        described = {**cfg["net"], "in_channels": net.in_channels}
        if CostmapNetConfig.from_dict(described, source=p) != net:
            raise bad("config['net']", "the network net_config describes", cfg["net"])
    epoch = doc["epoch"]
    if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
        raise bad("epoch", "an integer >= 0", epoch)
    history = doc["history"]
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise bad("history", "a list of dicts", history)
    best_val = doc["best_val"]
    if isinstance(best_val, bool) or not isinstance(best_val, (int, float)):
        raise bad("best_val", "a number", best_val)
    rng = doc["torch_rng"]
    want = torch.get_rng_state()
    if not isinstance(rng, torch.Tensor) or rng.dtype != want.dtype or rng.shape != want.shape:
        raise bad("torch_rng", f"a torch random state ({want.numel()} bytes)", rng)
    with torch.device("meta"):
        model = CostmapNet(net)
    own = model.state_dict()
    _check_state_dict(p, doc["model"], own, "checkpoint weights")
    if doc["best_state"] is not None:
        _check_state_dict(p, doc["best_state"], own, "checkpoint best weights")
    _check_optimizer(p, doc["optimizer"], [tuple(q.shape) for q in model.parameters()])


def _check_optimizer(p: Path, opt: Any, shapes: list[tuple[int, ...]]) -> None:
    """A torch optimizer state dict for parameters of these shapes, in order."""
    problem = None
    groups = opt.get("param_groups") if isinstance(opt, dict) else None
    state = opt.get("state") if isinstance(opt, dict) else None
    if not isinstance(groups, list) or not isinstance(state, dict):
        problem = "it is not a torch optimizer state (param_groups and state)"
    elif not all(isinstance(g, dict) and isinstance(g.get("params"), list) for g in groups):
        problem = "its param_groups are not dicts with params"
    else:
        ids = [i for g in groups for i in g["params"]]
        if len(ids) != len(shapes) or not all(isinstance(i, int) for i in ids):
            problem = f"it holds {len(ids)} parameters, the network has {len(shapes)}"
        else:
            shape_of = dict(zip(ids, shapes, strict=True))
            bad = [i for i, e in state.items() if not _fits_param(e, shape_of.get(i))]
            if bad:
                problem = f"its state for parameter {bad[0]!r} does not fit the network"
    if problem is not None:
        raise ModelFileError(p, f"checkpoint field 'optimizer': {problem}; {_CHECKPOINT_FIX}")


def _fits_param(entry: Any, shape: tuple[int, ...] | None) -> bool:
    """An optimizer's per-parameter state: numbers, None, scalars or tensors of ``shape``."""
    import torch

    if shape is None or not isinstance(entry, dict):
        return False
    for v in entry.values():
        if isinstance(v, torch.Tensor):
            if v.ndim and tuple(v.shape) != shape:
                return False
        elif not (v is None or isinstance(v, (int, float))):
            return False
    return True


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
    """Path of a model given by shipped name or path (None or ``"default"``: the default model,
    as a site config's ``[model] name = "default"`` says).

    Raises
    ------
    ModelFileError
        If it is neither an existing file nor a shipped model's name.
    """
    if name_or_path is None or (str(name_or_path) == "default" and not Path("default").is_file()):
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
    fix = "use the released file as published"
    doc = _torch_load(p, "released MSFCN checkpoint", fix, fix)
    if not isinstance(doc, dict):
        raise ModelFileError(p, "not a released MSFCN checkpoint (not a dict)")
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
