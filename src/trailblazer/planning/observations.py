"""The one rule that turns observations (areas reported impassable, costlier, cleared) into costs.

An observation (:class:`trailblazer.io.observations.Observation`, or anything with its
``action``, ``factor`` and ``polygon`` attributes) covers the cells whose centre lies inside its
polygon (:func:`area_cells`). Starting from the model's costs, observations apply in order, the
later winning where they overlap:

* ``impassable``: ``inf``;
* ``scale``: the model's cost × ``factor`` (the *model's*, so repeating a report does not
  compound it; an impassable cell stays impassable);
* ``clear``: the model's cost.

:func:`apply_observations` applies them to a whole costmap (``trailblazer run``);
:func:`edited_costs` to one window (``trailblazer serve`` repairs only the window an edit
touches, with :class:`~trailblazer.planning.incremental.GlobalCostmap`). The two agree cell for
cell (tested).

Examples
--------
>>> from shapely.geometry import box
>>> from types import SimpleNamespace as Obs
>>> g = GridSpec.from_bounds((0, 0, 50, 30), 10, "EPSG:32632")
>>> cm = Raster(np.ones((3, 5)), g, ("cost",))
>>> obs = [Obs(action="scale", factor=4.0, polygon=box(0, 0, 30, 30)),
...        Obs(action="impassable", factor=None, polygon=box(20, 10, 30, 20))]
>>> apply_observations(cm, obs, crs="EPSG:32632").band("cost").tolist()
[[4.0, 4.0, 4.0, 1.0, 1.0], [4.0, 4.0, inf, 1.0, 1.0], [4.0, 4.0, 4.0, 1.0, 1.0]]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from trailblazer.errors import InputError, NoOverlapError
from trailblazer.grid import GridSpec, Window, parse_crs, transform_points
from trailblazer.planning.search import costmap_array
from trailblazer.raster import Raster

__all__ = [
    "AreaCells",
    "AreaReport",
    "apply_observations",
    "area_cells",
    "edited_costs",
]

_WGS84 = "EPSG:4326"


class AreaReport(Protocol):
    """What the rule reads of an observation."""

    @property
    def action(self) -> str: ...  # "impassable" | "scale" | "clear"

    @property
    def factor(self) -> float | None: ...

    @property
    def polygon(self) -> Any: ...  # shapely geometry


@dataclass(frozen=True)
class AreaCells:
    """The cells an area covers.

    Attributes
    ----------
    window : Window
        The block of the grid holding them.
    mask : ndarray of bool, shape (window.height, window.width)
        True on the cells whose centre lies inside the area.
    """

    window: Window
    mask: np.ndarray


def area_cells(grid: GridSpec, polygon: Any, *, crs: Any = _WGS84, what: str = "area") -> AreaCells:
    """The cells of ``grid`` whose centre lies inside ``polygon``.

    Parameters
    ----------
    grid : GridSpec
    polygon : shapely geometry
        In ``crs`` (default WGS 84 longitude/latitude).
    crs : CRS-like
    what : str
        What it is, for messages.

    Raises
    ------
    InputError
        If the area lies outside the grid, or covers no cell centre (smaller than a cell).
    """
    import shapely
    from rasterio.features import geometry_mask
    from shapely.geometry import mapping

    geom = polygon
    if parse_crs(crs) != grid.crs:
        src = parse_crs(crs)

        def _tr(xy: np.ndarray) -> np.ndarray:
            return np.stack(transform_points(xy[:, 0], xy[:, 1], src, grid.crs), axis=1)

        geom = shapely.transform(polygon, _tr)
    try:
        win = grid.window(geom.bounds)
    except NoOverlapError:
        raise InputError(
            f"{what} lies outside the site (site bounds {_fmt(grid.bounds)} in {grid.crs.name})"
        ) from None
    sub = grid.subgrid(win)
    mask = geometry_mask([mapping(geom)], out_shape=sub.shape, transform=sub.transform, invert=True)
    if not mask.any():
        dy, dx = grid.cell_size_m
        raise InputError(
            f"{what} covers no cell centre of the site (cells are {dx:.3g} × {dy:.3g} m): "
            "draw it larger, or inside the site"
        )
    return AreaCells(win, mask)


def _fmt(bounds: tuple[float, float, float, float]) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in bounds) + ")"


def edited_costs(
    model: np.ndarray,
    edits: Sequence[tuple[AreaReport, AreaCells]],
    window: Window,
) -> np.ndarray:
    """Costs of ``window`` after the observations, applied in order to the model's costs.

    Parameters
    ----------
    model : ndarray of float64, shape (H, W)
        The model's costs (``inf`` = impassable).
    edits : sequence of (observation, AreaCells)
        Each observation with its cells (:func:`area_cells`), in order.
    window : Window

    Returns
    -------
    ndarray of float64, shape (window.height, window.width)
    """
    base = np.asarray(model[window.slices], dtype=np.float64)
    out = base.copy()
    for obs, cells in edits:
        ov = window.overlap(cells.window)
        if ov is None:
            continue
        in_win, in_cells = ov
        m = cells.mask[in_cells]
        target = out[in_win]
        if obs.action == "impassable":
            target[m] = np.inf
        elif obs.action == "scale":
            target[m] = base[in_win][m] * float(obs.factor)  # type: ignore[arg-type]
        elif obs.action == "clear":
            target[m] = base[in_win][m]
        else:
            raise InputError(f"unknown observation action {obs.action!r}")
    return out


def apply_observations(
    costmap: Raster,
    observations: Sequence[AreaReport],
    *,
    band: str | None = None,
    crs: Any = _WGS84,
    cells: Sequence[AreaCells] | None = None,
) -> Raster:
    """The costmap with the observations applied (see the module docstring).

    Parameters
    ----------
    costmap : Raster
        The model's costmap (nodata/NaN/inf = impassable).
    observations : sequence of Observation
        In order; polygons in ``crs`` (default WGS 84 longitude/latitude).
    band : str, optional
        Cost band of a multi-band raster.
    cells : sequence of AreaCells, optional
        The observations' cells (:func:`area_cells`), when already known.

    Returns
    -------
    Raster
        One ``cost`` band (``inf`` = impassable), the costmap's tags kept; the costmap itself
        when there are no observations.

    Raises
    ------
    InputError
        An observation outside the costmap or smaller than a cell (the message names it).
    """
    if not observations:
        return costmap
    model = costmap_array(costmap, band)
    if cells is None:
        cells = [
            area_cells(costmap.grid, o.polygon, crs=crs, what=f"observation {i + 1}")
            for i, o in enumerate(observations)
        ]
    edits = list(zip(observations, cells, strict=True))
    full = Window(0, 0, *model.shape)
    out = edited_costs(model, edits, full)
    tags = {**costmap.tags, "observations": str(len(observations))}
    return Raster(out, costmap.grid, ("cost",), nodata=None, tags=tags)
