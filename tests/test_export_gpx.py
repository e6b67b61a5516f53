"""GPX route export: planned routes written, parsed back with gpxpy and checked."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import gpxpy
import gpxpy.gpx
import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import CRS, Transformer

from trailblazer.errors import InputError, OutputExistsError
from trailblazer.export.bundle import EXPORT_NAMES, export_all
from trailblazer.export.route import route_features, write_route_geojson, write_route_gpx
from trailblazer.grid import GridSpec
from trailblazer.io.route_geojson import parse_route
from trailblazer.planning.route import plan_route
from trailblazer.raster import Raster

UTM32 = CRS.from_epsg(32632)
TO_UTM = Transformer.from_crs("EPSG:4326", UTM32, always_xy=True)
#: South-west corner of the synthetic costmaps (UTM 32N, North Bayreuth).
X0, Y0 = 683000.0, 5534000.0


def _costmap(cost: np.ndarray, res: float = 5.0) -> Raster:
    h, w = cost.shape
    g = GridSpec.from_bounds((X0, Y0, X0 + w * res, Y0 + h * res), res, UTM32)
    return Raster(cost.astype(np.float32), g, ("cost",), float("nan"))


def _zigzag(n: int = 200, every: int = 10) -> np.ndarray:
    """Walls across the map, open alternately at the east and the west end: a long path."""
    cost = np.ones((n, n))
    for i, r in enumerate(range(every, n - every + 1, every)):
        if i % 2:
            cost[r, 5:] = np.inf
        else:
            cost[r, :-5] = np.inf
    return cost


def _route(cost: np.ndarray, cells: list[tuple[int, int]], **kw: Any) -> dict[str, Any]:
    """Plan through cell waypoints (given in lon/lat, off the cell centres) and export."""
    cm = _costmap(cost)
    x, y = cm.grid.xy([c[0] for c in cells], [c[1] for c in cells])
    lon, lat = TO_UTM.transform(np.asarray(x) + 1.3, np.asarray(y) - 0.9, direction="INVERSE")
    route = plan_route(cm, np.stack([lon, lat], 1), crs="EPSG:4326")
    return route_features(route, **kw)


def _parse(path: Path) -> gpxpy.gpx.GPX:
    return gpxpy.parse(path.read_text(encoding="utf-8"))


def _ll(points: list[Any]) -> np.ndarray:
    return np.array([[p.longitude, p.latitude] for p in points], dtype=np.float64)


def _check(route: dict[str, Any], gpx: gpxpy.gpx.GPX, limit: int) -> None:
    """The GPX against the route's GeoJSON: waypoints, exact track, thinned route."""
    geom = parse_route(route)
    wp = np.stack([geom.waypoint_lon, geom.waypoint_lat], 1)
    line = np.stack([geom.lon, geom.lat], 1)
    assert len(gpx.waypoints) == len(wp)
    np.testing.assert_allclose(_ll(gpx.waypoints), wp, rtol=0, atol=1e-7)
    assert len(gpx.tracks) == 1 and len(gpx.tracks[0].segments) == 1
    trk = _ll(gpx.tracks[0].segments[0].points)
    assert trk.shape == line.shape
    np.testing.assert_allclose(trk, line, rtol=0, atol=1e-7)
    assert len(gpx.routes) == 1
    rte = _ll(gpx.routes[0].points)
    assert 2 <= len(rte) <= limit
    np.testing.assert_allclose(rte[[0, -1]], wp[[0, -1]], rtol=0, atol=1e-7)
    # Every waypoint is a route point, in order; the others are vertices of the line, in order.
    names = [p.name for p in gpx.routes[0].points]
    at = [i for i, n in enumerate(names) if n is not None]
    assert len(at) == len(wp)
    np.testing.assert_allclose(rte[at], wp, rtol=0, atol=1e-7)
    assert names[0] == gpx.waypoints[0].name and names[-1] == gpx.waypoints[-1].name
    vertices = iter(np.round(line, 7).tolist())
    others = [p for i, p in enumerate(np.round(rte, 7).tolist()) if i not in at]
    assert all(p in vertices for p in others)  # a subsequence of the line's vertices


# ------------------------------------------------------------------------------ content
def test_gpx_matches_geojson(tmp_path):
    rng = np.random.default_rng(3)
    route = _route(rng.uniform(1, 5, (60, 70)), [(5, 5), (50, 60), (30, 10)], names=["A", "B", "C"])
    gpx = _parse(write_route_gpx(route, tmp_path / "r.gpx", name="Test site"))
    _check(route, gpx, 250)
    assert [w.name for w in gpx.waypoints] == ["A", "B", "C"]
    assert gpx.version == "1.1" and gpx.creator == "Trailblazer" and gpx.name == "Test site"
    assert gpx.routes[0].name == "Test site" and "length" in gpx.routes[0].description
    geom = parse_route(route)
    if geom.lon.size <= 250:  # short enough: the route is the whole line
        assert len(gpx.routes[0].points) == geom.lon.size


def test_gpx_long_route_is_thinned(tmp_path):
    route = _route(_zigzag(), [(2, 2), (197, 197)])
    geom = parse_route(route)
    assert geom.lon.size > 1000
    gpx = _parse(write_route_gpx(route, tmp_path / "r.gpx"))
    _check(route, gpx, 250)
    rte = _ll(gpx.routes[0].points)
    assert len(rte) > 100  # the tolerance is narrowed, not just doubled past the limit
    # The thinned route stays within a cell (5 m) of every vertex of the exact path.
    sparse = shapely.LineString(np.stack(TO_UTM.transform(rte[:, 0], rte[:, 1]), 1))
    exact = shapely.points(np.stack(TO_UTM.transform(geom.lon, geom.lat), 1))
    assert shapely.distance(sparse, exact).max() < 5.0
    few = _parse(write_route_gpx(route, tmp_path / "few.gpx", max_route_points=20))
    _check(route, few, 20)


def test_gpx_route_through_every_waypoint_of_many_legs(tmp_path):
    cells = [(2, 2), (45, 190), (125, 30), (197, 197), (105, 100)]
    route = _route(_zigzag(), cells)
    for limit in (len(cells), 7, 50):
        gpx = _parse(write_route_gpx(route, tmp_path / f"r{limit}.gpx", max_route_points=limit))
        _check(route, gpx, limit)


def test_gpx_names_default_to_numbers(tmp_path, make_route):
    route = make_route([(11.56, 49.94), (11.58, 49.95), (11.59, 49.945)])
    gpx = _parse(write_route_gpx(route, tmp_path / "r.gpx"))
    _check(route, gpx, 250)
    assert [w.name for w in gpx.waypoints] == ["1", "2", "3"]
    assert [p.name for p in gpx.routes[0].points if p.name] == ["1", "2", "3"]


def test_gpx_without_legs_or_waypoints(tmp_path, make_route):
    """Routes read back from other tools: no legs (waypoints found along the line), or no
    waypoints at all (the route is the line's ends and what fits between)."""
    full = make_route([(11.56, 49.94), (11.58, 49.95), (11.59, 49.945)], n=400)
    no_legs = {
        **full,
        "features": [f for f in full["features"] if f["properties"]["kind"] != "leg"],
    }
    _check(no_legs, _parse(write_route_gpx(no_legs, tmp_path / "a.gpx", max_route_points=10)), 10)
    line_only = {
        **full,
        "features": [f for f in full["features"] if f["properties"]["kind"] == "route"],
    }
    gpx = _parse(write_route_gpx(line_only, tmp_path / "b.gpx", max_route_points=10))
    assert gpx.waypoints == [] and 2 <= len(gpx.routes[0].points) <= 10
    line = parse_route(line_only)
    np.testing.assert_allclose(
        _ll(gpx.routes[0].points)[[0, -1]],
        [[line.lon[0], line.lat[0]], [line.lon[-1], line.lat[-1]]],
    )


def test_gpx_same_route_same_bytes(tmp_path, make_route):
    route = make_route([(11.56, 49.94), (11.58, 49.95)])
    a = write_route_gpx(route, tmp_path / "a.gpx").read_bytes()
    assert a == write_route_gpx(route, tmp_path / "b.gpx").read_bytes()
    assert b"<time>" not in a


# ------------------------------------------------------------------------------ refusals
def test_gpx_refuses_bad_limits(tmp_path, make_route):
    route = make_route([(11.56, 49.94), (11.58, 49.95), (11.59, 49.945)])
    with pytest.raises(InputError, match="max_route_points must be at least 2"):
        write_route_gpx(route, tmp_path / "r.gpx", max_route_points=1)
    with pytest.raises(InputError, match="3 waypoints do not fit"):
        write_route_gpx(route, tmp_path / "r.gpx", max_route_points=2)
    assert list(tmp_path.iterdir()) == []


def test_gpx_refuses_overwrite(tmp_path, make_route):
    route = make_route([(11.56, 49.94), (11.58, 49.95)])
    p = tmp_path / "r.gpx"
    p.write_text("keep me")
    with pytest.raises(OutputExistsError, match="r.gpx"):
        write_route_gpx(route, p)
    assert p.read_text() == "keep me"
    write_route_gpx(route, p, overwrite=True)
    assert len(_parse(p).waypoints) == 2


# ------------------------------------------------------------------------------ bundle, CLI
def test_export_all_writes_gpx(tmp_path):
    rng = np.random.default_rng(5)
    cost = rng.uniform(1, 5, (60, 70))
    route = _route(cost, [(5, 5), (50, 60)])
    written = export_all(_costmap(cost), tmp_path / "site", route, pictures=False, title="Site")
    assert written["route_gpx"] == tmp_path / "site" / EXPORT_NAMES["route_gpx"]
    assert EXPORT_NAMES["route_gpx"] == "route.gpx"
    gpx = _parse(written["route_gpx"])
    _check(route, gpx, 250)
    assert gpx.routes[0].name == "Site"


def test_cli_export_route_gpx(tmp_path):
    import trailblazer.cli.export  # noqa: F401  (registers `trailblazer export`)
    from trailblazer.cli.main import main

    route = _route(_zigzag(), [(2, 2), (197, 197)])
    rp = write_route_geojson(route, tmp_path / "in.geojson")
    out = tmp_path / "r.gpx"
    assert main(["export", "route", str(rp), "-o", str(out)]) == 0
    _check(route, _parse(out), 250)
    assert main(["export", "route", str(rp), "-o", str(out)]) == 2  # exists
    few = tmp_path / "few.gpx"
    assert main(["export", "route", str(rp), "-o", str(few), "--max-route-points", "30"]) == 0
    _check(route, _parse(few), 30)
    bad = tmp_path / "bad.gpx"
    assert main(["export", "route", str(rp), "-o", str(bad), "--max-route-points", "1"]) == 2
    assert not bad.exists()


def test_console_script_writes_gpx(tmp_path, make_route):
    """``python -m trailblazer export route x.geojson -o x.gpx``: the installed command's path."""
    route = make_route([(11.56, 49.94), (11.58, 49.95)])
    rp = write_route_geojson(route, tmp_path / "in.geojson")
    out = tmp_path / "r.gpx"
    cmd = [sys.executable, "-m", "trailblazer", "export", "route", str(rp), "-o", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == str(out)
    _check(json.loads(rp.read_text()), _parse(out), 250)


# ------------------------------------------------------------------------------ property
@settings(max_examples=30, deadline=None)
@given(
    cells=st.lists(st.tuples(st.integers(0, 39), st.integers(0, 39)), min_size=2, max_size=6),
    limit=st.integers(2, 40),
)
def test_gpx_property_limit_and_waypoints(tmp_path_factory, cells, limit):
    """Any waypoints on a uniform costmap (repeats allowed): at most ``limit`` route points,
    every waypoint among them, in order, first and last at the ends."""
    limit = max(limit, len(cells))
    route = _route(np.ones((40, 40)), cells)
    path = tmp_path_factory.mktemp("gpx") / "r.gpx"
    _check(route, _parse(write_route_gpx(route, path, max_route_points=limit)), limit)
