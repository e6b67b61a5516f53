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
