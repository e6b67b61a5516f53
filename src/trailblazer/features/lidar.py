"""LiDAR point chunks to feature grids: height, intensity, density, ground, slope.

Takes the :class:`~trailblazer.io.lidar.PointChunk` stream of
:func:`trailblazer.io.lidar.iter_lidar_points` (or any iterable of objects with
the same fields) and accumulates every chunk into one grid, so tiles join
seamlessly.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from trailblazer.errors import InputError, NoOverlapError
from trailblazer.features.binning import CellAccumulator
from trailblazer.features.terrain import fill_holes, slope_degrees
from trailblazer.grid import GridSpec
from trailblazer.raster import Raster

if TYPE_CHECKING:
    from trailblazer.io.lidar import PointChunk

__all__ = ["LIDAR_BANDS", "grid_lidar"]

logger = logging.getLogger(__name__)

#: Bands of :func:`grid_lidar`, in order.
LIDAR_BANDS = ("height", "intensity", "count", "density", "ground", "slope")

GROUND_CLASS = 2


@dataclass
class _Sums:
    """Per-cell sums of a point stream.

    Attributes
    ----------
    acc : CellAccumulator
        All points: ``z`` (m) and ``intensity``.
    gacc : CellAccumulator
        Ground points (class 2): ``z`` (m).
    imax : float
        Largest intensity read (``-inf`` without points).
    read : int
        Points read (on the grid or not).
    datums : set of str
        Vertical datums the chunks name.
    """

    acc: CellAccumulator
    gacc: CellAccumulator
    imax: float = -np.inf
    read: int = 0
    datums: set[str] = field(default_factory=set)


def _accumulate(chunks: Iterable[PointChunk], grid: GridSpec) -> _Sums:
    """Add every chunk's points to per-cell accumulators on ``grid``.

    Raises
    ------
    NoOverlapError
        If no point falls on the grid.
    """
    s = _Sums(
        CellAccumulator(grid, ("z", "intensity"), minmax=False),
        CellAccumulator(grid, ("z",), minmax=False),
    )
    for ch in chunks:
        seen = getattr(ch, "intensity_max_read", None)
        if seen is not None:
            s.imax = max(s.imax, float(seen))
        if len(ch) == 0:
            continue
        s.read += len(ch)
        s.imax = max(s.imax, float(np.max(ch.intensity)))
        if ch.vertical_datum:
            s.datums.add(ch.vertical_datum)
        s.acc.add(ch.x, ch.y, z=ch.z, intensity=ch.intensity)
        g = ch.classification == GROUND_CLASS
        if g.any():
            s.gacc.add(ch.x[g], ch.y[g], z=ch.z[g])
    if s.acc.points_inside == 0:
        raise NoOverlapError(
            f"no LiDAR points fall on the grid ({s.read} points read, grid {grid.bounds})"
        )
    return s


def _intensity_bounds(
    intensity_range: tuple[float, float] | None, imax: float
) -> tuple[float, float]:
    """``(lo, hi)`` of the intensity mapped to 0..1: ``intensity_range``, or ``(0, imax)``.

    Raises
    ------
    InputError
        If the range is empty.
    """
    if intensity_range is None:
        intensity_range = (0.0, imax if imax > 0 else 1.0)
    lo, hi = (float(v) for v in intensity_range)
    if not hi > lo:
        raise InputError(f"intensity range is empty: {intensity_range}")
    return lo, hi


def _ground(
    s: _Sums, count: np.ndarray, height: np.ndarray, fill_max_distance_cells: float | None
) -> tuple[np.ndarray, str]:
    """The ground surface, holes filled inside the data footprint, and its source.

    Parameters
    ----------
    s : _Sums
        The accumulated points.
    count : ndarray, shape (rows, cols)
        Points per cell.
    height : ndarray of float, shape (rows, cols)
        Mean z of all points (m), NaN where none: the ground without class-2 points.
    fill_max_distance_cells : float or None
        Limit for filling holes (None: fill every hole inside the footprint).

    Returns
    -------
    ground : ndarray of float, shape (rows, cols)
        Metres; NaN outside the footprint (cells with points plus enclosed empty areas).
    source : str
        ``"class 2"`` or ``"all points (no ground class)"``.
    """
    footprint = ndimage.binary_fill_holes(count > 0)
    if s.gacc.points_inside > 0:
        source = "class 2"
        ground_raw = s.gacc.mean("z")
    else:
        source = "all points (no ground class)"
        logger.info("no ground-classified points on the grid; ground = mean height")
        ground_raw = height
    ground = fill_holes(ground_raw, max_distance_cells=fill_max_distance_cells)
    ground[~footprint] = np.nan
    return ground, source


def grid_lidar(
    chunks: Iterable[PointChunk],
    grid: GridSpec,
    *,
    intensity_range: tuple[float, float] | None = None,
    fill_max_distance_cells: float | None = None,
) -> Raster:
    """Grid LiDAR points into feature bands.

    Parameters
    ----------
    chunks : iterable of PointChunk
        Points in the grid's CRS, z in metres.
    grid : GridSpec
    intensity_range : (lo, hi), optional
        Sensor intensity range mapped to 0..1. Default ``(0, max)`` with ``max``
        the largest intensity of all input points (also those off the grid).
    fill_max_distance_cells : float, optional
        Limit for filling ground holes (default: fill every hole inside the
        data footprint).

    Returns
    -------
    Raster
        float32 bands :data:`LIDAR_BANDS`:

        - ``height``: mean z of all points (m), NaN where no points;
        - ``intensity``: mean intensity scaled by the range, clipped to 0..1;
        - ``count``: points per cell (0, not NaN, where empty);
        - ``density``: points per square metre (per-row cell areas on geographic grids);
        - ``ground``: mean z of ground points (class 2) when the data has any,
          else of all points, with holes filled (nearest) inside the data
          footprint (cells with points, plus enclosed empty areas); NaN outside;
        - ``slope``: degrees, from ``ground``.

        Tags: ``vertical_datum``, ``units``, ``intensity_range``, ``point_count``
        (points on the grid), ``points_read``, ``ground_source``.

    Raises
    ------
    NoOverlapError
        If no point falls on the grid.
    InputError
        If the intensity range is empty.
    """
    s = _accumulate(chunks, grid)
    lo, hi = _intensity_bounds(intensity_range, s.imax)
    acc, gacc = s.acc, s.gacc

    count = acc.count()
    height = acc.mean("z")
    inten = np.clip((acc.mean("intensity") - lo) / (hi - lo), 0.0, 1.0)
    dx, dy = grid.cell_sizes_m()
    density = count / (dx * dy)[:, None]
    ground, source = _ground(s, count, height, fill_max_distance_cells)
    slope = slope_degrees(ground, grid)

    data = np.stack([height, inten, count.astype(np.float64), density, ground, slope])
    tags = {
        "vertical_datum": ", ".join(sorted(s.datums)) if s.datums else "unknown",
        "units": "height,ground: m; intensity: 0-1; count: points; density: points/m2; "
        "slope: degrees",
        "intensity_range": f"{lo:g},{hi:g}",
        "point_count": str(acc.points_inside),
        "ground_point_count": str(gacc.points_inside),
        "points_read": str(s.read),
        "ground_source": source,
    }
    return Raster(data.astype(np.float32), grid, LIDAR_BANDS, float("nan"), tags)
