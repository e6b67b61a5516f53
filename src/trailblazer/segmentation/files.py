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
import math
import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from trailblazer.errors import ModelFileError, OutputExistsError
from trailblazer.io.atomic import StagedOutputs, atomic_path
from trailblazer.io.torch_files import load_weights_only
from trailblazer.segmentation.flair import FLAIR_BANDS
from trailblazer.segmentation.model import MIT_PRESETS, NUM_LABELS, Segmenter, build_segformer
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
    with StagedOutputs(d, "model") as staging:
        # The module's own state dict, as is (save_pretrained may rename keys to a legacy
        # layout); config.json is the usual transformers config.
        from safetensors.torch import save_file

        tmp = staging.path
        segmenter.model.config.to_json_file(str(tmp / "config.json"))
        state = {k: v.detach().contiguous().cpu() for k, v in segmenter.model.state_dict().items()}
        save_file(state, str(tmp / _WEIGHTS), metadata={"format": "pt"})
        (tmp / _META).write_text(json.dumps(meta, indent=2, default=str))
        names = [*sorted(p.name for p in tmp.iterdir() if p.name != _META), _META]
        staging.commit({name: tmp / name for name in names})  # the description last
    return d


def _read_meta(d: Path) -> dict[str, Any]:
    """The validated ``trailblazer.json`` of a model directory."""
    if not d.is_dir():
        raise ModelFileError(d, "is not a model directory")
    meta_path = d / _META
    if not meta_path.is_file():
        raise ModelFileError(d, f"not a Trailblazer segmentation model (no {_META})")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ModelFileError(meta_path, f"unreadable model description ({exc}){_FIX}") from None
    if not isinstance(meta, dict) or meta.get("kind") != MODEL_KIND:
        kind = meta.get("kind") if isinstance(meta, dict) else None
        raise ModelFileError(
            d, f"model kind is {kind!r}, expected {MODEL_KIND!r} (not a segmentation model)"
        )
    unknown = sorted(k for k in meta if k not in _META_FIELDS)
    if unknown:
        raise ModelFileError(
            meta_path, f"unknown field(s) {unknown} (known: {sorted(_META_FIELDS)}){_FIX}"
        )
    for key in ("bands", "mean", "std"):
        if key not in meta:
            raise ModelFileError(meta_path, f"missing {key!r}{_FIX}")
    _check_bands(meta_path, meta["bands"], meta["mean"], meta["std"])
    for key, want in _META_FIELDS.items():
        if key in meta and want is not None and not isinstance(meta[key], want):
            raise ModelFileError(
                meta_path, f"field {key!r} must be a {want.__name__}, got {_short(meta[key])}{_FIX}"
            )
    _check_labels(meta_path, meta)
    return meta


#: What to do with a damaged model directory.
_FIX = "; save the model again with trailblazer segment train"
#: The fields of ``trailblazer.json`` and their types (None: checked on their own).
_META_FIELDS: dict[str, type | None] = {
    "kind": str,
    "format_version": None,
    "bands": None,
    "mean": None,
    "std": None,
    "preset": str,
    "superclass_table": str,
    "num_labels": None,
    "label_codes": str,
    "info": dict,
}


def _short(v: Any, limit: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_bands(source: Path, bands: Any, mean: Any, std: Any) -> None:
    """Known, unique band names, with one finite mean and one positive std each."""
    if (
        not isinstance(bands, list)
        or not bands
        or not all(isinstance(b, str) and b in FLAIR_BANDS for b in bands)
        or len(set(bands)) != len(bands)
    ):
        raise ModelFileError(
            source,
            f"'bands' must be a list of distinct band names from {list(FLAIR_BANDS)}, "
            f"got {_short(bands)}{_FIX}",
        )
    for key, values, positive in (("mean", mean, False), ("std", std, True)):
        if (
            not isinstance(values, list)
            or len(values) != len(bands)
            or not all(_is_number(v) and (v > 0 or not positive) for v in values)
        ):
            what = "positive numbers" if positive else "finite numbers"
            raise ModelFileError(
                source,
                f"{key!r} must be a list of {len(bands)} {what} (one per band), "
                f"got {_short(values)}{_FIX}",
            )


def _check_labels(meta_path: Path, meta: dict[str, Any]) -> None:
    """The format version, preset, superclass table and label count of a description."""
    version = meta.get("format_version", 1)
    if isinstance(version, bool) or version != 1:
        raise ModelFileError(
            meta_path, f"format_version {version!r} is not 1: upgrade Trailblazer{_FIX}"
        )
    preset = meta.get("preset", "")
    if preset and preset not in MIT_PRESETS:
        raise ModelFileError(
            meta_path, f"unknown preset {preset!r} (presets: {sorted(MIT_PRESETS)}){_FIX}"
        )
    table = meta.get("superclass_table", "")
    if table and table != TABLE_VERSION:
        raise ModelFileError(
            meta_path,
            f"labels follow superclass table {table!r}; this Trailblazer knows "
            f"{TABLE_VERSION!r}: use a model trained on it",
        )
    n = meta.get("num_labels", NUM_LABELS)
    if isinstance(n, bool) or n != NUM_LABELS:
        raise ModelFileError(
            meta_path,
            f"num_labels must be {NUM_LABELS} (semantic codes 1-5), got {_short(n)}{_FIX}",
        )


def load_segmenter(directory: str | os.PathLike[str], *, device: Any = "cpu") -> Any:
    """Load a model directory written by :func:`save_segmenter` (offline, weights only).

    Every field of ``trailblazer.json`` is checked (known band names, one mean
    and one positive std per band, preset, superclass table, label count), and
    the weights must fit the network ``config.json`` describes exactly: the same
    keys (in the module's own layout, or in the layout transformers'
    ``save_pretrained`` writes), shapes and kinds, every value finite.
    Transformers' own loading report is silenced: a problem is an error.

    Returns
    -------
    Segmenter

    Raises
    ------
    ModelFileError
        If the directory is not a Trailblazer segmentation model, or its config or
        weights are missing, damaged or do not fit together (the message names the
        directory and a few keys).
    """
    d = Path(directory)
    meta = _read_meta(d)
    config = _read_config(d, len(meta["bands"]))
    model = _load_weights(d, config)
    model.eval()
    info = dict(meta.get("info") or {})
    return _segmenter(model, meta, "superclass_table", d / _META, info).to(device)


def _segmenter(
    model: Any,
    meta: dict[str, Any],
    table_key: str,
    source: Path,
    info: dict[str, Any] | None = None,
) -> Any:
    """The :class:`Segmenter` of ``model`` with the bands, normalisation and preset of ``meta``.

    ``table_key`` names the field holding the superclass-table version (a model
    description and a checkpoint name it differently).
    """
    try:
        return Segmenter(
            model,
            tuple(meta["bands"]),
            tuple(meta["mean"]),
            tuple(meta["std"]),
            preset=str(meta.get("preset", "")),
            table_version=str(meta.get(table_key, "")),
            info=info or {},
        )
    except ValueError as exc:
        raise ModelFileError(source, str(exc)) from None


#: Most encoder stages and blocks a config may ask for (mit-b5 has 4 and 52).
_MAX_STAGES, _MAX_BLOCKS = 8, 256
_STAGE_LISTS = (
    "depths",
    "hidden_sizes",
    "num_attention_heads",
    "patch_sizes",
    "strides",
    "sr_ratios",
    "mlp_ratios",
)


def _segformer_config(source: Path, values: Any, num_bands: int) -> Any:
    """A ``SegformerConfig`` from its dict form, checked to build a network of the right size.

    Module counts are bounded before anything is built (a hostile config could ask
    for millions of blocks); the input channels and labels must be what the
    description says.
    """
    from transformers import SegformerConfig

    if not isinstance(values, dict) or values.get("model_type") != "segformer":
        raise ModelFileError(source, "config is not a SegFormer config" + _FIX)
    try:
        with _quiet_transformers():
            config = SegformerConfig.from_dict(values)
    except Exception as exc:  # transformers' strict validation raises several kinds
        raise ModelFileError(
            source, f"unreadable SegFormer config ({_first_line(exc)}){_FIX}"
        ) from None
    n = config.num_encoder_blocks
    lists = [getattr(config, k, None) for k in _STAGE_LISTS]
    if (
        isinstance(n, bool)
        or not isinstance(n, int)
        or not 1 <= n <= _MAX_STAGES
        or not all(isinstance(v, list) and len(v) == n for v in lists)
        or not all(isinstance(x, int) and not isinstance(x, bool) for x in config.depths)
        or not 1 <= sum(config.depths) <= _MAX_BLOCKS
        or min(config.depths) < 1
    ):
        raise ModelFileError(
            source,
            f"config's encoder stages are inconsistent or too many (num_encoder_blocks "
            f"{_short(n)}, depths {_short(config.depths)}; each of {list(_STAGE_LISTS)} "
            f"must list one value per stage, at most {_MAX_BLOCKS} blocks in all){_FIX}",
        )
    if config.num_channels != num_bands or config.num_labels != NUM_LABELS:
        raise ModelFileError(
            source,
            f"config reads {config.num_channels} bands into {config.num_labels} labels; the "
            f"description has {num_bands} bands and the network needs {NUM_LABELS} labels{_FIX}",
        )
    return config


def _read_config(d: Path, num_bands: int) -> Any:
    path = d / "config.json"
    try:
        values = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ModelFileError(path, f"unreadable SegFormer config ({exc}){_FIX}") from None
    return _segformer_config(path, values, num_bands)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0][:160] if text else type(exc).__name__


def _few(names: list[str], n: int = 3) -> str:
    shown = ", ".join(names[:n])
    return shown + (f" and {len(names) - n} more" if len(names) > n else "")


def _network_tensors(config: Any, source: Path) -> dict[str, tuple[tuple[int, ...], bool]]:
    """Shape and floating-point kind of each state-dict entry of the config's network.

    Built on the ``meta`` device: nothing is allocated, whatever sizes the config asks.
    """
    import torch
    from transformers import SegformerForSemanticSegmentation

    try:
        with _quiet_transformers(), torch.device("meta"):
            net = SegformerForSemanticSegmentation(config)
    except Exception as exc:  # an inconsistent config fails inside transformers
        raise ModelFileError(
            source, f"config does not build a SegFormer ({_first_line(exc)}){_FIX}"
        ) from None
    return {k: (tuple(v.shape), v.is_floating_point()) for k, v in net.state_dict().items()}


def _weights_header(path: Path) -> dict[str, tuple[tuple[int, ...], bool]]:
    """Shape and floating-point kind of each tensor of a safetensors file (header only)."""
    from safetensors import safe_open

    if not path.is_file():
        raise ModelFileError(path, f"no weights file{_FIX}")
    try:
        with safe_open(str(path), framework="pt") as f:
            out = {}
            for k in f.keys():
                sl = f.get_slice(k)
                out[k] = (tuple(sl.get_shape()), sl.get_dtype().startswith(("F", "BF")))
    except Exception as exc:  # a damaged header fails in safetensors' Rust code
        raise ModelFileError(
            path,
            f"cannot load weights: not a safetensors file or damaged ({_first_line(exc)}){_FIX}",
        ) from None
    return out


def _fit_problem(
    header: dict[str, tuple[tuple[int, ...], bool]],
    own: dict[str, tuple[tuple[int, ...], bool]],
) -> str | None:
    """How the file's tensors differ from the network's (keys, shapes, kinds), or None."""
    missing = [k for k in own if k not in header]
    unexpected = [k for k in header if k not in own]
    if missing or unexpected:
        parts = [f"missing {_few(missing)}"] if missing else []
        parts += [f"unexpected {_few(unexpected)}"] if unexpected else []
        return "; ".join(parts)
    for k, (shape, floating) in own.items():
        if header[k][0] != shape:
            return f"{k} has shape {header[k][0]}, the network's is {shape}"
        if header[k][1] != floating:
            return f"{k} is {'not ' if floating else ''}floating point, unlike the network's"
    return None


def _not_fitting(d: Path, problem: str) -> ModelFileError:
    return ModelFileError(
        d,
        f"the weights in {_WEIGHTS} do not fit the SegFormer config.json describes "
        f"({problem}): the folder mixes files of different models or is damaged{_FIX}",
    )


def _load_weights(d: Path, config: Any) -> Any:
    """The SegFormer of ``config`` holding exactly the weights of ``d/model.safetensors``."""
    header = _weights_header(d / _WEIGHTS)
    if not header:
        raise ModelFileError(d / _WEIGHTS, f"holds no weights{_FIX}")
    own = _network_tensors(config, d / "config.json")
    problem = _fit_problem(header, own)
    if set(header) != set(own):
        # Not the module's own layout: transformers' save_pretrained layout (which only
        # transformers maps), if the file holds as many values as the network.
        n_file = sum(math.prod(s) for s, _ in header.values())
        n_own = sum(math.prod(s) for s, _ in own.values())
        if n_file != n_own:
            raise _not_fitting(d, f"{n_file} weight values for the network's {n_own}; {problem}")
        return _from_pretrained_local(d)
    if problem is not None:
        raise _not_fitting(d, problem)
    from safetensors.torch import load_file

    try:
        state = load_file(str(d / _WEIGHTS))
    except Exception as exc:  # damaged tensor data fails in safetensors' Rust code
        raise ModelFileError(
            d / _WEIGHTS, f"cannot load weights ({_first_line(exc)}){_FIX}"
        ) from None
    _check_finite(d / _WEIGHTS, state)
    model = build_segformer(config)
    model.load_state_dict(state, strict=True)
    return model


def _check_finite(source: Path, state: Any) -> None:
    """Every floating-point tensor of a state dict finite (else name the first bad one)."""
    import torch

    for k, t in state.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise ModelFileError(
                source,
                f"weight {k!r} holds {int((~torch.isfinite(t)).sum())} non-finite value(s) "
                "(NaN or inf): the network is broken (a diverged training run?); retrain it "
                "or use another model",
            )


@contextmanager
def _quiet_transformers() -> Iterator[None]:
    """Silence transformers' logging, progress bars and warnings (restored after).

    Its loading report and config notes would print to stderr; here every problem
    is an error instead.
    """
    from transformers.utils import logging as hf_logging_module

    hf_logging: Any = hf_logging_module  # untyped
    verbosity, bars = hf_logging.get_verbosity(), hf_logging.is_progress_bar_enabled()
    hf_logging.set_verbosity_error()
    hf_logging.disable_progress_bar()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        hf_logging.set_verbosity(verbosity)
        if bars:
            hf_logging.enable_progress_bar()


def _from_pretrained_local(d: Path) -> Any:
    """Weights in transformers' saved-key layout, mapped by transformers (local files only).

    Strict: a missing, unexpected or ill-shaped key is an error, and transformers'
    own loading report and progress bar are silenced (restored afterwards).
    """
    import torch
    from transformers import SegformerForSemanticSegmentation

    try:
        with _quiet_transformers():
            loaded: Any = SegformerForSemanticSegmentation.from_pretrained(
                str(d),
                local_files_only=True,
                use_safetensors=True,
                output_loading_info=True,
                dtype=torch.float32,
            )
        model, info = loaded
    except Exception as exc:  # transformers raises several kinds on files that do not fit
        raise _not_fitting(d, _first_line(exc)) from None
    parts = [
        f"{what} {_few(sorted(str(k) for k in info.get(key) or []))}"
        for key, what in (
            ("missing_keys", "missing"),
            ("unexpected_keys", "unexpected"),
            ("mismatched_keys", "ill-shaped"),
            ("error_msgs", "errors"),
        )
        if info.get(key)
    ]
    if parts:
        raise _not_fitting(d, "; ".join(parts))
    _check_finite(d / _WEIGHTS, model.state_dict())
    return model


def save_checkpoint(state: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write a training checkpoint atomically (replacing the previous one)."""
    import torch

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p, overwrite=True) as tmp:
        torch.save(state, tmp)
    return p


_CKPT_FIX = "; start the training again (without --resume)"


def _torch_load(p: Path) -> Any:
    """``torch.load(p, weights_only=True)``; every failure a ModelFileError in plain words.

    See :func:`trailblazer.io.torch_files.load_weights_only`.
    """
    if not p.is_file():
        raise ModelFileError(p, "checkpoint does not exist")

    def damaged(exc: BaseException) -> str:
        why = "the file is empty" if p.stat().st_size == 0 else _first_line(exc)
        return f"cannot read checkpoint: damaged or not a torch file ({why}){_CKPT_FIX}"

    return load_weights_only(p, "segmentation checkpoint", _CKPT_FIX.removeprefix("; "), damaged)


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate a checkpoint written by :func:`save_checkpoint` (``weights_only=True``).

    The JSON fields (``model_config``, ``meta``, ``history``, ``train_config``) are
    parsed and checked (a SegFormer config of the right size, known bands with their
    normalisation), the epoch is a count, the weights finite tensors.

    Raises
    ------
    ModelFileError
        If the file is unreadable, refused, not a Trailblazer segmentation
        checkpoint, or a field is wrong (the message names the file and the field).
    """
    p = Path(path)
    state = _torch_load(p)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ModelFileError(p, f"not a Trailblazer segmentation checkpoint{_CKPT_FIX}")
    epoch = state.get("epoch")
    if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
        raise ModelFileError(
            p, f"field 'epoch' must be an integer >= 0, got {_short(epoch)}{_CKPT_FIX}"
        )
    meta = _json_field(p, state, "meta", dict)
    for key in ("bands", "mean", "std"):
        if key not in meta:
            raise ModelFileError(p, f"field 'meta' lacks {key!r}{_CKPT_FIX}")
    _check_bands(p, meta["bands"], meta["mean"], meta["std"])
    for key in ("preset", "table_version"):
        if not isinstance(meta.get(key, ""), str):
            raise ModelFileError(
                p, f"meta {key!r} must be a string, got {_short(meta[key])}{_CKPT_FIX}"
            )
    _segformer_config(p, _json_field(p, state, "model_config", dict), len(meta["bands"]))
    history = _json_field(p, state, "history", list)
    if not all(isinstance(h, dict) for h in history):
        raise ModelFileError(p, f"field 'history' must list one dict per epoch{_CKPT_FIX}")
    _json_field(p, state, "train_config", dict)
    weights = state.get("model_state")
    if not isinstance(weights, dict) or not all(_is_tensor(t) for t in weights.values()):
        raise ModelFileError(p, f"field 'model_state' must be a dict of tensors{_CKPT_FIX}")
    _check_finite(p, weights)
    opt = state.get("optimizer_state")
    if not (
        isinstance(opt, dict)
        and isinstance(opt.get("state"), dict)
        and isinstance(opt.get("param_groups"), list)
    ):
        raise ModelFileError(p, f"field 'optimizer_state' is not an optimizer state{_CKPT_FIX}")
    return state


def _is_tensor(t: Any) -> bool:
    import torch

    return isinstance(t, torch.Tensor) and t.layout == torch.strided and t.device.type == "cpu"


def _json_field(p: Path, state: dict[str, Any], key: str, kind: type) -> Any:
    """A checkpoint field holding JSON text, parsed, of type ``kind``."""
    text = state.get(key)
    try:
        value = json.loads(text) if isinstance(text, str) else None
    except (ValueError, RecursionError):
        value = None
    if not isinstance(value, kind):
        raise ModelFileError(
            p, f"field {key!r} must be a JSON {kind.__name__}, got {_short(text)}{_CKPT_FIX}"
        )
    return value


def segmenter_from_checkpoint(
    state: dict[str, Any], *, device: Any = "cpu", source: str | os.PathLike[str] | None = None
) -> Any:
    """Rebuild the :class:`Segmenter` a checkpoint was made from (with its weights).

    Parameters
    ----------
    state : dict
        A checkpoint from :func:`load_checkpoint`.
    device : str or torch.device
    source : path, optional
        The checkpoint file, named in error messages.

    Raises
    ------
    ModelFileError
        If the weights do not fit the network the checkpoint's config describes.
    """
    src = Path(source) if source is not None else Path("<segmentation checkpoint>")
    meta = json.loads(state["meta"])
    config = _segformer_config(src, json.loads(state["model_config"]), len(meta["bands"]))
    own = _network_tensors(config, src)
    weights = state["model_state"]
    header = {k: (tuple(t.shape), t.is_floating_point()) for k, t in weights.items()}
    problem = _fit_problem(header, own)
    if problem is not None:
        raise ModelFileError(
            src, f"the checkpoint's weights do not fit its SegFormer config ({problem}){_CKPT_FIX}"
        )
    model = build_segformer(config)
    model.load_state_dict(weights, strict=True)
    return _segmenter(model, meta, "table_version", src).to(device)
