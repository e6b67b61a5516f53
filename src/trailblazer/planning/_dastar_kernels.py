"""numba kernels of the sparse differentiable A* (see :mod:`trailblazer.planning.differentiable`).

The dense formulation of Neural A* (Yonetani et al., ICML 2021) updates whole-map tensors at
every search step. These kernels run the same search with a binary heap, one sample at a
time, and replay it in the backward pass to accumulate the gradient of the straight-through
softmax selection over the open set, touching only the open set at each step.

Written by hand because no library offers a batched A* whose steps follow the dense
formulation's rules exactly (selection by (f, flat index), the goal kept open after it is
reached, lock-step termination over the batch) and can be replayed for a custom backward.

All search arithmetic is float32, in the same order as the dense torch formulation, so that
selections, g values and parents are bit-identical to it. Gradient sums are float64.

The open set's heap is :func:`trailblazer.planning._kernels.heap_push` / ``heap_pop`` with ties
broken by the flat index (``by_node=True``). numba caches these kernels keyed on this file only:
after editing the heap in :mod:`._kernels`, touch this file (or clear its ``__pycache__``).

Per-sample state travels as two tuples: the inputs ``(cost, hh, free)`` of one sample and its
work arrays ``(g, f, is_open, hist, parent, hf, hi, open_list, pos)`` (:data:`Work`).
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from trailblazer.planning._kernels import heap_pop, heap_push

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B1 = npt.NDArray[np.bool_]
#: One sample's inputs: costs, ``heuristic + cost`` and free cells (flat).
Inputs = tuple[F32, F32, B1]
#: One sample's work arrays: g, f, is_open, hist, parent, heap keys, heap nodes, open list and
#: each node's position in it.
Work = tuple[F32, F32, B1, B1, I64, F32, I64, I64, I64]
#: The same for a batch: one row per sample.
Work2 = Work

# Neighbour offsets (row, col) and step lengths, in a fixed order.
_DR = np.array([-1, -1, -1, 0, 0, 1, 1, 1], dtype=np.int64)
_DC = np.array([-1, 0, 1, -1, 1, -1, 0, 1], dtype=np.int64)
_DIAG = np.array([True, False, True, False, False, True, False, True])

# Sample status codes.
RUNNING = 0
STEADY = 1  # goal selected and its expansion changed nothing: every later step is identical
DEAD = 2  # open set empty: the goal is unreachable


@numba.njit(cache=True)
def _clean_top(hf: F32, hi: I64, n: int, is_open: B1, f: F32) -> int:
    """Drop stale heap entries (closed nodes, superseded f) from the top."""
    while n > 0:
        i = hi[0]
        if is_open[i] and f[i] == hf[0]:
            break
        n = heap_pop(hf, hi, n, True)
    return n


@numba.njit(cache=True)
def _accumulate(
    open_list: I64,
    n_open: int,
    f: F32,
    G: F32,
    goal: int,
    mask_goal: bool,
    inv_sqrt_w: float,
    weight: float,
    grad_l: F64,
) -> None:
    """Add ``weight`` times one step's softmax-selection gradient to ``grad_l`` (d/dlogit).

    For logits l = -f/sqrt(W) over the open set, y = softmax(l) and upstream gradient a,
    d(sum a*y)/dl_u = y_u (a_u - sum_v a_v y_v).
    """
    m = -np.inf
    for k in range(n_open):
        lv = -np.float64(f[open_list[k]]) * inv_sqrt_w
        if lv > m:
            m = lv
    z = 0.0
    za = 0.0
    for k in range(n_open):
        u = open_list[k]
        e = np.exp(-np.float64(f[u]) * inv_sqrt_w - m)
        a = 0.0 if (mask_goal and u == goal) else np.float64(G[u])
        z += e
        za += a * e
    abar = za / z
    for k in range(n_open):
        u = open_list[k]
        e = np.exp(-np.float64(f[u]) * inv_sqrt_w - m)
        a = 0.0 if (mask_goal and u == goal) else np.float64(G[u])
        grad_l[u] += weight * (e / z) * (a - abar)


@numba.njit(cache=True)
def _work(B: int, n: int) -> Work2:
    """Work arrays of ``B`` samples on ``n`` cells (heap room for every push of a search)."""
    cap = 8 * n + 2
    return (
        np.zeros((B, n), np.float32),
        np.zeros((B, n), np.float32),
        np.zeros((B, n), np.bool_),
        np.zeros((B, n), np.bool_),
        np.zeros((B, n), np.int64),
        np.empty((B, cap), np.float32),
        np.empty((B, cap), np.int64),
        np.empty((B, n), np.int64),
        np.empty((B, n), np.int64),
    )


@numba.njit(inline="always", cache=True)
def _sample(ws: Work2, b: int) -> Work:
    """The work arrays of sample ``b`` (views)."""
    g, f, is_open, hist, parent, hf, hi, open_list, pos = ws
    return (g[b], f[b], is_open[b], hist[b], parent[b], hf[b], hi[b], open_list[b], pos[b])


@numba.njit(cache=True)
def _init_sample(start: int, hh_b: F32, b_coef: np.float32, goal: int, ws: Work) -> tuple[int, int]:
    """Reset ``ws`` and open the start; returns (heap size, open count)."""
    g, f, is_open, hist, parent, hf, hi, open_list, pos = ws
    n = g.shape[0]
    for i in range(n):
        g[i] = np.float32(0.0)
        is_open[i] = False
        hist[i] = False
        parent[i] = goal
        pos[i] = -1
    is_open[start] = True
    # f of the start with g = 0: a * 0 + b * h, evaluated as the dense formulation does.
    f[start] = np.float32(0.0) + b_coef * hh_b[start]
    open_list[0] = start
    pos[start] = 0
    return heap_push(hf, hi, 0, f[start], start, True), 1


@numba.njit(cache=True)
def _close(s: int, is_open: B1, open_list: I64, pos: I64, nopen: int) -> int:
    """Remove ``s`` from the open list (swap with the last); returns the open count."""
    is_open[s] = False
    k = pos[s]
    last = open_list[nopen - 1]
    open_list[k] = last
    pos[last] = k
    pos[s] = -1
    return nopen - 1


@numba.njit(cache=True)
def _step(
    t: int,
    H: int,
    W: int,
    inp: Inputs,
    goal: int,
    a_coef: np.float32,
    b_coef: np.float32,
    geometric: bool,
    ws: Work,
    nheap: int,
    nopen: int,
    state: I64,
) -> tuple[int, int, int, bool]:
    """One search step of one sample. ``state``: [status, t_first_goal, t_last_reselect].

    Returns (heap size, open count, selected node, selected-the-goal flag).
    """
    cost_b, hh_b, free_b = inp
    g, f, is_open, hist, parent, hf, hi, open_list, pos = ws
    nheap = _clean_top(hf, hi, nheap, is_open, f)
    s = hi[0]
    sel_goal = s == goal
    if sel_goal:
        if hist[s]:
            state[2] = t
        else:
            state[1] = t
    else:
        nheap = heap_pop(hf, hi, nheap, True)
        nopen = _close(s, is_open, open_list, pos, nopen)
    hist[s] = True
    r0 = s // W
    c0 = s - r0 * W
    gs = g[s]
    cs = cost_b[s]
    g2_pub = gs + cs
    half = np.float32(0.5)
    sq2 = np.float32(np.sqrt(2.0))
    updated = False
    for d in range(8):
        r = r0 + _DR[d]
        c = c0 + _DC[d]
        if r < 0 or r >= H or c < 0 or c >= W:
            continue
        w = r * W + c
        if not free_b[w]:
            continue
        if geometric:
            step_len = sq2 if _DIAG[d] else np.float32(1.0)
            g2 = gs + step_len * (half * (cs + cost_b[w]))
        else:
            g2 = g2_pub
        if is_open[w]:
            if not g[w] > g2:
                continue
        elif hist[w]:
            continue
        g[w] = g2
        f[w] = a_coef * g2 + b_coef * hh_b[w]
        parent[w] = s
        if not is_open[w]:
            is_open[w] = True
            open_list[nopen] = w
            pos[w] = nopen
            nopen += 1
        nheap = heap_push(hf, hi, nheap, f[w], w, True)
        updated = True
    if sel_goal and not updated:
        state[0] = STEADY
    elif nopen == 0:
        state[0] = DEAD
    return nheap, nopen, s, sel_goal


@numba.njit(cache=True)
def search_forward(
    cost: F32,
    hh: F32,
    free: B1,
    starts: I64,
    goals: I64,
    a_coef: np.float32,
    b_coef: np.float32,
    geometric: bool,
    budget: int,
) -> tuple[B1, I64, int, I64]:
    """Run the batched search in lock-step, as the dense formulation does.

    Parameters
    ----------
    cost, hh : float32 (B, H, W)
        Costs and ``heuristic + cost`` (the dense formulation's h).
    free : bool (B, H, W)
    starts, goals : int64 (B,)
        Flat indices.
    a_coef, b_coef : float32
        ``g_ratio`` and ``1 - g_ratio``.
    geometric : bool
    budget : int
        Maximum number of steps.

    Returns
    -------
    hist : bool (B, H*W)
    parent : int64 (B, H*W)
    n_steps : int
        Number of lock-step iterations run.
    states : int64 (B, 3)
        [status, first goal step, last goal re-selection step] (steps are 1-based, 0 = never).
    """
    B, H, W = cost.shape
    n = H * W
    cost2 = cost.reshape(B, n)
    hh2 = hh.reshape(B, n)
    free2 = free.reshape(B, n)
    works = _work(B, n)
    nheap = np.zeros(B, np.int64)
    nopen = np.zeros(B, np.int64)
    states = np.zeros((B, 3), np.int64)
    for b in range(B):
        nheap[b], nopen[b] = _init_sample(starts[b], hh2[b], b_coef, goals[b], _sample(works, b))
    n_steps = 0
    for t in range(1, budget + 1):
        n_steps = t
        all_done = True
        for b in range(B):
            st = states[b]
            if st[0] == STEADY or st[0] == DEAD:
                continue
            inp = (cost2[b], hh2[b], free2[b])
            ws = _sample(works, b)
            nh, no, _s, sel_goal = _step(
                t, H, W, inp, goals[b], a_coef, b_coef, geometric, ws, nheap[b], nopen[b], st
            )
            nheap[b] = nh
            nopen[b] = no
            if not (sel_goal or st[0] == DEAD):
                all_done = False
        if all_done:
            break
    hist, parent = works[3], works[4]
    # Steady samples re-select their goal at every remaining step.
    for b in range(B):
        if states[b, 0] == STEADY and max(states[b, 1], states[b, 2]) < n_steps:
            states[b, 2] = n_steps
    return hist, parent, n_steps, states


@numba.njit(cache=True)
def backtrack(parent: I64, goals: I64, n_steps: int) -> B1:
    """Path maps as the dense formulation builds them: from the goal, follow parents
    ``n_steps - 1`` times (parents start as the goal index, so the walk idles at the end).
    """
    B, n = parent.shape
    paths = np.zeros((B, n), np.bool_)
    for b in range(B):
        gl = goals[b]
        paths[b, gl] = True
        loc = parent[b, gl]
        for _ in range(n_steps - 1):
            paths[b, loc] = True
            loc = parent[b, loc]
    return paths


@numba.njit(cache=True)
def search_backward(
    cost: F32,
    hh: F32,
    free: B1,
    starts: I64,
    goals: I64,
    a_coef: np.float32,
    b_coef: np.float32,
    geometric: bool,
    n_steps: int,
    t_last_reselect: I64,
    G: F32,
    inv_sqrt_w: float,
) -> F64:
    """Replay each sample's search for ``n_steps`` steps and return d(sum G*hist)/d(logit).

    The logit of a node is -f / sqrt(W). The goal's upstream gradient is masked at every
    step up to its last re-selection (there the dense formulation's clamp(hist + sel, 0, 1)
    sees 2 and passes no gradient).
    """
    B, H, W = cost.shape
    n = H * W
    cost2 = cost.reshape(B, n)
    hh2 = hh.reshape(B, n)
    free2 = free.reshape(B, n)
    G2 = G.reshape(B, n)
    out = np.zeros((B, n), np.float64)
    # serial over samples: the per-sample work is small and numba's thread pool costs more
    # than it saves on the shared 2-core machines this runs on
    for b in range(B):
        ws = _sample(_work(1, n), 0)
        f, open_list = ws[1], ws[7]
        st = np.zeros(3, np.int64)
        goal = goals[b]
        tl = t_last_reselect[b]
        grad_l = out[b]
        inp = (cost2[b], hh2[b], free2[b])
        nheap, nopen = _init_sample(starts[b], hh2[b], b_coef, goal, ws)
        for t in range(1, n_steps + 1):
            # this step's selection gradient, over the open set before the step
            _accumulate(open_list, nopen, f, G2[b], goal, t <= tl, inv_sqrt_w, 1.0, grad_l)
            nheap, nopen, _s, _sg = _step(
                t, H, W, inp, goal, a_coef, b_coef, geometric, ws, nheap, nopen, st
            )
            if st[0] == STEADY:
                rest = n_steps - t
                if rest > 0:
                    # identical open set at every remaining step; the goal is re-selected
                    # at each of them, so its gradient stays masked
                    _accumulate(
                        open_list, nopen, f, G2[b], goal, True, inv_sqrt_w, np.float64(rest), grad_l
                    )
                break
            if st[0] == DEAD:
                break
    return out
