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
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputFileError, OutputExistsError
from trailblazer.evaluation.metrics import (
    HAND_TUNED_WEIGHTS,
    evaluate_costmaps,
    hand_tuned_costmap,
    predict_costmaps,
)
from trailblazer.features.normalize import FeatureNormalization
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

__all__ = [
    "run_training",
    "run_evaluation",
    "git_commit",
    "check_run_dir",
    "resume_trainer",
    "epoch_writer",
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


def resume_trainer(work: Path, *, epochs: int, device: str = "cpu") -> Any:
    """The :class:`~trailblazer.training.trainer.Trainer` saved in ``work/checkpoint.pt``."""
    from trailblazer.training.trainer import Trainer

    ckpt = work / "checkpoint.pt"
    if not ckpt.is_file():
        raise InputFileError(ckpt, "no checkpoint to resume from")
    trainer = Trainer.from_checkpoint(load_checkpoint(ckpt), device=device, epochs=epochs)
    log.info("resuming after epoch %d of %d", trainer.epoch, epochs)
    return trainer


def epoch_writer(work: Path, title: str) -> Any:
    """The ``on_epoch_end`` callback: checkpoint, ``log.csv`` and ``loss.png`` in ``work``."""
    from trailblazer.io.figures import save_figure
    from trailblazer.training.plots import loss_curve_figure

    def on_epoch_end(t: Any) -> None:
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
    """Train (or resume) and write the model file when all epochs are done.

    ``max_slope_deg`` (None: the dataset vehicle's limit; 0: none) makes steeper
    cells impassable in training and in every use of the model.

    Returns
    -------
    dict
        ``{"finished": bool, "epoch": int, "history": [...], "model": path or None}``.
    """
    import torch

    from trailblazer.models.costmap_net import CostmapNetConfig
    from trailblazer.training.trainer import TrainConfig, Trainer

    if threads > 0:
        torch.set_num_threads(int(threads))
    work = Path(work_dir)
    norm = FeatureNormalization()
    if resume:
        trainer = resume_trainer(work, epochs=epochs, device=device)
    else:
        check_run_dir(work, overwrite=overwrite, create=False)  # created once the data reads
        slope = _vehicle_max_slope(data) if max_slope_deg is None else max_slope_deg
        cfg = TrainConfig(epochs=epochs, max_slope_deg=slope or None, **(options or {}))
        channels = CostmapNetConfig.from_dict(cfg.net).in_channels  # checked against the data
        trainer = Trainer(cfg, channels=channels, device=device)
    cfg = trainer.config
    doc, ds = _load_data(data, limit, norm, cfg.max_slope_deg)
    if ds.channels != trainer.net_config.in_channels:
        raise InputFileError(
            data, f"{ds.channels} input layers, the network takes {trainer.net_config.in_channels}"
        )
    work.mkdir(exist_ok=True)
    train_ds, val_ds = ds.split(cfg.val_fraction, seed=cfg.seed)
    log.info("training on %d demonstrations, validating on %d", len(train_ds), len(val_ds))

    trainer.fit(
        train_ds,
        val_ds,
        on_epoch_end=epoch_writer(work, "Costmap network training"),
        time_budget_s=time_budget_s,
    )
    finished = trainer.epoch >= cfg.epochs
    model_path = None
    if finished:
        hist = trainer.history
        best = int(np.nanargmin([h["val_loss"] for h in hist])) if hist else -1
        meta = {
            "data": {
                "path": str(data),
                "seed": doc.get("seed"),
                "count": len(ds),
                "config": doc.get("config"),
            },
            "command": " ".join(["trailblazer", *sys.argv[1:]]) if sys.argv else "",
            "commit": git_commit(),
            "seed": cfg.seed,
            "train_config": cfg.to_dict(),
            "epochs": trainer.epoch,
            "train_seconds": round(sum(h["epoch_s"] for h in hist), 1),
            "best_epoch": best + 1,
            "train_loss": hist[best]["train_loss"] if hist else None,
            "val_loss": hist[best]["val_loss"] if hist else None,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "torch": str(torch.__version__),
        }
        model_path = save_model_file(
            output,
            trainer.final_state(),
            config=trainer.net_config.to_dict(),
            normalization=norm.to_dict(),
            lethal_semantic=list(LETHAL_SEMANTIC),
            max_slope_deg=cfg.max_slope_deg,
            metadata=meta,
            overwrite=overwrite or resume,
        )
        log.info(
            "wrote %s (best epoch %d, val loss %.5f)",
            model_path,
            best + 1,
            hist[best]["val_loss"] if hist else float("nan"),
        )
    else:
        log.info("stopped after epoch %d of %d: continue with --resume", trainer.epoch, cfg.epochs)
    return {
        "finished": finished,
        "epoch": trainer.epoch,
        "history": trainer.history,
        "model": str(model_path) if model_path else None,
    }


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
    """Evaluate a model and the baselines on a dataset; write the JSON report."""
    import torch

    if threads > 0:
        torch.set_num_threads(int(threads))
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
        "model_metadata": {
            k: mdoc.get("metadata", {}).get(k)
            for k in ("commit", "seed", "epochs", "train_seconds", "val_loss")
        },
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
