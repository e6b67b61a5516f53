"""Compiled search kernels of :mod:`trailblazer.planning` (numba, ``cache=True``).

Written by hand because no installed library offers an exact, float64, 8-connected grid search
with the ``length × mean of the two cells`` edge cost at the speed we need: scikit-image's MCP is
~10× slower and pyastar2d uses a different edge cost.

All kernels work on a *padded* flat cost array: the ``(H, W)`` costmap surrounded by a one-cell
border of ``inf`` (impassable), stored row-major as ``(H + 2) * (W + 2)`` float64 values. The
border removes every bounds check from the inner loop: a neighbour index is ``u + offset``.
Impassable cells hold ``inf`` (NaN is converted before the kernels see it).

The priority queue is a binary min-heap on two flat arrays (key, node) with lazy deletion: a node
whose distance improves is pushed again and stale entries are skipped when popped.

Direction codes ``0..7`` index :data:`DR`/:data:`DC`; the first four are the axis moves, so a
4-connected search uses codes ``0..3`` only.
"""

from __future__ import annotations

import numba
import numpy as np

#: Row and column steps of the 8 moves (axis moves first).
DR = np.array([-1, 1, 0, 0, -1, -1, 1, 1], dtype=np.int64)
DC = np.array([0, 0, -1, 1, -1, 1, -1, 1], dtype=np.int64)
#: "No parent" marker in the parent-direction array.
NO_PARENT = np.uint8(255)


@numba.njit(cache=True, inline="always")
def _push(hk, hv, n, key, node):  # type: ignore[no-untyped-def]
    """Sift-up insertion; returns the (possibly reallocated) arrays and the new size."""
    if n == hk.shape[0]:
        nk = np.empty(2 * n, dtype=hk.dtype)
        nv = np.empty(2 * n, dtype=hv.dtype)
        nk[:n] = hk
        nv[:n] = hv
        hk = nk
        hv = nv
    i = n
    while i > 0:
        p = (i - 1) >> 1
        pk = hk[p]
        if pk <= key:
            break
        hk[i] = pk
        hv[i] = hv[p]
        i = p
    hk[i] = key
    hv[i] = node
    return hk, hv, n + 1


@numba.njit(cache=True, inline="always")
def _pop(hk, hv, n):  # type: ignore[no-untyped-def]
    """Remove the root; the caller read ``hk[0], hv[0]`` before. Returns the new size."""
    n -= 1
    if n == 0:
        return 0
    key = hk[n]
    node = hv[n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        ck = hk[c]
        c2 = c + 1
        if c2 < n:
            k2 = hk[c2]
            if k2 < ck:
                c = c2
                ck = k2
        if ck >= key:
            break
        hk[i] = ck
        hv[i] = hv[c]
        i = c
    hk[i] = key
    hv[i] = node
    return n


@numba.njit(cache=True, inline="always")
def _octile(dr, dc, dy, dx, dd):  # type: ignore[no-untyped-def]
    """Shortest 8-connected length of a ``dr × dc`` cell offset (absolute values)."""
    if dr < dc:
        return dr * dd + (dc - dr) * dx
    return dc * dd + (dr - dc) * dy


@numba.njit(cache=True)
def search(costp, wp, starts, goals, n_goals_needed, dy, dx, nmoves, hscale,
           dist, par):  # type: ignore[no-untyped-def]
    """Dijkstra / A* from ``starts`` on a padded cost array.

    Parameters
    ----------
    costp : float64 (Np,)
        Padded flat costs (``inf`` border).
    wp : int
        Padded width ``W + 2``.
    starts : int64 (S,)
        Padded flat indices of the sources (distance 0).
    goals : int64 (G,)
        Padded flat indices of the targets; the search stops once ``n_goals_needed`` of them are
        settled (``G == 0``: settle everything reachable).
    dy, dx : float
        Cell height and width (length units).
    nmoves : int
        4 or 8.
    hscale : float
        A* heuristic weight (the minimum passable cost times a hair under 1); 0 for Dijkstra.
        Used only with exactly one goal.
    dist : float64 (Np,)
        Output distances, filled with ``inf`` by the caller.
    par : uint8 (Np,)
        Output parent directions (move code into the node), filled with 255 by the caller.

    Returns
    -------
    expanded : int
        Nodes settled.
    """
    dd = np.sqrt(dx * dx + dy * dy)
    offs = np.empty(8, dtype=np.int64)
    steps = np.empty(8, dtype=np.float64)
    for d in range(8):
        offs[d] = DR[d] * wp + DC[d]
        if DR[d] == 0:
            steps[d] = 0.5 * dx
        elif DC[d] == 0:
            steps[d] = 0.5 * dy
        else:
            steps[d] = 0.5 * dd
    closed = np.zeros(costp.shape[0], dtype=np.uint8)
    is_goal = np.zeros(0, dtype=np.uint8)
    ng = goals.shape[0]
    single = -1
    if ng == 1:
        single = goals[0]
    elif ng > 1:
        is_goal = np.zeros(costp.shape[0], dtype=np.uint8)
        for g in goals:
            is_goal[g] = 1
    use_h = hscale > 0.0 and ng == 1
    gr = 0
    gc = 0
    if ng >= 1:
        gr = goals[0] // wp
        gc = goals[0] - gr * wp
    cap = 1024
    hk = np.empty(cap, dtype=np.float64)
    hv = np.empty(cap, dtype=np.int64)
    n = 0
    for s in starts:
        if dist[s] > 0.0:
            dist[s] = 0.0
            key = 0.0
            if use_h:
                r = s // wp
                c = s - r * wp
                key = hscale * _octile(abs(r - gr), abs(c - gc), dy, dx, dd)
            hk, hv, n = _push(hk, hv, n, key, s)
    expanded = 0
    found = 0
    while n > 0:
        u = hv[0]
        n = _pop(hk, hv, n)
        if closed[u]:
            continue
        closed[u] = 1
        expanded += 1
        if ng == 1:
            if u == single:
                break
        elif ng > 1:
            if is_goal[u]:
                found += 1
                if found >= n_goals_needed:
                    break
        du = dist[u]
        cu = costp[u]
        if use_h:
            ur = u // wp
            uc = u - ur * wp
            for d in range(nmoves):
                v = u + offs[d]
                if closed[v]:
                    continue
                cv = costp[v]
                if not cv < np.inf:
                    continue
                nd = du + steps[d] * (cu + cv)
                if nd < dist[v]:
                    dist[v] = nd
                    par[v] = d
                    hr = abs(ur + DR[d] - gr)
                    hc = abs(uc + DC[d] - gc)
                    hk, hv, n = _push(hk, hv, n, nd + hscale * _octile(hr, hc, dy, dx, dd), v)
        else:
            for d in range(nmoves):
                v = u + offs[d]
                if closed[v]:
                    continue
                cv = costp[v]
                if not cv < np.inf:
                    continue
                nd = du + steps[d] * (cu + cv)
                if nd < dist[v]:
                    dist[v] = nd
                    par[v] = d
                    hk, hv, n = _push(hk, hv, n, nd, v)
    return expanded


@numba.njit(cache=True)
def trace(par, wp, goal, max_len):  # type: ignore[no-untyped-def]
    """Follow parent directions from ``goal`` back to a source; padded indices, goal first."""
    out = np.empty(max_len, dtype=np.int64)
    k = 0
    u = goal
    while True:
        out[k] = u
        k += 1
        d = par[u]
        if d == 255:
            break
        if k >= max_len:
            return out[:0]  # a cycle: cannot happen with non-negative costs
        u = u - (DR[d] * wp + DC[d])
    return out[:k]


@numba.njit(cache=True)
def relax_field(costp, wp, field, seeds, dy, dx, nmoves):  # type: ignore[no-untyped-def]
    """Lower a cost-to-go ``field`` in place until it is consistent with ``costp`` again.

    After some costs changed, every edge ``(u, v)`` must satisfy
    ``field[u] <= c(u, v) + field[v]``. Edges whose cost rose still do; edges whose cost fell
    may not. Starting from ``seeds`` (the changed cells and their neighbours), this runs a
    Dijkstra-ordered relaxation that only ever lowers values, so the result is the pointwise
    largest field ``<= the old one`` that is consistent: still a lower bound on the true
    cost-to-go, exact wherever no cost rose, and a consistent A* heuristic. Returns the number
    of cells lowered.
    """
    dd = np.sqrt(dx * dx + dy * dy)
    offs = np.empty(8, dtype=np.int64)
    steps = np.empty(8, dtype=np.float64)
    for d in range(8):
        offs[d] = DR[d] * wp + DC[d]
        if DR[d] == 0:
            steps[d] = 0.5 * dx
        elif DC[d] == 0:
            steps[d] = 0.5 * dy
        else:
            steps[d] = 0.5 * dd
    hk = np.empty(1024, dtype=np.float64)
    hv = np.empty(1024, dtype=np.int64)
    n = 0
    for u in seeds:
        cu = costp[u]
        if not cu < np.inf:
            continue
        best = field[u]
        for d in range(nmoves):
            v = u + offs[d]
            cv = costp[v]
            if not cv < np.inf:
                continue
            cand = field[v] + steps[d] * (cu + cv)
            if cand < best:
                best = cand
        if best < field[u]:
            field[u] = best
            hk, hv, n = _push(hk, hv, n, best, u)
    lowered = 0
    while n > 0:
        k = hk[0]
        u = hv[0]
        n = _pop(hk, hv, n)
        if k > field[u]:
            continue
        lowered += 1
        cu = costp[u]
        for d in range(nmoves):
            v = u + offs[d]
            cv = costp[v]
            if not cv < np.inf:
                continue
            cand = k + steps[d] * (cu + cv)
            if cand < field[v]:
                field[v] = cand
                hk, hv, n = _push(hk, hv, n, cand, v)
    return lowered


@numba.njit(cache=True)
def astar_field(costp, wp, start, goal, field, dy, dx, nmoves, dist, par, stamp,
                gen):  # type: ignore[no-untyped-def]
    """A* from ``start`` to ``goal`` with a consistent heuristic ``field`` (e.g. cost-to-go).

    ``dist``, ``par`` and ``stamp`` are persistent work arrays: a cell's ``dist``/``par`` are
    valid only where ``stamp == gen`` (bit 0 of ``stamp - 2 * gen`` tells closed), so no
    ``O(cells)`` reset is needed between calls. Returns the number of nodes settled, or -1 when
    the goal is unreachable.
    """
    dd = np.sqrt(dx * dx + dy * dy)
    offs = np.empty(8, dtype=np.int64)
    steps = np.empty(8, dtype=np.float64)
    for d in range(8):
        offs[d] = DR[d] * wp + DC[d]
        if DR[d] == 0:
            steps[d] = 0.5 * dx
        elif DC[d] == 0:
            steps[d] = 0.5 * dy
        else:
            steps[d] = 0.5 * dd
    open_tag = 2 * gen
    closed_tag = 2 * gen + 1
    hk = np.empty(1024, dtype=np.float64)
    hv = np.empty(1024, dtype=np.int64)
    n = 0
    if not field[start] < np.inf:
        return -1
    dist[start] = 0.0
    par[start] = 255
    stamp[start] = open_tag
    hk, hv, n = _push(hk, hv, n, field[start], start)
    expanded = 0
    while n > 0:
        u = hv[0]
        n = _pop(hk, hv, n)
        if stamp[u] == closed_tag:
            continue
        stamp[u] = closed_tag
        expanded += 1
        if u == goal:
            return expanded
        du = dist[u]
        cu = costp[u]
        for d in range(nmoves):
            v = u + offs[d]
            sv = stamp[v]
            if sv == closed_tag:
                continue
            cv = costp[v]
            if not cv < np.inf:
                continue
            hv_ = field[v]
            if not hv_ < np.inf:
                continue
            nd = du + steps[d] * (cu + cv)
            if sv != open_tag or nd < dist[v]:
                dist[v] = nd
                par[v] = d
                stamp[v] = open_tag
                hk, hv, n = _push(hk, hv, n, nd + hv_, v)
    return -1
