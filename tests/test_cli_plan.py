"""``trailblazer plan`` / ``update`` through the real entry point."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trailblazer.cli.main import main
from trailblazer.grid import GridSpec, Window, transform_points
from trailblazer.io.geotiff import read_raster, write_raster
from trailblazer.planning.search import shortest_path
from trailblazer.raster import Raster


@pytest.fixture
def site(tmp_path: Path) -> tuple[Path, GridSpec, np.ndarray]:
    rng = np.random.default_rng(7)
    cost = rng.uniform(1, 4, (40, 60)).astype(np.float32)
    cost[5:35, 30] = np.nan  # a wall with gaps at the top and bottom
    g = GridSpec.from_bounds((600000, 5000000, 600120, 5000080), 2.0, "EPSG:32632")
    p = tmp_path / "cost.tif"
    write_raster(Raster(cost, g, ("cost",), nodata=float("nan")), p)
    return p, g, cost


def plan(costmap: Path, waypoints: Path, out: Path, *options: object) -> int:
    """``trailblazer plan --costmap COSTMAP --waypoints WP -o OUT OPTIONS``: the exit code."""
    args = ["--costmap", costmap, "--waypoints", waypoints, "-o", out, *options]
    return main(["plan", *(str(a) for a in args)])


def update(costmap: Path, observation: Path, out: Path, *options: object) -> int:
    """``trailblazer update --costmap COSTMAP --observation OBS -o OUT OPTIONS``: the exit code."""
    args = ["--costmap", costmap, "--observation", observation, "-o", out, *options]
    return main(["update", *(str(a) for a in args)])


def _csv(path: Path, g: GridSpec, cells: list[tuple[int, int]]) -> Path:
    x, y = g.xy([c[0] for c in cells], [c[1] for c in cells])
    path.write_text(
        "name,x,y\n" + "".join(f"w{i},{a},{b}\n" for i, (a, b) in enumerate(zip(x, y, strict=True)))
    )
    return path


def test_plan_csv_and_geojson(site, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    cm, g, cost = site
    wp = _csv(tmp_path / "wp.csv", g, [(20, 5), (20, 55), (2, 2)])
    out = tmp_path / "route.geojson"
    assert plan(cm, wp, out, "--simplify", "10") == 0
    doc = json.loads(out.read_text())
    kinds = [f["properties"]["kind"] for f in doc["features"]]
    assert kinds.count("route") == 1 and kinds.count("leg") == 2 and kinds.count("waypoint") == 3
    assert "vehicle_waypoint" in kinds
    route = doc["features"][0]
    ref = [
        shortest_path(
            np.where(np.isnan(cost), np.inf, cost).astype(np.float64), a, b, cell_size=2.0
        ).cost
        for a, b in [((20, 5), (20, 55)), ((20, 55), (2, 2))]
    ]
    assert route["properties"]["cost"] == pytest.approx(sum(ref), rel=1e-9)
    lon, lat = np.array(route["geometry"]["coordinates"]).T
    assert 8 < lon.min() < lon.max() < 11 and 45 < lat.min() < lat.max() < 46
    # the same waypoints as a WGS 84 GeoJSON give the same route
    wlon, wlat = g.lonlat([20, 20, 2], [5, 55, 2])
    gj = tmp_path / "wp.geojson"
    gj.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {},
                        "geometry": {"type": "Point", "coordinates": [a, b]},
                    }
                    for a, b in zip(wlon, wlat, strict=True)
                ],
            }
        )
    )
    out2 = tmp_path / "route2.geojson"
    assert plan(cm, gj, out2) == 0
    doc2 = json.loads(out2.read_text())
    assert doc2["features"][0]["geometry"] == route["geometry"]
    # an existing output is not replaced without --overwrite
    assert plan(cm, gj, out2) == 2


@pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")
def test_plan_bad_inputs(site, tmp_path: Path, capsys, write_geotiff) -> None:  # type: ignore[no-untyped-def]
    cm, g, cost = site
    out = tmp_path / "r.geojson"

    def run(wp: Path, *extra: str) -> int:
        return plan(cm, wp, out, *extra)

    x, y = g.xy(20, 5)
    outside = tmp_path / "out.csv"
    outside.write_text(f"x,y\n{x},{y}\n{x + 5000},{y}\n")
    assert run(outside) == 2 and "waypoint 2" in capsys.readouterr().err
    assert run(_csv(tmp_path / "wall.csv", g, [(20, 5), (20, 30)])) == 2
    assert "impassable" in capsys.readouterr().err
    assert run(tmp_path / "wall.csv", "--snap", "2.5") == 0
    assert "snapped" in capsys.readouterr().err
    out.unlink()
    assert run(_csv(tmp_path / "one.csv", g, [(20, 5)])) == 2
    assert "at least 2" in capsys.readouterr().err
    # an unreachable leg: exit 3 naming the leg, no route written
    closed = cost.copy()
    closed[:, 30] = np.nan
    cm2 = tmp_path / "closed.tif"
    write_raster(Raster(closed, g, ("cost",), nodata=float("nan")), cm2)
    wp = _csv(tmp_path / "wp.csv", g, [(20, 5), (10, 10), (20, 55)])
    rc = plan(cm2, wp, out)
    assert rc == 3 and "leg 2" in capsys.readouterr().err and not out.exists()
    neg = cost.copy()
    neg[0, 0] = -1
    cm3 = tmp_path / "neg.tif"
    write_raster(Raster(neg, g, ("cost",), nodata=float("nan")), cm3)
    assert plan(cm3, wp, out) == 2
    assert "negative" in capsys.readouterr().err and not out.exists()
    nocrs = write_geotiff(tmp_path / "nocrs.tif", np.ones((1, 10, 10), np.float32))
    assert plan(nocrs, wp, out) == 2
    assert "CRS" in capsys.readouterr().err and not out.exists()
    assert not list(tmp_path.glob(".r.geojson*"))


def test_update_replans(site, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    cm, g, cost = site
    wp = _csv(tmp_path / "wp.csv", g, [(2, 5), (2, 55)])
    r1 = tmp_path / "r1.geojson"
    assert plan(cm, wp, r1) == 0
    # block the top gap of the wall with a polygon given in lon/lat
    x0, y0 = g.xy(0, 30, offset="ul")
    x1, y1 = g.xy(5, 31, offset="ul")

    lon, lat = transform_points(
        [x0 - 4, x1 + 4, x1 + 4, x0 - 4, x0 - 4],
        [y0 + 1, y0 + 1, y1, y1, y0 + 1],
        g.crs,
        "EPSG:4326",
    )
    poly = tmp_path / "obs.geojson"
    poly.write_text(
        json.dumps(
            {
                "type": "Feature",
                "properties": {},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[a, b] for a, b in zip(lon, lat, strict=True)]],
                },
            }
        )
    )
    out = tmp_path / "cost2.tif"
    r2 = tmp_path / "r2.geojson"
    assert update(cm, poly, out, "--waypoints", wp, "--route", r2) == 0
    upd = read_raster(out).band("cost")
    assert np.all(~np.isfinite(upd[0:5, 30]))
    c1 = json.loads(r1.read_text())["features"][0]["properties"]["cost"]
    c2 = json.loads(r2.read_text())["features"][0]["properties"]["cost"]
    assert c2 > c1
    # raster observation with the max rule
    obs = np.full((10, 10), 50.0, np.float32)
    og = g.subgrid(Window(15, 10, 10, 10))
    ot = tmp_path / "obs.tif"
    write_raster(Raster(obs, og, ("cost",)), ot)
    out3 = tmp_path / "cost3.tif"
    assert update(cm, ot, out3, "--rule", "max") == 0
    c3 = read_raster(out3).band("cost")
    assert np.all(c3[15:25, 10:20] == 50.0)
    assert np.array_equal(c3[:15], cost[:15], equal_nan=True)  # unknown cells stay unknown


def test_update_keeps_unknown_cells_and_other_bands(site, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """No-data stays no-data (plan --unknown-cost still applies), a multi-band costmap keeps
    its bands: a field test found both turned into one band, the unknown cells impassable."""
    _, g, cost = site
    multi = tmp_path / "multi.tif"
    write_raster(
        Raster(np.stack([cost, 2 * cost]), g, ("cost", "risk"), nodata=float("nan")), multi
    )
    obs = tmp_path / "obs.tif"
    og = g.subgrid(Window(0, 28, 10, 4))  # covers the top of the wall (NaN) and its sides
    write_raster(Raster(np.full((10, 4), 7.0, np.float32), og, ("cost",)), obs)
    out = tmp_path / "u.tif"
    assert update(multi, obs, out, "--band", "risk", "--rule", "max") == 0
    u = read_raster(out)
    assert u.band_names == ("cost", "risk")
    assert np.array_equal(u.band("cost"), cost, equal_nan=True)
    risk = u.band("risk")
    assert np.all(risk[0:10, 28:32] == np.fmax(2 * cost[0:10, 28:32], 7.0))  # covered: no NaN
    assert np.array_equal(risk[10:], 2 * cost[10:], equal_nan=True)  # the rest of the wall
    assert np.isnan(risk[20, 30]) and math.isnan(u.nodata)  # type: ignore[arg-type]


def test_update_unknown_cells_take_the_observed_band(site, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Blending into unknown cells takes the observation's cost band, not its weights band."""
    cm, g, _ = site
    og = g.subgrid(Window(0, 28, 10, 4))
    weights, risk = np.full((10, 4), 0.5, np.float32), np.full((10, 4), 7.0, np.float32)
    obs = tmp_path / "obs.tif"
    write_raster(Raster(np.stack([weights, risk]), og, ("weight", "risk")), obs)
    out = tmp_path / "u.tif"
    assert update(cm, obs, out, "--rule", "blend", "--confidence", "1") == 0
    u = read_raster(out).band("cost")
    assert np.all(u[5:10, 30] == 0.5)  # the first band, as before (no confidence band named)
    from trailblazer.planning.incremental import update_costmap

    upd, _ = update_costmap(read_raster(cm), read_raster(obs), rule="blend", confidence="weight")
    wall = upd.band("cost")[5:10, 30]  # unknown (NaN) before: the risk band, not the weights
    assert np.all(wall == 7.0)


def test_update_applies_an_observations_file(site, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A site's observations.geojson (as serve writes it) is scaled / cleared / made
    impassable by its actions, not read as impassable polygons."""
    from trailblazer.io.observations import make_observation, write_observations

    cm, g, cost = site
    x0, y0 = g.xy(10, 5, offset="ul")
    x1, y1 = g.xy(20, 15, offset="ul")
    lon, lat = transform_points([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], g.crs, "EPSG:4326")
    ring = [[a, b] for a, b in zip(lon, lat, strict=True)]
    doc = tmp_path / "observations.geojson"
    write_observations(
        [make_observation({"type": "Polygon", "coordinates": [ring]}, "scale", factor=0.5)], doc
    )
    out = tmp_path / "u.tif"
    assert update(cm, doc, out) == 0
    u = read_raster(out).band("cost")
    assert np.allclose(u[10:20, 5:15], 0.5 * cost[10:20, 5:15])
    assert np.array_equal(u[:10], cost[:10], equal_nan=True)


def test_a_route_file_as_waypoints_gives_its_waypoints(site, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A route GeoJSON (legs and waypoints) replans through its waypoints, not through every
    vertex of its lines (a field test got 573 legs for a 2-leg route)."""
    from trailblazer.io.waypoints import read_waypoints

    cm, g, _ = site
    wp = _csv(tmp_path / "wp.csv", g, [(2, 5), (20, 20), (2, 55)])
    r1 = tmp_path / "r1.geojson"
    assert plan(cm, wp, r1) == 0
    again = read_waypoints(r1)
    assert len(again.xy) == 3
    sparse = tmp_path / "sparse.geojson"  # with vehicle waypoints it was "3 LineStrings"
    assert plan(cm, wp, sparse, "--simplify", "10") == 0
    assert "vehicle_waypoint" in sparse.read_text()
    np.testing.assert_array_equal(read_waypoints(sparse).xy, again.xy)
    r2 = tmp_path / "r2.geojson"
    assert plan(cm, r1, r2) == 0
    legs = [f for f in json.loads(r2.read_text())["features"] if f["properties"]["kind"] == "leg"]
    assert len(legs) == 2
    lines = {
        "type": "FeatureCollection",
        "features": [
            f
            for f in json.loads(r1.read_text())["features"]
            if f["geometry"]["type"] == "LineString"
        ],
    }
    only_lines = tmp_path / "lines.geojson"
    only_lines.write_text(json.dumps(lines))
    assert plan(cm, only_lines, tmp_path / "r3.geojson") == 2  # 3 LineStrings, no Point


@pytest.mark.parametrize("spacing", ["0", "-1", "nan"])
def test_plan_simplify_checked_first(site, tmp_path: Path, spacing: str) -> None:  # type: ignore[no-untyped-def]
    """--simplify 0 was silently ignored, -1 refused only after the planning."""
    cm, g, _ = site
    wp = _csv(tmp_path / "wp.csv", g, [(2, 5), (2, 55)])
    assert plan(cm, wp, tmp_path / "r.geojson", "--simplify", spacing) == 2
    assert not (tmp_path / "r.geojson").exists()


def test_update_names_the_file_with_negative_costs(site, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    cm, g, cost = site
    neg = tmp_path / "neg.tif"
    write_raster(Raster(np.where(np.isnan(cost), 1.0, -cost), g, ("cost",)), neg)
    assert update(cm, neg, tmp_path / "u.tif") == 2
    assert "neg.tif: observation band 'cost' has 2370 negative cost(s)" in capsys.readouterr().err
    zero = tmp_path / "zero.tif"  # update wrote it in, and plan refused the result
    write_raster(Raster(np.zeros_like(cost)[np.newaxis], g, ("cost",)), zero)
    assert update(cm, zero, tmp_path / "u.tif") == 2
    assert "zero.tif: it brings costs of 0 into" in capsys.readouterr().err
    assert update(neg, cm, tmp_path / "u.tif") == 2
    err = capsys.readouterr().err
    assert "neg.tif: costmap band 'cost':" in err and "np.float64" not in err
    assert not (tmp_path / "u.tif").exists()


def test_update_refuses_a_polygon_whose_edges_cross(site, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """A bow-tie polygon is refused, as serve refuses it (update closed 754 cells of one)."""
    cm, g, _ = site
    x, y = g.xy([5, 35, 5, 35, 5], [5, 20, 20, 5, 5])  # corners crossing in the middle
    lon, lat = transform_points(x, y, g.crs, "EPSG:4326")
    ring = [[a, b] for a, b in zip(lon.tolist(), lat.tolist(), strict=True)]
    bow = tmp_path / "bow.geojson"
    bow.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    assert update(cm, bow, tmp_path / "u.tif") == 2
    err = capsys.readouterr().err
    assert "bow.geojson: feature 0: the polygon is not valid (Self-intersection" in err, err
    assert not (tmp_path / "u.tif").exists()


def test_plan_imports_no_torch() -> None:
    code = (
        "import sys; from trailblazer.cli.main import main; main(['plan', '--help']); "
        "import trailblazer.planning.route, trailblazer.planning.incremental; "
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_vehicle_waypoints_reach_every_route_format(site, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """plan --simplify's vehicle waypoints were in the GeoJSON only: the KML, GPX and
    GeoPackage now carry them, in order, at the GeoJSON's places."""
    import xml.etree.ElementTree as ET

    import gpxpy
    import pyogrio

    from trailblazer.export.route import write_route_gpkg, write_route_gpx, write_route_kml

    cm, g, _ = site
    wp = _csv(tmp_path / "wp.csv", g, [(2, 5), (20, 20), (2, 55)])
    r = tmp_path / "r.geojson"
    assert plan(cm, wp, r, "--simplify", "10") == 0
    doc = json.loads(r.read_text())
    want = np.array(
        [
            f["geometry"]["coordinates"]
            for f in sorted(doc["features"], key=lambda f: f["properties"].get("index", 0))
            if f["properties"]["kind"] == "vehicle_waypoint"
        ]
    )
    assert len(want) >= 3
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.parse(write_route_kml(doc, tmp_path / "r.kml")).getroot()
    folders = {f.findtext("k:name", namespaces=ns): f for f in root.iter(f"{{{ns['k']}}}Folder")}
    kml = [
        [float(v) for v in m.findtext("k:Point/k:coordinates", namespaces=ns).split(",")[:2]]
        for m in folders["vehicle waypoints"].findall("k:Placemark", ns)
    ]
    np.testing.assert_allclose(kml, want, atol=1e-7)
    gpx = gpxpy.parse(write_route_gpx(doc, tmp_path / "r.gpx").read_text())
    assert [rt.name for rt in gpx.routes] == [
        "Trailblazer route",
        "Trailblazer route (vehicle waypoints)",
    ]
    got = [[p.longitude, p.latitude] for p in gpx.routes[1].points]
    np.testing.assert_allclose(got, want, atol=1e-7)
    gp = write_route_gpkg(doc, tmp_path / "r.gpkg")
    layer = pyogrio.read_dataframe(gp, layer="vehicle_waypoints")
    np.testing.assert_allclose(np.column_stack([layer.lon, layer.lat]), want)
    assert layer.index.size == len(want) and list(layer["index"]) == list(range(1, len(want) + 1))
