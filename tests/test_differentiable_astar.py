"""Sparse differentiable A* against the dense oracle (tests/dense_astar_oracle.py)."""

from __future__ import annotations

import importlib.util
import itertools
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trailblazer.errors import InputError
from trailblazer.planning.differentiable import AstarOutput, DifferentiableAstar


def _load_oracle():  # tests run with --import-mode=importlib: load the oracle by path
    path = Path(__file__).with_name("dense_astar_oracle.py")
    spec = importlib.util.spec_from_file_location("dense_astar_oracle", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["dense_astar_oracle"] = mod
    spec.loader.exec_module(mod)
    return mod


oracle = _load_oracle()


def _problem(seed: int, B: int, H: int, W: int, p_obst: float, cost_lo: float = 0.0):
    rng = np.random.default_rng(seed)
    free = (rng.random((B, 1, H, W)) >= p_obst).astype(np.float32)
    cost = rng.uniform(cost_lo, 1.0, (B, 1, H, W)).astype(np.float32)
    start = np.zeros((B, 1, H, W), np.float32)
    goal = np.zeros((B, 1, H, W), np.float32)
    for b in range(B):
        s, g = rng.integers(0, H * W, 2)
        start[b, 0].flat[s] = 1
        goal[b, 0].flat[g] = 1
        if rng.random() < 0.8:  # mostly keep start and goal free
            free[b, 0].flat[s] = 1
            free[b, 0].flat[g] = 1
    upstream = rng.normal(size=(B, 1, H, W)).astype(np.float32)
    return tuple(torch.from_numpy(a) for a in (cost, start, goal, free, upstream))


def _compare(cost, start, goal, free, upstream, g_ratio, Tmax, training, move_cost):
    c1 = cost.clone().requires_grad_(True)
    ref = oracle.dense_astar(
        c1, start, goal, free, g_ratio=g_ratio, Tmax=Tmax, training=training, move_cost=move_cost
    )
    (ref.histories * upstream).sum().backward()
    c2 = cost.clone().requires_grad_(True)
    planner = DifferentiableAstar(g_ratio=g_ratio, Tmax=Tmax, move_cost=move_cost)
    planner.train(training)
    out = planner(c2, start, goal, free)
    (out.histories * upstream).sum().backward()
    assert torch.equal(out.histories.detach(), ref.histories.detach())
    assert torch.equal(out.paths, ref.paths)
    assert torch.equal(out.expansions, ref.expansions)
    assert torch.equal(out.success, ref.success)
    scale = max(1.0, float(ref.steps) / 10.0)
    torch.testing.assert_close(c2.grad, c1.grad, atol=1e-5 * scale, rtol=1e-5)
    return out, ref


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    B=st.integers(1, 4),
    H=st.integers(1, 8),
    W=st.integers(2, 8),
    p_obst=st.sampled_from([0.0, 0.2, 0.4]),
    g_ratio=st.sampled_from([0.5, 0.5, 0.0, 0.25, 0.8, 1.0]),
    Tmax=st.sampled_from([1.0, 0.5, 0.25, 0.1]),
    training=st.booleans(),
    move_cost=st.sampled_from(["published", "geometric"]),
)
def test_equals_dense_oracle(seed, B, H, W, p_obst, g_ratio, Tmax, training, move_cost):
    prob = _problem(seed, B, H, W, p_obst)
    _compare(*prob, g_ratio, Tmax, training, move_cost)


@settings(max_examples=10, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    B=st.integers(1, 3),
    move_cost=st.sampled_from(["published", "geometric"]),
)
def test_equals_dense_oracle_with_negative_costs(seed, B, move_cost):
    """Costs below zero let a solved sample leave its goal: still identical."""
    prob = _problem(seed, B, 6, 6, 0.2, cost_lo=-2.0)
    _compare(*prob, 0.3, 1.0, False, move_cost)


def test_ties_equal_costs_and_batch_lockstep():
    """Uniform costs create many f ties; a batch with very different search lengths."""
    B, H, W = 3, 9, 9
    cost = torch.ones(B, 1, H, W)
    free = torch.ones(B, 1, H, W)
    free[1, 0, 1:, 4] = 0
    start = torch.zeros(B, 1, H, W)
    goal = torch.zeros(B, 1, H, W)
    for b, (s, g) in enumerate([((0, 0), (0, 1)), ((8, 0), (8, 8)), ((4, 4), (0, 8))]):
        start[b, 0, s[0], s[1]] = 1
        goal[b, 0, g[0], g[1]] = 1
    upstream = torch.randn(B, 1, H, W, generator=torch.Generator().manual_seed(0))
    for training in (True, False):
        out, ref = _compare(cost, start, goal, free, upstream, 0.5, 1.0, training, "published")
        assert ref.steps > int(out.expansions[0])  # sample 0 kept re-selecting its goal


def test_paths_are_valid_chains(rng):
    B, H, W = 6, 12, 10
    free = (rng.random((B, 1, H, W)) > 0.25).astype(np.float32)
    cost = rng.random((B, 1, H, W)).astype(np.float32)
    start = np.zeros_like(free)
    goal = np.zeros_like(free)
    for b in range(B):
        cells = np.flatnonzero(free[b, 0])
        s, g = rng.choice(cells, 2, replace=False)
        start[b, 0].flat[s] = 1
        goal[b, 0].flat[g] = 1
    out = DifferentiableAstar().eval()(*(torch.from_numpy(a) for a in (cost, start, goal, free)))
    for b in range(B):
        if not out.success[b]:
            continue
        path = out.paths[b, 0].numpy() > 0
        assert not (path & (free[b, 0] == 0)).any()
        assert path[tuple(np.argwhere(start[b, 0])[0])]
        assert path[tuple(np.argwhere(goal[b, 0])[0])]
        # a simple chain: both ends have one path neighbour, every other cell two
        cells = np.argwhere(path)
        for r, c in cells:
            nb = path[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2].sum() - 1
            end = start[b, 0, r, c] or goal[b, 0, r, c]
            assert nb >= 1 if end else nb >= 2
        assert (out.histories[b, 0].numpy() >= path).all()


def test_unreachable_goal_is_reported():
    H = W = 7
    cost = torch.full((2, 1, H, W), 0.5)
    free = torch.ones(2, 1, H, W)
    free[0, 0, :, 3] = 0  # a wall splits sample 0
    start = torch.zeros(2, 1, H, W)
    goal = torch.zeros(2, 1, H, W)
    start[:, 0, 3, 0] = 1
    goal[:, 0, 3, 6] = 1
    planner = DifferentiableAstar().eval()
    out = planner(cost, start, goal, free)
    assert out.success.tolist() == [False, True]
    assert int(out.expansions[0]) == H * 3  # the whole left part, then it stops
    ref = oracle.dense_astar(cost, start, goal, free, training=False)
    assert torch.equal(out.histories, ref.histories) and torch.equal(out.paths, ref.paths)


def test_goal_on_obstacle_and_start_equals_goal():
    H = W = 5
    cost = torch.full((2, 1, H, W), 0.3)
    free = torch.ones(2, 1, H, W)
    free[0, 0, 4, 4] = 0
    start = torch.zeros(2, 1, H, W)
    goal = torch.zeros(2, 1, H, W)
    start[0, 0, 0, 0] = 1
    goal[0, 0, 4, 4] = 1
    start[1, 0, 2, 2] = 1
    goal[1, 0, 2, 2] = 1
    out = DifferentiableAstar().eval()(cost, start, goal, free)
    assert out.success.tolist() == [False, True]
    assert int(out.expansions[1]) == 1 and int(out.paths[1].sum()) == 1


def test_output_type_and_validation():
    planner = DifferentiableAstar()
    z = torch.zeros(1, 1, 3, 3)
    one = z.clone()
    one[0, 0, 0, 0] = 1
    out = planner(torch.ones(1, 1, 3, 3), one, one, torch.ones(1, 1, 3, 3))
    assert isinstance(out, AstarOutput)
    assert out.expansions.dtype == torch.int64 and out.success.dtype == torch.bool
    with pytest.raises(InputError):
        planner(torch.ones(1, 1, 3, 3), z, one, torch.ones(1, 1, 3, 3))
    with pytest.raises(InputError):
        planner(torch.ones(1, 3, 3), one[0], one[0], torch.ones(1, 3, 3))
    with pytest.raises(InputError):
        planner(torch.full((1, 1, 3, 3), math.nan), one, one, torch.ones(1, 1, 3, 3))
    with pytest.raises(InputError):
        DifferentiableAstar(move_cost="euclid")
    with pytest.raises(InputError):
        DifferentiableAstar(Tmax=0.0)


def test_training_budget_follows_tmax():
    H = W = 16
    cost = torch.full((1, 1, H, W), 0.5)
    start = torch.zeros(1, 1, H, W)
    goal = torch.zeros(1, 1, H, W)
    start[0, 0, 0, 0] = 1
    goal[0, 0, 15, 15] = 1
    free = torch.ones(1, 1, H, W)
    free[0, 0, 1:, 1:15] = 0  # a long detour
    planner = DifferentiableAstar(Tmax=0.05)
    assert planner.budget((H, W)) == int(0.05 * W * W)
    out = planner.train()(cost, start, goal, free)
    assert int(out.expansions[0]) == int(0.05 * W * W) and not out.success[0]
    assert bool(planner.eval()(cost, start, goal, free).success[0])


def test_published_straight_through_form_is_exact_and_goal_clamp_saturates():
    """Where can the dense formulation's clamp(hist + sel, 0, 1) differ from ours?

    1. Rounding: the published straight-through value (y_hard - y).detach() + y is exactly
       one-hot in float32 for every y in [0, 1] (checked here on 10**6 values, plus the
       full search with that form), so the clamp never sees 1 + ulp or -ulp: no difference.
    2. Saturation: once a sample has reached its goal, the goal stays open and is
       re-selected while other samples still search; hist + sel is then 2 at the goal and
       the clamp passes no gradient to any of the goal's selection terms. That is the dense
       formulation's gradient, and ours reproduces it (masking the goal's upstream
       gradient); a sample that finishes last keeps its goal gradient.
    """
    y = torch.rand(10**6, generator=torch.Generator().manual_seed(1))
    assert torch.equal((1 - y) + y, torch.ones_like(y))
    assert torch.equal((0 - y) + y, torch.zeros_like(y))
    for seed in range(5):
        cost, start, goal, free, upstream = _problem(seed, 2, 6, 6, 0.1)
        grads = []
        for exact_st in (True, False):
            c = cost.clone().requires_grad_(True)
            ref = oracle.dense_astar(c, start, goal, free, training=False, exact_st=exact_st)
            (ref.histories * upstream).sum().backward()
            grads.append(c.grad)
        torch.testing.assert_close(grads[0], grads[1], atol=1e-6, rtol=1e-6)
    # saturation at the goal: sample 0 finishes first, sample 1 last
    H = W = 8
    cost = torch.full((2, 1, H, W), 0.5)
    free = torch.ones(2, 1, H, W)
    start = torch.zeros(2, 1, H, W)
    goal = torch.zeros(2, 1, H, W)
    start[:, 0, 0, 0] = 1
    goal[0, 0, 1, 1] = 1
    goal[1, 0, 7, 7] = 1
    upstream = torch.zeros(2, 1, H, W)
    upstream[0, 0, 1, 1] = 1.0  # gradient only through each sample's goal cell
    upstream[1, 0, 7, 7] = 1.0
    _compare(cost, start, goal, free, upstream, 0.5, 1.0, False, "published")
    c = cost.clone().requires_grad_(True)
    DifferentiableAstar().eval()(c, start, goal, free).histories.mul(upstream).sum().backward()
    assert float(c.grad[0].abs().max()) < 1e-3 * float(c.grad[1].abs().max())


def test_geometric_move_cost_gives_octile_shortest_paths(rng):
    """With uniform costs, move_cost="geometric" charges 1 or sqrt 2 per move: the path's
    length equals the shortest 8-connected path length of scikit-image's MCP_Geometric."""
    from skimage.graph import MCP_Geometric

    B, H, W = 5, 14, 11
    free = (rng.random((B, 1, H, W)) > 0.25).astype(np.float32)
    start = np.zeros_like(free)
    goal = np.zeros_like(free)
    pairs = []
    for b in range(B):
        s, g = rng.choice(np.flatnonzero(free[b, 0]), 2, replace=False)
        start[b, 0].flat[s] = 1
        goal[b, 0].flat[g] = 1
        pairs.append((divmod(int(s), W), divmod(int(g), W)))
    planner = DifferentiableAstar(move_cost="geometric").eval()
    out = planner(torch.ones(B, 1, H, W), *(torch.from_numpy(a) for a in (start, goal, free)))
    for b in range(B):
        costs = np.where(free[b, 0] > 0, 1.0, np.inf)
        mcp = MCP_Geometric(costs)
        cum, _ = mcp.find_costs([pairs[b][0]], [pairs[b][1]])
        best = cum[pairs[b][1]]
        if not np.isfinite(best):
            assert not out.success[b]
            continue
        cells = np.argwhere(out.paths[b, 0].numpy() > 0)
        # order the chain from the goal by following adjacency
        path = [pairs[b][1]]
        left = {tuple(c) for c in cells} - {path[0]}
        while left:
            r, c = path[-1]
            nxt = [p for p in left if max(abs(p[0] - r), abs(p[1] - c)) == 1]
            assert len(nxt) >= 1
            path.append(nxt[0])
            left.discard(nxt[0])
        length = sum(math.hypot(p[0] - q[0], p[1] - q[1]) for p, q in itertools.pairwise(path))
        assert path[-1] == pairs[b][0]
        assert length == pytest.approx(best, abs=1e-4)
