"""The costmap and the planned route over a hillshade or the imagery, waypoints numbered.

:func:`costmap_rgba` gives the colours every costmap picture of Trailblazer
uses (also the HTML map): cheap cells green, expensive red, impassable cells
near-black, unknown cells transparent. :func:`route_figure` draws the picture
in the grid's world coordinates (metres, north up).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

from trailblazer.errors import InputError
from trailblazer.features.terrain import hillshade
from trailblazer.grid import GridSpec, row_strips
from trailblazer.io.route_geojson import format_length, parse_route, project_route
from trailblazer.raster import Raster
from trailblazer.warp import coarser, reproject_raster

__all__ = ["COST_CMAP", "IMPASSABLE_RGB", "cost_norm", "costmap_rgba", "route_figure"]

#: Matplotlib colormap of costs (low = green, high = red).
COST_CMAP = "RdYlGn_r"
#: Colour of impassable (infinite-cost) cells, RGB 0–255.
IMPASSABLE_RGB = (35, 10, 45)
#: Colour of the route line and the waypoint markers.
_ROUTE_BLUE = "#1f4fd1"

#: Extent of a grid as matplotlib's ``imshow`` takes it: (left, right, bottom, top).
_Extent = tuple[float, float, float, float]
#: Most cells a route picture draws (its axes hold about 1,200 × 1,000 pixels): a larger
#: costmap is first sampled onto a coarser grid over the same area, so that a site of 10^8
#: cells needs tens of megabytes for its picture, not RGBA copies of gigabytes.
MAX_PICTURE_CELLS = 2048 * 2048
#: Cells :func:`costmap_rgba` colours at a time.
_RGBA_STRIP_CELLS = 1 << 20


def _as_raster(layer: Raster | np.ndarray | None, grid: GridSpec, what: str) -> Raster | None:
    """An array layer on ``grid`` as a Raster (so that it can be brought onto another grid)."""
    if layer is None or isinstance(layer, Raster):
        return layer
    arr = _on_grid(layer, grid, 1 if what == "height" else 3, what, "nearest")
    return Raster(arr.astype(np.float32), grid, tuple(f"{what}{i}" for i in range(len(arr))))


def cost_norm(cost: np.ndarray, vmin: float | None = None, vmax: float | None = None) -> Normalize:
    """The colour scale of a costmap: logarithmic when costs span more than ×20.

    The default range is the 1st–99th percentile of the finite costs.
    """
    c = np.asarray(cost, dtype=np.float64)
    fin = c[np.isfinite(c)]
    if fin.size == 0:
        return Normalize(0.0, 1.0)
    lo = float(np.percentile(fin, 1)) if vmin is None else float(vmin)
    hi = float(np.percentile(fin, 99)) if vmax is None else float(vmax)
    if not hi > lo:
        hi = lo + 1.0
    if lo > 0 and hi / lo > 20:
        return LogNorm(lo, hi)
    return Normalize(lo, hi)


def costmap_rgba(
    cost: np.ndarray,
    norm: Normalize | None = None,
    *,
    cmap: str = COST_CMAP,
    alpha: float = 1.0,
) -> np.ndarray:
    """Colours of a cost array.

    Parameters
    ----------
    cost : ndarray, shape (rows, cols)
        Costs; ``inf`` impassable, NaN unknown.
    norm : matplotlib Normalize, optional
        Colour scale (default :func:`cost_norm`).
    cmap : str
        Matplotlib colormap name.
    alpha : float
        Opacity of known cells (0–1).

    Returns
    -------
    ndarray of uint8, shape (rows, cols, 4)
        RGBA; unknown cells fully transparent, impassable :data:`IMPASSABLE_RGB`.
    """
    import matplotlib

    c = np.asarray(cost)
    norm = norm if norm is not None else cost_norm(c)
    if norm.vmin is None or norm.vmax is None:  # scaled on the whole array, not per strip
        norm.autoscale_None(np.ma.masked_invalid(c))
    colours = matplotlib.colormaps[cmap]
    rgba = np.empty((*c.shape, 4), dtype=np.uint8)
    # strips of rows: the colormap's float64 temporaries stay a few MB each, not ten times
    # the picture (the same colours as in one go)
    strips = row_strips(c.shape, _RGBA_STRIP_CELLS) if c.ndim == 2 else [slice(None)]
    for rows in strips:
        _colour_strip(c[rows].astype(np.float64), norm, colours, alpha, rgba[rows])
    return rgba


def _colour_strip(
    c: np.ndarray, norm: Normalize, colours: Any, alpha: float, out: np.ndarray
) -> None:
    """:func:`costmap_rgba` of some rows, into ``out``."""
    fin = np.isfinite(c)
    scaled = np.ma.masked_invalid(norm(np.where(fin, np.maximum(c, 1e-12), np.nan)))
    out[...] = colours(np.ma.filled(scaled, 0.0), bytes=True)
    out[..., 3] = int(round(255 * alpha))
    imp = ~fin & ~np.isnan(c)
    out[imp, :3] = IMPASSABLE_RGB
    out[imp, 3] = 255  # impassable stays visible over any background
    out[np.isnan(c), 3] = 0


def _on_grid(
    layer: Raster | np.ndarray, grid: GridSpec, bands: int, what: str, resampling: str
) -> np.ndarray:
    """``layer`` as a float (bands, rows, cols) array on ``grid`` (reprojecting a Raster)."""
    if isinstance(layer, Raster):
        if layer.grid != grid:
            layer = reproject_raster(layer, grid, resampling)
        arr = np.asarray(layer.data, dtype=np.float64)
    else:
        arr = np.asarray(layer, dtype=np.float64)
        if arr.ndim == 2:
            arr = arr[np.newaxis]
        if arr.ndim == 3 and arr.shape[-1] in (3, 4) and arr.shape[0] not in (3, 4):
            arr = np.moveaxis(arr, -1, 0)  # (rows, cols, 3) image layout -> band first
    if arr.ndim != 3 or tuple(arr.shape[1:]) != grid.shape or arr.shape[0] < bands:
        raise InputError(f"{what}: expected {bands} band(s) of shape {grid.shape}, got {arr.shape}")
    return arr[:bands]


def _draw_background(
    ax: Axes,
    grid: GridSpec,
    ext: _Extent,
    image: Raster | np.ndarray | None,
    height: Raster | np.ndarray | None,
) -> str:
    """Draw the imagery, else the hillshade of ``height``, under the costmap.

    Parameters
    ----------
    ax : matplotlib Axes
    grid : GridSpec
        The costmap's grid (layers are brought onto it).
    ext : (left, right, bottom, top)
        The grid's extent in world coordinates.
    image, height : Raster or ndarray, optional
        See :func:`route_figure`.

    Returns
    -------
    str
        What was drawn: ``"image"``, ``"hillshade"`` or ``"none"`` (no image,
        and no height or too few finite heights).
    """
    if image is not None:
        rgb = _on_grid(image, grid, 3, "image", "bilinear")
        if np.nanmax(rgb) > 1.5:
            rgb = rgb / 255.0
        rgb = np.nan_to_num(np.clip(rgb, 0.0, 1.0), nan=0.85)
        ax.imshow(np.moveaxis(rgb, 0, -1), extent=ext, interpolation="nearest")
        return "image"
    if height is None:
        return "none"
    z = _on_grid(height, grid, 1, "height", "bilinear")[0]
    if np.isfinite(z).sum() <= 4:
        return "none"
    ax.imshow(
        np.ma.masked_invalid(hillshade(z, grid)),
        cmap="gray",
        vmin=0,
        vmax=1,
        extent=ext,
        interpolation="bilinear",
    )
    return "hillshade"


def _draw_route(ax: Axes, route: Mapping[str, Any], grid: GridSpec) -> None:
    """Draw the route line (white casing, blue line) and numbered waypoints, with a legend.

    Parameters
    ----------
    ax : matplotlib Axes
    route : dict
        Route FeatureCollection (WGS 84).
    grid : GridSpec
        The picture's grid (its CRS gives the drawing coordinates).
    """
    geom = parse_route(route)
    xy = project_route(geom, grid.crs)
    x, y = xy["route"]
    ax.plot(x, y, color="white", lw=4.0, solid_capstyle="round", zorder=3)
    ax.plot(
        x,
        y,
        color=_ROUTE_BLUE,
        lw=2.0,
        solid_capstyle="round",
        zorder=4,
        label=f"route: {format_length(geom.length_m)}, cost {geom.cost:.4g}",
    )
    wx, wy = xy["waypoints"]
    for i, px, py in zip(geom.waypoint_index.tolist(), wx, wy, strict=True):
        ax.text(
            px,
            py,
            str(i),
            ha="center",
            va="center",
            fontsize=9,
            fontweight="bold",
            color="white",
            zorder=6,
            bbox={"boxstyle": "circle,pad=0.3", "fc": _ROUTE_BLUE, "ec": "white", "lw": 1.5},
        )
    ax.legend(loc="lower right", fontsize=8, framealpha=0.85)


def _frame_axes(ax: Axes, grid: GridSpec) -> None:
    """Limits, equal aspect and easting/northing labels of a picture of ``grid``.

    Parameters
    ----------
    ax : matplotlib Axes
    grid : GridSpec
        North-up grid the picture shows.
    """
    minx, miny, maxx, maxy = grid.bounds
    ax.set_xlim(minx, maxx)
    ax.set_ylim(miny, maxy)
    ax.set_aspect("equal")
    code = grid.crs.to_epsg()
    ax.set_xlabel(f"easting (m, {'EPSG:' + str(code) if code else grid.crs.name})")
    ax.set_ylabel("northing (m)")
    ax.tick_params(labelsize=7)
    ax.ticklabel_format(useOffset=False, style="plain")


def route_figure(
    costmap: Raster,
    route: Mapping[str, Any] | None = None,
    *,
    height: Raster | np.ndarray | None = None,
    image: Raster | np.ndarray | None = None,
    band: str = "cost",
    alpha: float = 0.55,
    title: str | None = None,
    figsize: tuple[float, float] = (9.0, 7.5),
) -> Figure:
    """The costmap (semi-transparent) and route over a hillshade or an image.

    Parameters
    ----------
    costmap : Raster
        Band ``band``: costs, ``inf`` impassable, NaN unknown; north-up grid.
    route : dict, optional
        Route FeatureCollection (WGS 84, see :mod:`trailblazer.export.route`).
    height : Raster or ndarray, optional
        Heights (metres) for the hillshade background: a Raster (reprojected
        onto the costmap grid when it differs; its first band) or an array of
        shape ``(rows, cols)`` on the costmap grid.
    image : Raster or ndarray, optional
        RGB background instead of the hillshade: a Raster with 3+ bands (first
        three = red, green, blue; 0–255 or 0–1), or an array ``(3, rows, cols)``
        / ``(rows, cols, 3)`` on the costmap grid.
    band : str
        Cost band name.
    alpha : float
        Opacity of the costmap over the background.
    title : str, optional
    figsize : (float, float)
        Inches.

    Returns
    -------
    matplotlib.figure.Figure
        Nothing is shown or saved.
    """

    if not costmap.grid.is_north_up:
        raise InputError("route pictures are drawn for north-up grids only")
    view = costmap.grid.at_most(MAX_PICTURE_CELLS)
    if view != costmap.grid:
        height = _as_raster(height, costmap.grid, "height")
        image = _as_raster(image, costmap.grid, "image")
        costmap = coarser(costmap, MAX_PICTURE_CELLS, "nearest", bands=[band])
    grid = costmap.grid
    minx, miny, maxx, maxy = grid.bounds
    ext = (minx, maxx, miny, maxy)
    cost = np.asarray(costmap.band(band), dtype=np.float64)
    norm = cost_norm(cost)
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.subplots()
    ax.set_facecolor("#dddddd")
    background = _draw_background(ax, grid, ext, image, height)
    a = alpha if background != "none" else 1.0
    ax.imshow(costmap_rgba(cost, norm, alpha=a), extent=ext, interpolation="nearest")
    sm = ScalarMappable(norm=norm, cmap=COST_CMAP)
    fig.colorbar(sm, ax=ax, shrink=0.75, label=f"cost ({band}); near-black = impassable")
    if route is not None:
        _draw_route(ax, route, grid)
    _frame_axes(ax, grid)
    default = "costmap and route" + (f" over the {background}" if background != "none" else "")
    ax.set_title(title or default)
    return fig
