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
"""

from __future__ import annotations

import numba
import numpy as np

# Neighbour offsets (row, col) and step lengths, in a fixed order.
_DR = np.array([-1, -1, -1, 0, 0, 1, 1, 1], dtype=np.int64)
_DC = np.array([-1, 0, 1, -1, 1, -1, 0, 1], dtype=np.int64)
_DIAG = np.array([True, False, True, False, False, True, False, True])

# Sample status codes.
RUNNING = 0
STEADY = 1  # goal selected and its expansion changed nothing: every later step is identical
DEAD = 2  # open set empty: the goal is unreachable


@numba.njit(cache=True, inline="always")
def _less(fa, ia, fb, ib):  # type: ignore[no-untyped-def]
    return fa < fb or (fa == fb and ia < ib)


@numba.njit(cache=True)
def _heap_push(hf, hi, n, f, i):  # type: ignore[no-untyped-def]
    k = n
    hf[k] = f
    hi[k] = i
    while k > 0:
        p = (k - 1) >> 1
        if _less(hf[k], hi[k], hf[p], hi[p]):
            tf = hf[k]
            ti = hi[k]
            hf[k] = hf[p]
            hi[k] = hi[p]
            hf[p] = tf
            hi[p] = ti
            k = p
        else:
            break
    return n + 1


@numba.njit(cache=True)
def _heap_pop(hf, hi, n):  # type: ignore[no-untyped-def]
    n -= 1
    hf[0] = hf[n]
    hi[0] = hi[n]
    k = 0
    while True:
        lft = 2 * k + 1
        if lft >= n:
            break
        c = lft
        r = lft + 1
        if r < n and _less(hf[r], hi[r], hf[lft], hi[lft]):
            c = r
        if _less(hf[c], hi[c], hf[k], hi[k]):
            tf = hf[k]
            ti = hi[k]
            hf[k] = hf[c]
            hi[k] = hi[c]
            hf[c] = tf
            hi[c] = ti
            k = c
        else:
            break
    return n


@numba.njit(cache=True)
def _clean_top(hf, hi, n, is_open, f):  # type: ignore[no-untyped-def]
    """Drop stale heap entries (closed nodes, superseded f) from the top."""
    while n > 0:
        i = hi[0]
        if is_open[i] and f[i] == hf[0]:
            break
        n = _heap_pop(hf, hi, n)
    return n


@numba.njit(cache=True)
def _accumulate(open_list, n_open, f, G, goal, mask_goal, inv_sqrt_w, weight, grad_l):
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
def _init_sample(start, hh_b, b_coef, g, f, is_open, hist, parent, goal, hf, hi, open_list, pos):  # type: ignore[no-untyped-def]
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
    hf[0] = f[start]
    hi[0] = start
    return 1, 1  # heap size, open count


@numba.njit(cache=True)
def _step(
    t,
    H,
    W,
    cost_b,
    hh_b,
    free_b,
    goal,
    a_coef,
    b_coef,
    geometric,
    g,
    f,
    is_open,
    hist,
    parent,
    hf,
    hi,
    nheap,
    open_list,
    pos,
    nopen,
    state,
):
    """One search step of one sample. ``state``: [status, t_first_goal, t_last_reselect].

    Returns (heap size, open count, selected node, selected-the-goal flag).
    """
    nheap = _clean_top(hf, hi, nheap, is_open, f)
    s = hi[0]
    sel_goal = s == goal
    if sel_goal:
        if hist[s]:
            state[2] = t
        else:
            state[1] = t
    else:
        nheap = _heap_pop(hf, hi, nheap)
        is_open[s] = False
        k = pos[s]
        last = open_list[nopen - 1]
        open_list[k] = last
        pos[last] = k
        pos[s] = -1
        nopen -= 1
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
        nheap = _heap_push(hf, hi, nheap, f[w], w)
        updated = True
    if sel_goal and not updated:
        state[0] = STEADY
    elif nopen == 0:
        state[0] = DEAD
    return nheap, nopen, s, sel_goal


@numba.njit(cache=True)
def search_forward(cost, hh, free, starts, goals, a_coef, b_coef, geometric, budget):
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
    g = np.zeros((B, n), np.float32)
    f = np.zeros((B, n), np.float32)
    is_open = np.zeros((B, n), np.bool_)
    hist = np.zeros((B, n), np.bool_)
    parent = np.zeros((B, n), np.int64)
    cap = 8 * n + 2
    hf = np.empty((B, cap), np.float32)
    hi = np.empty((B, cap), np.int64)
    open_list = np.empty((B, n), np.int64)
    pos = np.empty((B, n), np.int64)
    nheap = np.zeros(B, np.int64)
    nopen = np.zeros(B, np.int64)
    states = np.zeros((B, 3), np.int64)
    for b in range(B):
        nh, no = _init_sample(
            starts[b],
            hh2[b],
            b_coef,
            g[b],
            f[b],
            is_open[b],
            hist[b],
            parent[b],
            goals[b],
            hf[b],
            hi[b],
            open_list[b],
            pos[b],
        )
        nheap[b] = nh
        nopen[b] = no
    n_steps = 0
    for t in range(1, budget + 1):
        n_steps = t
        all_done = True
        for b in range(B):
            st = states[b]
            if st[0] == STEADY or st[0] == DEAD:
                continue
            nh, no, _s, sel_goal = _step(
                t,
                H,
                W,
                cost2[b],
                hh2[b],
                free2[b],
                goals[b],
                a_coef,
                b_coef,
                geometric,
                g[b],
                f[b],
                is_open[b],
                hist[b],
                parent[b],
                hf[b],
                hi[b],
                nheap[b],
                open_list[b],
                pos[b],
                nopen[b],
                st,
            )
            nheap[b] = nh
            nopen[b] = no
            if not (sel_goal or st[0] == DEAD):
                all_done = False
        if all_done:
            break
    # Steady samples re-select their goal at every remaining step.
    for b in range(B):
        if states[b, 0] == STEADY and max(states[b, 1], states[b, 2]) < n_steps:
            states[b, 2] = n_steps
    return hist, parent, n_steps, states


@numba.njit(cache=True)
def backtrack(parent, goals, n_steps):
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
    cost,
    hh,
    free,
    starts,
    goals,
    a_coef,
    b_coef,
    geometric,
    n_steps,
    t_last_reselect,
    G,
    inv_sqrt_w,
):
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
    cap = 8 * n + 2
    # serial over samples: the per-sample work is small and numba's thread pool costs more
    # than it saves on the shared 2-core machines this runs on
    for b in range(B):
        g = np.zeros(n, np.float32)
        f = np.zeros(n, np.float32)
        is_open = np.zeros(n, np.bool_)
        hist = np.zeros(n, np.bool_)
        parent = np.zeros(n, np.int64)
        hf = np.empty(cap, np.float32)
        hi = np.empty(cap, np.int64)
        open_list = np.empty(n, np.int64)
        pos = np.empty(n, np.int64)
        st = np.zeros(3, np.int64)
        goal = goals[b]
        tl = t_last_reselect[b]
        grad_l = out[b]
        nheap, nopen = _init_sample(
            starts[b], hh2[b], b_coef, g, f, is_open, hist, parent, goal, hf, hi, open_list, pos
        )
        for t in range(1, n_steps + 1):
            # this step's selection gradient, over the open set before the step
            _accumulate(open_list, nopen, f, G2[b], goal, t <= tl, inv_sqrt_w, 1.0, grad_l)
            nheap, nopen, _s, _sg = _step(
                t,
                H,
                W,
                cost2[b],
                hh2[b],
                free2[b],
                goal,
                a_coef,
                b_coef,
                geometric,
                g,
                f,
                is_open,
                hist,
                parent,
                hf,
                hi,
                nheap,
                open_list,
                pos,
                nopen,
                st,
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
