"""``trailblazer features`` through the real entry point: real sites and bad inputs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rasterio

from trailblazer.cli.main import main
from trailblazer.io.geotiff import read_raster
from trailblazer.site.defaults import demo_inputs
from trailblazer.stack import FEATURE_BANDS


def argv(out: Path, *options: object) -> list[str]:
    """``trailblazer features OPTIONS -o OUT`` as ``main``'s arguments."""
    return ["features", *(str(o) for o in options), "-o", str(out)]


def run(capsys, out: Path, *options: object) -> tuple[int, str]:
    """Run ``trailblazer features OPTIONS -o OUT``: its exit code and what it printed."""
    rc = main(argv(out, *options))
    captured = capsys.readouterr()
    return rc, captured.err + captured.out


def refused(capsys, tmp_path: Path, *options: object) -> str:
    """Run ``features OPTIONS -o tmp_path/f.tif``, check it exits 2 writing nothing; its message."""
    out = tmp_path / "f.tif"
    rc, msg = run(capsys, out, *options)
    assert rc == 2, msg
    assert not out.exists()
    return msg


@pytest.fixture(scope="module")
def demo_stack(tmp_path_factory):
    """The shipped demo site (SRTM + OSM) at 30 m, built once through the CLI."""
    out = tmp_path_factory.mktemp("demo") / "features.tif"
    files = demo_inputs()
    inputs = ("--dem", files["dem"], "--osm", files["osm"])
    rc = main(argv(out, *inputs, "--resolution", "30", "--preview", out.with_suffix(".png")))
    assert rc == 0
    return out


def test_demo_site_stack(demo_stack):
    r = read_raster(demo_stack)
    assert r.band_names == FEATURE_BANDS
    assert r.grid.crs.to_epsg() == 32632  # UTM 32N chosen automatically
    assert r.grid.res == (30.0, 30.0)
    with rasterio.open(demo_stack) as ds:
        assert ds.descriptions == FEATURE_BANDS
    h = r.band("height")
    assert np.isfinite(h).mean() > 0.99
    assert 280 < np.nanmin(h) and np.nanmax(h) < 520  # SRTM over the site: 308–496 m
    s = r.band("slope")
    assert 0 <= np.nanmin(s) and np.nanmax(s) < 45
    assert np.isnan(r.band("intensity")).all()  # no LiDAR
    assert (r.band("density") == 0).all()
    sem = r.band("semantic")
    assert set(np.unique(sem)) <= {0, 1, 2, 3, 4, 5}
    # Tracks are traversable in the semantic layer, and a good share of the site is tracks.
    tracks = r.band("tracks") > 0
    assert tracks.sum() > 500
    assert (sem[tracks & (r.band("waterways") == 0)] == 1).mean() > 0.9
    assert (r.band("landcover") == 3).sum() > 100  # forests
    assert r.tags["semantic_source"] == "osm"
    assert "EGM96" in r.tags["vertical_datum_dem"]
    assert demo_stack.with_suffix(".png").stat().st_size > 50_000


def test_output_exists_needs_overwrite(demo_stack, capsys):
    before = demo_stack.stat().st_mtime_ns
    rc, msg = run(capsys, demo_stack, "--dem", demo_inputs()["dem"], "--resolution", "30")
    assert rc == 2 and "exists" in msg and str(demo_stack) in msg
    assert demo_stack.stat().st_mtime_ns == before


@pytest.mark.parametrize("res", ["0", "-5"])
def test_bad_resolution(tmp_path, capsys, res):
    msg = refused(capsys, tmp_path, "--dem", demo_inputs()["dem"], "--resolution", res)
    assert "resolution" in msg


@pytest.mark.parametrize("imax", ["0", "-3", "nan"])
def test_bad_intensity_max(tmp_path, capsys, imax):
    msg = refused(
        capsys,
        tmp_path,
        "--dem",
        demo_inputs()["dem"],
        "--resolution",
        "30",
        "--intensity-max",
        imax,
    )
    assert "(--intensity-max) must be a finite number above" in msg, msg


def test_unknown_crs(tmp_path, capsys):
    dem = demo_inputs()["dem"]
    msg = refused(capsys, tmp_path, "--dem", dem, "--resolution", "30", "--crs", "EPSG:12345678")
    assert "EPSG:12345678" in msg


def test_no_overlap(tmp_path, capsys):
    box = ("--bounds", "2", "48", "2.1", "48.1", "--bounds-crs", "EPSG:4326")
    msg = refused(capsys, tmp_path, "--dem", demo_inputs()["dem"], "--resolution", "30", *box)
    assert "overlap" in msg and "bayreuth_dem.tif" in msg
    assert list(tmp_path.iterdir()) == []


def test_inputs_far_apart(tmp_path, capsys, shared_data):
    """A DEM of California with the OSM of Bavaria: the DEM named, not a projection's box
    (it was "box (376313.6, ...) has no interior in the target CRS")."""
    dem = shared_data / "dem/utm/bigtujunga.tif"
    msg = refused(
        capsys, tmp_path, "--dem", dem, "--osm", demo_inputs()["osm"], "--resolution", "60"
    )
    assert "bigtujunga.tif: the inputs lie too far apart to share a grid" in msg
    assert "no interior" not in msg
    assert list(tmp_path.iterdir()) == []


def test_messages_name_what_is_wrong(tmp_path, capsys, shared_data):
    """Found by a field test: a folder given as a LiDAR file, a .wkt that is not there, an
    image given as a DEM, an output under a file (each was "does not exist", "unknown CRS"
    or, for the image, heights of 0-255 m)."""
    dem = demo_inputs()["dem"]
    (tmp_path / "tiles").mkdir()
    msg = refused(capsys, tmp_path, "--lidar", tmp_path / "tiles", "--resolution", "30")
    assert "tiles: is a folder" in msg
    laz = shared_data / "lidar/autzen/autzen_trim.laz"
    msg = refused(capsys, tmp_path, "--lidar", laz, "--lidar-crs", "nope.wkt", "--resolution", "30")
    assert "nope.wkt: --lidar-crs: CRS file not found" in msg
    naip = next((shared_data / "imagery/naip").glob("*.tif"))  # 4 bands of uint8
    msg = refused(capsys, tmp_path, "--dem", naip, "--resolution", "30")
    assert "4 bands of uint8: an image, not a DEM" in msg and "--image" in msg
    (tmp_path / "afile").write_text("x")
    rc, msg = run(capsys, tmp_path / "afile" / "f.tif", "--dem", dem, "--resolution", "30")
    assert rc == 2 and "afile is a file, not a folder" in msg


def test_all_nodata_dem(tmp_path, capsys):
    src = demo_inputs()["dem"]
    bad = tmp_path / "empty_dem.tif"
    with rasterio.open(src) as ds:
        profile = ds.profile
        data = np.full(
            (ds.height, ds.width),
            ds.nodata if ds.nodata is not None else -32768,
            dtype=ds.dtypes[0],
        )
        profile["nodata"] = -32768 if ds.nodata is None else ds.nodata
    with rasterio.open(bad, "w", **profile) as dst:
        dst.write(data, 1)
    msg = refused(capsys, tmp_path, "--dem", bad, "--resolution", "30")
    assert "empty_dem.tif" in msg and "nodata" in msg


def test_not_osm(tmp_path, capsys):
    bad = tmp_path / "fake.osm.pbf"
    bad.write_bytes(b"this is not OpenStreetMap data\n" * 10)
    msg = refused(
        capsys, tmp_path, "--dem", demo_inputs()["dem"], "--osm", bad, "--resolution", "30"
    )
    assert "fake.osm.pbf" in msg


def test_bad_lidar_files(tmp_path, capsys, shared_data):
    laz = shared_data / "lidar" / "autzen" / "autzen_trim.laz"
    truncated = tmp_path / "cut.laz"
    truncated.write_bytes(laz.read_bytes()[:5000])
    text = tmp_path / "text.las"
    text.write_text("x,y,z\n1,2,3\n")
    for bad in (truncated, text):
        assert bad.name in refused(capsys, tmp_path, "--lidar", bad, "--resolution", "2")


def test_lidar_without_crs(tmp_path, capsys, shared_data):
    thin = shared_data / "lidar" / "autzen" / "autzen-thin-srs.las"
    msg = refused(capsys, tmp_path, "--lidar", thin, "--resolution", "10")
    assert "autzen-thin-srs.las" in msg and "--lidar-crs" in msg
    wkt = shared_data / "lidar" / "autzen" / "autzen-srs.wkt"
    out = tmp_path / "f.tif"
    rc, msg = run(capsys, out, "--lidar", thin, "--lidar-crs", wkt, "--resolution", "10")
    assert rc == 0, msg
    r = read_raster(out)
    assert r.grid.crs.to_epsg() == 32610
    h = r.band("height")
    assert 100 < np.nanmedian(h) < 200  # metres, not feet


@pytest.mark.slow
def test_north_bayreuth_dem_osm(tmp_path, shared_data):
    """The whole North Bayreuth site from the two SRTM tiles and its OSM extract at 30 m."""
    out = tmp_path / "nb.tif"
    srtm = sorted((shared_data / "dem" / "srtm3").glob("*.hgt.zip"))
    dems = [a for p in srtm for a in ("--dem", p)]
    osm = shared_data / "osm" / "north-bayreuth.osm.gz"
    preview = tmp_path / "nb.png"
    assert main(argv(out, *dems, "--osm", osm, "--resolution", "30", "--preview", preview)) == 0
    r = read_raster(out)
    assert r.grid.crs.to_epsg() == 32632
    # The extract's header box (lon 11.48–11.61, lat 49.97–50.05: 9 × 8.3 km) at 30 m.
    assert 280 < r.shape[1] < 310 and 255 < r.shape[0] < 285
    assert np.isfinite(r.band("height")).mean() > 0.99
    # No seam at the SRTM tile boundary (lat 50°): rows either side differ like any others.
    h = r.band("height")
    d = np.nanmean(np.abs(np.diff(h, axis=0)), axis=1)
    assert np.nanmax(d) < 5 * np.nanmedian(d) + 5
    assert (r.band("tracks") > 0).sum() > 3000
    assert (r.band("waterways") > 0).sum() > 500
    assert (r.band("landcover") == 3).sum() > 10_000  # forests


@pytest.mark.slow
def test_bcts_four_tiles(tmp_path, shared_data):
    """Four adjoining BCTS LiDAR tiles (2.8 M points) at 1 m: one seamless grid."""
    tiles = sorted((shared_data / "lidar" / "bcts").glob("bcts_*.laz"))
    assert len(tiles) == 4
    out = tmp_path / "bcts.tif"
    lidar = [a for p in tiles for a in ("--lidar", p)]
    assert main(argv(out, *lidar, "--resolution", "1", "--preview", tmp_path / "bcts.png")) == 0
    r = read_raster(out)
    assert r.grid.crs.to_epsg() == 32609  # northern Vancouver Island, lon ≈ −127.6: UTM 9N
    valid = r.band("valid") > 0
    # The tiles' footprint is a rectangle in BC Albers, tilted in UTM: wedges at the corners.
    assert valid.mean() > 0.75
    inten = r.band("intensity")
    assert np.nanmax(inten) <= 1 and np.nanmin(inten) >= 0
    dens = r.band("density")
    assert 1 < np.median(dens[dens > 0]) < 50
    # Seamless: no all-empty row or column strip inside the data footprint.
    rows = np.where(valid.any(axis=1))[0]
    cols = np.where(valid.any(axis=0))[0]
    inner = valid[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    assert inner.any(axis=0).all() and inner.any(axis=1).all()
    s = r.band("slope")
    # Forested hillside rising ~90 m over 1 km, with steep banks.
    assert 4 < np.nanmedian(s) < 20 and np.nanpercentile(s, 95) > 20


def test_cli_help_and_entry_point():
    exe = Path(sys.executable).parent / "trailblazer"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "trailblazer"]
    p = subprocess.run(
        [*cmd, "features", "--help"], capture_output=True, text=True, timeout=120, check=False
    )
    assert p.returncode == 0
    for opt in (
        "--lidar",
        "--lidar-crs",
        "--dem",
        "--image",
        "--osm",
        "--resolution",
        "--crs",
        "--bounds",
        "--bounds-crs",
        "--preview",
        "--overwrite",
    ):
        assert opt in p.stdout


def test_trailblazer_import_is_light():
    code = (
        "import sys, trailblazer.cli.main; "
        "heavy = [m for m in ('torch', 'transformers') if m in sys.modules]; "
        "print(heavy); sys.exit(1 if heavy else 0)"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert p.returncode == 0, p.stdout + p.stderr


def test_features_with_segmenter(tmp_path, capsys):
    """--image + --segmenter: the land cover comes from the SegFormer model, and it says so."""
    from trailblazer.grid import GridSpec
    from trailblazer.io.geotiff import write_raster
    from trailblazer.raster import Raster
    from trailblazer.segmentation.files import save_segmenter
    from trailblazer.segmentation.model import make_segmenter

    g = GridSpec.from_bounds((600000, 5540000, 600640, 5540480), 2.0, "EPSG:32632")
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (3, *g.shape), dtype=np.uint8)
    photo = write_raster(Raster(img, g, ("red", "green", "blue")), tmp_path / "photo.tif")
    model_dir = tmp_path / "seg"
    save_segmenter(make_segmenter("mit-tiny", seed=1), model_dir)
    out = tmp_path / "f.tif"
    dem = tmp_path / "dem.tif"
    write_raster(Raster(np.full((1, *g.shape), 400.0, np.float32), g, ("height",)), dem)
    options = ("--image", photo, "--segmenter", model_dir, "--dem", dem, "--resolution", "10")
    rc, msg = run(capsys, out, *options)
    assert rc == 0, msg
    r = read_raster(out)
    assert r.tags["semantic_source"] == "segmenter"
    assert r.shape == (48, 64)
    lc = r.band("landcover")
    assert set(np.unique(lc)) <= {1, 2, 3, 4, 5} and np.array_equal(lc, r.band("semantic"))
    assert "semantic layer from: segmenter" in msg


def test_input_crs_that_cannot_be_transformed(tmp_path, capsys, write_geotiff):
    """A DEM in a local engineering CRS cannot be placed on Earth: a clear error, exit 2."""
    from affine import Affine

    wkt = 'LOCAL_CS["site grid",LOCAL_DATUM["x",0],UNIT["metre",1],AXIS["X",EAST],AXIS["Y",NORTH]]'
    dem = write_geotiff(
        tmp_path / "local_dem.tif",
        np.full((1, 20, 20), 300, np.float32),
        crs=rasterio.crs.CRS.from_wkt(wkt),
        transform=Affine(30, 0, 0, 0, -30, 600),
    )
    msg = refused(capsys, tmp_path, "--dem", dem, "--resolution", "30")
    assert "local_dem.tif" in msg and "transform" in msg


def test_feature_inputs_take_one_path_alone(tmp_path) -> None:
    """``FeatureInputs(dem="a.tif")`` is one file (a str was split into its characters)."""
    from trailblazer.stack import FeatureInputs

    one = FeatureInputs(dem=str(tmp_path / "a.tif"), lidar=tmp_path / "b.laz")
    assert one.dem == [tmp_path / "a.tif"] and one.lidar == [tmp_path / "b.laz"]
