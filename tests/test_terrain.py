"""Slope, hole filling and hillshade against analytic surfaces."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import Geod

from trailblazer.errors import InputError
from trailblazer.features.terrain import fill_holes, gradient_m, hillshade, slope_degrees
from trailblazer.grid import GridSpec

UTM = GridSpec.from_bounds((500000, 5500000, 501000, 5500800), 10.0, "EPSG:32632")


@pytest.mark.parametrize("gx,gy", [(0.1, 0.0), (0.0, -0.25), (0.3, 0.4), (1.0, 0.0)])
def test_plane_projected(gx, gy):
    x, y = UTM.cell_centers()
    z = 100 + gx * (x - 500000) + gy * (y - 5500000)
    s = slope_degrees(z, UTM)
    np.testing.assert_allclose(s, np.degrees(np.arctan(np.hypot(gx, gy))), atol=1e-9)
    ge, gn = gradient_m(z, UTM)
    np.testing.assert_allclose(ge, gx, atol=1e-9)
    np.testing.assert_allclose(gn, gy, atol=1e-9)


def test_plane_in_feet():
    # NAD83(HARN) Oregon Lambert, international feet: z in metres, slopes use metres
    g = GridSpec.from_bounds(
        (636000, 848900, 637000, 849500), 3.048, "EPSG:2994"
    )  # NAD83(HARN) / Oregon GIC Lambert (ft)
    assert g.res[0] == pytest.approx(10.0)
    x, _ = g.cell_centers()
    z = 0.2 * (x - 636000) * 0.3048  # 0.2 m per metre eastward
    np.testing.assert_allclose(slope_degrees(z, g), np.degrees(np.arctan(0.2)), atol=1e-9)


def test_cone():
    x, y = UTM.cell_centers()
    cx, cy = 500500, 5500400
    r = np.hypot(x - cx, y - cy)
    z = 500 - 0.5 * r
    s = slope_degrees(z, UTM)
    want = np.degrees(np.arctan(0.5))
    away = r > 30  # curvature errors of central differences shrink away from the apex
    np.testing.assert_allclose(s[away], want, atol=0.5)
    assert np.median(np.abs(s[away] - want)) < 0.05
    assert s[np.unravel_index(np.argmin(r), r.shape)] < want  # the apex is rounded off


def test_geographic_plane_50n():
    g = GridSpec.from_bounds((11.0, 49.9, 11.05, 50.1), 0.0005, "EPSG:4326")
    lon, lat = g.cell_centers()
    geod = Geod(ellps="WGS84")
    lon0, lat0 = 11.0, 49.9
    # geodesic metres east and north of the origin
    _, _, de = geod.inv(np.full_like(lon, lon0), lat, lon, lat)
    _, _, dn = geod.inv(
        np.full_like(lat, lon0), np.full_like(lat, lat0), np.full_like(lat, lon0), lat
    )
    gx, gy = 0.05, 0.12
    z = gx * de + gy * dn
    s = slope_degrees(z, g)
    want = np.degrees(np.arctan(np.hypot(gx, gy)))
    assert np.nanmax(np.abs(s - want)) < 0.5
    assert np.nanmedian(np.abs(s - want)) < 0.05
    # a naive slope with degrees as if metres would be nowhere near
    assert abs(want - np.degrees(np.arctan(gx * 1e5))) > 10


def test_nan_neighbours():
    x, _ = UTM.cell_centers()
    z = 0.1 * (x - 500000)
    z[10, 10] = np.nan
    z[20, 20:23] = np.nan  # cell 21 has no neighbour along columns
    s = slope_degrees(z, UTM)
    assert np.isnan(s[10, 10])
    want = np.degrees(np.arctan(0.1))
    np.testing.assert_allclose(s[10, 9], want, atol=1e-9)  # one-sided
    np.testing.assert_allclose(s[10, 11], want, atol=1e-9)
    assert np.isnan(s[20, 21])
    assert np.isfinite(s).sum() == s.size - 4


def test_shape_mismatch():
    with pytest.raises(InputError):
        slope_degrees(np.zeros((3, 3)), UTM)


def test_fill_holes():
    z = np.arange(100, dtype=float).reshape(10, 10)
    hole = np.zeros_like(z, bool)
    hole[4:6, 4:6] = True
    zin = np.where(hole, np.nan, z)
    f = fill_holes(zin)
    assert np.isfinite(f).all()
    np.testing.assert_array_equal(f[~hole], z[~hole])
    # nearest: each filled value equals one of its nearest valid cells
    for r, c in zip(*np.nonzero(hole), strict=True):
        assert f[r, c] in {z[r - 1, c], z[r + 1, c], z[r, c - 1], z[r, c + 1]}
    # smooth fill of a linear ramp recovers the ramp
    lap = fill_holes(zin, method="laplace", iterations=200)
    np.testing.assert_allclose(lap[hole], z[hole], atol=1e-6)
    # distance limit
    big = np.full((20, 20), np.nan)
    big[0, 0] = 1.0
    lim = fill_holes(big, max_distance_cells=3)
    assert np.isfinite(lim).sum() == int((np.hypot(*np.mgrid[0:20, 0:20]) <= 3).sum())
    with pytest.raises(InputError):
        fill_holes(zin, method="cubic")


def test_hillshade():
    x, y = UTM.cell_centers()
    flat = np.zeros(UTM.shape)
    np.testing.assert_allclose(hillshade(flat, UTM, altitude=30), np.sin(np.radians(30)))
    # a plane rising to the north-east faces the south-west; lit from SW it is brighter
    z = 0.5 * (x - 500000) + 0.5 * (y - 5500000)
    sw = hillshade(z, UTM, azimuth=225)
    ne = hillshade(z, UTM, azimuth=45)
    assert np.all(sw > ne)
    # light along the surface normal gives 1
    slope = np.degrees(np.arctan(np.hypot(0.5, 0.5)))
    np.testing.assert_allclose(hillshade(z, UTM, azimuth=225, altitude=90 - slope), 1.0)
    hs = hillshade(500 - 0.5 * np.hypot(x - 500500, y - 5500400), UTM)
    assert hs.min() >= 0 and hs.max() <= 1
