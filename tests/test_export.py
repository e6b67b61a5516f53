"""Exports: every file is written, read back with an independent reader and checked."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pyogrio
import pytest
import rasterio
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image
from pyproj import CRS, Geod, Transformer

from trailblazer.errors import (
    CRSError,
    InputError,
    InputFileError,
    OptionalDependencyError,
    OutputExistsError,
)
from trailblazer.export.bundle import (
    EXPORT_NAMES,
    export_all,
    write_costmap_cog,
    write_html_map,
    write_route_figure,
)
from trailblazer.export.nav2 import (
    occupancy_from_costmap,
    publish_occupancy_grid,
    write_nav2_map,
    write_occupancy_json,
)
from trailblazer.export.route import (
    write_route_csv,
    write_route_geojson,
    write_route_gpkg,
    write_route_gpx,
    write_route_kml,
)
from trailblazer.grid import GridSpec
from trailblazer.io.geotiff import write_raster
from trailblazer.io.route_geojson import parse_route, read_route_geojson
from trailblazer.raster import Raster

GEOD = Geod(ellps="WGS84")
UTM32 = CRS.from_epsg(32632)
#: Waypoints given in lon/lat (North Bayreuth), the reference for the < 1 m checks.
WAYPOINTS = [(11.5612345, 49.9412345), (11.5834567, 49.9523456), (11.5956789, 49.9456789)]


def make_costmap(
    rng: np.random.Generator, shape: tuple[int, int] = (300, 260), res: float = 10.0
) -> Raster:
    """A UTM 32N costmap with random costs, an impassable block and an unknown block."""
    g = GridSpec.from_bounds(
        (683000.0, 5534000.0, 683000.0 + shape[1] * res, 5534000.0 + shape[0] * res), res, UTM32
    )
    cost = (1.0 + 9.0 * rng.random(g.shape)).astype(np.float32)
    cost[100:120, 30:200] = np.inf
    cost[:7, :11] = np.nan  # north-west corner unknown: catches flipped rows/cols
    return Raster(cost, g, ("cost",), float("nan"))


@pytest.fixture
def costmap(rng: np.random.Generator) -> Raster:
    return make_costmap(rng)


@pytest.fixture
def route(make_route) -> dict:
    return make_route(WAYPOINTS)


def dist_m(lon1, lat1, lon2, lat2) -> np.ndarray:
    _, _, d = GEOD.inv(np.asarray(lon1), np.asarray(lat1), np.asarray(lon2), np.asarray(lat2))
    return np.asarray(d)


# ------------------------------------------------------------------------------ route parsing
def test_parse_route_parts(route):
    g = parse_route(route)
    assert g.waypoint_index.tolist() == [0, 1, 2]
    assert [leg.index for leg in g.legs] == [0, 1]
    assert g.lon.size == 12 + 11
    np.testing.assert_allclose(g.waypoint_lon, [w[0] for w in WAYPOINTS])


def _collection(*features: tuple[dict[str, Any], str, list[Any]]) -> dict[str, Any]:
    """A GeoJSON FeatureCollection of ``(properties, geometry type, coordinates)``."""
    return {
        "type": "FeatureCollection",
        "features": [
            {"type": "Feature", "properties": p, "geometry": {"type": t, "coordinates": c}}
            for p, t, c in features
        ],
    }


LEG_0 = {"kind": "leg", "index": 0}


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"type": "Feature"}, "FeatureCollection"),
        (_collection(), "no feature of kind"),
        (
            _collection(({"kind": "route"}, "LineString", [[683000, 5534000], [683100, 5534000]])),
            "not WGS 84",
        ),
        (
            _collection(
                (LEG_0, "LineString", [[11, 50], [11.1, 50]]),
                (LEG_0, "LineString", [[11.1, 50], [11.2, 50]]),
            ),
            "repeat",
        ),
        (
            _collection(({"kind": "waypoint", "index": 0}, "LineString", [[11, 50], [11.1, 50]])),
            "Point",
        ),
    ],
)
def test_parse_route_rejects(bad, match):
    with pytest.raises(InputError, match=match):
        parse_route(bad)


def test_read_route_geojson_errors(tmp_path, check_read_errors):
    check_read_errors(read_route_geojson, tmp_path, ".geojson", "{not json", missing="not found")


# ------------------------------------------------------------------------------ GeoTIFF
def test_cog_roundtrip(tmp_path, costmap):
    p = write_costmap_cog(costmap, tmp_path / "cost.tif")
    with rasterio.open(p) as ds:
        assert ds.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert CRS.from_wkt(ds.crs.to_wkt()).to_epsg() == 32632
        assert ds.transform.almost_equals(costmap.grid.transform)
        assert ds.descriptions == ("cost",)
        assert ds.overviews(1), "a COG of this size has overviews"
        assert np.isnan(ds.nodata)
        data = ds.read(1)
    src = costmap.band("cost")
    assert np.array_equal(np.isnan(data), np.isnan(src))
    assert np.array_equal(np.isinf(data), np.isinf(src))
    ok = np.isfinite(src)
    np.testing.assert_array_equal(data[ok], src[ok])
    # A waypoint given in lon/lat lands on the cell that holds it.
    tr = Transformer.from_crs(4326, 32632, always_xy=True)
    x, y = tr.transform(*WAYPOINTS[0])
    with rasterio.open(p) as ds:
        r, c = ds.index(x, y)
    assert (r, c) == tuple(int(v) for v in costmap.grid.rowcol(x, y))


# ------------------------------------------------------------------------------ vector formats
def test_geojson_roundtrip(tmp_path, route):
    p = write_route_geojson(route, tmp_path / "route.geojson")
    doc = json.loads(p.read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    info = pyogrio.read_info(p)
    assert CRS.from_user_input(info["crs"]).to_epsg() == 4326
    wps = [f for f in doc["features"] if f["properties"]["kind"] == "waypoint"]
    lon = [f["geometry"]["coordinates"][0] for f in wps]
    lat = [f["geometry"]["coordinates"][1] for f in wps]
    assert np.all(dist_m(lon, lat, *zip(*WAYPOINTS, strict=True)) < 1.0)
    assert read_route_geojson(p) == doc


def test_geojson_refuses_nan(tmp_path, route):
    route["features"][0]["properties"]["cost"] = float("nan")
    with pytest.raises(InputError, match="JSON"):
        write_route_geojson(route, tmp_path / "r.geojson")
    assert list(tmp_path.iterdir()) == []


def test_gpkg_roundtrip_utm(tmp_path, route):
    p = write_route_gpkg(route, tmp_path / "route.gpkg", crs="EPSG:32632")
    layers = {name for name, _ in pyogrio.list_layers(p)}
    assert layers == {"route", "legs", "waypoints"}
    wp = pyogrio.read_dataframe(p, layer="waypoints")
    assert wp.crs.to_epsg() == 32632
    assert wp["index"].tolist() == [0, 1, 2]
    back = Transformer.from_crs(32632, 4326, always_xy=True)
    lon, lat = back.transform(wp.geometry.x.to_numpy(), wp.geometry.y.to_numpy())
    assert np.all(dist_m(lon, lat, *zip(*WAYPOINTS, strict=True)) < 1.0)
    legs = pyogrio.read_dataframe(p, layer="legs")
    assert legs["index"].tolist() == [0, 1] and legs.crs.to_epsg() == 32632
    line = pyogrio.read_dataframe(p, layer="route")
    # The projected length matches the geodesic one to the UTM scale error (< 0.1 %).
    assert line.geometry.iloc[0].length == pytest.approx(parse_route(route).length_m, rel=1e-3)


def test_csv_columns_and_coordinates(tmp_path, route):
    rp, wp = write_route_csv(route, tmp_path / "route.csv", crs="EPSG:32632")
    assert wp == tmp_path / "route_waypoints.csv"
    import pandas as pd

    r = pd.read_csv(rp)
    w = pd.read_csv(wp)
    assert list(r.columns) == ["vertex", "easting", "northing", "lon", "lat", "distance_m"]
    assert list(w.columns) == ["index", "name", "easting", "northing", "lon", "lat"]
    assert w.name.astype(str).tolist() == ["1", "2", "3"]  # numbered from 1 when unnamed
    assert len(r) == parse_route(route).lon.size and len(w) == 3
    back = Transformer.from_crs(32632, 4326, always_xy=True)
    lon, lat = back.transform(w.easting.to_numpy(), w.northing.to_numpy())
    assert np.all(dist_m(lon, lat, *zip(*WAYPOINTS, strict=True)) < 1.0)
    assert np.all(dist_m(w.lon, w.lat, *zip(*WAYPOINTS, strict=True)) < 1.0)
    assert np.all(np.diff(r.distance_m) > 0) and r.distance_m.iloc[0] == 0
    seg = np.hypot(np.diff(r.easting), np.diff(r.northing)).sum()
    assert r.distance_m.iloc[-1] == pytest.approx(seg, abs=0.01)


def test_csv_default_crs_is_utm_zone(tmp_path, route):
    rp, _ = write_route_csv(route, tmp_path / "r.csv")
    import pandas as pd

    first = pd.read_csv(rp).iloc[0]
    x, y = Transformer.from_crs(4326, 32632, always_xy=True).transform(*WAYPOINTS[0])
    assert abs(first.easting - x) < 0.01 and abs(first.northing - y) < 0.01


def test_projected_exports_refuse_a_crs_off_true_scale(tmp_path, route):
    """distance_m in Web Mercator metres was 1.55× the route's length (a field test)."""
    with pytest.raises(CRSError, match=r"off true scale at the route.*EPSG:32632"):
        write_route_csv(route, tmp_path / "r.csv", crs="EPSG:3857")
    with pytest.raises(CRSError, match="off true scale"):
        write_route_gpkg(route, tmp_path / "r.gpkg", crs="EPSG:3857")
    assert not list(tmp_path.iterdir())
    write_route_csv(route, tmp_path / "r.csv", crs="EPSG:25832")  # ETRS89 / UTM 32N


def test_kml_parses(tmp_path, route):
    p = write_route_kml(route, tmp_path / "route.kml", name="test")
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.parse(p).getroot()
    assert root.tag == "{http://www.opengis.net/kml/2.2}kml"
    marks = root.findall(".//k:Placemark", ns)
    assert len(marks) == 1 + 2 + 3
    names = [m.findtext("k:name", namespaces=ns) for m in marks]
    assert names == ["route", "leg 0", "leg 1", "1", "2", "3"]  # as GPX numbers them


def test_waypoint_names_in_every_format(tmp_path, route):
    """KML numbered the waypoints from 0, CSV and GeoPackage dropped their names (a field
    test): each format now carries a waypoint's name, else its number from 1."""
    import pandas as pd

    for f in route["features"]:
        if f["properties"]["kind"] == "waypoint" and f["properties"]["index"] == 1:
            f["properties"]["name"] = "ford"
    want = ["1", "ford", "3"]
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    marks = (
        ET.parse(write_route_kml(route, tmp_path / "r.kml")).getroot().findall(".//k:Placemark", ns)
    )
    assert [m.findtext("k:name", namespaces=ns) for m in marks][-3:] == want
    _, wp = write_route_csv(route, tmp_path / "r.csv")
    assert pd.read_csv(wp, dtype={"name": str}).name.tolist() == want
    gp = write_route_gpkg(route, tmp_path / "r.gpkg")
    assert pyogrio.read_dataframe(gp, layer="waypoints").name.tolist() == want
    pts = [m.findtext("k:Point/k:coordinates", namespaces=ns) for m in marks[3:]]
    xy = np.array([[float(v) for v in s.split(",")[:2]] for s in pts])
    assert np.all(dist_m(xy[:, 0], xy[:, 1], *zip(*WAYPOINTS, strict=True)) < 1.0)
    line = marks[0].findtext("k:LineString/k:coordinates", namespaces=ns).split()
    assert len(line) == parse_route(route).lon.size
    assert "km" in marks[1].findtext("k:description", namespaces=ns)


# ------------------------------------------------------------------------------ Nav2 oracle
def nav2_load(yaml_path: Path) -> dict:
    """Re-implementation of nav2_map_server's loadMapYaml + loadMapFromFile (the oracle).

    Follows the documented and implemented logic: shade = mean of the colour channels / 255
    (in trinary mode with an alpha channel, the inverted alpha joins the mean); occ = shade if
    negate else 1 - shade; trinary: occ > occupied_thresh -> 100, occ < free_thresh -> 0,
    else -1; scale: not opaque -> -1, then the same thresholds, between them
    rint((occ - free) / (occupied - free) * 100); raw: round(shade * 255) if in 0..100 else
    -1. Image row y goes to data[width * (height - y - 1) + x].
    """
    meta = yaml.safe_load(yaml_path.read_text())
    img = Image.open(yaml_path.parent / meta["image"])
    img.load()
    arr = np.asarray(img).astype(np.float64)
    if arr.ndim == 2:
        arr = arr[..., None]
    has_alpha = img.mode in ("LA", "RGBA")
    colour = arr[..., :-1] if has_alpha else arr
    if colour.shape[-1] == 1:
        colour = np.repeat(colour, 3, axis=-1)
    alpha = arr[..., -1] if has_alpha else np.full(arr.shape[:2], 255.0)
    mode = meta.get("mode", "trinary")
    channels = colour
    if mode == "trinary" and has_alpha:
        channels = np.concatenate([colour, (255.0 - alpha)[..., None]], axis=-1)
    shade = channels.mean(axis=-1) / 255.0
    occ = shade if meta["negate"] else 1.0 - shade
    occ_th, free_th = float(meta["occupied_thresh"]), float(meta["free_thresh"])
    if mode == "trinary":
        cell = np.where(occ_th < occ, 100, np.where(occ < free_th, 0, -1))
    elif mode == "scale":
        between = np.rint((occ - free_th) / (occ_th - free_th) * 100.0)
        cell = np.where(occ_th < occ, 100, np.where(occ < free_th, 0, between))
        cell = np.where(alpha != 255, -1, cell)
    elif mode == "raw":
        pct = np.floor(shade * 255 + 0.5)  # std::round, for non-negative values
        cell = np.where((pct >= 0) & (pct <= 100), pct, -1)
    else:
        raise AssertionError(mode)
    h, w = cell.shape
    data = np.empty(h * w, dtype=np.int64)
    ys, xs = np.mgrid[0:h, 0:w]
    data[w * (h - ys - 1) + xs] = cell
    return {
        "resolution": float(meta["resolution"]),
        "origin": list(meta["origin"]),
        "width": w,
        "height": h,
        "data": data,
        "meta": meta,
    }


def intended_occupancy(
    costmap: Raster,
    x: np.ndarray,
    y: np.ndarray,
    lo: float,
    hi: float,
    lethal: float | None = None,
    mode: str = "raw",
) -> np.ndarray:
    """The documented cost -> occupancy mapping, evaluated at world points."""
    r, c = costmap.grid.rowcol(x, y)
    v = costmap.band("cost")[r, c].astype(np.float64)
    fin = np.isfinite(v) & (v < lethal if lethal is not None else True)
    with np.errstate(invalid="ignore"):
        occ = np.clip(np.rint(99 * (v - lo) / (hi - lo)), 0, 99)
    out = np.where(fin, occ, 100)
    out = np.where(np.isnan(v), -1, out)
    if mode == "trinary":
        out = np.where((out >= 0) & (out < 100), 0, out)
    return out.astype(np.int64)


def cell_centres_in_map(loaded: dict, offset: tuple[float, float] = (0.0, 0.0)):
    """World coordinates of every OccupancyGrid cell centre, in data order."""
    w, h, res = loaded["width"], loaded["height"], loaded["resolution"]
    ox, oy = loaded["origin"][0] + offset[0], loaded["origin"][1] + offset[1]
    j, i = np.meshgrid(np.arange(w), np.arange(h))  # data index = i * w + j
    return (ox + (j.ravel() + 0.5) * res, oy + (i.ravel() + 0.5) * res)


@pytest.mark.parametrize("mode", ["raw", "scale", "trinary"])
def test_nav2_map_matches_costmap(tmp_path, costmap, mode):
    yp, ip = write_nav2_map(costmap, tmp_path / "map.yaml", mode=mode)
    assert ip.suffix == (".png" if mode == "scale" else ".pgm") and ip.exists()
    loaded = nav2_load(yp)
    g = costmap.grid
    assert loaded["resolution"] == 10.0
    assert (loaded["width"], loaded["height"]) == (g.shape[1], g.shape[0])
    assert loaded["origin"] == [g.bounds[0], g.bounds[1], 0.0]
    assert loaded["meta"]["mode"] == mode
    x, y = cell_centres_in_map(loaded)
    cost = costmap.band("cost")
    fin = cost[np.isfinite(cost)]
    expected = intended_occupancy(costmap, x, y, float(fin.min()), float(fin.max()), mode=mode)
    np.testing.assert_array_equal(loaded["data"], expected)
    values = set(np.unique(loaded["data"]).tolist())
    if mode == "trinary":
        assert values == {-1, 0, 100}
    else:
        assert {-1, 0, 99, 100} <= values and min(values) == -1 and max(values) == 100
    if mode == "raw":
        pix = np.asarray(Image.open(ip))
        assert pix.dtype == np.uint8 and set(np.unique(pix[pix > 100]).tolist()) == {255}


def test_raw_pixels_keep_one_byte_a_cell_and_blank_what_is_not_occupancy():
    from trailblazer.export.nav2 import nav2_pixels

    v = np.array([[-1, 0, 1, 50], [99, 100, 101, -7]], dtype=np.int8)
    grey, alpha = nav2_pixels(v, "raw")
    assert alpha is None and grey.dtype == np.uint8
    np.testing.assert_array_equal(grey, [[255, 0, 1, 50], [99, 100, 255, 255]])


def test_nav2_local_frame_and_options(tmp_path, costmap):
    yp, _ = write_nav2_map(
        costmap, tmp_path / "map.yaml", frame="local", cost_range=(2.0, 6.0), lethal_cost=8.0
    )
    loaded = nav2_load(yp)
    assert loaded["origin"] == [0.0, 0.0, 0.0]
    text = yp.read_text()
    sw = costmap.grid.bounds[:2]
    assert f"utm_offset (map frame origin in the CRS): [{sw[0]!r}, {sw[1]!r}]" in text
    assert "EPSG:32632" in text and "first row = northern edge" in text
    x, y = cell_centres_in_map(loaded, offset=sw)
    expected = intended_occupancy(costmap, x, y, 2.0, 6.0, lethal=8.0)
    np.testing.assert_array_equal(loaded["data"], expected)


def test_occupancy_json_matches_pgm(tmp_path, costmap):
    yp, _ = write_nav2_map(costmap, tmp_path / "map.yaml")
    jp = write_occupancy_json(costmap, tmp_path / "grid.json")
    msg = json.loads(jp.read_text())
    loaded = nav2_load(yp)
    info = msg["info"]
    assert info["resolution"] == loaded["resolution"]
    assert (info["width"], info["height"]) == (loaded["width"], loaded["height"])
    pos = info["origin"]["position"]
    assert [pos["x"], pos["y"]] == loaded["origin"][:2]
    assert info["origin"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert msg["header"]["frame_id"] == "map"
    np.testing.assert_array_equal(np.asarray(msg["data"]), loaded["data"])
    assert msg["trailblazer"]["crs"] == "EPSG:32632"
    # data[0] is the south-west cell; the unknown block sits in the north-west corner.
    w, h = info["width"], info["height"]
    assert msg["data"][(h - 1) * w] == -1 and msg["data"][0] != -1


@settings(max_examples=40, deadline=None)
@given(
    cost=arrays(
        np.float32,
        (5, 7),
        elements=st.one_of(
            st.floats(0.5, 1e4, width=32), st.just(float("inf")), st.just(float("nan"))
        ),
    ),
    mode=st.sampled_from(["raw", "scale", "trinary"]),
)
def test_nav2_roundtrip_property(tmp_path_factory, cost, mode):
    """Any costmap: Nav2's loader reproduces the intended occupancy exactly."""
    d = tmp_path_factory.mktemp("nav2")
    g = GridSpec.from_bounds((500000, 4000000, 500070, 4000050), 10, UTM32)
    cm = Raster(cost, g, ("cost",))
    occ = occupancy_from_costmap(cm)
    yp, _ = write_nav2_map(occ, d / "m.yaml", mode=mode)
    loaded = nav2_load(yp)
    x, y = cell_centres_in_map(loaded)
    lo, hi = occ.cost_range
    if hi == lo:
        hi = lo + 1.0  # a single finite cost value maps to 0
    np.testing.assert_array_equal(loaded["data"], intended_occupancy(cm, x, y, lo, hi, mode=mode))
    np.testing.assert_array_equal(
        occ.message_data(), nav2_load(write_nav2_map(occ, d / "r.yaml", mode="raw")[0])["data"]
    )


def test_nav2_rejects_bad_grids(tmp_path):
    from affine import Affine

    g = GridSpec(UTM32, Affine(10, 0, 0, 0, -5, 100), (4, 4))
    with pytest.raises(InputError, match="square"):
        write_nav2_map(Raster(np.ones((4, 4), np.float32), g, ("cost",)), tmp_path / "m.yaml")
    g = GridSpec.from_bounds((11, 50, 11.01, 50.01), 0.001, "EPSG:4326")
    with pytest.raises(InputError, match="projected"):
        write_nav2_map(Raster(np.ones(g.shape, np.float32), g, ("cost",)), tmp_path / "m.yaml")
    with pytest.raises(InputError, match="mode"):
        write_nav2_map(
            make_costmap(np.random.default_rng(0), (4, 4)), tmp_path / "m.yaml", mode="bogus"
        )
    assert list(tmp_path.iterdir()) == []


def test_rclpy_is_optional(costmap):
    code = (
        "import sys, trailblazer.export.bundle, trailblazer.cli.export; "
        "print('rclpy' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    try:
        import rclpy  # noqa: F401
    except ImportError:
        with pytest.raises(OptionalDependencyError, match="rclpy"):
            publish_occupancy_grid(occupancy_from_costmap(costmap))
    else:  # pragma: no cover - only where ROS 2 is installed
        pytest.skip("rclpy is installed here; the missing-ROS error cannot be shown")


# ------------------------------------------------------------------------------ all at once
def test_export_all(tmp_path, costmap, route):
    out = tmp_path / "site"
    written = export_all(costmap, out, route, pictures=False)
    assert set(written) == set(EXPORT_NAMES) - {"route_png", "map_html"} | {"nav2_image"}
    assert all(p.exists() and p.stat().st_size > 0 for p in written.values())
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "temporary files left"
    doc = json.loads(written["route_geojson"].read_text())
    wps = [
        f["geometry"]["coordinates"]
        for f in doc["features"]
        if f["properties"]["kind"] == "waypoint"
    ]
    assert np.all(dist_m(*np.array(wps).T, *zip(*WAYPOINTS, strict=True)) < 1.0)
    assert pyogrio.read_info(written["route_gpkg"], layer="route")["crs"] == "EPSG:32632"


def test_export_all_refuses_before_writing(tmp_path, costmap, route):
    out = tmp_path / "site"
    out.mkdir()
    (out / EXPORT_NAMES["route_kml"]).write_text("keep me")
    with pytest.raises(OutputExistsError, match="route.kml"):
        export_all(costmap, out, route, pictures=False)
    assert [p.name for p in out.iterdir()] == ["route.kml"]
    assert (out / "route.kml").read_text() == "keep me"


def test_bad_output_folder(tmp_path, costmap, route):
    with pytest.raises(InputFileError, match="does not exist"):
        write_costmap_cog(costmap, tmp_path / "missing" / "c.tif")
    with pytest.raises(InputFileError, match="does not exist"):
        write_route_csv(route, tmp_path / "r.csv", waypoints_path=tmp_path / "no" / "w.csv")
    assert list(tmp_path.iterdir()) == []
    if os.geteuid() != 0:  # root writes anywhere: the permission check needs another user
        d = tmp_path / "ro"
        d.mkdir()
        d.chmod(0o500)
        try:
            with pytest.raises(InputFileError, match="not writable"):
                write_costmap_cog(costmap, d / "c.tif")
        finally:
            d.chmod(0o700)


# ------------------------------------------------------------------------------ CLI
def test_cli_export(tmp_path, costmap, route):
    import trailblazer.cli.export  # noqa: F401  (registers `trailblazer export`)
    from trailblazer.cli.main import main
    from trailblazer.io.geotiff import write_raster

    cm = write_raster(costmap, tmp_path / "costmap.tif")
    rp = write_route_geojson(route, tmp_path / "in.geojson")
    assert main(["export", "nav2", str(cm), "-o", str(tmp_path / "n.yaml"), "--mode", "scale"]) == 0
    assert (tmp_path / "n.png").exists()
    assert main(["export", "route", str(rp), "-o", str(tmp_path / "r.kml")]) == 0
    assert main(["export", "route", str(rp), "-o", str(tmp_path / "r.csv")]) == 0
    assert (tmp_path / "r_waypoints.csv").exists()
    assert main(["export", "occupancy", str(cm), "-o", str(tmp_path / "o.json")]) == 0
    assert (
        main(
            [
                "export",
                "all",
                str(cm),
                "--route",
                str(rp),
                "-o",
                str(tmp_path / "all"),
                "--no-pictures",
                "--frame",
                "local",
            ]
        )
        == 0
    )
    assert nav2_load(tmp_path / "all" / EXPORT_NAMES["nav2_yaml"])["origin"] == [0.0, 0.0, 0.0]
    # bad input: exit status 2, nothing written
    assert main(["export", "nav2", str(cm), "-o", str(tmp_path / "x.yaml"), "--mode", "fancy"]) == 2
    assert (
        main(["export", "route", str(tmp_path / "missing.geojson"), "-o", str(tmp_path / "x.kml")])
        == 2
    )
    assert main(["export", "route", str(rp), "-o", str(tmp_path / "x.shp")]) == 2
    assert main(["export", "route", str(rp), "-o", str(tmp_path / "r.kml")]) == 2  # exists
    assert not list(tmp_path.glob("x.*"))


@pytest.mark.parametrize(
    ("command", "name", "options"),
    [
        ("nav2", "map.pgm", []),  # was: the YAML written over its own image's name
        ("nav2", "map", []),
        ("occupancy", "o.yaml", []),
        ("cog", "c.png", []),
        ("figure", "f.txt", []),  # was: a traceback (exit 1)
        ("html", "m.png", []),
        ("nav2", "n.yaml", ["--lethal-cost", "nan"]),  # was: every cell lethal
        ("occupancy", "o.json", ["--lethal-cost", "-1"]),
        ("cog", "c.tif", ["--band", "nope"]),  # was: ignored on a one-band costmap
    ],
)
def test_cli_export_refuses_bad_names_and_values(tmp_path, costmap, command, name, options):
    """Found by a field test: an output named for another format, or a lethal cost that is
    not a cost, is exit 2 with the file or option named, and nothing is written."""
    import trailblazer.cli.export  # noqa: F401  (registers `trailblazer export`)
    from trailblazer.cli.main import main
    from trailblazer.io.geotiff import write_raster

    cm = write_raster(costmap, tmp_path / "costmap.tif")
    out = tmp_path / "out"
    out.mkdir()
    assert main(["export", command, str(cm), "-o", str(out / name), *options]) == 2
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("nodata", [0.0, -9999.0, 7.5])
def test_occupancy_nodata_cells_are_unknown(nodata):
    """A costmap's nodata cells are unknown (-1), as NaN cells are: a nodata of 0 was mapped
    free (0) and one of -9999 refused as a negative cost, while the planner reads both as
    no data."""
    g = GridSpec.from_bounds((500000, 5500000, 500030, 5500020), 10, UTM32)
    cost = np.array([[1.0, 2.0, nodata], [3.0, 4.0, 5.0]], np.float32)
    occ = occupancy_from_costmap(Raster(cost, g, ("cost",), nodata=nodata))
    nan = occupancy_from_costmap(Raster(np.where(cost == nodata, np.nan, cost), g, ("cost",)))
    np.testing.assert_array_equal(occ.values, nan.values)
    assert occ.values[0, 2] == -1 and occ.cost_range == nan.cost_range


def test_occupancy_refuses_negative_costs(costmap):
    bad = costmap.with_band(
        "cost", np.where(np.arange(costmap.shape[1]) < 3, -1.0, 1.0) * np.ones(costmap.shape)
    )
    with pytest.raises(
        InputError, match=r"negative cost\(s\), down to -1 \(e.g. -1 at row 0, col 0\)"
    ):
        occupancy_from_costmap(bad)


def test_route_without_legs_or_waypoints(tmp_path):
    props = {"kind": "route", "cost": 5.0, "length_m": 422.0}
    route = _collection((props, "LineString", [[11.56, 49.94], [11.565, 49.942]]))
    gp = write_route_gpkg(route, tmp_path / "r.gpkg")
    assert dict(pyogrio.list_layers(gp).tolist()) == {"route": "LineString", "waypoints": "Point"}
    _, wp = write_route_csv(route, tmp_path / "r.csv")
    assert wp.read_text().strip() == "index,name,easting,northing,lon,lat"
    root = ET.parse(write_route_kml(route, tmp_path / "r.kml")).getroot()
    assert len(root.findall(".//{http://www.opengis.net/kml/2.2}Placemark")) == 1


def test_export_all_failure_leaves_nothing(tmp_path, costmap, route, monkeypatch):
    """A failure part-way through removes what was written, so a rerun starts clean."""
    import trailblazer.export.bundle as ex
    from trailblazer.errors import InputError

    with pytest.raises(InputError, match="projected"):
        export_all(costmap, tmp_path / "geo" / "deeper", route, crs="EPSG:4326")
    assert not (tmp_path / "geo").exists()  # the folders it made are gone again
    (tmp_path / "mine").mkdir()
    with pytest.raises(InputError, match="projected"):
        export_all(costmap, tmp_path / "mine", route, crs="EPSG:4326")
    assert (tmp_path / "mine").is_dir()  # one that was there stays

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(ex, "write_route_kml", boom)
    with pytest.raises(RuntimeError):
        export_all(costmap, tmp_path / "mid", route, pictures=False)
    assert not (tmp_path / "mid").exists()
    monkeypatch.undo()
    written = export_all(costmap, tmp_path / "mid", route, pictures=False)
    assert all(p.exists() for p in written.values())


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_pictures_refuse_another_sites_route_or_stack(tmp_path, costmap, route, make_route):
    """A route or stack wholly off the costmap is refused by the figure, the HTML map and
    export all (the figure drew the route's legend and no line, with exit 0); one that
    overlaps it is drawn."""
    far = make_route([(lon - 3.0, lat) for lon, lat in WAYPOINTS])
    g = costmap.grid
    stack = Raster(np.ones((1, 30, 30), np.float32), GridSpec.from_bounds(
        (g.bounds[2] + 1000, g.bounds[3] + 1000, g.bounds[2] + 1300, g.bounds[3] + 1300),
        10.0, UTM32,
    ), ("height",))  # fmt: skip
    calls = {
        "figure": lambda r, s: write_route_figure(costmap, r, tmp_path / "f.png", height=s),
        "html": lambda r, s: write_html_map(costmap, r, tmp_path / "m.html", stack=s),
        "all": lambda r, s: export_all(costmap, tmp_path / "all", r, stack=s),
    }
    for name, call in calls.items():
        with pytest.raises(InputError, match="route .* lies wholly off the costmap"):
            call(far, None)
        with pytest.raises(InputError, match="feature stack .* lies wholly off the costmap"):
            call(route, stack)
        assert not list(tmp_path.iterdir()), name
    partly = make_route([WAYPOINTS[0], (WAYPOINTS[0][0] - 0.02, WAYPOINTS[0][1])])
    assert write_route_figure(costmap, partly, tmp_path / "f.png").is_file()


def test_export_all_failure_keeps_previous_exports(
    tmp_path, costmap, route, monkeypatch, make_route
):
    """A failure (or Ctrl-C) part-way through an overwrite leaves the previous exports as
    they were: the files are written into a staging folder and swapped in only at the end."""
    import trailblazer.export.bundle as ex

    out = tmp_path / "site"
    export_all(costmap, out, route, pictures=False)
    before = _files(out)
    moved = make_route([(lon + 0.001, lat) for lon, lat in WAYPOINTS])
    for failure in (RuntimeError("disk full"), KeyboardInterrupt()):

        def boom(*a, exc=failure, **k):
            raise exc

        monkeypatch.setattr(ex, "write_route_kml", boom)
        with pytest.raises(type(failure)):
            export_all(costmap, out, moved, pictures=False, overwrite=True)
        assert _files(out) == before  # same names (no temporaries), same bytes
    monkeypatch.undo()
    written = export_all(costmap, out, moved, pictures=False, overwrite=True)
    assert _files(out).keys() == before.keys()
    assert written["route_kml"].read_bytes() != before["route.kml"]


def test_export_all_file_size_limit(tmp_path, rng, route):
    """``ulimit -f`` hit by the GeoPackage: OutputWriteError naming it; previous exports kept."""
    import resource

    from trailblazer.errors import OutputWriteError

    costmap = make_costmap(rng, shape=(60, 50), res=50.0)  # the GeoPackage is the largest file
    out = tmp_path / "site"
    export_all(costmap, out, route, pictures=False)
    before = _files(out)
    limit = max(len(v) for k, v in before.items() if k != "route.gpkg") + 1
    assert limit < len(before["route.gpkg"])
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        with pytest.raises(OutputWriteError, match="file size limit") as exc:
            export_all(costmap, out, route, pictures=False, overwrite=True)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert "route.gpkg" in str(exc.value) and "Write failed" not in str(exc.value)
    assert _files(out) == before


def test_occupancy_json_is_the_message_written_in_chunks(tmp_path, costmap, monkeypatch):
    """The file streams ``data`` chunk by chunk; its text is the one-shot JSON's."""
    import trailblazer.export.nav2 as nav2

    msg = nav2.occupancy_message(occupancy_from_costmap(costmap))
    data = msg.pop("data")
    head = json.dumps(msg, indent=1, allow_nan=False)
    want = head[:-2] + ',\n "data": ' + json.dumps(data, separators=(",", ":")) + "\n}\n"
    for chunk in (7, 1 << 20):
        monkeypatch.setattr(nav2, "_JSON_CHUNK", chunk)
        path = write_occupancy_json(costmap, tmp_path / f"grid{chunk}.json")
        assert path.read_text(encoding="utf-8") == want
        assert json.loads(want)["data"] == data


def test_route_picture_of_a_large_costmap_is_drawn_on_a_coarser_grid(monkeypatch, costmap):
    """Above MAX_PICTURE_CELLS the picture samples the costmap (and the heights, given as
    an array on its grid) onto a coarser grid: the same figure extent, fewer pixels."""
    import trailblazer.viz.route as vr

    height = np.linspace(0, 50, costmap.grid.shape[1])[None, :].repeat(costmap.grid.shape[0], 0)
    full = vr.route_figure(costmap, height=height)
    monkeypatch.setattr(vr, "MAX_PICTURE_CELLS", 64)
    small = vr.route_figure(costmap, height=height)
    imgs_full, imgs_small = (f.axes[0].get_images() for f in (full, small))
    assert len(imgs_full) == len(imgs_small) == 2  # hillshade and costmap
    assert imgs_full[1].get_array().shape[:2] == costmap.grid.shape
    assert imgs_small[1].get_array().shape[0] * imgs_small[1].get_array().shape[1] <= 64
    assert imgs_small[1].get_extent() == imgs_full[1].get_extent()


def test_costmap_colours_strip_by_strip_are_those_in_one_go(monkeypatch, costmap):
    import matplotlib

    import trailblazer.viz.route as vr

    c = costmap.band("cost").astype(np.float64)
    c[0, :3] = np.inf
    c[1, 2] = np.nan
    norm = vr.cost_norm(c)
    whole = np.empty((*c.shape, 4), np.uint8)
    vr._colour_strip(c, norm, matplotlib.colormaps[vr.COST_CMAP], 0.5, whole)
    monkeypatch.setattr(vr, "_RGBA_STRIP_CELLS", c.shape[1] + 1)  # one row a strip
    np.testing.assert_array_equal(vr.costmap_rgba(c, norm, alpha=0.5), whole)
    np.testing.assert_array_equal(vr.costmap_rgba(c.astype(np.float32), alpha=0.5), whole)


def test_picture_stack_of_a_large_site_is_read_coarse(monkeypatch, tmp_path, costmap):
    """The exports read the stack's height and semantic bands only, onto the pictures' grid
    when the stack is larger than that (never at full size)."""
    import trailblazer.export.bundle as bundle

    g = costmap.grid
    rng = np.random.default_rng(3)
    data = np.stack([rng.random(g.shape), rng.random(g.shape) * 9, rng.integers(0, 6, g.shape)])
    stack = Raster(data.astype(np.float32), g, ("slope", "height", "semantic"), float("nan"))
    path = write_raster(stack, tmp_path / "stack.tif")
    full = bundle.read_picture_stack(path)
    assert full is not None and full.band_names == ("height", "semantic")
    np.testing.assert_array_equal(full.data, stack.data[1:])
    monkeypatch.setattr(bundle, "PICTURE_STACK_CELLS", 40)
    small = bundle.read_picture_stack(path)
    assert small is not None and small.grid == g.at_most(40) and small.band_names == full.band_names
    assert set(np.unique(small.band("semantic"))) <= set(range(6))  # classes sampled, not mixed
    only = write_raster(stack.select(["slope"]), tmp_path / "slope.tif")
    assert bundle.read_picture_stack(only) is None


@pytest.mark.parametrize("lethal", [None, 6.0])
def test_occupancy_strip_by_strip_is_the_whole_grid_mapping(monkeypatch, costmap, lethal):
    import trailblazer.export.nav2 as nav2

    whole = occupancy_from_costmap(costmap, lethal_cost=lethal)
    monkeypatch.setattr(nav2, "_STRIP_CELLS", 7)  # strips of one row, several per cell band
    strips = occupancy_from_costmap(costmap, lethal_cost=lethal)
    assert strips.cost_range == whole.cost_range
    np.testing.assert_array_equal(strips.values, whole.values)
    # the reference rule, on the whole float64 grid at once
    c = costmap.band("cost").astype(np.float64)
    ok = np.isfinite(c) & (c < (np.inf if lethal is None else lethal))
    lo, hi = c[ok].min(), c[ok].max()
    want = np.clip(np.rint(99 * np.where(ok, (c - lo) / (hi - lo), 0)), 0, 99).astype(np.int8)
    want[~ok] = 100
    want[np.isnan(c)] = -1
    np.testing.assert_array_equal(whole.values, want)


def test_cog_refuses_negative_costs_and_makes_nodata_unknown(costmap, tmp_path):
    """`export cog` republished negative costs, which `plan` and the Nav2 export refuse, and
    a numeric nodata of -9999 came out as a cost of -9999 under a NaN nodata tag."""
    neg = costmap.with_band("cost", np.where(costmap.band("cost") > 3, -1.0, 1.0))
    with pytest.raises(InputError, match=r"band 'cost' has \d+ negative cost\(s\), down to -1"):
        write_costmap_cog(neg, tmp_path / "neg.tif")
    assert not (tmp_path / "neg.tif").exists()
    cost = costmap.band("cost").astype(np.float32)
    cost[0, :4] = -9999.0
    out = write_costmap_cog(
        Raster(cost[np.newaxis], costmap.grid, ("cost",), nodata=-9999.0), tmp_path / "nd.tif"
    )
    with rasterio.open(out) as ds:
        got = ds.read(1)
        assert np.isnan(ds.nodata)
    assert np.isnan(got[0, :4]).all()
    np.testing.assert_array_equal(got[1:], cost[1:])


def _with_route_props(route: dict, **props: Any) -> dict:
    """``route`` with ``props`` added to its ``kind: route`` feature."""
    out = json.loads(json.dumps(route))
    for f in out["features"]:
        if f["properties"]["kind"] == "route":
            f["properties"].update(props)
    return out


def test_route_exports_default_to_the_costmaps_crs(tmp_path, route):
    """`export route` wrote the CSV and GeoPackage in the route's UTM zone while the route
    file names its costmap's CRS (another zone): the points lay outside the Nav2 map frame
    made from the same costmap, and `export all` (the costmap's CRS) disagreed."""
    import pandas as pd

    zone33 = _with_route_props(route, crs_of_costmap="EPSG:32633")
    rp, _ = write_route_csv(zone33, tmp_path / "r.csv")
    first = pd.read_csv(rp).iloc[0]
    x, y = Transformer.from_crs(4326, 32633, always_xy=True).transform(*WAYPOINTS[0])
    assert abs(first.easting - x) < 0.01 and abs(first.northing - y) < 0.01
    gp = write_route_gpkg(zone33, tmp_path / "r.gpkg")
    assert CRS(pyogrio.read_info(gp, layer="route")["crs"]).to_epsg() == 32633
    # one the exports cannot use (geographic, off true scale, unknown): the route's UTM zone
    for named in ("EPSG:4326", "EPSG:3857", "not a crs"):
        rp, _ = write_route_csv(
            _with_route_props(route, crs_of_costmap=named), tmp_path / "u.csv", overwrite=True
        )
        x, _ = Transformer.from_crs(4326, 32632, always_xy=True).transform(*WAYPOINTS[0])
        assert abs(pd.read_csv(rp).iloc[0].easting - x) < 0.01, named


def test_csv_distances_are_metres_in_a_feet_crs(tmp_path, route):
    """A US-feet CRS gave distance_m in feet, 3.28 times the route's length."""
    import pandas as pd

    metres = pd.read_csv(write_route_csv(route, tmp_path / "m.csv")[0]).distance_m
    feet_crs = "+proj=utm +zone=32 +units=us-ft +datum=WGS84"
    feet = pd.read_csv(write_route_csv(route, tmp_path / "f.csv", crs=feet_crs)[0])
    np.testing.assert_allclose(feet.distance_m, metres, atol=2e-3)
    x, _ = Transformer.from_crs(4326, CRS(feet_crs), always_xy=True).transform(*WAYPOINTS[0])
    assert abs(feet.easting.iloc[0] - x) < 0.01  # coordinates stay in the CRS's unit


def test_gpkg_refuses_a_geographic_crs(tmp_path, route):
    with pytest.raises(InputError, match="GeoPackage coordinates need a projected CRS"):
        write_route_gpkg(route, tmp_path / "r.gpkg", crs="EPSG:4326")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("bad", ["\x0b", "\x01", "\x1f", "\ufffe", "\ud800"])
def test_kml_and_gpx_hold_any_name(tmp_path, route, bad):
    """A waypoint named "A\\x0bB" made KML and GPX files no XML reader opens (XML 1.0 cannot
    hold the character): it becomes U+FFFD, and the files parse."""
    import gpxpy

    for f in route["features"]:
        if f["properties"]["kind"] == "waypoint" and f["properties"]["index"] == 1:
            f["properties"]["name"] = f"A{bad}B <&>"
    kml = write_route_kml(route, tmp_path / "r.kml", name=f"site {bad}")
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ET.parse(kml).getroot()
    names = [m.findtext("k:name", namespaces=ns) for m in root.findall(".//k:Placemark", ns)]
    assert names[-2] == "A\ufffdB <&>"
    assert root.findtext("k:Document/k:name", namespaces=ns) == "site \ufffd"
    gpx_path = write_route_gpx(route, tmp_path / "r.gpx", name=f"site {bad}")
    gpx = gpxpy.parse(gpx_path.read_text(encoding="utf-8"))
    assert gpx.waypoints[1].name == "A\ufffdB <&>" and gpx.name == "site \ufffd"


@pytest.mark.parametrize("stem", ["site #2", "x: y", "&anchor", "[a]", "- dash", "tab\there"])
def test_nav2_yaml_names_any_image(tmp_path, costmap, stem):
    """The image was written as a plain YAML scalar: "site #2.pgm" read back as "site" (a
    comment) and "x: y.pgm" did not load at all."""
    yp, ip = write_nav2_map(costmap, tmp_path / f"{stem}.yaml")
    assert ip.name == f"{stem}.pgm" and ip.exists()
    assert yaml.safe_load(yp.read_text(encoding="utf-8"))["image"] == ip.name


@pytest.mark.parametrize("fill", [np.nan, np.inf])
def test_a_map_without_free_cells_is_warned_of(costmap, fill, caplog):
    """An all-unknown or all-impassable costmap gave a Nav2 map no planner can use, silently."""
    empty = costmap.with_band("cost", np.full(costmap.shape, fill))
    with caplog.at_level("WARNING", logger="trailblazer.export.nav2"):
        occ = occupancy_from_costmap(empty)
    assert "no free cell" in caplog.text
    assert np.all(occ.values == (-1 if np.isnan(fill) else 100))
    caplog.clear()
    with caplog.at_level("WARNING", logger="trailblazer.export.nav2"):
        occupancy_from_costmap(costmap)
    assert "no free cell" not in caplog.text
