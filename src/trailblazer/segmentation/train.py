"""Training and evaluation of a :class:`~trailblazer.segmentation.model.Segmenter`.

Cross-entropy over the five superclasses, ignoring semantic code 0; after each
epoch the validation set (when given) is scored with per-class IoU, mean IoU
and pixel accuracy. With a ``checkpoint_path`` the model, optimiser, epoch and
history are saved atomically after every epoch, and ``resume=True`` continues
from that file.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from trailblazer.errors import InputError, ModelFileError
from trailblazer.segmentation.dataset import PatchDataset
from trailblazer.segmentation.files import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from trailblazer.segmentation.model import IGNORE_INDEX, NUM_LABELS, Segmenter
from trailblazer.segmentation.superclasses import PAPER_IOU, PAPER_MIOU, SUPERCLASS_NAMES

__all__ = [
    "TrainConfig",
    "EpochMetrics",
    "EvalResult",
    "confusion_matrix",
    "scores_from_confusion",
    "evaluate",
    "train",
]

log = logging.getLogger(__name__)

#: ``progress(epoch, step, steps_in_epoch, loss)``.
Progress = Callable[[int, int, int, float], None]


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings.

    Parameters
    ----------
    epochs : int
        Total number of epochs (a resumed run continues up to this number).
    batch_size : int
    lr : float
        AdamW learning rate.
    weight_decay : float
    seed : int
        Seeds the shuffling, the augmentation and dropout.
    max_steps_per_epoch : int, optional
        Stop each epoch after this many batches (quick runs).
    """

    epochs: int = 10
    batch_size: int = 8
    lr: float = 2e-4
    weight_decay: float = 0.01
    seed: int = 0
    max_steps_per_epoch: int | None = None

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise InputError(
                f"epochs and batch size must be >= 1, got {self.epochs}, {self.batch_size}"
            )
        if not (self.lr > 0):
            raise InputError(f"learning rate must be positive, got {self.lr}")


def confusion_matrix(pred: np.ndarray, target: np.ndarray, n: int = NUM_LABELS) -> np.ndarray:
    """Confusion counts of class indices, ignoring targets equal to :data:`IGNORE_INDEX`.

    Parameters
    ----------
    pred, target : ndarray of int, same shape
        Predicted and true class indices ``0 … n-1`` (targets may hold the ignore value).

    Returns
    -------
    ndarray of int64, shape (n, n)
        ``cm[t, p]`` = number of pixels of true class ``t`` predicted as ``p``.

    >>> confusion_matrix(np.array([0, 1, 1, 2]), np.array([0, 1, 255, 1]), 3).tolist()
    [[1, 0, 0], [0, 1, 1], [0, 0, 0]]
    """
    p = np.asarray(pred).ravel().astype(np.int64)
    t = np.asarray(target).ravel().astype(np.int64)
    keep = t != IGNORE_INDEX
    p, t = p[keep], t[keep]
    if t.size and (t.min() < 0 or t.max() >= n or p.min() < 0 or p.max() >= n):
        raise InputError(f"class indices must lie in 0..{n - 1}")
    return np.bincount(t * n + p, minlength=n * n).reshape(n, n)


def scores_from_confusion(cm: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Per-class IoU, mean IoU and pixel accuracy from a confusion matrix.

    Returns
    -------
    iou : ndarray of float64, shape (n,)
        ``TP / (TP + FP + FN)``; NaN for a class neither present nor predicted.
    miou : float
        Mean of the defined IoUs (NaN if none).
    accuracy : float
        Fraction of (non-ignored) pixels classified correctly (NaN if none).

    >>> iou, miou, acc = scores_from_confusion(np.array([[2, 0], [1, 1]]))
    >>> iou.round(3).tolist(), round(miou, 3), acc
    ([0.667, 0.5], 0.583, 0.75)
    """
    cm = np.asarray(cm, dtype=np.float64)
    tp = np.diag(cm)
    denom = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(denom > 0, tp / np.where(denom > 0, denom, 1), np.nan)
    miou = float(np.nanmean(iou)) if np.isfinite(iou).any() else math.nan
    total = cm.sum()
    acc = float(tp.sum() / total) if total > 0 else math.nan
    return iou, miou, acc


@dataclass
class EvalResult:
    """Scores of a segmenter on a labelled dataset (IoU and accuracy as fractions)."""

    confusion: np.ndarray
    loss: float
    iou: np.ndarray
    miou: float
    accuracy: float

    @classmethod
    def from_confusion(cls, cm: np.ndarray, loss: float) -> EvalResult:
        """Build from confusion counts and the mean loss."""
        iou, miou, acc = scores_from_confusion(cm)
        return cls(np.asarray(cm), float(loss), iou, miou, acc)

    def iou_by_class(self) -> dict[int, float]:
        """IoU per semantic code (1–5)."""
        return {k + 1: float(v) for k, v in enumerate(self.iou)}

    def table(self) -> str:
        """A plain-text table of per-superclass IoU (%) beside the paper's figures."""
        pix = self.confusion.sum(1)
        rows = [f"{'code':>4}  {'superclass':<16}{'IoU %':>8}{'paper %':>9}{'pixels':>12}"]
        for k in range(len(self.iou)):
            code = k + 1
            v = self.iou[k]
            cell = f"{100 * v:8.2f}" if np.isfinite(v) else f"{'n/a':>8}"
            rows.append(
                f"{code:>4}  {SUPERCLASS_NAMES[code]:<16}{cell}"
                f"{PAPER_IOU[code]:9.2f}{int(pix[k]):12d}"
            )
        m = f"{100 * self.miou:8.2f}" if np.isfinite(self.miou) else f"{'n/a':>8}"
        rows.append(f"{'':>4}  {'mean (mIoU)':<16}{m}{PAPER_MIOU:9.2f}{int(pix.sum()):12d}")
        a = f"{100 * self.accuracy:8.2f}" if np.isfinite(self.accuracy) else f"{'n/a':>8}"
        rows.append(f"{'':>4}  {'pixel accuracy':<16}{a}{'':>9}")
        return "\n".join(rows)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (NaN written as None)."""

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "loss": num(self.loss),
            "miou": num(self.miou),
            "accuracy": num(self.accuracy),
            "iou": {SUPERCLASS_NAMES[k + 1]: num(v) for k, v in enumerate(self.iou)},
            "confusion": self.confusion.tolist(),
        }


@dataclass
class EpochMetrics:
    """What one epoch did: mean training loss and, with validation data, its scores."""

    epoch: int
    train_loss: float
    steps: int
    seconds: float
    val: dict[str, Any] | None = None

    @property
    def miou(self) -> float | None:
        """Validation mean IoU (fraction), if validated."""
        return None if self.val is None else self.val.get("miou")


def _loader(ds: PatchDataset, batch_size: int, shuffle: bool, seed: int) -> Any:
    import torch
    from torch.utils.data import DataLoader, Dataset

    gen = torch.Generator().manual_seed(int(seed))
    return DataLoader(
        # A PatchDataset is a map-style dataset by protocol (__len__, __getitem__); it does
        # not subclass torch's Dataset so that importing it does not import torch.
        cast("Dataset[Any]", ds),
        batch_size=batch_size,
        shuffle=shuffle,
        generator=gen,
        num_workers=0,
        drop_last=False,
    )


def evaluate(
    segmenter: Segmenter, dataset: PatchDataset, *, batch_size: int = 8, device: Any = "cpu"
) -> EvalResult:
    """Score a segmenter on a labelled dataset (no augmentation should be set on it).

    Returns
    -------
    EvalResult
        Confusion matrix over the five superclasses, mean cross-entropy, IoU,
        mIoU and accuracy; pixels of semantic code 0 are ignored.
    """
    import torch
    import torch.nn.functional as F

    if len(dataset) == 0:
        raise InputError("evaluation dataset is empty")
    segmenter.to(device)
    segmenter.model.eval()
    cm = np.zeros((NUM_LABELS, NUM_LABELS), np.int64)
    loss_sum, n_pix = 0.0, 0
    with torch.inference_mode():
        for x, y in _loader(dataset, batch_size, False, 0):
            x, y = x.to(device), y.to(device)
            logits = segmenter.logits(x)
            valid = int((y != IGNORE_INDEX).sum())
            if valid:
                loss_sum += float(
                    F.cross_entropy(logits, y, ignore_index=IGNORE_INDEX, reduction="sum")
                )
                n_pix += valid
            cm += confusion_matrix(logits.argmax(1).cpu().numpy(), y.cpu().numpy())
    return EvalResult.from_confusion(cm, loss_sum / n_pix if n_pix else math.nan)


def _checkpoint_state(
    segmenter: Segmenter,
    optimizer: Any,
    epoch: int,
    history: list[EpochMetrics],
    config: TrainConfig,
) -> dict[str, Any]:
    return {
        "format": CHECKPOINT_FORMAT,
        "epoch": epoch,
        "model_state": segmenter.model.state_dict(),
        "optimizer_state": optimizer.state_dict(),
        "model_config": json.dumps(segmenter.model.config.to_dict()),
        "meta": json.dumps(
            {
                "bands": list(segmenter.bands),
                "mean": list(segmenter.mean),
                "std": list(segmenter.std),
                "preset": segmenter.preset,
                "table_version": segmenter.table_version,
            }
        ),
        "history": json.dumps([asdict(h) for h in history]),
        "train_config": json.dumps(asdict(config)),
    }


def _resume(
    ckpt: Path, model: Any, optimizer: Any, cfg: TrainConfig
) -> tuple[int, list[EpochMetrics]]:
    """Load a checkpoint into ``model`` and ``optimizer``; the epochs done and their history.

    Raises
    ------
    InputError
        If ``cfg`` differs from the run's own options in anything but ``epochs`` (the
        optimizer's reloaded state would keep the old learning rate, silently).
    ModelFileError
        If the checkpoint does not fit the model.
    """
    state = load_checkpoint(ckpt)
    _require_same_options(ckpt, state.get("train_config"), cfg)
    try:
        model.load_state_dict(state["model_state"])
        optimizer.load_state_dict(state["optimizer_state"])
    except (RuntimeError, ValueError, KeyError) as exc:
        raise ModelFileError(ckpt, f"checkpoint does not fit this model ({exc})") from exc
    start = int(state["epoch"])
    try:
        history = [EpochMetrics(**h) for h in json.loads(state["history"])]
    except (TypeError, ValueError) as exc:
        raise ModelFileError(ckpt, f"checkpoint history is not a training history ({exc})") from exc
    log.info("resuming from %s after epoch %d", ckpt, start)
    return start, history


def _require_same_options(ckpt: Path, stored: Any, cfg: TrainConfig) -> None:
    """Refuse a resume whose options (all but ``epochs``) differ from the checkpoint's."""
    if not isinstance(stored, str):  # a checkpoint written before it kept them
        return
    try:
        was = json.loads(stored)
    except ValueError as exc:
        raise ModelFileError(ckpt, f"checkpoint options are not JSON ({exc})") from exc
    now = json.loads(json.dumps(asdict(cfg)))
    changed = [k for k in sorted(now) if k != "epochs" and was.get(k) != now[k]]
    if changed:
        what = "; ".join(f"{k} {was.get(k)!r}, now {now[k]!r}" for k in changed)
        raise InputError(
            f"{ckpt}: the run was started with other training options ({what}): give the "
            "options it was started with to resume it (only --epochs may change), or "
            "--overwrite to start again"
        )


def _train_epoch(
    segmenter: Segmenter,
    train_ds: PatchDataset,
    optimizer: Any,
    cfg: TrainConfig,
    epoch: int,
    device: Any,
    progress: Progress | None,
) -> tuple[float, int]:
    """One epoch of optimisation (0-based ``epoch``); the summed loss and the steps taken."""
    import torch
    import torch.nn.functional as F

    torch.manual_seed(cfg.seed * 100003 + epoch)
    train_ds.set_epoch(epoch)
    segmenter.model.train()
    loader = _loader(train_ds, cfg.batch_size, True, cfg.seed * 7919 + epoch)
    n_steps = len(loader)
    if cfg.max_steps_per_epoch is not None:
        n_steps = min(n_steps, cfg.max_steps_per_epoch)
    loss_sum, steps = 0.0, 0
    for step, (x, y) in enumerate(loader):
        if step >= n_steps:
            break
        x, y = x.to(device), y.to(device)
        if not bool((y != IGNORE_INDEX).any()):
            continue  # nothing to learn from a fully ignored batch
        loss = F.cross_entropy(segmenter.logits(x), y, ignore_index=IGNORE_INDEX)
        optimizer.zero_grad(set_to_none=True)
        # Tensor.backward is unannotated in torch's stubs.
        loss.backward()  # type: ignore[no-untyped-call]
        optimizer.step()
        loss_sum += float(loss.detach())
        steps += 1
        if progress is not None:
            progress(epoch + 1, step + 1, n_steps, float(loss.detach()))
    return loss_sum, steps


def _log_epoch(m: EpochMetrics) -> None:
    val = m.val
    log.info(
        "epoch %d: loss %.4f%s",
        m.epoch,
        m.train_loss,
        "" if val is None else f", val mIoU {val['miou']}, accuracy {val['accuracy']}",
    )


def train(
    segmenter: Segmenter,
    train_ds: PatchDataset,
    val_ds: PatchDataset | None = None,
    *,
    config: TrainConfig | None = None,
    device: Any = "cpu",
    checkpoint_path: str | Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    on_epoch: Callable[[EpochMetrics], None] | None = None,
) -> list[EpochMetrics]:
    """Train a segmenter with cross-entropy (semantic code 0 ignored).

    Parameters
    ----------
    segmenter : Segmenter
        Trained in place.
    train_ds : PatchDataset
        Training patches (set ``augment=True`` on it for flips / rotations).
    val_ds : PatchDataset, optional
        Scored after every epoch (IoU per superclass, mIoU, accuracy).
    config : TrainConfig
    device : str or torch.device
    checkpoint_path : path, optional
        File the state is saved to (atomically) after every epoch.
    resume : bool
        Continue from ``checkpoint_path`` when it exists (weights, optimiser,
        epoch and history); epochs already done are skipped.
    progress : callable, optional
        ``progress(epoch, step, steps_in_epoch, loss)`` after every batch.
    on_epoch : callable, optional
        ``on_epoch(metrics)`` after every epoch (after the checkpoint is saved).

    Returns
    -------
    list of EpochMetrics
        The whole history (including resumed epochs).

    Raises
    ------
    ModelFileError
        If the checkpoint to resume from does not fit this segmenter.
    """
    import torch

    cfg = config or TrainConfig()
    if len(train_ds) == 0:
        raise InputError("training dataset is empty")
    segmenter.to(device)
    model = segmenter.model
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    history: list[EpochMetrics] = []
    start = 0
    ckpt = Path(checkpoint_path) if checkpoint_path is not None else None
    if resume and ckpt is not None and ckpt.exists():
        start, history = _resume(ckpt, model, opt, cfg)
    for epoch in range(start, cfg.epochs):
        t0 = time.perf_counter()
        loss_sum, steps = _train_epoch(segmenter, train_ds, opt, cfg, epoch, device, progress)
        model.eval()
        val = None
        if val_ds is not None and len(val_ds) > 0:
            val = evaluate(segmenter, val_ds, batch_size=cfg.batch_size, device=device).to_dict()
        m = EpochMetrics(
            epoch + 1, loss_sum / steps if steps else math.nan, steps, time.perf_counter() - t0, val
        )
        history.append(m)
        _log_epoch(m)
        if ckpt is not None:
            save_checkpoint(_checkpoint_state(segmenter, opt, epoch + 1, history, cfg), ckpt)
        if on_epoch is not None:
            on_epoch(m)
    segmenter.info = {
        **segmenter.info,
        "epochs": len(history),
        "history": [asdict(h) for h in history],
    }
    return history
