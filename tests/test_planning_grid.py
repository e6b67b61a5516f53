"""Exact grid search: oracles scipy.sparse.csgraph.dijkstra and skimage MCP_Geometric."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra
from skimage.graph import MCP_Geometric

from trailblazer.errors import InputError, NoPathError
from trailblazer.planning.search import cost_to_go, shortest_path, shortest_paths

MOVES8 = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]


def sparse_graph(cost: np.ndarray, dy: float, dx: float, conn: int = 8) -> sp.csr_matrix:
    """The planner's graph built independently: edge = step length × mean of the two costs."""
    h, w = cost.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, vals = [], [], []
    for drr, dcc in MOVES8[:conn]:
        r0, r1 = max(0, -drr), h - max(0, drr)
        c0, c1 = max(0, -dcc), w - max(0, dcc)
        a = cost[r0:r1, c0:c1]
        b = cost[r0 + drr : r1 + drr, c0 + dcc : c1 + dcc]
        step = np.hypot(drr * dy, dcc * dx)
        ok = np.isfinite(a) & np.isfinite(b)
        wgt = step * 0.5 * (a + b)
        rows.append(idx[r0:r1, c0:c1][ok])
        cols.append(idx[r0 + drr : r1 + drr, c0 + dcc : c1 + dcc][ok])
        # csgraph drops explicit zeros: nudge zero-cost edges to a tiny positive weight
        vals.append(np.where(wgt[ok] == 0, 1e-300, wgt[ok]))
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w)
    )


@st.composite
def costmaps(draw):  # type: ignore[no-untyped-def]
    h = draw(st.integers(2, 14))
    w = draw(st.integers(2, 14))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0.0, 5.0, (h, w)) * (rng.random() < 0.8) + rng.uniform(0.01, 1.0)
    blocked = rng.random((h, w)) < draw(st.floats(0.0, 0.35))
    cost[blocked] = np.where(rng.random(blocked.sum()) < 0.5, np.inf, np.nan)
    free = np.argwhere(np.isfinite(cost))
    if len(free) < 2:
        cost[0, 0] = cost[-1, -1] = 1.0
        free = np.argwhere(np.isfinite(cost))
    i, j = rng.choice(len(free), 2, replace=len(free) < 2)
    dy = draw(st.sampled_from([1.0, 0.5, 2.0, 3.0]))
    dx = draw(st.sampled_from([1.0, 0.5, 2.0]))
    return cost, tuple(free[i]), tuple(free[j]), (dy, dx)


def check_chain(cells: np.ndarray, cost: np.ndarray, start, goal, conn: int = 8) -> None:
    assert cells.dtype == np.int64 and cells.shape[1] == 2
    assert tuple(cells[0]) == tuple(start) and tuple(cells[-1]) == tuple(goal)
    steps = np.abs(np.diff(cells, axis=0))
    assert np.all(steps.max(axis=1) == 1)
    if conn == 4:
        assert np.all(steps.sum(axis=1) == 1)
    assert np.all(np.isfinite(cost[cells[:, 0], cells[:, 1]]))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(costmaps(), st.sampled_from([4, 8]))
def test_cost_matches_csgraph_mcp_and_methods_agree(case, conn) -> None:  # type: ignore[no-untyped-def]
    cost, s, g, (dy, dx) = case
    h, w = cost.shape
    ref = dijkstra(sparse_graph(cost, dy, dx, conn), indices=s[0] * w + s[1])[g[0] * w + g[1]]
    if not np.isfinite(ref):
        with pytest.raises(NoPathError):
            shortest_path(cost, s, g, cell_size=(dy, dx), connectivity=conn)
        return
    for method in ("astar", "dijkstra", "auto"):
        p = shortest_path(cost, s, g, cell_size=(dy, dx), connectivity=conn, method=method)
        assert p.cost == pytest.approx(ref, rel=1e-9, abs=1e-12)
        check_chain(p.cells, cost, s, g, conn)
        # the reported cost is the sum of the path's own move costs
        c = cost[p.cells[:, 0], p.cells[:, 1]]
        d = np.diff(p.cells, axis=0)
        moves = np.hypot(d[:, 0] * dy, d[:, 1] * dx) * 0.5 * (c[:-1] + c[1:])
        assert moves.sum() == pytest.approx(p.cost, rel=1e-9, abs=1e-12)
        assert p.length == pytest.approx(np.hypot(d[:, 0] * dy, d[:, 1] * dx).sum())
        assert 1 <= p.expanded <= h * w
    if conn == 8:
        mcp = MCP_Geometric(np.where(np.isfinite(cost), cost, np.inf), sampling=(dy, dx))
        cum, _ = mcp.find_costs([s], [g])
        assert p.cost == pytest.approx(cum[g], rel=1e-9, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(costmaps())
def test_cost_to_go_and_many_goals_match_csgraph(case) -> None:  # type: ignore[no-untyped-def]
    cost, s, g, cs = case
    h, w = cost.shape
    ref = dijkstra(
        sparse_graph(cost, *cs), indices=[g[0] * w + g[1], s[0] * w + s[1]], min_only=True
    ).reshape(h, w)
    ref[~np.isfinite(cost)] = np.inf
    field = cost_to_go(cost, np.array([g, s]), cell_size=cs)
    assert field.dtype == np.float64 and field.shape == (h, w)
    assert np.array_equal(np.isinf(field), np.isinf(ref))
    fin = np.isfinite(ref)
    np.testing.assert_allclose(field[fin], ref[fin], rtol=1e-9, atol=1e-12)
    one = cost_to_go(cost, [s], cell_size=cs)
    free = np.argwhere(np.isfinite(one))
    goals = free[:: max(1, len(free) // 4)]
    paths = shortest_paths(cost, s, goals, cell_size=cs)
    for gg, p in zip(goals, paths, strict=True):
        assert p.cost == pytest.approx(one[gg[0], gg[1]], rel=1e-9, abs=1e-12)
        check_chain(p.cells, cost, s, gg)


def test_astar_settles_fewer_cells_on_uniform_map() -> None:
    cost = np.ones((60, 60))
    a = shortest_path(cost, (0, 0), (59, 30), method="astar")
    d = shortest_path(cost, (0, 0), (59, 30), method="dijkstra")
    assert a.cost == pytest.approx(d.cost, rel=1e-12)
    assert a.expanded < d.expanded / 4


def test_large_heap_growth_and_zero_costs() -> None:
    rng = np.random.default_rng(3)
    cost = rng.random((300, 300))
    cost[rng.random(cost.shape) < 0.2] = 0.0
    p = shortest_path(cost, (0, 0), (299, 299), method="dijkstra")
    q = shortest_path(cost, (0, 0), (299, 299), method="astar")
    ref = dijkstra(sparse_graph(cost, 1.0, 1.0), indices=0)[-1]
    assert p.cost == pytest.approx(ref, rel=1e-9) and q.cost == pytest.approx(ref, rel=1e-9)


def test_errors() -> None:
    cost = np.ones((4, 4))
    with pytest.raises(InputError, match="negative"):
        shortest_path(np.array([[1.0, -1.0]]), (0, 0), (0, 1))
    with pytest.raises(InputError, match="outside"):
        shortest_path(cost, (0, 0), (4, 0))
    bad = cost.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="impassable"):
        shortest_path(bad, (0, 0), (3, 3))
    wall = cost.copy()
    wall[:, 2] = np.inf
    with pytest.raises(NoPathError):
        shortest_path(wall, (0, 0), (3, 3))
    with pytest.raises(InputError, match="connectivity"):
        shortest_path(cost, (0, 0), (3, 3), connectivity=6)
    with pytest.raises(InputError, match="cell_size"):
        shortest_path(cost, (0, 0), (3, 3), cell_size=0)
    with pytest.raises(InputError, match="method"):
        shortest_path(cost, (0, 0), (3, 3), method="bfs")


def test_start_equals_goal() -> None:
    p = shortest_path(np.ones((3, 3)), (1, 1), (1, 1))
    assert p.cells.tolist() == [[1, 1]] and p.cost == 0.0 and p.length == 0.0


def test_path_cost_and_length_are_the_planners() -> None:
    """One rule: path_cost/path_length of a planned path are its cost and length, in every
    module that names them (sim.experts re-exports the planner's)."""
    from trailblazer.planning.search import path_cost, path_length, step_lengths
    from trailblazer.sim.experts import path_cost as sim_path_cost

    rng = np.random.default_rng(11)
    cost = rng.uniform(0.5, 4.0, (50, 60))
    cost[rng.random(cost.shape) < 0.1] = np.inf
    cost[0, 0] = cost[-1, -1] = 1.0
    for cs in (1.0, (0.5, 2.0), 3.0):
        p = shortest_path(cost, (0, 0), (49, 59), cell_size=cs)
        assert path_length(p.cells, cs) == p.length
        assert path_cost(cost, p.cells, cs) == pytest.approx(p.cost, rel=1e-12)
        assert float(step_lengths(p.cells, cs).sum()) == p.length
    p = shortest_path(cost, (0, 0), (49, 59), cell_size=3.0)
    assert sim_path_cost(cost, p.cells, 3.0) == path_cost(cost, p.cells, 3.0)
    assert path_cost(cost, p.cells[:1]) == 0.0 and path_length(p.cells[:1]) == 0.0
    assert step_lengths(np.zeros((0, 2)), 1.0).shape == (0,)


def test_torch_path_cost_twin_matches_numpy() -> None:
    """training.losses weights a tensor of costs into the same path cost, with its gradient."""
    torch = pytest.importorskip("torch")
    from trailblazer.planning.search import path_cost
    from trailblazer.training.losses import path_weight_map

    rng = np.random.default_rng(12)
    cost = rng.uniform(0.5, 4.0, (30, 40))
    cells = shortest_path(cost, (0, 0), (29, 39), method="dijkstra").cells
    w = path_weight_map(cells, cost.shape)
    t = torch.tensor(cost, requires_grad=True)
    c = (t * torch.from_numpy(w)).sum()
    assert float(c.detach()) == pytest.approx(path_cost(cost, cells, 1.0), rel=1e-12)
    c.backward()
    assert t.grad is not None
    np.testing.assert_array_equal(t.grad.numpy(), w)


def test_heap_primitives_order_and_ties() -> None:
    """The one heap of the kernels: pops come out sorted; by_node breaks ties by node."""
    from trailblazer.planning._kernels import heap_pop, heap_push

    rng = np.random.default_rng(13)
    keys = rng.integers(0, 20, 300).astype(np.float64)  # many ties
    nodes = rng.permutation(300).astype(np.int64)
    for by_node in (False, True):
        hk = np.empty(300)
        hv = np.empty(300, dtype=np.int64)
        n = 0
        for k, v in zip(keys, nodes, strict=True):
            n = heap_push(hk, hv, n, k, v, by_node)
        out = []
        while n > 0:
            out.append((hk[0], hv[0]))
            n = heap_pop(hk, hv, n, by_node)
        got_k = [k for k, _ in out]
        assert got_k == sorted(keys.tolist())
        assert sorted(v for _, v in out) == sorted(nodes.tolist())
        if by_node:
            assert out == sorted(out)


def test_resume_doubles_the_queue_until_done() -> None:
    from trailblazer.planning import _kernels as K
    from trailblazer.planning.search import resume

    sizes = []

    def kernel(a: np.ndarray, b: np.ndarray, n: int) -> tuple[int, int]:
        sizes.append((len(a), len(b), n))
        return (K.DONE, n + 1) if len(a) >= 32 else (K.HEAP_FULL, n + 1)

    a, b, n = resume(kernel, np.zeros(4), np.zeros(4, dtype=np.int64), 0)
    assert sizes == [(4, 4, 0), (8, 8, 1), (16, 16, 2), (32, 32, 3)]
    assert len(a) == len(b) == 32 and b.dtype == np.int64 and n == 4


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bucket_queue_distances_equal_the_heaps_bit_for_bit(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The bucket queue relaxes settled neighbours unchecked (a move adds at least a bucket's
    width, so none improves): its distance field is the heap's, bit for bit. Costs of a narrow
    span and far goals make the keys many bucket widths large; a few walls break the symmetry.
    """
    from trailblazer.planning import search as S

    rng = np.random.default_rng(seed)
    cost = rng.uniform(1.0, 1.3, (160, 140))
    cost[rng.random(cost.shape) < 0.1] = np.inf
    cost[0, 0] = 1.0
    assert S._bucket_plan(*S._pad(cost)[:1], 0.5, 0.7, 8, 0.0) is not None
    bucket = cost_to_go(cost, [(0, 0)], cell_size=(0.5, 0.7))
    monkeypatch.setattr(S, "_MAX_BUCKETS", 0)  # no bucket plan: the binary heap
    assert S._bucket_plan(*S._pad(cost)[:1], 0.5, 0.7, 8, 0.0) is None
    heap = cost_to_go(cost, [(0, 0)], cell_size=(0.5, 0.7))
    assert np.isfinite(bucket).sum() > 0.8 * cost.size
    assert np.array_equal(bucket, heap)


@pytest.mark.parametrize(("asked", "size"), [(1, 1), (3, 4), (16, 16), (17, 32)])
def test_bucket_ring_is_a_power_of_two(asked: int, size: int) -> None:
    """The kernel masks a key into the ring: its size is rounded up to a power of two."""
    from trailblazer.planning.search import bucket_queue

    head, enode, _, state = bucket_queue(np.array([5, 5, 6]), np.array([10, 11, 12]), asked)
    assert head.shape == (size,)
    assert state[2] == 5 and sorted(enode[:3].tolist()) == [10, 11, 12]
