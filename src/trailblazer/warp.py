"""Reprojection of in-memory rasters onto a :class:`~trailblazer.grid.GridSpec`.

Arrays in, arrays out: nothing here opens a file. The work is done by GDAL's
warper through :func:`rasterio.warp.reproject`.

Nodata handling
---------------
With a NaN ``dst_nodata`` (the default) the output is floating point
(float32, or float64 for float64 input) and every cell that is nodata in the
source — NaN, or equal to ``raster.nodata`` — is treated as missing. GDAL's
kernels (bilinear, cubic, average, ...) then only weigh valid source cells and
renormalise the weights, so nodata never spreads *into* valid cells as NaN;
what GDAL does is the reverse, and bounded: an output cell whose centre falls
on a valid source cell next to a nodata one gets the weighted mean of its valid
neighbours, while an output cell whose centre falls on a nodata source cell
stays nodata. Output cells outside the source raster are nodata.

With a finite ``dst_nodata`` the dtype is kept (useful for class rasters with
``"nearest"`` or ``"mode"``) and cells without data receive ``dst_nodata``.

Examples
--------
>>> g = GridSpec.from_bounds((500000, 4000000, 500040, 4000040), 10, "EPSG:32632")
>>> r = Raster(np.arange(16, dtype=np.float32).reshape(1, 4, 4), g, ("z",))
>>> out = reproject_raster(r, g.scaled(2), "nearest")
>>> out.shape, float(out.band("z")[0, 0]), float(out.band("z")[7, 7])
((8, 8), 0.0, 15.0)
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from rasterio.crs import CRS as RioCRS
from rasterio.enums import Resampling
from rasterio.io import MemoryFile
from rasterio.vrt import WarpedVRT
from rasterio.warp import reproject

from trailblazer.errors import BandError, InputError
from trailblazer.grid import GridSpec, parse_crs
from trailblazer.raster import Raster

__all__ = [
    "GDAL_TOLERANCE",
    "RESAMPLING",
    "change_resolution",
    "coarser",
    "reproject_raster",
    "resampling_for",
    "resampling_method",
    "to_rasterio_crs",
]

log = logging.getLogger(__name__)

#: GDAL's default error threshold of its approximate transformer, in source cells.
GDAL_TOLERANCE = 0.125

#: Resampling names accepted by :func:`reproject_raster`.
RESAMPLING: dict[str, Resampling] = {
    "nearest": Resampling.nearest,
    "bilinear": Resampling.bilinear,
    "cubic": Resampling.cubic,
    "average": Resampling.average,
    "mode": Resampling.mode,
    "max": Resampling.max,
    "min": Resampling.min,
}


def to_rasterio_crs(crs: Any) -> RioCRS:
    """A rasterio CRS for any CRS-like input."""
    return RioCRS.from_wkt(parse_crs(crs).to_wkt())


def resampling_method(resampling: str | Resampling) -> Resampling:
    """The rasterio :class:`~rasterio.enums.Resampling` for a name.

    Raises
    ------
    InputError
        If the name is not one of :data:`RESAMPLING`.
    """
    if isinstance(resampling, Resampling):
        return resampling
    try:
        return RESAMPLING[str(resampling).lower()]
    except KeyError:
        raise InputError(
            f"unknown resampling {resampling!r}; choose one of {sorted(RESAMPLING)}"
        ) from None


def _is_nan(v: float | None) -> bool:
    return v is not None and isinstance(v, (float, np.floating)) and math.isnan(v)


def _float_source(raster: Raster) -> tuple[np.ndarray, float | None, np.dtype[Any]]:
    """Source array, source nodata and output dtype for a NaN ``dst_nodata``.

    Returns
    -------
    src_arr : ndarray, shape (bands, rows, cols)
        C-contiguous source (bool viewed as uint8; a finite nodata value in
        float data replaced by NaN, on a copy).
    src_nodata : float or None
        Nodata to give GDAL (the integer nodata value, NaN for float data).
    out_dtype : numpy.dtype
        float64 for float64 input, else float32.
    """
    src = raster.data
    out_dtype: np.dtype[Any] = np.dtype(np.float64 if src.dtype == np.float64 else np.float32)
    nd = raster.nodata
    if np.issubdtype(src.dtype, np.integer) or src.dtype == np.bool_:
        # GDAL masks the integer nodata value itself and writes floats: no copy.
        src_arr = np.ascontiguousarray(src if src.dtype != np.bool_ else src.view(np.uint8))
        src_nodata: float | None = None if nd is None or _is_nan(nd) else float(nd)
        return src_arr, src_nodata, out_dtype
    src_arr = np.ascontiguousarray(src)
    if nd is not None and not _is_nan(nd):
        # A finite nodata value in float data: make it NaN, so NaN and it are both
        # missing.
        src_arr = src_arr.copy()
        src_arr[src == nd] = np.nan
    return src_arr, float("nan"), out_dtype


def _typed_source(
    raster: Raster, dst_nodata: float
) -> tuple[np.ndarray, float | None, np.dtype[Any]]:
    """Source array, source nodata and output dtype for a finite ``dst_nodata``.

    The dtype is kept (bool becomes uint8).

    Raises
    ------
    InputError
        If ``dst_nodata`` does not fit an integer dtype.
    """
    src = raster.data
    out_dtype = src.dtype
    if np.issubdtype(out_dtype, np.integer):
        info = np.iinfo(out_dtype.type)
        if not (float(dst_nodata).is_integer() and info.min <= dst_nodata <= info.max):
            raise InputError(f"dst_nodata {dst_nodata} does not fit dtype {out_dtype}")
    elif out_dtype == np.bool_:
        src = src.astype(np.uint8)
        out_dtype = np.dtype(np.uint8)
    src_arr = np.ascontiguousarray(src)
    src_nodata = raster.nodata
    if _is_nan(src_nodata) and not np.issubdtype(src_arr.dtype, np.floating):
        src_nodata = None
    return src_arr, src_nodata, out_dtype


def reproject_raster(
    raster: Raster,
    grid: GridSpec,
    resampling: str | Resampling = "bilinear",
    *,
    dst_nodata: float = float("nan"),
    num_threads: int = 1,
    tolerance: float = GDAL_TOLERANCE,
) -> Raster:
    """Reproject (and resample) a raster onto ``grid``.

    Parameters
    ----------
    raster : Raster
        Source, shape ``(bands, rows, cols)`` on any grid/CRS.
    grid : GridSpec
        Destination grid, shape ``(rows', cols')``.
    resampling : {"nearest", "bilinear", "cubic", "average", "mode", "max", "min"}
        GDAL resampling kernel. Use ``"average"`` to go to much coarser cells,
        ``"nearest"``/``"mode"`` for class codes.
    dst_nodata : float
        Value of output cells without data. NaN (default) gives a float output
        with NaN nodata; a finite value keeps the source dtype.
    num_threads : int
        GDAL warper threads.
    tolerance : float
        Largest error, in source cells, of GDAL's linearly approximated
        coordinate transformation. GDAL's default 0.125 shifts samples by a few
        hundredths of a cell between UTM and geographic grids (measured: up to
        0.03 cells); ``1e-4`` or smaller is effectively exact, and slower.

    Returns
    -------
    Raster
        Shape ``(bands, rows', cols')`` on ``grid``, same band names and tags,
        ``nodata=dst_nodata``.

    Raises
    ------
    InputError
        For an unknown resampling name, or a finite ``dst_nodata`` that the
        source dtype cannot hold.
    """
    method = resampling_method(resampling)
    if _is_nan(dst_nodata):
        src_arr, src_nodata, out_dtype = _float_source(raster)
    else:
        src_arr, src_nodata, out_dtype = _typed_source(raster, dst_nodata)
    dst = np.full((raster.count, *grid.shape), dst_nodata, dtype=out_dtype)
    threads = max(1, int(num_threads))
    tol = max(float(tolerance), 1e-9)
    _warp(src_arr, raster.grid, src_nodata, dst, grid, dst_nodata, method, tol, threads)
    log.debug("reprojected %s onto %s (%s)", raster, grid, method.name)
    return Raster(dst, grid, raster.band_names, float(dst_nodata), raster.tags)


def coarser(
    raster: Raster,
    max_cells: int,
    resampling: str = "nearest",
    *,
    bands: list[str] | None = None,
) -> Raster:
    """Some bands of ``raster`` on ``raster.grid.at_most(max_cells)`` (pictures of large grids).

    ``"nearest"`` takes, for each coarse cell, the cell under its centre by index, a centre
    on a cell edge going to the next cell (the cell GDAL's nearest kernel takes, compared in
    the tests on metre grids; on sub-decimetre cells far from the origin GDAL's
    floating-point transform breaks some of those ties the other way), reading only those
    cells: a 10^8-cell costmap is never copied. Other kernels go through
    :func:`reproject_raster`.
    Either way the result is floating point with NaN nodata, as :func:`reproject_raster`'s.

    Parameters
    ----------
    raster : Raster
    max_cells : int
        See :meth:`~trailblazer.grid.GridSpec.at_most`.
    resampling : str
        ``"nearest"``, or any kernel of :func:`reproject_raster`.
    bands : list of str, optional
        The bands wanted (default all).

    Returns
    -------
    Raster
        The selected bands as they are when the grid has at most ``max_cells`` cells.
    """
    names = list(raster.band_names) if bands is None else list(bands)
    view = raster.grid.at_most(max_cells)
    if view == raster.grid:
        return raster if bands is None else raster.select(names)
    if str(resampling).lower() != "nearest":
        return reproject_raster(raster.select(names), view, resampling)
    (rows, cols), (vr, vc) = raster.grid.shape, view.shape
    # the fine cell under coarse cell i's centre, (i + 1/2) · rows / vr, floored in exact
    # integer arithmetic (a centre on a cell edge belongs to the cell after it)
    r = (2 * np.arange(vr, dtype=np.int64) + 1) * rows // (2 * vr)
    c = (2 * np.arange(vc, dtype=np.int64) + 1) * cols // (2 * vc)
    missing = [n for n in names if n not in raster.band_names]
    if missing:
        raise BandError(f"no bands {missing}; bands are {raster.band_names}")
    idx = np.array([raster.band_names.index(n) for n in names], dtype=np.int64)
    sample = raster.data[np.ix_(idx, r, c)]
    out_dtype = np.float64 if sample.dtype == np.float64 else np.float32
    out = sample.astype(out_dtype)
    nd = raster.nodata
    if nd is not None and not _is_nan(nd):
        out[sample == nd] = np.nan
    return Raster(out, view, tuple(names), float("nan"), raster.tags)


def _warp(
    src: np.ndarray,
    src_grid: GridSpec,
    src_nodata: float | None,
    dst: np.ndarray,
    grid: GridSpec,
    dst_nodata: float,
    method: Resampling,
    tolerance: float,
    threads: int,
) -> None:
    """Warp ``src`` into ``dst`` with GDAL, within ``tolerance`` source cells.

    At GDAL's default 0.125 with :func:`rasterio.warp.reproject` (which always uses
    that approximation); with any other error threshold through a WarpedVRT over an
    in-memory copy.
    """
    if tolerance == GDAL_TOLERANCE:
        kwargs: dict[str, Any] = {}
        if src_nodata is not None:
            kwargs["src_nodata"] = src_nodata
        reproject(
            src,
            dst,
            src_transform=src_grid.transform,
            src_crs=to_rasterio_crs(src_grid.crs),
            dst_transform=grid.transform,
            dst_crs=to_rasterio_crs(grid.crs),
            resampling=method,
            dst_nodata=dst_nodata,
            num_threads=threads,
            **kwargs,
        )
        return
    profile: dict[str, Any] = {
        "driver": "GTiff",
        "width": src.shape[2],
        "height": src.shape[1],
        "count": src.shape[0],
        "dtype": src.dtype.name,
        "crs": to_rasterio_crs(src_grid.crs),
        "transform": src_grid.transform,
        "nodata": src_nodata,
    }
    with MemoryFile() as mem:
        with mem.open(**profile) as ds:
            ds.write(src)
        with (
            mem.open() as ds,
            WarpedVRT(
                ds,
                crs=to_rasterio_crs(grid.crs),
                transform=grid.transform,
                width=grid.width,
                height=grid.height,
                resampling=method,
                tolerance=tolerance,
                nodata=dst_nodata,
                dtype=dst.dtype.name,
                warp_extras={"NUM_THREADS": threads, "INIT_DEST": "NO_DATA"},
            ) as vrt,
        ):
            vrt.read(out=dst)


def resampling_for(src_cell_m: float, dst_cell_m: float, *, categorical: bool = False) -> str:
    """The one rule for moving a layer between cell sizes: the resampling to use.

    To coarser cells a cell takes the area average of the finer cells it covers
    (``"average"``; class codes take their most frequent code, ``"mode"``, since an
    average of codes is no code). To finer or equal cells a value is interpolated
    bilinearly (``"bilinear"``; class codes take the nearest cell's code,
    ``"nearest"``).

    Parameters
    ----------
    src_cell_m, dst_cell_m : float
        Cell sizes in metres of the source and the destination.
    categorical : bool
        The layer holds class codes (e.g. ``semantic``), not measurements.

    Examples
    --------
    >>> resampling_for(1.0, 4.0), resampling_for(4.0, 1.0)
    ('average', 'bilinear')
    >>> resampling_for(1.0, 4.0, categorical=True), resampling_for(4.0, 1.0, categorical=True)
    ('mode', 'nearest')
    """
    if dst_cell_m > src_cell_m:
        return "mode" if categorical else "average"
    return "nearest" if categorical else "bilinear"


def change_resolution(
    raster: Raster, grid: GridSpec, *, categorical: tuple[str, ...] = ()
) -> Raster:
    """``raster`` on ``grid`` (another cell size), each band by :func:`resampling_for`.

    Parameters
    ----------
    raster : Raster
        Source, shape ``(bands, rows, cols)``, on a projected grid.
    grid : GridSpec
        Destination grid (same area, other cells, e.g. ``raster.grid.scaled(k)``).
    categorical : tuple of str
        Bands holding class codes.

    Returns
    -------
    Raster
        float32 (NaN nodata) on ``grid``, the band names and tags of ``raster``.
    """
    src = sum(raster.grid.cell_size_m) / 2.0
    dst = sum(grid.cell_size_m) / 2.0
    bands = []
    for name in raster.band_names:
        method = resampling_for(src, dst, categorical=name in categorical)
        one = Raster(raster.band(name)[np.newaxis], raster.grid, (name,), raster.nodata)
        bands.append(reproject_raster(one, grid, method).data[0].astype(np.float32))
    return Raster(np.stack(bands), grid, raster.band_names, float("nan"), raster.tags)
