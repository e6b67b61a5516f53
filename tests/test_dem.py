"""Tests of trailblazer.io.dem on real DEMs and small synthetic files."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from pyproj import CRS
from rasterio.errors import NotGeoreferencedWarning

from trailblazer.errors import InputFileError, NoOverlapError
from trailblazer.grid import GridSpec
from trailblazer.io.dem import read_dem, read_dems_on_grid
from trailblazer.warp import reproject_raster, to_rasterio_crs

BAYREUTH = (11.40, 49.88, 11.67, 50.10)


def _write(
    path: Path, data: np.ndarray, crs: object, transform: Affine, nodata: float | None = None
) -> Path:
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=data.shape[1],
        height=data.shape[0],
        count=1,
        dtype=data.dtype.name,
        crs=to_rasterio_crs(crs),
        transform=transform,
        nodata=nodata,
    ) as ds:
        ds.write(data, 1)
    return path


@pytest.fixture(scope="module")
def bayreuth_grid() -> GridSpec:
    return GridSpec.from_bounds(BAYREUTH, 30, "EPSG:32632", bounds_crs="EPSG:4326")


def test_srtm_zip_native(shared_data: Path) -> None:
    r = read_dem(shared_data / "dem/srtm3/N50E011.hgt.zip")
    assert r.band_names == ("height",) and r.data.dtype == np.float32
    assert r.shape == (1201, 1201) and r.grid.crs.to_epsg() == 4326
    assert r.tags["vertical_datum"] == "EGM96"
    h = r.band("height")
    assert np.isnan(h).any() and np.isfinite(h).mean() > 0.999  # the few voids are NaN
    assert 100 < np.nanmin(h) < 200 and 1000 < np.nanmax(h) < 1100  # Main valley .. Fichtelgebirge


def test_srtm_mosaic_on_utm_grid(shared_data: Path, bayreuth_grid: GridSpec) -> None:
    tiles = sorted((shared_data / "dem/srtm3").glob("*.hgt.zip"))
    out = read_dems_on_grid(tiles, bayreuth_grid)
    h = out.band("height")
    assert out.grid == bayreuth_grid and out.tags["vertical_datum"] == "EGM96"
    assert np.isfinite(h).all()
    # North Bayreuth: valleys near 300 m, hills to about 600 m.
    assert 250 < h.min() < 350 and 550 < h.max() < 700
    # Oracle: the two tiles joined by hand (they share the lat 50 row) and warped once.
    a, b = (read_dem(t) for t in tiles)  # N49, N50
    assert a.grid.transform.f == pytest.approx(b.grid.transform.f - 1.0)
    joined = np.concatenate([b.data[:, :-1], a.data], axis=1)
    ref_grid = GridSpec(b.grid.crs, b.grid.transform, (joined.shape[1], joined.shape[2]))
    from trailblazer.raster import Raster

    ref = reproject_raster(Raster(joined, ref_grid, ("height",), float("nan")), bayreuth_grid)
    np.testing.assert_allclose(h, ref.band("height"), atol=1e-3)
    # No seam: row-to-row changes across lat 50 look like everywhere else.
    _, lat = bayreuth_grid.lonlat(
        np.arange(bayreuth_grid.height), np.full(bayreuth_grid.height, bayreuth_grid.width // 2)
    )
    seam = int(np.argmin(np.abs(lat - 50.0)))
    step = np.median(np.abs(np.diff(h, axis=0)), axis=1)
    assert step[seam - 2 : seam + 2].max() < 2 * np.median(step)


def test_mean_mosaic_agrees_on_shared_row(shared_data: Path, bayreuth_grid: GridSpec) -> None:
    tiles = sorted((shared_data / "dem/srtm3").glob("*.hgt.zip"))
    first = read_dems_on_grid(tiles, bayreuth_grid).band("height")
    mean = read_dems_on_grid(tiles[::-1], bayreuth_grid, mosaic="mean").band("height")
    np.testing.assert_allclose(first, mean, atol=1e-3)


def test_bigtujunga_utm(shared_data: Path) -> None:
    p = shared_data / "dem/utm/bigtujunga.tif"
    r = read_dem(p)
    assert r.grid.crs.to_epsg() == 32611 and r.shape == (643, 1197)
    h = r.band("height")
    with rasterio.open(p) as ds:
        raw = ds.read(1)
    np.testing.assert_array_equal(np.isnan(h), raw == 32767)
    assert np.nanmin(h) == 315 and np.nanmax(h) == 2295
    assert r.tags["vertical_datum"] == "unknown"
    # A window of it on a 60 m grid: values stay within the DEM's range.
    b = r.grid.bounds
    g = GridSpec.from_bounds((b[0] + 3000, b[1] + 3000, b[0] + 9000, b[1] + 9000), 60, "EPSG:32611")
    on = read_dems_on_grid([p], g).band("height")
    assert np.isfinite(on).all() and 315 <= on.min() and on.max() <= 2295


def test_geographic_dem_onto_utm(shared_data: Path) -> None:
    p = shared_data / "dem/pysheds_dem.tif"
    r = read_dem(p)
    assert r.grid.crs.is_geographic
    lo, hi = np.nanmin(r.data), np.nanmax(r.data)
    g = GridSpec.from_bounds(r.grid.bounds, 90, "auto", bounds_crs=r.grid.crs)
    on = read_dems_on_grid(p, g).band("height")
    ok = np.isfinite(on)
    assert ok.mean() > 0.8 and lo - 1e-3 <= on[ok].min() and on[ok].max() <= hi + 1e-3


def test_feet_compound_crs(tmp_path: Path) -> None:
    crs = CRS.from_user_input("EPSG:32611+6360")  # UTM 11N + NAVD88 height (US ft)
    data = np.full((10, 10), 1000.0, np.float32)
    p = _write(tmp_path / "ft.tif", data, crs, Affine(10, 0, 400000, 0, -10, 3800100))
    r = read_dem(p)
    np.testing.assert_allclose(r.band("height"), 1000.0 * 1200 / 3937, rtol=1e-6)
    assert r.tags["vertical_datum"] == "North American Vertical Datum 1988"
    assert r.grid.crs.to_epsg() == 32611


def test_all_nodata_dem_names_file(tmp_path: Path) -> None:
    p = _write(
        tmp_path / "empty.tif",
        np.full((5, 5), -9999, np.int16),
        "EPSG:32632",
        Affine(10, 0, 680000, 0, -10, 5540050),
        nodata=-9999,
    )
    with pytest.raises(InputFileError, match=r"empty.tif"):
        read_dem(p)
    g = GridSpec.from_bounds((680000, 5540000, 680050, 5540050), 10, "EPSG:32632")
    with pytest.raises(InputFileError, match=r"empty.tif.*nodata"):
        read_dems_on_grid([p], g)


def test_nodata_within_grid_only(tmp_path: Path) -> None:
    data = np.full((10, 20), 500.0, np.float32)
    data[:, :10] = np.nan
    p = _write(
        tmp_path / "half.tif",
        data,
        "EPSG:32632",
        Affine(10, 0, 0, 0, -10, 100),
        nodata=float("nan"),
    )
    g = GridSpec.from_bounds((0, 0, 50, 100), 10, "EPSG:32632")
    with pytest.raises(InputFileError, match=r"half.tif.*within"):
        read_dems_on_grid([p], g)


def test_dem_outside_grid(shared_data: Path, bayreuth_grid: GridSpec) -> None:
    p = shared_data / "dem/utm/bigtujunga.tif"
    with pytest.raises(NoOverlapError, match=r"bigtujunga.tif"):
        read_dems_on_grid([p], bayreuth_grid)


def test_text_file_named_tif(tmp_path: Path) -> None:
    p = tmp_path / "notes.tif"
    p.write_text("not a raster\n")
    with pytest.raises(InputFileError, match=r"notes.tif"):
        read_dem(p)
    g = GridSpec.from_bounds((0, 0, 50, 50), 10, "EPSG:32632")
    with pytest.raises(InputFileError, match=r"notes.tif"):
        read_dems_on_grid([p], g)
    with pytest.raises(InputFileError, match=r"missing.tif"):
        read_dem(tmp_path / "missing.tif")


def test_bad_zip(tmp_path: Path) -> None:
    p = tmp_path / "N00E000.hgt.zip"
    p.write_bytes(b"PK not really")
    with pytest.raises(InputFileError, match=r"N00E000.hgt.zip"):
        read_dem(p)


def test_scale_offset_and_missing_crs(tmp_path: Path, write_geotiff: Callable[..., Path]) -> None:
    p = write_geotiff(
        tmp_path / "dm.tif",
        np.full((1, 4, 4), 1234, np.int16),
        crs=to_rasterio_crs("EPSG:32632"),
        transform=Affine(10, 0, 0, 0, -10, 40),
        scales=(0.1,),
        offsets=(100.0,),
    )
    np.testing.assert_allclose(read_dem(p).band("height"), 223.4, rtol=1e-6)
    q = tmp_path / "nocrs.tif"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(
            q, "w", driver="GTiff", width=4, height=4, count=1, dtype="float32"
        ) as ds:
            ds.write(np.ones((4, 4), np.float32), 1)
    with pytest.raises(InputFileError, match=r"nocrs\.tif.*CRS"):
        read_dem(q)


def test_tiles_partly_outside_the_grid(shared_data):
    """Two SRTM tiles for a grid on only one of them: the other is skipped, not an error."""
    from trailblazer.grid import GridSpec
    from trailblazer.io.dem import read_dems_on_grid

    tiles = sorted((shared_data / "dem" / "srtm3").glob("*.hgt.zip"))
    g = GridSpec.from_bounds((11.50, 50.02, 11.55, 50.05), 90, "EPSG:32632", bounds_crs="EPSG:4326")
    r = read_dems_on_grid(tiles, g)
    assert np.isfinite(r.band("height")).all()
    far = GridSpec.from_bounds((2.0, 48.0, 2.1, 48.1), 90, "EPSG:32631", bounds_crs="EPSG:4326")
    with pytest.raises(NoOverlapError, match="N49E011"):
        read_dems_on_grid(tiles, far)


# ----------------------------------------------------------- the site grid and the feature stack


def _tagged(path: Path, tags: dict[str, str] | None = None, description: str | None = None):
    """A 20 × 20 DEM at 10 m in UTM 32N with the given GDAL metadata / band description."""
    data = np.linspace(400.0, 420.0, 400, dtype=np.float32).reshape(20, 20)
    _write(path, data, "EPSG:32632", Affine(10, 0, 680000, 0, -10, 5540200))
    with rasterio.open(path, "r+") as ds:
        if tags:
            ds.update_tags(**tags)
        if description:
            ds.set_band_description(1, description)
    return path


def test_surface_kind_hints(tmp_path: Path, shared_data: Path) -> None:
    cases = {
        "plain.tif": ({}, None, "unknown"),
        "lidar_dtm_1m.tif": ({}, None, "DTM"),
        "site_dsm.tif": ({}, None, "DSM"),
        "site_ndsm.tif": ({}, None, "unknown"),  # heights above ground, neither
        "a.tif": ({"TIFFTAG_IMAGEDESCRIPTION": "Bare-earth terrain"}, None, "DTM"),
        "b.tif": ({"PRODUCT": "Digital Surface Model"}, None, "DSM"),
        "c.tif": ({}, "DSM", "DSM"),
        "dtm_but.tif": ({"SOURCE": "SRTM"}, None, "DSM"),  # metadata before the name
    }
    for name, (tags, desc, kind) in cases.items():
        r = read_dem(_tagged(tmp_path / name, tags, desc))
        assert r.tags["surface_kind"] == kind, (name, r.tags)
        assert r.tags["surface_kinds"].startswith(name)
    srtm = read_dem(shared_data / "dem/srtm3/N50E011.hgt.zip")
    assert srtm.tags["surface_kind"] == "DSM" and "SRTM" in srtm.tags["surface_kinds"]
    g = GridSpec.from_bounds((680000, 5540000, 680200, 5540200), 20, "EPSG:32632")
    both = read_dems_on_grid([tmp_path / "lidar_dtm_1m.tif", tmp_path / "site_dsm.tif"], g)
    assert both.tags["surface_kind"] == "DTM;DSM"
    assert "lidar_dtm_1m.tif: bare-earth" in both.tags["surface_kinds"]


def test_dtm_and_dsm_mixed_warn_once(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import logging

    from trailblazer.stack import FeatureInputs, build_feature_stack, site_grid

    dtm = _tagged(tmp_path / "ground.tif", {"PRODUCT": "DTM, bare earth"})
    dsm = _tagged(tmp_path / "site_dsm_1m.tif")
    inputs = FeatureInputs(dem=[dtm, dsm])
    grid = site_grid(inputs, 20, crs="EPSG:32632")
    with caplog.at_level(logging.WARNING):
        stack = build_feature_stack(inputs, grid)
    mixed = [r for r in caplog.records if "DTM" in r.getMessage() and "DSM" in r.getMessage()]
    assert len(mixed) == 1 and mixed[0].levelno == logging.WARNING
    text = mixed[0].getMessage()
    assert "ground.tif: bare-earth" in text and "site_dsm_1m.tif: surface model" in text
    assert stack.tags["surface_kind_dem"] == "DTM;DSM"
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        build_feature_stack(FeatureInputs(dem=[dtm, _tagged(tmp_path / "x.tif")]), grid)
    assert "DSM" not in caplog.text  # a DTM and a DEM of unknown kind: nothing to say


def test_lidar_ground_and_dsm_mixed_warn(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import logging

    import laspy

    from trailblazer.stack import FeatureInputs, build_feature_stack, site_grid

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.add_crs(CRS.from_epsg(32632))
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array([680000.0, 5540000.0, 0.0])
    gx, gy = np.meshgrid(np.arange(680001.0, 680100, 2.0), np.arange(5540001.0, 5540100, 2.0))
    las = laspy.LasData(header)
    las.x, las.y, las.z = gx.ravel(), gy.ravel(), np.full(gx.size, 405.0)
    las.classification = np.full(gx.size, 2, np.uint8)
    laz = tmp_path / "ground_only.las"
    las.write(laz)
    dsm = _tagged(tmp_path / "canopy_dsm.tif")
    inputs = FeatureInputs(lidar=[laz], dem=[dsm])
    grid = site_grid(inputs, 5, crs="EPSG:32632")
    with caplog.at_level(logging.WARNING):
        stack = build_feature_stack(inputs, grid)
    mixed = [r for r in caplog.records if "mixing bare-earth" in r.getMessage()]
    assert len(mixed) == 1
    assert "ground_only.las: LiDAR slope from a bare-earth" in mixed[0].getMessage()
    assert "canopy_dsm.tif: surface model" in mixed[0].getMessage()
    assert stack.tags["surface_kind_lidar"] == "DTM" and stack.tags["surface_kind_dem"] == "DSM"


def test_geographic_grid_crs_refused(shared_data: Path) -> None:
    from trailblazer.errors import CRSError
    from trailblazer.stack import FeatureInputs, site_grid

    inputs = FeatureInputs(dem=[shared_data / "dem/utm/bigtujunga.tif"])
    with pytest.raises(CRSError) as ei:
        site_grid(inputs, 30, crs="EPSG:4326")
    msg = str(ei.value)
    assert "degrees, not metres" in msg and "--crs auto" in msg and "EPSG:32611" in msg
    assert "no whole cell" not in msg
    with pytest.raises(CRSError, match="degrees, not metres"):
        site_grid(inputs, 30, "EPSG:4326", (-118.2, 34.3, -118.1, 34.4), "EPSG:4326")


def test_grid_crs_off_true_scale_refused(shared_data: Path) -> None:
    """Web Mercator at 34° N is 21 % off true scale: slopes and lengths taken in its metres
    are wrong (a field test found slopes 1.5× too gentle at 50° N); a UTM zone, or a
    national grid used where it is meant to be, passes."""
    from trailblazer.errors import CRSError
    from trailblazer.stack import FeatureInputs, site_grid

    inputs = FeatureInputs(dem=[shared_data / "dem/utm/bigtujunga.tif"])
    with pytest.raises(CRSError) as ei:
        site_grid(inputs, 30, crs="EPSG:3857")
    msg = str(ei.value)
    assert "21.1 % off true scale" in msg and "EPSG:32611" in msg and "--crs auto" in msg
    with pytest.raises(CRSError, match="off true scale"):
        site_grid(inputs, 30, "EPSG:3857", (-118.2, 34.3, -118.1, 34.4), "EPSG:4326")
    assert site_grid(inputs, 30, crs="EPSG:26911").crs.to_epsg() == 26911  # NAD83 / UTM 11N
    assert site_grid(inputs, 30, crs="EPSG:2229").crs.to_epsg() == 2229  # CA zone 5, ft


def test_grid_too_large_refused_up_front(
    shared_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    import trailblazer.stack as stack_mod
    from trailblazer.cli.main import main
    from trailblazer.errors import ResourceError
    from trailblazer.stack import FeatureInputs, site_grid

    dem = shared_data / "dem/utm/bigtujunga.tif"
    out = tmp_path / "f.tif"
    rc = main(["features", "--dem", str(dem), "--resolution", "0.01", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert "1,929,000 × 3,590,999 cells" in err and "TiB" in err, err
    # blocks would fit in memory, the file not on the disk: the disk is named (the memory's
    # "about 0.8 m fits" was wrong advice, a field test found: finer grids ran in blocks)
    assert "uncompressed, but" in err and "free" in err and "coarser --resolution" in err, err
    # A grid that fits passes; with less memory the same grid is refused, naming the bytes.
    inputs = FeatureInputs(dem=[dem])
    rows, cols = site_grid(inputs, 10).shape
    monkeypatch.setattr(stack_mod, "available_memory_bytes", lambda: 10 * 2**20)
    with pytest.raises(ResourceError) as ei:
        site_grid(inputs, 10)
    msg = str(ei.value)
    assert f"{rows:,} × {cols:,} cells" in msg
    assert f"{rows * cols * 12 * 4 / 2**20:.1f} MiB" in msg and "10.0 MiB of memory" in msg, msg
    fits = float(msg.split("about ")[-1].split(" m fits")[0])
    assert 100 < fits < 200
    site_grid(inputs, fits)  # the suggested resolution does fit
    monkeypatch.setattr(stack_mod, "available_memory_bytes", lambda: None)  # unknown: no check
    assert site_grid(inputs, 10).shape == (rows, cols)


def test_one_cell_grid_says_why_no_slope(shared_data: Path) -> None:
    from trailblazer.errors import InputError
    from trailblazer.stack import FeatureInputs, build_feature_stack, site_grid

    inputs = FeatureInputs(dem=[shared_data / "dem/utm/bigtujunga.tif"])
    b = read_dem(inputs.dem[0]).grid.bounds
    x0, y0 = (math.ceil(v / 30) * 30 + 3000 for v in b[:2])
    box = (x0, y0, x0 + 30, y0 + 30)
    grid = site_grid(inputs, 30, "EPSG:32611", box)
    assert grid.shape == (1, 1)
    with pytest.raises(InputError, match="no cell with a neighbouring height"):
        build_feature_stack(inputs, grid)


def test_infinite_heights_are_nodata(tmp_path: Path) -> None:
    data = np.full((6, 6), 250.0, np.float32)
    data[0, 0], data[1, 1] = np.inf, -np.inf
    p = _write(tmp_path / "inf.tif", data, "EPSG:32632", Affine(10, 0, 0, 0, -10, 60), np.inf)
    h = read_dem(p).band("height")
    assert np.isnan(h[0, 0]) and np.isnan(h[1, 1]) and np.isfinite(h).sum() == 34
