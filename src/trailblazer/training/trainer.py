"""Training the costmap network through the differentiable A* (the paper's loss).

For each batch the network predicts costs, the differentiable A*
(:class:`~trailblazer.planning.differentiable.DifferentiableAstar`,
``move_cost="geometric"``) searches from the demonstration's start to its goal
on them, and the loss is the mean L1 distance between the search history (the
cells it expanded) and the expert's path map. Minimising it makes the search
expand only along the expert's path.

The :class:`Trainer` holds the network, optimiser, schedule and history;
:meth:`Trainer.checkpoint` / :meth:`Trainer.from_checkpoint` capture and restore
all of it (plain tensors and numbers: loadable with ``weights_only=True``), and
batch randomness derives from ``(seed, epoch, index)``, so a resumed run is
identical to an uninterrupted one. Files are written by the caller
(:mod:`trailblazer.models.files`), e.g. from the ``on_epoch_end`` callback of
:meth:`Trainer.fit`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import numbers
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
import torch

from trailblazer.devices import torch_device
from trailblazer.errors import ConfigError, InputError
from trailblazer.interrupts import held_interrupts
from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig
from trailblazer.planning.differentiable import DifferentiableAstar
from trailblazer.training.dataset import MIN_CROP, Batch, PathDataset
from trailblazer.training.losses import (
    history_l1_loss,
    path_cost_margin_loss,
    visitation_cost_loss,
)

__all__ = ["TrainConfig", "Trainer", "history_l1_loss"]

log = logging.getLogger(__name__)

_OPTIMISERS = ("adam", "adamw", "sgd")
_SCHEDULES = ("cosine", "step", "constant")
#: Stands in for the epoch in the random streams of validation crops (fixed across epochs).
_VAL_EPOCH = 1_000_000_007


@dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters (stored in checkpoints and model files).

    Parameters
    ----------
    epochs : int
    batch_size : int
    lr : float
        Initial learning rate.
    weight_decay : float
    optimizer : {"adam", "adamw", "sgd"}
    schedule : {"cosine", "step", "constant"}
        Per-epoch learning-rate schedule (cosine to ``lr * min_lr_frac``; step
        halves every quarter of the epochs).
    min_lr_frac : float
    crop : int
        Square crop side in cells (0: whole images; else at least
        :data:`~trailblazer.training.dataset.MIN_CROP`).
    augment : bool
        Random rotations/transpositions of the crops.
    val_fraction : float
        Share of images held out for validation.
    g_ratio, Tmax : float
        Parameters of the differentiable A* (training mode budget ``Tmax``).
    seed : int
    grad_clip : float
        Gradient norm clip (0: off).
    path_cost_weight : float
        Weight of the path-cost margin term
        (:func:`~trailblazer.training.losses.path_cost_margin_loss`) added to the
        paper's history loss; 0 (default) trains with the paper's loss alone.
    path_cost_margin : float
        Its margin: off-expert cells are that much cheaper when the competing
        path is planned.
    visitation_weight : float
        Weight of the visitation term
        (:func:`~trailblazer.training.losses.visitation_cost_loss`), applied to datasets
        that carry a demonstration density (0, the default: off).
    visitation_contrast : float
        Its cost of a never-visited cell over a fully visited one, minus 1.
    max_slope_deg : float, optional
        Cells steeper than this are impassable for the planners (the vehicle's
        limit; recorded in the model file and applied wherever it is used).
        None: no slope rule.
    net : dict
        :class:`~trailblazer.models.costmap_net.CostmapNetConfig` as a dict.
    """

    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-5
    optimizer: str = "adam"
    schedule: str = "cosine"
    min_lr_frac: float = 0.05
    crop: int = 32
    augment: bool = True
    val_fraction: float = 0.1
    g_ratio: float = 0.5
    Tmax: float = 1.0
    seed: int = 0
    grad_clip: float = 5.0
    path_cost_weight: float = 0.0
    path_cost_margin: float = 0.2
    path_cost_tolerance: int = 0
    visitation_weight: float = 0.0
    visitation_contrast: float = 3.0
    max_slope_deg: float | None = None
    net: dict[str, Any] = field(default_factory=lambda: CostmapNetConfig().to_dict())

    def __post_init__(self) -> None:
        _check_whole(self, "epochs", 1)
        _check_whole(self, "batch_size", 1)
        _check_whole(self, "seed", 0, _MAX_SEED)
        _check_whole(self, "crop", 0)
        if 0 < self.crop < MIN_CROP:
            raise ConfigError(
                f"crop (--crop) must be 0 (whole images) or at least {MIN_CROP} cells, got "
                f"{self.crop}: a smaller crop holds the start and the goal side by side at "
                "most, so the search has nothing to learn (losses of 0)"
            )
        if self.optimizer not in _OPTIMISERS:
            raise ConfigError(f"optimizer must be one of {_OPTIMISERS}, got {self.optimizer!r}")
        if self.schedule not in _SCHEDULES:
            raise ConfigError(f"schedule must be one of {_SCHEDULES}, got {self.schedule!r}")
        _check_number(self, "lr", 0.0, None, low_open=True)
        _check_number(self, "weight_decay", 0.0, None)
        _check_number(self, "min_lr_frac", 0.0, 1.0)
        _check_number(self, "val_fraction", 0.0, 1.0, high_open=True)
        _check_number(self, "g_ratio", 0.0, 1.0)
        _check_number(self, "Tmax", 0.0, None, low_open=True)
        _check_number(self, "grad_clip", 0.0, None)
        _check_number(self, "path_cost_weight", 0.0, None)
        _check_number(self, "path_cost_margin", 0.0, 1.0, high_open=True)
        _check_whole(self, "path_cost_tolerance", 0, 32)
        _check_number(self, "visitation_weight", 0.0, None)
        _check_number(self, "visitation_contrast", 0.0, None, low_open=True)
        if self.max_slope_deg is not None:
            _check_number(self, "max_slope_deg", 0.0, 90.0, low_open=True, high_open=True)
        _check_visitation_range(self)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict` (unknown keys are an error)."""
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"unknown training options {sorted(unknown)}")
        return cls(**d)


#: Largest seed (torch.manual_seed takes 64-bit seeds; numpy any integer >= 0).
_MAX_SEED = 2**63 - 1
#: The command-line option of each TrainConfig field, named in error messages.
_OPTION = {
    "epochs": "--epochs",
    "batch_size": "--batch-size",
    "seed": "--seed",
    "crop": "--crop",
    "lr": "--lr",
    "val_fraction": "--val-fraction",
    "path_cost_weight": "--path-cost-weight",
    "path_cost_margin": "--path-cost-margin",
    "max_slope_deg": "--max-slope",
    "visitation_contrast": "--visitation-contrast",
}


def _name(name: str) -> str:
    """A field as messages name it: ``batch_size (--batch-size)``."""
    return f"{name} ({_OPTION[name]})" if name in _OPTION else name


def _check_whole(cfg: TrainConfig, name: str, low: int, high: int | None = None) -> None:
    """Raise ConfigError unless field ``name`` is a whole number in ``[low, high]``."""
    v = getattr(cfg, name)
    ok = isinstance(v, numbers.Integral) and not isinstance(v, bool)
    if not ok or v < low or (high is not None and v > high):
        upto = "" if high is None else " and < 2**63" if high == _MAX_SEED else f" and <= {high}"
        extra = " (0: whole images)" if name == "crop" else ""
        raise ConfigError(f"{_name(name)} must be a whole number >= {low}{upto}{extra}, got {v!r}")


def _check_number(
    cfg: TrainConfig,
    name: str,
    low: float,
    high: float | None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise ConfigError unless field ``name`` is a finite number in the interval given."""
    v = getattr(cfg, name)
    ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
    if ok:
        ok = (v > low if low_open else v >= low) and (
            high is None or (v < high if high_open else v <= high)
        )
    if not ok:
        left, right = "(" if low_open else "[", ")" if high_open or high is None else "]"
        span = f"{left}{low:g}, {'inf' if high is None else f'{high:g}'}{right}"
        raise ConfigError(f"{_name(name)} must be a finite number in {span}, got {v!r}")


def _check_visitation_range(cfg: TrainConfig) -> None:
    """Raise ConfigError when the visitation term's costs lie outside the network's range.

    The term regresses the costs onto ``1 … 1 + contrast``; a sigmoid output bounded below
    that top saturates on the cells no track crosses, and with its gradient gone the whole
    network stops learning (seen: contrast 16 against ``max_cost`` 10, the loss constant to
    the last digit from the fourth epoch).
    """
    if cfg.visitation_weight == 0:
        return
    net = CostmapNetConfig.from_dict(cfg.net)
    top = 1.0 + cfg.visitation_contrast
    if net.output == "sigmoid" and top >= net.max_cost:
        raise ConfigError(
            f"{_name('visitation_contrast')} {cfg.visitation_contrast:g} asks for costs up to "
            f"{top:g}, at or above the network's max_cost {net.max_cost:g}: its sigmoid output "
            f"saturates there and training stops learning; use a contrast below "
            f"{net.max_cost - 1.0:g} or a network whose max_cost is above {top:g} (--max-cost)"
        )
    if net.min_cost >= 1.0:
        raise ConfigError(
            f"the visitation term asks for costs down to 1, at or below the network's "
            f"min_cost {net.min_cost:g}; use a network with min_cost below 1"
        )


#: The planner's modes whose numba kernels this process has loaded (see :func:`_first_call`).
_KERNELS_LOADED: set[str] = set()


@contextlib.contextmanager
def _first_call(mode: str) -> Iterator[None]:
    """Hold SIGINT and SIGTERM during the process's first search in ``mode``; then deliver them.

    The first call loads (or compiles) the differentiable A*'s numba kernels. Ctrl-C inside
    numba's compiler leaves llvmlite objects half made, whose finalisers print tracebacks
    when the process exits; held until the kernels are loaded (a second or so,
    :func:`~trailblazer.interrupts.held_interrupts`), the signal stops the run as cleanly as
    anywhere else.
    """
    if mode in _KERNELS_LOADED:
        yield
        return
    with held_interrupts():
        yield
        _KERNELS_LOADED.add(mode)


class Trainer:
    """Network, optimiser, schedule and loss history of one training run.

    Parameters
    ----------
    config : TrainConfig
    channels : int
        Input channels of the data (overrides ``config.net['in_channels']``).
    device : str or torch.device
    """

    def __init__(
        self, config: TrainConfig, *, channels: int = 4, device: str | torch.device = "cpu"
    ) -> None:
        self.config = config
        self.device = torch_device(device)
        net_cfg = {**config.net, "in_channels": int(channels)}
        self.net_config = CostmapNetConfig.from_dict(net_cfg)
        torch.manual_seed(config.seed)
        self.model = CostmapNet(self.net_config).to(self.device)
        self.planner = DifferentiableAstar(
            g_ratio=config.g_ratio, Tmax=config.Tmax, move_cost="geometric"
        )
        params = self.model.parameters()
        if config.optimizer == "adam":
            self.optimizer: torch.optim.Optimizer = torch.optim.Adam(
                params, lr=config.lr, weight_decay=config.weight_decay
            )
        elif config.optimizer == "adamw":
            self.optimizer = torch.optim.AdamW(
                params, lr=config.lr, weight_decay=config.weight_decay
            )
        else:
            self.optimizer = torch.optim.SGD(
                params, lr=config.lr, momentum=0.9, weight_decay=config.weight_decay
            )
        self.epoch = 0  # epochs completed
        self.history: list[dict[str, float]] = []
        self.best_val = math.inf
        self.best_state: dict[str, torch.Tensor] | None = None
        #: What the run trains on, in plain values (kept in the checkpoint, so that a
        #: resumed run can be refused other data; None: not recorded).
        self.data_key: dict[str, Any] | None = None

    def _diverged(self, x: torch.Tensor) -> None:
        """Raise the error of network costs that are not finite, for inputs ``x``.

        Raises
        ------
        InputError
            That the inputs hold non-finite values, if they do; else that the training
            diverged (weights grown past float32's range, or NaN) and what to change.
        """
        if not bool(torch.isfinite(x).all()):
            raise InputError(
                "the network's inputs hold infinite or NaN values (check the data's bands)"
            )
        raise InputError(
            f"the training diverged in epoch {self.epoch + 1}: the network's costs are no "
            f"longer finite at learning rate {self.lr_at(self.epoch):g} (--lr "
            f"{self.config.lr:g}); train again with a smaller --lr (and --overwrite, if "
            "a checkpoint was kept)"
        )

    # ------------------------------------------------------------ schedule
    def lr_at(self, epoch: int) -> float:
        """Learning rate of epoch ``epoch`` (0-based)."""
        c = self.config
        if c.schedule == "constant":
            return c.lr
        if c.schedule == "step":
            step = max(1, c.epochs // 4)
            return c.lr * 0.5 ** (epoch // step)
        lo = c.lr * c.min_lr_frac
        t = epoch / max(1, c.epochs - 1)
        return lo + 0.5 * (c.lr - lo) * (1.0 + math.cos(math.pi * t))

    # ---------------------------------------------------------------- steps
    def _forward(self, b: Batch, train: bool) -> tuple[torch.Tensor, Any]:
        x = b.inputs.to(self.device)
        cost = self.model(x)
        if not bool(torch.isfinite(cost).all()):
            self._diverged(x)
        self.planner.train(train)
        free = b.free_maps.to(self.device)
        out = self.planner(cost, b.start_maps.to(self.device), b.goal_maps.to(self.device), free)
        loss = history_l1_loss(out.histories, b.path_maps.to(self.device))
        c = self.config
        if c.path_cost_weight > 0 and b.segments:
            loss = loss + c.path_cost_weight * path_cost_margin_loss(
                cost,
                free,
                b.segments,
                margin=c.path_cost_margin,
                tolerance_cells=c.path_cost_tolerance,
            )
        if c.visitation_weight > 0 and b.visitation is not None:
            loss = loss + c.visitation_weight * visitation_cost_loss(
                cost, b.visitation.to(self.device), c.visitation_contrast
            )
        return loss, out

    def train_epoch(
        self, data: PathDataset, progress: Callable[[int, int, float], None] | None = None
    ) -> float:
        """One epoch over ``data`` in a seeded order; returns the mean loss."""
        c = self.config
        lr = self.lr_at(self.epoch)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        self.model.train()
        order = np.random.default_rng([c.seed, self.epoch, 1]).permutation(len(data))
        total, count = 0.0, 0
        n_batches = math.ceil(len(order) / c.batch_size)
        for k in range(n_batches):
            idx = order[k * c.batch_size : (k + 1) * c.batch_size]
            b = data.batch(
                idx.tolist(), crop=c.crop, epoch=self.epoch, seed=c.seed, augment=c.augment
            )
            self.optimizer.zero_grad(set_to_none=True)
            with _first_call("train"):
                loss, _ = self._forward(b, train=True)
                loss.backward()  # type: ignore[no-untyped-call]
            if c.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), c.grad_clip)
            self.optimizer.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
            if progress:
                progress(k + 1, n_batches, float(loss.detach()))
        return total / max(count, 1)

    @torch.no_grad()
    def validate(self, data: PathDataset) -> float:
        """Mean history L1 loss on ``data`` (fixed crops, search over the whole crop)."""
        if len(data) == 0:
            return float("nan")
        c = self.config
        self.model.eval()
        total, count = 0.0, 0
        for k in range(0, len(data), c.batch_size):
            idx = np.arange(k, min(k + c.batch_size, len(data)))
            b = data.batch(idx.tolist(), crop=c.crop, epoch=_VAL_EPOCH, seed=c.seed, augment=False)
            with _first_call("eval"):
                loss, _ = self._forward(b, train=False)
            total += float(loss) * len(idx)
            count += len(idx)
        return total / count

    def fit(
        self,
        train: PathDataset,
        val: PathDataset,
        *,
        on_epoch_end: Callable[[Trainer], None] | None = None,
        progress: Callable[[int, int, float], None] | None = None,
        time_budget_s: float | None = None,
    ) -> list[dict[str, float]]:
        """Train from the current epoch to ``config.epochs``.

        Parameters
        ----------
        train, val : PathDataset
        on_epoch_end : callable, optional
            Called with the trainer after every epoch (save a checkpoint there).
        progress : callable, optional
            ``progress(batch, n_batches, loss)`` after each batch.
        time_budget_s : float, optional
            Stop after the first epoch that ends past this many seconds (a
            later ``--resume`` continues).

        Returns
        -------
        list of dict
            The per-epoch history (epoch, train_loss, val_loss, lr, seconds).

        Raises
        ------
        InputError
            If epochs are left and ``train`` holds no instance (the epochs would leave
            the network untrained, yet end as if trained).
        """
        if self.epoch < self.config.epochs and len(train) == 0:
            raise InputError(
                f"no instance to train on ({len(val)} held out for validation): give more "
                "data (a larger --limit, more demonstrations or scenes) or hold fewer out"
            )
        t_start = time.perf_counter()
        while self.epoch < self.config.epochs:
            t0 = time.perf_counter()
            lr = self.lr_at(self.epoch)
            tr = self.train_epoch(train, progress)
            va = self.validate(val)
            dt = time.perf_counter() - t0
            prev = self.history[-1]["elapsed_s"] if self.history else 0.0
            self.history.append(
                {
                    "epoch": self.epoch + 1,
                    "train_loss": tr,
                    "val_loss": va,
                    "lr": lr,
                    "epoch_s": dt,
                    "elapsed_s": prev + dt,
                }
            )
            if va < self.best_val:
                self.best_val = va
                self.best_state = {
                    k: v.detach().clone() for k, v in self.model.state_dict().items()
                }
            self.epoch += 1
            log.info(
                "epoch %d/%d: train %.5f, val %.5f, lr %.2e, %.1f s",
                self.epoch,
                self.config.epochs,
                tr,
                va,
                lr,
                dt,
            )
            if on_epoch_end:
                on_epoch_end(self)
            if time_budget_s is not None and time.perf_counter() - t_start > time_budget_s:
                log.info("time budget reached after epoch %d", self.epoch)
                break
        return self.history

    # ---------------------------------------------------------- checkpoints
    def checkpoint(self) -> dict[str, Any]:
        """Everything needed to continue exactly (tensors and plain values only)."""
        return {
            "format": "trailblazer-checkpoint",
            "version": 1,
            "config": self.config.to_dict(),
            "net_config": self.net_config.to_dict(),
            "epoch": self.epoch,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "history": list(self.history),
            "best_val": self.best_val,
            "best_state": self.best_state,
            "torch_rng": torch.get_rng_state(),
            "data_key": self.data_key,
        }

    @classmethod
    def from_checkpoint(
        cls, ckpt: dict[str, Any], *, device: str | torch.device = "cpu", epochs: int | None = None
    ) -> Trainer:
        """Restore a trainer from :meth:`checkpoint` (``epochs`` may extend the run)."""
        cfg = dict(ckpt["config"])
        if epochs is not None:
            cfg["epochs"] = int(epochs)
        config = TrainConfig.from_dict(cfg)
        t = cls(config, channels=int(ckpt["net_config"]["in_channels"]), device=device)
        t.model.load_state_dict(ckpt["model"])
        t.optimizer.load_state_dict(ckpt["optimizer"])
        t.epoch = int(ckpt["epoch"])
        t.history = [dict(h) for h in ckpt["history"]]
        t.best_val = float(ckpt["best_val"])
        t.best_state = ckpt.get("best_state")
        torch.set_rng_state(ckpt["torch_rng"])
        key = ckpt.get("data_key")  # a checkpoint written before it was kept has none
        t.data_key = dict(key) if isinstance(key, dict) else None
        return t

    def final_state(self, use_best: bool = True) -> dict[str, torch.Tensor]:
        """Weights to ship: the best validation epoch's, or the last."""
        if use_best and self.best_state is not None:
            return self.best_state
        return self.model.state_dict()
