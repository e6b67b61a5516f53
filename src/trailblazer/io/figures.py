"""Saving matplotlib figures atomically."""

from __future__ import annotations

import os
from pathlib import Path

from matplotlib.figure import Figure

from trailblazer.io.atomic import atomic_path

__all__ = ["save_figure"]


def save_figure(
    fig: Figure, path: str | os.PathLike[str], *, overwrite: bool = False, dpi: int = 110
) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix) via a temporary file."""
    with atomic_path(path, overwrite) as tmp:
        fig.savefig(tmp, dpi=dpi)
    return Path(path)
