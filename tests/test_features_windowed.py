"""Windowed feature stacks (``write_feature_stack`` by blocks) equal the whole-grid stack.

Bitwise, band by band, with the same tags: on the demo site (SRTM + OSM), for blocks not
dividing the grid and blocks smaller than the halo; on the two North Bayreuth SRTM tiles
across their seam at lat 50 (where a block's DEM read must see both tiles); on a 2-worker
Dask cluster; through ``trailblazer features --block``. Also: the automatic switch to
blocks when the whole stack would not fit, the fallback for inputs the blocks do not
read, and a failure mid-run leaving the previous output intact.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import trailblazer.stack as stack_mod
from trailblazer.blocks import Engine
from trailblazer.cli.main import main
from trailblazer.errors import InputError
from trailblazer.io.geotiff import read_header, read_raster
from trailblazer.io.imagery import image_info, overview_for
from trailblazer.raster import Raster
from trailblazer.site.defaults import demo_inputs
from trailblazer.stack import (
    FEATURE_BANDS,
    FeatureInputs,
    build_feature_stack,
    site_grid,
    windowed_problem,
    write_feature_stack,
)


def assert_same_stack(whole: Raster, path: Path) -> None:
    """The stack file at ``path`` holds ``whole`` bit for bit (NaN where NaN), tags too."""
    got = read_raster(path)
    assert got.grid == whole.grid
    assert got.band_names == whole.band_names == FEATURE_BANDS
    unequal = [
        b for b in FEATURE_BANDS if not np.array_equal(got.band(b), whole.band(b), equal_nan=True)
    ]
    assert unequal == []
    assert got.tags == whole.tags


@pytest.fixture(scope="module")
def demo() -> tuple[FeatureInputs, Any]:
    files = demo_inputs()
    inputs = FeatureInputs(dem=[files["dem"]], osm=files["osm"])
    return inputs, site_grid(inputs, 30.0)


@pytest.fixture(scope="module")
def demo_whole(demo: tuple[FeatureInputs, Any]) -> Raster:
    inputs, grid = demo
    return build_feature_stack(inputs, grid)


def test_blocks_not_dividing_the_grid(demo, demo_whole, tmp_path):
    inputs, grid = demo
    assert grid.shape[0] % 100 and grid.shape[1] % 100
    out = write_feature_stack(inputs, grid, tmp_path / "s.tif", block=100)
    assert out.blocks == 9 and out.stack is None and out.semantic_source == "osm"
    assert_same_stack(demo_whole, tmp_path / "s.tif")
    # A tiled file, so later stages read it by windows.
    assert read_header(tmp_path / "s.tif").block_shape == (256, 256)
    # The stack has content on both sides of every block edge (the seams are real cells).
    whole = demo_whole.band("slope")
    assert np.isfinite(whole[99:101, :]).all() and np.isfinite(whole[:, 99:101]).all()


def test_blocks_smaller_than_the_halo(demo, tmp_path):
    inputs, grid = demo
    sub = grid.subgrid(stack_mod.Window(100, 120, 11, 13))
    whole = build_feature_stack(inputs, sub)
    job = stack_mod._StackJob.of(inputs, sub, {})
    assert job.halo > 3  # slope stencil + two SRTM pixels (~90 m) at 30 m
    for block in (1, 3):
        path = tmp_path / f"b{block}.tif"
        write_feature_stack(inputs, sub, path, block=block)
        assert_same_stack(whole, path)


def test_north_bayreuth_tile_seam(shared_data, tmp_path):
    """Two SRTM tiles meeting at lat 50: blocks on either side read both where the
    bilinear kernel needs both, so the seam is as on the whole grid."""
    srtm = sorted((shared_data / "dem" / "srtm3").glob("*.hgt.zip"))
    inputs = FeatureInputs(dem=srtm, osm=shared_data / "osm" / "north-bayreuth.osm.gz")
    grid = site_grid(inputs, 30.0, bounds=(11.52, 49.985, 11.56, 50.015), bounds_crs="EPSG:4326")
    whole = build_feature_stack(inputs, grid)
    write_feature_stack(inputs, grid, tmp_path / "nb.tif", block=33)
    assert_same_stack(whole, tmp_path / "nb.tif")


def test_two_dask_workers_equal_serial(demo, demo_whole, tmp_path):
    inputs, grid = demo
    path = tmp_path / "dask.tif"
    done: list[tuple[int, int]] = []
    out = write_feature_stack(
        inputs,
        grid,
        path,
        block=128,
        engine=Engine(workers=2),
        block_progress=lambda d, t: done.append((d, t)),
    )
    assert out.blocks == 6 and done[-1] == (6, 6)
    assert_same_stack(demo_whole, path)


def test_dem_coarser_than_the_cells_falls_back(demo, tmp_path, caplog):
    """At 60 m the demo's SRTM (60 × 93 m pixels) is downsampled: GDAL's kernel then widens
    by a factor it computes per warped region, so the stack is built on the whole grid."""
    inputs, _ = demo
    grid = site_grid(inputs, 60.0)
    assert "not finer than the DEM pixels" in (windowed_problem(inputs, grid) or "")
    assert windowed_problem(inputs, site_grid(inputs, 45.0)) is None
    with caplog.at_level(logging.WARNING, logger="trailblazer.stack"):
        out = write_feature_stack(inputs, grid, tmp_path / "c.tif", block=64)
    assert out.blocks == 0 and "on the whole grid" in caplog.text


def test_cli_block(demo_whole, tmp_path, capsys):
    files = demo_inputs()
    out = tmp_path / "cli.tif"
    args = ["--dem", files["dem"], "--osm", files["osm"], "--resolution", "30"]
    argv = ["features", *map(str, args), "--block", "77", "-o", str(out)]
    assert main(argv) == 0
    assert_same_stack(demo_whole, out)
    # --preview needs the whole stack: refused with --block, writing nothing.
    bad = tmp_path / "bad.tif"
    argv = ["features", *map(str, args), "--block", "77", "--preview", "p.png", "-o", str(bad)]
    assert main(argv) == 2
    assert "--preview" in capsys.readouterr().err
    assert not bad.exists()


def test_automatic_blocks_when_the_whole_grid_does_not_fit(demo, demo_whole, tmp_path, monkeypatch):
    inputs, grid = demo
    monkeypatch.setattr(stack_mod, "stack_fits_memory", lambda grid, image_bands=0: False)
    monkeypatch.setattr(stack_mod, "DEFAULT_BLOCK", 150)
    out = write_feature_stack(inputs, grid, tmp_path / "auto.tif")
    assert out.blocks == 4
    assert_same_stack(demo_whole, tmp_path / "auto.tif")


@pytest.fixture(scope="module")
def autzen_segmented(shared_data, tmp_path_factory) -> tuple[FeatureInputs, Any, Raster]:
    """The Autzen photo (1 ft pixels, Oregon's Lambert CRS in feet) segmented onto 0.55 m UTM
    cells over 300 × 250 m by a small SegFormer (untrained, seed 1: its classes vary), on
    the whole grid: 9 windows of 512² in batches of 2 along each row of windows."""
    from trailblazer.segmentation.files import save_segmenter
    from trailblazer.segmentation.model import make_segmenter

    model = tmp_path_factory.mktemp("seg") / "mit-tiny"
    save_segmenter(make_segmenter("mit-tiny", seed=1), model)
    photo = shared_data / "imagery" / "autzen" / "autzen.jpg"
    inputs = FeatureInputs(image=photo, segmenter=model)
    bounds = (-123.0745, 44.0535, -123.0708, 44.0558)
    grid = site_grid(inputs, 0.55, bounds=bounds, bounds_crs="EPSG:4326")
    return inputs, grid, build_feature_stack(inputs, grid)


def test_the_whole_grid_segments_only_the_pixels_it_needs(autzen_segmented):
    """The whole grid reads the image pixels its windows cover (not the whole photo), and its
    land cover is segment_image_to_grid's on the whole photo."""
    from trailblazer.io.imagery import read_image
    from trailblazer.segmentation import segment_image_to_grid
    from trailblazer.segmentation.files import load_segmenter

    inputs, grid, whole = autzen_segmented
    model = load_segmenter(inputs.segmenter)
    oracle = segment_image_to_grid(model, read_image(inputs.image), grid).data[0]
    np.testing.assert_array_equal(whole.band("landcover"), oracle)


@pytest.mark.parametrize("workers", [None, 2])
def test_segmenter_blocks_equal_the_whole_grid(autzen_segmented, tmp_path, workers):
    """Each block scores the whole grid's windows that meet its pixels, in its batches and
    order: the land cover of blocks of 128 cells (230 pixels, under half a window) is the whole
    grid's bit for bit, serially and on two Dask workers; a block's window read natively."""
    inputs, grid, whole = autzen_segmented
    assert windowed_problem(inputs, grid) is None
    assert len(np.unique(whole.band("landcover"))) >= 3  # the classes vary across blocks
    engine = None if workers is None else Engine(workers=workers)
    path = tmp_path / "seg.tif"
    out = write_feature_stack(inputs, grid, path, block=128, engine=engine)
    assert out.blocks == int(np.ceil(grid.shape[0] / 128) * np.ceil(grid.shape[1] / 128))
    assert out.semantic_source == "segmenter"
    got = read_raster(path)
    assert got.tags == whole.tags and got.tags["semantic_source"] == "segmenter"
    for b in ("landcover", "semantic"):
        assert np.array_equal(got.band(b), whole.band(b))


@pytest.fixture(scope="module")
def bcts(shared_data) -> list[Path]:
    return sorted((shared_data / "lidar" / "bcts").glob("bcts_*.laz"))


@pytest.mark.parametrize(("resolution", "block", "dem"), [(2.0, 180, False), (2.5, 72, True)])
def test_lidar_blocks_equal_the_whole_grid(bcts, shared_data, tmp_path, resolution, block, dem):
    """The four BCTS tiles (and their 5 m DSM filling what the LiDAR has not), by blocks
    that cut across the tiles' seams: every band and tag as on the whole grid."""
    extra = [shared_data / "lidar" / "bcts" / "bcts_dsm_5m.tif"] if dem else []
    inputs = FeatureInputs(lidar=bcts, dem=extra)
    assert windowed_problem(inputs) is None
    grid = site_grid(inputs, resolution)
    whole = build_feature_stack(inputs, grid)
    out = write_feature_stack(inputs, grid, tmp_path / "l.tif", block=block)
    assert out.blocks >= 3 and out.stack is None
    assert_same_stack(whole, tmp_path / "l.tif")
    assert whole.tags["lidar_ground_source"] == "class 2"
    assert np.isfinite(whole.band("intensity")).mean() > 0.5 and whole.band("density").max() > 0


def test_lidar_blocks_on_two_dask_workers(bcts, tmp_path):
    inputs = FeatureInputs(lidar=bcts)
    grid = site_grid(inputs, 4.0)
    whole = build_feature_stack(inputs, grid)
    write_feature_stack(inputs, grid, tmp_path / "d.tif", block=64, engine=Engine(workers=2))
    assert_same_stack(whole, tmp_path / "d.tif")


def test_lidar_blocks_of_a_file_without_ground_class(shared_data, tmp_path):
    las = shared_data / "lidar" / "autzen" / "autzen-utm.las"
    inputs = FeatureInputs(lidar=[las])
    grid = site_grid(inputs, 20.0)
    whole = build_feature_stack(inputs, grid)
    write_feature_stack(inputs, grid, tmp_path / "a.tif", block=8)
    assert_same_stack(whole, tmp_path / "a.tif")


def test_failure_leaves_previous_output(demo, tmp_path, monkeypatch):
    inputs, grid = demo
    path = tmp_path / "s.tif"
    path.write_bytes(b"previous")
    calls = {"n": 0}
    real = stack_mod._stack_block

    def failing(job: Any, window: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 3:
            raise InputError("boom on block 3")
        return real(job, window)

    monkeypatch.setattr(stack_mod, "_stack_block", failing)
    with pytest.raises(InputError, match="boom"):
        write_feature_stack(inputs, grid, path, block=100, overwrite=True)
    assert path.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.tif"]


@pytest.mark.parametrize(
    ("image", "resolution", "block", "level"),
    [
        ("naip/naip_m_4709963_se_14_1_20180716.tif", 10.0, 150, None),
        ("naip/naip_m_4709963_se_14_1_20180716.tif", 25.0, 64, 0),
        ("autzen/autzen.jpg", 2.0, 200, 0),
        ("autzen/autzen.jpg", 3.5, 96, 1),
        ("autzen/autzen.jpg", 7.0, 64, 2),
    ],
)
def test_imagery_bands_by_blocks(shared_data, tmp_path, image, resolution, block, level):
    """NAIP (5 m, RGB + NIR, one overview) and the Autzen JPEG (1 ft, reduced-resolution
    decodings of 1/2, 1/4, 1/8) onto blocks: each read natively from the coarsest overview
    with two pixels a cell, the reflectance bands equal the whole grid's to float32 rounding
    (GDAL's area weights differ in the last bit on a few cells), every other band bitwise."""
    path_in = shared_data / "imagery" / image
    inputs = FeatureInputs(image=path_in)
    grid = site_grid(inputs, resolution)
    assert overview_for(image_info(path_in), grid)[0] == level
    assert windowed_problem(inputs, grid) is None
    whole = build_feature_stack(inputs, grid)
    path = tmp_path / "blocks.tif"
    out = write_feature_stack(inputs, grid, path, block=block)
    assert out.blocks == int(np.ceil(grid.shape[0] / block) * np.ceil(grid.shape[1] / block)) > 1
    got = read_raster(path)
    bands = ("red", "green", "blue", "nir")[: len(whole.band_names) - len(FEATURE_BANDS)]
    assert got.band_names == whole.band_names == (*FEATURE_BANDS, *bands)
    assert got.tags == whole.tags
    for b in whole.band_names:
        a, c = whole.band(b), got.band(b)
        assert np.array_equal(np.isnan(a), np.isnan(c))
        if b in bands:
            assert np.nanmax(np.abs(a - c)) <= 1e-7  # 0-1 reflectance: 1e-7 is ~1 ulp
        else:
            assert np.array_equal(a, c, equal_nan=True)


def test_the_whole_grids_imagery_in_strips(shared_data, monkeypatch):
    """The whole grid reads its reflectance bands in strips of cells (bounded memory): strips
    of a few rows give the cells of one strip, to float32 rounding."""
    photo = shared_data / "imagery" / "autzen" / "autzen.jpg"
    inputs = FeatureInputs(image=photo)
    grid = site_grid(inputs, 3.5)
    one = build_feature_stack(inputs, grid)
    monkeypatch.setattr(stack_mod, "_IMAGE_STRIP_PIXELS", 20_000)  # 7 rows of 3 px cells
    strips = build_feature_stack(inputs, grid)
    for b in ("red", "green", "blue"):
        a, c = one.band(b), strips.band(b)
        assert np.array_equal(np.isnan(a), np.isnan(c)) and np.nanmax(np.abs(a - c)) <= 1e-7


def test_a_broken_segmenter_fails_before_any_block(shared_data, tmp_path):
    """A segmenter directory without its files: the error names it, before any block runs,
    and no stack is left."""
    from trailblazer.errors import ModelFileError

    empty = tmp_path / "seg"
    empty.mkdir()
    photo = shared_data / "imagery" / "autzen" / "autzen.jpg"
    inputs = FeatureInputs(image=photo, segmenter=empty)
    grid = site_grid(inputs, 2.0)
    out = tmp_path / "s.tif"
    with pytest.raises(ModelFileError, match="seg"):
        write_feature_stack(inputs, grid, out, block=64)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["seg"]
