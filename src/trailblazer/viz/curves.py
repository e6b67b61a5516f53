"""Training curves: train and validation loss per epoch, and any other logged metric.

The log is a table with columns ``epoch``, ``train_loss`` and optionally
``val_loss`` (NaN on epochs without validation) and further numeric columns
(``lr``, ``val_iou`` ...), e.g. the CSV the training loop writes, read with
:func:`trailblazer.export.curves.read_training_log`.

Examples
--------
>>> fig = training_curves({"epoch": [1, 2, 3], "train_loss": [1.0, 0.6, 0.5],
...                        "val_loss": [1.1, 0.7, 0.65]})
>>> len(fig.axes)
1
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from trailblazer.errors import InputError

__all__ = ["training_curves"]

_LOSSES = ("train_loss", "val_loss")
#: Colour and legend label of each loss.
_STYLES = {"train_loss": ("#1f77b4", "train"), "val_loss": ("#d62728", "validation")}


def _column(log: Mapping[str, Any], name: str) -> np.ndarray:
    try:
        return np.asarray(log[name], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(f"training log: column {name!r} is not numeric ({exc})") from exc


def _series(log: Mapping[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The epochs and the plottable columns of a training log.

    Parameters
    ----------
    log : mapping of str to array_like
        See :func:`training_curves`.

    Returns
    -------
    epoch : ndarray of float64
    series : dict of str to ndarray of float64
        Numeric columns other than ``epoch`` with at least one finite value, in
        the log's order (text columns are left out).

    Raises
    ------
    InputError
        If a required column is missing or a loss is not numeric, lengths
        differ or there are no rows.
    """
    cols = list(log.keys())
    missing = [c for c in ("epoch", "train_loss") if c not in cols]
    if missing:
        raise InputError(f"training log: missing column(s) {missing}; columns are {cols}")
    epoch = _column(log, "epoch")
    if epoch.size == 0:
        raise InputError("training log: no rows")
    series: dict[str, np.ndarray] = {}
    for c in cols:
        if c == "epoch":
            continue
        try:
            v = np.asarray(log[c], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            if c in _LOSSES:
                raise InputError(f"training log: column {c!r} is not numeric") from None
            continue  # text columns (timestamps, notes) are not plotted
        if v.size != epoch.size:
            raise InputError(
                f"training log: column {c!r} has {v.size} rows, epoch has {epoch.size}"
            )
        if np.isfinite(v).any():
            series[c] = v
    return epoch, series


def _log_scale(series: Mapping[str, np.ndarray]) -> bool:
    """Whether the losses are all positive and span more than ×30 (the default ``logy``)."""
    losses = np.concatenate(
        [series[c][np.isfinite(series[c])] for c in _LOSSES if c in series] or [np.array([1.0])]
    )
    pos = losses[losses > 0]
    return bool(pos.size == losses.size and pos.size and pos.max() / pos.min() > 30)


def _plot_losses(ax: Axes, epoch: np.ndarray, series: Mapping[str, np.ndarray], logy: bool) -> None:
    """Draw the train and validation losses, the best validation epoch starred.

    Parameters
    ----------
    ax : matplotlib Axes
    epoch : ndarray
    series : mapping of str to ndarray
        Columns from :func:`_series`; only ``train_loss`` and ``val_loss`` are drawn.
    logy : bool
        Logarithmic loss axis.
    """
    for c in _LOSSES:
        if c not in series:
            continue
        v = series[c]
        ok = np.isfinite(v)
        colour, label = _STYLES[c]
        ax.plot(
            epoch[ok],
            v[ok],
            marker="o" if ok.sum() <= 30 else None,
            ms=3,
            color=colour,
            label=label,
        )
    if "val_loss" in series:
        v = series["val_loss"]
        best = int(np.nanargmin(v))
        ax.plot(
            [epoch[best]],
            [v[best]],
            marker="*",
            ms=14,
            color=_STYLES["val_loss"][0],
            ls="none",
            label=f"best validation: {v[best]:.4g} (epoch {epoch[best]:g})",
        )
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("loss")


def _plot_others(
    ax: Axes, epoch: np.ndarray, series: Mapping[str, np.ndarray], names: list[str]
) -> None:
    """Draw the metrics other than the losses (``lr``, ``val_iou`` ...) on their own axes.

    Parameters
    ----------
    ax : matplotlib Axes
    epoch : ndarray
    series : mapping of str to ndarray
        Columns from :func:`_series`.
    names : list of str
        The columns to draw.
    """
    for c in names:
        v = series[c]
        ok = np.isfinite(v)
        ax.plot(epoch[ok], v[ok], label=c)
    ax.set_xlabel("epoch")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("other metrics")


def training_curves(
    log: Mapping[str, Any],
    *,
    title: str | None = None,
    logy: bool | None = None,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Plot a training log.

    Parameters
    ----------
    log : mapping of str to array_like (or a pandas DataFrame)
        Columns of equal length; ``epoch`` and ``train_loss`` are required,
        ``val_loss`` and other numeric columns are optional. Non-numeric
        columns are ignored.
    title : str, optional
    logy : bool, optional
        Logarithmic loss axis; default when positive losses span more than ×30.
    figsize : (float, float), optional
        Inches.

    Returns
    -------
    matplotlib.figure.Figure
        Losses on the first axes (best validation epoch marked); other metrics,
        if any, on a second one.

    Raises
    ------
    InputError
        If a required column is missing, lengths differ or there are no rows.
    """
    epoch, series = _series(log)
    others = [c for c in series if c not in _LOSSES]
    n = 2 if others else 1
    fig = Figure(figsize=figsize or (7.5 * n, 4.5), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    _plot_losses(axes[0], epoch, series, _log_scale(series) if logy is None else logy)
    if others:
        _plot_others(axes[1], epoch, series, others)
    if title:
        fig.suptitle(title)
    return fig
