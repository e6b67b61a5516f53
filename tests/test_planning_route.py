"""Routes through waypoints: legs, coordinates, snapping, simplification, profile, inflation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from skimage.draw import line as draw_line

from trailblazer.errors import CRSError, InputError, NoPathError
from trailblazer.grid import GridSpec
from trailblazer.planning.inflation import inflate, inflate_costs, obstacle_distance
from trailblazer.planning.route import cost_profile, plan_route, simplify_path
from trailblazer.planning.search import cost_to_go, plan_path, shortest_path
from trailblazer.raster import Raster


def _costmap(rng: np.random.Generator, h: int = 40, w: int = 50, res: float = 2.0) -> Raster:
    g = GridSpec.from_bounds(
        (500000, 4000000, 500000 + w * res, 4000000 + h * res), res, "EPSG:32632"
    )
    cost = rng.uniform(1, 5, (h, w))
    cost[10:30, 20] = np.inf
    return Raster(cost.astype(np.float32), g, ("cost",))


def test_route_legs_totals_and_coordinates(rng: np.random.Generator) -> None:
    cm = _costmap(rng)
    g = cm.grid
    cells = np.array([[5, 5], [35, 45], [20, 10]])
    x, y = g.xy(cells[:, 0], cells[:, 1])
    r = plan_route(cm, np.stack([x, y], 1))
    assert len(r.legs) == 2
    arr = cm.band("cost").astype(np.float64)
    for i, leg in enumerate(r.legs):
        ref = shortest_path(
            arr, tuple(cells[i]), tuple(cells[i + 1]), cell_size=(2.0, 2.0), method="dijkstra"
        )
        assert leg.cost == pytest.approx(ref.cost, rel=1e-9)
        assert leg.length_m == pytest.approx(ref.length, rel=1e-12)
    assert r.cost == pytest.approx(sum(leg.cost for leg in r.legs))
    assert r.length_m == pytest.approx(sum(leg.length_m for leg in r.legs))
    # route cells: legs joined without repeating the shared waypoint
    assert len(r.cells) == sum(len(leg.cells) for leg in r.legs) - 1
    # world and lon/lat coordinates round-trip to the cells
    rr, cc = g.rowcol(r.xy[:, 0], r.xy[:, 1])
    assert np.array_equal(np.stack([rr, cc], 1), r.cells)
    from trailblazer.grid import transform_points

    xb, yb = transform_points(r.lonlat[:, 0], r.lonlat[:, 1], "EPSG:4326", g.crs)
    np.testing.assert_allclose(np.stack([xb, yb], 1), r.xy, atol=1e-6)
    # lon/lat waypoints give the same route
    lon, lat = g.lonlat(cells[:, 0], cells[:, 1])
    r2 = plan_route(cm, np.stack([lon, lat], 1), crs="EPSG:4326")
    assert np.array_equal(r2.cells, r.cells)
    prof = r.profile
    assert prof.shape == (len(r.cells), 3)
    assert prof[-1, 0] == pytest.approx(r.length_m) and prof[-1, 2] == pytest.approx(r.cost)
    assert np.all(np.diff(prof[:, 0]) > 0)


def test_plan_path_raster_api(rng: np.random.Generator) -> None:
    cm = _costmap(rng)
    x, y = cm.grid.xy([2, 30], [2, 40])
    p = plan_path(cm, (x[0], y[0]), (x[1], y[1]))
    assert p.cells[0].tolist() == [2, 2] and p.cells[-1].tolist() == [30, 40]
    assert p.xy.shape == p.lonlat.shape == (len(p.cells), 2)


def test_a_costmap_off_true_scale_is_planned_with_a_warning(
    rng: np.random.Generator, caplog: pytest.LogCaptureFixture
) -> None:
    """Web Mercator at 50° N: lengths in its metres are 1.56× the ground's; say so."""
    cm = _costmap(rng)
    g = GridSpec.from_bounds((1285000, 6450000, 1285100, 6450080), 2.0, "EPSG:3857")
    merc = Raster(cm.data, g, ("cost",))
    x, y = g.xy([2, 30], [2, 40])
    with caplog.at_level("WARNING", logger="trailblazer.planning.search"):
        plan_path(merc, (x[0], y[0]), (x[1], y[1]))
    assert any(
        "55." in r.getMessage() and "off true scale" in r.getMessage() for r in caplog.records
    )
    caplog.clear()
    with caplog.at_level("WARNING", logger="trailblazer.planning.search"):
        plan_path(cm, *zip(*cm.grid.xy([2, 30], [2, 40]), strict=True))
    assert not caplog.records


def test_outside_names_the_point_to_the_centimetre(rng: np.random.Generator) -> None:
    """Coordinates were printed with 6 significant digits (5.54264e+06: 10 m lost)."""
    cm = _costmap(rng)
    with pytest.raises(InputError) as ei:
        plan_path(cm, (500010.25, 4000010.5), (500010.0, 4000123.45))
    msg = str(ei.value)
    assert "(500010, 4000123.45) is outside" in msg and "4000080 in WGS 84 / UTM zone 32N" in msg
    with pytest.raises(
        InputError, match=r"at \(9, 36.1\) in WGS 84, \(500000, 3995040.008\) in the costmap's CRS"
    ):
        plan_path(cm, (9.0, 36.1), (9.001, 36.1), crs="EPSG:4326")


def test_waypoints_on_the_far_edges_are_on_the_edge_cells(rng: np.random.Generator) -> None:
    # the east and south bounds were "outside the costmap" (cells are half-open)
    cm = _costmap(rng)
    left, bottom, right, top = cm.grid.bounds
    rows, cols = cm.grid.shape
    path = plan_path(cm, (left, top), (right, bottom))
    assert tuple(path.cells[0]) == (0, 0) and tuple(path.cells[-1]) == (rows - 1, cols - 1)
    with pytest.raises(InputError, match="outside"):
        plan_path(cm, (left, top), (right + 0.01, bottom))


def test_a_point_on_the_bounds_as_printed_is_on_the_grid() -> None:
    # the inverse transform of a UTM origin at 0.1 m cells errs by ~1e-9 of a cell: the
    # corner came out "outside the costmap (bounds ...)", with the same numbers as the bounds
    from trailblazer.planning.search import world_to_cells

    g = GridSpec.from_bounds((619546.1, 5327250.6, 619633.7, 5327548.8), 0.1, "EPSG:32632")
    rows, cols = g.shape
    corners = [(619633.7, 5327250.6), (619546.1, 5327548.8), (619633.7, 5327548.8)]
    cells = world_to_cells(g, corners)
    assert cells.tolist() == [[rows - 1, cols - 1], [0, 0], [0, cols - 1]]
    rng = np.random.default_rng(0)
    for _ in range(200):  # random UTM grids: every corner of the bounds is on a corner cell
        x0, y0 = rng.uniform(2e5, 8e5), rng.uniform(1e6, 9e6)
        res = float(rng.choice([0.1, 0.2, 0.5, 1.0, 30.0]))
        box = (x0, y0, x0 + res * rng.integers(5, 5000), y0 + res * rng.integers(5, 5000))
        g = GridSpec.from_bounds(box, res, "EPSG:32632")
        b = g.bounds
        world_to_cells(g, [(b[0], b[1]), (b[2], b[3]), (b[2], b[1]), (b[0], b[3])])


def _islands(res: float = 1.0) -> Raster:
    """60 x 60 of cost 1 with an impassable 9 x 9 block round (30, 30), a one-cell island
    at (30, 31) inside it, and a walled pocket of 3 x 3 cells at rows 10-12, cols 10-12."""
    cost = np.ones((60, 60), np.float32)
    cost[26:35, 26:35] = np.inf
    cost[30, 31] = 1.0  # the island, 1 cell from the block's centre; open ground 5 away
    cost[9:14, 9:14] = np.inf
    cost[10:13, 10:13] = 1.0
    g = GridSpec.from_bounds(
        (500000, 4000000, 500000 + 60 * res, 4000000 + 60 * res), res, "EPSG:32632"
    )
    return Raster(cost, g, ("cost",))


def test_snap_prefers_ground_that_leads_on_to_an_island() -> None:
    # plan --snap chose the nearest passable cell, a one-cell island: no path (exit 3)
    cm = _islands()
    x, y = cm.grid.xy([30, 50], [30, 50])
    r = plan_route(cm, np.stack([x, y], 1), snap_radius_m=6.0)
    (snap,) = r.snaps
    assert snap.to_cell != (30, 31) and 4.0 <= snap.distance_m <= 6.0
    assert r.legs[0].cost < np.inf
    # the island is still taken when nothing else lies within the radius
    with pytest.raises(NoPathError, match="leg 1"):
        plan_route(cm, np.stack([x, y], 1), snap_radius_m=2.0)


def test_snap_into_a_pocket_that_holds_the_other_waypoint() -> None:
    # both ends in the window: the walled pocket is where the other waypoint is, so it leads
    cm = _islands()
    x, y = cm.grid.xy([9, 11], [11, 11])  # (9, 11): the pocket's wall; (11, 11): inside it
    r = plan_route(cm, np.stack([x, y], 1), snap_radius_m=3.0)
    assert r.snaps[0].to_cell == (10, 11) and len(r.legs[0].cells) == 2
    # without the other waypoint in it, the pocket is an island and the open side wins
    x2, y2 = cm.grid.xy([9, 40], [11, 40])
    r2 = plan_route(cm, np.stack([x2, y2], 1), snap_radius_m=3.0)
    assert r2.snaps[0].to_cell == (8, 11)


def test_snap_on_a_costmap_file_leads_on_too(tmp_path) -> None:
    # an 11 x 11 island in a 15 x 15 block: within the radius alone it reaches the window's
    # edge, so the file's window must hold the margin too (the grown read)
    from trailblazer.io.geotiff import write_raster
    from trailblazer.planning.route_file import plan_route_file

    cost = np.ones((200, 200), np.float32)
    cost[93:108, 93:108] = np.inf
    cost[95:106, 95:106] = 1.0
    g = GridSpec.from_bounds((500000, 4000000, 500200, 4000200), 1.0, "EPSG:32632")
    write_raster(Raster(cost, g, ("cost",)), tmp_path / "c.tif")
    x, y = g.xy([100, 20], [106, 20])
    for planner in ("exact", "hierarchical"):
        r = plan_route_file(
            tmp_path / "c.tif", np.stack([x, y], 1), planner=planner, snap_radius_m=3.0
        ).route
        assert r.snaps[0].to_cell == (100, 108), planner


def test_route_errors(rng: np.random.Generator) -> None:
    cm = _costmap(rng)
    g = cm.grid
    x, y = g.xy([5, 20], [5, 20])  # (20, 20) is impassable
    with pytest.raises(InputError, match="at least 2"):
        plan_route(cm, [[x[0], y[0]]])
    with pytest.raises(InputError, match="waypoint 2 .*outside"):
        plan_route(cm, [[x[0], y[0]], [x[0] - 1000, y[0]]])
    with pytest.raises(InputError, match="waypoint 2 .*impassable.*snap"):
        plan_route(cm, [[x[0], y[0]], [x[1], y[1]]])
    r = plan_route(cm, [[x[0], y[0]], [x[1], y[1]]], snap_radius_m=3.0)
    assert len(r.snaps) == 1 and r.snaps[0].waypoint == 1 and r.snaps[0].distance_m == 2.0
    assert np.isfinite(cm.band("cost")[tuple(r.waypoint_cells[1])])
    walled = cm.band("cost").copy()
    walled[:, 20] = np.inf
    cm2 = Raster(walled, g, ("cost",))
    x2, y2 = g.xy([5, 5, 5], [5, 10, 40])
    with pytest.raises(NoPathError, match="leg 2"):
        plan_route(cm2, np.stack([x2, y2], 1))
    neg = cm.band("cost").copy()
    neg[0, 0] = -1
    with pytest.raises(InputError, match="negative"):
        plan_route(Raster(neg, g, ("cost",)), np.stack([x2, y2], 1)[:2])
    geo = GridSpec.from_bounds((11.0, 50.0, 11.01, 50.01), 0.001, "EPSG:4326")
    with pytest.raises(CRSError, match="geographic"):
        plan_route(Raster(np.ones(geo.shape), geo, ("cost",)), [[11.001, 50.001], [11.008, 50.008]])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(2.0, 30.0))
def test_simplify_never_cuts_costlier_cells(seed: int, spacing: float) -> None:
    rng = np.random.default_rng(seed)
    cost = rng.uniform(1, 10, (30, 30))
    cost[rng.random(cost.shape) < 0.15] = np.inf
    free = np.argwhere(np.isfinite(cost))
    s, g = free[0], free[-1]
    field = cost_to_go(cost, [g])
    if not np.isfinite(field[s[0], s[1]]):
        return
    p = shortest_path(cost, tuple(s), tuple(g))
    keep = simplify_path(p.cells, cost, spacing)
    assert keep[0] == 0 and keep[-1] == len(p.cells) - 1 and np.all(np.diff(keep) > 0)
    along = cost_profile(p.cells, cost[p.cells[:, 0], p.cells[:, 1]])[:, 0]
    for a, b in itertools.pairwise(keep):
        assert b == a + 1 or along[b] - along[a] <= spacing + 1e-9
        rr, cc = draw_line(*p.cells[a], *p.cells[b])
        seg = cost[rr, cc]
        replaced = cost[p.cells[a : b + 1, 0], p.cells[a : b + 1, 1]]
        assert np.all(np.isfinite(seg)) and seg.max() <= replaced.max()


def test_inflation_radius_in_metres() -> None:
    cost = np.ones((21, 21))
    cost[10, 10] = np.inf
    out = inflate_costs(cost, 4.0, cell_size=2.0)
    d = obstacle_distance(cost, 2.0)
    assert np.array_equal(~np.isfinite(out), d <= 4.0)
    assert (~np.isfinite(out)).sum() == 13  # centre distance <= 2 cells
    pen = inflate_costs(cost, 2.0, cell_size=2.0, decay_distance=6.0, penalty=2.0)
    assert pen[10, 11] == np.inf and pen[10, 12] == pytest.approx(1 + 2 * np.exp(-3 * 2 / 6))
    assert pen[10, 20] == 1.0
    g = GridSpec.from_bounds((0, 0, 42, 42), 2.0, "EPSG:32632")
    r = inflate(Raster(cost, g, ("cost",)), 4.0)
    assert np.array_equal(r.band("cost"), out)
    with pytest.raises(InputError):
        inflate_costs(cost, -1.0)


def test_profile_is_the_planners_move_costs(rng: np.random.Generator) -> None:
    """The profile's columns are the cumulative step lengths and move costs of the planner."""
    from trailblazer.planning.search import move_costs, path_cost, path_length, step_lengths

    cm = _costmap(rng)
    g = cm.grid
    cells = np.array([[5, 5], [35, 45], [20, 10]])
    x, y = g.xy(cells[:, 0], cells[:, 1])
    for method in ("astar", "dijkstra"):
        r = plan_route(cm, np.stack([x, y], 1), method=method)
        prof = r.profile
        np.testing.assert_array_equal(prof[:, 0], np.r_[0.0, np.cumsum(step_lengths(r.cells, 2.0))])
        np.testing.assert_array_equal(
            prof[1:, 2], np.cumsum(move_costs(r.cells, r.cell_costs, 2.0))
        )
        arr = cm.band("cost").astype(np.float64)
        assert path_cost(arr, r.cells, 2.0) == pytest.approx(r.cost, rel=1e-12)
        assert path_length(r.cells, 2.0) == pytest.approx(r.length_m, rel=1e-12)
        for leg in r.legs:
            assert path_length(leg.cells, 2.0) == leg.length_m


def test_route_no_path_names_the_leg_for_both_methods(rng: np.random.Generator) -> None:
    cm = _costmap(rng)
    cost = np.array(cm.band("cost"), dtype=np.float64)
    cost[:, 25] = np.inf  # a wall across the map
    walled = Raster(cost, cm.grid, ("cost",))
    cells = np.array([[5, 5], [6, 10], [35, 45], [20, 40]])
    x, y = cm.grid.xy(cells[:, 0], cells[:, 1])
    for method in ("astar", "dijkstra"):
        with pytest.raises(NoPathError, match=r"leg 2 \(waypoint 2 -> waypoint 3\)"):
            plan_route(walled, np.stack([x, y], 1), method=method)


def test_names_are_one_per_waypoint() -> None:
    """A short names list was accepted, then failed with an IndexError naming a leg."""
    g = GridSpec.from_bounds((0, 0, 50, 30), 10, "EPSG:32632")
    cost = np.ones((3, 5))
    cost[:, 2] = np.inf
    with pytest.raises(InputError, match="1 names for 2 waypoints"):
        plan_route(Raster(cost, g, ("cost",)), [(5, 25), (45, 5)], names=["a"])
    route = plan_route(Raster(np.ones((3, 5)), g, ("cost",)), [(5, 25), (45, 5)], names=["a", "b"])
    assert len(route.legs) == 1


def test_non_numeric_waypoints_are_input_errors(rng: np.random.Generator) -> None:
    """``("a", 1)`` was numpy's bare ValueError from every planning call."""
    cm = _costmap(rng)
    x, y = cm.grid.xy([5], [5])
    good = (float(x[0]), float(y[0]))
    with pytest.raises(InputError, match="waypoints must be numbers.*'a'"):
        plan_route(cm, [("a", 1.0), good])
    with pytest.raises(InputError, match="points must be numbers"):
        plan_path(cm, ("a", "b"), good)
    with pytest.raises(InputError, match="points must be numbers"):
        plan_path(cm, good, None)  # type: ignore[arg-type]


def test_a_leg_of_zero_length_is_warned_of(rng: np.random.Generator, caplog) -> None:  # type: ignore[no-untyped-def]
    cm = _costmap(rng)
    x, y = cm.grid.xy([5, 5, 30], [5, 5, 40])
    with caplog.at_level("WARNING", logger="trailblazer.planning.route"):
        route = plan_route(cm, np.stack([x, y], 1), names=["a", "b", "c"])
    assert len(route.legs) == 2 and route.legs[0].length_m == 0.0
    assert "a and b are on the same cell (row 5, col 5)" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="trailblazer.planning.route"):
        plan_route(cm, np.stack([x, y], 1)[1:])
    assert "same cell" not in caplog.text
