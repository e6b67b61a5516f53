"""Planning from a costmap file: the lean exact planner, the corridor search and the
hierarchical planner (oracle: the in-memory exact planner)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import rasterio
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trailblazer.cli.main import main
from trailblazer.errors import InputError, InputFileError, NoPathError, ResourceError
from trailblazer.grid import GridSpec
from trailblazer.io.geotiff import write_raster
from trailblazer.planning import route_file
from trailblazer.planning.costmap_file import CostmapFile
from trailblazer.planning.hierarchical import (
    Corridor,
    HierarchicalSettings,
    corridor_path,
    plan_route_hierarchical,
)
from trailblazer.planning.route import plan_route
from trailblazer.planning.route_file import plan_route_file
from trailblazer.planning.search import path_cost, shortest_path
from trailblazer.raster import Raster

ORIGIN = (600000.0, 5000000.0)


def _grid(h: int, w: int, res: float = 2.0) -> GridSpec:
    x0, y0 = ORIGIN
    return GridSpec.from_bounds((x0, y0, x0 + w * res, y0 + h * res), res, "EPSG:32632")


def _costs(h: int, w: int, seed: int, walls: float = 0.15) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cost = rng.uniform(1, 6, (h, w)).astype(np.float32)
    cost[rng.random((h, w)) < walls] = np.inf
    return cost


def _write(tmp: Path, cost: np.ndarray, res: float = 2.0, **kw: object) -> tuple[Path, Raster]:
    r = Raster(cost, _grid(*cost.shape, res), ("cost",), **kw)  # type: ignore[arg-type]
    p = tmp / "cost.tif"
    write_raster(r, p, overwrite=True)
    return p, r


def _xy(grid: GridSpec, cells: list[tuple[int, int]]) -> np.ndarray:
    x, y = grid.xy([c[0] for c in cells], [c[1] for c in cells])
    return np.column_stack([x, y])


def _passable(cost: np.ndarray, rng: np.random.Generator, k: int) -> list[tuple[int, int]]:
    ok = np.argwhere(np.isfinite(cost))
    return [tuple(int(v) for v in ok[i]) for i in rng.choice(len(ok), k, replace=False)]


# ----------------------------------------------------------------------------- float32 costs
def test_float32_costs_plan_as_their_float64_copy() -> None:
    cost = _costs(60, 80, 3)
    a = shortest_path(cost, (1, 1), (58, 77))
    b = shortest_path(cost.astype(np.float64), (1, 1), (58, 77))
    assert a.cost == b.cost and np.array_equal(a.cells, b.cells)


# ----------------------------------------------------------------------------- corridor search
@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(2, 24),
    w=st.integers(2, 24),
    seed=st.integers(0, 10_000),
    conn=st.sampled_from([4, 8]),
)
def test_whole_grid_corridor_is_the_exact_planner(h: int, w: int, seed: int, conn: int) -> None:
    cost = _costs(h, w, seed)
    s, g = (0, 0), (h - 1, w - 1)
    cost[s] = cost[g] = 2.0
    corridor = Corridor.from_spans(np.zeros(h), np.full(h, w - 1), w)
    assert corridor.whole and corridor.cells == h * w
    for method in ("astar", "dijkstra"):  # the heap, and the bucket queue where it applies
        try:
            exact = shortest_path(cost, s, g, connectivity=conn, method=method)
        except NoPathError:
            with pytest.raises(NoPathError):
                corridor_path(cost.ravel(), corridor, s, g, connectivity=conn, method=method)
            return
        got = corridor_path(cost.ravel(), corridor, s, g, connectivity=conn, method=method)
        assert got.cost == exact.cost
        assert np.array_equal(got.cells, exact.cells)
        assert got.expanded == exact.expanded


def test_corridor_uses_the_bucket_queue_where_it_applies(monkeypatch: pytest.MonkeyPatch) -> None:
    """``auto`` is Dijkstra with the bucket queue (it settles the whole corridor, as A* nearly
    does), and A* with the heap when the costs span too much for buckets (a zero cost)."""
    from trailblazer.planning import _kernels as K

    calls: list[str] = []
    for name in ("corridor_search", "corridor_bucket_search"):
        real = getattr(K, name)
        monkeypatch.setattr(K, name, lambda *a, _r=real, _n=name: calls.append(_n) or _r(*a))
    cost = _costs(30, 40, 5)
    corridor = Corridor.from_spans(np.zeros(30), np.full(30, 39), 40)
    s, g = _passable(cost, np.random.default_rng(1), 2)
    bucket = corridor_path(cost.ravel(), corridor, s, g)
    assert calls == ["corridor_bucket_search"]
    heap = corridor_path(cost.ravel(), corridor, s, g, method="astar")
    assert calls[-1] == "corridor_search" and heap.cost == pytest.approx(bucket.cost, rel=1e-12)
    flat = cost.ravel().copy()
    free = [
        i
        for i in np.flatnonzero(np.isfinite(flat))
        if i not in (s[0] * 40 + s[1], g[0] * 40 + g[1])
    ]
    flat[free[0]] = 0.0  # a zero cost: no bucket width
    corridor_path(flat, corridor, s, g)
    assert calls[-1] == "corridor_search"
    with pytest.raises(InputError, match="method"):
        corridor_path(cost.ravel(), corridor, s, g, method="fast")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(h=st.integers(3, 30), w=st.integers(3, 30), seed=st.integers(0, 10_000))
def test_corridor_path_is_exact_inside_the_corridor(h: int, w: int, seed: int) -> None:
    """Oracle: the exact planner on the map with every cell outside the corridor impassable."""
    rng = np.random.default_rng(seed)
    cost = _costs(h, w, seed, walls=0.1)
    lo = rng.integers(0, w, h)
    hi = np.minimum(lo + rng.integers(-1, w, h), w - 1)
    corridor = Corridor.from_spans(lo, hi, w)
    inside = np.zeros((h, w), dtype=bool)
    for r in range(h):
        inside[r, lo[r] : hi[r] + 1] = True
    masked = np.where(inside, cost, np.inf)
    cells = np.argwhere(np.isfinite(masked))
    if len(cells) < 2:
        return
    s, g = (tuple(int(v) for v in cells[i]) for i in rng.choice(len(cells), 2, replace=False))
    compact = np.concatenate([cost[r, lo[r] : hi[r] + 1] for r in range(h)])
    assert len(compact) == corridor.cells
    try:
        exact = shortest_path(masked, s, g)
    except NoPathError:
        with pytest.raises(NoPathError):
            corridor_path(compact, corridor, s, g)
        return
    got = corridor_path(compact, corridor, s, g)
    assert got.cost == pytest.approx(exact.cost, rel=1e-12)
    assert got.cost == pytest.approx(path_cost(masked.astype(np.float64), got.cells), rel=1e-12)
    assert tuple(got.cells[0]) == s and tuple(got.cells[-1]) == g


def test_corridor_refuses_ends_outside_it() -> None:
    corridor = Corridor.from_spans(np.array([0, 0]), np.array([1, 0]), 3)
    with pytest.raises(InputError, match="outside the corridor"):
        corridor_path(np.ones(3), corridor, (0, 0), (1, 2))


# ----------------------------------------------------------------------------- costmap files
def test_exact_from_file_equals_plan_route(tmp_path: Path) -> None:
    cost = _costs(70, 90, 5)
    cost[10:20, 10:20] = np.nan  # no-data: impassable, or priced by unknown_cost
    p, r = _write(tmp_path, cost, nodata=float("nan"))
    rng = np.random.default_rng(0)
    wp = _xy(r.grid, _passable(np.where(np.isnan(cost), np.inf, cost), rng, 4))
    for unknown in (None, 9.0):
        want = plan_route(r, wp, unknown_cost=unknown)
        got = plan_route_file(p, wp, planner="exact", unknown_cost=unknown)
        assert got.planner == "exact"
        assert got.route.cost == want.cost
        assert np.array_equal(got.route.cells, want.cells)
        assert np.array_equal(got.route.cell_costs, want.cell_costs)


def test_read_padded_and_block_stats_match_the_array(tmp_path: Path) -> None:
    cost = _costs(300, 270, 9)
    p, _ = _write(tmp_path, cost)
    cm = CostmapFile.open(p)
    costp, layout = cm.read_padded()
    assert costp.dtype == np.float32 and layout.shift > 0
    assert np.array_equal(layout.to_grid(costp), cost)
    outside = np.ones(layout.size, dtype=bool)
    outside[layout.index(np.argwhere(np.ones(cost.shape, dtype=bool)))] = False
    assert np.all(np.isinf(costp[outside]))  # the border and the tiles' rest
    mean, share, least = cm.block_stats(16)
    assert mean.shape == (19, 17)
    blk = cost[16:32, 32:48]
    ok = np.isfinite(blk)
    assert share[1, 2] == pytest.approx(ok.mean())
    assert mean[1, 2] == pytest.approx(blk[ok].mean(), rel=1e-6)
    edge = cost[288:, 256:]  # a partial edge block
    assert share[-1, -1] == pytest.approx(np.isfinite(edge).mean())
    assert least[1, 2] == blk[ok].min() and least[-1, -1] == edge[np.isfinite(edge)].min()


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(1, 20),
    w=st.integers(1, 40),
    factor=st.integers(1, 9),
    seed=st.integers(0, 10_000),
)
def test_block_sums_equal_numpys(h: int, w: int, factor: int, seed: int) -> None:
    """Oracle: numpy per block, every block (runs of 1 to 9 cells: the four running sums'
    tails), impassable cells and all-impassable blocks included."""
    from trailblazer.planning.costmap_file import _block_accumulate

    cost = _costs(h, w, seed, walls=0.3)
    ch, cw = -(-h // factor), -(-w // factor)
    total, count, cells = np.zeros((ch, cw)), np.zeros((ch, cw)), np.zeros((ch, cw))
    least = np.full((ch, cw), np.inf)
    _block_accumulate(cost, 0, factor, total, count, cells, least)
    for br in range(ch):
        for bc in range(cw):
            blk = cost[br * factor : (br + 1) * factor, bc * factor : (bc + 1) * factor]
            ok = blk[np.isfinite(blk)].astype(np.float64)
            assert cells[br, bc] == blk.size and count[br, bc] == ok.size
            assert total[br, bc] == pytest.approx(ok.sum(), rel=1e-12)
            assert least[br, bc] == (ok.min() if ok.size else np.inf)


def test_scan_reads_ahead_as_reads_one_by_one(tmp_path: Path) -> None:
    """The read-ahead scan gives each window's costs as :meth:`read` does, in order; a bad
    cell in a later window is still named, and a scan left early stops cleanly."""
    from trailblazer.grid import Window

    cost = _costs(300, 270, 4)
    p, _ = _write(tmp_path, cost)
    cm = CostmapFile.open(p)
    rng = np.random.default_rng(1)
    wins = []
    for _ in range(12):
        r0, c0 = int(rng.integers(0, 290)), int(rng.integers(0, 260))
        wins.append(Window(r0, c0, int(rng.integers(1, 300 - r0)), int(rng.integers(1, 270 - c0))))
    got = list(cm.scan(wins))
    assert [w for w, _ in got] == wins
    for w, c in got:
        assert np.array_equal(c, cm.read(w))
        assert np.array_equal(c, cost[w.slices])
    assert list(cm.scan([])) == []
    first = next(cm.scan(wins))
    assert np.array_equal(first[1], cost[wins[0].slices])
    cost[290, 5] = -2.0
    p, _ = _write(tmp_path, cost)
    scan = CostmapFile.open(p).scan([Window(0, 0, 10, 270), Window(280, 0, 20, 270)])
    assert next(scan)[0] == Window(0, 0, 10, 270)
    with pytest.raises(InputFileError, match="negative cost.*row 290, col 5"):
        next(scan)


def test_reads_keep_gdals_block_cache_small(tmp_path: Path) -> None:
    """A costmap is read with GDAL's block cache at WHOLE_READ_CACHE_BYTES, not 5 % of RAM:
    each block is decoded once, and at 16384² the default cache held 0.6 GB of copies."""
    import rasterio

    from trailblazer.grid import Window
    from trailblazer.io.geotiff import WHOLE_READ_CACHE_BYTES

    p, _ = _write(tmp_path, _costs(40, 30, 2))
    with CostmapFile.open(p).reader() as read:
        read(Window(0, 0, 40, 30))
        assert rasterio.env.getenv().get("GDAL_CACHEMAX") == WHOLE_READ_CACHE_BYTES
    assert WHOLE_READ_CACHE_BYTES <= 64 * 2**20


@pytest.mark.parametrize("bad", [np.nan, -1.0, 0.0, -0.0, None])
def test_all_positive_matches_numpy(bad: float | None) -> None:
    from trailblazer.planning.costmap_file import _all_positive

    cost = _costs(37, 41, 2)
    if bad is not None:
        cost[36, 40] = bad
    assert _all_positive(cost) == bool(np.all(cost > 0)) == (bad is None)
    assert _all_positive(cost[::2, 1::3]) == bool(np.all(cost[::2, 1::3] > 0))  # a view


def test_positive_nodata_is_unknown_not_a_cost(tmp_path: Path) -> None:
    """A finite nodata value that is a positive number (here 7.5) marks unknown cells:
    impassable, or ``unknown_cost``, as in memory, never a cost of 7.5."""
    cost = _costs(60, 80, 6, walls=0.0)
    cost[:, 30:50] = 7.5  # a band of no-data across the map
    cost[20:24, 30:50] = 9.0  # with a gap dearer than 7.5: taken only if 7.5 is no-data
    p, r = _write(tmp_path, cost, nodata=7.5)
    wp = _xy(r.grid, [(5, 5), (55, 75)])
    for unknown in (None, 2.0):
        want = plan_route(r, wp, unknown_cost=unknown)
        got = plan_route_file(p, wp, planner="exact", unknown_cost=unknown).route
        assert got.cost == want.cost and np.array_equal(got.cells, want.cells)
    crossing = plan_route_file(p, wp, planner="exact").route.cells
    assert np.all((crossing[:, 1] < 30) | (crossing[:, 1] >= 50) | (crossing[:, 0] // 4 == 5))


@pytest.mark.parametrize(
    ("value", "match"),
    [(-1.0, "negative cost"), (0.0, "cost 0"), (1e39, "beyond float32's range")],
)
def test_bad_costs_name_the_file_and_cell(tmp_path: Path, value: float, match: str) -> None:
    # a float64 cost of 1e39 became inf (impassable) with a RuntimeWarning
    cost = _costs(40, 40, 1, walls=0.0).astype(np.float64)
    cost[7, 9] = value
    p, r = _write(tmp_path, np.where(np.isfinite(cost) & (cost < 1e38), cost, 1.0))
    with rasterio.open(p) as src:  # a float64 file, as other tools write them
        profile = {**src.profile, "dtype": "float64", "predictor": 1}
    with rasterio.open(p, "w", **profile) as dst:
        dst.write(cost, 1)
        dst.set_band_description(1, "cost")
    wp = _xy(r.grid, [(0, 0), (39, 39)])
    for planner in ("exact", "hierarchical"):
        with pytest.raises(InputFileError, match=f"{match}.*row 7, col 9") as exc:
            plan_route_file(p, wp, planner=planner)
        assert str(p) in str(exc.value)


def test_not_a_costmap_file(tmp_path: Path) -> None:
    bad = tmp_path / "x.tif"
    bad.write_text("not a tiff")
    with pytest.raises(InputFileError, match="x.tif"):
        CostmapFile.open(bad)
    g = _grid(8, 8)
    two = tmp_path / "two.tif"
    write_raster(Raster(np.ones((2, 8, 8), np.float32), g, ("a", "b")), two)
    with pytest.raises(InputFileError, match="none named 'cost'"):
        CostmapFile.open(two)
    with pytest.raises(InputFileError, match="no band 'z'"):
        CostmapFile.open(two, "z")


def test_planner_choice_follows_memory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cost = _costs(128, 128, 2, walls=0.0)
    p, r = _write(tmp_path, cost)
    wp = _xy(r.grid, [(0, 0), (127, 127)])
    assert plan_route_file(p, wp).planner == "exact"
    assert route_file.exact_memory_bytes((128, 128)) == 192 * 192 * 13  # padded, whole tiles
    # a map whose exact search would not fit in memory: auto goes hierarchical
    monkeypatch.setattr(route_file, "exact_memory_bytes", lambda shape: 1e18)
    assert plan_route_file(p, wp).planner == "hierarchical"
    with pytest.raises(ResourceError, match="--planner hierarchical"):
        plan_route_file(p, wp, planner="exact")
    with pytest.raises(InputError, match="planner must be one of"):
        plan_route_file(p, wp, planner="fast")


# ----------------------------------------------------------------------------- hierarchical
@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(seed=st.integers(0, 10_000), factor=st.sampled_from([4, 8]), radius=st.integers(0, 3))
def test_hierarchical_route_is_valid_and_never_beats_exact(
    tmp_path: Path, seed: int, factor: int, radius: int
) -> None:
    cost = _costs(48, 56, seed, walls=0.2)
    p, r = _write(tmp_path, cost)
    rng = np.random.default_rng(seed)
    cells = _passable(cost, rng, 3)
    wp = _xy(r.grid, cells)
    cfg = HierarchicalSettings(factor=factor, radius=radius)
    try:
        exact = plan_route(r, wp)
    except NoPathError:
        with pytest.raises(NoPathError, match="leg"):
            plan_route_hierarchical(CostmapFile.open(p), wp, settings=cfg)
        return
    got, _ = plan_route_hierarchical(CostmapFile.open(p), wp, settings=cfg)
    assert got.cost >= exact.cost * (1 - 1e-12)
    for leg, want in zip(got.legs, exact.legs, strict=True):
        steps = np.abs(np.diff(leg.cells, axis=0))
        assert steps.max() <= 1 and np.all(steps.sum(axis=1) > 0)  # 8-connected moves
        assert np.all(np.isfinite(cost[leg.cells[:, 0], leg.cells[:, 1]]))
        assert leg.cost == pytest.approx(
            path_cost(cost.astype(np.float64), leg.cells, 2.0), rel=1e-12
        )
        assert tuple(leg.cells[0]) == tuple(want.cells[0])
        assert tuple(leg.cells[-1]) == tuple(want.cells[-1])
    assert np.array_equal(got.cell_costs, cost[got.cells[:, 0], got.cells[:, 1]])


def test_hierarchical_widens_a_corridor_that_cuts_the_path(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A wall across the map with one gap far from the coarse path's straight line."""
    cost = np.full((96, 96), 1.0, dtype=np.float32)
    cost[:, 48] = np.inf
    cost[88:90, 48] = 1.0  # the only gap, near the bottom
    p, r = _write(tmp_path, cost)
    wp = _xy(r.grid, [(10, 5), (10, 90)])
    exact = plan_route(r, wp)
    cfg = HierarchicalSettings(factor=8, radius=0)
    with caplog.at_level(logging.INFO, logger="trailblazer.planning.hierarchical"):
        got, _ = plan_route_hierarchical(CostmapFile.open(p), wp, settings=cfg)
    assert got.cost == pytest.approx(exact.cost, rel=1e-12)
    assert any("radius 1 " in m or "radius 2 " in m for m in caplog.messages)


def test_hierarchical_follows_a_thin_cheap_track(tmp_path: Path) -> None:
    """A road one cell wide (cost 1) round three sides of the map, the rest cost 10: the
    block means (8.9 on the road's blocks against 10) kept the coarse plan straight across,
    and the corridor round it missed the road (cost 3.8 times the exact; a field test found
    +36 % on a real costmap). The corridor also holds the plan on the blocks' least costs."""
    cost = np.full((256, 256), 10.0, dtype=np.float32)
    cost[200, 10:246] = 1.0
    cost[10:201, 10] = 1.0
    cost[10:201, 245] = 1.0
    p, r = _write(tmp_path, cost)
    wp = _xy(r.grid, [(10, 10), (10, 245)])
    exact = plan_route(r, wp)
    got, _ = plan_route_hierarchical(
        CostmapFile.open(p), wp, settings=HierarchicalSettings(factor=8)
    )
    assert got.cost == pytest.approx(exact.cost, rel=1e-12)
    assert got.cells[:, 0].max() == 200  # along the road
    means, _ = plan_route_hierarchical(
        CostmapFile.open(p), wp, settings=HierarchicalSettings(factor=8, coarse="means")
    )
    assert means.cost > 3 * exact.cost  # the narrower corridor of the means alone
    with pytest.raises(InputError, match="coarse plans 'min'"):
        HierarchicalSettings(coarse="min")


def test_hierarchical_snaps_like_exact(tmp_path: Path) -> None:
    cost = np.full((64, 64), 2.0, dtype=np.float32)
    cost[20:26, 20:26] = np.inf
    p, r = _write(tmp_path, cost)
    wp = _xy(r.grid, [(22, 22), (60, 60)])
    want = plan_route(r, wp, snap_radius_m=20)
    got, _ = plan_route_hierarchical(CostmapFile.open(p), wp, snap_radius_m=20)
    assert [s.to_cell for s in got.snaps] == [s.to_cell for s in want.snaps]
    assert got.cost == pytest.approx(want.cost, rel=1e-12)
    with pytest.raises(InputError, match="impassable cell"):
        plan_route_hierarchical(CostmapFile.open(p), wp)


def test_hierarchical_unreachable_leg_is_named(tmp_path: Path) -> None:
    cost = np.full((40, 40), 1.0, dtype=np.float32)
    cost[:, 20] = np.inf
    p, r = _write(tmp_path, cost)
    wp = _xy(r.grid, [(5, 5), (5, 35)])
    with pytest.raises(NoPathError, match="leg 1"):
        plan_route_hierarchical(CostmapFile.open(p), wp, settings=HierarchicalSettings(factor=4))


# ----------------------------------------------------------------------------- CLI
def test_plan_cli_planners(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cost = _costs(80, 80, 11, walls=0.1)
    p, r = _write(tmp_path, cost)
    cells = _passable(cost, np.random.default_rng(3), 3)
    x, y = r.grid.xy([c[0] for c in cells], [c[1] for c in cells])
    wp = tmp_path / "wp.csv"
    wp.write_text(
        "name,x,y\n" + "".join(f"w{i},{a},{b}\n" for i, (a, b) in enumerate(zip(x, y, strict=True)))
    )
    costs = {}
    for planner in ("exact", "hierarchical", "auto"):
        out = tmp_path / f"{planner}.geojson"
        args = ["plan", "--costmap", str(p), "--waypoints", str(wp), "-o", str(out)]
        assert main([*args, "--planner", planner, "--simplify", "20"]) == 0
        assert "planner)" in capsys.readouterr().err
        doc = json.loads(out.read_text())
        costs[planner] = doc["features"][0]["properties"]["cost"]
    assert costs["auto"] == costs["exact"] <= costs["hierarchical"] * (1 + 1e-12)
    bad = ["plan", "--costmap", str(p), "--waypoints", str(wp), "-o", str(tmp_path / "b.geojson")]
    assert main([*bad, "--planner", "fast"]) == 2
