"""LiDAR reading (CRS, units, broken files) and gridding on real data."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest

from trailblazer.errors import CRSError, InputError, InputFileError, NoOverlapError
from trailblazer.features.binning import bin_points
from trailblazer.features.lidar import LIDAR_BANDS, grid_lidar
from trailblazer.grid import GridSpec, transform_points
from trailblazer.io.lidar import PointChunk, iter_lidar_points, lidar_bounds, lidar_info

FT = 0.3048


@pytest.fixture(scope="module")
def autzen(shared_data):
    return shared_data / "lidar" / "autzen" / "autzen_trim.laz"


@pytest.fixture(scope="module")
def bcts(shared_data):
    return sorted((shared_data / "lidar" / "bcts").glob("bcts_*.laz"))


def _raw(path):
    """Independent read of a file with laspy (scaled coordinates, file units)."""
    import laspy

    las = laspy.read(path)
    return (
        np.asarray(las.x),
        np.asarray(las.y),
        np.asarray(las.z),
        np.asarray(las.intensity),
        np.asarray(las.classification),
    )


def test_info_autzen(autzen, caplog):
    with caplog.at_level(logging.INFO, logger="trailblazer.io.lidar"):
        info = lidar_info(autzen, scan=True)
    assert info.point_count == 110_000
    assert info.crs.is_projected and "Lambert" in info.crs.name
    assert info.horizontal_unit_m == pytest.approx(FT)
    assert info.vertical_unit_m == pytest.approx(FT) and info.vertical_unit_assumed
    assert "assuming the horizontal unit" in caplog.text
    assert info.has_ground_class is True
    x, _, z, inten, _ = _raw(autzen)
    assert info.intensity_range == (float(inten.min()), float(inten.max()))
    assert info.z_range_m[0] == pytest.approx(z.min() * FT, abs=0.01)
    assert info.bounds[0] == pytest.approx(x.min(), abs=0.01)


def test_info_bcts_vertical_datum(bcts):
    info = lidar_info(bcts[0])
    assert info.crs.to_epsg() == 3005
    assert info.vertical_unit_m == 1.0 and not info.vertical_unit_assumed
    assert info.vertical_datum and "CGVD28" in info.vertical_datum


def test_broken_files(tmp_path, autzen, shared_data):
    text = tmp_path / "notes.las"
    text.write_text("this is not a point cloud\n" * 10)
    with pytest.raises(InputFileError, match="notes.las"):
        lidar_info(text)
    with pytest.raises(InputFileError, match="missing.laz"):
        lidar_info(tmp_path / "missing.laz")
    for src in (autzen, shared_data / "lidar" / "autzen" / "autzen-thin-srs.las"):
        cut = tmp_path / ("cut" + src.suffix)
        data = src.read_bytes()
        cut.write_bytes(data[: len(data) // 2])
        with pytest.raises(InputFileError, match="truncated"):
            lidar_info(cut, crs="EPSG:2994")
        with pytest.raises(InputFileError, match="cut"):
            list(iter_lidar_points([cut], "EPSG:32610", crs="EPSG:2994"))


def test_missing_crs_and_override(shared_data, tmp_path):
    thin = shared_data / "lidar" / "autzen" / "autzen-thin-srs.las"
    with pytest.raises(CRSError, match="has no CRS; pass --lidar-crs") as ei:
        lidar_info(thin)
    assert "autzen-thin-srs.las" in str(ei.value)
    with pytest.raises(CRSError):
        list(iter_lidar_points([thin], "EPSG:32610"))
    wkt = (shared_data / "lidar" / "autzen" / "autzen-srs.wkt").read_text()
    info = lidar_info(thin, crs=wkt)
    assert info.horizontal_unit_m == pytest.approx(FT)
    chunks = list(iter_lidar_points([thin], "EPSG:32610", crs=wkt, chunk_size=4000))
    assert len(chunks) == 3 and sum(len(c) for c in chunks) == 10_653
    x = np.concatenate([c.x for c in chunks])
    z = np.concatenate([c.z for c in chunks])
    # Autzen Stadium lies near 494,000 E, 4,877,000 N in UTM 10N
    assert 492_000 < np.median(x) < 497_000
    assert 100 < np.median(z) < 200
    shutil.copy(thin, tmp_path / "copy.las")
    with pytest.raises(CRSError, match="unknown CRS"):
        lidar_info(tmp_path / "copy.las", crs="EPSG:999999")


def test_points_reprojected_and_in_metres(autzen):
    x, y, z, inten, cls = _raw(autzen)
    chunks = list(iter_lidar_points(autzen, "EPSG:32610", chunk_size=30_000))
    assert [c.source for c in chunks] == [0] * 4
    gx = np.concatenate([c.x for c in chunks])
    gy = np.concatenate([c.y for c in chunks])
    gz = np.concatenate([c.z for c in chunks])
    wx, wy = transform_points(x, y, lidar_info(autzen).crs, "EPSG:32610")
    np.testing.assert_allclose(gx, wx)
    np.testing.assert_allclose(gy, wy)
    np.testing.assert_allclose(gz, z * FT)
    assert 100 < np.median(gz) < 200  # Eugene OR: ~120-150 m, not ~420 ft
    np.testing.assert_array_equal(np.concatenate([c.intensity for c in chunks]), inten)
    np.testing.assert_array_equal(np.concatenate([c.classification for c in chunks]), cls)
    seen = []
    b = (float(np.median(gx)), float(np.median(gy)), float(gx.max()), float(gy.max()))
    sub = list(iter_lidar_points(autzen, "EPSG:32610", bounds=b, progress=seen.append))
    assert sum(seen) == 110_000
    n_in = int(((gx >= b[0]) & (gy >= b[1])).sum())
    assert sum(len(c) for c in sub) == n_in
    assert max(c.intensity_max_read for c in sub) == inten.max()  # survey max, not subset
    g = GridSpec.from_bounds(b, 2.0, "EPSG:32610")
    r = grid_lidar(sub, g)
    assert r.tags["intensity_range"] == f"0,{inten.max():g}"


def test_grid_autzen_utm(autzen):
    b = lidar_bounds(autzen, "EPSG:4326")
    grid = GridSpec.from_bounds(b, 2.0, "auto", bounds_crs="EPSG:4326")
    assert grid.crs.to_epsg() == 32610
    r = grid_lidar(iter_lidar_points(autzen, grid.crs), grid)
    assert r.band_names == LIDAR_BANDS
    x, y, z, inten, cls = _raw(autzen)
    ux, uy = transform_points(x, y, lidar_info(autzen).crs, grid.crs)
    assert grid.contains(ux, uy).all()  # extent covers every point
    # and is tight: the header box (rotated from Oregon Lambert into UTM) plus < 1 cell
    np.testing.assert_allclose(grid.bounds, lidar_bounds(autzen, grid.crs), atol=2.0)
    pts = (ux.min(), uy.min(), ux.max(), uy.max())
    assert max(abs(a - b) for a, b in zip(grid.bounds, pts, strict=True)) < 15.0
    cnt = r.band("count")
    assert cnt.sum() == 110_000 and r.tags["point_count"] == "110000"
    h = r.band("height")
    assert 100 < np.nanmedian(h) < 200
    assert np.nanmin(h) >= z.min() * FT - 1e-3 and np.nanmax(h) <= z.max() * FT + 1e-3
    ref = bin_points(grid, ux, uy, z * FT, stats=("mean",))["mean"]
    np.testing.assert_allclose(h, ref, rtol=1e-6, equal_nan=True)
    assert np.array_equal(np.isnan(h), cnt == 0)
    it = r.band("intensity")
    assert np.nanmax(it) <= 1 and np.nanmin(it) >= 0
    assert r.tags["intensity_range"] == f"0,{inten.max():g}"
    np.testing.assert_allclose(r.band("density"), cnt / 4.0)
    g = cls == 2
    gref = bin_points(grid, ux[g], uy[g], z[g] * FT, stats=("mean",))["mean"]
    ground = r.band("ground")
    has = np.isfinite(gref)
    np.testing.assert_allclose(ground[has], gref[has], rtol=1e-6)
    assert np.isfinite(ground[cnt > 0]).all()  # holes inside the footprint are filled
    s = r.band("slope")
    assert np.nanmax(s) <= 90 and np.nanmedian(s) < 15  # mostly flat stadium grounds
    assert r.tags["ground_source"] == "class 2"


def test_grid_intensity_range_and_no_ground():
    g = GridSpec.from_bounds((0, 0, 10, 10), 1.0, "EPSG:32633")
    x = np.array([0.5, 0.5, 5.5, 20.0])
    y = np.array([0.5, 0.5, 5.5, 20.0])
    ch = PointChunk(
        x,
        y,
        np.array([1.0, 3.0, 5.0, 9.0]),
        np.array([10, 30, 50, 400], np.float32),
        np.array([1, 1, 1, 1], np.uint8),
    )
    r = grid_lidar([ch], g)
    assert r.tags["intensity_range"] == "0,400"  # max over all input points, even off-grid
    assert r.band("intensity")[9, 0] == pytest.approx(20 / 400)
    r2 = grid_lidar([ch], g, intensity_range=(10, 50))
    assert r2.band("intensity")[9, 0] == pytest.approx(0.25)
    assert r2.band("intensity")[4, 5] == pytest.approx(1.0)
    assert "no ground" in r.tags["ground_source"]
    assert r.band("ground")[9, 0] == pytest.approx(2.0)
    with pytest.raises(InputError):
        grid_lidar([ch], g, intensity_range=(5, 5))
    far = PointChunk(x + 100, y, ch.z, ch.intensity, ch.classification)
    with pytest.raises(NoOverlapError, match="no LiDAR points"):
        grid_lidar([far], g)


def test_bcts_tiles_seamless(bcts):
    assert len(bcts) == 4
    infos = [lidar_info(p) for p in bcts]
    assert all(i.crs.to_epsg() == 3005 for i in infos)
    total = sum(i.point_count for i in infos)
    assert total == 2_834_350
    grid = GridSpec.from_bounds(lidar_bounds(bcts), 1.0, infos[0].crs)
    chunks = list(iter_lidar_points(bcts, grid.crs, chunk_size=400_000))
    assert sorted({c.source for c in chunks}) == [0, 1, 2, 3]
    both = grid_lidar(chunks, grid)
    cnt = both.band("count")
    assert cnt.sum() == total
    per_tile = [
        bin_points(
            grid,
            np.concatenate([c.x for c in chunks if c.source == i]),
            np.concatenate([c.y for c in chunks if c.source == i]),
            stats=("count",),
        )["count"]
        for i in range(4)
    ]
    assert [int(t.sum()) for t in per_tile] == [i.point_count for i in infos]
    np.testing.assert_array_equal(sum(per_tile), cnt)
    # all points in one array, binned at once, is the oracle for the streamed grid
    xs, ys, zs = [], [], []
    for p in bcts:
        x, y, z, _, _ = _raw(p)
        xs.append(x)
        ys.append(y)
        zs.append(z)
    ref = bin_points(
        grid, np.concatenate(xs), np.concatenate(ys), np.concatenate(zs), stats=("count", "mean")
    )
    np.testing.assert_array_equal(cnt, ref["count"])
    np.testing.assert_allclose(both.band("height"), ref["mean"], rtol=1e-6, equal_nan=True)
    # no empty rows/columns where the tiles meet inside the union footprint
    occupied = cnt > 0
    rows = np.nonzero(occupied.any(axis=1))[0]
    assert np.all(np.diff(rows) == 1)
    for info in infos[1:]:
        r_edge = int(grid.rowcol(info.bounds[0] + 50, info.bounds[1])[0][()])
        band = occupied[max(r_edge - 2, 0) : r_edge + 2, 50:150]
        assert band.mean() > 0.95
    assert np.isfinite(both.band("ground")[occupied]).all()
    assert "CGVD28" in both.tags["vertical_datum"]


def test_compound_crs_override_gives_vertical_units(shared_data):
    thin = shared_data / "lidar" / "autzen" / "autzen-thin-srs.las"
    info = lidar_info(thin, crs="EPSG:2994+5703")  # Oregon Lambert ft + NAVD88 height (m)
    assert info.crs.to_epsg() == 2994
    assert info.horizontal_unit_m == pytest.approx(FT)
    assert info.vertical_unit_m == 1.0 and not info.vertical_unit_assumed
    assert "NAVD88" in (info.vertical_datum or "")
    _, _, z, _, _ = _raw(thin)
    got = np.concatenate(
        [c.z for c in iter_lidar_points([thin], "EPSG:32610", crs="EPSG:2994+5703")]
    )
    np.testing.assert_allclose(got, z)  # metres already: no feet conversion
    assert lidar_info(thin, crs="EPSG:2994+6360").vertical_unit_m == pytest.approx(1200 / 3937)


def test_grid_geographic(autzen):
    b = lidar_bounds(autzen, "EPSG:4326")
    grid = GridSpec.from_bounds(b, 2e-5, "EPSG:4326")
    r = grid_lidar(iter_lidar_points(autzen, grid.crs), grid)
    cnt = r.band("count")
    assert cnt.sum() == 110_000
    dx, dy = grid.cell_sizes_m()
    assert 1.4 < dx.mean() < 1.7 and 2.1 < dy.mean() < 2.3  # 2e-5 deg at 44 N
    np.testing.assert_allclose(r.band("density"), cnt / (dx * dy)[:, None], rtol=1e-6)
    assert 100 < np.nanmedian(r.band("ground")) < 200
    assert np.nanmedian(r.band("slope")) < 15


# ---------------------------------------------------------------- GeoTIFF keys in LAS headers
US_FT = 1200 / 3937
OAKLAND = (-122.2, 37.8)


def _las(path, x, y, z, *, keys=(), wkt=None, classification=2):
    """A small LAS 1.2 file (LAS 1.4 with ``wkt``) with the given GeoTIFF keys ``(id, value)``."""
    import laspy
    from laspy.vlrs.known import GeoKeyDirectoryVlr, GeoKeyEntryStruct

    x, y, z = (np.asarray(v, dtype=np.float64) for v in (x, y, z))
    if wkt is not None:
        from pyproj import CRS

        header = laspy.LasHeader(point_format=6, version="1.4")
        header.add_crs(CRS.from_wkt(wkt))
    else:
        header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array([np.floor(x.min()), np.floor(y.min()), 0.0])
    if keys:
        vlr = GeoKeyDirectoryVlr()
        vlr.geo_keys_header.number_of_keys = len(keys)
        vlr.geo_keys = [
            GeoKeyEntryStruct(id=k, tiff_tag_location=0, count=1, value_offset=v) for k, v in keys
        ]
        header.vlrs.append(vlr)
    las = laspy.LasData(header)
    las.x, las.y, las.z = x, y, z
    las.classification = np.full(x.shape, classification, np.uint8)
    las.intensity = np.full(x.shape, 100, np.uint16)
    las.write(path)
    return path


def _oakland(crs, n=200):
    """``n`` points in a 200 m square in Oakland CA, in ``crs``."""
    r = np.random.default_rng(7)
    lon = OAKLAND[0] + r.random(n) * 0.002
    lat = OAKLAND[1] + r.random(n) * 0.002
    x, y = transform_points(lon, lat, "EPSG:4326", crs)
    return x, y, lon, lat


PROJECTED = [(1024, 1), (1025, 1)]  # GTModelTypeGeoKey projected, RasterType PixelIsArea


def test_geokey_feet_on_a_metre_state_plane_code(tmp_path, caplog):
    """ProjectedCSTypeGeoKey 26943 (California zone 3, metre) + ProjLinearUnitsGeoKey 9003."""
    x, y, lon, lat = _oakland("EPSG:2227")  # the points are in US survey feet
    keys = [*PROJECTED, (3072, 26943), (3076, 9003), (4096, 5703), (4099, 9003)]
    p = _las(tmp_path / "oakland_ft.las", x, y, np.full(x.shape, 1000.0), keys=keys)
    with caplog.at_level(logging.INFO, logger="trailblazer.io.lidar"):
        info = lidar_info(p)
    assert info.crs.to_epsg() == 2227 and "ftUS" in info.crs.name
    assert info.horizontal_unit_m == pytest.approx(US_FT)
    assert "ProjLinearUnitsGeoKey 9003" in caplog.text and "oakland_ft.las" in caplog.text
    chunks = list(iter_lidar_points(p, "EPSG:4326"))
    gx = np.concatenate([c.x for c in chunks])
    gy = np.concatenate([c.y for c in chunks])
    # within a few cm (coordinates are stored to 0.01 ft), not 4,000 km away
    np.testing.assert_allclose(gx, lon, atol=1e-6)
    np.testing.assert_allclose(gy, lat, atol=1e-6)
    np.testing.assert_allclose(np.concatenate([c.z for c in chunks]), 1000.0 * US_FT)
    b = lidar_bounds(p, "EPSG:4326")  # the header box, rotated: a few metres looser
    assert b[0] == pytest.approx(lon.min(), abs=1e-4) and b[3] == pytest.approx(lat.max(), abs=1e-4)


def test_geokey_units_that_contradict_the_extent(tmp_path):
    """Metre coordinates with a US-feet unit key: refuse, naming both units and --lidar-crs."""
    x, y, _, _ = _oakland("EPSG:26943")
    keys = [*PROJECTED, (3072, 26943), (3076, 9003)]
    p = _las(tmp_path / "oakland_m.las", x, y, np.zeros(x.shape), keys=keys)
    with pytest.raises(CRSError) as ei:
        lidar_info(p)
    msg = str(ei.value)
    for part in ("oakland_m.las", "metre", "US survey foot", "--lidar-crs", "EPSG:26943"):
        assert part in msg, (part, msg)
    info = lidar_info(p, crs="EPSG:26943")  # the override is the way out
    assert info.crs.to_epsg() == 26943


def test_geokey_unit_agreeing_is_left_alone(tmp_path, caplog):
    x, y, _, _ = _oakland("EPSG:26943")
    p = _las(tmp_path / "m.las", x, y, np.zeros(x.shape), keys=[*PROJECTED, (3072, 26943)])
    q = _las(
        tmp_path / "m2.las", x, y, np.zeros(x.shape), keys=[*PROJECTED, (3072, 26943), (3076, 9001)]
    )
    with caplog.at_level(logging.INFO, logger="trailblazer.io.lidar"):
        assert lidar_info(p).crs.to_epsg() == 26943
        assert lidar_info(q).crs.to_epsg() == 26943
    assert "ProjLinearUnitsGeoKey" not in caplog.text


def test_override_message_when_the_crs_matches(tmp_path, caplog):
    """--lidar-crs equal to the header's CRS is no override (was "X overridden by X")."""
    import re

    from pyproj import CRS
    from pyproj.enums import WktVersion

    # A WKT without AXIS reads as (east, north); EPSG:31467 is (north, east): same CRS for x/y.
    wkt = re.sub(r',AXIS\["[^"]*",\w+\]', "", CRS.from_epsg(31467).to_wkt(WktVersion.WKT1_GDAL))
    p = _las(
        tmp_path / "gk.las", [3_500_000.0, 3_500_010.0], [5_500_000.0, 5_500_010.0], [1, 2], wkt=wkt
    )
    x, y, _, _ = _oakland("EPSG:2227")
    keys = [*PROJECTED, (3072, 26943), (3076, 9003)]
    q = _las(tmp_path / "ft.las", x, y, np.zeros(x.shape), keys=keys)
    with caplog.at_level(logging.INFO, logger="trailblazer.io.lidar"):
        lidar_info(p, crs="EPSG:31467")
        lidar_info(q, crs="EPSG:2227")
    assert "overridden" not in caplog.text, caplog.text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="trailblazer.io.lidar"):
        lidar_info(q, crs="EPSG:2227+6360")
        lidar_info(p, crs="EPSG:31468")
    assert "adds the vertical CRS 'NAVD88 height (ftUS)'" in caplog.text
    assert "overridden by --lidar-crs 'DHDN / 3-degree Gauss-Kruger zone 4'" in caplog.text
    assert [r.levelname for r in caplog.records if "overridden" in r.getMessage()] == ["WARNING"]


@pytest.mark.parametrize(
    ("code", "datum"),
    [
        (5703, "NAVD88 height"),  # an EPSG vertical CRS
        (5103, "North American Vertical Datum 1988"),  # an EPSG vertical datum (GeoTIFF 1.0)
        (5106, "Caspian Sea"),  # a vertical datum whose code is also a projected CRS's
        (5030, "ellipsoidal height (WGS 84)"),  # GeoTIFF 1.0 VertCS_WGS_84_ellipsoid
    ],
)
def test_vertical_cs_key_codes(tmp_path, caplog, code, datum):
    x, y, _, _ = _oakland("EPSG:26943")
    keys = [*PROJECTED, (3072, 26943), (4096, code), (4099, 9001)]
    p = _las(tmp_path / "v.las", x, y, np.zeros(x.shape), keys=keys)
    with caplog.at_level(logging.INFO, logger="trailblazer.io.lidar"):
        info = lidar_info(p)
    assert info.vertical_datum == datum
    assert info.vertical_unit_m == 1.0 and not info.vertical_unit_assumed
    assert "unknown" not in caplog.text and "VerticalCSTypeGeoKey" not in caplog.text


def test_vertical_cs_key_not_vertical(tmp_path, caplog):
    x, y, _, _ = _oakland("EPSG:26943")
    keys = [*PROJECTED, (3072, 26943), (4096, 1234)]  # a geodetic datum, not a vertical one
    p = _las(tmp_path / "v.las", x, y, np.zeros(x.shape), keys=keys)
    with caplog.at_level(logging.WARNING, logger="trailblazer.io.lidar"):
        info = lidar_info(p)
    assert info.vertical_datum is None
    assert "VerticalCSTypeGeoKey 1234" in caplog.text and "--lidar-crs" in caplog.text
    assert "v.las" in caplog.text


def test_sparse_points_say_how_sparse(tmp_path):
    """Points 50 m apart on a 1 m grid: no cell has a neighbour, so no slope anywhere."""
    from trailblazer.stack import FeatureInputs, build_feature_stack, site_grid

    gx, gy = np.meshgrid(np.arange(6) * 50.0 + 500_000.25, np.arange(5) * 50.0 + 4_000_000.25)
    keys = [*PROJECTED, (3072, 32611), (3076, 9001)]
    p = _las(tmp_path / "sparse.las", gx.ravel(), gy.ravel(), np.full(gx.size, 10.0), keys=keys)
    inputs = FeatureInputs(lidar=[p])
    grid = site_grid(inputs, 1.0, crs="EPSG:32611")
    with pytest.raises(InputError) as ei:
        build_feature_stack(inputs, grid)
    msg = str(ei.value)
    assert "sparse.las" in msg and "30 points fell in 30 of the" in msg, msg
    assert "coarser --resolution" in msg and "no elevation data" not in msg


def test_points_that_cannot_be_placed_name_the_file(tmp_path):
    """UTM coordinates under a geographic CRS code: the CRS is wrong, say which file and how."""
    keys = [(1024, 1), (3072, 4120)]  # laspy reads 4120 (Greek, geographic) as the CRS
    x, y = np.full(30, 500_000.0) + np.arange(30), np.full(30, 4_000_000.0)
    p = _las(tmp_path / "utm_as_degrees.las", x, y, np.zeros(30), keys=keys)
    with pytest.raises(CRSError) as ei:
        list(iter_lidar_points(p, "EPSG:32611"))
    assert "utm_as_degrees.las" in str(ei.value) and "--lidar-crs" in str(ei.value)


@pytest.mark.parametrize(("at", "value"), [(131, 0.0), (139, float("nan")), (171, 1e300)])
def test_damaged_header_numbers(tmp_path, at, value):
    """A zero/NaN scale or an absurd offset (bytes 131-178 of a LAS 1.2 header) is refused."""
    import struct

    x, y, _, _ = _oakland("EPSG:26943")
    p = _las(tmp_path / "ok.las", x, y, np.zeros(x.shape), keys=[*PROJECTED, (3072, 26943)])
    buf = bytearray(p.read_bytes())
    struct.pack_into("<d", buf, at, value)
    bad = tmp_path / "damaged.las"
    bad.write_bytes(bytes(buf))
    with pytest.raises(InputFileError, match=r"damaged\.las.*header is damaged"):
        lidar_info(bad)


def test_laz_is_decoded_by_lazrs_parallel_reader_first() -> None:
    import laspy

    from trailblazer.io.lidar import _laz_backends

    backends = _laz_backends()
    assert backends and backends[0] is laspy.LazBackend.LazrsParallel  # lazrs is a dependency
    assert all(b.is_available() for b in backends)


def _ring_chunks(grid: GridSpec, hole: float, ground: bool, seed: int) -> list[PointChunk]:
    """Points on every cell of ``grid`` but a disc of radius ``hole`` (m) at its centre,
    two chunks, ground class on some."""
    rng = np.random.default_rng(seed)
    x, y = (v.ravel() for v in grid.cell_centers())
    x = np.repeat(x, 2) + rng.uniform(-0.49, 0.49, 2 * x.size) * grid.res[0]
    y = np.repeat(y, 2) + rng.uniform(-0.49, 0.49, 2 * y.size) * grid.res[1]
    cx, cy = np.mean(grid.bounds[::2]), np.mean(grid.bounds[1::2])
    keep = np.hypot(x - cx, y - cy) > hole
    x, y = x[keep], y[keep]
    z = 100 + 0.05 * x - 0.02 * y + rng.normal(0, 0.3, x.size)
    inten = rng.uniform(0, 300, x.size).astype(np.float32)
    cls = np.where(rng.random(x.size) < (0.5 if ground else 0.0), 2, 1).astype(np.uint8)
    # points on cell edges too: the block must put them where the whole grid does
    x[:50] = grid.bounds[0] + np.round((x[:50] - grid.bounds[0]) / grid.res[0]) * grid.res[0]
    half = x.size // 2
    return [
        PointChunk(x[s], y[s], z[s], inten[s], cls[s], 0, "NAVD88", None)
        for s in (slice(0, half), slice(half, None))
    ]


@pytest.mark.parametrize(("hole", "ground", "block"), [(30.0, True, 7), (90.0, False, 16)])
def test_lidar_window_certifies_its_filled_ground(hole, ground, block):
    """A hole far wider than the first halo: blocks grow their halo until every filled
    ground cell is certified, and then equal the whole grid bit for bit."""
    from trailblazer.blocks import block_windows
    from trailblazer.features.lidar import grid_lidar_window, survey_lidar

    grid = GridSpec.from_bounds((500000, 4000000, 500400, 4000300), 4.0, "EPSG:32610")
    chunks = _ring_chunks(grid, hole, ground, seed=int(hole))
    whole = grid_lidar(chunks, grid)
    survey = survey_lidar(chunks, grid)
    assert survey.tags == whole.tags and survey.ground_class == ground
    reads: list[tuple[float, float, float, float]] = []

    def read(bounds):
        reads.append(bounds)
        return chunks

    windows = block_windows(grid.shape, block)
    out = np.full(whole.data.shape, np.nan, np.float32)
    for w in windows:
        part = grid_lidar_window(read, survey, w, halo=1)
        assert part.grid == grid.subgrid(w)
        out[(slice(None), *w.slices)] = part.data
    for i, name in enumerate(LIDAR_BANDS):
        assert np.array_equal(out[i], whole.data[i], equal_nan=True), name
    assert len(reads) > len(windows)  # some blocks grew their halo
    # the hole is inside the footprint: its centre has no point but a filled ground
    assert whole.band("count")[37, 50] == 0 and np.isfinite(whole.band("ground")[37, 50])


def _sparse_features(tmp_path, n: int, side: float, res: float, capsys) -> tuple[int, str]:
    """``features --lidar`` of ``n`` random points over a ``side`` m square (UTM 10N)."""
    from pyproj import CRS

    from trailblazer.cli.main import main

    rng = np.random.default_rng(3)
    x, y = 500_000 + rng.uniform(0, side, n), 4_100_000 + rng.uniform(0, side, n)
    las = _las(tmp_path / f"sparse{n}.las", x, y, rng.uniform(0, 5, n), wkt=CRS(32610).to_wkt())
    capsys.readouterr()
    out = tmp_path / f"f{n}_{res:g}.tif"
    rc = main(["features", "--lidar", str(las), "--resolution", f"{res:g}", "-o", str(out)])
    return rc, capsys.readouterr().err


def test_sparse_lidar_advice_leads_somewhere(tmp_path, capsys):
    """The advice for points too sparse for the cells is a resolution that works; where none
    would leave three cells across, it says so (it doubled at every try: 750, 1,500 m ...)."""
    rc, err = _sparse_features(tmp_path, 2000, 1000.0, 1.0, capsys)
    assert rc == 2 and "too sparse for --resolution 1" in err, err
    advice = float(err.split("use a coarser --resolution, about ")[1].split(" m")[0])
    rc, err = _sparse_features(tmp_path, 2000, 1000.0, advice, capsys)
    assert rc == 0, err
    rc, err = _sparse_features(tmp_path, 10, 1000.0, 5.0, capsys)
    assert rc == 2 and "is too small for cells that coarse: use denser LiDAR" in err, err
