"""Tests of trailblazer.warp.reproject_raster against analytic oracles."""

from __future__ import annotations

import numpy as np
import pytest

from trailblazer.errors import InputError
from trailblazer.grid import GridSpec, transform_points
from trailblazer.raster import Raster
from trailblazer.warp import RESAMPLING, coarser, reproject_raster

A, B, C = 0.013, -0.021, 250.0  # z = A*x' + B*y' + C with x', y' metres from the origin below
X0, Y0 = 680000.0, 5540000.0


def _plane(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return A * (x - X0) + B * (y - Y0) + C


def _plane_raster(grid: GridSpec) -> Raster:
    x, y = grid.cell_centers()
    return Raster(_plane(x, y)[np.newaxis], grid, ("z",), float("nan"))


def _interior(shape: tuple[int, int], margin: int) -> tuple[slice, slice]:
    return slice(margin, shape[0] - margin), slice(margin, shape[1] - margin)


SRC = GridSpec.from_bounds((X0 - 3000, Y0 - 3000, X0 + 3000, Y0 + 3000), 30, "EPSG:32632")


# Height change across one 30 m source cell; GDAL's default approximate transformer
# (0.125 cells) may shift samples by a fraction of a cell, the near-exact one must not.
CELL_DZ = 30 * (abs(A) + abs(B))


def test_plane_utm_to_other_utm_zone() -> None:
    # Same area on UTM zone 33: the plane is defined in zone-32 coordinates.
    dst = GridSpec.from_bounds(
        (X0 - 2000, Y0 - 2000, X0 + 2000, Y0 + 2000), 20, "EPSG:32633", bounds_crs="EPSG:32632"
    )
    x33, y33 = dst.cell_centers()
    x32, y32 = transform_points(x33, y33, "EPSG:32633", "EPSG:32632")
    want = _plane(x32, y32)
    sl = _interior(dst.shape, 3)
    exact = reproject_raster(_plane_raster(SRC), dst, "bilinear", tolerance=1e-4)
    assert np.all(np.isfinite(exact.band("z")[sl]))
    # Bilinear interpolation of a plane is exact: only float rounding remains.
    np.testing.assert_allclose(exact.band("z")[sl], want[sl], atol=1e-3)
    assert exact.band_names == ("z",) and np.isnan(exact.nodata)
    approx = reproject_raster(_plane_raster(SRC), dst, "bilinear")
    np.testing.assert_allclose(approx.band("z")[sl], want[sl], atol=0.125 * CELL_DZ)


def test_plane_roundtrip_through_geographic() -> None:
    # 0.0002 deg is about 14 m x 22 m here: finer than the source, so bilinear is a pure
    # 2 x 2 interpolation (GDAL widens the kernel when a grid is coarser in an axis).
    lonlat = GridSpec.from_bounds(SRC.bounds, 0.0002, "EPSG:4326", bounds_crs=SRC.crs)
    geo = reproject_raster(_plane_raster(SRC), lonlat, "bilinear", tolerance=1e-4)
    lon, lat = lonlat.cell_centers()
    x, y = transform_points(lon, lat, "EPSG:4326", "EPSG:32632")
    r, c = SRC.fractional_rowcol(x, y)
    deep = (r > 3) & (c > 3) & (r < SRC.height - 3) & (c < SRC.width - 3)
    assert deep.sum() > 10000
    np.testing.assert_allclose(geo.band("z")[deep], _plane(x, y)[deep], atol=1e-3)
    # Back to the 30 m UTM grid: coarser than the lon/lat cells in x, so GDAL's bilinear
    # widens into a filter over several cells whose footprint is not exactly symmetric;
    # allow 5 % of the height change across one cell.
    back = reproject_raster(geo, SRC, "bilinear", tolerance=1e-4).band("z")
    sl = _interior(SRC.shape, 8)
    x0, y0 = SRC.cell_centers()
    np.testing.assert_allclose(back[sl], _plane(x0, y0)[sl], atol=0.05 * CELL_DZ)
    # GDAL's default approximate transformer stays within its 0.125-cell promise.
    approx = reproject_raster(_plane_raster(SRC), lonlat, "bilinear").band("z")
    err = np.abs(approx[deep] - _plane(x, y)[deep])
    assert err.max() < 0.125 * CELL_DZ


def test_outside_source_is_nodata() -> None:
    far = GridSpec.from_bounds((X0 + 2000, Y0, X0 + 6000, Y0 + 1000), 30, "EPSG:32632")
    z = reproject_raster(_plane_raster(SRC), far, "bilinear").band("z")
    x, _ = far.cell_centers()
    assert np.all(np.isnan(z[x > X0 + 3100]))
    assert np.all(np.isfinite(z[x < X0 + 2900]))


@pytest.mark.parametrize("tolerance", [0.125, 1e-4])
def test_nodata_stays_nodata_and_does_not_spread(tolerance: float) -> None:
    g = GridSpec.from_bounds((0, 0, 100, 100), 10, "EPSG:32632")
    data = np.arange(100, dtype=np.float32).reshape(1, 10, 10)
    data[0, 4:6, 4:6] = np.nan
    fine = g.scaled(2)
    out = reproject_raster(
        Raster(data, g, ("v",), float("nan")), fine, "bilinear", tolerance=tolerance
    ).band("v")
    # Output cells whose centre falls on a nodata source cell are nodata ...
    assert np.all(np.isnan(out[8:12, 8:12]))
    # ... and no other cell is (GDAL renormalises the kernel over valid cells).
    mask = np.ones_like(out, dtype=bool)
    mask[8:12, 8:12] = False
    assert np.all(np.isfinite(out[mask]))


@pytest.mark.parametrize("tolerance", [0.125, 1e-4])
def test_integer_nodata_value_becomes_nan(tolerance: float) -> None:
    g = GridSpec.from_bounds((0, 0, 40, 40), 10, "EPSG:32632")
    data = np.full((1, 4, 4), 7, dtype=np.int16)
    data[0, 0, 0] = -9999
    out = reproject_raster(Raster(data, g, ("h",), -9999), g, "nearest", tolerance=tolerance)
    assert out.data.dtype == np.float32
    assert np.isnan(out.data[0, 0, 0]) and np.all(out.data[0].ravel()[1:] == 7)


def test_finite_dst_nodata_keeps_dtype_for_classes() -> None:
    g = GridSpec.from_bounds((0, 0, 40, 40), 10, "EPSG:32632")
    cls = np.array([[1, 1, 2, 2], [1, 1, 2, 2], [3, 3, 3, 3], [3, 3, 3, 3]], np.uint8)
    coarse = g.scaled(0.5)
    out = reproject_raster(Raster(cls, g, ("c",)), coarse, "mode", dst_nodata=0)
    assert out.data.dtype == np.uint8
    np.testing.assert_array_equal(out.band("c"), [[1, 2], [3, 3]])
    with pytest.raises(InputError):
        reproject_raster(Raster(cls, g, ("c",)), coarse, "mode", dst_nodata=-1)


@pytest.mark.parametrize("method", sorted(RESAMPLING))
def test_every_method_preserves_a_constant(method: str) -> None:
    g = GridSpec.from_bounds((0, 0, 200, 200), 10, "EPSG:32632")
    r = Raster(np.full((2, 20, 20), 5.0, np.float32), g, ("a", "b"), tags={"k": "v"})
    out = reproject_raster(r, g.scaled(0.5), method)
    assert out.band_names == ("a", "b") and out.tags == {"k": "v"}
    np.testing.assert_allclose(out.data, 5.0)


def test_average_matches_block_mean() -> None:
    rng = np.random.default_rng(3)
    g = GridSpec.from_bounds((0, 0, 80, 80), 10, "EPSG:32632")
    v = rng.random((8, 8)).astype(np.float32)
    out = reproject_raster(Raster(v, g, ("v",)), g.scaled(0.25), "average").band("v")
    np.testing.assert_allclose(out, v.reshape(2, 4, 2, 4).mean(axis=(1, 3)), rtol=1e-5)


def test_unknown_resampling() -> None:
    g = GridSpec.from_bounds((0, 0, 40, 40), 10, "EPSG:32632")
    with pytest.raises(InputError, match="resampling"):
        reproject_raster(Raster(np.zeros((4, 4)), g, ("v",)), g, "lanczos9")


def test_float_nodata_value_and_nan_both_missing() -> None:
    g = GridSpec.from_bounds((0, 0, 40, 40), 10, "EPSG:32632")
    data = np.full((1, 4, 4), 3.5, dtype=np.float32)
    data[0, 0, 0] = -1.0
    data[0, 3, 3] = np.nan
    src = Raster(data, g, ("h",), -1.0)
    out = reproject_raster(src, g, "bilinear").band("h")
    assert np.isnan(out[0, 0]) and np.isnan(out[3, 3])
    assert np.all(out[np.isfinite(out)] == 3.5) and np.isfinite(out).sum() == 14
    assert src.data[0, 0, 0] == -1.0  # the input is not modified


def _index_oracle(n: int, m: int) -> np.ndarray:
    """The fine cell under each of ``m`` coarse centres over ``n`` cells, in exact rationals."""
    import math
    from fractions import Fraction

    return np.array([math.floor(Fraction(2 * i + 1, 2 * m) * n) for i in range(m)])


@pytest.mark.parametrize("seed", range(40))
def test_coarser_nearest_samples_the_cell_under_each_centre(seed: int) -> None:
    """coarser's nearest takes the cell under each coarse centre (exact oracle) and agrees with
    GDAL's nearest kernel on metre-scale grids; it copies no more than the result."""
    from affine import Affine

    rng = np.random.default_rng(seed)
    h, w = (int(v) for v in rng.integers(3, 400, 2))
    res = float(rng.choice([0.5, 1.0, 2.0, 3.0, 10.0, 30.0]))
    g = GridSpec("EPSG:32632", Affine(res, 0, 500000.0, 0, -res, 5.0e6), (h, w))
    rows, cols = np.mgrid[0:h, 0:w]
    r = Raster(np.stack([rows, cols]).astype(np.float32), g, ("r", "c"))
    m = int(rng.integers(1, h * w))
    out = coarser(r, m, bands=["c", "r"])
    view = g.at_most(m)
    assert out.grid == view and out.band_names == ("c", "r") and out.data.dtype == np.float32
    np.testing.assert_array_equal(out.band("r")[:, 0], _index_oracle(h, view.shape[0]))
    np.testing.assert_array_equal(out.band("c")[0], _index_oracle(w, view.shape[1]))
    gdal = reproject_raster(r.select(["c", "r"]), view, "nearest")
    np.testing.assert_array_equal(out.data, gdal.data)


def test_coarser_nodata_bands_and_other_kernels() -> None:
    g = GridSpec.from_bounds((X0, Y0, X0 + 900, Y0 + 600), 10, "EPSG:32632")
    data = np.arange(g.shape[0] * g.shape[1], dtype=np.int16).reshape(1, *g.shape) % 50
    r = Raster(data, g, ("k",), nodata=7)
    out = coarser(r, 200)
    assert np.isnan(out.nodata) and out.data.dtype == np.float32
    assert np.isnan(out.data[coarser(Raster(data, g, ("k",)), 200).data == 7]).all()
    assert coarser(r, g.shape[0] * g.shape[1]) is r  # within the limit: as it is
    avg = coarser(r.with_tags(a="1"), 200, "average")
    assert avg.grid == g.at_most(200) and avg.tags == {"a": "1"}
    with pytest.raises(KeyError, match="no bands"):
        coarser(r, 200, bands=["nope"])
