"""Overhead imagery: RGB(+NIR) GeoTIFFs and world-file/aux.xml georeferenced JPEG/PNG.

GDAL picks up the georeferencing of a JPEG or PNG by itself when rasterio
opens it: a ``<name>.aux.xml`` beside the file (CRS and geotransform), or a
world file (``.jgw``/``.pgw``/``.wld``; a world file gives no CRS, so it needs
an ``.aux.xml`` or ``.prj`` too). An image without a CRS or with an identity
transform is refused.

Band names are ``red, green, blue`` (and ``nir`` for a fourth band, as in 4-band
NAIP), taken from the colour interpretation when the file has one; a single
band is ``gray``; other bands keep their description or ``band<i>``. An alpha
band is not returned: it marks cells without data (on the native grid,
transparent pixels are set to the nodata value, 0 when the file has none).

dtype: on the native grid the file's dtype (``uint8``) is kept together with the
file's nodata value. On a requested grid the default output is float32 holding
the same 0–255 values with NaN where there is no data (outside the image, or
nodata/alpha-transparent pixels); pass a finite ``nodata`` to keep the dtype.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from affine import Affine
from rasterio.enums import ColorInterp, Resampling
from rasterio.errors import RasterioIOError
from rasterio.windows import Window as RioWindow

from trailblazer.errors import CRSError, InputError, InputFileError, NoOverlapError
from trailblazer.grid import Bounds, GridSpec, Window, parse_crs, transform_bounds
from trailblazer.io.geotiff import open_raster, unreadable_pixels
from trailblazer.raster import Raster
from trailblazer.warp import GDAL_TOLERANCE, reproject_raster, resampling_method

__all__ = ["ImageInfo", "image_info", "overview_for", "read_image"]

log = logging.getLogger(__name__)

_COLOR_NAMES = {
    ColorInterp.red: "red",
    ColorInterp.green: "green",
    ColorInterp.blue: "blue",
    ColorInterp.gray: "gray",
}
_KNOWN = ("red", "green", "blue", "nir", "gray")
#: Source pixels kept per target cell (per axis) when reading a coarser grid decimated.
_KEEP_PER_CELL = 2
_PAD = 2


@dataclass(frozen=True)
class ImageInfo:
    """What an image covers, for callers choosing grids.

    Attributes
    ----------
    grid : GridSpec
        The native grid (CRS, transform, shape).
    band_names : tuple of str
        Names of the returned bands (alpha excluded).
    dtype : str
    nodata : float or None
    overviews : tuple of int
        Decimation factors of the file's overviews, in the file's order (the order they
        were built: not always finest first; a JPEG's are its reduced-resolution
        decodings); level ``i`` of :func:`read_image` is ``overviews[i]``.
    """

    grid: GridSpec
    band_names: tuple[str, ...]
    dtype: str
    nodata: float | None
    overviews: tuple[int, ...] = ()

    @property
    def crs(self) -> Any:
        """The image's CRS (pyproj)."""
        return self.grid.crs

    @property
    def bounds(self) -> Bounds:
        """``(minx, miny, maxx, maxy)`` in the image CRS."""
        return self.grid.bounds

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return self.grid.shape


@contextlib.contextmanager
def _open(
    path: str | os.PathLike[str], crs: Any = None, overview: int | None = None
) -> Iterator[Any]:
    p = Path(path)
    if not p.exists():
        raise InputFileError(p, "file does not exist")
    with open_raster(p, kind="an image", overview=overview) as ds:
        if (ds.crs is None and crs is None) or ds.transform == Affine.identity():
            raise InputFileError(
                p,
                "image is not georeferenced (no CRS or geotransform; a world file alone "
                "carries no CRS, and a .prj beside an image is not read): write it as a "
                "GeoTIFF with its CRS (`gdal_translate -a_srs EPSG:XXXX in.jpg out.tif`) or "
                "add the CRS in an .aux.xml beside it (`gdal_edit.py -a_srs EPSG:XXXX in.jpg`)",
            )
        yield ds


def _layout(ds: Any) -> tuple[list[int], list[str], int | None]:
    """1-based band indexes to return, their names, and the alpha band (or None)."""
    interp = list(ds.colorinterp)
    alpha = next((i + 1 for i, c in enumerate(interp) if c == ColorInterp.alpha), None)
    idx = [i + 1 for i in range(ds.count) if i + 1 != alpha]
    descs = [(ds.descriptions[i - 1] or "").strip().lower() for i in idx]
    if all(d in _KNOWN for d in descs) and len(set(descs)) == len(descs):
        return idx, descs, alpha
    n = len(idx)
    if n in (3, 4):
        names = ["red", "green", "blue", "nir"][:n]
        by_interp = [_COLOR_NAMES.get(interp[i - 1]) for i in idx[:3]]
        if n >= 3 and by_interp == ["blue", "green", "red"]:
            names[:3] = ["blue", "green", "red"]
        return idx, names, alpha
    if n == 1:
        return idx, ["gray"], alpha
    return idx, [d if d else f"band{i}" for d, i in zip(descs, idx, strict=True)], alpha


def image_info(path: str | os.PathLike[str], *, crs: Any = None) -> ImageInfo:
    """CRS, bounds, shape and band names of an image, without reading pixels.

    ``crs`` is as in :func:`read_image`.

    Raises
    ------
    InputFileError
        If the file is missing, not an image, or not georeferenced.
    """
    with _open(path, crs) as ds:
        _, names, _ = _layout(ds)
        grid = _native_grid(ds, path, crs)
        overviews = tuple(int(f) for f in ds.overviews(1))
        return ImageInfo(grid, tuple(names), ds.dtypes[0], ds.nodata, overviews)


def _native_grid(ds: Any, path: object, user_crs: Any = None) -> GridSpec:
    if user_crs is not None:
        given = parse_crs(user_crs, what=f"{path}: crs")
        if ds.crs is not None and parse_crs(ds.crs) != given:
            log.warning(
                "%s: using the given CRS %r instead of the file's %r",
                path,
                given.name,
                ds.crs.to_string(),
            )
        return GridSpec(given, ds.transform, (ds.height, ds.width))
    try:
        crs = parse_crs(ds.crs, what=str(path))
    except CRSError as exc:
        raise InputFileError(path, f"unusable CRS ({exc})") from exc
    return GridSpec(crs, ds.transform, (ds.height, ds.width))


def _select_bands(
    idx: list[int], names: list[str], bands: Sequence[str] | None, path: object
) -> tuple[list[int], list[str]]:
    """The 1-based band indexes and names of ``bands`` (all of them without it).

    Raises
    ------
    InputFileError
        If the image lacks one of ``bands``.
    """
    if bands is None:
        return idx, names
    missing = [b for b in bands if b not in names]
    if missing:
        raise InputFileError(path, f"no band(s) {missing}; bands are {names}")
    return [idx[names.index(b)] for b in bands], list(bands)


def _read_native(
    ds: Any,
    path: str | os.PathLike[str],
    idx: list[int],
    names: list[str],
    alpha: int | None,
    native: GridSpec,
    window: Window | None = None,
) -> Raster:
    """The bands ``idx`` on the image's own grid (its pixels ``window``), file dtype kept.

    Alpha-transparent pixels get the file's nodata value (0 for integer data
    when the file has none).

    Returns
    -------
    Raster
        Shape ``(bands, rows, cols)``, tag ``source``.
    """
    file_nodata = ds.nodata
    rio = None if window is None else RioWindow(*_native_window(native, window, path))
    data = _read(ds, path, idx, rio, None, Resampling.nearest)
    if alpha is not None:
        a = _read(ds, path, [alpha], rio, None, Resampling.nearest)[0]
        if file_nodata is None and np.issubdtype(data.dtype, np.integer):
            file_nodata = 0.0
        if file_nodata is not None:
            data[:, a == 0] = np.asarray(file_nodata).astype(data.dtype)
    grid = native if window is None else native.subgrid(window)
    return Raster(data, grid, tuple(names), file_nodata, {"source": Path(path).name})


def _native_window(native: GridSpec, window: Window, path: object) -> tuple[int, int, int, int]:
    """``(col_off, row_off, width, height)`` of ``window``, which must lie in the image.

    Raises
    ------
    InputError
        If ``window`` is empty or leaves the image.
    """
    rows, cols = native.shape
    r0, c0, h, w = window.row_off, window.col_off, window.height, window.width
    if h < 1 or w < 1 or r0 < 0 or c0 < 0 or r0 + h > rows or c0 + w > cols:
        raise InputError(f"{path}: pixels {window} are not inside the image of {rows} × {cols}")
    return c0, r0, w, h


def _read_decimated(
    ds: Any,
    path: object,
    idx: list[int],
    alpha: int | None,
    native: GridSpec,
    grid: GridSpec,
    resampling: str,
    decimate: bool = True,
) -> tuple[np.ndarray, np.ndarray | None, GridSpec]:
    """The window of the image covering ``grid``, read decimated (unless not ``decimate``).

    Returns
    -------
    data : ndarray, shape (bands, rows', cols')
        The file's dtype.
    invalid : ndarray of bool, shape (rows', cols'), or None
        With an alpha band: transparent pixels, or pixels equal to the file's
        nodata in every band; None without alpha.
    src_grid : GridSpec
        The grid of ``data``.
    """
    window, src_grid, out_shape = _plan(native, grid, path, decimate)
    method = {
        Resampling.average: Resampling.average,
        Resampling.nearest: Resampling.nearest,
        Resampling.mode: Resampling.mode,
    }.get(resampling_method(resampling), Resampling.bilinear)
    if out_shape == (window.height, window.width):
        method = Resampling.nearest
    data = _read(ds, path, idx, window, out_shape, method)
    invalid = None
    if alpha is not None:
        invalid = _read(ds, path, [alpha], window, out_shape, Resampling.nearest)[0] == 0
        if ds.nodata is not None:
            # The file's own nodata value stays nodata too, alpha or not.
            invalid |= np.all(data == np.asarray(ds.nodata).astype(data.dtype), axis=0)
    return data, invalid, src_grid


def _masked_source(
    data: np.ndarray,
    invalid: np.ndarray | None,
    src_grid: GridSpec,
    names: list[str],
    file_nodata: float | None,
    nodata: float,
) -> Raster:
    """The decimated read as a Raster whose nodata GDAL's warper will honour.

    Parameters
    ----------
    data : ndarray, shape (bands, rows, cols)
        Pixels in the file's dtype (modified in place with a finite ``nodata``).
    invalid : ndarray of bool, shape (rows, cols), or None
        Pixels without data (from alpha); None leaves the file's nodata to GDAL.
    src_grid : GridSpec
        Grid of ``data``.
    names : list of str
        Band names.
    file_nodata : float or None
        The file's nodata value.
    nodata : float
        Output nodata: NaN gives float32 data with NaN where invalid, a finite
        value keeps the dtype.
    """
    if invalid is None:
        # GDAL masks the file's nodata value while warping; the array stays uint8.
        return Raster(data, src_grid, tuple(names), file_nodata)
    if not (isinstance(nodata, float) and math.isnan(nodata)):
        data[:, invalid] = np.asarray(nodata).astype(data.dtype)
        return Raster(data, src_grid, tuple(names), nodata)
    f = data.astype(np.float32)
    f[:, invalid] = np.nan
    return Raster(f, src_grid, tuple(names), float("nan"))


def read_image(
    path: str | os.PathLike[str],
    *,
    grid: GridSpec | None = None,
    bands: Sequence[str] | None = None,
    resampling: str = "average",
    nodata: float = float("nan"),
    crs: Any = None,
    tolerance: float = GDAL_TOLERANCE,
    decimate: bool = True,
    window: Window | None = None,
    overview: int | None = None,
) -> Raster:
    """Read an image on its own grid (or its pixels ``window``), or resampled onto ``grid``.

    Parameters
    ----------
    path : path-like
        GeoTIFF, or JPEG/PNG with an ``.aux.xml``/world file beside it.
    grid : GridSpec, optional
        Target grid. When its cells are much larger than the image pixels the
        image is first read decimated (GDAL uses the file's overviews, or the
        JPEG's reduced-resolution decoding) to about two pixels per target cell
        per axis, and only over the window covering the grid, so memory is
        bounded by the grid size, not the image size.
    bands : sequence of str, optional
        Names of the bands to return (e.g. ``["red", "nir"]``), in that order.
    resampling : str
        Resampling onto ``grid`` (``"average"`` for coarser grids, ``"bilinear"``
        for similar or finer ones, ``"nearest"``; any name of
        :data:`trailblazer.warp.RESAMPLING`). The decimated read uses the same
        kernel (average, nearest or mode), bilinear for the others.
    nodata : float
        Output nodata on ``grid``: NaN (default, float32 output) or a finite
        value (dtype kept). Ignored without ``grid``.
    crs : CRS-like, optional
        CRS of the image, for a file georeferenced by a world file alone (which
        carries no CRS); it replaces the file's CRS when both exist.
    tolerance : float
        Error of GDAL's approximate coordinate transformation onto ``grid``, source
        pixels (:func:`~trailblazer.warp.reproject_raster`); ``0`` is exact, so a
        cell's value does not depend on the extent of ``grid``.
    decimate : bool
        Read decimated when the grid is much coarser (see ``grid``); ``False`` reads
        the native pixels of the window (of the ``overview``), so that each cell's value
        does not depend on the extent of ``grid`` (a decimated read's lattice does).
    window : Window, optional
        Without ``grid``: only these pixels of the image (of its own grid).
    overview : int, optional
        Read the file's overview level ``overview`` (:attr:`ImageInfo.overviews`) as the
        image, on its own grid.

    Returns
    -------
    Raster
        Shape ``(bands, rows, cols)``; see the module docstring for dtypes.

    Raises
    ------
    InputFileError
        If the file is missing, not an image, not georeferenced, or lacks a band.
    NoOverlapError
        If the image does not overlap ``grid``.
    """
    resampling_method(resampling)  # validate before any reading
    if grid is not None and window is not None:
        raise InputError("read_image takes a grid or a window of pixels, not both")
    with _open(path, crs, overview) as ds:
        idx, names, alpha = _layout(ds)
        idx, names = _select_bands(idx, names, bands, path)
        native = _native_grid(ds, path, crs)
        if grid is None:
            return _read_native(ds, path, idx, names, alpha, native, window)
        file_nodata = ds.nodata
        data, invalid, src_grid = _read_decimated(
            ds, path, idx, alpha, native, grid, resampling, decimate
        )
    src = _masked_source(data, invalid, src_grid, names, file_nodata, nodata)
    out = reproject_raster(src, grid, resampling, dst_nodata=nodata, tolerance=tolerance)
    return out.with_tags(source=Path(path).name)


def _read(
    ds: Any, path: object, idx: list[int], window: Any, out_shape: Any, method: Resampling
) -> np.ndarray:
    try:
        if out_shape is None:
            arr: np.ndarray = ds.read(idx, window=window)
        else:
            arr = ds.read(idx, window=window, out_shape=(len(idx), *out_shape), resampling=method)
    except RasterioIOError as exc:
        raise unreadable_pixels(path, exc) from exc
    return arr


def overview_for(
    info: ImageInfo, grid: GridSpec, path: object = "the image"
) -> tuple[int | None, float]:
    """The coarsest overview level of the image with at least two pixels a cell of ``grid``
    (per axis; None when that is the full resolution), and its pixels a cell.

    Reading that level natively (``read_image(..., decimate=False, overview=level)``) reads
    at most about 16 of its pixels a cell when the overviews halve, and gives each cell the
    value it has whatever the extent read: a block of ``grid`` gets the whole grid's.

    Raises
    ------
    NoOverlapError
        If the image does not overlap ``grid`` (the message names ``path``).
    """
    px_per_cell = _pixels_per_cell(info.grid, grid, _grid_box(info.grid, grid, path))
    fits = [i for i, f in enumerate(info.overviews) if px_per_cell / f >= _KEEP_PER_CELL]
    if not fits:
        return None, px_per_cell
    # a file lists its overviews in the order they were built, not always finest first
    coarsest = max(fits, key=lambda i: info.overviews[i])
    return coarsest, px_per_cell / info.overviews[coarsest]


def _grid_box(native: GridSpec, grid: GridSpec, path: object) -> Bounds:
    """The box of ``grid`` in the image's CRS.

    Raises
    ------
    NoOverlapError
        If the image does not overlap ``grid``.
    InputError
        If the CRSs cannot be related.
    """
    try:
        grid.require_overlap(native.bounds, native.crs, str(path))
        return transform_bounds(grid.bounds, grid.crs, native.crs)
    except NoOverlapError as exc:
        raise _no_overlap(path, grid) from exc
    except CRSError as exc:
        raise InputError(f"{path}: cannot relate the image to the grid ({exc})") from exc


def _no_overlap(path: object, grid: GridSpec) -> NoOverlapError:
    return NoOverlapError(
        f"{path}: image does not overlap the requested area {grid.bounds} ({grid.crs.name})"
    )


def _pixels_per_cell(native: GridSpec, grid: GridSpec, box: Bounds) -> float:
    """Image pixels per cell of ``grid`` (its box ``box`` in the image's CRS), finer axis."""
    bw, bh = box[2] - box[0], box[3] - box[1]
    return float(min(bw / grid.width / native.res[0], bh / grid.height / native.res[1]))


def _plan(
    native: GridSpec, grid: GridSpec, path: object, decimate: bool = True
) -> tuple[RioWindow, GridSpec, tuple[int, int]]:
    """Window of the image covering ``grid``, its (decimated) grid and read shape."""
    b = _grid_box(native, grid, path)
    try:
        w = native.window(b, clip=True)
    except NoOverlapError as exc:
        raise _no_overlap(path, grid) from exc
    r0, c0 = max(w.row_off - _PAD, 0), max(w.col_off - _PAD, 0)
    r1 = min(w.row_off + w.height + _PAD, native.height)
    c1 = min(w.col_off + w.width + _PAD, native.width)
    win_grid = native.subgrid(type(w)(r0, c0, r1 - r0, c1 - c0))
    px_per_cell = _pixels_per_cell(native, grid, b)
    factor = max(1.0, px_per_cell / _KEEP_PER_CELL) if decimate else 1.0
    rows = max(1, int(math.ceil((r1 - r0) / factor)))
    cols = max(1, int(math.ceil((c1 - c0) / factor)))
    src_grid = win_grid.resampled((rows, cols))
    return RioWindow(c0, r0, c1 - c0, r1 - r0), src_grid, (rows, cols)
