"""Exact shortest paths on costmaps (Dijkstra and A*, compiled with numba).

The graph
---------
Cells are nodes; a cell connects to its 8 neighbours (or 4 with ``connectivity=4``). The cost of
a move between two cells is its step length — ``dy``, ``dx`` or ``hypot(dy, dx)`` diagonally,
in the length unit of ``cell_size`` (metres for real grids) — times the *mean of the two cells'
costs*. This is the same edge cost as scikit-image's ``MCP_Geometric``. A cost of NaN or ``inf``
makes a cell impassable; negative costs are rejected. Moves are symmetric, so the cost from A to B
equals the cost from B to A, and the cost-to-go field of a goal set is a Dijkstra from the goals.

A* uses the octile distance times the map's smallest passable cost, an admissible and consistent
heuristic, so A* and Dijkstra return paths of the same (optimal) cost.

Array API: :func:`shortest_path`, :func:`shortest_paths`, :func:`cost_to_go` take ``(H, W)``
arrays and ``(row, col)`` cells. Raster API: :func:`plan_path` and :func:`cost_to_go_raster` take a
costmap :class:`~trailblazer.raster.Raster` and world coordinates (converted through
:class:`~trailblazer.grid.GridSpec` only).

Examples
--------
>>> import numpy as np
>>> cost = np.ones((3, 4))
>>> cost[1, 1:3] = np.inf
>>> p = shortest_path(cost, (1, 0), (1, 3))
>>> p.cells.tolist()
[[1, 0], [0, 1], [0, 2], [1, 3]]
>>> round(p.cost, 6), round(p.length, 6)
(3.828427, 3.828427)
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from trailblazer.errors import CRSError, InputError, NoPathError
from trailblazer.grid import GridSpec, parse_crs, transform_points
from trailblazer.planning import _kernels as K
from trailblazer.raster import Raster

__all__ = [
    "GridPath",
    "PlannedPath",
    "shortest_path",
    "shortest_paths",
    "cost_to_go",
    "path_length",
    "validate_costs",
    "costmap_array",
    "grid_cell_size",
    "world_to_cells",
    "plan_path",
    "cost_to_go_raster",
]

log = logging.getLogger(__name__)

#: A* heuristic weight safety factor: keeps the heuristic admissible under float rounding.
_H_SAFETY = 1.0 - 1e-12


@dataclass(frozen=True)
class GridPath:
    """A path on a grid.

    Attributes
    ----------
    cells : ndarray of int64, shape (N, 2)
        ``(row, col)`` of each cell, start first, goal last.
    cost : float
        Sum of the move costs.
    length : float
        Geometric length, in the unit of ``cell_size``.
    expanded : int
        Nodes settled by the search.
    """

    cells: np.ndarray
    cost: float
    length: float
    expanded: int


# --------------------------------------------------------------------------- helpers
def validate_costs(cost: npt.ArrayLike, *, what: str = "costmap") -> np.ndarray:
    """The costs as a C-contiguous float64 ``(H, W)`` array, checked.

    Raises
    ------
    InputError
        If the array is not 2-D, is empty, or has negative costs.
    """
    arr = np.ascontiguousarray(cost, dtype=np.float64)
    if arr.ndim != 2 or arr.size == 0:
        raise InputError(f"{what}: costs must be a non-empty 2-D array, got shape {arr.shape}")
    with np.errstate(invalid="ignore"):
        neg = arr < 0
    if neg.any():
        r, c = np.argwhere(neg)[0]
        raise InputError(
            f"{what}: {int(neg.sum())} negative cost(s), e.g. {arr[r, c]!r} at "
            f"cell (row {r}, col {c}); costs must be >= 0 (NaN/inf = impassable)"
        )
    return arr


def _pad(arr: np.ndarray) -> np.ndarray:
    """Padded flat float64 copy (``inf`` border, NaN -> ``inf``)."""
    h, w = arr.shape
    out = np.full((h + 2, w + 2), np.inf)
    inner = out[1:-1, 1:-1]
    np.copyto(inner, arr)
    inner[np.isnan(inner)] = np.inf
    return out.ravel()


def _cell_size(cell_size: float | tuple[float, float]) -> tuple[float, float]:
    if isinstance(cell_size, (tuple, list, np.ndarray)):
        if len(cell_size) != 2:
            raise InputError(f"cell_size must be a number or (dy, dx), got {cell_size!r}")
        dy, dx = (float(v) for v in cell_size)
    else:
        dy = dx = float(cell_size)
    if not (math.isfinite(dy) and math.isfinite(dx) and dy > 0 and dx > 0):
        raise InputError(f"cell_size must be positive and finite, got {cell_size!r}")
    return dy, dx


def _nmoves(connectivity: int) -> int:
    if connectivity not in (4, 8):
        raise InputError(f"connectivity must be 4 or 8, got {connectivity!r}")
    return int(connectivity)


def _check_cell(arr: np.ndarray, cell: Any, what: str) -> tuple[int, int]:
    try:
        r, c = (int(v) for v in cell)
    except (TypeError, ValueError):
        raise InputError(f"{what}: a cell is (row, col), got {cell!r}") from None
    h, w = arr.shape
    if not (0 <= r < h and 0 <= c < w):
        raise InputError(f"{what} cell (row {r}, col {c}) is outside the {h} x {w} costmap")
    if not np.isfinite(arr[r, c]):
        raise InputError(f"{what} cell (row {r}, col {c}) is impassable (cost {arr[r, c]!r})")
    return r, c


def path_length(cells: np.ndarray, cell_size: float | tuple[float, float] = 1.0) -> float:
    """Geometric length of a chain of cells (sum of step lengths)."""
    dy, dx = _cell_size(cell_size)
    if len(cells) < 2:
        return 0.0
    d = np.diff(np.asarray(cells, dtype=np.float64), axis=0)
    return float(np.hypot(d[:, 0] * dy, d[:, 1] * dx).sum())


def _run(
    costp: np.ndarray,
    wp: int,
    starts: np.ndarray,
    goals: np.ndarray,
    n_goals: int,
    dy: float,
    dx: float,
    nmoves: int,
    hscale: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Run one search (bucket queue when it applies, else the heap); ``dist, par, expanded``."""
    npad = costp.shape[0]
    dist = np.full(npad, np.inf)
    par = np.full(npad, K.NO_PARENT, dtype=np.uint8)
    closed = np.zeros(npad, dtype=np.uint8)
    starts = np.unique(starts)
    cap = max(4096, 2 * len(starts) + 16)
    hk = np.zeros(cap)
    hv = np.empty(cap, dtype=np.int64)
    gr = gc = 0
    single = -1
    flags = np.zeros(0, dtype=np.uint8)
    if len(goals) == 1:
        single = int(goals[0])
        gr, gc = divmod(single, wp)
    elif len(goals) > 1:
        flags = np.zeros(npad, dtype=np.uint8)
        flags[goals] = 1
    if hscale > 0:
        assert len(goals) == 1 and len(starts) == 1
    # Dijkstra uses the bucket queue (measured ~2.5x faster than the heap on random maps). A*
    # keeps the heap: with the full heuristic and ties broken towards larger g it settles
    # little more than the path on flat maps, which a bucketed A* (weaker heuristic) cannot.
    bucket = _bucket_plan(costp, dy, dx, nmoves, hscale) if hscale == 0 else None
    state = np.zeros(6, dtype=np.int64)
    dist[starts] = 0.0
    if bucket is not None:
        inv_width, nb, hscale = bucket
        head = np.full(nb, -1, dtype=np.int64)
        cap = max(4096, 2 * len(starts) + 16)
        enode = np.empty(cap, dtype=np.int64)
        enext = np.empty(cap, dtype=np.int64)
        # all starts go into the bucket of their key (0 for Dijkstra; one start for A*)
        key0 = 0.0
        if hscale > 0:
            sr, sc = divmod(int(starts[0]), wp)
            key0 = hscale * K.octile(abs(sr - gr), abs(sc - gc), dy, dx)
        b0 = int(key0 * inv_width)
        k = len(starts)
        enode[:k] = starts
        enext[:k] = np.arange(1, k + 1)
        enext[k - 1] = -1
        head[b0 % nb] = 0
        state[2], state[3], state[4], state[5] = b0, -1, k, k
        while True:
            status = K.bucket_search(
                costp,
                wp,
                flags,
                single,
                n_goals,
                gr,
                gc,
                dy,
                dx,
                nmoves,
                hscale,
                inv_width,
                nb,
                dist,
                par,
                closed,
                head,
                enode,
                enext,
                state,
            )
            if status == K.DONE:
                break
            enode = np.concatenate([enode, np.empty_like(enode)])
            enext = np.concatenate([enext, np.empty_like(enext)])
        return dist, par, int(state[0])
    if hscale > 0:
        sr, sc = divmod(int(starts[0]), wp)
        hk[0] = hscale * K.octile(abs(sr - gr), abs(sc - gc), dy, dx)
    hv[: len(starts)] = starts
    n = len(starts)
    while True:
        status, n = K.search(
            costp,
            wp,
            flags,
            single,
            n_goals,
            gr,
            gc,
            dy,
            dx,
            nmoves,
            hscale,
            dist,
            par,
            closed,
            hk,
            hv,
            n,
            state,
        )
        if status == K.DONE:
            break
        hk = np.concatenate([hk, np.empty_like(hk)])
        hv = np.concatenate([hv, np.empty_like(hv)])
    return dist, par, int(state[0])


#: Largest bucket ring for the bucket queue; beyond it (costs spanning > ~10^4 : 1) the heap
#: is used, since empty buckets would then dominate.
_MAX_BUCKETS = 1 << 14
#: A* heuristic weight in bucket mode (leaves reduced edge costs >= 1 % of the minimum edge).
_BUCKET_ALPHA = 0.99


def _bucket_plan(
    costp: np.ndarray, dy: float, dx: float, nmoves: int, hscale: float
) -> tuple[float, int, float] | None:
    """``(1 / bucket width, ring size, heuristic weight)`` for the bucket queue, or None.

    Dijkstra: width = the smallest edge cost (``min cost × shortest step``). A*: the heuristic
    weight becomes ``0.99 × min cost`` and the width ``0.01 ×`` the smallest edge cost, which the
    reduced edge costs never go below. The ring must span the largest key jump of one move.
    """
    finite = costp[np.isfinite(costp)]
    if finite.size == 0:
        return None
    return bucket_params(float(finite.min()), float(finite.max()), dy, dx, nmoves, hscale)


def bucket_params(
    cmin: float, cmax: float, dy: float, dx: float, nmoves: int, hscale: float
) -> tuple[float, int, float] | None:
    """:func:`_bucket_plan` from known bounds: ``cmin`` <= every passable cost <= ``cmax``."""
    if cmin <= 0:
        return None
    lmin = min(dy, dx)
    lmax = float(np.hypot(dy, dx)) if nmoves == 8 else max(dy, dx)
    min_edge = cmin * lmin
    if hscale > 0:
        h = _BUCKET_ALPHA * cmin
        width = (1.0 - _BUCKET_ALPHA) * min_edge
        jump = cmax * lmax + h * lmax
    else:
        h = 0.0
        width = min_edge
        jump = cmax * lmax
    width *= 1.0 - 1e-9  # margin against rounding in the bucket index
    nb = int(jump / width) + 3
    if nb > _MAX_BUCKETS:
        return None
    return 1.0 / width, nb, h


def _unpad(idx: np.ndarray, wp: int) -> np.ndarray:
    r, c = np.divmod(idx, wp)
    return np.stack([r - 1, c - 1], axis=1).astype(np.int64)


def _trace_path(par: np.ndarray, wp: int, goal_p: int, npad: int) -> np.ndarray:
    cells = K.trace(par, wp, goal_p, npad)
    assert len(cells) > 0, "parent cycle"
    return _unpad(cells[::-1].copy(), wp)


# --------------------------------------------------------------------------- array API
def shortest_path(
    cost: npt.ArrayLike,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    cell_size: float | tuple[float, float] = 1.0,
    connectivity: int = 8,
    method: str = "astar",
) -> GridPath:
    """Exact minimum-cost path between two cells.

    Parameters
    ----------
    cost : array_like, shape (H, W)
        Cell costs (>= 0; NaN or inf = impassable).
    start, goal : (row, col)
        End cells; both must be inside the grid and passable.
    cell_size : float or (dy, dx)
        Cell height and width (metres for real grids).
    connectivity : {8, 4}
        Moves allowed.
    method : {"astar", "dijkstra", "auto"}
        A* (octile distance × minimum cost heuristic, binary heap) or Dijkstra (bucket queue
        when costs allow, else heap); both exact. ``"auto"``: see :func:`heuristic_weight`.

    Returns
    -------
    GridPath

    Raises
    ------
    InputError
        Bad costs, cells outside the grid or on impassable cells, bad options.
    NoPathError
        If the goal cannot be reached from the start.

    Examples
    --------
    >>> import numpy as np
    >>> p = shortest_path(np.ones((2, 3)), (0, 0), (1, 2), method="dijkstra")
    >>> len(p.cells), round(p.cost, 6)
    (3, 2.414214)
    """
    arr = validate_costs(cost)
    dy, dx = _cell_size(cell_size)
    nmoves = _nmoves(connectivity)
    check_method(method)
    s = _check_cell(arr, start, "start")
    g = _check_cell(arr, goal, "goal")
    costp = _pad(arr)
    hscale = heuristic_weight(costp, method, dy, dx, nmoves)
    return _padded_path(costp, arr.shape, s, g, dy, dx, nmoves, hscale)


METHODS = ("astar", "dijkstra", "auto")


def check_method(method: str) -> None:
    """Raise :class:`InputError` unless ``method`` is one of :data:`METHODS`."""
    if method not in METHODS:
        raise InputError(f"method must be one of {METHODS}, got {method!r}")


def heuristic_weight(costp: np.ndarray, method: str, dy: float, dx: float, nmoves: int) -> float:
    """A* heuristic weight for ``method`` (0 = Dijkstra).

    ``"auto"`` picks Dijkstra when the bucket queue applies (costs spanning less than about
    10^4 : 1, none zero), which measured fastest on varied costmaps, else A*.
    """
    if method == "dijkstra":
        return 0.0
    if method == "auto" and _bucket_plan(costp, dy, dx, nmoves, 0.0) is not None:
        return 0.0
    return min_passable_cost(costp) * _H_SAFETY


def min_passable_cost(costp: np.ndarray) -> float:
    """Smallest finite cost of a (padded) cost array; 0 when nothing is passable."""
    finite = costp[np.isfinite(costp)]
    return float(finite.min()) if finite.size else 0.0


def _padded_path(
    costp: np.ndarray,
    shape: tuple[int, int],
    s: tuple[int, int],
    g: tuple[int, int],
    dy: float,
    dx: float,
    nmoves: int,
    hscale: float,
) -> GridPath:
    """One search on an already padded cost array (reused across the legs of a route)."""
    wp = shape[1] + 2
    sp = (s[0] + 1) * wp + s[1] + 1
    gp = (g[0] + 1) * wp + g[1] + 1
    dist, par, expanded = _run(costp, wp, np.array([sp]), np.array([gp]), 1, dy, dx, nmoves, hscale)
    if not np.isfinite(dist[gp]):
        raise NoPathError(f"no path from cell {s} to cell {g}: the goal is unreachable")
    cells = _trace_path(par, wp, gp, costp.shape[0])
    return GridPath(cells, float(dist[gp]), path_length(cells, (dy, dx)), expanded)


def shortest_paths(
    cost: npt.ArrayLike,
    start: tuple[int, int],
    goals: npt.ArrayLike,
    *,
    cell_size: float | tuple[float, float] = 1.0,
    connectivity: int = 8,
) -> list[GridPath]:
    """Exact paths from one start to many goals in one Dijkstra (stops when all are settled).

    Parameters
    ----------
    goals : array_like of int, shape (K, 2)
        Goal cells.

    Returns
    -------
    list of GridPath
        One per goal, in order; ``expanded`` is the shared search's count.

    Raises
    ------
    NoPathError
        If a goal is unreachable (the message names it).
    """
    arr = validate_costs(cost)
    dy, dx = _cell_size(cell_size)
    nmoves = _nmoves(connectivity)
    s = _check_cell(arr, start, "start")
    gs = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    if len(gs) == 0:
        raise InputError("no goals given")
    checked = [_check_cell(arr, g, f"goal {i}") for i, g in enumerate(gs)]
    costp = _pad(arr)
    wp = arr.shape[1] + 2
    gp = np.array([(r + 1) * wp + c + 1 for r, c in checked], dtype=np.int64)
    sp = (s[0] + 1) * wp + s[1] + 1
    ug = np.unique(gp)
    if len(ug) == 1:
        dist, par, expanded = _run(costp, wp, np.array([sp]), ug, 1, dy, dx, nmoves, 0.0)
    else:
        dist, par, expanded = _run(costp, wp, np.array([sp]), ug, len(ug), dy, dx, nmoves, 0.0)
    out = []
    for i, g in enumerate(gp):
        if not np.isfinite(dist[g]):
            raise NoPathError(f"no path from cell {s} to goal {i} at cell {checked[i]}")
        cells = _trace_path(par, wp, int(g), costp.shape[0])
        out.append(GridPath(cells, float(dist[g]), path_length(cells, (dy, dx)), expanded))
    return out


def cost_to_go(
    cost: npt.ArrayLike,
    goals: npt.ArrayLike,
    *,
    cell_size: float | tuple[float, float] = 1.0,
    connectivity: int = 8,
) -> np.ndarray:
    """Minimum cost from every cell to the nearest of ``goals``.

    Parameters
    ----------
    cost : array_like, shape (H, W)
    goals : array_like of int, shape (K, 2)
        Goal cells (impassable or outside ones raise).

    Returns
    -------
    ndarray of float64, shape (H, W)
        Cost-to-go; ``inf`` where no goal can be reached (and on impassable cells).

    Examples
    --------
    >>> import numpy as np
    >>> cost_to_go(np.ones((1, 3)), [[0, 0]]).tolist()
    [[0.0, 1.0, 2.0]]
    """
    arr = validate_costs(cost)
    dy, dx = _cell_size(cell_size)
    nmoves = _nmoves(connectivity)
    gs = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    if len(gs) == 0:
        raise InputError("no goals given")
    checked = [_check_cell(arr, g, f"goal {i}") for i, g in enumerate(gs)]
    costp = _pad(arr)
    wp = arr.shape[1] + 2
    gp = np.array([(r + 1) * wp + c + 1 for r, c in checked], dtype=np.int64)
    dist, _, _ = _run(costp, wp, gp, np.zeros(0, dtype=np.int64), 0, dy, dx, nmoves, 0.0)
    return dist.reshape(arr.shape[0] + 2, wp)[1:-1, 1:-1].copy()


# --------------------------------------------------------------------------- Raster API
@dataclass(frozen=True)
class PlannedPath:
    """A path on a georeferenced costmap.

    Attributes
    ----------
    cells : ndarray of int64, shape (N, 2)
        ``(row, col)``, start first.
    xy : ndarray of float64, shape (N, 2)
        Cell centres in the costmap's CRS.
    lonlat : ndarray of float64, shape (N, 2)
        Cell centres as WGS 84 longitude/latitude.
    cost : float
        Total cost.
    length_m : float
        Length in metres.
    expanded : int
        Nodes settled.
    """

    cells: np.ndarray
    xy: np.ndarray
    lonlat: np.ndarray
    cost: float
    length_m: float
    expanded: int


def costmap_array(costmap: Raster, band: str | None = None) -> np.ndarray:
    """The cost band of a costmap as float64, nodata -> ``inf``, checked.

    Raises
    ------
    InputError
        If the raster has several bands and none is named, or has negative costs.
    """
    if band is None:
        if costmap.count != 1:
            if "cost" in costmap.band_names:
                band = "cost"
            else:
                raise InputError(
                    f"costmap has {costmap.count} bands {costmap.band_names}: name the cost band"
                )
        else:
            band = costmap.band_names[0]
    arr = np.array(costmap.band(band), dtype=np.float64)
    invalid = ~costmap.valid_mask(band)
    arr[invalid] = np.inf
    return validate_costs(arr, what=f"costmap band {band!r}")


def grid_cell_size(grid: GridSpec) -> tuple[float, float]:
    """``(dy, dx)`` cell size in metres of a projected grid.

    Raises
    ------
    CRSError
        For a geographic grid (cells are not of constant size: reproject the costmap first).
    """
    if grid.crs.is_geographic:
        raise CRSError(
            f"costmap CRS {grid.crs.name!r} is geographic; planning needs a projected "
            "CRS with cells of constant size in metres (reproject it, e.g. to UTM)"
        )
    dx, dy = grid.cell_size_m
    return dy, dx


def world_to_cells(
    grid: GridSpec, xy: npt.ArrayLike, crs: Any = None, *, names: list[str] | None = None
) -> np.ndarray:
    """``(row, col)`` cells of world points, checked to lie on the grid.

    Parameters
    ----------
    grid : GridSpec
    xy : array_like, shape (K, 2)
        Points ``(x, y)`` in ``crs`` (default: the grid's CRS; lon/lat for EPSG:4326).
    crs : CRS-like, optional
    names : list of str, optional
        Names used in error messages (default ``"point 0"``...).

    Raises
    ------
    InputError
        If a point lies outside the grid (the message names it and where it is).
    """
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    names = names or [f"point {i}" for i in range(len(pts))]
    x, y = pts[:, 0], pts[:, 1]
    if crs is not None and parse_crs(crs) != grid.crs:
        x, y = transform_points(x, y, crs, grid.crs)
    r, c = grid.rowcol(x, y)
    inside = grid.contains(x, y)
    if not inside.all():
        i = int(np.flatnonzero(~inside)[0])
        b = grid.bounds
        raise InputError(
            f"{names[i]} at ({pts[i, 0]:.6g}, {pts[i, 1]:.6g}) is outside the "
            f"costmap (bounds {b[0]:.6g}, {b[1]:.6g}, {b[2]:.6g}, {b[3]:.6g} in "
            f"{grid.crs.name})"
        )
    return np.stack([r, c], axis=1).astype(np.int64)


def _cells_to_world(grid: GridSpec, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y = grid.xy(cells[:, 0], cells[:, 1])
    lon, lat = grid.lonlat(cells[:, 0], cells[:, 1])
    return np.stack([x, y], axis=1), np.stack([lon, lat], axis=1)


def planned_from_cells(
    grid: GridSpec, cells: np.ndarray, cost: float, expanded: int
) -> PlannedPath:
    """Wrap a cell path on ``grid`` with its world and lon/lat coordinates."""
    xy, ll = _cells_to_world(grid, cells)
    return PlannedPath(
        cells, xy, ll, float(cost), path_length(cells, grid_cell_size(grid)), int(expanded)
    )


def plan_path(
    costmap: Raster,
    start: tuple[float, float],
    goal: tuple[float, float],
    *,
    crs: Any = None,
    band: str | None = None,
    connectivity: int = 8,
    method: str = "astar",
) -> PlannedPath:
    """Minimum-cost path between two world points on a costmap raster.

    Parameters
    ----------
    costmap : Raster
        Costs per cell (projected CRS), nodata/NaN/inf = impassable.
    start, goal : (x, y)
        Points in ``crs`` (default: the costmap's CRS).
    crs : CRS-like, optional
    band : str, optional
        Cost band (needed when the raster has several bands and none is called ``cost``).

    Returns
    -------
    PlannedPath

    Raises
    ------
    InputError, CRSError
        Points outside the grid or on impassable cells, negative costs, geographic CRS.
    NoPathError
        If the goal is unreachable.
    """
    arr = costmap_array(costmap, band)
    cs = grid_cell_size(costmap.grid)
    cells = world_to_cells(costmap.grid, [start, goal], crs, names=["start", "goal"])
    p = shortest_path(
        arr,
        tuple(cells[0]),
        tuple(cells[1]),
        cell_size=cs,
        connectivity=connectivity,
        method=method,
    )
    return planned_from_cells(costmap.grid, p.cells, p.cost, p.expanded)


def cost_to_go_raster(
    costmap: Raster,
    goals: npt.ArrayLike,
    *,
    crs: Any = None,
    band: str | None = None,
    connectivity: int = 8,
) -> Raster:
    """Cost-to-go field (band ``"cost_to_go"``, float64, ``inf`` = unreachable) to world goals."""
    arr = costmap_array(costmap, band)
    cs = grid_cell_size(costmap.grid)
    cells = world_to_cells(costmap.grid, goals, crs, names=None)
    field = cost_to_go(arr, cells, cell_size=cs, connectivity=connectivity)
    return Raster(field, costmap.grid, ("cost_to_go",))
