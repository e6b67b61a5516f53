"""Preview of a feature stack: the four network layers side by side (the paper's Figure 1)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from trailblazer.errors import InputError
from trailblazer.features.terrain import hillshade
from trailblazer.raster import Raster
from trailblazer.semantic import (
    SEMANTIC_COLORS,
    SEMANTIC_LABELS,
    SemanticClass,
    semantic_cmap,
    semantic_norm,
)

__all__ = ["feature_preview"]


def _rgb(c: tuple[int, int, int]) -> tuple[float, ...]:
    """Matplotlib colour (0–1 channels) of a SEMANTIC_COLORS entry (0–255 channels)."""
    return tuple(v / 255.0 for v in c)


def _extent(r: Raster) -> tuple[float, float, float, float]:
    minx, miny, maxx, maxy = r.grid.bounds
    return (minx, maxx, miny, maxy)


def feature_preview(stack: Raster, title: str | None = None) -> Figure:
    """A figure of the semantic, height, slope and intensity layers.

    The axes are the grid's world coordinates (metres), drawn north-up from the
    affine transform; height is shaded with a hillshade. Returns the figure
    (nothing is shown or saved here).

    Parameters
    ----------
    stack : Raster
        A feature stack (see :mod:`trailblazer.stack`).
    title : str, optional
        Figure title.
    """

    if not (stack.grid.is_north_up and stack.grid.transform.e < 0):
        raise InputError("previews are drawn for north-up grids only (negative y resolution)")
    ext = _extent(stack)
    aspect = (ext[1] - ext[0]) / max(ext[3] - ext[2], 1e-9)
    panel_w = float(np.clip(4.6 * aspect, 1.6, 7.0))
    fig = Figure(figsize=(4 * (panel_w + 1.0), 5.2), layout="constrained")
    axes = fig.subplots(1, 4, sharex=True, sharey=True)
    sem = stack.band("semantic")
    axes[0].imshow(
        sem, cmap=semantic_cmap(), norm=semantic_norm(), extent=ext, interpolation="nearest"
    )
    axes[0].set_title("semantic")
    present = sorted({int(v) for v in np.unique(sem[np.isfinite(sem)])})
    axes[0].legend(
        handles=[
            Patch(
                color=_rgb(SEMANTIC_COLORS[SemanticClass(c)]),
                label=SEMANTIC_LABELS[SemanticClass(c)],
            )
            for c in present
            if 0 <= c < 6
        ],
        loc="lower left",
        fontsize=7,
        framealpha=0.8,
    )

    h = stack.band("height")
    im = axes[1].imshow(h, cmap="terrain", extent=ext, interpolation="nearest")
    if np.isfinite(h).sum() > 4:
        axes[1].imshow(
            hillshade(h, stack.grid), cmap="gray", alpha=0.35, extent=ext, interpolation="nearest"
        )
    fig.colorbar(im, ax=axes[1], shrink=0.8, label="m")
    axes[1].set_title("height")

    im = axes[2].imshow(
        stack.band("slope"),
        cmap="magma",
        vmin=0,
        vmax=max(
            5.0,
            float(np.nanpercentile(stack.band("slope"), 99))
            if np.isfinite(stack.band("slope")).any()
            else 45.0,
        ),
        extent=ext,
        interpolation="nearest",
    )
    fig.colorbar(im, ax=axes[2], shrink=0.8, label="degrees")
    axes[2].set_title("slope")

    inten = stack.band("intensity")
    if np.isfinite(inten).any():
        lo, hi = np.nanpercentile(inten, [1, 99])
        im = axes[3].imshow(
            inten,
            cmap="gray",
            vmin=lo,
            vmax=max(hi, lo + 1e-3),
            extent=ext,
            interpolation="nearest",
        )
        fig.colorbar(im, ax=axes[3], shrink=0.8, label="0–1 (display stretched 1–99 %)")
        axes[3].set_title("intensity")
    else:
        axes[3].imshow(
            hillshade(h, stack.grid) if np.isfinite(h).sum() > 4 else np.zeros_like(h),
            cmap="gray",
            extent=ext,
            interpolation="nearest",
        )
        axes[3].set_title("intensity (no LiDAR: hillshade shown)")
    code = stack.grid.crs.to_epsg()
    for ax in axes:
        ax.set_xlabel(f"x (m, {'EPSG:' + str(code) if code else stack.grid.crs.name})")
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel("y (m)")
    if title:
        fig.suptitle(title)
    return fig
