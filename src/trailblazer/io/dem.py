"""Digital elevation models: read one on its own grid, or several onto a given grid.

Formats: anything GDAL reads as a georeferenced raster (GeoTIFF, ...), SRTM
``.hgt`` tiles, and zipped rasters (``.hgt.zip``, ``.zip``), read in place
through GDAL's ``/vsizip/`` without unpacking. Horizontal CRSs may be projected
or geographic.

Heights come back as one float32 band ``height`` in metres with NaN nodata (the
file's declared nodata, and NaN). A height read outside :data:`HEIGHT_RANGE_M`
(-1,000 to 9,000 m), or an infinity the file does not declare as nodata, is
refused: it is an undeclared nodata value or heights in another unit, never terrain.
The tags of the result record:

``vertical_datum``
    ``"EGM96"`` for SRTM tiles (their heights are above the EGM96 geoid); the
    datum of the vertical part of a compound CRS when the file has one (e.g.
    ``"North American Vertical Datum 1988"``); ``"ellipsoidal (<datum>)"`` for
    a 3-D geographic CRS; otherwise ``"unknown"``.
``height_units_source``
    The unit the file's heights were in before conversion to metres. It comes,
    in this order, from the ``height_units`` argument, the vertical axis of the
    CRS, and the band's unit string; with none of these heights are taken to
    be metres. A horizontal CRS in feet says nothing about heights and is
    *not* used to convert them.
``surface_kind``
    What surface the heights model: ``"DTM"`` (bare earth), ``"DSM"`` (tree
    tops and roofs) or ``"unknown"``, from hints in the file: its GDAL metadata
    and band description (``DSM``, ``DTM``, "bare earth", "surface model",
    "SRTM", ...), else its name (``bcts_dsm_5m.tif``), else the format (SRTM
    tiles are radar surface heights). Several DEMs give their distinct kinds
    joined by ``";"``.
``surface_kinds``
    Each file with its kind and the hint it came from, for messages.
``source``
    The file name(s).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pyproj import CRS
from rasterio.errors import RasterioIOError
from rasterio.windows import Window as RioWindow

from trailblazer.errors import (
    CRSError,
    InputError,
    InputFileError,
    NoOverlapError,
    ResourceError,
    TrailblazerError,
)
from trailblazer.grid import GridSpec, Window, metres_per_unit, parse_crs, transform_bounds
from trailblazer.io.geotiff import open_raster, unreadable_pixels
from trailblazer.raster import Raster
from trailblazer.warp import GDAL_TOLERANCE, reproject_raster

__all__ = [
    "HEIGHT_RANGE_M",
    "SURFACE_KINDS",
    "dem_reach_cells",
    "dem_upsampling",
    "dem_tags_on_grid",
    "read_dem",
    "read_dems_on_grid",
    "gdal_path",
]

log = logging.getLogger(__name__)

_US_FOOT = 1200.0 / 3937.0
_UNIT_FACTORS: dict[str, float] = {
    "": 1.0,
    "m": 1.0,
    "metre": 1.0,
    "meter": 1.0,
    "metres": 1.0,
    "meters": 1.0,
    "ft": 0.3048,
    "foot": 0.3048,
    "feet": 0.3048,
    "international foot": 0.3048,
    "us-ft": _US_FOOT,
    "ftus": _US_FOOT,
    "us survey foot": _US_FOOT,
    "us_survey_foot": _US_FOOT,
    "survey foot": _US_FOOT,
    "foot_us": _US_FOOT,
    "us foot": _US_FOOT,
}
_RASTER_MEMBER_SUFFIXES = (
    ".hgt",
    ".tif",
    ".tiff",
    ".dem",
    ".asc",
    ".img",
    ".bil",
    ".dt2",
    ".dt1",
    ".dt0",
)
#: Extra source cells read around the needed window, so kernels see their neighbours.
_PAD = 3
#: Words (lower case) in a DEM's metadata or name that say which surface it models.
_SURFACE_WORDS: dict[str, re.Pattern[str]] = {
    "DSM": re.compile(
        r"(?<![a-z])(dsm|dom|srtm|aw3d30|glo-?30|glo-?90)(?![a-z])"
        r"|surface model|first[ _-]?returns?|copernicus dem|aster gdem"
    ),
    "DTM": re.compile(r"(?<![a-z])(dtm|dgm)(?![a-z])|terrain model|bare[ _-]?earth|ground model"),
}
#: Heights, in metres, that a DEM may hold: Earth's land surface spans about -430 m (the
#: Dead Sea shore) to 8,849 m (Everest), so a height read outside these bounds is no terrain
#: but an undeclared nodata value (-9999, 32767, -3.4e38, ...) or heights in another unit
#: or scale, and is refused rather than used (it would give slopes near 90 degrees).
HEIGHT_RANGE_M: tuple[float, float] = (-1_000.0, 9_000.0)
#: Most bad values :func:`_check_heights` looks at to find the commonest one.
_COMMONEST_SAMPLE = 1_000_000
#: Metres per degree, at most (a degree of latitude at the poles), for source pixel sizes.
_M_PER_DEGREE_MAX = 111_700.0
#: Tags of each DEM that :func:`read_dems_on_grid` joins (distinct values), and the joiner.
_MERGED_TAGS = ("vertical_datum", "height_units_source", "surface_kind", "surface_kinds")
_SEPARATORS = {"surface_kinds": "; "}
#: What each surface kind is, in words.
SURFACE_KINDS: dict[str, str] = {
    "DTM": "bare-earth terrain model (DTM)",
    "DSM": "surface model (DSM: tree tops and roofs)",
    "unknown": "elevation model of unknown kind",
}


def gdal_path(path: str | os.PathLike[str]) -> str:
    """The GDAL name to open ``path`` with (``/vsizip/...`` for zip archives).

    For a zip the raster member is found inside it (an ``.hgt`` first, else the
    first member with a raster suffix).

    Raises
    ------
    InputFileError
        If the file does not exist, or a zip holds no raster.
    """
    p = Path(path)
    if not p.exists():
        raise InputFileError(p, "file does not exist")
    if p.suffix.lower() != ".zip":
        return str(p)
    try:
        with zipfile.ZipFile(p) as z:
            names = [n for n in z.namelist() if not n.endswith("/")]
    except (zipfile.BadZipFile, OSError) as exc:
        raise InputFileError(p, f"not a readable zip archive ({exc})") from exc
    for suffixes in ((".hgt",), _RASTER_MEMBER_SUFFIXES):
        for n in names:
            if n.lower().endswith(suffixes):
                return f"/vsizip/{p.resolve()}/{n}"
    raise InputFileError(p, f"zip archive holds no raster (members: {names[:5]})")


@contextlib.contextmanager
def _open(path: str | os.PathLike[str]) -> Iterator[Any]:
    with open_raster(path, gdal_name=gdal_path(path)) as ds:
        if ds.count < 1:
            raise InputFileError(path, "raster has no bands")
        if ds.crs is None:
            raise InputFileError(path, "DEM has no CRS (georeferencing is missing)")
        yield ds


@dataclass(frozen=True)
class _DemMeta:
    grid: GridSpec  # native grid, horizontal CRS only
    factor: float  # metres per file height unit
    tags: dict[str, str]
    nodata: float | None


def _looks_like_imagery(ds: Any) -> bool:
    """Whether a raster is a colour image (bands of red, green, blue, or 8-bit bands)."""
    from rasterio.enums import ColorInterp

    colours = {ColorInterp.red, ColorInterp.green, ColorInterp.blue, ColorInterp.alpha}
    return bool(set(ds.colorinterp) & colours) or ds.dtypes[0] == "uint8"


def _unit_factor(unit: str) -> float | None:
    key = unit.strip().lower()
    if key in _UNIT_FACTORS:
        return _UNIT_FACTORS[key]
    return None


def _kind_in(text: str) -> str | None:
    """``"DTM"`` or ``"DSM"`` when ``text`` names exactly one of them, else None."""
    low = text.lower()
    found = [kind for kind, pattern in _SURFACE_WORDS.items() if pattern.search(low)]
    return found[0] if len(found) == 1 else None


def _surface_kind(ds: Any, path: str | os.PathLike[str], is_srtm: bool) -> tuple[str, str]:
    """What surface a DEM models (``"DTM"``, ``"DSM"``, ``"unknown"``) and the hint why.

    Metadata (dataset and band tags, the band description) comes first, then the
    file name, then the format (SRTM heights are radar surface heights).
    """
    texts = [f"{k}={v}" for k, v in {**ds.tags(), **ds.tags(1)}.items()]
    texts += [d for d in ds.descriptions[:1] if d]
    for text in texts:
        kind = _kind_in(text)
        if kind is not None:
            shown = text if len(text) <= 60 else text[:57] + "..."
            return kind, f"metadata {shown!r}"
    name = Path(str(path)).name
    kind = _kind_in(name)
    if kind is not None:
        return kind, f"file name {name!r}"
    if is_srtm:
        return "DSM", "SRTM radar heights"
    return "unknown", "no hint in the metadata or the file name"


def _meta(ds: Any, path: str | os.PathLike[str], height_units: str) -> _DemMeta:
    if ds.count > 1 and _looks_like_imagery(ds):
        raise InputFileError(
            path,
            f"{ds.count} bands of {ds.dtypes[0]}: an image, not a DEM (one band of heights); "
            "give it as --image",
        )
    try:
        crs = parse_crs(ds.crs, what=str(path))
    except CRSError as exc:
        raise InputFileError(path, f"unusable CRS ({exc})") from exc
    is_srtm = ds.driver == "SRTMHGT" or str(path).lower().endswith((".hgt", ".hgt.zip"))
    datum = "unknown"
    units_src = ""
    vfactor: float | None = None
    horiz = crs
    if crs.is_compound:
        subs = crs.sub_crs_list
        horiz = subs[0]
        vert = next((c for c in subs[1:] if c.is_vertical), None)
        if vert is not None:
            if vert.datum is not None:
                datum = vert.datum.name
            if vert.axis_info:
                units_src = vert.axis_info[0].unit_name
                vfactor = float(vert.axis_info[0].unit_conversion_factor)
    elif crs.is_geographic and len(crs.axis_info) == 3:
        horiz = crs.to_2d()
        datum = f"ellipsoidal ({crs.datum.name if crs.datum else 'unknown'})"
        units_src = crs.axis_info[2].unit_name
        vfactor = float(crs.axis_info[2].unit_conversion_factor)
    if is_srtm:
        datum = "EGM96"
    band_unit = (ds.units[0] or "") if ds.units else ""
    if height_units != "auto":
        factor = _unit_factor(height_units)
        if factor is None:
            raise InputFileError(
                path,
                f"unknown height unit {height_units!r}; use one of "
                f"{sorted(k for k in _UNIT_FACTORS if k)}",
            )
        units_src = height_units
    elif vfactor is not None:
        factor = vfactor
    else:
        f = _unit_factor(band_unit)
        if f is None:
            log.warning("%s: unknown height unit %r, taking metres", path, band_unit)
            f = 1.0
        factor = f
        units_src = band_unit or "metre (assumed)"
    try:
        grid = GridSpec(CRS.from_wkt(horiz.to_wkt()), ds.transform, (ds.height, ds.width))
    except InputError as exc:  # a damaged geotransform (zero or singular cells)
        raise InputFileError(path, f"unusable georeferencing ({exc})") from None
    kind, hint = _surface_kind(ds, path, is_srtm)
    tags = {
        "vertical_datum": datum,
        "height_units_source": units_src,
        "surface_kind": kind,
        "surface_kinds": f"{Path(str(path)).name}: {SURFACE_KINDS[kind]} ({hint})",
        "source": Path(str(path)).name,
    }
    return _DemMeta(grid, float(factor), tags, ds.nodata)


def _read_heights(
    ds: Any, meta: _DemMeta, window: Window | None, path: str | os.PathLike[str]
) -> np.ndarray:
    """The heights of ``ds`` (all, or ``window``) in metres, NaN where it has no data.

    Every DEM read goes through here: declared nodata and NaN become NaN, then
    :func:`_check_heights` refuses impossible heights.

    Raises
    ------
    InputFileError
        Naming ``path``, when the pixels cannot be read or a height lies outside
        :data:`HEIGHT_RANGE_M`.
    ResourceError
        When the cells do not fit in memory.
    """
    rw = (
        None
        if window is None
        else RioWindow(window.col_off, window.row_off, window.width, window.height)
    )
    try:
        raw = ds.read(1, window=rw, masked=True)
    except RasterioIOError as exc:
        raise unreadable_pixels(path, exc) from exc
    except MemoryError as exc:  # a huge DEM, or a damaged header claiming one
        rows, cols = (ds.height, ds.width) if window is None else (window.height, window.width)
        raise ResourceError(
            f"{ds.name}: reading {rows:,} × {cols:,} cells of the DEM needs more memory than "
            f"is available; cut the DEM to the site (e.g. gdal_translate -projwin) or check "
            f"that its header is intact"
        ) from exc
    # GDAL band scale/offset (integer DEMs in decimetres, ...), then the unit factor.
    scale = float(ds.scales[0]) if ds.scales else 1.0
    offset = float(ds.offsets[0]) if ds.offsets else 0.0
    factor = scale * meta.factor
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is inf: refused below
        heights = np.ma.filled(raw.astype(np.float32), np.nan)
        if factor != 1.0:
            heights *= np.float32(factor)
        if offset != 0.0:
            heights += np.float32(offset * meta.factor)
    if meta.nodata is not None and math.isinf(meta.nodata) and raw.dtype.kind == "f":
        # A file declaring an infinite nodata marks its fill with infinities: both signs.
        heights[np.isinf(raw.data)] = np.nan
    _check_heights(path, heights, raw.data)
    return heights


def _shown(value: float, dtype: np.dtype[Any]) -> str:
    """``value`` as ``dtype`` prints it, shortest, without a trailing ``.0``."""
    return str(dtype.type(value)).removesuffix(".0")


def _check_heights(path: str | os.PathLike[str], heights: np.ndarray, raw: np.ndarray) -> None:
    """Refuse heights outside :data:`HEIGHT_RANGE_M` (infinities included; NaN is nodata).

    One vectorised min and max of the heights read; the rest runs only when they fail.

    Parameters
    ----------
    path : path-like
        The DEM, for the message.
    heights : ndarray of float32
        Heights in metres, NaN where the file's nodata (or NaN) is.
    raw : ndarray
        The file's values the heights come from (same shape), to name the bad one.

    Raises
    ------
    InputFileError
        Naming the file, the range of the bad heights, how many cells hold them, the
        commonest bad value in the file's own numbers, and what to do about it.
    """
    if heights.size == 0:
        return
    low, high = HEIGHT_RANGE_M
    lo = float(np.fmin.reduce(heights, axis=None))  # NaN (nodata) ignored; NaN if all are
    hi = float(np.fmax.reduce(heights, axis=None))
    if not (lo < low or hi > high):
        return
    bad = (heights < low) | (heights > high)
    values = raw[bad]
    step = max(1, values.size // _COMMONEST_SAMPLE)
    uniq, counts = np.unique(values[::step], return_counts=True)
    common = uniq[int(np.argmax(counts))]
    n_common = int(np.count_nonzero(values == common))
    f32 = np.dtype(np.float32)
    span = [f"down to {_shown(lo, f32)} m"] if lo < low else []
    span += [f"up to {_shown(hi, f32)} m"] if hi > high else []
    shown = _shown(float(common), raw.dtype)
    name = Path(str(path)).name
    nodata_hint = (
        f"an undeclared nodata value: declare it (gdal_edit.py -a_nodata "
        f"{shown} {name}, or nodata= with rasterio)"
    )
    units_hint = (
        "heights in another unit or scale: set the band's unit or scale "
        f"(gdal_edit.py -units ft {name}, or -scale FACTOR; height_units= in the Python API)"
    )
    # One value filling most bad cells is a fill value; many different ones are heights.
    fill = 2 * n_common >= values.size
    raise InputFileError(
        path,
        f"{values.size:,} of {heights.size:,} cells read hold impossible heights "
        f"({' and '.join(span)}; Earth's land surface lies within {low:,.0f} to {high:,.0f} m); "
        f"the commonest is the file's value {shown} ({n_common:,} cells). Most likely it is "
        + (f"{nodata_hint}; else {units_hint}" if fill else f"{units_hint}; else {nodata_hint}"),
    )


def read_dem(path: str | os.PathLike[str], *, height_units: str = "auto") -> Raster:
    """Read a DEM on its native grid.

    Parameters
    ----------
    path : path-like
        GeoTIFF (or any GDAL raster), SRTM ``.hgt`` or a zip holding one.
    height_units : str
        ``"auto"`` (from the CRS / band unit) or the unit of the file's heights
        (``"m"``, ``"ft"``, ``"us-ft"``) to override it.

    Returns
    -------
    Raster
        One float32 band ``height`` in metres, shape ``(1, rows, cols)``,
        ``nodata=nan``, tags ``vertical_datum``, ``height_units_source``,
        ``source``. The grid's CRS is the horizontal part of the file's CRS.

    Raises
    ------
    InputFileError
        If the file is missing, not a raster, has no CRS, holds only nodata, or
        holds heights outside :data:`HEIGHT_RANGE_M` (naming the value and how
        many cells).
    """
    with _open(path) as ds:
        meta = _meta(ds, path, height_units)
        heights = _read_heights(ds, meta, None, path)
    if not np.isfinite(heights).any():
        raise InputFileError(path, "DEM holds only nodata")
    return Raster(heights[np.newaxis], meta.grid, ("height",), float("nan"), meta.tags)


def _needed_window(meta: _DemMeta, grid: GridSpec, path: object) -> Window:
    """Cells of the DEM that cover ``grid`` (plus a margin), or NoOverlapError."""
    dem = meta.grid
    try:
        grid.require_overlap(dem.bounds, dem.crs, str(path))
        b = transform_bounds(grid.bounds, grid.crs, dem.crs)
        w = dem.window(b, clip=True)
    except CRSError as exc:
        raise NoOverlapError(f"{path}: cannot relate the DEM to the grid ({exc})") from exc
    except NoOverlapError as exc:
        raise NoOverlapError(
            f"{path}: does not overlap the requested area {grid.bounds} ({grid.crs.name})"
        ) from exc
    return w.grown(_PAD, (dem.height, dem.width))


def _path_list(
    paths: Sequence[str | os.PathLike[str]] | str | os.PathLike[str], mosaic: str
) -> list[str | os.PathLike[str]]:
    """``paths`` as a non-empty list, after checking ``mosaic``.

    Raises
    ------
    InputFileError
        If no path is given.
    InputError
        If ``mosaic`` is not ``"first"`` or ``"mean"``.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    if not paths:
        raise InputFileError("<none>", "no DEM files given")
    if mosaic not in ("first", "mean"):
        raise InputError(f"mosaic must be 'first' or 'mean', got {mosaic!r}")
    return list(paths)


def _read_window(
    path: str | os.PathLike[str],
    grid: GridSpec,
    height_units: str,
    several: bool,
    skipped: list[tuple[str, TrailblazerError]],
) -> tuple[Raster, _DemMeta] | None:
    """One DEM's heights over the window covering ``grid``, on its native lattice.

    Parameters
    ----------
    path : path-like
        The DEM.
    grid : GridSpec
        Target grid.
    height_units : str
        As in :func:`read_dem`.
    several : bool
        Whether other DEMs are read too: then a DEM missing the grid, or with
        only nodata on it, is appended to ``skipped`` and None returned.
    skipped : list of (str, TrailblazerError)
        Gets the skipped DEMs and why.

    Returns
    -------
    (Raster, _DemMeta) or None
        One float32 band ``height`` in metres, shape ``(1, rows, cols)``, and
        the file's metadata; None when skipped.
    """
    with _open(path) as ds:
        meta = _meta(ds, path, height_units)
        try:
            win = _needed_window(meta, grid, path)
        except NoOverlapError as exc:
            if not several:
                raise
            # One tile of several may miss the area (tiles cover more than a site).
            skipped.append((str(path), exc))
            log.info("%s: does not overlap the grid, skipped", path)
            return None
        heights = _read_heights(ds, meta, win, path)
        if not np.isfinite(heights).any():
            whole = win.height == meta.grid.height and win.width == meta.grid.width
            exc2 = InputFileError(
                path,
                "DEM holds only nodata"
                if whole
                else "DEM holds only nodata within the requested area",
            )
            if not several or whole:
                raise exc2
            skipped.append((str(path), exc2))
            return None
    return Raster(heights[np.newaxis], meta.grid.subgrid(win), ("height",), float("nan")), meta


def _read_pieces(
    paths: Sequence[str | os.PathLike[str]],
    grid: GridSpec,
    height_units: str,
    *,
    skip_missing: bool = False,
) -> tuple[list[tuple[Raster, str]], dict[str, list[str]]]:
    """The windows of the DEMs that cover ``grid``, with their distinct tags.

    Returns
    -------
    pieces : list of (Raster, str)
        Each DEM's window (see :func:`_read_window`) and its path, in ``paths`` order.
    distinct : dict of str to list of str
        For the tags ``vertical_datum``, ``height_units_source``, ``surface_kind``
        and ``surface_kinds``: their distinct values over the DEMs read, in order
        of appearance.

    Raises
    ------
    NoOverlapError
        When no DEM has data on the grid (naming each one and why), unless
        ``skip_missing`` (then ``pieces`` is empty).
    """
    pieces: list[tuple[Raster, str]] = []
    distinct: dict[str, list[str]] = {k: [] for k in _MERGED_TAGS}
    several = len(paths) > 1 or skip_missing
    skipped: list[tuple[str, TrailblazerError]] = []
    for path in paths:
        got = _read_window(path, grid, height_units, several, skipped)
        if got is None:
            continue
        piece, meta = got
        pieces.append((piece, str(path)))
        for key, lst in distinct.items():
            if meta.tags[key] not in lst:
                lst.append(meta.tags[key])
    if not pieces and not skip_missing:
        # Every DEM missed the area (or held no data on it): say so for each of them.
        raise NoOverlapError("; ".join(str(e) for _, e in skipped))
    return pieces, distinct


def _mosaic_on_grid(
    pieces: list[tuple[Raster, str]],
    grid: GridSpec,
    resampling: str,
    mosaic: str,
    several: bool,
    tolerance: float = GDAL_TOLERANCE,
) -> np.ndarray:
    """Reproject DEM windows onto ``grid`` group by group and mosaic them.

    Parameters
    ----------
    pieces : list of (Raster, str)
        DEM windows and their paths (from :func:`_read_pieces`).
    grid : GridSpec
        Target grid, shape ``(rows, cols)``.
    resampling : str
        Resampling kernel.
    mosaic : {"first", "mean"}
        Overlap rule (see :func:`read_dems_on_grid`).
    several : bool
        Whether several DEMs were given: a group with no data on the grid is
        then skipped rather than an error.
    tolerance : float
        Error of GDAL's approximate coordinate transformation, source cells
        (:func:`~trailblazer.warp.reproject_raster`).

    Returns
    -------
    ndarray of float32, shape (rows, cols)
        Heights in metres, NaN where no DEM has data.
    """
    total = np.full(grid.shape, np.nan, dtype=np.float32)
    count = np.zeros(grid.shape, dtype=np.uint16) if mosaic == "mean" else None
    for group in _aligned_groups(pieces):
        # Pixel-aligned DEMs (tiles of one product) are joined on their own grid first, so
        # the resampling kernel sees both sides of a tile boundary: no seam.
        src, names = _merge_native(group, mosaic)
        on_grid = reproject_raster(src, grid, resampling, tolerance=tolerance).data[0]
        ok = np.isfinite(on_grid)
        if not ok.any():
            if several:
                log.info("%s: no data within the requested area, skipped", names)
                continue
            raise InputFileError(names[0], "DEM holds only nodata within the requested area")
        if count is None:
            fill = ok & np.isnan(total)
            total[fill] = on_grid[fill]
        else:
            total[ok] = np.where(np.isnan(total[ok]), 0.0, total[ok]) + on_grid[ok]
            count[ok] += 1
        log.debug("%s: %d cells on the grid", names, int(ok.sum()))
    if count is not None:
        has = count > 0
        total[has] /= count[has]
    return total


def read_dems_on_grid(
    paths: Sequence[str | os.PathLike[str]] | str | os.PathLike[str],
    grid: GridSpec,
    resampling: str = "bilinear",
    *,
    mosaic: Literal["first", "mean"] = "first",
    height_units: str = "auto",
    tolerance: float = GDAL_TOLERANCE,
    skip_missing: bool = False,
) -> Raster:
    """Read one or more DEMs, reproject them onto ``grid`` and mosaic them.

    Each DEM is read only over the window that covers the grid (plus a margin
    of a few cells for the resampling kernel). DEMs on one pixel lattice (same
    CRS and cell size, offsets a whole number of cells: tiles of one product
    such as SRTM) are first joined on that lattice and reprojected together, so
    the kernel sees both sides of a tile boundary and there is no seam
    (reprojecting SRTM tiles one by one differs by up to 8.6 m along lat 50 on
    the North Bayreuth grid). DEMs on different lattices are reprojected one by
    one with :func:`trailblazer.warp.reproject_raster` and mosaicked on
    ``grid``; near the edge of such a DEM the bilinear kernel only sees its own
    cells.

    Parameters
    ----------
    paths : path-like or sequence of path-like
        DEM files (see :func:`read_dem` for formats).
    grid : GridSpec
        Target grid, shape ``(rows, cols)``.
    resampling : str
        Resampling kernel (``"bilinear"``; ``"average"`` when the grid is much
        coarser than the DEMs).
    mosaic : {"first", "mean"}
        Where DEMs overlap: ``"first"`` keeps the first DEM holding a valid
        height in a cell — list the preferred source first. DEMs on one pixel
        lattice (tiles of one product) are joined on it first, in ``paths``
        order, and such groups are then taken in the order of their first DEM.
        ``"mean"`` averages all valid heights.
    height_units : str
        As in :func:`read_dem`, applied to every file.
    tolerance : float
        Largest error, in source cells, of GDAL's approximate coordinate
        transformation (:func:`~trailblazer.warp.reproject_raster`). At GDAL's
        default 0.125 a cell's height depends on the extent of ``grid`` (the
        approximation interpolates along each output row; measured: up to 0.57 m
        between SRTM read onto a whole grid and onto its blocks); ``0`` transforms
        every cell exactly, so a cell's height is the same on any window of a grid.
    skip_missing : bool
        Return NaN heights, rather than raise, when no DEM has data on ``grid``
        (one block of a larger grid that every DEM misses).

    Returns
    -------
    Raster
        One float32 band ``height`` in metres on ``grid``, NaN where no DEM has
        data. ``vertical_datum`` is the common datum of the inputs, or the
        distinct datums joined by ``";"`` when they differ (a warning is logged);
        ``surface_kind`` likewise (``"DTM"``, ``"DSM"``, ``"unknown"``), with each
        file's kind and its hint in ``surface_kinds``.

    Raises
    ------
    NoOverlapError
        Naming the file, when a DEM does not overlap the grid (with several DEMs:
        when none does; those that miss are skipped and logged).
    InputFileError
        Naming the file, when a DEM is unreadable, not a raster, has no CRS,
        holds only nodata (in the whole file or within the grid), or holds heights
        outside :data:`HEIGHT_RANGE_M` in the window read.
    """
    plist = _path_list(paths, mosaic)
    pieces, distinct = _read_pieces(plist, grid, height_units, skip_missing=skip_missing)
    several = len(plist) > 1 or skip_missing
    total = _mosaic_on_grid(pieces, grid, resampling, mosaic, several, tolerance)
    datums = distinct["vertical_datum"]
    if len(datums) > 1:
        log.warning("DEMs have different vertical datums %s; heights are not corrected", datums)
    tags = {k: (_SEPARATORS.get(k, ";")).join(v) for k, v in distinct.items()}
    tags["source"] = ";".join(Path(str(p)).name for p in plist)
    return Raster(total[np.newaxis], grid, ("height",), math.nan, tags)


def dem_tags_on_grid(
    paths: Sequence[str | os.PathLike[str]] | str | os.PathLike[str],
    grid: GridSpec,
    *,
    height_units: str = "auto",
) -> dict[str, str]:
    """The tags :func:`read_dems_on_grid` gives ``grid``, from the DEMs' headers alone.

    For a grid read block by block: the tags of the whole grid are known before any
    block is read. A DEM counts when its extent overlaps ``grid`` (one that overlaps
    but holds only nodata there is counted too, where :func:`read_dems_on_grid` leaves
    it out).

    Parameters
    ----------
    paths : path-like or sequence of path-like
    grid : GridSpec
        The whole target grid.
    height_units : str
        As in :func:`read_dem`.

    Returns
    -------
    dict of str to str
        ``vertical_datum``, ``height_units_source``, ``surface_kind``,
        ``surface_kinds`` and ``source``.

    Raises
    ------
    NoOverlapError
        When no DEM overlaps ``grid`` (naming each one).
    InputFileError
        Naming the file, when a DEM is unreadable, not a raster or has no CRS.
    """
    plist = _path_list(paths, "first")
    distinct: dict[str, list[str]] = {k: [] for k in _MERGED_TAGS}
    missed: list[str] = []
    for path in plist:
        with _open(path) as ds:
            meta = _meta(ds, path, height_units)
        try:
            _needed_window(meta, grid, path)
        except NoOverlapError as exc:
            missed.append(str(exc))
            continue
        for key, lst in distinct.items():
            if meta.tags[key] not in lst:
                lst.append(meta.tags[key])
    if not distinct["vertical_datum"]:  # every DEM missed the grid
        raise NoOverlapError("; ".join(missed))
    tags = {k: (_SEPARATORS.get(k, ";")).join(v) for k, v in distinct.items()}
    tags["source"] = ";".join(Path(str(p)).name for p in plist)
    return tags


def dem_upsampling(
    paths: Sequence[str | os.PathLike[str]] | str | os.PathLike[str], grid: GridSpec
) -> float:
    """Cells of ``grid`` per DEM pixel, the smallest over the DEMs overlapping it and both axes.

    Below 1 the grid is coarser than a DEM, and GDAL's warper widens its bilinear kernel
    by a factor it computes for each region it warps (from the region's extent), so a
    block of the grid gets other heights than the whole grid (measured: up to 3.2 m on
    the demo site at 60 m); at 1 or more the kernel is fixed and the heights do not
    depend on the region.

    Parameters
    ----------
    paths : path-like or sequence of path-like
    grid : GridSpec
        The whole target grid.

    Returns
    -------
    float
        The ratio (``inf`` when no DEM overlaps the grid). The grid's box in each DEM's
        CRS is taken, which overstates a rotated footprint: the ratio errs low.

    Raises
    ------
    InputFileError
        Naming the file, when a DEM is unreadable, not a raster or has no CRS.
    """
    smallest = math.inf
    for path in _path_list(paths, "first"):
        with _open(path) as ds:
            meta = _meta(ds, path, "auto")
        try:
            x0, y0, x1, y1 = transform_bounds(grid.bounds, grid.crs, meta.grid.crs)
        except CRSError:
            continue
        if not meta.grid.overlaps((x0, y0, x1, y1)):
            continue
        rx, ry = (abs(v) for v in meta.grid.res)
        smallest = min(smallest, grid.width * rx / (x1 - x0), grid.height * ry / (y1 - y0))
    return smallest


def dem_reach_cells(
    paths: Sequence[str | os.PathLike[str]] | str | os.PathLike[str], grid: GridSpec
) -> int:
    """How far, in cells of ``grid``, the DEMs' source pixels reach a cell's height.

    A block of ``grid`` read with :func:`read_dems_on_grid` on its window grown by this
    many cells sees every DEM that contributes to its cells, with the source pixels
    around them, so its heights equal those of the whole grid (read with the same
    ``tolerance``). A bilinear (or averaging) kernel weighs source pixels up to one
    source pixel from a cell's centre; a DEM is read when it overlaps the window, and
    tiles of one product are joined first: two source pixels, plus one cell, cover it.

    Parameters
    ----------
    paths : path-like or sequence of path-like
    grid : GridSpec
        The whole target grid (projected).

    Returns
    -------
    int
        ``ceil(2 * largest source pixel / cell) + 1``, metres over metres.

    Raises
    ------
    InputFileError
        Naming the file, when a DEM is unreadable, not a raster or has no CRS.
    """
    cell = min(abs(v) for v in grid.cell_size_m)
    largest = 0.0
    for path in _path_list(paths, "first"):
        with _open(path) as ds:
            meta = _meta(ds, path, "auto")
        rx, ry = (abs(v) for v in meta.grid.res)
        if meta.grid.crs.is_geographic:
            px = max(rx, ry) * _M_PER_DEGREE_MAX
        else:
            px = max(rx, ry) * metres_per_unit(meta.grid.crs)
        largest = max(largest, px)
    return int(math.ceil(2.0 * largest / cell)) + 1


def _offset_in(ref: GridSpec, other: GridSpec) -> tuple[int, int] | None:
    """Integer ``(row, col)`` of ``other``'s first cell in ``ref``, when the grids align."""
    if ref.crs != other.crs:
        return None
    a, b = ref.transform, other.transform
    if not all(
        math.isclose(u, v, rel_tol=1e-9, abs_tol=1e-12)
        for u, v in ((a.a, b.a), (a.b, b.b), (a.d, b.d), (a.e, b.e))
    ):
        return None
    r, c = ref.fractional_rowcol([b.c], [b.f])
    ri, ci = round(float(r[0])), round(float(c[0]))
    if abs(r[0] - ri) > 1e-4 or abs(c[0] - ci) > 1e-4:
        return None
    return ri, ci


def _aligned_groups(pieces: list[tuple[Raster, str]]) -> list[list[tuple[Raster, str]]]:
    """Split DEM windows into groups sharing one pixel lattice (order kept within groups)."""
    groups: list[list[tuple[Raster, str]]] = []
    for piece in pieces:
        for g in groups:
            if _offset_in(g[0][0].grid, piece[0].grid) is not None:
                g.append(piece)
                break
        else:
            groups.append([piece])
    return groups


def _merge_native(group: list[tuple[Raster, str]], mosaic: str) -> tuple[Raster, list[str]]:
    """Paste pixel-aligned DEM windows into one raster on their common lattice."""
    names = [n for _, n in group]
    if len(group) == 1:
        return group[0][0], names
    ref = group[0][0].grid
    offs = [_offset_in(ref, r.grid) for r, _ in group]
    r0 = min(o[0] for o in offs if o is not None)
    c0 = min(o[1] for o in offs if o is not None)
    r1 = max(o[0] + r.shape[0] for o, (r, _) in zip(offs, group, strict=True) if o is not None)
    c1 = max(o[1] + r.shape[1] for o, (r, _) in zip(offs, group, strict=True) if o is not None)
    out = np.full((r1 - r0, c1 - c0), np.nan, dtype=np.float32)
    cnt = np.zeros(out.shape, dtype=np.uint16)
    for o, (r, _) in zip(offs, group, strict=True):
        assert o is not None
        sl = (slice(o[0] - r0, o[0] - r0 + r.shape[0]), slice(o[1] - c0, o[1] - c0 + r.shape[1]))
        h = r.data[0]
        ok = np.isfinite(h)
        dst = out[sl]
        if mosaic == "first":
            take = ok & np.isnan(dst)
            dst[take] = h[take]
        else:
            dst[ok] = np.where(np.isnan(dst[ok]), 0.0, dst[ok]) + h[ok]
            cnt[sl][ok] += 1
    if mosaic == "mean":
        has = cnt > 0
        out[has] /= cnt[has]
    grid = ref.subgrid(Window(r0, c0, r1 - r0, c1 - c0))
    return Raster(out[np.newaxis], grid, ("height",), float("nan")), names
