"""Tests of trailblazer.io.imagery on the Autzen photo, NAIP and synthetic files."""

from __future__ import annotations

import shutil
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from affine import Affine

from trailblazer.errors import InputFileError, NoOverlapError
from trailblazer.grid import GridSpec
from trailblazer.io.imagery import image_info, read_image
from trailblazer.warp import to_rasterio_crs

NAIP = "imagery/naip/naip_m_4709963_se_14_1_20180716.tif"
AUTZEN = "imagery/autzen/autzen.jpg"


def test_autzen_info(shared_data: Path) -> None:
    info = image_info(shared_data / AUTZEN)
    assert info.shape == (4385, 3248) and info.band_names == ("red", "green", "blue")
    assert not info.crs.is_geographic
    assert info.crs.axis_info[0].unit_conversion_factor == pytest.approx(0.3048)
    assert "Lambert" in info.crs.name
    assert info.grid.res == pytest.approx((1.0, 1.0))
    assert info.bounds[0] == pytest.approx(635615.43, abs=0.01)


def test_autzen_on_utm_grid_bounded_memory(shared_data: Path) -> None:
    p = shared_data / AUTZEN
    info = image_info(p)
    grid = GridSpec.from_bounds(info.bounds, 2.0, "EPSG:32610", bounds_crs=info.crs)
    tracemalloc.start()
    try:
        out = read_image(p, grid=grid)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    full_uint8 = 4385 * 3248 * 3
    assert peak < full_uint8 / 2, peak  # never held the photo at full resolution
    assert out.grid == grid and out.band_names == ("red", "green", "blue")
    assert out.data.dtype == np.float32 and np.isnan(out.nodata)
    ok = out.valid_mask()
    assert ok.mean() > 0.85  # the rotated footprint leaves empty corners
    assert np.nanmin(out.data) >= 0 and np.nanmax(out.data) <= 255
    # Oracle: block means of the native photo at the grid cells' centres agree.
    native = read_image(p)
    assert native.data.dtype == np.uint8 and native.nodata == 0
    full = native.data.reshape(3, -1).astype(np.float64)
    np.testing.assert_allclose(
        np.nanmean(out.data, axis=(1, 2)), full[:, (full > 0).all(axis=0)].mean(axis=1), atol=2.0
    )


def test_autzen_aligned_against_native(shared_data: Path) -> None:
    p = shared_data / AUTZEN
    native = read_image(p, bands=["red"])
    # A grid in the photo's own CRS, 4 ft cells exactly on its pixel lattice.
    g = native.grid
    sub = GridSpec(
        g.crs, g.transform @ Affine.translation(100, 200) @ Affine.scale(4, 4), (200, 150)
    )
    out = read_image(p, grid=sub, bands=["red"]).band("red")
    block = native.band("red")[200:1000, 100:700].astype(np.float64)
    want = block.reshape(200, 4, 150, 4).mean(axis=(1, 3))
    assert np.abs(out - want).mean() < 1.5


def test_naip_four_bands(shared_data: Path) -> None:
    p = shared_data / NAIP
    r = read_image(p)
    assert r.band_names == ("red", "green", "blue", "nir")
    assert r.data.dtype == np.uint8 and r.grid.crs.to_epsg() == 26914
    sel = read_image(p, bands=["nir", "red"])
    np.testing.assert_array_equal(sel.band("nir"), r.band("nir"))
    with pytest.raises(InputFileError, match="swir"):
        read_image(p, bands=["swir"])
    g = GridSpec.from_bounds(r.grid.bounds, 20, "EPSG:26914")
    coarse = read_image(p, grid=g, nodata=0)
    assert coarse.data.dtype == np.uint8 and coarse.shape == g.shape
    np.testing.assert_allclose(
        coarse.data.reshape(4, -1).mean(1), r.data.reshape(4, -1).mean(1), atol=2.0
    )


def test_jpeg_without_georeferencing(shared_data: Path, tmp_path: Path) -> None:
    p = tmp_path / "autzen.jpg"
    shutil.copy(shared_data / AUTZEN, p)
    with pytest.raises(InputFileError, match=r"autzen\.jpg.*georeferenced"):
        read_image(p)
    with pytest.raises(InputFileError, match=r"autzen\.jpg"):
        image_info(p)


def test_corrupt_jpeg_is_refused(shared_data: Path, tmp_path: Path) -> None:
    """Overwritten JPEG data is an error naming the file and libjpeg's reason: GDAL only logs
    libjpeg's warnings by default, and the damaged pixels were read with exit 0."""
    src = shared_data / "imagery/autzen"
    for name in ("autzen.jpg.aux.xml", "autzen.wld"):
        shutil.copy(src / name, tmp_path / name)
    raw = bytearray((src / "autzen.jpg").read_bytes())
    raw[600_000:602_000] = np.random.default_rng(0).integers(0, 256, 2000, np.uint8).tobytes()
    bad = tmp_path / "autzen.jpg"
    bad.write_bytes(bytes(raw))
    info = image_info(bad)  # the header is intact
    grid = GridSpec.from_bounds(info.bounds, 8.0, "EPSG:32610", bounds_crs=info.crs)
    with pytest.raises(InputFileError, match=r"autzen\.jpg.*(Corrupt JPEG|libjpeg).*damaged"):
        read_image(bad, grid=grid)


def test_world_file_alone_needs_a_crs(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "imagery/autzen"
    shutil.copy(src / "autzen.jpg", tmp_path / "autzen.jpg")
    shutil.copy(src / "autzen.wld", tmp_path / "autzen.wld")
    with pytest.raises(InputFileError, match=r"autzen\.jpg.*CRS"):
        image_info(tmp_path / "autzen.jpg")
    ref = image_info(src / "autzen.jpg")
    info = image_info(tmp_path / "autzen.jpg", crs=ref.crs)
    # The world file (pixel-centre convention) and the aux.xml give the same grid.
    assert info.grid == ref.grid


def test_image_outside_grid(shared_data: Path) -> None:
    g = GridSpec.from_bounds((600000, 5500000, 601000, 5501000), 10, "EPSG:32632")
    with pytest.raises(NoOverlapError, match="naip"):
        read_image(shared_data / NAIP, grid=g)


def test_synthetic_rgba_png_with_world_file(
    tmp_path: Path, write_geotiff: Callable[..., Path]
) -> None:
    data = np.zeros((4, 20, 30), np.uint8)
    data[0], data[1], data[2] = 200, 100, 50
    data[3] = 255
    data[3, :, :10] = 0  # transparent left third
    p = write_geotiff(
        tmp_path / "img.tif",
        data,
        crs=to_rasterio_crs("EPSG:32632"),
        transform=Affine(1, 0, 500000, 0, -1, 5000020),
        photometric="RGB",
        alpha="YES",
    )
    r = read_image(p)
    assert r.band_names == ("red", "green", "blue")
    assert np.all(r.band("red")[:, :10] == 0) and np.all(r.band("red")[:, 10:] == 200)
    g = GridSpec.from_bounds((500000, 5000000, 500030, 5000020), 2, "EPSG:32632")
    on = read_image(p, grid=g)
    assert np.isnan(on.band("red")[:, :5]).all()
    np.testing.assert_allclose(on.band("green")[:, 5:], 100)


def test_not_an_image(tmp_path: Path) -> None:
    p = tmp_path / "photo.png"
    p.write_text("hello")
    with pytest.raises(InputFileError, match=r"photo\.png"):
        read_image(p)


def test_alpha_and_file_nodata_both_mask(tmp_path, write_geotiff):
    """With an alpha band, pixels at the file's nodata value still become nodata."""
    from rasterio.enums import ColorInterp

    from trailblazer.grid import GridSpec
    from trailblazer.io.imagery import read_image

    g = GridSpec.from_bounds((600000, 5540000, 600100, 5540100), 10, "EPSG:32632")
    rgba = np.full((4, 10, 10), 120, np.uint8)
    rgba[3] = 255
    rgba[3, 0, 0] = 0  # transparent
    rgba[:3, 5, 5] = 0  # the file's nodata value, opaque
    bands = [ColorInterp.red, ColorInterp.green, ColorInterp.blue, ColorInterp.alpha]
    p = tmp_path / "rgba.tif"
    write_geotiff(p, rgba, crs="EPSG:32632", transform=g.transform, nodata=0, colorinterp=bands)
    r = read_image(p, grid=g, resampling="nearest")
    red = r.band("red")
    assert np.isnan(red[0, 0]) and np.isnan(red[5, 5])
    assert np.isfinite(red).sum() == 98


def test_a_window_of_pixels_and_an_overview_level(shared_data: Path, tmp_path: Path) -> None:
    """``window`` reads those pixels of the native grid (alpha and nodata as the whole image);
    ``overview`` opens an overview level as an image of its own grid. A window off the image,
    a window with a grid, or an overview the file lacks: clear errors naming the file."""
    from trailblazer.errors import InputError
    from trailblazer.grid import Window

    p = shared_data / AUTZEN
    info = image_info(p)
    assert info.overviews == (2, 4, 8)
    whole = read_image(p, overview=1)
    assert whole.shape == (1097, 812) and whole.grid.res == pytest.approx((4.0, 4385 / 1097))
    w = Window(300, 211, 57, 91)
    part = read_image(p, overview=1, window=w)
    assert part.grid == whole.grid.subgrid(w) and part.nodata == whole.nodata
    np.testing.assert_array_equal(part.data, whole.data[(slice(None), *w.slices)])
    with pytest.raises(InputError, match=r"autzen\.jpg: pixels Window.* not inside the image"):
        read_image(p, overview=1, window=Window(1090, 0, 10, 10))
    with pytest.raises(InputError, match="a grid or a window"):
        read_image(p, grid=whole.grid, window=w)
    naip = shared_data / NAIP
    assert image_info(naip).overviews == (2,)
    with pytest.raises(InputFileError, match=r"naip_m.*\.tif.*overview level 1"):
        read_image(naip, overview=1)


def test_overview_for_keeps_two_pixels_a_cell(shared_data: Path) -> None:
    from trailblazer.io.imagery import overview_for

    info = image_info(shared_data / AUTZEN)  # 1 ft pixels; overviews 2, 4, 8
    for cell_m, level in ((0.5, None), (1.0, None), (2.0, 0), (3.0, 1), (10.0, 2), (50.0, 2)):
        grid = GridSpec.from_bounds(info.bounds, cell_m, info.crs)  # metres
        got, px = overview_for(info, grid)
        factor = 1 if got is None else info.overviews[got]
        assert got == level and px == pytest.approx(cell_m / 0.3048 / factor)
        assert px >= 2 or got is None
    beside = GridSpec.from_bounds((0, 0, 100, 100), 1.0, info.crs)
    with pytest.raises(NoOverlapError, match="photo.jpg: image does not overlap"):
        overview_for(info, beside, "photo.jpg")


def test_overview_for_picks_the_coarsest_whatever_the_files_order(tmp_path: Path) -> None:
    """A file lists its overviews in the order they were built (here 8, 16, then 2, 4)."""
    import rasterio
    from rasterio.enums import Resampling

    from trailblazer.io.imagery import overview_for

    path = tmp_path / "built_twice.tif"
    profile = {
        "driver": "GTiff", "width": 512, "height": 512, "count": 3, "dtype": "uint8",
        "crs": to_rasterio_crs("EPSG:32610"), "transform": Affine(1.0, 0, 500000, 0, -1.0, 4e6),
        "tiled": True,
    }  # fmt: skip
    with rasterio.open(path, "w", **profile) as ds:
        ds.write(np.random.default_rng(0).integers(0, 255, (3, 512, 512), dtype=np.uint8))
    for factors in ([8, 16], [2, 4]):
        with rasterio.open(path, "r+") as ds:
            ds.build_overviews(factors, Resampling.average)
    info = image_info(path)
    assert info.overviews == (8, 16, 2, 4)
    for cell_m, factor in ((3.0, None), (5.0, 2), (12.0, 4), (20.0, 8), (40.0, 16), (99.0, 16)):
        grid = GridSpec.from_bounds(info.bounds, cell_m, info.crs)
        level, px = overview_for(info, grid)
        assert (None if level is None else info.overviews[level]) == factor, cell_m
        assert px == pytest.approx(cell_m / (factor or 1)) and px >= 2
