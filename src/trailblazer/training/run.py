"""End-to-end training and evaluation runs (what ``trailblazer train`` / ``eval`` call).

These functions read datasets and write checkpoints, logs, figures, model
files and reports through :mod:`trailblazer.io`; the numerical work is in
:mod:`~trailblazer.training.trainer` and :mod:`trailblazer.evaluation.metrics`.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trailblazer.errors import InputFileError, OutputExistsError
from trailblazer.evaluation.metrics import (
    HAND_TUNED_WEIGHTS,
    evaluate_costmaps,
    hand_tuned_costmap,
    predict_costmaps,
)
from trailblazer.features.normalize import FeatureNormalization
from trailblazer.io.atomic import check_output
from trailblazer.models.files import (
    load_checkpoint,
    load_costmap_model,
    resolve_model,
    save_checkpoint,
    save_model_file,
    write_json,
    write_training_log,
)
from trailblazer.semantic import LETHAL_SEMANTIC

if TYPE_CHECKING:
    from trailblazer.training.dataset import PathDataset
    from trailblazer.training.trainer import Trainer

__all__ = [
    "best_epoch",
    "check_run_dir",
    "epoch_writer",
    "fit_and_save",
    "git_commit",
    "model_metadata",
    "resume_trainer",
    "run_evaluation",
    "run_training",
    "set_threads",
    "trained_model_summary",
]

log = logging.getLogger(__name__)


def git_commit() -> str:
    """The source tree's git commit (``unknown`` outside a checkout)."""
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def check_run_dir(work: Path, *, overwrite: bool, create: bool = True) -> None:
    """Refuse to start a new run over an existing one in ``work``; create ``work``."""
    ckpt = work / "checkpoint.pt"
    if ckpt.exists() and not overwrite:
        raise OutputExistsError(
            f"{ckpt}: a training run exists (use --resume to continue it "
            "or --overwrite to start again)"
        )
    if not work.parent.is_dir():
        raise InputFileError(work, f"folder {work.parent} does not exist")
    if create:
        work.mkdir(exist_ok=True)


def resume_trainer(work: Path, *, epochs: int, device: str = "cpu") -> Trainer:
    """The :class:`~trailblazer.training.trainer.Trainer` saved in ``work/checkpoint.pt``."""
    from trailblazer.training.trainer import Trainer

    ckpt = work / "checkpoint.pt"
    if not ckpt.is_file():
        raise InputFileError(ckpt, "no checkpoint to resume from")
    trainer = Trainer.from_checkpoint(load_checkpoint(ckpt), device=device, epochs=epochs)
    log.info("resuming after epoch %d of %d", trainer.epoch, epochs)
    return trainer


def epoch_writer(work: Path, title: str) -> Callable[[Trainer], None]:
    """The ``on_epoch_end`` callback: checkpoint, ``log.csv`` and ``loss.png`` in ``work``."""
    from trailblazer.io.figures import save_figure
    from trailblazer.training.plots import loss_curve_figure

    def on_epoch_end(t: Trainer) -> None:
        save_checkpoint(t.checkpoint(), work / "checkpoint.pt")
        write_training_log(t.history, work / "log.csv")
        save_figure(loss_curve_figure(t.history, title), work / "loss.png", overwrite=True)

    return on_epoch_end


def _load_data(
    data: str | os.PathLike[str], limit: int | None, norm: Any, max_slope_deg: float | None = None
) -> tuple[dict[str, Any], Any]:
    from trailblazer.sim.files import read_sim_dataset
    from trailblazer.training.dataset import PathDataset

    doc, shard = read_sim_dataset(data, limit)
    cell = float(doc["config"]["cell_size_m"])
    return doc, PathDataset.from_shard(
        shard, cell_size_m=cell, norm=norm, max_slope_deg=max_slope_deg
    )


def _vehicle_max_slope(data: str | os.PathLike[str]) -> float | None:
    """The simulated vehicle's slope limit recorded in a dataset's manifest."""
    from trailblazer.sim.files import read_manifest

    veh = read_manifest(data).get("config", {}).get("vehicle", {})
    v = veh.get("max_slope_deg")
    return float(v) if v is not None else None


def set_threads(threads: int) -> None:
    """Use ``threads`` torch threads (0: leave the setting as is)."""
    if threads > 0:
        import torch

        torch.set_num_threads(int(threads))


def best_epoch(history: Sequence[dict[str, float]]) -> int:
    """Index of the epoch with the lowest validation loss.

    The last epoch when no validation loss is finite (no validation data); -1
    for an empty history.

    >>> best_epoch([{"val_loss": 0.3}, {"val_loss": 0.2}, {"val_loss": 0.25}])
    1
    >>> best_epoch([{"val_loss": float("nan")}, {"val_loss": float("nan")}])
    1
    """
    vals = [h["val_loss"] for h in history]
    if history and np.isfinite(vals).any():
        return int(np.nanargmin(vals))
    return len(history) - 1


def model_metadata(trainer: Trainer, head: dict[str, Any], kept: dict[str, Any]) -> dict[str, Any]:
    """Metadata of a trained model file.

    ``head`` (what it was trained on) comes first, then the run (command, commit,
    seed, configuration, epochs, training time), ``kept`` (the epoch whose weights
    are kept and its losses), the date and the torch version.
    """
    import torch

    cfg = trainer.config
    return {
        **head,
        "command": " ".join(["trailblazer", *sys.argv[1:]]) if sys.argv else "",
        "commit": git_commit(),
        "seed": cfg.seed,
        "train_config": cfg.to_dict(),
        "epochs": trainer.epoch,
        "train_seconds": round(sum(h["epoch_s"] for h in trainer.history), 1),
        **kept,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "torch": str(torch.__version__),
    }


def trained_model_summary(metadata: dict[str, Any]) -> dict[str, Any]:
    """The facts of a model file's metadata a report repeats (commit, seed, epochs, ...)."""
    return {k: metadata.get(k) for k in ("commit", "seed", "epochs", "train_seconds", "val_loss")}


def fit_and_save(
    trainer: Trainer,
    train: PathDataset,
    val: PathDataset,
    *,
    work: Path,
    title: str,
    save: Callable[[Trainer], Path],
    progress: Callable[[int, int, float], None] | None = None,
    time_budget_s: float | None = None,
) -> dict[str, Any]:
    """Train to the last epoch (or the time budget), then write the model file with ``save``.

    Checkpoint, ``log.csv`` and ``loss.png`` (``title``) go to ``work`` after every
    epoch (:func:`epoch_writer`). ``save(trainer)`` is called, and returns the model
    file written, only when all epochs are done.

    Returns
    -------
    dict
        ``{"finished": bool, "epoch": int, "history": [...], "model": path or None}``.
    """
    trainer.fit(
        train,
        val,
        on_epoch_end=epoch_writer(work, title),
        progress=progress,
        time_budget_s=time_budget_s,
    )
    finished = trainer.epoch >= trainer.config.epochs
    model_path = save(trainer) if finished else None
    if not finished:
        log.info(
            "stopped after epoch %d of %d: continue with --resume",
            trainer.epoch,
            trainer.config.epochs,
        )
    return {
        "finished": finished,
        "epoch": trainer.epoch,
        "history": trainer.history,
        "model": str(model_path) if model_path else None,
    }


def run_training(
    *,
    data: str | os.PathLike[str],
    output: str | os.PathLike[str],
    work_dir: str | os.PathLike[str],
    epochs: int,
    resume: bool = False,
    options: dict[str, Any] | None = None,
    limit: int | None = None,
    threads: int = 0,
    time_budget_s: float | None = None,
    overwrite: bool = False,
    device: str = "cpu",
    max_slope_deg: float | None = None,
) -> dict[str, Any]:
    """Train (or resume) on a simulated dataset; write the model file when all epochs are done.

    ``options`` are :class:`~trailblazer.training.trainer.TrainConfig` fields;
    ``max_slope_deg`` (None: the dataset vehicle's limit; 0: none) makes steeper
    cells impassable in training and in every use of the model. A new run
    refuses an existing ``output`` (unless ``overwrite``) before any work.

    Returns
    -------
    dict
        ``{"finished": bool, "epoch": int, "history": [...], "model": path or None}``.
    """
    set_threads(threads)
    work = Path(work_dir)
    norm = FeatureNormalization()
    if resume:
        trainer = resume_trainer(work, epochs=epochs, device=device)
    else:
        check_output(output, overwrite)
        check_run_dir(work, overwrite=overwrite, create=False)  # created once the data reads
        trainer = _new_sim_trainer(data, epochs, options or {}, max_slope_deg, device)
    cfg = trainer.config
    doc, ds = _load_data(data, limit, norm, cfg.max_slope_deg)
    if ds.channels != trainer.net_config.in_channels:
        raise InputFileError(
            data, f"{ds.channels} input layers, the network takes {trainer.net_config.in_channels}"
        )
    work.mkdir(exist_ok=True)
    train_ds, val_ds = ds.split(cfg.val_fraction, seed=cfg.seed)
    log.info("training on %d demonstrations, validating on %d", len(train_ds), len(val_ds))
    head = {
        "data": {
            "path": str(data),
            "seed": doc.get("seed"),
            "count": len(ds),
            "config": doc.get("config"),
        }
    }
    return fit_and_save(
        trainer,
        train_ds,
        val_ds,
        work=work,
        title="Costmap network training",
        save=lambda t: _save_sim_model(t, output, head, norm, overwrite=overwrite or resume),
        time_budget_s=time_budget_s,
    )


def _new_sim_trainer(
    data: str | os.PathLike[str],
    epochs: int,
    options: dict[str, Any],
    max_slope_deg: float | None,
    device: str,
) -> Trainer:
    from trailblazer.models.costmap_net import CostmapNetConfig
    from trailblazer.training.trainer import TrainConfig, Trainer

    slope = _vehicle_max_slope(data) if max_slope_deg is None else max_slope_deg
    cfg = TrainConfig(epochs=epochs, max_slope_deg=slope or None, **options)
    channels = CostmapNetConfig.from_dict(cfg.net).in_channels  # checked against the data
    return Trainer(cfg, channels=channels, device=device)


def _save_sim_model(
    trainer: Trainer,
    output: str | os.PathLike[str],
    head: dict[str, Any],
    norm: FeatureNormalization,
    *,
    overwrite: bool,
) -> Path:
    hist = trainer.history
    best = best_epoch(hist)
    kept = {
        "best_epoch": best + 1,
        "train_loss": hist[best]["train_loss"] if hist else None,
        "val_loss": hist[best]["val_loss"] if hist else None,
    }
    model_path = save_model_file(
        output,
        trainer.final_state(),
        config=trainer.net_config.to_dict(),
        normalization=norm.to_dict(),
        lethal_semantic=list(LETHAL_SEMANTIC),
        max_slope_deg=trainer.config.max_slope_deg,
        metadata=model_metadata(trainer, head, kept),
        overwrite=overwrite,
    )
    log.info(
        "wrote %s (best epoch %d, val loss %.5f)",
        model_path,
        best + 1,
        hist[best]["val_loss"] if hist else float("nan"),
    )
    return model_path


def run_evaluation(
    *,
    model: str | None,
    data: str | os.PathLike[str],
    output: str | os.PathLike[str] | None,
    limit: int | None = None,
    history: bool = True,
    threads: int = 0,
    overwrite: bool = False,
    device: str = "cpu",
) -> dict[str, Any]:
    """Evaluate a model and the baselines on a dataset; write the JSON report.

    An existing ``output`` is refused (unless ``overwrite``) before any work.
    """
    if output is not None:
        check_output(output, overwrite)
    set_threads(threads)
    net, norm, mdoc = load_costmap_model(model, device=device)
    doc, ds = _load_data(data, limit, norm, mdoc.get("max_slope_deg"))
    x = ds.images.astype(np.float32)
    maps = {
        "model": predict_costmaps(net, x, device=device),
        "hand_tuned": hand_tuned_costmap(x),
        "true_cost": np.asarray(ds.true_cost, dtype=np.float64),
    }
    res = evaluate_costmaps(
        maps,
        true_cost=np.asarray(ds.true_cost),
        free=ds.free,
        paths=ds.paths,
        expert_cost=ds.expert_cost,
        cell_size_m=ds.cell_size_m,
        history=history,
    )
    report = {
        "model": str(resolve_model(model)),
        "model_metadata": trained_model_summary(mdoc.get("metadata", {})),
        "data": {"path": str(data), "seed": doc.get("seed"), "count": len(ds)},
        "hand_tuned_weights": HAND_TUNED_WEIGHTS,
        "max_slope_deg": mdoc.get("max_slope_deg"),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        **res,
    }
    if output is not None:
        write_json(report, output, overwrite)
    return {**report, "summary": _clean_summary(report["summary"])}


def _clean_summary(summary: dict[str, Any]) -> dict[str, Any]:
    import math

    return {
        m: {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in s.items()}
        for m, s in summary.items()
    }
