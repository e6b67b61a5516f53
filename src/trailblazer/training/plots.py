"""Loss curves of a training run as a matplotlib Figure (saved by :mod:`trailblazer.io.figures`).

Examples
--------
>>> fig = loss_curve_figure([{"epoch": 1, "train_loss": 0.1, "val_loss": 0.12},
...                          {"epoch": 2, "train_loss": 0.05, "val_loss": 0.07}])
>>> len(fig.axes)
1
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

__all__ = ["loss_curve_figure"]


def loss_curve_figure(history: Sequence[dict[str, Any]], title: str = "Training") -> Figure:
    """Training and validation history-L1 loss per epoch (like the paper's Figure 4)."""
    fig = Figure(figsize=(6, 4))
    ax = fig.add_subplot(1, 1, 1)
    ep = [h["epoch"] for h in history]
    ax.plot(ep, [h["train_loss"] for h in history], "o-", label="training")
    ax.plot(ep, [h["val_loss"] for h in history], "s-", label="validation")
    ax.set_xlabel("epoch")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("L1 loss (search history vs. expert path)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig
