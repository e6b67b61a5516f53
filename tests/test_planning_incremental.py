"""GlobalCostmap: after random update sequences the incremental plan equals a fresh plan."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trailblazer.errors import InputError, NoPathError
from trailblazer.grid import GridSpec, Window
from trailblazer.planning.incremental import GlobalCostmap, fuse, update_costmap
from trailblazer.planning.search import cost_to_go, shortest_path
from trailblazer.raster import Raster


def _map(cost: np.ndarray, res: float = 1.0) -> Raster:
    h, w = cost.shape
    g = GridSpec.from_bounds((0, 0, w * res, h * res), res, "EPSG:32633")
    return Raster(cost, g, ("cost",))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(3, 8), st.sampled_from(["replace", "max", "blend"]))
def test_random_updates_equal_full_replan(seed: int, steps: int, rule: str) -> None:
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(8, 30)), int(rng.integers(8, 30))
    cost = rng.uniform(0.5, 4.0, (h, w))
    cost[rng.random((h, w)) < 0.1] = np.inf
    goal = (int(rng.integers(h)), int(rng.integers(w)))
    cost[goal] = 1.0
    cm = _map(cost, 2.0)
    gx, gy = cm.grid.xy(*goal)
    gm = GlobalCostmap(cm, (float(gx), float(gy)))
    current = cost.copy()
    for _ in range(steps):
        # a random local observation: higher, lower or impassable/passable costs
        r0, c0 = int(rng.integers(h)), int(rng.integers(w))
        hh, ww = int(rng.integers(1, 7)), int(rng.integers(1, 7))
        r1, c1 = min(h, r0 + hh), min(w, c0 + ww)
        obs = rng.uniform(0.1, 6.0, (r1 - r0, c1 - c0))
        obs[rng.random(obs.shape) < 0.2] = np.inf
        sub = cm.grid.subgrid(Window(r0, c0, r1 - r0, c1 - c0))
        conf = float(rng.uniform(0.2, 1.0))
        gm.observe(Raster(obs, sub, ("cost",)), rule=rule, confidence=conf)
        block = current[r0:r1, c0:c1]
        current[r0:r1, c0:c1] = fuse(block, obs, rule, conf)
        np.testing.assert_array_equal(gm.costs, current)
        # field invariant: a lower bound on the true cost-to-go
        if np.isfinite(current[goal]):
            exact = cost_to_go(current, [goal], cell_size=2.0)
            f = gm._field.reshape(h + 2, w + 2)[1:-1, 1:-1]
            fin = np.isfinite(exact)
            assert np.all(f[fin] <= exact[fin] * (1 + 1e-12) + 1e-12)
        for _ in range(3):
            s = (int(rng.integers(h)), int(rng.integers(w)))
            if not np.isfinite(current[s]) or not np.isfinite(current[goal]):
                continue
            try:
                ref = shortest_path(current, s, goal, cell_size=2.0)
            except NoPathError:
                with pytest.raises(NoPathError):
                    gm.plan_cell(s)
                continue
            got = gm.plan_cell(s)
            assert got.cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-12)
            assert got.cells[0].tolist() == list(s) and got.cells[-1].tolist() == list(goal)
            assert np.all(np.abs(np.diff(got.cells, axis=0)).max(axis=1) == 1)
            assert np.all(np.isfinite(current[got.cells[:, 0], got.cells[:, 1]]))


def test_polygon_observation_and_replan_is_cheap() -> None:
    rng = np.random.default_rng(0)
    cost = rng.uniform(1, 3, (200, 200))
    cm = _map(cost)
    gm = GlobalCostmap(cm, (199.5, 0.5))
    full = gm.plan((0.5, 199.5))
    # block a square on the current path
    mid = full.xy[len(full.xy) // 2]
    e = 4.5  # edges half-way between cell centres: a 9 x 9 block
    sq = {
        "type": "Polygon",
        "coordinates": [
            [
                (mid[0] - e, mid[1] - e),
                (mid[0] + e, mid[1] - e),
                (mid[0] + e, mid[1] + e),
                (mid[0] - e, mid[1] + e),
                (mid[0] - e, mid[1] - e),
            ]
        ],
    }
    n = gm.observe_polygons([sq])
    assert n == 81
    p = gm.plan((0.5, 199.5))
    arr = np.array(gm.costs)
    ref = shortest_path(arr, tuple(p.cells[0]), tuple(p.cells[-1]), method="dijkstra")
    assert p.cost == pytest.approx(ref.cost, rel=1e-9) and p.cost > full.cost
    assert gm.last_expanded < ref.expanded / 5
    upd, k = update_costmap(cm, [sq])
    assert k == 81 and np.array_equal(upd.band("cost"), arr)


def test_errors() -> None:
    cost = np.ones((5, 5))
    cost[2, 2] = np.inf
    cm = _map(cost)
    with pytest.raises(InputError, match="impassable"):
        GlobalCostmap(cm, (2.5, 2.5))
    gm = GlobalCostmap(cm, (0.5, 0.5))
    with pytest.raises(InputError, match="outside"):
        gm.plan((10.0, 10.0))
    with pytest.raises(InputError, match="rule"):
        gm.observe(cm, rule="min")
    with pytest.raises(InputError, match="confidence"):
        fuse(np.ones(2), np.ones(2), "blend", 2.0)


def test_large_lowering_grows_the_heap_and_stays_exact() -> None:
    """A repair too wide for the initial heap (and, with zero costs, without the bucket queue)
    grows the queue and still gives the full replan's cost."""
    rng = np.random.default_rng(7)
    cost = rng.uniform(1.0, 3.0, (160, 160))
    cost[rng.random(cost.shape) < 0.05] = 0.0  # zero costs: no bucket queue
    cm = _map(cost)
    gm = GlobalCostmap(cm, (159.5, 0.5))
    before = gm.plan((0.5, 159.5))
    sub = cm.grid.subgrid(Window(20, 20, 100, 100))
    n = gm.observe(Raster(cost[20:120, 20:120] * 0.25, sub, ("cost",)), rule="replace")
    assert n > 4096
    assert gm.last_relaxed > 4096
    p = gm.plan((0.5, 159.5))
    ref = shortest_path(np.array(gm.costs), tuple(p.cells[0]), tuple(p.cells[-1]))
    assert p.cost == pytest.approx(ref.cost, rel=1e-9) and p.cost < before.cost


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 6), st.integers(0, 6))
def test_exact_field_adopted_after_edits_stays_exact(seed: int, before: int, after: int) -> None:
    """snapshot → (edits) → exact_field → adopt_field: plans equal fresh plans, and the field
    is a lower bound, exact where no cost rose since the snapshot; a tiny search budget
    (the reachability check) changes no result."""
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(8, 25)), int(rng.integers(8, 25))
    cost = rng.uniform(0.5, 4.0, (h, w))
    cost[rng.random((h, w)) < 0.1] = np.inf
    goal = (int(rng.integers(h)), int(rng.integers(w)))
    cost[goal] = 1.0
    cm = _map(cost)
    gx, gy = cm.grid.xy(*goal)
    gm = GlobalCostmap(cm, (float(gx), float(gy)))
    gm._budget = int(rng.integers(1, 20))

    def edit() -> None:
        r0, c0 = int(rng.integers(h)), int(rng.integers(w))
        r1, c1 = min(h, r0 + int(rng.integers(1, 6))), min(w, c0 + int(rng.integers(1, 6)))
        new = rng.uniform(0.2, 6.0, (r1 - r0, c1 - c0))
        new[rng.random(new.shape) < 0.25] = np.inf
        if r0 <= goal[0] < r1 and c0 <= goal[1] < c1:
            new[goal[0] - r0, goal[1] - c0] = 1.0
        gm.update_cells((slice(r0, r1), slice(c0, c1)), new)

    for _ in range(before):
        edit()
    costp, version = gm.snapshot()
    for _ in range(after):
        edit()
    gm.adopt_field(gm.exact_field(costp), version)
    current = np.array(gm.costs)
    exact = cost_to_go(current, [goal])
    f = gm._field.reshape(h + 2, w + 2)[1:-1, 1:-1]
    fin = np.isfinite(exact)
    assert np.all(f[fin] <= exact[fin] * (1 + 1e-12) + 1e-12)
    if after == 0:
        np.testing.assert_allclose(f[fin], exact[fin], rtol=1e-12)
    for _ in range(4):
        s = (int(rng.integers(h)), int(rng.integers(w)))
        if not np.isfinite(current[s]):
            continue
        try:
            ref = shortest_path(current, s, goal)
        except NoPathError:
            with pytest.raises(NoPathError):
                gm.plan_cell(s)
            continue
        assert gm.plan_cell(s).cost == pytest.approx(ref.cost, rel=1e-9)


def test_adopt_refuses_a_field_of_another_snapshot() -> None:
    cm = _map(np.ones((5, 5)))
    gm = GlobalCostmap(cm, (2.5, 2.5))
    costp, version = gm.snapshot()
    with pytest.raises(InputError, match="snapshot"):
        gm.adopt_field(gm.exact_field(costp), version + 1)


def test_update_cells_takes_windows_as_numpy_does() -> None:
    # a window of negative indices updated the costs but repaired the field at other cells:
    # a false NoPathError (found by a field test of the library)
    g = GridSpec.from_bounds((0, 0, 50, 10), 10, "EPSG:32632")
    cost = np.ones((1, 5))
    cost[0, 3] = np.inf  # a wall between the start and the goal (0, 4)
    gm = GlobalCostmap(Raster(cost, g, ("cost",)), goal=(45, 5))
    assert gm.update_cells((slice(0, 1), slice(-2, -1)), np.ones((1, 1))) == 1
    assert gm.plan((5, 5)).cost == pytest.approx(40.0)
    with pytest.raises(InputError, match="cannot step"):
        gm.update_cells((slice(0, 1), slice(0, 4, 2)), np.ones((1, 2)))


def test_cells_off_the_grid_and_costs_that_do_not_fit_are_refused() -> None:
    """A start cell off the grid wrapped into the next row ((0, 7) of 3 x 5 planned from
    (1, 2)) or was a bare IndexError; costs that do not fit a window were numpy errors."""
    gm = GlobalCostmap(_map(np.ones((3, 5)), 10.0), (45.0, 15.0))
    for start in [(0, 7), (5, 5), (-1, 0)]:
        with pytest.raises(InputError, match=r"outside the 3 × 5 grid"):
            gm.plan_cell(start)
    with pytest.raises(InputError, match=r"shape \(3, 3\) .* do not fit .* 2 × 2 cells"):
        gm.update_cells((slice(0, 2), slice(0, 2)), np.ones((3, 3)))
    with pytest.raises(InputError, match=r"1 × 2 cells of the 3 × 5 grid"):  # clipped, as numpy
        gm.update_cells((slice(2, 5), slice(0, 2)), np.arange(6.0).reshape(3, 2))
    with pytest.raises(InputError, match=r"mask \(2,\)"):
        gm.update_cells((slice(0, 1), slice(0, 5)), 2.0, mask=np.ones(2, bool))
    assert gm.update_cells((slice(0, 1), slice(0, 5)), 2.0) == 5  # a scalar fills the window
    assert gm.plan_cell((0, 0)).cells[0].tolist() == [0, 0]
