"""Hierarchical planning for costmaps larger than memory: a coarse plan, then exact in a corridor.

For each leg:

1. **Coarse plans.** The costmap is summarised over blocks of ``factor × factor`` cells (read
   by window from the file in one scan,
   :meth:`~trailblazer.planning.costmap_file.CostmapFile.block_stats`) in two ways: a block
   costs the mean of its passable cells divided by its passable share (a half-blocked block
   costs twice its mean), or the least of its passable costs; either way it is impassable only
   when none of its cells is passable. The exact planner finds the cheapest block path on each
   grid. The means see open ground; a track one cell wide barely moves its blocks' means (a
   road of cost 1 through ground of cost 10: 8.9 against 10), while the least costs follow it.
   On real costmaps, whose cheap ground is such a network, the means alone came out more
   than 1 % over the exact cost on about half the legs, both plans on a quarter
   (``benchmarks/bench_hierarchical_real.py``).
2. **Exact refinement.** The blocks within ``radius`` blocks of either coarse path form a
   corridor (each row of cells keeps one column span, :class:`Corridor`: the rows between
   the two paths hold both); its cells are read from the file and the exact planner
   (:func:`~trailblazer.planning._kernels.corridor_bucket_search`, Dijkstra with the bucket
   queue, or ``corridor_search``, A* with the heap, when the costs span too much for buckets:
   the graph, edge costs and queues of :mod:`~trailblazer.planning.search`) finds the
   cheapest path inside it.
3. **Widening.** If that path comes within ``margin`` cells of the corridor's edge (other
   than the map's edge), or the corridor holds no path, the radius doubles and step 2 runs
   again, until the path keeps clear of the edge or the corridor is the whole map.

What it guarantees
------------------
* The path is a valid path of the full-resolution graph, and its cost is exactly its cost
  there (never an estimate).
* It is the exact minimum-cost path among all paths inside the final corridor, and it keeps at
  least ``margin`` cells from that corridor's edge, so no path that differs from it only near
  the corridor is cheaper.
* It is **not** certified globally optimal: a cheaper path through blocks the coarse plan
  judged worse (the other side of an obstacle) can exist. ``benchmarks/bench_large.py``
  measures the excess over the exact planner on random long legs.
* When the corridor grows to the whole map the result is the exact planner's.

Memory is that of the corridor (about 13 bytes a cell) plus the coarse grid, whatever the size
of the map; reads go by the file's blocks, so a tiled COG is read fastest.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from trailblazer.errors import InputError, NoPathError
from trailblazer.grid import Window
from trailblazer.planning import _kernels as K
from trailblazer.planning.costmap_file import CostmapFile
from trailblazer.planning.layout import filled
from trailblazer.planning.route import (
    Route,
    _check_snap_radius,
    _no_path,
    _requested_xy,
    _snap_waypoints,
    _waypoint_array,
    route_from_legs,
    snap_margin,
    warn_zero_legs,
)
from trailblazer.planning.search import (
    GridPath,
    _bucket_plan,
    _nmoves,
    bucket_queue,
    check_method,
    grid_cell_size,
    heuristic_weight,
    path_length,
    point_names,
    resume,
    shortest_path,
    world_to_cells,
)
from trailblazer.resources import check_memory

__all__ = [
    "COARSE_PLANS",
    "Corridor",
    "HierarchicalSettings",
    "RouteCosts",
    "corridor_path",
    "plan_route_hierarchical",
]

log = logging.getLogger(__name__)

#: Bytes a corridor cell takes while searched: float32 cost, float64 distance, parent (the
#: settled flags take a bit).
CORRIDOR_CELL_BYTES = 13


#: The choices of :attr:`HierarchicalSettings.coarse`.
COARSE_PLANS = ("both", "means")


@dataclass(frozen=True)
class HierarchicalSettings:
    """Parameters of the hierarchical planner.

    Attributes
    ----------
    factor : int or None
        Block side of the coarse grid in cells; None: the smallest power of two that keeps
        the coarse grid within 4 M cells (at least 8).
    radius : int
        Starting corridor half-width, in blocks, around the coarse path.
    margin : int
        Cells the path must keep from the corridor's edge; closer, the corridor is widened.
    coarse : {"both", "means"}
        The coarse plans the corridor holds: on the block means and on the block least costs
        (default), or on the means alone, which makes a narrower corridor (about half the
        time on random costmaps) but misses thin cheap tracks (module docstring).
    """

    factor: int | None = None
    radius: int = 4
    margin: int = 2
    coarse: str = "both"

    def __post_init__(self) -> None:
        if self.coarse not in COARSE_PLANS:
            raise InputError(f"coarse plans {self.coarse!r}: use one of {', '.join(COARSE_PLANS)}")

    def block(self, shape: tuple[int, int]) -> int:
        """The block side for a map of ``shape``."""
        if self.factor is not None:
            if self.factor < 1:
                raise InputError(f"coarse factor must be >= 1, got {self.factor}")
            return self.factor
        f = 8
        while (shape[0] / f) * (shape[1] / f) > 4e6:
            f *= 2
        return f


@dataclass(frozen=True)
class Corridor:
    """The cells a refined search may use: row ``r`` holds columns ``lo[r]..hi[r]``.

    Attributes
    ----------
    lo, hi : ndarray of int64, shape (H,)
        First and last column of each row (``hi < lo``: the row holds none).
    start : ndarray of int64, shape (H,)
        Compact index of each row's first cell.
    width : int
        The grid's width ``W``.
    """

    lo: np.ndarray
    hi: np.ndarray
    start: np.ndarray
    width: int

    @classmethod
    def from_spans(cls, lo: np.ndarray, hi: np.ndarray, width: int) -> Corridor:
        """A corridor of the given column spans."""
        lo = np.asarray(lo, dtype=np.int64)
        hi = np.asarray(hi, dtype=np.int64)
        widths = np.maximum(hi - lo + 1, 0)
        start = np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(np.int64)
        return cls(lo, hi, start, int(width))

    @classmethod
    def around(
        cls, coarse_cells: np.ndarray, radius: int, factor: int, shape: tuple[int, int]
    ) -> Corridor:
        """The blocks within ``radius`` blocks (Chebyshev) of a coarse path, row by row.

        Parameters
        ----------
        coarse_cells : ndarray of int, shape (N, 2)
            Block ``(row, col)`` of the coarse path.
        radius : int
        factor : int
            Block side in cells.
        shape : (H, W)
            The full grid.
        """
        h, w = shape
        ch, cw = -(-h // factor), -(-w // factor)
        mask = np.zeros((ch, cw), dtype=bool)
        mask[coarse_cells[:, 0], coarse_cells[:, 1]] = True
        mask = ndimage.maximum_filter(mask, size=2 * radius + 1, mode="constant")
        any_row = mask.any(axis=1)
        c_lo = np.where(any_row, mask.argmax(axis=1), 0)
        c_hi = np.where(any_row, cw - 1 - mask[:, ::-1].argmax(axis=1), -1)
        rows = np.arange(h) // factor
        lo = c_lo[rows] * factor
        hi = np.where(any_row[rows], np.minimum((c_hi[rows] + 1) * factor - 1, w - 1), -1)
        return cls.from_spans(lo, hi, w)

    @property
    def cells(self) -> int:
        """Number of cells in the corridor."""
        return int(np.maximum(self.hi - self.lo + 1, 0).sum())

    @property
    def whole(self) -> bool:
        """True when the corridor holds every cell of the grid."""
        return bool(np.all(self.lo == 0) and np.all(self.hi == self.width - 1))

    def index(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> np.ndarray:
        """Compact indices of cells (``-1`` outside the corridor)."""
        r = np.asarray(rows, dtype=np.int64)
        c = np.asarray(cols, dtype=np.int64)
        inside = (r >= 0) & (r < len(self.lo))
        rr = np.where(inside, r, 0)
        inside &= (c >= self.lo[rr]) & (c <= self.hi[rr])
        return np.where(inside, self.start[rr] + c - self.lo[rr], -1)

    def near_edge(self, cells: np.ndarray, margin: int) -> bool:
        """True if a cell is within ``margin`` cells of an edge of the corridor inside the map."""
        h = len(self.lo)
        r, c = cells[:, 0], cells[:, 1]
        for dr in range(-margin, margin + 1):
            for dc in (-margin, 0, margin):
                rr, cc = r + dr, c + dc
                on_map = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < self.width)
                if np.any(on_map & (self.index(rr, cc) < 0)):
                    return True
        return False


class CorridorCosts:
    """``costs[rows, cols]`` lookups of corridor cells (``inf`` outside), for route building."""

    def __init__(self, corridor: Corridor, costs: np.ndarray) -> None:
        self.corridor = corridor
        self.costs = costs

    def __getitem__(self, key: tuple[Any, Any]) -> np.ndarray:
        idx = self.corridor.index(*key)
        out = np.full(idx.shape, np.inf)
        ok = idx >= 0
        out[ok] = self.costs[idx[ok]]
        return out


def corridor_path(
    costs: np.ndarray,
    corridor: Corridor,
    source: tuple[int, int],
    goal: tuple[int, int],
    *,
    cell_size: tuple[float, float] = (1.0, 1.0),
    connectivity: int = 8,
    method: str = "auto",
) -> GridPath:
    """Exact minimum-cost path from ``source`` to ``goal`` among the paths inside ``corridor``.

    Parameters
    ----------
    costs : ndarray of float32 or float64, shape (corridor.cells,)
        The corridor's cell costs in compact order (``inf`` = impassable).
    corridor : Corridor
    source, goal : (row, col)
        Grid cells inside the corridor and passable.
    cell_size : (dy, dx)
    connectivity : {8, 4}
    method : {"auto", "astar", "dijkstra"}
        As in :func:`~trailblazer.planning.search.shortest_path`: ``"auto"`` is Dijkstra with
        the bucket queue where it applies, else A*. A corridor is the ground between the ends,
        so A* settles nearly all of it too (all 13.9 M cells corner to corner at 16384²),
        and the bucket queue does that about 3× faster than A*'s heap.

    Raises
    ------
    InputError
        An end outside the corridor or impassable, or an unknown method.
    NoPathError
        No path inside the corridor.
    """
    check_method(method)
    dy, dx = cell_size
    nmoves = _nmoves(connectivity)
    ends = corridor.index([source[0], goal[0]], [source[1], goal[1]])
    for what, cell, i in (("source", source, ends[0]), ("goal", goal, ends[1])):
        if i < 0 or not np.isfinite(costs[i]):
            raise InputError(f"{what} cell {cell} is outside the corridor or impassable")
    n = len(costs)
    dist = filled(n, np.inf)
    par = filled(n, K.NO_PARENT, np.uint8)
    closed = K.settled_bits(n)
    dist[ends[0]] = 0.0
    w = corridor.width
    search = _CorridorSearch(costs, corridor, source[0] * w + source[1], goal[0] * w + goal[1])
    plan = None if method == "astar" else _bucket_plan(costs, dy, dx, nmoves, 0.0)
    if plan is None:
        # no bucket plan: "auto" is A* (heuristic_weight would look for a plan again)
        hscale = heuristic_weight(costs, "astar" if method == "auto" else method, dy, dx, nmoves)
        expanded, found = search.heap((dy, dx, nmoves), hscale, dist, par, closed)
    else:
        expanded, found = search.buckets((dy, dx, nmoves), plan, dist, par, closed)
    if not found:
        raise NoPathError(f"no path from cell {source} to cell {goal} inside the corridor")
    cells = K.corridor_trace(par, corridor.lo, corridor.hi, corridor.start, w, search.goal)
    cells = cells[::-1].copy()
    return GridPath(cells, float(dist[ends[1]]), path_length(cells, (dy, dx)), expanded)


@dataclass(frozen=True)
class _CorridorSearch:
    """One search inside a corridor between the grid indices ``source`` and ``goal``
    (``row * W + col``), with either queue; each returns ``(cells settled, goal found)``."""

    costs: np.ndarray
    corridor: Corridor
    source: int
    goal: int

    def _spans(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self.corridor
        return c.lo, c.hi, c.start

    def heap(
        self,
        moves: tuple[float, float, int],
        hscale: float,
        dist: np.ndarray,
        par: np.ndarray,
        closed: np.ndarray,
    ) -> tuple[int, bool]:
        """A* (``hscale`` > 0) or Dijkstra with the binary heap (:func:`K.corridor_search`)."""
        gr, gc = divmod(self.goal, self.corridor.width)
        sr, sc = divmod(self.source, self.corridor.width)
        hk = np.full(4096, K.heuristic(sr, sc, gr, gc, hscale, moves[0], moves[1]))
        hv = np.full(4096, self.source, dtype=np.int64)
        state = np.zeros(2, dtype=np.int64)
        args = (*self._spans(), self.corridor.width, self.source, self.goal, *moves, hscale)

        def kernel(k: np.ndarray, v: np.ndarray, m: int) -> tuple[int, int]:
            return K.corridor_search(self.costs, *args, dist, par, closed, k, v, m, state)

        resume(kernel, hk, hv, 1)
        return int(state[0]), bool(state[1])

    def buckets(
        self,
        moves: tuple[float, float, int],
        plan: tuple[float, int, float],
        dist: np.ndarray,
        par: np.ndarray,
        closed: np.ndarray,
    ) -> tuple[int, bool]:
        """Dijkstra with the bucket queue (:func:`K.corridor_bucket_search`, which holds a cell
        as ``row << 32 | col``); ``plan`` is
        :func:`~trailblazer.planning.search.bucket_params`'."""
        w = self.corridor.width
        source, goal = ((i // w) << 32 | (i % w) for i in (self.source, self.goal))
        head, enode, enext, state = bucket_queue(np.zeros(1, np.int64), np.array([source]), plan[1])
        args = (*self._spans(), goal, *moves, plan[0], dist, par, closed, head)

        def kernel(en: np.ndarray, ex: np.ndarray, _n: int) -> tuple[int, int]:
            return K.corridor_bucket_search(self.costs, *args, en, ex, state), 0

        resume(kernel, enode, enext, 0)
        return int(state[0]), bool(state[1])


@dataclass
class _Coarse:
    """The coarse grids of a costmap file (block means and block least costs), block side."""

    cost: np.ndarray
    least: np.ndarray | None  # None: the means alone
    factor: int

    @classmethod
    def of(cls, costmap: CostmapFile, factor: int, plans: str = "both") -> _Coarse:
        mean, share, least = costmap.block_stats(factor)
        with np.errstate(divide="ignore", invalid="ignore"):
            cost = np.where(share > 0, mean / share, np.inf)
        return cls(cost, least if plans == "both" else None, factor)

    def path(
        self, source: tuple[int, int], goal: tuple[int, int], cell: tuple[float, float]
    ) -> np.ndarray:
        """Blocks of the cheapest coarse paths between the blocks of two cells, on the block
        means and on the block least costs (the corridor holds both; module docstring)."""
        f = self.factor
        ends = (source[0] // f, source[1] // f), (goal[0] // f, goal[1] // f)
        size = (cell[0] * f, cell[1] * f)
        grids = [self.cost] if self.least is None else [self.cost, self.least]
        return np.concatenate(
            [shortest_path(c, *ends, cell_size=size, method="auto").cells for c in grids]
        )


def _refined_leg(
    costmap: CostmapFile,
    coarse: _Coarse,
    source: tuple[int, int],
    goal: tuple[int, int],
    settings: HierarchicalSettings,
    connectivity: int,
) -> tuple[GridPath, CorridorCosts]:
    """One leg: coarse path, then exact in a corridor widened until the path keeps clear."""
    cell = grid_cell_size(costmap.grid)
    blocks = coarse.path(source, goal, cell)
    radius = settings.radius
    while True:
        corridor = Corridor.around(blocks, radius, coarse.factor, costmap.shape)
        check_memory(
            corridor.cells * CORRIDOR_CELL_BYTES,
            f"a corridor of {corridor.cells} cells",
            "plan on a machine with more memory, or split the leg with more waypoints",
        )
        costs = costmap.read_rows(corridor.lo, corridor.hi)
        try:
            path: GridPath | None = corridor_path(
                costs, corridor, source, goal, cell_size=cell, connectivity=connectivity
            )
        except NoPathError:
            path = None
        clear = path is not None and not corridor.near_edge(path.cells, settings.margin)
        log.info(
            "corridor radius %d blocks: %d cells, path %s",
            radius,
            corridor.cells,
            "clear" if clear else "none" if path is None else "at the edge",
        )
        if clear or corridor.whole:
            if path is None:
                raise NoPathError(f"no path from cell {source} to cell {goal}")
            return path, CorridorCosts(corridor, costs)
        radius = max(2 * radius, 1)


def plan_route_hierarchical(
    costmap: CostmapFile,
    waypoints: npt.ArrayLike,
    *,
    crs: Any = None,
    snap_radius_m: float | None = None,
    connectivity: int = 8,
    names: list[str] | None = None,
    settings: HierarchicalSettings | None = None,
) -> tuple[Route, RouteCosts]:
    """A route through waypoints on a costmap file, leg by leg with the hierarchical planner.

    Parameters
    ----------
    costmap : CostmapFile
        The costmap on disk (its cells are read by window, never all at once).
    waypoints, crs, snap_radius_m, connectivity, names
        As in :func:`~trailblazer.planning.route.plan_route`.
    settings : HierarchicalSettings, optional

    Returns
    -------
    route : Route
        Its legs' costs are exact costs of their paths; see the module docstring for what the
        paths guarantee.
    costs : RouteCosts
        The costs of the cells the legs' corridors hold (for thinning the route).

    Raises
    ------
    InputError
        As :func:`~trailblazer.planning.route.plan_route`.
    NoPathError
        A leg without a path (the message names it).
    ResourceError
        A corridor too large for the memory available.
    """
    settings = settings or HierarchicalSettings()
    pts = _waypoint_array(waypoints)
    _check_snap_radius(snap_radius_m)
    _nmoves(connectivity)
    grid = costmap.grid
    names = point_names(names, len(pts))
    cells = world_to_cells(grid, pts, crs, names=names)
    requested = _requested_xy(grid, pts, crs)
    dy, dx = grid_cell_size(grid)
    reach = 0 if snap_radius_m is None else math.ceil(snap_radius_m / min(dy, dx))
    local = _local_costs(costmap, reach + snap_margin(reach))  # the snap's context too
    snaps = _snap_waypoints(local, grid, cells, requested, pts, names, snap_radius_m)
    warn_zero_legs(cells, names)
    coarse = _Coarse.of(costmap, settings.block(grid.shape), settings.coarse)
    paths, lookups = [], []
    for i in range(len(cells) - 1):
        s = (int(cells[i, 0]), int(cells[i, 1]))
        g = (int(cells[i + 1, 0]), int(cells[i + 1, 1]))
        try:
            path, lookup = _refined_leg(costmap, coarse, s, g, settings, connectivity)
        except NoPathError:
            raise _no_path(names, i) from None
        paths.append(path)
        lookups.append(lookup)
    costs = RouteCosts(lookups)
    return route_from_legs(grid, cells, paths, costs, snaps, requested), costs


class RouteCosts:
    """``costs[rows, cols]`` of the cells in any leg's corridor (``inf`` elsewhere)."""

    def __init__(self, lookups: list[CorridorCosts]) -> None:
        self.lookups = lookups

    def __getitem__(self, key: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        out = np.full(len(key[0]), np.inf)
        for lookup in self.lookups:
            vals = lookup[key]
            out = np.where(np.isfinite(out), out, vals)
        return out


def _local_costs(
    costmap: CostmapFile, reach: int
) -> Callable[[int, int], tuple[np.ndarray, int, int]]:
    """``local(row, col)``: the costs within ``reach`` cells of a cell, read from the file
    (only the cell itself when it is passable: the window is for snapping)."""

    def local(r: int, c: int) -> tuple[np.ndarray, int, int]:
        one = costmap.read(Window(r, c, 1, 1))
        if np.isfinite(one[0, 0]):  # a passable waypoint: nothing to snap, nothing more read
            return one, r, c
        win = Window(r, c, 1, 1).grown(reach, costmap.shape)
        return costmap.read(win), win.row_off, win.col_off

    return local
