"""Compiled search kernels of :mod:`trailblazer.planning` (numba, ``cache=True``).

Written by hand because no installed library offers an exact, float64, 8-connected grid search
with the ``length × mean of the two cells`` edge cost at the speed we need (scikit-image's MCP is
several times slower; pyastar2d uses another edge cost and float32).

Layout: every kernel works on a *padded* flat cost array, the ``(H, W)`` costmap surrounded by a
one-cell border of ``inf``. The border removes all bounds checks: a neighbour is ``u + offset``.
Impassable cells hold ``inf`` (NaN is converted before the kernels see it), so a move into one
costs ``inf`` and never improves a distance. Two orders of the padded cells exist
(:class:`trailblazer.planning.layout.Layout`):

* **row-major** (``shift`` 0): ``(H + 2) * (W + 2)`` values, ``stride`` the padded width. Every
  kernel here reads it.
* **tiles** of ``2**shift`` × ``2**shift`` cells, each tile contiguous, tiles row-major
  (``stride`` tiles a row; the cells past the padded grid's edge are ``inf`` too). Only
  :func:`search`, :func:`bucket_search` and :func:`trace` take it: the exact planner's path
  searches. On large grids a search's frontier runs across thousands of rows; row-major, each of
  its cells is on another memory page of each array, so the search waits on address
  translation (TLB misses). In tiles of 64², the same frontier touches a few hundred tiles: a
  corner-to-corner search of 16384² from a COG ran 1.3–1.4× faster (docs/benchmarks.md).
  Inside a tile (all but its edge cells) a neighbour is still ``u + offset``; on a tile's edge
  it is :func:`node_of` of the neighbour's row and column.

Queue: a binary min-heap on two flat arrays (key, node) with lazy deletion (an improved node is
pushed again, stale entries are skipped when popped). :func:`heap_push` and :func:`heap_pop` are
the only heap code, inlined (``inline="always"``) into every kernel here and in
:mod:`._dastar_kernels`. The heap arrays are never reallocated inside a kernel: numba then keeps
their data pointers in registers (reallocating in the loop measured 3× slower). A kernel returns
early with status ``HEAP_FULL`` when fewer than 8 free slots remain; the Python caller doubles the
arrays and calls again, and the search resumes where it stopped.

The inlined helpers that take arrays end in a single block that uses them: numba's
reference-count pruning then drops the incref/decref of their array arguments, which otherwise
run at every push and pop (measured 5-10 % slower). Keep it so when editing them.

numba's on-disk cache (``cache=True``) is keyed on each kernel's own source file only: after
editing the heap or another helper here, also touch :mod:`._dastar_kernels` (or clear its
``__pycache__``), whose cached kernels inline them.

Direction codes ``0..7`` index :data:`DR`/:data:`DC`; codes ``0..3`` are the axis moves. A
4-connected search gives the diagonal moves an infinite step length.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from llvmlite import ir
from numba.core import cgutils
from numba.extending import intrinsic

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]

#: Row and column steps of the 8 moves (axis moves first).
DR = np.array([-1, 1, 0, 0, -1, -1, 1, 1], dtype=np.int64)
DC = np.array([0, 0, -1, 1, -1, 1, -1, 1], dtype=np.int64)
#: "No parent" marker in the parent-direction array.
NO_PARENT = 255
#: Kernel status codes.
DONE = 0
HEAP_FULL = 1
PAUSED = 2  # a search stopped at its expansion budget (resumable)
#: A* tie-break factor on g (see :func:`search`).
TIE = 1.0 - 1e-12


# --------------------------------------------------------------------------- binary heap
@numba.njit(inline="always", cache=True)
def _before(ka: float, va: int, kb: float, vb: int, by_node: bool) -> bool:
    """Heap order: by key; with ``by_node``, equal keys by node (else their order is arbitrary)."""
    return ka < kb or (by_node and ka == kb and va < vb)


@numba.njit(inline="always", cache=True)
def heap_push(
    hk: npt.NDArray[Any], hv: I64, n: int, key: float, node: int, by_node: bool = False
) -> int:
    """Insert ``(key, node)`` into the heap ``hk, hv`` of ``n`` entries (sift-up); return ``n + 1``.

    The arrays must have room for one more entry. ``by_node`` breaks key ties by the smaller
    node (the differentiable A*'s selection rule); without it an entry never rises past an equal
    key. Node values are read only where the order needs them (``by_node=False`` compiles to the
    plain key heap).
    """
    i = n
    while i > 0:
        p = (i - 1) >> 1
        pk = hk[p]
        if not _before(key, node, pk, hv[p], by_node):
            break
        hk[i] = pk
        hv[i] = hv[p]
        i = p
    hk[i] = key
    hv[i] = node
    return n + 1


@numba.njit(inline="always", cache=True)
def heap_pop(hk: npt.NDArray[Any], hv: I64, n: int, by_node: bool = False) -> int:
    """Remove the root of the heap of ``n > 0`` entries (sift-down of the last); return ``n - 1``.

    Read the root (``hk[0]``, ``hv[0]``) before the call. ``by_node`` as in :func:`heap_push`.
    """
    n -= 1
    lk = hk[n]  # when the heap empties, n == 0: the loop stops at once and this is a no-op
    lv = hv[n]
    i = 0
    while True:
        ch = 2 * i + 1
        if ch >= n:
            break
        ck = hk[ch]
        if ch + 1 < n:
            k2 = hk[ch + 1]
            if _before(k2, hv[ch + 1], ck, hv[ch], by_node):
                ch += 1
                ck = k2
        if not _before(ck, hv[ch], lk, lv, by_node):
            break
        hk[i] = ck
        hv[i] = hv[ch]
        i = ch
    hk[i] = lk
    hv[i] = lv
    return n


# --------------------------------------------------------------------------- prefetch
def _prefetch(typingctx: Any, arr: Any, idx: Any) -> Any:
    """``prefetch(arr, idx)``: ask the CPU to fetch ``arr[idx]`` into its caches (LLVM's
    ``prefetch``: read, keep).

    Written by hand: numba exposes no prefetch. :func:`bucket_search` fetches the next cell of
    its bucket while it expands the current one; on large maps, where a bucket's cells lie
    along a frontier across the whole map, that hides part of each cell's cache and TLB miss.
    """
    sig = numba.types.void(arr, idx)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        aty = signature.args[0]
        ary = context.make_array(aty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(  # type: ignore[no-untyped-call]
            context, builder, aty, ary, [args[1]], wraparound=False
        )
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(  # type: ignore[no-untyped-call]
            builder.module, fnty, "llvm.prefetch.p0i8"
        )
        # read (0), high temporal locality (3), data cache (1)
        locality = [ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)]
        builder.call(fn, [builder.bitcast(ptr, i8p), *locality])
        return context.get_dummy_value()

    return sig, codegen


#: ``prefetch(arr, idx)`` in compiled code (:func:`_prefetch`).
prefetch: Any = intrinsic(_prefetch)


# --------------------------------------------------------------------------- bucket ring
@numba.njit(inline="always", cache=True)
def _bucket_insert(
    head: I64, enode: I64, enext: I64, free: int, used: int, slot: int, node: int
) -> tuple[int, int]:
    """Prepend ``node`` to bucket ``slot`` (entry from the free list, else a new one).

    Returns the new ``(free, used)``.
    """
    if free >= 0:
        e = free
        free = enext[free]
    else:
        e = used
        used += 1
    enode[e] = node
    enext[e] = head[slot]
    head[slot] = e
    return free, used


@numba.njit(inline="always", cache=True)
def _bucket_next(head: I64, enext: I64, free: int, b: int, ring: int) -> tuple[int, int, int]:
    """Take the first entry of the lowest non-empty bucket from bucket ``b`` on (the ring
    must hold one): unlink it onto the free list.

    Returns ``(entry, free, bucket)``: the entry (its node stays in ``enode`` until the next
    insertion), the new head of the free list (the entry) and the entry's bucket.
    """
    e = head[b & ring]
    while e < 0:
        b += 1
        e = head[b & ring]
    head[b & ring] = enext[e]
    enext[e] = free
    return e, e, b


# --------------------------------------------------------------------------- moves, goals
@numba.njit(cache=True)
def _moves(step: int, dy: float, dx: float, nmoves: int) -> tuple[I64, F64]:
    """Flat offsets and half step lengths of the 8 moves (``inf`` for diagonals if 4-conn.).

    ``step`` is the flat distance between two rows: the padded width (row-major) or the tile
    side (inside a tile, see :func:`row_step`).
    """
    offs = np.empty(8, dtype=np.int64)
    half = np.empty(8, dtype=np.float64)
    dd = np.sqrt(dx * dx + dy * dy)
    for d in range(8):
        offs[d] = DR[d] * step + DC[d]
        if DR[d] == 0:
            half[d] = 0.5 * dx
        elif DC[d] == 0:
            half[d] = 0.5 * dy
        elif nmoves == 8:
            half[d] = 0.5 * dd
        else:
            half[d] = np.inf
    return offs, half


# --------------------------------------------------------------------------- layout
def _node_of(r: Any, c: Any, stride: int, shift: int) -> Any:
    """Flat index of the padded cell ``(r, c)`` (ints, or numpy arrays from Python).

    Row-major (``shift`` 0, ``stride`` = padded width): ``r * stride + c``. Tiles of
    ``2**shift`` squared (``stride`` = tiles a row): the tile's offset plus the cell's row-major
    index inside it. The one rule of the layout: :data:`node_of` is it compiled,
    :class:`~trailblazer.planning.layout.Layout` calls it on arrays.
    """
    m = (1 << shift) - 1
    return (((r >> shift) * stride + (c >> shift)) << (2 * shift)) + ((r & m) << shift) + (c & m)


node_of = numba.njit(inline="always", cache=True)(_node_of)


def _cell_of(u: Any, stride: int, shift: int) -> tuple[Any, Any]:
    """Padded ``(row, col)`` of the flat index ``u`` (the inverse of :func:`_node_of`; ints, or
    numpy arrays from Python); :data:`cell_of` is it compiled."""
    m = (1 << shift) - 1
    t = u >> (2 * shift)
    tr = t // stride
    return (tr << shift) + ((u >> shift) & m), ((t - tr * stride) << shift) + (u & m)


cell_of = numba.njit(inline="always", cache=True)(_cell_of)


@numba.njit(inline="always", cache=True)
def cell_if_needed(u: int, needed: bool, stride: int, shift: int) -> tuple[int, int]:
    """:func:`cell_of` of ``u`` when ``needed`` (a tile's edge, or A*'s heuristic), else
    ``(0, 0)``: it costs a division, which most expansions can skip."""
    if needed:
        return cell_of(u, stride, shift)  # type: ignore[no-any-return]
    return 0, 0


@numba.njit(inline="always", cache=True)
def row_step(stride: int, shift: int) -> int:
    """Flat distance between a cell and the one below it inside a tile (or a row-major row)."""
    return stride if shift == 0 else 1 << shift


@numba.njit(inline="always", cache=True)
def inside_tile(u: int, shift: int) -> bool:
    """Whether the 8 neighbours of ``u`` are in its tile, a constant offset away (always when
    row-major: the border keeps every expanded cell's neighbours in the array)."""
    if shift == 0:
        return True
    m = (1 << shift) - 1
    lr = (u >> shift) & m
    lc = u & m
    return lr > 0 and lr < m and lc > 0 and lc < m


@numba.njit(inline="always", cache=True)
def via(g: float, half: float, cu: float, cv: float) -> float:
    """Cost ``g`` plus one move: half its step length × the sum of the two cells' costs.

    The edge cost of the graph (step × mean of the two costs), in the order every kernel adds
    it; ``inf`` if either cell is impassable. The costs are summed in float64 whatever their
    storage (a float32 cost array, which large maps use, gives the same sums as its float64
    copy would).
    """
    return g + half * (np.float64(cu) + np.float64(cv))


@numba.njit(inline="always", cache=True)
def octile(dr: int, dc: int, dy: float, dx: float) -> float:
    """Shortest 8-connected length of an offset of ``dr`` rows and ``dc`` columns (>= 0)."""
    dd = np.sqrt(dx * dx + dy * dy)
    if dr < dc:
        return dr * dd + (dc - dr) * dx  # type: ignore[no-any-return]  # numpy scalar maths
    return dc * dd + (dr - dc) * dy  # type: ignore[no-any-return]  # numpy scalar maths


@numba.njit(inline="always", cache=True)
def heuristic(r: int, c: int, gr: int, gc: int, hscale: float, dy: float, dx: float) -> float:
    """A* heuristic of the (padded) cell ``(r, c)``: ``hscale`` × octile distance to the goal."""
    return hscale * octile(abs(r - gr), abs(c - gc), dy, dx)


@numba.njit(inline="always", cache=True)
def _settle_goal(single: bool, flagged: bool, n_goals: int, found: int) -> tuple[int, bool]:
    """Count a settled goal (``single``: the only goal; ``flagged``: one of several).

    Returns ``(goals found, stop the search)``.
    """
    if single:
        return found + 1, True
    if flagged:
        return found + 1, found + 1 >= n_goals
    return found, False


@numba.njit(inline="always", cache=True)
def _count_goal(
    goal_flag: U8, u: int, single_goal: int, n_goals: int, found: int
) -> tuple[int, bool]:
    """Count the node ``u`` just settled if it is a goal (see :func:`search`'s goal arguments).

    Returns ``(goals found, stop the search)``; the rule of :func:`search` and
    :func:`bucket_search` alike.
    """
    single = u == single_goal
    flagged = n_goals > 1 and not single and goal_flag[u] != 0
    return _settle_goal(single, flagged, n_goals, found)


@numba.njit(inline="always", cache=True)
def _relax(
    costp: npt.NDArray[Any], dist: F64, par: U8, v: int, d: int, du: float, half: float, cu: float
) -> float:
    """Lower the distance of ``v`` through the move ``d`` from a node at ``du`` of cost ``cu``.

    Returns the new distance of ``v`` (its parent set to ``d``), or -1.0 when the move does not
    improve it. The one relaxation rule of :func:`search`, :func:`bucket_search` and the
    corridor kernels.
    """
    nd = via(du, half, cu, costp[v])
    if nd < dist[v]:
        dist[v] = nd
        par[v] = d
        return nd  # type: ignore[no-any-return]  # numpy scalar maths
    return -1.0


@numba.njit(inline="always", cache=True)
def is_settled(bits: U8, u: int) -> bool:
    """Whether node ``u`` is settled, in a bit set of one bit a node (:func:`settled_bits`)."""
    return (bits[u >> 3] >> (u & 7)) & 1 != 0  # type: ignore[no-any-return]  # numpy maths


@numba.njit(inline="always", cache=True)
def settle(bits: U8, u: int) -> None:
    """Mark node ``u`` settled in the bit set ``bits``."""
    bits[u >> 3] |= np.uint8(1 << (u & 7))


def settled_bits(n: int) -> U8:
    """An empty settled set for ``n`` nodes: one bit a node (a byte a node is 7 % of a large
    search's memory)."""
    return np.zeros((n + 7) >> 3, dtype=np.uint8)


# --------------------------------------------------------------------------- kernels
@numba.njit(cache=True, nogil=True)
def finite_range(costp: npt.NDArray[Any]) -> tuple[float, float]:
    """Smallest and largest finite value of a cost array (``(inf, -inf)`` if none).

    One pass and no temporary arrays (a boolean mask and a copy of the finite values would
    add 5 bytes a cell at the peak of a large search).
    """
    lo = np.inf
    hi = -np.inf
    for i in range(costp.shape[0]):
        v = np.float64(costp[i])
        if v < lo:
            lo = v
        if v > hi and v < np.inf:
            hi = v
    return lo, hi


@numba.njit(cache=True, nogil=True)
def search(
    costp: F64,
    stride: int,
    shift: int,
    goal_flag: U8,
    single_goal: int,
    n_goals: int,
    gr: int,
    gc: int,
    dy: float,
    dx: float,
    nmoves: int,
    hscale: float,
    dist: F64,
    par: U8,
    closed: U8,
    hk: F64,
    hv: I64,
    n: int,
    state: I64,
) -> tuple[int, int]:
    """Dijkstra / A* over a padded cost array (resumable; see the module docstring).

    Parameters
    ----------
    costp : float32 or float64 (Np,)
        Padded flat costs.
    stride, shift : int
        Their layout (see the module docstring): row-major (``shift`` 0, ``stride`` the padded
        width ``W + 2``) or tiles.
    goal_flag : uint8 (Np,) or (0,)
        1 at goal cells when there are several goals (else an empty array).
    single_goal : int
        Padded index of the only goal, or -1.
    n_goals : int
        Stop once this many goal cells are settled (0: settle everything reachable).
    gr, gc : int
        Padded row/column of the goal for the A* heuristic.
    dy, dx : float
        Cell height and width.
    nmoves : int
        4 or 8.
    hscale : float
        Heuristic weight (minimum cost × a hair under 1); 0 for Dijkstra.
    dist, par : (Np,) float64 / uint8
        Tentative distances (inf) and parent directions (255), in/out.
    closed : uint8 ((Np + 7) // 8,)
        Settled nodes, one bit each (:func:`settled_bits`), in/out.
    hk, hv : float64 / int64 (cap,)
        Heap arrays; ``n`` entries are live.
    state : int64 (2,)
        ``[expanded, goals_found]``, in/out.

    Returns
    -------
    status, n : int
        ``DONE`` or ``HEAP_FULL``, and the heap size to resume with.
    """
    offs, half = _moves(row_step(stride, shift), dy, dx, nmoves)
    cap = hk.shape[0]
    use_h = hscale > 0.0
    expanded = state[0]
    found = state[1]
    status = DONE
    while n > 0:
        if n + 8 > cap:
            status = HEAP_FULL
            break
        u = hv[0]
        n = heap_pop(hk, hv, n)
        if is_settled(closed, u):
            continue
        settle(closed, u)
        expanded += 1
        found, stop = _count_goal(goal_flag, u, single_goal, n_goals, found)
        if stop:
            break
        du = dist[u]
        cu = costp[u]
        inside = inside_tile(u, shift)
        ur, uc = cell_if_needed(u, use_h or not inside, stride, shift)
        for d in range(8):
            v = u + offs[d] if inside else node_of(ur + DR[d], uc + DC[d], stride, shift)
            if is_settled(closed, v):
                continue
            nd = _relax(costp, dist, par, v, d, du, half[d], cu)
            if nd >= 0.0:
                key = nd
                if use_h:
                    # f = g + h, with ties broken towards larger g (the 1e-12 shrink of g):
                    # on flat maps this settles little more than the path itself
                    key = nd * TIE + heuristic(ur + DR[d], uc + DC[d], gr, gc, hscale, dy, dx)
                n = heap_push(hk, hv, n, key, v)
    state[0] = expanded
    state[1] = found
    return status, n


@numba.njit(cache=True)
def trace(par: U8, stride: int, shift: int, goal: int, max_len: int) -> I64:
    """Follow parent directions from ``goal`` back to a source; flat indices, goal first."""
    out = np.empty(max_len, dtype=np.int64)
    k = 0
    u = goal
    while True:
        out[k] = u
        k += 1
        d = par[u]
        if d == NO_PARENT:
            break
        if k >= max_len:
            return out[:0]  # a cycle: cannot happen with non-negative costs
        r, c = cell_of(u, stride, shift)
        u = node_of(r - DR[d], c - DC[d], stride, shift)
    return out[:k]


@numba.njit(cache=True)
def relax_seeds(
    costp: F64, wp: int, field: F64, seeds: I64, dy: float, dx: float, nmoves: int, hk: F64, hv: I64
) -> int:
    """Lower ``field`` at ``seeds`` to ``min_v c(u, v) + field[v]``; push lowered seeds.

    Returns the heap size (the heap must hold ``len(seeds)`` entries).
    """
    offs, half = _moves(wp, dy, dx, nmoves)
    n = 0
    for u in seeds:
        cu = costp[u]
        if not cu < np.inf:
            continue
        best = field[u]
        for d in range(8):
            v = u + offs[d]
            cand = via(field[v], half[d], cu, costp[v])
            if cand < best:
                best = cand
        if best < field[u]:
            field[u] = best
            n = heap_push(hk, hv, n, best, u)
    return n


@numba.njit(cache=True)
def relax_field(
    costp: F64,
    wp: int,
    field: F64,
    dy: float,
    dx: float,
    nmoves: int,
    hk: F64,
    hv: I64,
    n: int,
    state: I64,
) -> tuple[int, int]:
    """Propagate lowered values of a cost-to-go ``field`` until it is consistent again.

    After costs changed, each edge must satisfy ``field[u] <= c(u, v) + field[v]``. Edges whose
    cost rose still do; edges whose cost fell may not. :func:`relax_seeds` lowers the endpoints of
    changed edges, and this Dijkstra-ordered propagation only ever lowers values, so the result
    is the largest field ``<= the old one`` that is consistent: still a lower bound on the true
    cost-to-go (exact where no cost rose) and a consistent A* heuristic. Resumable like
    :func:`search`; ``state[0]`` counts settled cells.
    """
    offs, half = _moves(wp, dy, dx, nmoves)
    cap = hk.shape[0]
    lowered = state[0]
    status = DONE
    while n > 0:
        if n + 8 > cap:
            status = HEAP_FULL
            break
        k = hk[0]
        u = hv[0]
        n = heap_pop(hk, hv, n)
        if k > field[u]:
            continue
        lowered += 1
        cu = costp[u]
        for d in range(8):
            v = u + offs[d]
            cand = via(k, half[d], cu, costp[v])
            if cand < field[v]:
                field[v] = cand
                n = heap_push(hk, hv, n, cand, v)
    state[0] = lowered
    return status, n


@numba.njit(cache=True)
def astar_field(
    costp: F64,
    wp: int,
    goal: int,
    field: F64,
    dy: float,
    dx: float,
    nmoves: int,
    dist: F64,
    par: U8,
    stamp: npt.NDArray[np.int32],
    gen: int,
    hk: F64,
    hv: I64,
    n: int,
    state: I64,
) -> tuple[int, int]:
    """A* towards ``goal`` with a consistent heuristic ``field`` (a lower-bound cost-to-go).

    ``dist``, ``par`` and ``stamp`` are persistent work arrays: a cell's ``dist``/``par`` are
    valid only where ``stamp`` is ``2 * gen`` (open) or ``2 * gen + 1`` (settled), so nothing of
    size ``O(cells)`` is reset between calls. The caller pushes the start. Resumable like
    :func:`search`; ``state = [expanded, reached_goal, budget]``: with ``expanded >= budget``
    it returns :data:`PAUSED` before settling another cell (raise the budget and call again).
    """
    offs, half = _moves(wp, dy, dx, nmoves)
    cap = hk.shape[0]
    open_tag = 2 * gen
    closed_tag = 2 * gen + 1
    expanded = state[0]
    status = DONE
    budget = state[2]
    while n > 0:
        if n + 8 > cap:
            status = HEAP_FULL
            break
        if expanded >= budget:
            status = PAUSED
            break
        u = hv[0]
        n = heap_pop(hk, hv, n)
        if stamp[u] == closed_tag:
            continue
        stamp[u] = closed_tag
        expanded += 1
        if u == goal:
            state[1] = 1
            break
        du = dist[u]
        cu = costp[u]
        for d in range(8):
            v = u + offs[d]
            sv = stamp[v]
            if sv == closed_tag:
                continue
            hval = field[v]
            if not hval < np.inf:
                continue
            nd = via(du, half[d], cu, costp[v])
            if not nd < np.inf:
                continue
            if sv != open_tag or nd < dist[v]:
                dist[v] = nd
                par[v] = d
                stamp[v] = open_tag
                n = heap_push(hk, hv, n, nd + hval, v)
    state[0] = expanded
    return status, n


@numba.njit(cache=True, nogil=True)
def bucket_search(
    costp: F64,
    stride: int,
    shift: int,
    goal_flag: U8,
    single_goal: int,
    n_goals: int,
    gr: int,
    gc: int,
    dy: float,
    dx: float,
    nmoves: int,
    hscale: float,
    inv_width: float,
    dist: F64,
    par: U8,
    closed: U8,
    head: I64,
    enode: I64,
    enext: I64,
    state: I64,
) -> int:
    """Exact Dijkstra / A* with a ring of buckets instead of a heap (Dinitz's rule).

    Keys (``g``, or ``g + h`` for A*) are grouped in buckets of width ``1 / inv_width``. When the
    width is at most the smallest (reduced) edge cost, every node in the lowest non-empty bucket
    already has its final distance: any better path would arrive through another node of the
    same bucket plus an edge at least one bucket wide. So a bucket's nodes are settled in any
    order (LIFO here), with O(1) queue operations. For A* the heuristic must be scaled so that
    reduced edge costs ``c(u, v) + h(v) - h(u)`` stay at least one bucket wide (the caller uses
    ``h = 0.99 × octile × min cost`` and a width of ``0.01 × the minimum edge cost``).

    Buckets are singly linked lists in an entry pool (``enode``/``enext``) with a free list;
    ``head`` (``nb``,) holds the list heads of the ring; ``nb`` is a power of two
    (:func:`trailblazer.planning.search.bucket_queue`), so a key's
    slot is a mask, not a division (the ring's modulo, twice a settled cell, cost a quarter of
    the search: 1.3× faster at 4096²). ``state`` is
    ``[expanded, goals_found, bucket, free_head, used, live]``; resumable like :func:`search`
    when the pool runs low (status ``HEAP_FULL``). The other arguments are :func:`search`'s.

    The next cell of the bucket is prefetched while one is expanded (1.1-1.3× at 16384², where
    a bucket's cells lie along a frontier across the whole map). Neighbours are relaxed
    without asking whether they are settled (another 1.15× at 4096²): a settled
    ``v`` has a key below the next bucket's floor, and one move from ``u`` (in this bucket or a
    later one) adds at least a bucket's width, so ``dist[v]`` never improves. The width's
    margin (``1 - 1e-6``, :func:`trailblazer.planning.search.bucket_params`) exceeds float64
    rounding for keys up to about 10⁹ bucket widths.
    """
    offs, half = _moves(row_step(stride, shift), dy, dx, nmoves)
    cap = enode.shape[0]
    ring = head.shape[0] - 1  # a power of two, less one: the slot mask
    use_h = hscale > 0.0
    expanded = state[0]
    found = state[1]
    b = state[2]
    free = state[3]
    used = state[4]
    live = state[5]
    status = DONE
    while live > 0:
        if live + 8 > cap:
            status = HEAP_FULL
            break
        e, free, b = _bucket_next(head, enext, free, b, ring)
        live -= 1
        u = enode[e]
        nx = head[b & ring]  # the bucket's next cell (this one's moves go to later buckets)
        if nx >= 0:
            prefetch(dist, enode[nx])
            prefetch(costp, enode[nx])
        if is_settled(closed, u):
            continue
        du = dist[u]
        inside = inside_tile(u, shift)
        ur, uc = cell_if_needed(u, use_h or not inside, stride, shift)
        key = du
        if use_h:
            key = du + heuristic(ur, uc, gr, gc, hscale, dy, dx)
        if np.int64(key * inv_width) != b:
            continue  # stale: the node's current entry sits in a later bucket
        settle(closed, u)
        expanded += 1
        found, stop = _count_goal(goal_flag, u, single_goal, n_goals, found)
        if stop:
            break
        cu = costp[u]
        for d in range(8):
            v = u + offs[d] if inside else node_of(ur + DR[d], uc + DC[d], stride, shift)
            nd = _relax(costp, dist, par, v, d, du, half[d], cu)  # never a settled v (above)
            if nd >= 0.0:
                kv = nd
                if use_h:
                    kv = nd + heuristic(ur + DR[d], uc + DC[d], gr, gc, hscale, dy, dx)
                to = int(np.int64(kv * inv_width) & ring)
                free, used = _bucket_insert(head, enode, enext, free, used, to, v)
                live += 1
    state[0] = expanded
    state[1] = found
    state[2] = b
    state[3] = free
    state[4] = used
    state[5] = live
    return status


# --------------------------------------------------------------------------- corridor search
@numba.njit(inline="always", cache=True)
def corridor_index(r: int, c: int, h: int, lo: I64, hi: I64, start: I64) -> int:
    """Compact index of cell ``(r, c)`` in a corridor (row ``r`` holds ``lo[r]..hi[r]``), or -1."""
    if r < 0 or r >= h or c < lo[r] or c > hi[r]:
        return -1
    return start[r] + c - lo[r]  # type: ignore[no-any-return]  # numpy int maths


@numba.njit(inline="always", cache=True)
def _corridor_rows(
    ur: int, h: int, lo: I64, hi: I64, start: I64, rlo: I64, rhi: I64, rbase: I64
) -> None:
    """Spans and compact bases (index = base + col) of the rows above, at and below row ``ur``
    (an empty span outside the grid), into ``rlo``, ``rhi`` and ``rbase`` (3,)."""
    for k in range(3):
        rr = ur - 1 + k
        inside = rr >= 0 and rr < h
        rlo[k] = lo[rr] if inside else 1
        rhi[k] = hi[rr] if inside else 0
        rbase[k] = start[rr] - lo[rr] if inside else 0


@numba.njit(cache=True, nogil=True)
def corridor_search(
    cost: npt.NDArray[Any],
    lo: I64,
    hi: I64,
    start: I64,
    w: int,
    source: int,
    goal: int,
    dy: float,
    dx: float,
    nmoves: int,
    hscale: float,
    dist: F64,
    par: U8,
    closed: U8,
    hk: F64,
    hv: I64,
    n: int,
    state: I64,
) -> tuple[int, int]:
    """A* (``hscale`` > 0) or Dijkstra from ``source`` to ``goal`` inside a corridor of rows.

    The corridor stores row ``r``'s cells ``lo[r]..hi[r]`` (none when ``hi[r] < lo[r]``) at
    compact indices ``start[r] ..``; cells outside it do not exist (the search never leaves
    it). The graph, edge costs, heuristic and tie-breaking are those of :func:`search`, so a
    corridor holding the whole grid gives :func:`search`'s path and cost. The heap holds the
    grid index ``r * w + c`` of each entry; ``dist``, ``par`` and ``closed`` are compact.
    Resumable like :func:`search` (status ``HEAP_FULL``); ``state`` is ``[expanded, found]``.
    """
    h = lo.shape[0]
    half = _moves(1, dy, dx, nmoves)[1]  # (its flat offsets do not apply to a corridor)
    gr = goal // w
    gc = goal - gr * w
    cap = hk.shape[0]
    expanded = state[0]
    status = DONE
    # spans and compact bases (index = base + col) of the rows above, at and below a cell
    rlo = np.empty(3, dtype=np.int64)
    rhi = np.empty(3, dtype=np.int64)
    rbase = np.empty(3, dtype=np.int64)
    while n > 0:
        if n + 8 > cap:
            status = HEAP_FULL
            break
        g = hv[0]
        n = heap_pop(hk, hv, n)
        ur = g // w
        uc = g - ur * w
        u = corridor_index(ur, uc, h, lo, hi, start)
        if is_settled(closed, u):
            continue
        settle(closed, u)
        expanded += 1
        if g == goal:
            state[1] = 1
            break
        _corridor_rows(ur, h, lo, hi, start, rlo, rhi, rbase)
        du = dist[u]
        cu = cost[u]
        for d in range(8):
            k = DR[d] + 1
            vr = ur + DR[d]
            vc = uc + DC[d]
            if vc < rlo[k] or vc > rhi[k]:
                continue
            v = rbase[k] + vc
            if is_settled(closed, v):
                continue
            nd = _relax(cost, dist, par, v, d, du, half[d], cu)
            if nd >= 0.0:
                key = nd
                if hscale > 0.0:
                    key = nd * TIE + heuristic(vr, vc, gr, gc, hscale, dy, dx)
                n = heap_push(hk, hv, n, key, vr * w + vc)
    state[0] = expanded
    return status, n


@numba.njit(cache=True, nogil=True)
def corridor_bucket_search(
    cost: npt.NDArray[Any],
    lo: I64,
    hi: I64,
    start: I64,
    goal: int,
    dy: float,
    dx: float,
    nmoves: int,
    inv_width: float,
    dist: F64,
    par: U8,
    closed: U8,
    head: I64,
    enode: I64,
    enext: I64,
    state: I64,
) -> int:
    """Dijkstra to ``goal`` inside a corridor, with :func:`bucket_search`'s ring of buckets.

    The corridor, graph and edge costs are :func:`corridor_search`'s; the queue, its rule
    (buckets of ``1 / inv_width`` at most the smallest edge cost, settled in any order) and
    ``state`` are :func:`bucket_search`'s, and so are the order of the settled cells and the
    path: a corridor holding the whole grid gives :func:`bucket_search`'s. Entries and
    ``goal`` hold a cell as ``r << 32 | c`` (a shift and a mask to unpack, where ``r * w + c``
    took a division every expansion); ``dist``, ``par`` and ``closed`` are compact. Resumable
    (status ``HEAP_FULL``).
    """
    h = lo.shape[0]
    half = _moves(1, dy, dx, nmoves)[1]  # (its flat offsets do not apply to a corridor)
    cap = enode.shape[0]
    ring = head.shape[0] - 1  # a power of two, less one: the slot mask
    expanded, found, b, free, used, live = (
        state[0],
        state[1],
        state[2],
        state[3],
        state[4],
        state[5],
    )
    status = DONE
    rlo = np.empty(3, dtype=np.int64)
    rhi = np.empty(3, dtype=np.int64)
    rbase = np.empty(3, dtype=np.int64)
    while live > 0:
        if live + 8 > cap:
            status = HEAP_FULL
            break
        e, free, b = _bucket_next(head, enext, free, b, ring)
        live -= 1
        g = enode[e]
        ur = g >> 32
        uc = g & 0xFFFFFFFF
        u = corridor_index(ur, uc, h, lo, hi, start)
        if is_settled(closed, u):
            continue
        settle(closed, u)
        expanded += 1
        if g == goal:
            found = 1
            break
        _corridor_rows(ur, h, lo, hi, start, rlo, rhi, rbase)
        du = dist[u]
        cu = cost[u]
        for d in range(8):
            k = DR[d] + 1
            vc = uc + DC[d]
            if vc < rlo[k] or vc > rhi[k]:
                continue
            nd = _relax(cost, dist, par, rbase[k] + vc, d, du, half[d], cu)  # as bucket_search
            if nd >= 0.0:
                to = int(np.int64(nd * inv_width) & ring)
                free, used = _bucket_insert(
                    head, enode, enext, free, used, to, g + (DR[d] << 32) + DC[d]
                )
                live += 1
    state[0], state[1], state[2], state[3], state[4], state[5] = (
        expanded,
        found,
        b,
        free,
        used,
        live,
    )
    return status


@numba.njit(cache=True)
def corridor_trace(par: U8, lo: I64, hi: I64, start: I64, w: int, goal: int) -> I64:
    """Grid cells ``(row, col)`` from ``goal`` back to the source, goal first (see above)."""
    h = lo.shape[0]
    out = np.empty((par.shape[0], 2), dtype=np.int64)
    r = goal // w
    c = goal - r * w
    k = 0
    while True:
        out[k, 0] = r
        out[k, 1] = c
        k += 1
        d = par[corridor_index(r, c, h, lo, hi, start)]
        if d == NO_PARENT:
            break
        if k >= par.shape[0]:
            return out[:0]  # a cycle: cannot happen with non-negative costs
        r -= DR[d]
        c -= DC[d]
    return out[:k]
