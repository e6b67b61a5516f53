"""Inflation of impassable cells by a vehicle radius (like Nav2's inflation layer).

A vehicle whose centre is closer than its radius to an impassable cell collides with it, so a
planner that treats the vehicle as a point must see those cells as impassable too. Distances are
measured between cell centres with :func:`scipy.ndimage.distance_transform_edt` (anisotropic cell
sizes supported). Optionally, a band beyond the radius gets a cost penalty decaying exponentially
with distance, which keeps routes away from obstacles when there is room.

Examples
--------
>>> import numpy as np
>>> c = np.ones((1, 7)); c[0, 3] = np.inf
>>> inflate_costs(c, 1.0).tolist()
[[1.0, 1.0, inf, inf, inf, 1.0, 1.0]]
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from trailblazer.errors import InputError
from trailblazer.planning.search import _cell_size, costmap_array, grid_cell_size, validate_costs
from trailblazer.raster import Raster

__all__ = ["obstacle_distance", "inflate_costs", "inflate"]


def obstacle_distance(
    cost: npt.ArrayLike, cell_size: float | tuple[float, float] = 1.0
) -> np.ndarray:
    """Distance (length unit of ``cell_size``) from each cell centre to the nearest impassable
    cell centre; ``inf`` everywhere when no cell is impassable, 0 on impassable cells."""
    arr = np.asarray(cost, dtype=np.float64)
    free = np.isfinite(arr)
    if free.all():
        return np.full(arr.shape, np.inf)
    dy, dx = _cell_size(cell_size)
    out: np.ndarray = ndimage.distance_transform_edt(free, sampling=(dy, dx))
    return out


def inflate_costs(
    cost: npt.ArrayLike,
    radius: float,
    *,
    cell_size: float | tuple[float, float] = 1.0,
    decay_distance: float = 0.0,
    penalty: float = 0.0,
) -> np.ndarray:
    """Mark cells within ``radius`` of an impassable cell impassable; optionally penalise a band.

    Parameters
    ----------
    cost : array_like, shape (H, W)
        Costs (NaN/inf = impassable).
    radius : float
        Vehicle radius (length unit of ``cell_size``); cells whose centre is at most this far
        from an impassable cell's centre become ``inf``.
    decay_distance : float
        Width of the penalty band beyond ``radius`` (0: none).
    penalty : float
        Cost multiplier at the edge of the radius: a cell at distance ``d`` in the band gets
        ``cost × (1 + penalty × exp(-3 (d - radius) / decay_distance))``.

    Returns
    -------
    ndarray of float64, shape (H, W)
    """
    arr = validate_costs(cost).copy()
    if not (math.isfinite(radius) and radius >= 0):
        raise InputError(f"inflation radius must be >= 0 metres, got {radius!r}")
    if decay_distance < 0 or penalty < 0:
        raise InputError("decay distance and penalty must be >= 0")
    arr[np.isnan(arr)] = np.inf
    dist = obstacle_distance(arr, cell_size)
    arr[dist <= radius * (1 + 1e-9)] = np.inf
    if decay_distance > 0 and penalty > 0:
        band = (dist > radius) & (dist <= radius + decay_distance) & np.isfinite(arr)
        arr[band] *= 1.0 + penalty * np.exp(-3.0 * (dist[band] - radius) / decay_distance)
    return arr


def inflate(
    costmap: Raster,
    radius_m: float,
    *,
    band: str | None = None,
    decay_m: float = 0.0,
    penalty: float = 0.0,
) -> Raster:
    """:func:`inflate_costs` on a costmap raster (radius in metres); returns a ``cost`` band."""
    arr = costmap_array(costmap, band)
    out = inflate_costs(
        arr,
        radius_m,
        cell_size=grid_cell_size(costmap.grid),
        decay_distance=decay_m,
        penalty=penalty,
    )
    return Raster(
        out,
        costmap.grid,
        ("cost",),
        nodata=None,
        tags={**costmap.tags, "inflation_radius_m": str(radius_m)},
    )
