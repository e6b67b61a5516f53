"""GridSpec: construction, cell <-> world conversion, windows, CRS handling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from affine import Affine
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import CRS

from trailblazer.errors import CRSError, InputError, NoOverlapError
from trailblazer.grid import (
    GridSpec,
    Window,
    parse_crs,
    transform_bounds,
    transform_points,
    utm_crs_for_lonlat,
)

UTM32 = "EPSG:32632"


def test_from_bounds_shape_and_alignment():
    g = GridSpec.from_bounds((1003.0, 2001.0, 1095.0, 2049.0), 10, UTM32)
    # Edges snap outward to multiples of the resolution.
    assert g.bounds == (1000.0, 2000.0, 1100.0, 2050.0)
    assert g.shape == (5, 10)
    assert g.res == (10.0, 10.0)
    assert g.transform.e < 0  # north-up: row 0 is the northern edge
    assert g.cell_size_m == (10.0, 10.0)


def test_unaligned_keeps_bounds():
    g = GridSpec.from_bounds((3.0, 1.0, 95.0, 49.0), 10, UTM32, align=False)
    assert g.transform.c == 3.0 and g.transform.f == 49.0
    assert g.shape == (5, 10)


@pytest.mark.parametrize("res", [0, -1, float("nan"), float("inf")])
def test_bad_resolution(res):
    with pytest.raises(InputError, match="resolution"):
        GridSpec.from_bounds((0, 0, 10, 10), res, UTM32)


def test_empty_bounds():
    with pytest.raises(InputError, match="empty"):
        GridSpec.from_bounds((0, 0, 0, 10), 1, UTM32)


def test_unknown_crs():
    with pytest.raises(CRSError, match="unknown CRS"):
        GridSpec.from_bounds((0, 0, 10, 10), 1, "EPSG:99999999")
    with pytest.raises(CRSError):
        parse_crs("not a crs")


@pytest.mark.parametrize(
    ("lon", "lat", "epsg"),
    [
        (11.5, 50.0, 32632),
        (-123.07, 44.05, 32610),
        (-70.6, -33.4, 32719),
        (179.9, 1, 32660),
        (-180.0, 0.0, 32601),
        (0.0, -0.0001, 32731),
    ],
)
def test_utm_zone(lon, lat, epsg):
    assert utm_crs_for_lonlat(lon, lat).to_epsg() == epsg


def test_auto_crs_from_lonlat_bounds():
    g = GridSpec.from_bounds((11.40, 49.88, 11.67, 50.10), 30, "auto", bounds_crs="EPSG:4326")
    assert g.crs.to_epsg() == 32632
    # ~19.4 km x 24.5 km at 30 m
    assert 600 < g.shape[1] < 700 and 800 < g.shape[0] < 850
    with pytest.raises(CRSError):
        GridSpec.from_bounds((0, 0, 1, 1), 1, "auto")


def test_feet_crs_resolution_in_metres():
    # NAD83(HARN) / Oregon GIC Lambert (ft): 1 m cells are 3.28 ft wide in CRS units.
    g = GridSpec.from_bounds((0, 0, 328.08, 328.08), 1.0, "EPSG:2994", align=False)
    assert g.shape == (100, 100)
    assert g.cell_size_m[0] == pytest.approx(1.0, rel=1e-6)


def test_xy_rowcol_roundtrip(rng):
    g = GridSpec.from_bounds((500000, 4000000, 501000, 4000800), 2.5, UTM32)
    rows = rng.integers(0, g.height, 500)
    cols = rng.integers(0, g.width, 500)
    x, y = g.xy(rows, cols)
    r2, c2 = g.rowcol(x, y)
    np.testing.assert_array_equal(r2, rows)
    np.testing.assert_array_equal(c2, cols)
    assert g.contains(x, y).all()
    # Upper-left corner of cell (0, 0) is the grid's top-left.
    x0, y0 = g.xy(0, 0, offset="ul")
    assert (float(x0), float(y0)) == (500000.0, 4000800.0)


def test_rowcol_outside_and_edges():
    g = GridSpec.from_bounds((0, 0, 10, 10), 1, UTM32)
    x, y = [-0.5, 10.0, 0.0, 9.999, 3.0], [5, 5, 10.0, 0.0, 0.001]
    r, c = g.rowcol(x, y)
    assert list(c) == [-1, 10, 0, 9, 3]
    assert list(r) == [5, 5, 0, 10, 9]  # y = 0 is the southern edge: outside (half-open cells)
    assert list(g.contains(x, y)) == [False, False, True, False, True]


@settings(max_examples=50, deadline=None)
@given(st.floats(-1e5, 1e5), st.floats(-1e5, 1e5), st.floats(0.1, 100), st.floats(0, 360))
def test_rotated_transform_roundtrip(x0, y0, res, angle):
    t = Affine.translation(x0, y0) @ Affine.rotation(angle) @ Affine.scale(res, -res)
    g = GridSpec(CRS.from_epsg(32632), t, (20, 30))
    rows, cols = np.meshgrid(np.arange(20), np.arange(30), indexing="ij")
    x, y = g.xy(rows, cols)
    r2, c2 = g.rowcol(x, y)
    np.testing.assert_array_equal(r2, rows)
    np.testing.assert_array_equal(c2, cols)


def test_window_and_subgrid():
    g = GridSpec.from_bounds((0, 0, 100, 50), 10, UTM32)
    w = g.window((15, 5, 42, 31))
    assert (w.row_off, w.col_off, w.height, w.width) == (1, 1, 4, 4)
    sub = g.subgrid(w)
    assert sub.bounds == (10.0, 0.0, 50.0, 40.0)
    # The same world point maps to the same cell offset by the window.
    r, c = g.rowcol(33.0, 22.0)
    rs, cs = sub.rowcol(33.0, 22.0)
    assert (int(r) - w.row_off, int(c) - w.col_off) == (int(rs), int(cs))
    arr = np.arange(50).reshape(5, 10)
    assert arr[w.slices].shape == (4, 4)
    with pytest.raises(NoOverlapError):
        g.window((200, 200, 300, 300))
    assert g.window((33, 22, 33, 22)) == Window(2, 3, 1, 1)  # a point: its cell
    # inverted bounds gave the window of the bounds the right way round
    with pytest.raises(InputError, match="bounds are inverted"):
        g.window((42, 31, 15, 5))
    with pytest.raises(InputError, match="finite"):
        g.window((15, 5, float("nan"), 31))


def test_scaled():
    g = GridSpec.from_bounds((0, 0, 100, 50), 10, UTM32)
    f = g.scaled(4)
    assert f.shape == (20, 40) and f.res == (2.5, 2.5) and f.bounds == g.bounds


def test_transform_points_roundtrip_and_axis_order():
    lon, lat = np.array([11.5, 11.6]), np.array([49.9, 50.05])
    x, y = transform_points(lon, lat, "EPSG:4326", UTM32)
    assert np.all((x > 600_000) & (x < 700_000)) and np.all(y > 5_500_000)
    lon2, lat2 = transform_points(x, y, UTM32, "EPSG:4326")
    np.testing.assert_allclose(lon2, lon, atol=1e-9)
    np.testing.assert_allclose(lat2, lat, atol=1e-9)


def test_transform_bounds_encloses_curved_edges():
    b = transform_bounds((11.0, 49.0, 12.0, 50.0), "EPSG:4326", UTM32)
    x, y = transform_points(
        [11.0, 12.0, 11.0, 12.0, 11.5], [49.0, 49.0, 50.0, 50.0, 50.0], "EPSG:4326", UTM32
    )
    assert b[0] <= x.min() and b[2] >= x.max() and b[1] <= y.min() and b[3] >= y.max()


def test_cell_sizes_geographic_vs_geodesic():
    g = GridSpec.from_bounds((11.0, 49.0, 12.0, 51.0), 0.01, "EPSG:4326")
    dx, dy = g.cell_sizes_m()
    assert dx.shape == (g.height,)
    # Northern rows have narrower cells; 0.01° of latitude ≈ 1.11 km.
    assert dx[0] < dx[-1]
    lat = 50.0
    expect_dx = (
        0.01
        * math.pi
        / 180
        * 6_378_137
        * math.cos(math.radians(lat))
        / math.sqrt(1 - 0.00669438 * math.sin(math.radians(lat)) ** 2)
    )
    i = int(g.rowcol(11.5, lat)[0])
    assert dx[i] == pytest.approx(expect_dx, rel=2e-3)
    assert dy.mean() == pytest.approx(1112.0, rel=3e-3)
    with pytest.raises(CRSError):
        _ = g.cell_size_m


def test_dict_roundtrip_equality_hash():
    g = GridSpec.from_bounds((0, 0, 100, 50), 10, "EPSG:32610")
    g2 = GridSpec.from_dict(g.to_dict())
    assert g2 == g and hash(g2) == hash(g)
    assert g != GridSpec.from_bounds((0, 0, 100, 60), 10, "EPSG:32610")


def test_lonlat_of_cells():
    g = GridSpec.from_bounds((11.5, 49.98, 11.6, 50.03), 30, "auto", bounds_crs="EPSG:4326")
    lon, lat = g.lonlat([0, g.height - 1], [0, g.width - 1])
    assert 11.49 < lon[0] < 11.51 and 50.02 < lat[0] < 50.04
    assert 11.59 < lon[1] < 11.61 and 49.97 < lat[1] < 49.99


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 9_000_000),
    st.integers(0, 9_000_000),
    st.sampled_from([0.1, 0.25, 0.5, 1, 2.5, 30]),
    st.integers(2, 200),
    st.integers(1, 200),
)
def test_aligned_bounds_keep_their_cell_count(kx, ky, res, nx, ny):
    """Bounds already on multiples of the resolution give exactly that many cells."""
    minx, miny = kx * res, ky * res
    g = GridSpec.from_bounds((minx, miny, minx + nx * res, miny + ny * res), res, UTM32)
    assert g.shape == (ny, nx)
    inward = GridSpec.from_bounds(
        (minx + 0.3 * res, miny, minx + nx * res, miny + ny * res), res, UTM32, align="inward"
    )
    assert inward.shape == (ny, nx - 1)
    assert inward.bounds[0] >= minx + 0.3 * res


def test_inward_without_a_whole_cell():
    with pytest.raises(InputError, match="no whole cell"):
        GridSpec.from_bounds((0.03, 0.0, 0.1, 0.1), 0.1, UTM32, align="inward")


@pytest.mark.parametrize(
    ("bounds", "resolution", "match"),
    [
        ((0, 0, float("inf"), 10), 10, "bounds must be finite"),
        ((0, 0, 10), 1, "bounds must be four numbers"),
        ((0, 0, "x", 10), 1, "bounds must be four numbers"),
        ((0, 0, 10, 10), True, "resolution must be a positive number"),
    ],
)
def test_from_bounds_refuses_what_is_not_a_box(bounds, resolution, match):
    """A bare OverflowError or ValueError before; True made a grid of 1 m cells."""
    with pytest.raises(InputError, match=match):
        GridSpec.from_bounds(bounds, resolution, "EPSG:32632")
    assert GridSpec.from_bounds((0, 0, 10, 10), np.int64(5), "EPSG:32632").shape == (2, 2)
