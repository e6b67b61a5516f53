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
from matplotlib.figure import Figure

from trailblazer.errors import InputError

__all__ = ["training_curves"]

_LOSSES = ("train_loss", "val_loss")


def _column(log: Mapping[str, Any], name: str) -> np.ndarray:
    try:
        return np.asarray(log[name], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputError(f"training log: column {name!r} is not numeric ({exc})") from exc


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
    others = [c for c in series if c not in _LOSSES]
    n = 2 if others else 1
    fig = Figure(figsize=figsize or (7.5 * n, 4.5), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    ax = axes[0]
    styles = {"train_loss": ("#1f77b4", "train"), "val_loss": ("#d62728", "validation")}
    losses = np.concatenate(
        [series[c][np.isfinite(series[c])] for c in _LOSSES if c in series] or [np.array([1.0])]
    )
    for c in _LOSSES:
        if c not in series:
            continue
        v = series[c]
        ok = np.isfinite(v)
        colour, label = styles[c]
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
            color="#d62728",
            ls="none",
            label=f"best validation: {v[best]:.4g} (epoch {epoch[best]:g})",
        )
    if logy is None:
        pos = losses[losses > 0]
        logy = bool(pos.size == losses.size and pos.size and pos.max() / pos.min() > 30)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("loss")
    if others:
        ax2 = axes[1]
        for c in others:
            v = series[c]
            ok = np.isfinite(v)
            ax2.plot(epoch[ok], v[ok], label=c)
        ax2.set_xlabel("epoch")
        ax2.grid(True, alpha=0.3)
        ax2.legend(fontsize=8)
        ax2.set_title("other metrics")
    if title:
        fig.suptitle(title)
    return fig
