"""Raster container and its GeoTIFF round trip; atomic outputs."""

from __future__ import annotations

import numpy as np
import pytest

from trailblazer.errors import InputError, InputFileError, OutputExistsError
from trailblazer.grid import GridSpec
from trailblazer.io.atomic import atomic_path
from trailblazer.io.geotiff import read_raster, write_raster
from trailblazer.raster import Raster


@pytest.fixture
def grid():
    return GridSpec.from_bounds((600000, 5530000, 600300, 5530200), 10, "EPSG:32632")


def test_raster_validation(grid):
    with pytest.raises(InputError, match="band names"):
        Raster(np.zeros((2, 20, 30)), grid, ("a",))
    with pytest.raises(InputError, match="unique"):
        Raster(np.zeros((2, 20, 30)), grid, ("a", "a"))
    with pytest.raises(InputError, match="does not match"):
        Raster(np.zeros((1, 21, 30)), grid, ("a",))
    r = Raster(np.zeros((20, 30)), grid, ("only",))
    assert r.count == 1 and r.band("only").shape == (20, 30)
    with pytest.raises(KeyError):
        r.band("missing")


def test_select_with_band_valid_mask(grid, rng):
    data = rng.random((3, 20, 30)).astype(np.float32)
    data[1, 0, 0] = np.nan
    r = Raster(data, grid, ("a", "b", "c"), nodata=float("nan"))
    assert r.select(["c", "a"]).band_names == ("c", "a")
    assert not r.valid_mask()[0, 0] and r.valid_mask("a")[0, 0]
    r2 = r.with_band("d", np.ones((20, 30), np.float32))
    assert r2.band_names[-1] == "d" and r.count == 3
    r3 = r.with_band("a", np.zeros((20, 30), np.float32))
    assert r3.band("a").sum() == 0 and r.band("a").sum() > 0


def test_valid_mask_compares_nodata_in_the_bands_type(grid):
    # a numpy float64 nodata of 0.1 never equalled float32 cells of 0.1: planned as cost 0.1
    data = np.ones((1, 20, 30), np.float32)
    data[0, 2, 3] = 0.1
    for nd in (np.float64(0.1), 0.1, np.float32(0.1)):
        assert not Raster(data, grid, ("cost",), nodata=nd).valid_mask()[2, 3], nd
    ints = np.zeros((1, 20, 30), np.int16)
    ints[0, 1, 1] = -9999
    assert Raster(ints, grid, ("a",), nodata=-9999.0).valid_mask().sum() == 599
    assert Raster(ints, grid, ("a",), nodata=-9999.5).valid_mask().all()  # no int16 is it
    assert Raster(ints.astype(np.uint8), grid, ("a",), nodata=300).valid_mask().all()


def test_geotiff_roundtrip_lossless(tmp_path, grid, rng):
    data = rng.normal(300, 50, (4, 20, 30)).astype(np.float32)
    data[2, 5:7, 3:9] = np.nan
    r = Raster(
        data,
        grid,
        ("semantic", "height", "slope", "intensity"),
        float("nan"),
        {"vertical_datum_dem": "EGM96"},
    )
    out = write_raster(r, tmp_path / "s.tif")
    back = read_raster(out)
    assert back.band_names == r.band_names
    assert back.grid == grid
    assert back.tags["vertical_datum_dem"] == "EGM96"
    np.testing.assert_array_equal(back.data, data)  # NaNs compare equal position-wise
    only = read_raster(out, bands=["slope"])
    np.testing.assert_array_equal(only.data[0], data[2])
    with pytest.raises(InputFileError, match="no band"):
        read_raster(out, bands=["nope"])


def test_cog(tmp_path, grid, rng):
    g = GridSpec.from_bounds((600000, 5530000, 605120, 5535120), 10, "EPSG:32632")
    r = Raster(rng.random((1, *g.shape)).astype(np.float32), g, ("cost",))
    out = write_raster(r, tmp_path / "c.tif", cog=True)
    import rasterio

    with rasterio.open(out) as ds:
        assert ds.overviews(1)
        assert ds.profile.get("tiled")
        assert ds.descriptions == ("cost",)
    np.testing.assert_array_equal(read_raster(out).data, r.data)


def test_large_cog_is_written_in_strips_as_from_memory(tmp_path, monkeypatch, rng):
    """Above COG_IN_MEMORY_BYTES the COG goes through a tiled file written in strips: the
    same pixels, band names, tags, tiling and overviews as the in-memory copy."""
    import rasterio

    import trailblazer.io.geotiff as gt

    g = GridSpec.from_bounds((600000, 5530000, 605130, 5536010), 10, "EPSG:32632")
    data = rng.random((2, *g.shape)).astype(np.float32)
    data[0, :7, :9] = np.nan
    r = Raster(data, g, ("cost", "other"), float("nan"), {"model": "x"})
    whole = write_raster(r, tmp_path / "whole.tif", cog=True)
    monkeypatch.setattr(gt, "COG_IN_MEMORY_BYTES", 0)
    monkeypatch.setattr(gt, "COG_STRIP_BYTES", 256 * 4 * 2 * 513)  # strips of 256 rows
    strips = write_raster(r, tmp_path / "strips.tif", cog=True)
    assert strips.read_bytes() == whole.read_bytes()  # whatever the staged tiles' codec
    a, b = read_raster(whole), read_raster(strips)
    np.testing.assert_array_equal(a.data, b.data)
    assert (
        (a.band_names, a.tags, a.grid)
        == (b.band_names, b.tags, b.grid)
        == (r.band_names, r.tags, g)
    )
    with rasterio.open(whole) as dw, rasterio.open(strips) as ds:
        assert ds.overviews(1) == dw.overviews(1) and ds.overviews(1)
        assert ds.block_shapes == dw.block_shapes and ds.profile.get("tiled")
        assert ds.nodata != ds.nodata  # NaN
        np.testing.assert_array_equal(
            ds.read(1, out_shape=(61, 52)), dw.read(1, out_shape=(61, 52))
        )
    assert not [p.name for p in tmp_path.iterdir() if p.name not in ("whole.tif", "strips.tif")]
    with pytest.raises(OutputExistsError):
        write_raster(r, strips, cog=True)


@pytest.mark.parametrize("in_memory", [True, False])
def test_threaded_compression_writes_the_same_bytes(tmp_path, monkeypatch, rng, in_memory):
    """GDAL compresses blocks on every core by default (gdal_threads); the file is the one a
    single thread writes, byte for byte, whichever way the COG is written."""
    import trailblazer.io.geotiff as gt

    g = GridSpec.from_bounds((600000, 5530000, 605130, 5536010), 10, "EPSG:32632")
    data = rng.random((2, *g.shape)).astype(np.float32)
    r = Raster(data, g, ("cost", "other"), float("nan"))
    if not in_memory:
        monkeypatch.setattr(gt, "COG_IN_MEMORY_BYTES", 0)
        monkeypatch.setattr(gt, "COG_STRIP_BYTES", 256 * 4 * 2 * 513)
    monkeypatch.setenv("GDAL_NUM_THREADS", "1")
    assert gt.gdal_threads() == "1"
    one = write_raster(r, tmp_path / "one.tif", cog=True).read_bytes()
    monkeypatch.setenv("GDAL_NUM_THREADS", "4")
    four = write_raster(r, tmp_path / "four.tif", cog=True).read_bytes()
    monkeypatch.delenv("GDAL_NUM_THREADS")
    assert gt.gdal_threads() == "ALL_CPUS"
    every = write_raster(r, tmp_path / "every.tif", cog=True).read_bytes()
    assert one == four == every
    tiff = write_raster(r, tmp_path / "plain.tif").read_bytes()
    monkeypatch.setenv("GDAL_NUM_THREADS", "1")
    assert write_raster(r, tmp_path / "plain1.tif").read_bytes() == tiff


@pytest.mark.parametrize("resampling", ["nearest", "bilinear"])
def test_read_onto_a_coarser_grid(tmp_path, rng, resampling):
    """read_raster(max_cells=...) reads a large file onto grid.at_most(max_cells); a file
    within the limit is read as it is."""
    from trailblazer.warp import coarser

    g = GridSpec.from_bounds((600000, 5530000, 601270, 5530830), 10, "EPSG:32632")
    r = Raster(rng.integers(0, 6, (1, *g.shape)).astype(np.float32), g, ("semantic",))
    path = write_raster(r, tmp_path / "s.tif")
    same = read_raster(path, max_cells=g.shape[0] * g.shape[1], resampling=resampling)
    np.testing.assert_array_equal(same.data, r.data)
    small = read_raster(path, max_cells=500, resampling=resampling)
    assert small.grid == g.at_most(500) and small.grid.bounds == g.bounds
    assert small.band_names == ("semantic",)
    if resampling == "nearest":  # GDAL's decimated read takes the cell under each centre
        np.testing.assert_array_equal(small.data, coarser(r, 500).data)
    else:
        assert small.data.min() >= 0 and small.data.max() <= 5
    with pytest.raises(InputError, match="unknown resampling"):
        read_raster(path, max_cells=500, resampling="sharpest")


def test_output_exists_and_no_partial_file(tmp_path, grid):
    r = Raster(np.zeros((1, 20, 30), np.float32), grid, ("a",))
    p = write_raster(r, tmp_path / "a.tif")
    with pytest.raises(OutputExistsError):
        write_raster(r, p)
    write_raster(r, p, overwrite=True)

    class Boom(RuntimeError):
        pass

    with pytest.raises(Boom), atomic_path(tmp_path / "b.tif") as tmp:
        tmp.write_bytes(b"half")
        raise Boom
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.tif"]


def test_float64_beyond_float32_is_refused_not_made_infinite(tmp_path, grid):
    from trailblazer.errors import InputError

    data = np.ones((1, 20, 30))
    data[0, 3, 4] = -1e39  # float32 would write -inf
    with pytest.raises(InputError, match=r"c.tif: value -1e\+39 is beyond float32's range"):
        write_raster(Raster(data, grid, ("cost",)), tmp_path / "c.tif")
    assert not (tmp_path / "c.tif").exists()
    data[0, 3, 4] = np.inf  # infinite values stay what they are
    write_raster(Raster(data, grid, ("cost",)), tmp_path / "c.tif")


def test_read_errors(tmp_path, check_read_errors):
    check_read_errors(read_raster, tmp_path, ".tif", "not a tiff")


def test_crs_from_user_text_and_files(tmp_path):
    from pyproj import CRS

    from trailblazer.errors import CRSError
    from trailblazer.io.crs import crs_from_user

    wkt = CRS.from_epsg(2994).to_wkt()
    assert crs_from_user(wkt).to_epsg() == 2994  # long WKT text is not taken for a path
    assert crs_from_user("EPSG:32632").to_epsg() == 32632
    f = tmp_path / "site.prj"
    f.write_text(wkt)
    assert crs_from_user(str(f)).to_epsg() == 2994
    bad = tmp_path / "bad.wkt"
    bad.write_text("nonsense")
    with pytest.raises(InputFileError, match="bad.wkt"):
        crs_from_user(str(bad))
    with pytest.raises(CRSError):
        crs_from_user("EPSG:0")


def test_models_package_is_lazy():
    import subprocess
    import sys

    code = (
        "import sys, trailblazer.models as m; assert 'torch' not in sys.modules; "
        "m.CostmapNet; assert 'torch' in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
