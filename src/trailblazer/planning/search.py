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

import functools
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from trailblazer.errors import CRSError, InputError, NoPathError
from trailblazer.grid import MAX_SCALE_ERROR, GridSpec, parse_crs, scale_error, transform_points
from trailblazer.planning import _kernels as K
from trailblazer.planning.layout import Layout, filled
from trailblazer.raster import Raster

__all__ = [
    "point_array",
    "point_names",
    "GridPath",
    "PlannedPath",
    "shortest_path",
    "shortest_paths",
    "cost_to_go",
    "step_lengths",
    "move_costs",
    "path_length",
    "path_cost",
    "validate_costs",
    "negative_cost_problem",
    "cost_band",
    "cost_band_of",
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
def point_array(xy: npt.ArrayLike, what: str = "points") -> np.ndarray:
    """World points as a float64 array (their shape unchecked), else :class:`InputError`.

    Raises
    ------
    InputError
        If a coordinate is not a number (``("a", 1)`` was numpy's bare ValueError).
    """
    try:
        return np.asarray(xy, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{what} must be numbers (x, y in the CRS, or lon, lat): {exc}; got {xy!r:.200}"
        ) from exc


def point_names(
    names: Sequence[str] | None, n: int, pattern: str = "waypoint {}", start: int = 1
) -> list[str]:
    """The names of ``n`` points for messages: ``names``, or ``pattern`` numbered from ``start``.

    Raises
    ------
    InputError
        If ``names`` are given and are not one per point (a short list failed later with
        an IndexError naming a leg).
    """
    if not names:
        return [pattern.format(i + start) for i in range(n)]
    if len(names) != n:
        raise InputError(f"{len(names)} names for {n} waypoints: give one name per waypoint")
    return list(names)


def negative_cost_problem(costs: np.ndarray, origin: tuple[int, int] = (0, 0)) -> str | None:
    """The one rule "costs are >= 0": None when it holds, else what breaks it, for a message.

    NaN compares false (no data, or impassable as ``inf``). ``origin`` is the row and column
    of ``costs[0, 0]`` in the grid the message names (a window's offset).

    >>> negative_cost_problem(np.array([[1.0, -2.0], [np.nan, -0.5]]))[:48]
    '2 negative cost(s), down to -2 (e.g. -2 at row 0'
    >>> negative_cost_problem(np.array([[1.0, np.inf, np.nan]])) is None
    True
    """
    with np.errstate(invalid="ignore"):
        neg = np.asarray(costs) < 0
    if not neg.any():
        return None
    r, c = np.argwhere(neg)[0]
    return (
        f"{int(neg.sum())} negative cost(s), down to {float(np.min(costs[neg])):g} (e.g. "
        f"{float(costs[r, c]):g} at row {origin[0] + r}, col {origin[1] + c}); costs must be "
        ">= 0 (inf impassable, NaN unknown)"
    )


def validate_costs(cost: npt.ArrayLike, *, what: str = "costmap") -> np.ndarray:
    """The costs as a C-contiguous ``(H, W)`` array, checked.

    float32 costs stay float32 (the kernels sum costs in float64, so the paths and their
    costs are those of the float64 copy, at half the memory); anything else becomes float64.

    Raises
    ------
    InputError
        If the array is not 2-D, is empty, or has negative costs.
    """
    arr = np.asarray(cost)
    dtype = np.float32 if arr.dtype == np.float32 else np.float64
    arr = np.ascontiguousarray(arr, dtype=dtype)
    if arr.ndim != 2 or arr.size == 0:
        raise InputError(f"{what}: costs must be a non-empty 2-D array, got shape {arr.shape}")
    problem = negative_cost_problem(arr)
    if problem:
        raise InputError(f"{what}: {problem}")
    return arr


def _pad(arr: np.ndarray, layout: Layout | None = None) -> tuple[np.ndarray, Layout]:
    """The costs in a padded flat array (``inf`` border, NaN -> ``inf``) and its layout.

    float32 if the costs are, else float64; ``layout`` defaults to tiles (:mod:`.layout`).
    """
    layout = Layout(arr.shape) if layout is None else layout
    out = layout.full(np.inf, np.float32 if arr.dtype == np.float32 else np.float64)
    layout.put_rows(out, 0, arr)
    np.copyto(out, np.inf, where=np.isnan(out))
    return out, layout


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


def _goal_cells(
    arr: np.ndarray, goals: npt.ArrayLike, layout: Layout
) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Goal cells checked against ``arr`` and their flat indices in ``layout``.

    Raises
    ------
    InputError
        No goals, or a goal outside the grid or on an impassable cell (the message names it).
    """
    gs = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    if len(gs) == 0:
        raise InputError("no goals given")
    checked = [_check_cell(arr, g, f"goal {i}") for i, g in enumerate(gs)]
    return checked, layout.index(np.array(checked, dtype=np.int64).reshape(-1, 2))


def step_lengths(cells: npt.ArrayLike, cell_size: float | tuple[float, float] = 1.0) -> np.ndarray:
    """Length of each step of a chain of cells, ``hypot(drow × dy, dcol × dx)``.

    Parameters
    ----------
    cells : array_like of int, shape (N, 2)
        ``(row, col)`` of each cell.
    cell_size : float or (dy, dx)
        Cell height and width.

    Returns
    -------
    ndarray of float64, shape (N - 1,)
        Empty for fewer than two cells.
    """
    dy, dx = _cell_size(cell_size)
    d = np.diff(np.asarray(cells, dtype=np.float64).reshape(-1, 2), axis=0)
    steps: np.ndarray = np.hypot(d[:, 0] * dy, d[:, 1] * dx)
    return steps


def move_costs(
    cells: npt.ArrayLike, cell_costs: npt.ArrayLike, cell_size: float | tuple[float, float] = 1.0
) -> np.ndarray:
    """Cost of each move of a chain of cells: step length × mean of the two cells' costs.

    The planner's edge cost (see the module docstring); :func:`path_cost` is its sum.

    Parameters
    ----------
    cells : array_like of int, shape (N, 2)
    cell_costs : array_like of float, shape (N,)
        Cost of each cell of ``cells``.
    cell_size : float or (dy, dx)

    Returns
    -------
    ndarray of float64, shape (N - 1,)
    """
    c = np.asarray(cell_costs, dtype=np.float64)
    moves: np.ndarray = step_lengths(cells, cell_size) * 0.5 * (c[:-1] + c[1:])
    return moves


def path_length(cells: npt.ArrayLike, cell_size: float | tuple[float, float] = 1.0) -> float:
    """Geometric length of a chain of cells (sum of :func:`step_lengths`).

    Examples
    --------
    >>> round(path_length([[0, 0], [1, 1], [1, 2]], (1.0, 2.0)), 6)
    4.236068
    """
    steps = step_lengths(cells, cell_size)
    return float(steps.sum()) if len(steps) else 0.0


def path_cost(
    cost: np.ndarray, cells: npt.ArrayLike, cell_size: float | tuple[float, float] = 1.0
) -> float:
    """Cost of a chain of cells on the costmap ``cost``: the sum of its :func:`move_costs`.

    For a path the planner returns this is its ``cost`` up to rounding (the planner adds the
    moves one by one). The torch twin, for gradients, is
    ``(cost * training.losses.path_weight_map(cells, shape)).sum()`` (cell units).

    Examples
    --------
    >>> import numpy as np
    >>> round(path_cost(np.ones((3, 3)), [[0, 0], [1, 1], [1, 2]], 2.0), 4)
    4.8284
    """
    idx = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(idx) < 2:
        return 0.0
    return float(np.sum(move_costs(idx, cost[idx[:, 0], idx[:, 1]], cell_size)))


class Target(NamedTuple):
    """The goal arguments of the search kernels (:func:`_kernels.search`, ``bucket_search``)."""

    #: uint8 (Np,) with 1 at the goals when there are several, else empty.
    flags: np.ndarray
    #: Flat index of the only goal, or -1.
    single: int
    #: Stop once this many goals are settled (0: settle everything reachable).
    n_goals: int
    #: Padded row and column of the only goal (the A* heuristic's target), else 0.
    gr: int
    gc: int


def target(goals: np.ndarray, n_goals: int, layout: Layout) -> Target:
    """:class:`Target` of the flat goal indices ``goals`` (none, one or several)."""
    if len(goals) == 1:
        single = int(goals[0])
        gr, gc = layout.padded_cell(single)
        return Target(np.zeros(0, dtype=np.uint8), single, n_goals, gr, gc)
    flags = np.zeros(layout.size if len(goals) else 0, dtype=np.uint8)
    flags[goals] = 1
    return Target(flags, -1, n_goals, 0, 0)


def doubled(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``a`` and ``b`` grown to twice their length (new entries uninitialised)."""
    return np.concatenate([a, np.empty_like(a)]), np.concatenate([b, np.empty_like(b)])


def resume(
    kernel: Callable[[np.ndarray, np.ndarray, int], tuple[int, int]],
    a: np.ndarray,
    b: np.ndarray,
    n: int,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Call a resumable kernel until it is done, doubling its queue arrays when they fill up.

    Parameters
    ----------
    kernel : callable ``(a, b, n) -> (status, n)``
        One kernel call on the queue arrays ``a, b`` holding ``n`` entries; status
        ``K.HEAP_FULL`` asks for more room (the kernel resumes where it stopped).
    a, b : ndarray
        Queue arrays (heap keys and nodes, or bucket entry nodes and links).
    n : int
        Live queue entries.

    Returns
    -------
    a, b, n
        The (possibly reallocated) arrays and the final queue size.
    """
    while True:
        status, n = kernel(a, b, n)
        if status == K.DONE:
            return a, b, n
        a, b = doubled(a, b)


def _queue_cap(n: int) -> int:
    """Initial queue capacity for ``n`` initial entries."""
    return max(4096, 2 * n + 16)


def _start_key(
    start: int, layout: Layout, tgt: Target, hscale: float, dy: float, dx: float
) -> float:
    """Queue key of a start: 0 for Dijkstra, the heuristic for A*."""
    if hscale <= 0:
        return 0.0
    sr, sc = layout.padded_cell(start)
    return K.heuristic(sr, sc, tgt.gr, tgt.gc, hscale, dy, dx)


def bucket_queue(
    buckets: np.ndarray, nodes: np.ndarray, nb: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A bucket ring of at least ``nb`` slots holding ``nodes`` in their ``buckets`` (for
    ``bucket_search``).

    The ring has ``nb`` rounded up to a power of two slots (the kernel masks keys into it).
    Nodes of one slot keep their given order. Returns ``head, enode, enext, state``, ``state``
    as the kernel wants it (search resumes at the lowest bucket).
    """
    nb = 1 << max(int(nb) - 1, 0).bit_length()
    n = len(nodes)
    slots = buckets % nb
    order = np.argsort(slots, kind="stable")
    slots = slots[order]
    cap = _queue_cap(n)
    enode = np.empty(cap, dtype=np.int64)
    enext = np.empty(cap, dtype=np.int64)
    enode[:n] = nodes[order]
    enext[:n] = np.arange(1, n + 1)
    last = np.flatnonzero(np.r_[slots[1:] != slots[:-1], True])
    enext[last] = -1
    first = np.r_[0, last[:-1] + 1]
    head = np.full(nb, -1, dtype=np.int64)
    head[slots[first]] = first
    state = np.array([0, 0, int(buckets.min()), -1, n, n], dtype=np.int64)
    return head, enode, enext, state


def bucket_run(
    costp: np.ndarray,
    layout: Layout,
    tgt: Target,
    moves: tuple[float, float, int],
    plan: tuple[float, int, float],
    dist: np.ndarray,
    par: np.ndarray,
    closed: np.ndarray,
    queue: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> int:
    """Run ``bucket_search`` to the end (see :func:`bucket_queue`); returns the cells settled.

    ``moves`` is ``(dy, dx, nmoves)``, ``plan`` the bucket plan ``(1 / width, ring size,
    heuristic weight)`` of :func:`bucket_params`; ``dist``, ``par`` and ``closed`` are updated.
    The ring's size is that of ``queue``'s, made by :func:`bucket_queue` from the plan's.
    """
    inv_width, _, hscale = plan
    head, enode, enext, state = queue

    def kernel(en: np.ndarray, ex: np.ndarray, _n: int) -> tuple[int, int]:
        args = (*tgt, *moves, hscale, inv_width, dist, par, closed, head, en, ex, state)
        return K.bucket_search(costp, layout.stride, layout.shift, *args), 0

    resume(kernel, enode, enext, 0)
    return int(state[0])


def _heap_run(
    costp: np.ndarray,
    layout: Layout,
    tgt: Target,
    moves: tuple[float, float, int],
    hscale: float,
    starts: np.ndarray,
    dist: np.ndarray,
    par: np.ndarray,
    closed: np.ndarray,
) -> int:
    """Dijkstra (``hscale`` 0) or A* with the binary heap from ``starts``; returns cells settled."""
    n = len(starts)
    hk = np.full(_queue_cap(n), _start_key(int(starts[0]), layout, tgt, hscale, *moves[:2]))
    hv = np.empty(len(hk), dtype=np.int64)
    hv[:n] = starts
    state = np.zeros(2, dtype=np.int64)

    def kernel(k: np.ndarray, v: np.ndarray, m: int) -> tuple[int, int]:
        args = (*tgt, *moves, hscale, dist, par, closed, k, v, m, state)
        return K.search(costp, layout.stride, layout.shift, *args)  # type: ignore[no-any-return]

    resume(kernel, hk, hv, n)
    return int(state[0])


def _run(
    costp: np.ndarray,
    layout: Layout,
    starts: np.ndarray,
    goals: np.ndarray,
    n_goals: int,
    dy: float,
    dx: float,
    nmoves: int,
    hscale: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Run one search (bucket queue when it applies, else the heap); ``dist, par, expanded``.

    Parameters
    ----------
    costp : ndarray of float32 or float64, shape (Np,)
        Padded flat costs (see :mod:`trailblazer.planning._kernels`).
    layout : Layout
        Their order (:mod:`trailblazer.planning.layout`); the outputs have it too.
    starts, goals : ndarray of int64
        Flat indices of the sources (distance 0) and of the goals (none: settle everything).
    n_goals : int
        Stop once this many goals are settled (0: never).
    dy, dx : float
        Cell size.
    nmoves : {4, 8}
    hscale : float
        A* heuristic weight (one start, one goal), 0 for Dijkstra.

    Returns
    -------
    dist : ndarray of float64, shape (Np,)
        Cost from the nearest start (``inf`` where not reached).
    par : ndarray of uint8, shape (Np,)
        Parent directions (``K.NO_PARENT`` at the starts and unreached cells).
    expanded : int
        Cells settled.
    """
    npad = costp.shape[0]
    dist = filled(npad, np.inf)
    par = filled(npad, K.NO_PARENT, np.uint8)
    closed = K.settled_bits(npad)
    starts = np.unique(starts)
    tgt = target(goals, n_goals, layout)
    if hscale > 0:
        assert len(goals) == 1 and len(starts) == 1
    dist[starts] = 0.0
    moves = (dy, dx, nmoves)
    # Dijkstra uses the bucket queue (measured ~2.5x faster than the heap on random maps). A*
    # keeps the heap: with the full heuristic and ties broken towards larger g it settles
    # little more than the path on flat maps, which a bucketed A* (weaker heuristic) cannot.
    plan = _bucket_plan(costp, dy, dx, nmoves, hscale) if hscale == 0 else None
    if plan is None:
        return dist, par, _heap_run(costp, layout, tgt, moves, hscale, starts, dist, par, closed)
    # all starts go into the bucket of their key (0 for Dijkstra; one start for A*)
    key0 = _start_key(int(starts[0]), layout, tgt, plan[2], dy, dx)
    b0 = np.full(len(starts), int(key0 * plan[0]), dtype=np.int64)
    queue = bucket_queue(b0, starts, plan[1])
    return dist, par, bucket_run(costp, layout, tgt, moves, plan, dist, par, closed, queue)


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
    lo, hi = K.finite_range(costp)
    if not math.isfinite(lo):
        return None
    return bucket_params(lo, hi, dy, dx, nmoves, hscale)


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
    # margin against rounding in the bucket index, and for bucket_search's unchecked relaxation
    # of settled neighbours (its docstring)
    width *= 1.0 - 1e-6
    nb = int(jump / width) + 3
    if nb > _MAX_BUCKETS:
        return None
    return 1.0 / width, nb, h


def _trace_path(par: np.ndarray, layout: Layout, goal_p: int) -> np.ndarray:
    """Grid cells of the path to the flat index ``goal_p`` in parents ``par``, start first."""
    cells = K.trace(par, layout.stride, layout.shift, goal_p, layout.size)
    assert len(cells) > 0, "parent cycle"
    return layout.cells(cells[::-1])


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
    costp, layout = _pad(arr)
    hscale = heuristic_weight(costp, method, dy, dx, nmoves)
    return _padded_path(costp, layout, s, g, dy, dx, nmoves, hscale)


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
    lo, _ = K.finite_range(costp)
    return lo if math.isfinite(lo) else 0.0


def _padded_path(
    costp: np.ndarray,
    layout: Layout,
    s: tuple[int, int],
    g: tuple[int, int],
    dy: float,
    dx: float,
    nmoves: int,
    hscale: float,
) -> GridPath:
    """One search on an already padded cost array (reused across the legs of a route)."""
    sp, gp = (int(i) for i in layout.index([s, g]))
    dist, par, expanded = _run(
        costp, layout, np.array([sp]), np.array([gp]), 1, dy, dx, nmoves, hscale
    )
    if not np.isfinite(dist[gp]):
        raise NoPathError(f"no path from cell {s} to cell {g}: the goal is unreachable")
    cells = _trace_path(par, layout, gp)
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
    costp, layout = _pad(arr)
    checked, gp = _goal_cells(arr, goals, layout)
    sp = int(layout.index(s))
    ug = np.unique(gp)
    dist, par, expanded = _run(costp, layout, np.array([sp]), ug, len(ug), dy, dx, nmoves, 0.0)
    out = []
    for i, g in enumerate(gp):
        if not np.isfinite(dist[g]):
            raise NoPathError(f"no path from cell {s} to goal {i} at cell {checked[i]}")
        cells = _trace_path(par, layout, int(g))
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
    costp, layout = _pad(arr)
    _, gp = _goal_cells(arr, goals, layout)
    dist, _, _ = _run(costp, layout, gp, np.zeros(0, dtype=np.int64), 0, dy, dx, nmoves, 0.0)
    return layout.to_grid(dist)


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


def cost_band(costmap: Raster, band: str | None = None) -> str:
    """The name of a costmap's cost band: ``band``, its only band, or its band ``cost``.

    Raises
    ------
    InputError
        If the raster has several bands, none named ``cost``, and ``band`` is None.
    """
    return cost_band_of(costmap.band_names, band)


def cost_band_of(names: Sequence[str], band: str | None = None) -> str:
    """:func:`cost_band` from a costmap's band names (a file's, before reading its cells).

    Raises
    ------
    InputError
        If there are several bands, none named ``cost``, and ``band`` is None.
    """
    if band is not None:
        return band
    if len(names) == 1:
        return names[0]
    if "cost" in names:
        return "cost"
    raise InputError(
        f"costmap has {len(names)} bands {list(names)} and none named 'cost': name the cost band"
    )


def costmap_array(costmap: Raster, band: str | None = None) -> np.ndarray:
    """The cost band of a costmap as float64, nodata -> ``inf``, checked.

    Raises
    ------
    InputError
        If the raster has several bands and none is named, or has negative costs.
    """
    band = cost_band(costmap, band)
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
    _warn_off_scale(grid)
    dx, dy = grid.cell_size_m
    return dy, dx


def _warn_off_scale(grid: GridSpec) -> None:
    """Log a warning (once per CRS and site) when the costmap's CRS is not true to scale at
    it: lengths and costs are then in the CRS's metres, not the ground's (Web Mercator)."""
    x, y = grid.xy(grid.shape[0] // 2, grid.shape[1] // 2)
    try:
        lon, lat = transform_points([float(x)], [float(y)], grid.crs, "EPSG:4326")
    except (CRSError, InputError):  # a CRS without a way to longitude/latitude: no check
        return
    _warn_once(grid.crs.to_wkt(), round(float(lon[0]), 1), round(float(lat[0]), 1))


@functools.lru_cache(maxsize=64)
def _warn_once(crs_wkt: str, lon: float, lat: float) -> None:
    crs = parse_crs(crs_wkt)
    off = scale_error(crs, lon, lat)
    if off > MAX_SCALE_ERROR:
        log.warning(
            "costmap CRS %r is %.1f %% off true scale here: route lengths and costs are in its "
            "units, not metres on the ground (reproject the costmap, e.g. to its UTM zone)",
            crs.name,
            100 * off,
        )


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
        If a point lies outside the grid's bounds (closed: a point on the far edge is on the
        edge cell); the message names it and where it is.
    """
    pts = point_array(xy).reshape(-1, 2)
    names = point_names(names, len(pts), "point {}", start=0)
    x, y = pts[:, 0], pts[:, 1]
    if crs is not None and parse_crs(crs) != grid.crs:
        x, y = transform_points(x, y, crs, grid.crs)
    r, c, inside = grid.rowcol_closed(x, y)  # a point on the bounds' far edge is on the grid
    if not inside.all():
        i = int(np.flatnonzero(~inside)[0])
        b = grid.bounds
        # 10 significant digits: metres of a UTM northing (7 before the point) to the cm
        at = f"({pts[i, 0]:.10g}, {pts[i, 1]:.10g})"
        if crs is not None and parse_crs(crs) != grid.crs:
            at += f" in {parse_crs(crs).name}, ({x[i]:.10g}, {y[i]:.10g}) in the costmap's CRS"
        raise InputError(
            f"{names[i]} at {at} is outside the costmap (bounds {b[0]:.10g}, {b[1]:.10g}, "
            f"{b[2]:.10g}, {b[3]:.10g} in {grid.crs.name})"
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
