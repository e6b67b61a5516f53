"""Terrain derivatives of height grids: slope, hole filling, hillshade.

Distances come from :meth:`trailblazer.grid.GridSpec.cell_sizes_m`, so slopes
are right on projected grids in any unit and on geographic grids (per-row
east-west cell size). Orientation comes from the grid's affine transform;
arrays are never flipped.

Examples
--------
>>> g = GridSpec.from_bounds((0, 0, 50, 50), 10, "EPSG:32632")
>>> x, y = g.cell_centers()
>>> z = 0.1 * x                       # rises 1 m per 10 m eastward
>>> s = slope_degrees(z, g)
>>> bool(np.allclose(s, np.degrees(np.arctan(0.1))))
True
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from trailblazer.errors import InputError
from trailblazer.grid import GridSpec

__all__ = ["gradient_m", "slope_degrees", "fill_holes", "hillshade"]


def _axis_diff(z: np.ndarray, axis: int) -> np.ndarray:
    """NaN-aware derivative along ``axis`` in height units per cell.

    Central difference where both neighbours are finite; one-sided where only
    one is (and at the array edges); NaN where the cell or both neighbours are NaN.
    """
    zz = np.moveaxis(z, axis, 0)
    fwd = np.full(zz.shape, np.nan)
    bwd = np.full(zz.shape, np.nan)
    if zz.shape[0] > 1:
        d = zz[1:] - zz[:-1]
        fwd[:-1] = d
        bwd[1:] = d
    ok_f, ok_b = np.isfinite(fwd), np.isfinite(bwd)
    n = ok_f.astype(np.float64) + ok_b
    tot = np.where(ok_f, fwd, 0.0) + np.where(ok_b, bwd, 0.0)
    out = np.full(zz.shape, np.nan)
    np.divide(tot, n, out=out, where=n > 0)
    out[~np.isfinite(zz)] = np.nan
    res: np.ndarray = np.moveaxis(out, 0, axis)
    return res


def _check(z: np.ndarray, grid: GridSpec) -> np.ndarray:
    za = np.asarray(z, dtype=np.float64)
    if za.shape != grid.shape:
        raise InputError(f"height array shape {za.shape} does not match grid {grid.shape}")
    return za


def gradient_m(z: np.ndarray, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """Height gradient towards east and north, in metres per metre.

    Parameters
    ----------
    z : ndarray, shape (rows, cols)
        Heights in metres; NaN = no data.
    grid : GridSpec
        Grid of ``z`` (projected or geographic, not sheared).

    Returns
    -------
    dz_de, dz_dn : ndarray of float64, shape (rows, cols)
        Derivatives along world east (x) and north (y). NaN handling as in
        :func:`slope_degrees`.
    """
    za = _check(z, grid)
    dx, dy = grid.cell_sizes_m()
    g_col = _axis_diff(za, 1) / dx[:, None]  # per metre along increasing column
    g_row = _axis_diff(za, 0) / dy[:, None]  # per metre along increasing row
    # Unit vectors of the column and row directions in world coordinates, from the
    # transform (for north-up grids: col -> east, row -> south).
    t = grid.transform
    ca, cd = t.a, t.d
    rb, re = t.b, t.e
    nc, nr = np.hypot(ca, cd), np.hypot(rb, re)
    ux, uy = ca / nc, cd / nc
    vx, vy = rb / nr, re / nr
    if abs(ux * vx + uy * vy) > 1e-9:
        raise InputError("gradients on sheared grids are not supported")
    # Gradient = g_col * u + g_row * v (u, v orthonormal).
    return g_col * ux + g_row * vx, g_col * uy + g_row * vy


def slope_degrees(z: np.ndarray, grid: GridSpec) -> np.ndarray:
    """Terrain slope in degrees from central differences in true metres.

    Parameters
    ----------
    z : ndarray, shape (rows, cols)
        Heights in metres; NaN marks no data.
    grid : GridSpec
        Grid of ``z``. Cell sizes come from :meth:`GridSpec.cell_sizes_m`
        (per row for geographic grids).

    Returns
    -------
    ndarray of float64, shape (rows, cols)
        Slope in degrees, 0 (flat) to 90. NaN where ``z`` is NaN. A cell with
        one NaN neighbour along an axis uses the one-sided difference to the
        other neighbour (also at the grid edges); with both neighbours NaN the
        slope along that axis is unknown and the result is NaN.
    """
    ge, gn = gradient_m(z, grid)
    out: np.ndarray = np.degrees(np.arctan(np.hypot(ge, gn)))
    return out


def fill_holes(
    z: np.ndarray,
    valid: np.ndarray | None = None,
    max_distance_cells: float | None = None,
    *,
    method: str = "nearest",
    iterations: int = 100,
) -> np.ndarray:
    """Fill missing cells from their surroundings.

    Parameters
    ----------
    z : ndarray, shape (rows, cols)
    valid : ndarray of bool, shape (rows, cols), optional
        Cells holding data (default: finite ``z``).
    max_distance_cells : float, optional
        Only fill cells within this Euclidean distance (in cells) of valid data;
        farther ones stay NaN.
    method : {"nearest", "laplace"}
        ``"nearest"`` copies the nearest valid cell; ``"laplace"`` starts from it
        and relaxes filled cells towards the average of their four neighbours
        (``iterations`` Jacobi sweeps), giving smooth patches.

    Returns
    -------
    ndarray of float64, shape (rows, cols)
        Valid cells unchanged; filled cells; NaN where not filled.

    Examples
    --------
    >>> z = np.array([[1.0, np.nan, 3.0]])
    >>> fill_holes(z).tolist()
    [[1.0, 1.0, 3.0]]
    """
    za = np.asarray(z, dtype=np.float64)
    ok = np.isfinite(za) if valid is None else (np.asarray(valid, dtype=bool) & np.isfinite(za))
    if ok.shape != za.shape:
        raise InputError(f"valid mask shape {ok.shape} does not match {za.shape}")
    if method not in ("nearest", "laplace"):
        raise InputError(f"unknown fill method {method!r}")
    if ok.all():
        return za.copy()
    if not ok.any():
        return np.full(za.shape, np.nan)
    dist, (ri, ci) = ndimage.distance_transform_edt(~ok, return_indices=True)
    out = za[ri, ci]
    fill = ~ok
    if max_distance_cells is not None:
        far = dist > max_distance_cells
        out[far] = np.nan
        fill &= ~far
    if method == "laplace" and fill.any():
        kernel = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=np.float64)
        known = np.isfinite(out)
        vals = np.where(known, out, 0.0)
        nb = ndimage.convolve(known.astype(np.float64), kernel, mode="constant")
        for _ in range(int(iterations)):
            avg = ndimage.convolve(vals, kernel, mode="constant")
            upd = fill & (nb > 0)
            vals[upd] = avg[upd] / nb[upd]
        out = np.where(known, vals, np.nan)
    result: np.ndarray = out
    return result


def hillshade(
    z: np.ndarray, grid: GridSpec, azimuth: float = 315.0, altitude: float = 45.0
) -> np.ndarray:
    """Lambertian shaded relief for pictures.

    Parameters
    ----------
    z : ndarray, shape (rows, cols)
        Heights in metres.
    grid : GridSpec
    azimuth : float
        Direction the light comes from, degrees clockwise from north.
    altitude : float
        Light elevation above the horizon, degrees.

    Returns
    -------
    ndarray of float64, shape (rows, cols)
        Brightness in [0, 1] (cosine of the angle between surface normal and
        light, clipped at 0); NaN where the slope is unknown.
    """
    ge, gn = gradient_m(z, grid)
    az, alt = np.radians(azimuth), np.radians(altitude)
    lx, ly, lz = np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)
    norm = np.sqrt(ge * ge + gn * gn + 1.0)
    shade = (-ge * lx - gn * ly + lz) / norm
    res: np.ndarray = np.clip(shade, 0.0, 1.0)
    return res
