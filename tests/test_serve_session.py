"""The planning session against whole-grid oracles (hypothesis): after any sequence of
observations, deletions and undos, its costs are the batch rule's on the whole grid
(:func:`apply_observations`, then the site's inflation) and its route costs what
:func:`plan_route` finds on them — the incremental repair is exact."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trailblazer.errors import InputError, NoPathError
from trailblazer.grid import GridSpec, transform_points
from trailblazer.io.geotiff import write_raster
from trailblazer.io.observations import make_observation, read_observations
from trailblazer.planning.inflation import inflate_costs
from trailblazer.planning.observations import apply_observations
from trailblazer.planning.route import plan_route
from trailblazer.raster import Raster
from trailblazer.serve.session import PlanningSession
from trailblazer.site.config import SiteConfig
from trailblazer.site.files import BuiltSite

GRID = GridSpec.from_bounds((680000, 5540000, 680500, 5540400), 10.0, "EPSG:32632")
WAYPOINTS_XY = [(680015.0, 5540385.0), (680250.0, 5540015.0), (680485.0, 5540385.0)]


@pytest.fixture(autouse=True)
def _rebuild_defaults():
    """Tests below may lower the rebuild thresholds; put them back after each."""
    import trailblazer.serve.session as ses

    saved = ses.REBUILD_FACTOR, ses.REBUILD_MIN_CELLS
    yield
    ses.REBUILD_FACTOR, ses.REBUILD_MIN_CELLS = saved


def _site(tmp_path, inflation_m):
    rng = np.random.default_rng(3)
    cost = (0.5 + rng.random(GRID.shape)).astype(np.float32)
    cost[18:21, 10:30] = np.inf  # a wall
    cost[5, 40] = np.nan  # no data: impassable
    costmap = write_raster(Raster(cost, GRID, ("cost",)), tmp_path / "costmap.tif")
    feats = write_raster(
        Raster(np.ones((1, *GRID.shape), np.float32), GRID, ("height",)), tmp_path / "features.tif"
    )
    cfg = SiteConfig(
        path=tmp_path / "site.toml", name="t", resolution=10.0, inflation_m=inflation_m
    )
    return BuiltSite(cfg, feats, costmap, None, tmp_path / "observations.geojson")


def _lonlat(xy):
    xs, ys = np.asarray(xy, dtype=float).T
    lon, lat = transform_points(xs, ys, GRID.crs, "EPSG:4326")
    return list(zip(lon.tolist(), lat.tolist(), strict=True))


def _box(x0, y0, w, h):
    ring = _lonlat([(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h), (x0, y0)])
    return {"type": "Polygon", "coordinates": [[list(p) for p in ring]]}


def _reference(session):
    model = session.model_costmap
    obs = apply_observations(model, session.observations, crs="EPSG:4326")
    costs = np.array(obs.band("cost"), dtype=np.float64)
    costs[np.isnan(costs)] = np.inf
    if session.site.config.inflation_m > 0:
        costs = inflate_costs(costs, session.site.config.inflation_m, cell_size=10.0)
    return costs


def _check(session):
    ref = _reference(session)
    np.testing.assert_array_equal(session.costs, ref)
    try:
        want = plan_route(Raster(ref, GRID, ("cost",)), session.waypoints, crs="EPSG:4326").cost
    except (NoPathError, InputError):
        want = None
    got = session.route.cost if session.route is not None else None
    if want is None:
        assert got is None and session.route_error
    else:
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


_op = st.one_of(
    st.tuples(
        st.just("add"),
        st.sampled_from(["impassable", "scale", "clear"]),
        st.floats(0.25, 8.0),
        st.integers(-50, 480),
        st.integers(-50, 380),
        st.integers(15, 250),
        st.integers(15, 250),
    ),
    st.tuples(st.just("delete"), st.integers(0, 5)),
    st.tuples(st.just("undo")),
    st.tuples(st.just("settle")),
)


@pytest.mark.parametrize(
    ("inflation_m", "rebuild_always"), [(0.0, False), (15.0, False), (0.0, True)]
)
@settings(max_examples=25, deadline=None, derandomize=True)
@given(ops=st.lists(_op, min_size=1, max_size=7))
def test_session_matches_whole_grid_oracle(tmp_path_factory, inflation_m, rebuild_always, ops):
    """``rebuild_always``: every leg gets an exact field made in the background after every
    plan, landing whenever it lands — results must not depend on it."""
    import trailblazer.serve.session as ses

    if rebuild_always:
        ses.REBUILD_FACTOR, ses.REBUILD_MIN_CELLS = -1, 0
    site = _site(tmp_path_factory.mktemp("s"), inflation_m)
    session = PlanningSession(site, waypoints=_lonlat(WAYPOINTS_XY))
    _check(session)
    for op in ops:
        if op[0] == "add":
            _, action, factor, x, y, w, h = op
            obs = make_observation(
                _box(680000 + x, 5540000 + y, w, h),
                action,
                factor=factor if action == "scale" else None,
            )
            try:
                session.add_observation(obs)
            except InputError:  # outside the site: refused, nothing changed
                pass
        elif op[0] == "delete" and session.observations:
            session.delete_observation(session.observations[op[1] % len(session.observations)].id)
        elif op[0] == "undo" and session.undo_available:
            session.undo()
        elif op[0] == "settle":
            session.settle()
        _check(session)
        saved = read_observations(site.observations) if site.observations.exists() else []
        assert [o.id for o in saved] == [o.id for o in session.observations]
    session.settle()
    _check(session)


def test_waypoint_edits_keep_the_oracle(tmp_path):
    site = _site(tmp_path, 0.0)
    session = PlanningSession(site, waypoints=_lonlat(WAYPOINTS_XY[:2]))
    session.add_observation(make_observation(_box(680200, 5540150, 100, 60), "impassable"))
    session.add_waypoint(*_lonlat([WAYPOINTS_XY[2]])[0])
    _check(session)
    session.move_waypoint(1, *_lonlat([(680300.0, 5540050.0)])[0])
    _check(session)
    assert len(session._fields) == 2  # one field per distinct leg goal, the old one dropped
    session.delete_waypoint(0)
    _check(session)
    assert session.undo() == "delete waypoint 1" and len(session.waypoints) == 3
    _check(session)


def test_time_estimate_and_speed(tmp_path):
    site = _site(tmp_path, 0.0)
    fast = PlanningSession(site, waypoints=_lonlat(WAYPOINTS_XY), speed_mps=4.0).state()
    slow = PlanningSession(site, waypoints=_lonlat(WAYPOINTS_XY), speed_mps=1.0).state()
    assert slow["total"]["time_s"] == pytest.approx(4 * fast["total"]["time_s"])
    cmin = np.nanmin(
        np.where(np.isfinite(fast_costs := _reference(PlanningSession(site))), fast_costs, np.nan)
    )
    assert fast["legs"][0]["time_s"] == pytest.approx(fast["legs"][0]["cost"] / cmin / 4.0)
    with pytest.raises(InputError, match="speed"):
        PlanningSession(site, speed_mps=0.0)
    # ground scaled below the model's cheapest is no faster than the speed (a factor of 0.001
    # made legs of 900 m/s)
    session = PlanningSession(site, waypoints=_lonlat(WAYPOINTS_XY), speed_mps=2.0)
    x0, y0, x1, y1 = session.grid.bounds
    session.add_observation(make_observation(_box(x0, y0, x1 - x0, y1 - y0), "scale", factor=1e-3))
    for leg in session.state()["legs"]:
        assert leg["time_s"] == pytest.approx(leg["length_m"] / 2.0), leg


def test_serve_imports_no_torch() -> None:
    """`trailblazer serve` loads the planner and the web app, not the network (≈ 300 MB)."""
    import subprocess
    import sys

    code = (
        "import sys; import trailblazer.serve.server, trailblazer.serve.page; "
        "assert 'torch' not in sys.modules and 'matplotlib' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
