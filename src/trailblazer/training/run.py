"""End-to-end training and evaluation runs (what ``trailblazer train`` / ``eval`` call).

These functions read datasets and write checkpoints, logs, figures, model
files and reports through :mod:`trailblazer.io`; the numerical work is in
:mod:`~trailblazer.training.trainer` and :mod:`trailblazer.evaluation.metrics`.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import numbers
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from trailblazer.errors import (
    ConfigError,
    InputError,
    InputFileError,
    ModelFileError,
    OutputExistsError,
    TrailblazerError,
)
from trailblazer.evaluation.metrics import (
    HAND_TUNED_WEIGHTS,
    evaluate_costmaps,
    hand_tuned_costmap,
    predict_costmaps,
)
from trailblazer.features.normalize import NETWORK_BANDS, FeatureNormalization
from trailblazer.io.atomic import check_output, deferred_signals, write_failure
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
    from trailblazer.training.trainer import TrainConfig, Trainer

__all__ = [
    "MAX_THREADS",
    "RunFolder",
    "best_epoch",
    "check_crop",
    "check_run_dir",
    "check_resumed_run",
    "check_run_options",
    "epoch_writer",
    "fit_and_save",
    "git_commit",
    "model_metadata",
    "resume_trainer",
    "run_evaluation",
    "run_training",
    "set_threads",
    "trained_model_summary",
    "write_run_log",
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
    """The :class:`~trailblazer.training.trainer.Trainer` saved in ``work/checkpoint.pt``.

    Raises
    ------
    InputFileError
        If there is no checkpoint (the run was stopped before its first epoch ended).
    ModelFileError
        If the checkpoint is damaged or its training options are refused.
    InputError
        If ``epochs`` is below the epochs the run has already done.
    """
    from trailblazer.training.trainer import Trainer

    ckpt = work / "checkpoint.pt"
    if not ckpt.is_file():
        raise InputFileError(
            ckpt,
            "no checkpoint to resume from (a run stopped before its first epoch ended "
            "leaves none): start the run again without --resume",
        )
    doc = load_checkpoint(ckpt)
    done = doc.get("epoch")
    if isinstance(done, int) and epochs < done:
        raise InputError(
            f"--epochs {epochs}: the run in {work} has already done {done} epochs; "
            f"give --epochs {done} or more to resume it"
        )
    try:
        trainer = Trainer.from_checkpoint(doc, device=device, epochs=epochs)
    except ConfigError as exc:
        if epochs < 1:
            raise
        raise ModelFileError(
            ckpt, f"its training options are refused ({exc}); start the run again (--overwrite)"
        ) from None
    log.info("resuming after epoch %d of %d", trainer.epoch, epochs)
    return trainer


def check_resumed_run(
    work: Path,
    trainer: Trainer,
    config: TrainConfig | None = None,
    data_key: dict[str, Any] | None = None,
) -> None:
    """Refuse to resume the run in ``work`` with other options or data than it began with.

    ``config`` is the configuration this command would train with and ``data_key`` the
    plain-value description of its data; the checkpoint's ``trainer`` holds those the run
    began with (:attr:`~trailblazer.training.trainer.Trainer.data_key`: None in a
    checkpoint written before it was kept, which is not checked). Only ``epochs`` may
    differ. Either may be left out, to check the other alone.

    Raises
    ------
    InputFileError
        Naming the checkpoint and every option or data field that differs, both values.
    """
    ckpt = work / "checkpoint.pt"
    if config is not None:
        changed = _changed(trainer.config.to_dict(), config.to_dict(), skip=("epochs",))
        if changed:
            raise InputFileError(
                ckpt,
                f"the run was started with other training options ({changed}): give the "
                "options it was started with to resume it (only --epochs may change), or "
                "--overwrite to start again",
            )
    if data_key is not None and trainer.data_key is not None:
        changed = _changed(trainer.data_key, data_key)
        if changed:
            raise InputFileError(
                ckpt,
                f"the run was started on other data ({changed}): resume it on the data it "
                "began with, or --overwrite to start again",
            )


def _changed(was: dict[str, Any], now: dict[str, Any], skip: Sequence[str] = ()) -> str:
    """The fields of two plain-value dicts that differ, in words ('' if none).

    >>> _changed({"lr": 0.001, "net": {"width": 16}}, {"lr": 0.01, "net": {"width": 16}})
    'lr 0.001, now 0.01'
    """
    a, b = _flat(json.loads(json.dumps(was))), _flat(json.loads(json.dumps(now)))
    keys = [k for k in sorted(a.keys() | b.keys()) if k not in skip and a.get(k) != b.get(k)]
    return "; ".join(f"{k} {a.get(k)!r}, now {b.get(k)!r}" for k in keys)


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"net": {"width": 16}}`` as ``{"net.width": 16}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


class RunFolder:
    """``OUTPUT.train/`` while one command trains in it (a context manager).

    On entering, the folder is created unless it exists. When the command fails (an
    error, a bug, Ctrl-C or SIGTERM), a folder this command created that holds no
    checkpoint is removed again; one that holds a checkpoint is kept, and the error's
    message (or, for an interrupt or a bug, a log line) says that ``--resume``
    continues from it.

    Parameters
    ----------
    path : path
        The run folder.
    resumed : Trainer, optional
        The trainer resumed from the folder's checkpoint.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> work = pathlib.Path(tempfile.mkdtemp()) / "m.pt.train"
    >>> try:
    ...     with RunFolder(work):
    ...         raise InputError("no space for the first epoch")
    ... except InputError:
    ...     pass
    >>> work.exists()
    False
    """

    def __init__(self, path: str | os.PathLike[str], resumed: Trainer | None = None) -> None:
        self.path = Path(path)
        self.created = False
        #: ``(epoch, epochs)`` of the folder's checkpoint, if this command wrote or resumed it.
        self.saved: tuple[int, int] | None = None
        if resumed is not None:
            self.checkpoint_saved(resumed)

    def __enter__(self) -> RunFolder:
        if self.path.is_dir():
            return self
        try:
            self.path.mkdir()
        except FileExistsError:
            raise InputFileError(
                self.path, "exists and is not a folder: remove it or choose another output"
            ) from None
        except OSError as exc:
            failure = write_failure(exc, self.path)
            if failure is not None:
                raise failure from exc
            raise InputFileError(
                self.path, f"cannot create the run folder ({exc.strerror or exc})"
            ) from exc
        self.created = True
        return self

    def checkpoint_saved(self, trainer: Trainer) -> None:
        """Record that ``trainer``'s checkpoint is in the folder (called after each epoch)."""
        self.saved = (trainer.epoch, trainer.config.epochs)

    def resume_hint(self) -> str:
        """What the kept folder allows, in words."""
        if self.saved is not None:
            epoch, epochs = self.saved
            return (
                f"the run folder {self.path} keeps the checkpoint of epoch {epoch} of "
                f"{epochs}: run the same command with --resume to continue from it"
            )
        return (
            f"the run folder {self.path} keeps the checkpoint of an earlier run: --resume "
            "continues that run, --overwrite starts again"
        )

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None or isinstance(exc, (SystemExit, GeneratorExit)):
            return
        if (self.path / "checkpoint.pt").is_file():
            hint = self.resume_hint()
            if isinstance(exc, TrailblazerError):
                exc.args = (f"{exc}. Nothing is lost: {hint}",)
            else:
                log.warning("%s", hint[0].upper() + hint[1:])
        elif self.created:
            with deferred_signals():  # a second Ctrl-C does not leave half a folder
                shutil.rmtree(self.path, ignore_errors=True)


#: Most torch threads ``--threads`` takes (far more than any machine's cores; far fewer
#: than the count at which torch's thread pool crashes).
MAX_THREADS = 1024


def check_run_options(
    *, threads: int = 0, time_budget_s: float | None = None, limit: int | None = None
) -> None:
    """Refuse ``--threads``, ``--time-budget`` and ``--limit`` values out of range.

    Raises
    ------
    InputError
        Naming the option, the value and the range.

    Examples
    --------
    >>> check_run_options(threads=2, time_budget_s=60.0, limit=100)
    >>> check_run_options(time_budget_s=float("nan"))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    trailblazer.errors.InputError: --time-budget must be a number of seconds >= 0 ..., got nan
    """
    whole = isinstance(threads, numbers.Integral) and not isinstance(threads, bool)
    if not whole or not 0 <= threads <= MAX_THREADS:
        raise InputError(
            f"--threads must be a whole number from 0 (leave torch's setting) to "
            f"{MAX_THREADS}, got {threads!r}; this machine has {os.cpu_count()} CPU cores"
        )
    if time_budget_s is not None and not (
        isinstance(time_budget_s, numbers.Real)
        and math.isfinite(time_budget_s)
        and time_budget_s >= 0
    ):
        raise InputError(
            f"--time-budget must be a number of seconds >= 0 (0: no limit), got {time_budget_s!r}"
        )
    if limit is not None and not (
        isinstance(limit, numbers.Integral) and not isinstance(limit, bool) and limit >= 1
    ):
        raise InputError(f"--limit must be a whole number >= 0 (0: all instances), got {limit!r}")


def check_crop(crop: int, shape: tuple[int, int], source: object, what: str = "worlds") -> None:
    """Refuse a crop larger than the images (``what``) of ``source``, of ``shape`` cells.

    Raises
    ------
    InputError
        Naming the crop, the images' size, the largest crop and the alternative.

    Examples
    --------
    >>> check_crop(32, (64, 64), "sim/")
    >>> check_crop(80, (64, 64), "sim/")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    trailblazer.errors.InputError: --crop 80 is larger than the worlds of ...: use --crop 64 ...
    """
    side = min(shape)
    if crop > side:
        raise InputError(
            f"--crop {crop} is larger than the {what} of {source} ({shape[0]} x {shape[1]} "
            f"cells): use --crop {side} or less, or --crop 0 for whole {what}"
        )


def epoch_writer(
    work: Path, title: str, folder: RunFolder | None = None
) -> Callable[[Trainer], None]:
    """The ``on_epoch_end`` callback: checkpoint, ``log.csv`` and ``loss.png`` in ``work``.

    The checkpoint is written first (atomically: a failure leaves the previous one), then
    ``folder`` (if given) records it. A write failure raises
    :class:`~trailblazer.errors.OutputWriteError` naming the file.
    """

    def on_epoch_end(t: Trainer) -> None:
        ckpt = work / "checkpoint.pt"
        _writing(ckpt, lambda: save_checkpoint(t.checkpoint(), ckpt))
        if folder is not None:
            folder.checkpoint_saved(t)
        write_run_log(t, work, title)

    return on_epoch_end


def write_run_log(trainer: Trainer, work: Path, title: str) -> None:
    """``log.csv`` and ``loss.png`` of ``trainer``'s history in ``work``."""
    from trailblazer.io.figures import save_figure
    from trailblazer.training.plots import loss_curve_figure

    log_csv, png = work / "log.csv", work / "loss.png"
    _writing(log_csv, lambda: write_training_log(trainer.history, log_csv))
    fig = loss_curve_figure(trainer.history, title)
    _writing(png, lambda: save_figure(fig, png, overwrite=True))


def _writing(path: Path, write: Callable[[], object]) -> None:
    """Run ``write``; an OSError that is a write failure becomes an OutputWriteError."""
    try:
        write()
    except OSError as exc:
        if isinstance(exc, TrailblazerError):
            raise
        failure = write_failure(exc, path)
        if failure is None:
            raise
        raise failure from exc


def _load_data(
    data: str | os.PathLike[str],
    limit: int | None,
    norm: Any,
    max_slope_deg: float | None = None,
    bands: Sequence[str] = NETWORK_BANDS,
) -> tuple[dict[str, Any], Any]:
    """A simulated dataset's manifest and its :class:`PathDataset` of the input ``bands``."""
    from trailblazer.sim.files import read_sim_dataset
    from trailblazer.training.dataset import PathDataset

    doc, shard = read_sim_dataset(data, limit)
    cell = float(doc["config"]["cell_size_m"])
    return doc, PathDataset.from_shard(
        shard, cell_size_m=cell, norm=norm, max_slope_deg=max_slope_deg, bands=bands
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
    folder: RunFolder | None = None,
) -> dict[str, Any]:
    """Train to the last epoch (or the time budget), then write the model file with ``save``.

    Checkpoint, ``log.csv`` and ``loss.png`` (``title``) go to ``work`` after every
    epoch (:func:`epoch_writer`; ``folder`` records each checkpoint). ``save(trainer)``
    is called, and returns the model file written, only when all epochs are done. A
    resumed run with no epoch left (stopped while its model file was written) brings
    ``log.csv`` and ``loss.png`` up to date with the checkpoint first.

    Returns
    -------
    dict
        ``{"finished": bool, "epoch": int, "history": [...], "model": path or None}``.
    """
    if trainer.history and trainer.epoch >= trainer.config.epochs:
        write_run_log(trainer, work, title)
    trainer.fit(
        train,
        val,
        on_epoch_end=epoch_writer(work, title, folder),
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
    cells impassable in training and in every use of the model. Every option is
    checked, and a new run refuses an existing ``output`` (unless ``overwrite``),
    before any work. The run folder ``work_dir`` is created once the data is read;
    if the run fails before its first checkpoint, it is removed again (see
    :class:`RunFolder`).

    Returns
    -------
    dict
        ``{"finished": bool, "epoch": int, "history": [...], "model": path or None}``.
    """
    check_run_options(threads=threads, time_budget_s=time_budget_s, limit=limit)
    config = _sim_config(data, epochs, options or {}, max_slope_deg)  # checks the options
    set_threads(threads)
    work = Path(work_dir)
    norm = FeatureNormalization()
    if resume:
        trainer = resume_trainer(work, epochs=epochs, device=device)
        check_resumed_run(work, trainer, config)
    else:
        check_output(output, overwrite)
        check_run_dir(work, overwrite=overwrite, create=False)  # created once the data reads
        trainer = _new_sim_trainer(config, device)
    cfg = trainer.config
    doc, ds = _load_data(data, limit, norm, cfg.max_slope_deg)
    data_key = {"seed": doc.get("seed"), "count": len(ds), "config": doc.get("config")}
    check_resumed_run(work, trainer, data_key=data_key)
    trainer.data_key = data_key
    if ds.channels != trainer.net_config.in_channels:
        raise InputFileError(
            data, f"{ds.channels} input layers, the network takes {trainer.net_config.in_channels}"
        )
    if cfg.crop > 0:
        check_crop(cfg.crop, ds.image_shape, data)
    train_ds, val_ds = ds.split(cfg.val_fraction, seed=cfg.seed)
    head = {
        "data": {
            "path": str(data),
            "seed": doc.get("seed"),
            "count": len(ds),
            "config": doc.get("config"),
        }
    }
    with RunFolder(work, resumed=trainer if resume else None) as folder:
        log.info("training on %d demonstrations, validating on %d", len(train_ds), len(val_ds))
        return fit_and_save(
            trainer,
            train_ds,
            val_ds,
            work=work,
            title="Costmap network training",
            save=lambda t: _save_sim_model(t, output, head, norm, overwrite=overwrite or resume),
            time_budget_s=time_budget_s,
            folder=folder,
        )


def _sim_config(
    data: str | os.PathLike[str],
    epochs: int,
    options: dict[str, Any],
    max_slope_deg: float | None,
) -> TrainConfig:
    """The checked :class:`~trailblazer.training.trainer.TrainConfig` of a simulated run."""
    from trailblazer.models.costmap_net import CostmapNetConfig
    from trailblazer.training.trainer import TrainConfig

    if max_slope_deg is not None and not (
        isinstance(max_slope_deg, (int, float)) and 0 <= max_slope_deg < 90
    ):
        raise ConfigError(
            f"--max-slope must be -1 (the simulated vehicle's limit), 0 (no slope rule) or "
            f"an angle below 90 degrees, got {max_slope_deg!r}"
        )
    net = options.get("net", {})
    max_cost = net.get("max_cost") if isinstance(net, dict) else None
    min_cost = net.get("min_cost", CostmapNetConfig().min_cost) if isinstance(net, dict) else 0
    if max_cost is not None and not (
        isinstance(max_cost, (int, float)) and math.isfinite(max_cost) and max_cost > min_cost
    ):
        raise ConfigError(
            f"--max-cost must be a finite number above the lowest cost {min_cost:g}, "
            f"got {max_cost!r}"
        )
    slope = _vehicle_max_slope(data) if max_slope_deg is None else max_slope_deg
    cfg = TrainConfig(epochs=epochs, max_slope_deg=slope or None, **options)
    CostmapNetConfig.from_dict(cfg.net)  # the network options are checked too
    return cfg


def _new_sim_trainer(config: TrainConfig, device: str) -> Trainer:
    from trailblazer.models.costmap_net import CostmapNetConfig
    from trailblazer.training.trainer import Trainer

    channels = CostmapNetConfig.from_dict(config.net).in_channels  # checked against the data
    return Trainer(config, channels=channels, device=device)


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
    check_run_options(threads=threads, limit=limit)
    if output is not None:
        check_output(output, overwrite)
    set_threads(threads)
    net, norm, mdoc = load_costmap_model(model, device=device)
    from trailblazer.training.dataset import check_sim_bands

    try:
        check_sim_bands(mdoc["bands"])  # before the data is read
    except InputError as exc:
        raise ModelFileError(resolve_model(model), f"not for simulated worlds: {exc}") from None
    doc, ds = _load_data(data, limit, norm, mdoc.get("max_slope_deg"), mdoc["bands"])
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
