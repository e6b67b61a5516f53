"""Preview of a feature stack: the four terrain layers side by side (the paper's Figure 1).

A stack with imagery bands gets a fifth panel, the image in true colour; a layer no input
measured (the stack's ``not_measured`` tag: height and slope of an imagery-only stack) is
drawn empty and titled so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Patch

from trailblazer.errors import InputError
from trailblazer.features.normalize import not_measured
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

#: Extent of a grid as matplotlib's ``imshow`` takes it: (left, right, bottom, top).
_Extent = tuple[float, float, float, float]


def _rgb(c: tuple[int, int, int]) -> tuple[float, float, float]:
    """Matplotlib colour (0–1 channels) of a SEMANTIC_COLORS entry (0–255 channels)."""
    return (c[0] / 255.0, c[1] / 255.0, c[2] / 255.0)


def _extent(r: Raster) -> _Extent:
    minx, miny, maxx, maxy = r.grid.bounds
    return (minx, maxx, miny, maxy)


@dataclass(frozen=True)
class _Panels:
    """Draws the preview's panels of one feature stack on one figure.

    Attributes
    ----------
    fig : matplotlib Figure
        Holds the colour bars.
    stack : Raster
        The feature stack (bands ``semantic``, ``height``, ``slope``, ``intensity``).
    ext : (left, right, bottom, top)
        World extent of the stack's grid.
    """

    fig: Figure
    stack: Raster
    ext: _Extent

    def semantic(self, ax: Axes) -> None:
        """The semantic classes, with a legend of the classes present."""
        sem = self.stack.band("semantic")
        self._show(ax, sem, cmap=semantic_cmap(), norm=semantic_norm())
        ax.set_title("semantic")
        present = sorted({int(v) for v in np.unique(sem[np.isfinite(sem)])})
        ax.legend(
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

    def height(self, ax: Axes) -> None:
        """The heights (terrain colours, a hillshade over them), with a colour bar."""
        h = self.stack.band("height")
        im = self._show(ax, h, cmap="terrain")
        if np.isfinite(h).sum() > 4:
            self._show(ax, hillshade(h, self.stack.grid), cmap="gray", alpha=0.35)
        self._colorbar(ax, im, "m", self._title("height"))

    def slope(self, ax: Axes) -> None:
        """The slopes (0 to their 99th percentile, at least 5 degrees), with a colour bar."""
        slope = self.stack.band("slope")
        top = float(np.nanpercentile(slope, 99)) if np.isfinite(slope).any() else 45.0
        im = self._show(ax, slope, cmap="magma", vmin=0, vmax=max(5.0, top))
        self._colorbar(ax, im, "degrees", self._title("slope"))

    def intensity(self, ax: Axes) -> None:
        """The LiDAR intensity (stretched 1–99 %), or the hillshade when there is none."""
        inten = self.stack.band("intensity")
        if np.isfinite(inten).any():
            lo, hi = np.nanpercentile(inten, [1, 99])
            im = self._show(ax, inten, cmap="gray", vmin=lo, vmax=max(hi, lo + 1e-3))
            self._colorbar(ax, im, "0–1 (display stretched 1–99 %)", "intensity")
            return
        h = self.stack.band("height")
        if np.isfinite(h).sum() <= 4:  # no terrain to shade either
            ax.imshow(np.full(h.shape, np.nan), cmap="gray", extent=self.ext)
            ax.set_title("intensity (not measured)")
            return
        self._show(ax, hillshade(h, self.stack.grid), cmap="gray")
        ax.set_title("intensity (no LiDAR: hillshade shown)")

    def imagery(self, ax: Axes) -> None:
        """The image in true colour (red, green, blue reflectance 0–1; no data white)."""
        rgb = np.stack([self.stack.band(b) for b in ("red", "green", "blue")], axis=-1)
        rgb = np.where(np.isfinite(rgb), np.clip(rgb, 0.0, 1.0), 1.0)
        self._show(ax, rgb)
        ax.set_title("imagery (red, green, blue)")

    def _show(self, ax: Axes, data: np.ndarray, **style: Any) -> AxesImage:
        """Draw ``data`` over the stack's extent, cell by cell (no smoothing between cells)."""
        return ax.imshow(data, extent=self.ext, interpolation="nearest", **style)

    def _colorbar(self, ax: Axes, im: AxesImage, label: str, title: str) -> None:
        """A colour bar of ``im`` labelled ``label`` beside ``ax``, and the panel's title."""
        self.fig.colorbar(im, ax=ax, shrink=0.8, label=label)
        ax.set_title(title)

    def _title(self, band: str) -> str:
        """The panel title of ``band``, saying so when no input measured it."""
        return f"{band} (not measured)" if band in not_measured(self.stack) else band


def feature_preview(stack: Raster, title: str | None = None) -> Figure:
    """A figure of the semantic, height, slope and intensity layers (and the image).

    The axes are the grid's world coordinates (metres), drawn north-up from the
    affine transform; height is shaded with a hillshade. A stack with the bands red,
    green and blue gets a fifth panel of them. Returns the figure (nothing is shown or
    saved here).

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
    imagery = all(b in stack for b in ("red", "green", "blue"))
    n = 5 if imagery else 4
    fig = Figure(figsize=(n * (panel_w + 1.0), 5.2), layout="constrained")
    axes = fig.subplots(1, n, sharex=True, sharey=True)
    panels = _Panels(fig, stack, ext)
    panels.semantic(axes[0])
    panels.height(axes[1])
    panels.slope(axes[2])
    panels.intensity(axes[3])
    if imagery:
        panels.imagery(axes[4])
    code = stack.grid.crs.to_epsg()
    for ax in axes:
        ax.set_xlabel(f"x (m, {'EPSG:' + str(code) if code else stack.grid.crs.name})")
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel("y (m)")
    if title:
        fig.suptitle(title)
    return fig
