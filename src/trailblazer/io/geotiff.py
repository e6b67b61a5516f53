"""Reading and writing :class:`~trailblazer.raster.Raster` as GeoTIFF (rasterio)."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from rasterio import shutil as rio_shutil
from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
from rasterio.io import MemoryFile
from rasterio.windows import Window as RioWindow

from trailblazer.errors import InputError, InputFileError
from trailblazer.grid import GridSpec, Window, parse_crs, row_strips
from trailblazer.io.atomic import (
    StagedOutputs,
    atomic_path,
    check_output,
    size_limit_mark,
    write_failure,
)
from trailblazer.raster import Raster
from trailblazer.warp import resampling_method, to_rasterio_crs

__all__ = [
    "RasterHeader",
    "beyond_float32",
    "companion_files",
    "open_raster",
    "read_header",
    "read_raster",
    "read_window",
    "unreadable_pixels",
    "write_blocks",
    "write_raster",
]

#: Tag under which the tags of a Raster that are not plain strings are kept.
_TAG_PREFIX = "TRAILBLAZER_"
#: GDAL options of every file :func:`open_raster` opens. libjpeg's warnings ("Corrupt JPEG
#: data", a premature end of a segment) become errors: by default GDAL only logs them and
#: returns the damaged pixels (a photo with 2,000 bytes overwritten read with exit 0 and 97 %
#: of its cells wrong). This applies to JPEG files and to JPEG-compressed GeoTIFF tiles.
READ_OPTIONS: dict[str, str] = {"GDAL_ERROR_ON_LIBJPEG_WARNING": "TRUE"}


def unreadable_pixels(path: object, exc: RasterioIOError) -> InputFileError:
    """The error for pixels GDAL cannot decode: GDAL's own reason, and what to do.

    rasterio's message is "Read failed. See previous exception for details."; the reason
    (which block, what the decoder said) is in the exception it chains.
    """
    cause = exc.__cause__ or exc.__context__
    reason = str(cause) if cause is not None and str(cause) else str(exc)
    return InputFileError(
        path,
        f"cannot read pixels ({reason}): the file is truncated or damaged; restore it or "
        "write it again",
    )


def gdal_threads() -> str:
    """Threads GDAL compresses a written file's blocks on: ``GDAL_NUM_THREADS`` where set, else
    every core (the same bytes as one thread, about 1.8x faster on 2 cores)."""
    return os.environ.get("GDAL_NUM_THREADS", "ALL_CPUS")


@contextlib.contextmanager
def open_raster(
    path: str | os.PathLike[str],
    *,
    gdal_name: str | None = None,
    kind: str = "a raster",
    overview: int | None = None,
) -> Iterator[Any]:
    """Open a raster with rasterio; unreadable files become :class:`InputFileError`.

    Parameters
    ----------
    path : path-like
        The user's file (named in errors).
    gdal_name : str, optional
        What GDAL opens, when it differs from ``path`` (e.g. ``/vsizip/...``).
    kind : str
        What the file should be, for the message ("a raster", "an image").
    overview : int, optional
        Open this overview level instead (0 is the first, usually half the resolution):
        a dataset of its own grid, read like any other.

    The dataset is closed on exit, and read under :data:`READ_OPTIONS`. rasterio's
    NotGeoreferencedWarning is silenced: callers check georeferencing themselves and raise a
    clear error.
    """
    with rasterio.Env(**READ_OPTIONS):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", NotGeoreferencedWarning)
                name = gdal_name if gdal_name is not None else path
                ds = (
                    rasterio.open(name)
                    if overview is None
                    else rasterio.open(name, overview_level=overview)
                )
        except RasterioIOError as exc:
            if Path(path).is_dir():  # GDAL: "not recognized as being in a supported format"
                raise InputFileError(path, f"is a folder, not {kind}: name the file") from exc
            raise InputFileError(path, f"cannot read as {kind} ({exc})") from exc
        with ds:
            _refuse_complex(ds, path)
            yield ds


def companion_files(path: str | os.PathLike[str], *, gdal_name: str | None = None) -> list[Path]:
    """The files beside ``path`` that GDAL reads with it: ``.aux.xml``, world files, ...

    A change to one of them changes what the raster reads as (its georeferencing, nodata,
    scale), so whoever decides from a raster's bytes whether to read it again must hash
    these too (the site's feature stage did not: an edited ``.aux.xml`` left it stale).

    Raises
    ------
    InputFileError
        If the raster cannot be opened.
    """
    with open_raster(path, gdal_name=gdal_name) as ds:
        listed = list(ds.files)
    own = Path(path).resolve()
    found = {Path(f).resolve() for f in listed if Path(f).is_file()}
    return sorted(found - {own})


def _refuse_complex(ds: Any, path: str | os.PathLike[str]) -> None:
    """Complex pixels are refused: numpy's casts to real drop the imaginary part (a warning)."""
    kinds = sorted({t for t in ds.dtypes if np.issubdtype(np.dtype(t), np.complexfloating)})
    if kinds:
        raise InputFileError(
            path,
            f"pixels are complex numbers ({', '.join(kinds)}); heights, costs and images are "
            "real: write the band you mean (its real part or its magnitude) as a real type, "
            "e.g. `gdal_translate -ot Float32`",
        )


def write_raster(
    raster: Raster,
    path: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    compress: str = "deflate",
    cog: bool = False,
) -> Path:
    """Write a raster to a GeoTIFF atomically (temporary name, then rename).

    Band names become band descriptions; tags are stored as dataset tags.

    Parameters
    ----------
    raster : Raster
    path : path-like
        Output file.
    overwrite : bool
        Replace an existing file.
    compress : str
        GDAL compression (``"deflate"``, ``"lzw"``, ``"none"``).
    cog : bool
        Write a Cloud-Optimised GeoTIFF (GDAL's COG driver, with overviews).

    Returns
    -------
    Path
        The written file.
    """
    data = raster.data
    if data.dtype == np.bool_:
        data = data.astype(np.uint8)
    if data.dtype == np.float64:
        _require_float32_range(data, path)
        data = data.astype(np.float32)
    if cog and data.nbytes > COG_IN_MEMORY_BYTES:
        return _write_cog_by_strips(raster, data, path, overwrite=overwrite, compress=compress)
    profile = _gtiff_profile(raster.grid, raster.count, data.dtype, raster.nodata, compress)
    with atomic_path(path, overwrite) as tmp:
        if cog:
            # GDAL's COG driver lays out tiles and overviews; it copies from a dataset.
            mem_profile = {
                k: v
                for k, v in profile.items()
                if k
                not in ("tiled", "blockxsize", "blockysize", "predictor", "compress", "num_threads")
            }
            with MemoryFile() as mf, mf.open(**mem_profile) as mem:
                _fill(mem, raster, data)
                rio_shutil.copy(mem, tmp, **_cog_options(compress))
        else:
            with rasterio.open(tmp, "w", **profile) as dst:
                _fill(dst, raster, data)
    return Path(path)


def beyond_float32(values: np.ndarray) -> np.ndarray:
    """True where finite ``values`` lie beyond float32's range (a cast makes them ±inf).

    The one rule of rasters written as, and costmaps planned in, float32.
    """
    with np.errstate(invalid="ignore"):
        out: np.ndarray = np.isfinite(values) & (np.abs(values) > np.finfo(np.float32).max)
    return out


def _require_float32_range(data: np.ndarray, path: str | os.PathLike[str]) -> None:
    """Refuse float64 values that float32, in which rasters are written, would make ±inf.

    Raises
    ------
    InputError
        Naming the file and the first such value (a cost of 1e39 would become impassable).
    """
    big = beyond_float32(data)
    if big.any():
        raise InputError(
            f"{path}: value {float(data[big][0])!r} is beyond float32's range (3.4e38), in "
            "which rasters are written (it would become infinite): rescale the values"
        )


#: Largest raster that :func:`write_raster` copies into the COG driver from memory; a larger
#: one goes through a tiled file on disk, written in strips of :data:`COG_STRIP_BYTES` (an
#: in-memory GeoTIFF is a second copy of the grid: 0.4 GB for a 10^8-cell costmap). The COG
#: driver's copy keeps GDAL's default block cache: bounded to 128 MiB, the copy of a 12-band
#: 10^8-cell stack went from minutes to over a quarter of an hour (its overviews re-read
#: evicted blocks).
COG_IN_MEMORY_BYTES = 256 * 2**20
#: Bytes of each strip that :func:`write_raster` writes to that file at a time.
COG_STRIP_BYTES = 64 * 2**20


def _write_cog_by_strips(
    raster: Raster,
    data: np.ndarray,
    path: str | os.PathLike[str],
    *,
    overwrite: bool,
    compress: str,
) -> Path:
    """:func:`write_raster`'s COG of a large raster, through :func:`write_blocks` in strips of
    whole tiles (the same file as from memory)."""
    rows, cols = raster.grid.shape
    bytes_per_cell = max(1, data.shape[0] * data.dtype.itemsize)
    strips = row_strips((rows, cols), COG_STRIP_BYTES // bytes_per_cell, multiple=256)
    with write_blocks(
        path,
        raster.grid,
        raster.band_names,
        dtype=data.dtype.name,
        nodata=raster.nodata,
        tags=dict(raster.tags) if raster.tags else None,
        overwrite=overwrite,
        compress=compress,
    ) as write:
        for strip in strips:
            write(Window(strip.start, 0, strip.stop - strip.start, cols), data[:, strip])
    return Path(path)


def _gtiff_profile(
    grid: GridSpec,
    count: int,
    dtype: np.dtype[Any],
    nodata: float | None,
    compress: str,
    *,
    tiled: bool | None = None,
) -> dict[str, Any]:
    """rasterio profile of a GeoTIFF on ``grid``: tiled (256) when ``tiled`` or the grid is
    at least 256 cells each way (``tiled=None``), floating-point predictor for floats, blocks
    compressed on :func:`gdal_threads` threads."""
    profile: dict[str, Any] = {
        "driver": "GTiff",
        "width": grid.shape[1],
        "height": grid.shape[0],
        "count": count,
        "dtype": np.dtype(dtype).name,
        "crs": to_rasterio_crs(grid.crs),
        "transform": grid.transform,
        "nodata": nodata,
        "compress": compress,
        "num_threads": gdal_threads(),
    }
    if tiled or (tiled is None and grid.shape[0] >= 256 and grid.shape[1] >= 256):
        profile.update(tiled=True, blockxsize=256, blockysize=256)
    if np.issubdtype(dtype, np.floating):
        profile["predictor"] = 3 if compress != "none" else 1
    return profile


def _cog_options(compress: str) -> dict[str, Any]:
    """Options of the COG copy: the compression, averaged overviews, 256-cell tiles, threads."""
    return {
        "driver": "COG",
        "compress": compress.upper(),
        "overview_resampling": "average",
        "blocksize": 256,
        "num_threads": gdal_threads(),
    }


def _fill(dst: Any, raster: Raster, data: np.ndarray) -> None:
    dst.write(data)
    for i, name in enumerate(raster.band_names, start=1):
        dst.set_band_description(i, name)
    if raster.tags:
        dst.update_tags(**{_TAG_PREFIX + "TAGS": json.dumps(dict(raster.tags))})


@dataclass(frozen=True)
class RasterHeader:
    """What a GeoTIFF holds, without its pixels (:func:`read_header`).

    Attributes
    ----------
    grid : GridSpec
    band_names : tuple of str
        Band descriptions (``band<i>`` where a band has none).
    nodata : float or None
    tags : dict
        The Raster tags stored by :func:`write_raster`.
    dtype : str
        Data type of the first band.
    block_shape : (int, int)
        Rows and columns of the file's internal blocks (tiles, or strips of whole rows).
    """

    grid: GridSpec
    band_names: tuple[str, ...]
    nodata: float | None
    tags: dict[str, Any] = field(default_factory=dict)
    dtype: str = "float32"
    block_shape: tuple[int, int] = (1, 1)


def _header(ds: Any, path: str | os.PathLike[str]) -> RasterHeader:
    if ds.crs is None:
        raise InputFileError(path, "raster has no CRS (georeferencing is missing)")
    names = tuple(d if d else f"band{i + 1}" for i, d in enumerate(ds.descriptions))
    grid = GridSpec(parse_crs(ds.crs, what=str(path)), ds.transform, (ds.height, ds.width))
    raw = ds.tags().get(_TAG_PREFIX + "TAGS")
    block = ds.block_shapes[0] if ds.count else (ds.height, ds.width)
    return RasterHeader(
        grid,
        names,
        ds.nodata,
        json.loads(raw) if raw else {},
        ds.dtypes[0] if ds.count else "float32",
        (int(block[0]), int(block[1])),
    )


def read_header(path: str | os.PathLike[str]) -> RasterHeader:
    """The grid, band names, nodata, tags and block layout of a raster file.

    Raises
    ------
    InputFileError
        If the file cannot be opened or has no CRS.
    """
    with open_raster(path) as ds:
        return _header(ds, path)


def _band_indexes(
    path: str | os.PathLike[str], names: Sequence[str], bands: Sequence[str] | None
) -> list[int]:
    """1-based indexes of ``bands`` (all bands when None) among ``names``."""
    if bands is None:
        return list(range(1, len(names) + 1))
    missing = [b for b in bands if b not in names]
    if missing:
        raise InputFileError(path, f"no band(s) {missing}; bands are {list(names)}")
    return [list(names).index(b) + 1 for b in bands]


#: GDAL's block cache while a raster is read whole, or scanned window by window (each block
#: decoded once: a larger cache only holds copies).
WHOLE_READ_CACHE_BYTES = 64 * 2**20


def read_raster(
    path: str | os.PathLike[str],
    *,
    bands: list[str] | None = None,
    masked_to_nan: bool = False,
    max_cells: int | None = None,
    resampling: str = "nearest",
) -> Raster:
    """Read a GeoTIFF (or any GDAL raster) as a :class:`Raster`.

    Parameters
    ----------
    path : path-like
    bands : list of str, optional
        Read only these bands (by description).
    masked_to_nan : bool
        Convert nodata cells to NaN (float32 output) and set ``nodata=nan``.
    max_cells : int, optional
        Read onto ``grid.at_most(max_cells)`` (:meth:`GridSpec.at_most`): a file larger than
        that is resampled by GDAL while it is read (from its overviews where it has them),
        never held at full size. Pictures of large sites read their layers so.
    resampling : str
        GDAL's resampling of such a read (``"nearest"`` for class codes, ``"bilinear"`` or
        ``"average"`` for measurements); unused when the file is read at full size.

    Raises
    ------
    InputFileError
        If the file cannot be opened, has no CRS, or lacks a requested band.
    """
    # A whole read decodes each block once, so GDAL's block cache (5 % of RAM by default)
    # would only hold copies: 1.1 GB of them for a 10^8-cell file on this machine.
    with rasterio.Env(GDAL_CACHEMAX=WHOLE_READ_CACHE_BYTES), open_raster(path) as ds:
        head = _header(ds, path)
        idx = _band_indexes(path, head.band_names, bands)
        names = list(bands) if bands is not None else list(head.band_names)
        grid = head.grid if max_cells is None else head.grid.at_most(max_cells)
        out_shape = None if grid == head.grid else (len(idx), *grid.shape)
        try:
            data = ds.read(idx, out_shape=out_shape, resampling=resampling_method(resampling))
        except RasterioIOError as exc:
            raise unreadable_pixels(path, exc) from exc
    nodata, tags = head.nodata, head.tags
    if masked_to_nan and nodata is not None:
        data = data.astype(np.float32)
        if not np.isnan(nodata):
            data[data == np.float32(nodata)] = np.nan
        nodata = float("nan")
    return Raster(data, grid, tuple(names), nodata, tags)


def read_window(
    path: str | os.PathLike[str],
    window: Window,
    bands: Sequence[str],
    *,
    grid: GridSpec | None = None,
) -> Raster:
    """The cells of ``window`` of some bands of a raster file (a windowed read).

    Parameters
    ----------
    path : path-like
    window : Window
        Cells to read; inside the file's grid.
    bands : sequence of str
        Band names (descriptions), in the order wanted.
    grid : GridSpec, optional
        The grid the caller expects the file to have (planned from its header): a file
        that changed since is refused rather than read at the wrong place.

    Returns
    -------
    Raster
        Shape ``(len(bands), window.height, window.width)`` on the window's subgrid, with
        the file's nodata and tags.

    Raises
    ------
    InputFileError
        If the file cannot be read, lacks a band, has another grid than ``grid``, or the
        window is not inside it.
    """
    with open_raster(path) as ds:
        head = _header(ds, path)
        if grid is not None and head.grid != grid:
            raise InputFileError(
                path,
                f"its grid is {head.grid!r}, not {grid!r} as when this run started: the file "
                "changed (or differs on this machine); run again on one unchanging file",
            )
        rows, cols = head.grid.shape
        if not (
            0 <= window.row_off
            and 0 <= window.col_off
            and window.row_off + window.height <= rows
            and window.col_off + window.width <= cols
        ):
            raise InputFileError(path, f"{window} is not inside its {rows} × {cols} grid")
        idx = _band_indexes(path, head.band_names, bands)
        rio_window = RioWindow(window.col_off, window.row_off, window.width, window.height)
        try:
            data = ds.read(idx, window=rio_window)
        except RasterioIOError as exc:
            raise unreadable_pixels(path, exc) from exc
    return Raster(data, head.grid.subgrid(window), tuple(bands), head.nodata, head.tags)


#: ``write(window, data)``: cells ``data`` (bands, rows, cols) into ``window`` of the output.
BlockWrite = Callable[[Window, np.ndarray], None]


@contextlib.contextmanager
def _staged_tiles(
    staged: Path,
    target: Path,
    profile: dict[str, Any],
    band_names: Sequence[str],
    tags: dict[str, Any] | None,
) -> Iterator[BlockWrite]:
    """:func:`write_blocks`'s tiled file ``staged``, open for ``write(window, data)``.

    Raises
    ------
    OutputWriteError
        If the file hit a limit writing it (named as ``target``): GDAL's "Write failed", or
        nothing at all when its compression threads hit the file size limit.
    """
    mark = size_limit_mark()
    dtype = profile["dtype"]
    try:
        with rasterio.open(staged, "w", **profile) as dst:
            for i, name in enumerate(band_names, start=1):
                dst.set_band_description(i, name)
            if tags:
                dst.update_tags(**{_TAG_PREFIX + "TAGS": json.dumps(dict(tags))})

            def write(window: Window, data: np.ndarray) -> None:
                cells = data if data.ndim == 3 else data[np.newaxis]
                rio = RioWindow(window.col_off, window.row_off, window.width, window.height)
                dst.write(cells.astype(dtype, copy=False), window=rio)

            yield write
        if size_limit_mark() > mark:
            raise OSError(errno.EFBIG, os.strerror(errno.EFBIG), str(staged))
    except Exception as exc:
        failure = write_failure(exc, target, [staged], since=mark)
        if failure is not None:
            raise failure from exc
        raise


@contextlib.contextmanager
def write_blocks(
    path: str | os.PathLike[str],
    grid: GridSpec,
    band_names: Sequence[str],
    *,
    dtype: str = "float32",
    nodata: float | None = None,
    tags: dict[str, Any] | None = None,
    overwrite: bool = False,
    compress: str = "deflate",
) -> Iterator[BlockWrite]:
    """Write a Cloud-Optimised GeoTIFF block by block, never holding the whole grid.

    Blocks go, in any order, into a tiled GeoTIFF (ZSTD, level 1: the fastest to write and
    read back) in a hidden staging folder beside ``path``; on leaving the ``with`` block
    without error GDAL's COG driver copies it, with averaged overviews and ``compress``, to
    a temporary name that is then renamed to ``path``
    (:func:`~trailblazer.io.atomic.atomic_path`). Both steps stream through GDAL's block
    cache. On any error (or Ctrl-C, SIGTERM) the staging folder is removed and ``path``
    is left as it was: a partial output never appears under its name.

    Parameters
    ----------
    path : path-like
        The output file.
    grid : GridSpec
    band_names : sequence of str
        Band descriptions.
    dtype : str
    nodata : float, optional
    tags : dict, optional
        Raster tags (read back by :func:`read_raster`).
    overwrite : bool
    compress : str
        GDAL compression.

    Yields
    ------
    callable
        ``write(window, data)`` with ``data`` of shape ``(bands, rows, cols)`` (or
        ``(rows, cols)`` for one band). Cells never written read as 0.

    Raises
    ------
    OutputExistsError
        If ``path`` exists and ``overwrite`` is false (checked on entering and at the end).
    OutputWriteError
        If a file cannot be written.
    """
    target = check_output(path, overwrite)
    folder = target.parent if str(target.parent) else Path(".")
    # The staged tiles are read once, by the COG copy, which compresses with ``compress``:
    # they take the fastest codec (the same COG, the whole write about a quarter faster).
    profile = {
        **_gtiff_profile(grid, len(band_names), np.dtype(dtype), nodata, "zstd", tiled=True),
        "zstd_level": 1,
    }
    with StagedOutputs(folder, f"{target.name}.blocks") as scratch:
        staged = scratch.path / f"blocks{target.suffix}"
        with _staged_tiles(staged, target, profile, band_names, tags) as write:
            yield write
        with atomic_path(target, overwrite) as tmp:
            rio_shutil.copy(staged, tmp, **_cog_options(compress))
