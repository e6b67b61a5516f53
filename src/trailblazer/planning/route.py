"""Routes through a sequence of waypoints on a costmap.

A route is the concatenation of exact minimum-cost legs between consecutive waypoints (see
:mod:`trailblazer.planning.search` for the graph). It carries per-leg and total cost and length, a
profile of cost along the route, and can be thinned into a sparse list of vehicle waypoints
(:func:`simplify_path`) whose straight segments never cross a cell costlier than the stretch of
path they replace.

Examples
--------
>>> g = GridSpec.from_bounds((0, 0, 50, 30), 10, "EPSG:32632")
>>> cm = Raster(np.ones((3, 5)), g, ("cost",))
>>> r = plan_route(cm, [(5, 25), (45, 25), (45, 5)])
>>> len(r.legs), round(r.length_m, 3), r.cells.tolist()[-1]
(2, 60.0, [2, 4])
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from skimage.draw import line as draw_line

from trailblazer.errors import InputError, NoPathError
from trailblazer.grid import GridSpec, transform_points
from trailblazer.planning.layout import Layout
from trailblazer.planning.search import (
    GridPath,
    PlannedPath,
    _cell_size,
    _nmoves,
    _pad,
    _padded_path,
    _run,
    _trace_path,
    check_method,
    cost_band,
    costmap_array,
    grid_cell_size,
    heuristic_weight,
    move_costs,
    path_length,
    planned_from_cells,
    point_array,
    point_names,
    step_lengths,
    world_to_cells,
)
from trailblazer.raster import Raster
from trailblazer.semantic import apply_unknown_policy

__all__ = [
    "Route",
    "Snap",
    "plan_route",
    "snap_cell",
    "snap_margin",
    "warn_zero_legs",
    "simplify_path",
    "cost_profile",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Snap:
    """A waypoint moved to the nearest passable cell."""

    waypoint: int
    from_cell: tuple[int, int]
    to_cell: tuple[int, int]
    distance_m: float


@dataclass(frozen=True)
class Route:
    """A route through waypoints.

    Attributes
    ----------
    grid : GridSpec
        The costmap's grid.
    waypoint_cells : ndarray of int64, shape (K, 2)
        Cells of the waypoints (after snapping).
    legs : tuple of PlannedPath
        ``K - 1`` legs; leg ``i`` goes from waypoint ``i`` to ``i + 1``.
    cell_costs : ndarray of float64, shape (N,)
        Cost of each cell of :attr:`cells`.
    snaps : list of Snap
        Waypoints that were moved onto passable cells.
    waypoint_xy : ndarray of float64, shape (K, 2), optional
        The waypoints as requested, in the grid's CRS (a snapped waypoint: its
        new cell's centre). Exports write these, so a waypoint comes back where
        it was given, not at its cell's centre.
    """

    grid: GridSpec
    waypoint_cells: np.ndarray
    legs: tuple[PlannedPath, ...]
    cell_costs: np.ndarray
    snaps: list[Snap] = field(default_factory=list)
    waypoint_xy: np.ndarray | None = None

    @property
    def waypoint_lonlat(self) -> np.ndarray:
        """``(K, 2)`` WGS 84 longitude/latitude of the waypoints (as requested)."""
        if self.waypoint_xy is None:
            lon, lat = self.grid.lonlat(self.waypoint_cells[:, 0], self.waypoint_cells[:, 1])
        else:
            lon, lat = transform_points(
                self.waypoint_xy[:, 0], self.waypoint_xy[:, 1], self.grid.crs, "EPSG:4326"
            )
        return np.column_stack([lon, lat])

    @property
    def cells(self) -> np.ndarray:
        """``(N, 2)`` cells of the whole route (shared leg ends appear once)."""
        parts = [self.legs[0].cells] + [leg.cells[1:] for leg in self.legs[1:]]
        return np.concatenate(parts, axis=0)

    @property
    def xy(self) -> np.ndarray:
        """``(N, 2)`` cell centres in the grid's CRS."""
        parts = [self.legs[0].xy] + [leg.xy[1:] for leg in self.legs[1:]]
        return np.concatenate(parts, axis=0)

    @property
    def lonlat(self) -> np.ndarray:
        """``(N, 2)`` WGS 84 longitude/latitude of the cell centres."""
        parts = [self.legs[0].lonlat] + [leg.lonlat[1:] for leg in self.legs[1:]]
        return np.concatenate(parts, axis=0)

    @property
    def cost(self) -> float:
        """Total cost (sum of the legs)."""
        return float(sum(leg.cost for leg in self.legs))

    @property
    def length_m(self) -> float:
        """Total length in metres."""
        return float(sum(leg.length_m for leg in self.legs))

    @property
    def profile(self) -> np.ndarray:
        """``(N, 3)``: distance along the route (m), cell cost, cumulative move cost."""
        return cost_profile(self.cells, self.cell_costs, grid_cell_size(self.grid))

    def simplified(
        self, costmap: Raster, spacing_m: float, *, band: str | None = None
    ) -> np.ndarray:
        """Sparse vehicle waypoints: indices into :attr:`cells` (see :func:`simplify_path`)."""
        return self.simplified_on(costmap_array(costmap, band), spacing_m)

    def simplified_on(self, arr: Any, spacing_m: float) -> np.ndarray:
        """:meth:`simplified` on costs ``arr`` (anything ``arr[rows, cols]`` indexes)."""
        keep = [np.asarray([0])]
        offset = 0
        for leg in self.legs:
            idx = simplify_path(leg.cells, arr, spacing_m, cell_size=grid_cell_size(self.grid))
            keep.append(idx[1:] + offset)
            offset += len(leg.cells) - 1
        return np.concatenate(keep)


def cost_profile(
    cells: np.ndarray, cell_costs: np.ndarray, cell_size: float | tuple[float, float] = 1.0
) -> np.ndarray:
    """Distance along a cell chain, the cost of each cell and the cumulative move cost.

    Returns
    -------
    ndarray of float64, shape (N, 3)
        Columns: distance from the start (length unit of ``cell_size``), cell cost, cost of the
        moves so far (:func:`~trailblazer.planning.search.move_costs`; the last entry is the
        path cost, summed in order).
    """
    c = np.asarray(cell_costs, dtype=np.float64)
    dist = np.concatenate([[0.0], np.cumsum(step_lengths(cells, cell_size))])
    cum = np.concatenate([[0.0], np.cumsum(move_costs(cells, c, cell_size))])
    return np.stack([dist, c, cum], axis=1)


#: Cells beyond the snapping radius (at least) that :func:`snap_cell` looks at to tell a
#: passable patch that leads on from an island (the demo costmap has one-cell islands).
SNAP_MARGIN_CELLS = 16


def snap_margin(radius_cells: int) -> int:
    """Cells of context beyond a snapping radius of ``radius_cells`` (see :func:`snap_cell`)."""
    return max(int(radius_cells), SNAP_MARGIN_CELLS)


def snap_cell(
    cost: np.ndarray,
    cell: tuple[int, int],
    radius_m: float,
    cell_size: float | tuple[float, float] = 1.0,
    *,
    others: Sequence[tuple[int, int]] = (),
    grid_edges: tuple[bool, bool, bool, bool] = (True, True, True, True),
) -> tuple[int, int] | None:
    """Nearest passable cell within ``radius_m`` of ``cell`` on ground that leads on, or None.

    Passable cells are grouped into 8-connected patches over the cells within the radius
    plus :func:`snap_margin` cells (scipy.ndimage). The nearest cell (centre distance) is
    taken from the first of these that has one within the radius:

    1. a patch holding one of ``others`` (the waypoints before and after it: the legs to
       them then have a path);
    2. a patch that reaches the edge of that area where the grid goes on (it leads on);
    3. any patch: an island as far as can be seen, whose legs then have no path.

    Parameters
    ----------
    cost : ndarray, shape (H, W)
        Costs, ``inf`` (or NaN) = impassable.
    cell : (int, int)
        The cell to snap, in ``cost``'s rows and columns.
    radius_m : float
    cell_size : float or (float, float)
        ``(dy, dx)`` in metres.
    others : sequence of (int, int)
        The neighbouring waypoints' cells, in ``cost``'s rows and columns.
    grid_edges : (bool, bool, bool, bool)
        Which sides of ``cost`` (top, bottom, left, right) are the grid's own edges (all
        when ``cost`` is the whole grid; a window read from a file has fewer).
    """
    dy, dx = _cell_size(cell_size)
    r, c = int(cell[0]), int(cell[1])
    ry, rx = int(np.ceil(radius_m / dy)), int(np.ceil(radius_m / dx))
    r0, r1 = max(r - ry, 0), min(r + ry + 1, cost.shape[0])
    c0, c1 = max(c - rx, 0), min(c + rx + 1, cost.shape[1])
    win = cost[r0:r1, c0:c1]
    rr, cc = np.mgrid[r0:r1, c0:c1]
    d = np.hypot((rr - r) * dy, (cc - c) * dx)
    d[~np.isfinite(win) | (d > radius_m)] = np.inf
    for near in _leading_patches(cost, (r, c), (ry, rx), others, grid_edges):
        if np.isfinite(d[near]).any():
            d[~near] = np.inf
            break
    k = int(np.argmin(d))
    if not np.isfinite(d.flat[k]):
        return None
    return int(rr.flat[k]), int(cc.flat[k])


def _leading_patches(
    cost: np.ndarray,
    cell: tuple[int, int],
    radius: tuple[int, int],
    others: Sequence[tuple[int, int]],
    grid_edges: tuple[bool, bool, bool, bool],
) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the cells within ``radius`` ``(rows, cols)`` of ``cell`` (the window
    :func:`snap_cell` measures, clipped to ``cost``) on passable patches that hold one of
    ``others``, and on those that reach out of the area looked at where the grid goes on.

    The patches are labelled over the radius plus :func:`snap_margin` cells only.
    """
    from scipy import ndimage

    (r, c), (h, w) = cell, cost.shape
    my, mx = radius[0] + snap_margin(radius[0]), radius[1] + snap_margin(radius[1])
    r0, r1, c0, c1 = max(r - my, 0), min(r + my + 1, h), max(c - mx, 0), min(c + mx + 1, w)
    labels, _ = ndimage.label(np.isfinite(cost[r0:r1, c0:c1]), structure=np.ones((3, 3)))
    held = [labels[o[0] - r0, o[1] - c0] for o in others if r0 <= o[0] < r1 and c0 <= o[1] < c1]
    top, bottom, left, right = grid_edges
    sides = [  # the area's sides where the grid goes on beyond it
        labels[0, :] if r0 > 0 or not top else None,
        labels[-1, :] if r1 < h or not bottom else None,
        labels[:, 0] if c0 > 0 or not left else None,
        labels[:, -1] if c1 < w or not right else None,
    ]
    out = [side for side in sides if side is not None]
    near = labels[  # the snapping window, in the labelled area's rows and columns
        max(r - radius[0], 0) - r0 : min(r + radius[0] + 1, h) - r0,
        max(c - radius[1], 0) - c0 : min(c + radius[1] + 1, w) - c0,
    ]
    masks = []
    for found in (np.asarray(held, labels.dtype), np.concatenate(out) if out else None):
        # none found: the area is the whole grid, nothing lies beyond it
        ids = np.zeros(0, labels.dtype) if found is None else found[found > 0]
        masks.append(np.isin(near, ids))
    return masks[0], masks[1]


def plan_route(
    costmap: Raster,
    waypoints: npt.ArrayLike,
    *,
    crs: Any = None,
    band: str | None = None,
    snap_radius_m: float | None = None,
    connectivity: int = 8,
    method: str = "auto",
    names: list[str] | None = None,
    unknown_cost: float | None = None,
) -> Route:
    """Plan a route through ``waypoints`` (exact minimum cost per leg).

    Parameters
    ----------
    costmap : Raster
        Projected costmap (nodata/NaN/inf = impassable).
    waypoints : array_like, shape (K, 2)
        ``(x, y)`` in ``crs`` (default: the costmap's CRS; ``"EPSG:4326"`` for lon/lat).
    snap_radius_m : float, optional
        Move waypoints on impassable cells to the nearest passable cell within this radius
        (logged, and listed in :attr:`Route.snaps`); without it they are an error.
    method : {"auto", "astar", "dijkstra"}
        Search method (all exact), see :func:`~trailblazer.planning.search.shortest_path`.
    names : list of str, optional
        Waypoint names for messages (default ``"waypoint 1"``, ... counting from 1).
    unknown_cost : float, optional
        Cost of the costmap's no-data (NaN) cells; None (default): impassable, the policy of
        :func:`trailblazer.semantic.apply_unknown_policy`.

    Raises
    ------
    InputError
        Fewer than two waypoints, a waypoint outside the costmap or on an impassable cell,
        a negative or NaN ``snap_radius_m``, a bad ``unknown_cost``, or passable cells of
        cost 0 (every path through them would cost nothing, so the route would be arbitrary).
    NoPathError
        If a leg has no path (the message names the leg).
    """
    pts = _waypoint_array(waypoints)
    check_method(method)
    _check_snap_radius(snap_radius_m)
    nmoves = _nmoves(connectivity)
    arr = _checked_costs(costmap, band, unknown_cost)
    costp, layout = _pad(arr)
    return route_on_padded(
        costp, layout, costmap.grid, pts, crs, snap_radius_m, nmoves, method, names
    )


def route_on_padded(
    costp: np.ndarray,
    layout: Layout,
    grid: GridSpec,
    pts: np.ndarray,
    crs: Any,
    snap_radius_m: float | None,
    nmoves: int,
    method: str,
    names: list[str] | None,
) -> Route:
    """:func:`plan_route` on checked costs already in the planner's padded layout.

    Parameters
    ----------
    costp : ndarray of float32 or float64, shape (layout.size,)
        Padded costs of ``grid``, checked as :func:`plan_route` checks them; the only copy of
        the map this needs.
    layout : Layout
        Their order (:mod:`trailblazer.planning.layout`).
    grid : GridSpec
    pts : ndarray of float64, shape (K, 2)
        Waypoints in ``crs`` (None: the grid's).
    snap_radius_m, nmoves, method, names
        As in :func:`plan_route` (``nmoves`` 4 or 8).
    """
    arr = layout.view(costp)
    names = point_names(names, len(pts))
    dy, dx = grid_cell_size(grid)
    cells = world_to_cells(grid, pts, crs, names=names)
    requested = _requested_xy(grid, pts, crs)
    snaps = _snap_waypoints(arr, grid, cells, requested, pts, names, snap_radius_m)
    warn_zero_legs(cells, names)
    hscale = heuristic_weight(costp, method, dy, dx, nmoves)
    grid_paths = _plan_legs(costp, layout, cells, names, (dy, dx, nmoves), hscale)
    return route_from_legs(grid, cells, grid_paths, arr, snaps, requested)


def _requested_xy(grid: GridSpec, pts: np.ndarray, crs: Any) -> np.ndarray:
    """The waypoints ``pts`` (in ``crs``, None: the grid's) in the grid's CRS, ``(K, 2)``."""
    src = grid.crs if crs is None else crs
    wx, wy = transform_points(pts[:, 0], pts[:, 1], src, grid.crs)
    return np.column_stack([wx, wy])


def route_from_legs(
    grid: GridSpec,
    cells: np.ndarray,
    grid_paths: list[GridPath],
    costs: Any,
    snaps: list[Snap],
    requested: np.ndarray,
) -> Route:
    """A :class:`Route` from its legs' cell paths; ``costs[rows, cols]`` gives cell costs."""
    legs = _planned_legs(grid, grid_paths)
    route_cells = np.concatenate([legs[0].cells] + [leg.cells[1:] for leg in legs[1:]])
    cell_costs = np.asarray(costs[route_cells[:, 0], route_cells[:, 1]], dtype=np.float64)
    return Route(grid, cells, tuple(legs), cell_costs, snaps, requested)


def _checked_costs(costmap: Raster, band: str | None, unknown_cost: float | None) -> np.ndarray:
    """The cost band with the no-data policy applied; refuse passable cells of cost 0."""
    arr = costmap_array(costmap, band)  # no-data (NaN, nodata) -> inf: impassable
    if unknown_cost is not None:
        unknown = ~costmap.valid_mask(cost_band(costmap, band))
        try:
            arr = apply_unknown_policy(arr, unknown, unknown_cost)
        except ValueError as exc:
            raise InputError(str(exc)) from None
    zero = arr == 0
    if zero.any():
        r, c = np.argwhere(zero)[0]
        raise InputError(
            f"the costmap has {int(zero.sum())} cell(s) of cost 0 (e.g. row {r}, col {c}): a path "
            "through them costs nothing, so the route there would be arbitrary; costs must be "
            "positive (a Trailblazer costmap is; for another tool's costmap add a base cost)"
        )
    return arr


def _check_snap_radius(radius_m: float | None) -> None:
    """Refuse a snapping radius that is negative or not a number."""
    if radius_m is not None and not (math.isfinite(radius_m) and radius_m >= 0):
        raise InputError(
            f"snap radius {radius_m!r}: must be a finite distance in metres >= 0 (or none: "
            "waypoints on impassable cells are an error)"
        )


def _waypoint_array(waypoints: npt.ArrayLike) -> np.ndarray:
    """Waypoints as a float64 ``(K, 2)`` array, ``K >= 2``, else :class:`InputError`."""
    pts = point_array(waypoints, "waypoints")
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"waypoints must be (K, 2) coordinates, got shape {pts.shape}")
    if len(pts) < 2:
        raise InputError(f"a route needs at least 2 waypoints, got {len(pts)}")
    return pts


def _snap_in_window(
    costs: np.ndarray,
    offset: tuple[int, int],
    shape: tuple[int, int],
    cells: np.ndarray,
    i: int,
    radius_m: float,
    cell_size: tuple[float, float],
) -> tuple[int, int] | None:
    """:func:`snap_cell` of waypoint ``i`` on a window ``costs`` of a ``shape`` grid whose
    first cell is ``offset``; the grid's row and column of the cell, or None."""
    r0, c0 = offset
    h, w = costs.shape
    edges = (r0 == 0, r0 + h == shape[0], c0 == 0, c0 + w == shape[1])
    others = [  # the waypoints before and after it
        (int(cells[j, 0]) - r0, int(cells[j, 1]) - c0)
        for j in (i - 1, i + 1)
        if 0 <= j < len(cells)
    ]
    cell = (int(cells[i, 0]) - r0, int(cells[i, 1]) - c0)
    local = snap_cell(costs, cell, radius_m, cell_size, others=others, grid_edges=edges)
    return None if local is None else (local[0] + r0, local[1] + c0)


def warn_zero_legs(cells: np.ndarray, names: list[str]) -> None:
    """Log a warning for each leg whose two waypoints are on one cell (a leg of 0 m).

    Such a leg is planned (its path is the one cell), but two equal waypoints are more often
    a mistake in the waypoint file than an intent.
    """
    for i in np.flatnonzero(np.all(cells[1:] == cells[:-1], axis=1)):
        log.warning(
            "%s and %s are on the same cell (row %d, col %d): the leg between them is 0 m",
            names[i],
            names[i + 1],
            int(cells[i, 0]),
            int(cells[i, 1]),
        )


def _snap_waypoints(
    arr: np.ndarray | Callable[[int, int], tuple[np.ndarray, int, int]],
    grid: GridSpec,
    cells: np.ndarray,
    requested: np.ndarray,
    pts: np.ndarray,
    names: list[str],
    snap_radius_m: float | None,
) -> list[Snap]:
    """Move waypoints on impassable cells to the nearest passable cell (in place).

    Parameters
    ----------
    arr : ndarray, shape (H, W), or callable
        Costs (``inf`` = impassable), or ``local(row, col) -> (costs, row_off, col_off)``
        giving a window of costs around a cell that holds every cell within the radius (a
        costmap read by window).
    grid : GridSpec
        The costmap's grid.
    cells : ndarray of int64, shape (K, 2)
        Waypoint cells; snapped rows are replaced.
    requested : ndarray of float64, shape (K, 2)
        Waypoints in the grid's CRS; a snapped one becomes its new cell's centre.
    pts : ndarray, shape (K, 2)
        The waypoints as given (for messages).
    names : list of str
    snap_radius_m : float or None
        Largest move; None: a waypoint on an impassable cell is an error.

    Returns
    -------
    list of Snap

    Raises
    ------
    InputError
        A waypoint on an impassable cell without ``snap_radius_m`` or with no passable cell
        within it.
    """
    dy, dx = grid_cell_size(grid)
    snaps: list[Snap] = []
    for i, (r, c) in enumerate(cells):
        costs, r0, c0 = arr(int(r), int(c)) if callable(arr) else (arr, 0, 0)
        if np.isfinite(costs[r - r0, c - c0]):
            continue
        where = f"{names[i]} at ({pts[i, 0]:.6g}, {pts[i, 1]:.6g}) (cell row {r}, col {c})"
        if snap_radius_m is None:
            raise InputError(
                f"{where} is on an impassable cell: give a snapping radius to move it to the "
                "nearest passable cell (plan --snap RADIUS_M; a site's [route] snap_m)"
            )
        to = _snap_in_window(costs, (r0, c0), grid.shape, cells, i, snap_radius_m, (dy, dx))
        if to is None:
            raise InputError(
                f"{where} is on an impassable cell and no passable cell lies "
                f"within {snap_radius_m:g} m"
            )
        dist = float(np.hypot((to[0] - r) * dy, (to[1] - c) * dx))
        log.warning(
            "%s snapped to passable cell (row %d, col %d), %.2f m away", where, to[0], to[1], dist
        )
        snaps.append(Snap(i, (int(r), int(c)), to, dist))
        cells[i] = to
        cx, cy = grid.xy(to[0], to[1])
        requested[i] = (float(cx), float(cy))
    return snaps


def _no_path(names: list[str], leg: int) -> NoPathError:
    """The error for leg ``leg`` (0-based) without a path."""
    return NoPathError(
        f"leg {leg + 1} ({names[leg]} -> {names[leg + 1]}): no path; "
        f"{names[leg + 1]} cannot be reached from {names[leg]}"
    )


def _plan_legs(
    costp: np.ndarray,
    layout: Layout,
    cells: np.ndarray,
    names: list[str],
    moves: tuple[float, float, int],
    hscale: float,
) -> list[GridPath]:
    """Exact paths of the legs ``cells[i] -> cells[i + 1]`` on a padded cost array.

    Dijkstra (``hscale`` 0): moves are symmetric, so one search from every other waypoint ``j``
    settles both of its legs (``j - 1 -> j``, traced backwards, and ``j -> j + 1``), about half
    the searches of leg-by-leg. A*: one search per leg.

    Raises
    ------
    NoPathError
        For the first leg without a path.
    """
    dy, dx, nmoves = moves
    if hscale != 0.0:
        out = []
        for i in range(len(cells) - 1):
            s_t = (int(cells[i, 0]), int(cells[i, 1]))
            g_t = (int(cells[i + 1, 0]), int(cells[i + 1, 1]))
            try:
                out.append(_padded_path(costp, layout, s_t, g_t, dy, dx, nmoves, hscale))
            except NoPathError:
                raise _no_path(names, i) from None
        return out
    paths: list[GridPath | None] = [None] * (len(cells) - 1)
    for j in range(1, len(cells), 2):
        targets = [t for t in (j - 1, j + 1) if t < len(cells)]
        for t, gp in _legs_from(costp, layout, cells, j, targets, dy, dx, nmoves).items():
            leg = min(t, j)
            if gp is None:
                raise _no_path(names, leg)
            paths[leg] = gp
    assert all(p is not None for p in paths)
    return [p for p in paths if p is not None]


def _legs_from(
    costp: np.ndarray,
    layout: Layout,
    cells: np.ndarray,
    j: int,
    targets: list[int],
    dy: float,
    dx: float,
    nmoves: int,
) -> dict[int, GridPath | None]:
    """Legs touching waypoint ``j`` from one Dijkstra rooted at it (None: unreachable)."""
    pad = [int(i) for i in layout.index(cells[targets])]
    root = int(layout.index(cells[j]))
    goals = np.unique(np.array(pad, dtype=np.int64))
    dist, par, expanded = _run(
        costp, layout, np.array([root]), goals, len(goals), dy, dx, nmoves, 0.0
    )
    out: dict[int, GridPath | None] = {}
    for t, tp in zip(targets, pad, strict=True):
        if not np.isfinite(dist[tp]):
            out[t] = None
            continue
        back = _trace_path(par, layout, tp)  # root ... waypoint t
        path = back[::-1].copy() if t < j else back  # legs run from lower to higher index
        out[t] = GridPath(path, float(dist[tp]), path_length(path, (dy, dx)), expanded)
    return out


def _planned_legs(grid: GridSpec, grid_paths: list[GridPath]) -> list[PlannedPath]:
    """The legs on the grid (world coordinates, lengths in metres), each logged."""
    legs = []
    for i, p in enumerate(grid_paths):
        legs.append(planned_from_cells(grid, p.cells, p.cost, p.expanded))
        log.info(
            "leg %d: cost %.6g, %.1f m, %d cells settled",
            i + 1,
            p.cost,
            legs[-1].length_m,
            p.expanded,
        )
    return legs


def simplify_path(
    cells: np.ndarray,
    cost: np.ndarray,
    spacing_m: float,
    *,
    cell_size: float | tuple[float, float] = 1.0,
) -> np.ndarray:
    """Thin a cell path into sparse waypoints joined by straight segments.

    Greedy: from the last kept cell ``i``, keep the farthest path cell ``j`` whose distance along
    the path is at most ``spacing_m`` and whose straight segment (the cells of
    :func:`skimage.draw.line` from ``i`` to ``j``) is passable and has no cell costlier than the
    costliest path cell between ``i`` and ``j``. The next path cell is always allowed, so the
    result never skips a stretch it cannot replace.

    Parameters
    ----------
    cells : ndarray of int, shape (N, 2)
        An 8-connected path.
    cost : ndarray, shape (H, W)
        The costmap the path was planned on.
    spacing_m : float
        Largest along-path distance between kept waypoints (length unit of ``cell_size``).

    Returns
    -------
    ndarray of int64
        Indices into ``cells`` of the kept waypoints, first and last included.

    Examples
    --------
    >>> import numpy as np
    >>> cells = np.array([[0, c] for c in range(6)])
    >>> simplify_path(cells, np.ones((1, 6)), 10.0).tolist()
    [0, 5]
    """
    if not spacing_m > 0:
        raise InputError(f"spacing must be positive, got {spacing_m!r}")
    cells = np.asarray(cells, dtype=np.int64)
    n = len(cells)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    along = np.concatenate([[0.0], np.cumsum(step_lengths(cells, cell_size))])
    path_cost = cost[cells[:, 0], cells[:, 1]]
    keep = [0]
    i = 0
    # One line draw per candidate, farthest first; typically the first candidate passes.
    while i < n - 1:
        jmax = int(np.searchsorted(along, along[i] + spacing_m * (1 + 1e-12), side="right")) - 1
        jmax = max(jmax, i + 1)
        chosen = i + 1
        for j in range(min(jmax, n - 1), i + 1, -1):
            rr, cc = draw_line(cells[i, 0], cells[i, 1], cells[j, 0], cells[j, 1])  # type: ignore[no-untyped-call]
            seg = cost[rr, cc]
            if np.all(np.isfinite(seg)) and seg.max() <= path_cost[i : j + 1].max():
                chosen = j
                break
        keep.append(chosen)
        i = chosen
    return np.asarray(keep, dtype=np.int64)
