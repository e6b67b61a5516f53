"""Routes planned from a costmap file: exact when the map fits in memory, else hierarchical.

``trailblazer plan`` calls :func:`plan_route_file`. ``planner="exact"`` reads every cell once into
the exact planner's padded float32 array (the map's only copy, about 13 bytes a cell with the
search's distances and flags) and plans as :func:`~trailblazer.planning.route.plan_route` does,
with the same paths and costs. ``planner="hierarchical"`` reads the file by window
(:mod:`trailblazer.planning.hierarchical`) and never holds the whole map. ``"auto"`` takes the
exact planner when its memory fits in what is available, else the hierarchical one.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from trailblazer.errors import InputError, ResourceError
from trailblazer.planning.costmap_file import CostmapFile
from trailblazer.planning.hierarchical import HierarchicalSettings, plan_route_hierarchical
from trailblazer.planning.layout import Layout
from trailblazer.planning.route import (
    Route,
    _check_snap_radius,
    _waypoint_array,
    route_on_padded,
)
from trailblazer.planning.search import _nmoves, check_method
from trailblazer.resources import check_memory, format_bytes

__all__ = ["PLANNERS", "FileRoute", "exact_memory_bytes", "plan_route_file"]

log = logging.getLogger(__name__)

PLANNERS = ("auto", "exact", "hierarchical")

#: Bytes a cell takes in an exact search of a float32 costmap: padded cost (4), distance (8)
#: and parent (1); the settled flags take a bit.
EXACT_CELL_BYTES = 13


@dataclass(frozen=True)
class FileRoute:
    """A route planned from a costmap file.

    Attributes
    ----------
    route : Route
    planner : str
        ``"exact"`` or ``"hierarchical"`` (what ``"auto"`` chose).
    vehicle : ndarray of int64 or None
        Indices into ``route.cells`` of the sparse vehicle waypoints, when asked for.
    """

    route: Route
    planner: str
    vehicle: np.ndarray | None = None


def exact_memory_bytes(shape: tuple[int, int]) -> float:
    """Peak memory of the exact planner on a float32 costmap of ``shape`` (bytes, estimate)."""
    return float(Layout(shape).size * EXACT_CELL_BYTES)


def _choose(planner: str, costmap: CostmapFile) -> str:
    """The planner to run: ``planner``, or for ``"auto"`` exact when it fits in memory."""
    if planner not in PLANNERS:
        raise InputError(f"planner must be one of {PLANNERS}, got {planner!r}")
    need = exact_memory_bytes(costmap.shape)
    what = f"the exact planner on a {costmap.shape[0]} x {costmap.shape[1]} costmap"
    if planner == "auto":
        try:
            check_memory(need, what, "")
        except ResourceError:
            log.info("%s needs %s: planning hierarchically", what, format_bytes(need))
            return "hierarchical"
        return "exact"
    if planner == "exact":
        check_memory(need, what, "use --planner hierarchical (or auto), which reads it by window")
    return planner


def plan_route_file(
    path: str | os.PathLike[str],
    waypoints: npt.ArrayLike,
    *,
    planner: str = "auto",
    band: str | None = None,
    crs: Any = None,
    snap_radius_m: float | None = None,
    connectivity: int = 8,
    method: str = "auto",
    names: list[str] | None = None,
    unknown_cost: float | None = None,
    simplify_m: float | None = None,
    settings: HierarchicalSettings | None = None,
) -> FileRoute:
    """Plan a route through ``waypoints`` on the costmap GeoTIFF at ``path``.

    Parameters
    ----------
    path : path-like
        Costmap GeoTIFF (a tiled COG reads fastest).
    planner : {"auto", "exact", "hierarchical"}
    band, crs, snap_radius_m, connectivity, method, names, unknown_cost
        As in :func:`~trailblazer.planning.route.plan_route` (``method`` applies to the exact
        planner; the hierarchical one uses A*).
    simplify_m : float, optional
        Also thin the route into vehicle waypoints about this far apart (metres).
    settings : HierarchicalSettings, optional
        For the hierarchical planner.

    Raises
    ------
    InputFileError
        The file is not a costmap (see :class:`CostmapFile`).
    InputError, NoPathError
        As :func:`~trailblazer.planning.route.plan_route`.
    ResourceError
        ``planner="exact"`` on a map too large for the memory available.
    """
    pts = _waypoint_array(waypoints)
    check_method(method)
    _check_snap_radius(snap_radius_m)
    if simplify_m is not None and not (math.isfinite(simplify_m) and simplify_m > 0):
        raise InputError(f"--simplify must be a spacing in metres > 0, got {simplify_m!r}")
    nmoves = _nmoves(connectivity)
    costmap = CostmapFile.open(path, band, unknown_cost=unknown_cost)
    chosen = _choose(planner, costmap)
    if chosen == "exact":
        costp, layout = costmap.read_padded()
        route = route_on_padded(
            costp, layout, costmap.grid, pts, crs, snap_radius_m, nmoves, method, names
        )
        costs: Any = layout.view(costp)
    else:
        route, costs = plan_route_hierarchical(
            costmap,
            pts,
            crs=crs,
            snap_radius_m=snap_radius_m,
            connectivity=connectivity,
            names=names,
            settings=settings,
        )
    vehicle = route.simplified_on(costs, simplify_m) if simplify_m else None
    return FileRoute(route, chosen, vehicle)
