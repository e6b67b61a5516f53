"""Reading LiDAR point clouds (LAS/LAZ) in chunks, in metres, on a grid's CRS.

Files are read with laspy (LAZ through lazrs) one chunk at a time, so any
number of tiles of any size can be streamed into per-cell accumulators
(:mod:`trailblazer.features.binning`).

Coordinate reference systems
----------------------------
The CRS comes from the file header (a WKT VLR or GeoTIFF keys, via laspy's
``LasHeader.parse_crs``). A compound CRS gives the horizontal and the vertical
part. A ``crs`` argument (the CLI's ``--lidar-crs``) overrides the header or
supplies a CRS when the file has none; a file with neither is an error.

GeoTIFF keys name a projected CRS by its EPSG code (``ProjectedCSTypeGeoKey``)
and, separately, the unit of x/y (``ProjLinearUnitsGeoKey``). laspy reads only
the code; when the unit key names another unit than the code's CRS (US survey
feet for a State Plane CRS in metres, a common exporter habit), the points are
read in the CRS with that unit (the same projection and datum, axes in the
key's unit: for State Plane in US feet this is exactly the EPSG "(ftUS)" CRS),
and the change is logged. When the header's extent lies in the CRS's area of
use only with the code's own unit, the keys contradict each other and a
:class:`~trailblazer.errors.CRSError` asks for ``--lidar-crs``.

Units
-----
x/y are reprojected to the grid's CRS with :func:`trailblazer.grid.transform_points`
(which honours the horizontal units of the source CRS, e.g. international feet).
Heights are converted to metres with the vertical unit, taken, in this order,
from the vertical part of a compound CRS, from the GeoTIFF keys
``VerticalCSTypeGeoKey`` / ``VerticalUnitsGeoKey``, or, when neither is given,
**assumed equal to the horizontal unit** (metres for a geographic CRS). The
assumption is logged and recorded in :attr:`LidarInfo.vertical_unit_assumed`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from pyproj import CRS
from pyproj._crs import Datum, Ellipsoid  # public as pyproj.crs.Datum; typed here
from pyproj.exceptions import CRSError as _PyprojCRSError

from trailblazer.errors import CRSError, InputFileError, TrailblazerError
from trailblazer.grid import Bounds, parse_crs, transform_bounds, transform_points

__all__ = ["LidarInfo", "PointChunk", "lidar_info", "iter_lidar_points", "lidar_bounds"]

logger = logging.getLogger(__name__)

#: LAS classification code of ground points (ASPRS).
GROUND_CLASS = 2

_PROJECTED_CS_KEY = 3072
_PROJ_LINEAR_UNITS_KEY = 3076
_VERTICAL_CS_KEY = 4096
_VERTICAL_UNITS_KEY = 4099
_USER_DEFINED = 32767
#: GeoTIFF 1.0 ``VertCS_<name>_ellipsoid`` codes 5001-5099 are EPSG ellipsoid codes - 2000.
_GEOTIFF_ELLIPSOID_VERTCS = range(5001, 5100)
#: What pyproj raises for an EPSG code it does not know (or of another kind).
_PYPROJ_LOOKUP_ERRORS = (_PyprojCRSError, ValueError, TypeError)
#: Largest LAS scale factor and offset a survey may use (a step of 1000 km; 1e15 units).
_MAX_SCALE = 1e6
_MAX_OFFSET = 1e15
#: Rounding allowed, relative to the coordinates, beyond a header extent's scale step.
_EXTENT_REL_EPS = 1e-9
#: What to do about a damaged header extent (the end of its errors).
_HEADER_DAMAGED = (
    "The header is damaged: export the file again, or recompute its extent (e.g. "
    "lasinfo -repair_bb, or PDAL: pdal translate in.las out.las)"
)
#: VLR record id of the LASzip (LAZ) description.
_LASZIP_RECORD_ID = 22204
#: Slack around a CRS's area of use, degrees, when checking a header extent against it.
_AREA_MARGIN_DEG = 1.0

# Errors laspy/lazrs raise on broken files (lazrs.LazrsError is a RuntimeError).
_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    RuntimeError,
    EOFError,
    struct.error,
)

#: What reading a LAZ chunk table may raise besides (lazrs's errors are RuntimeErrors).
_CHUNK_TABLE_ERRORS: tuple[type[BaseException], ...] = (*_READ_ERRORS, AttributeError, TypeError)


def _laspy_errors() -> tuple[type[BaseException], ...]:
    import laspy

    return (laspy.errors.LaspyException, *_READ_ERRORS)


@dataclass(frozen=True)
class LidarInfo:
    """What the header of one LAS/LAZ file says.

    Attributes
    ----------
    path : Path
    crs : pyproj.CRS
        Horizontal CRS of the x/y coordinates.
    point_count : int
    bounds : (minx, miny, maxx, maxy)
        Header extent in ``crs`` units.
    horizontal_unit_m : float or None
        Metres per horizontal unit (None for a geographic CRS, in degrees).
    vertical_unit_m : float
        Metres per unit of z.
    vertical_unit_assumed : bool
        True when no vertical unit was given and the horizontal one was assumed.
    vertical_datum : str or None
        Name of the vertical datum/CRS, when the file (or ``crs``) names one.
    z_range_m : (float, float)
        Header z minimum and maximum, in metres.
    point_format : int
    version : str
    has_ground_class : bool or None
        Whether any point is classified ground (class 2); None unless ``scan``.
    intensity_range : (float, float) or None
        Minimum and maximum intensity; None unless ``scan`` (LAS headers do not
        store it).
    """

    path: Path
    crs: CRS
    point_count: int
    bounds: Bounds
    horizontal_unit_m: float | None
    vertical_unit_m: float
    vertical_unit_assumed: bool
    vertical_datum: str | None
    z_range_m: tuple[float, float]
    point_format: int
    version: str
    has_ground_class: bool | None = None
    intensity_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class PointChunk:
    """A block of points reprojected to a grid's CRS.

    Attributes
    ----------
    x, y : ndarray of float64, shape (n,)
        Coordinates in the grid CRS.
    z : ndarray of float64, shape (n,)
        Heights in metres (in the file's vertical datum).
    intensity : ndarray of float32, shape (n,)
        Raw sensor intensity.
    classification : ndarray of uint8, shape (n,)
        ASPRS class codes (2 = ground).
    source : int
        Index of the file in the ``paths`` given to :func:`iter_lidar_points`.
    vertical_datum : str or None
        Vertical datum of ``z`` when known.
    intensity_max_read : float or None
        Largest intensity of all points read for this chunk, including those
        dropped by a ``bounds`` filter (for the survey's intensity range).
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    intensity: np.ndarray
    classification: np.ndarray
    source: int = 0
    vertical_datum: str | None = None
    intensity_max_read: float | None = None

    def __len__(self) -> int:
        return int(self.x.shape[0])


@lru_cache(maxsize=1)
def _linear_units() -> dict[int, tuple[str, float]]:
    """EPSG linear units as ``{code: (name, metres per unit)}``."""
    from pyproj.database import get_units_map

    out: dict[int, tuple[str, float]] = {}
    for unit in get_units_map(auth_name="EPSG", category="linear").values():
        try:
            out[int(unit.code)] = (str(unit.name), float(unit.conv_factor))
        except (TypeError, ValueError):
            continue
    return out


@lru_cache(maxsize=1)
def _linear_units_by_code() -> dict[int, float]:
    return {code: factor for code, (_, factor) in _linear_units().items()}


def _geokeys(header: Any) -> dict[int, int]:
    """Short GeoTIFF keys stored in place (tiff_tag_location 0) as ``{id: value}``."""
    try:
        vlrs = header.vlrs.get("GeoKeyDirectoryVlr")
    except (AttributeError, KeyError):
        return {}
    if not vlrs:
        return {}
    return {
        int(k.id): int(k.value_offset)
        for k in vlrs[0].geo_keys
        if int(k.tiff_tag_location) == 0 and int(k.id) != 0
    }


def _split_crs(crs: CRS) -> tuple[CRS, CRS | None]:
    """``(horizontal, vertical or None)`` parts of a CRS."""
    if crs.is_compound:
        subs = crs.sub_crs_list
        horiz = next((s for s in subs if s.is_projected or s.is_geographic), subs[0])
        vert = next((s for s in subs if s.is_vertical), None)
        return horiz, vert
    if crs.is_vertical:
        raise CRSError(f"{crs.name!r} is a vertical CRS only: a horizontal CRS is needed")
    return crs, None


def _unit_factor(crs: CRS) -> float:
    return float(crs.axis_info[0].unit_conversion_factor) if crs.axis_info else 1.0


def _check_truncated(path: Path, header: Any) -> None:
    """Raise InputFileError when the file's size disagrees with its header's point count.

    A file shorter than its header says is truncated; an uncompressed file holding more
    points than its header counts (:func:`_check_las_length`), or a LAZ file whose chunk
    table does (:func:`_check_laz_chunks`), would be read short without a word.
    """
    size = path.stat().st_size
    offset = int(header.offset_to_point_data)
    compressed = header.point_format.id >= 128 or any(
        getattr(v, "record_id", None) == _LASZIP_RECORD_ID for v in header.vlrs
    )
    if not compressed:
        _check_las_length(path, header, size)
        return
    # LAZ: the first 8 bytes of the point data give the offset of the chunk table,
    # which lazrs writes at the end of the file.
    with open(path, "rb") as fh:
        fh.seek(offset)
        raw = fh.read(8)
    if len(raw) < 8:
        raise InputFileError(path, "file is truncated (no point data)")
    (table_offset,) = struct.unpack("<q", raw)
    if table_offset > 0 and table_offset >= size:
        raise InputFileError(
            path, f"file is truncated ({size} bytes, its chunk table starts at {table_offset})"
        )
    if table_offset > 0:
        _check_laz_chunks(path, header)


def _check_las_length(path: Path, header: Any, size: int) -> None:
    """Raise InputFileError unless an uncompressed file's points fill its point data.

    The point data runs from ``offset_to_point_data`` to the first EVLR (or the
    internal waveform data packets of LAS 1.3) when the header declares one, else to
    the end of the file; what is left after the header's count of records must be shorter than one
    record, or the header counts fewer points than the file holds.
    """
    offset = int(header.offset_to_point_data)
    record = int(header.point_format.size)
    count = int(header.point_count)
    need = offset + count * record
    if size < need:
        raise InputFileError(path, f"file is truncated ({size} bytes, header needs {need})")
    end, what = size, "the end of the file"
    starts = []
    if getattr(header.global_encoding, "waveform_data_packets_internal", False):
        wave = int(getattr(header, "start_of_waveform_data_packet_record", 0) or 0)
        starts.append((wave, "waveform data packets"))
    if int(getattr(header, "number_of_evlrs", 0) or 0) > 0:
        starts.append((int(getattr(header, "start_of_first_evlr", 0) or 0), "first EVLR"))
    for start, name in starts:
        if offset < start < end:
            end, what = start, f"the {name} at byte {start}"
    held = (end - offset) // record
    if end < need or end - need >= record:
        raise _count_disagrees(path, count, f"{size} bytes hold {held} point records up to {what}")


def _check_laz_chunks(path: Path, header: Any) -> None:
    """Raise InputFileError when a LAZ file's chunk table and its header's point count disagree.

    The chunk table (read, not the points) gives each chunk's point count when chunks
    vary in size; with fixed-size chunks (the usual case) only the number of chunks is
    known, so a count that falls short within the last chunk cannot be told without
    decompressing it and is not checked. A table that cannot be read is left to the
    decompressor.
    """
    import lazrs

    vlr = next(v for v in header.vlrs if getattr(v, "record_id", None) == _LASZIP_RECORD_ID)
    count = int(header.point_count)
    try:
        laz_vlr = lazrs.LazVlr(vlr.record_data)
        with open(path, "rb") as fh:
            fh.seek(int(header.offset_to_point_data))
            table = lazrs.read_chunk_table(fh, laz_vlr)
        chunk_size = int(laz_vlr.chunk_size())
        variable = bool(laz_vlr.uses_variable_size_chunks())
    except _CHUNK_TABLE_ERRORS as exc:
        logger.debug("%s: LAZ chunk table not read (%s); point count not checked", path, exc)
        return
    if not table:
        return
    counts = np.asarray([int(c[0]) for c in table], dtype=np.int64)
    if variable:
        total = int(counts.sum())
        if total != count:
            raise _count_disagrees(path, count, f"its LAZ chunk table holds {total} points")
    elif not (len(counts) - 1) * chunk_size < count <= len(counts) * chunk_size:
        lo, hi = (len(counts) - 1) * chunk_size + 1, len(counts) * chunk_size
        raise _count_disagrees(
            path,
            count,
            f"its LAZ chunk table holds {len(counts)} chunks of {chunk_size} points "
            f"({lo} to {hi} points)",
        )


def _count_disagrees(path: Path, count: int, found: str) -> InputFileError:
    """The error of a header point count that the file's own size or chunk table contradicts."""
    return InputFileError(
        path,
        f"the LAS header's point count ({count}) and the file disagree: {found}. The file "
        f"is damaged or was written by a broken tool; export it again",
    )


def _read_header(p: Path) -> Any:
    """The laspy header of a LAS/LAZ file, after checking the file is complete.

    Raises
    ------
    InputFileError
        Missing, truncated or not a LAS/LAZ file.
    """
    import laspy

    if p.is_dir():
        raise InputFileError(p, "is a folder: give its LAS/LAZ files (e.g. folder/*.laz)")
    if not p.is_file():
        raise InputFileError(p, "LiDAR file does not exist")
    try:
        with laspy.open(p) as reader:
            header = reader.header
    except _laspy_errors() as exc:
        raise InputFileError(p, f"not a readable LAS/LAZ file ({exc})") from exc
    _check_truncated(p, header)
    _check_header_numbers(p, header)
    return header


def _check_header_numbers(path: Path, header: Any) -> None:
    """Raise InputFileError for header scales, offsets or extents no survey writes.

    A scale that is not finite, zero or above ``_MAX_SCALE`` (a coordinate step
    of 1000 km), an offset not finite or beyond ``_MAX_OFFSET``, or an extent
    that is not finite or inverted, come from a damaged header; read on, they
    would give infinite coordinates or heights, or skip the file silently.
    """
    scales = np.asarray(header.scales, dtype=np.float64)
    offsets = np.asarray(header.offsets, dtype=np.float64)
    bad_scale = ~np.isfinite(scales) | (scales == 0) | (np.abs(scales) > _MAX_SCALE)
    bad_offset = ~np.isfinite(offsets) | (np.abs(offsets) > _MAX_OFFSET)
    what = None
    if bad_scale.any() or bad_offset.any():
        what = f"scale factors {scales.tolist()} and offsets {offsets.tolist()}"
    elif int(header.point_count) > 0:
        mins = np.asarray(header.mins, dtype=np.float64)
        maxs = np.asarray(header.maxs, dtype=np.float64)
        if not (np.isfinite(mins).all() and np.isfinite(maxs).all() and (mins <= maxs).all()):
            what = f"extent (min {mins.tolist()}, max {maxs.tolist()})"
        else:
            _check_storable_extent(path, mins, maxs, scales, offsets)
    if what is not None:
        raise InputFileError(
            path,
            f"the LAS header's {what} are not usable numbers: the header is damaged; "
            f"export the file again (or repair its header, e.g. with lasinfo -repair_bb)",
        )


def _extent_tolerance(scales: np.ndarray, *bounds: np.ndarray) -> np.ndarray:
    """How far a point may lie outside a header extent: one scale step, plus rounding."""
    size = np.max(np.abs(np.stack(bounds)), axis=0)
    tol: np.ndarray = np.abs(scales) + _EXTENT_REL_EPS * np.maximum(size, 1.0)
    return tol


def _check_storable_extent(
    path: Path, mins: np.ndarray, maxs: np.ndarray, scales: np.ndarray, offsets: np.ndarray
) -> None:
    """Raise InputFileError for a header extent no stored point can reach.

    LAS points are 32-bit integers times the scale plus the offset: an extent beyond
    ``offset ± 2**31 * scale`` (an absurd ``1e12``, say) is damage, which would
    otherwise surface later as a misleading CRS error.
    """
    reach = np.abs(scales) * 2.0**31
    tol = _extent_tolerance(scales, mins, maxs, offsets)
    bad = (mins < offsets - reach - tol) | (maxs > offsets + reach + tol)
    if bad.any():
        raise InputFileError(
            path,
            f"the LAS header's extent (min {mins.tolist()}, max {maxs.tolist()}) lies outside "
            f"what its points can hold (scale factors {scales.tolist()}, offsets "
            f"{offsets.tolist()}: {(offsets - reach).tolist()} to {(offsets + reach).tolist()}). "
            f"{_HEADER_DAMAGED}",
        )


@dataclass
class _ExtentCheck:
    """The points' x/y extent as they are read, checked against the header's.

    A header extent that does not hold the points makes the site's grid (chosen from
    the headers) crop them silently: a point beyond it by more than one scale step
    (plus rounding) is refused.

    Attributes
    ----------
    path : Path
    header_min, header_max : ndarray of float64, shape (2,)
        The header's x/y minimum and maximum.
    tol : ndarray of float64, shape (2,)
        Allowed excess per axis (:func:`_extent_tolerance`).
    lo, hi : ndarray of float64, shape (2,)
        The x/y extent of the points read so far.
    read : int
        Points read so far.
    """

    path: Path
    header_min: np.ndarray
    header_max: np.ndarray
    tol: np.ndarray
    lo: np.ndarray = field(default_factory=lambda: np.full(2, np.inf))
    hi: np.ndarray = field(default_factory=lambda: np.full(2, -np.inf))
    read: int = 0

    @classmethod
    def of(cls, path: Path, header: Any) -> _ExtentCheck:
        """The check of one file's points against its (laspy) header."""
        mins = np.asarray(header.mins, dtype=np.float64)[:2]
        maxs = np.asarray(header.maxs, dtype=np.float64)[:2]
        scales = np.asarray(header.scales, dtype=np.float64)[:2]
        return cls(path, mins, maxs, _extent_tolerance(scales, mins, maxs))

    def add(self, x: np.ndarray, y: np.ndarray, total: int) -> None:
        """Add a chunk's x/y (the file's CRS and units) of a file of ``total`` points.

        Raises
        ------
        InputFileError
            Naming both extents, when a point lies outside the header's.
        """
        if x.size == 0:
            return
        self.lo = np.minimum(self.lo, [x.min(), y.min()])
        self.hi = np.maximum(self.hi, [x.max(), y.max()])
        self.read += int(x.size)
        if np.all(self.lo >= self.header_min - self.tol) and np.all(
            self.hi <= self.header_max + self.tol
        ):
            return
        of = f"all {self.read}" if self.read >= total else f"the first {self.read} of {total}"
        raise InputFileError(
            self.path,
            f"the points lie outside the LAS header's extent: the header gives "
            f"{_xy_extent(self.header_min, self.header_max)}, but {of} points reach "
            f"{_xy_extent(self.lo, self.hi)}; read on, the points "
            f"outside would be cut off. {_HEADER_DAMAGED}",
        )


def _xy_extent(lo: np.ndarray, hi: np.ndarray) -> str:
    """``x A to B, y C to D`` for messages (12 significant digits: no float noise)."""
    return f"x {lo[0]:.12g} to {hi[0]:.12g}, y {lo[1]:.12g} to {hi[1]:.12g}"


def _file_crs(header: Any, crs: Any, p: Path) -> CRS:
    """The CRS of the points: ``crs`` when given, else the header's.

    A header CRS that ``crs`` overrides is logged (at debug level when both agree).

    Raises
    ------
    CRSError
        The file has no CRS and none is given, the CRS is unknown, or the
        header's GeoTIFF keys contradict each other (see the module notes).
    """
    if crs is not None:
        full = parse_crs(crs, what=f"{p}: --lidar-crs")
        _log_override(_header_crs(header, p, strict=False), full, p)
        return full
    file_crs = _header_crs(header, p)
    if file_crs is None:
        raise CRSError(f"{p}: LiDAR file has no CRS; pass --lidar-crs")
    return file_crs


def _log_override(file_crs: CRS | None, given: CRS, p: Path) -> None:
    """Say how ``--lidar-crs`` relates to the header's CRS (nothing to say when equal)."""
    if file_crs is None:
        return
    if _same_crs(file_crs, given):
        logger.debug("%s: --lidar-crs matches the header's CRS %r", p, file_crs.name)
        return
    horiz, vert = _split_crs(given) if given.is_compound else (given, None)
    if vert is not None and _same_crs(file_crs, horiz):
        logger.info(
            "%s: --lidar-crs adds the vertical CRS %r to the header's CRS %r",
            p,
            vert.name,
            file_crs.name,
        )
    elif file_crs.name == given.name:
        logger.info(
            "%s: --lidar-crs and the header both name the CRS %r but define it differently; "
            "using the --lidar-crs definition",
            p,
            given.name,
        )
    else:
        logger.warning(
            "%s: the header's CRS %r overridden by --lidar-crs %r (check that the header is "
            "wrong: points placed in the wrong CRS land far from the site)",
            p,
            file_crs.name,
            given.name,
        )


def _same_crs(a: CRS, b: CRS) -> bool:
    """Whether two CRSs place x/y alike: equal up to names and axis order.

    Points are read with ``always_xy`` (easting first), so a WKT without AXIS
    (east, north) and the EPSG definition (north, east, as for Gauss-Krüger
    zones) are the same CRS here.
    """
    try:
        return a.equals(b, ignore_axis_order=True) or _east_first(a).equals(
            _east_first(b), ignore_axis_order=True
        )
    except _PYPROJ_LOOKUP_ERRORS:
        return False


def _east_first(crs: CRS) -> CRS:
    """``crs`` with a (north, east) coordinate system swapped to (east, north)."""
    pj = crs.to_json_dict()
    cs = pj.get("coordinate_system")
    if not isinstance(cs, dict):
        return crs
    axes = cs.get("axis", [])
    if len(axes) != 2 or [a.get("direction") for a in axes] != ["north", "east"]:
        return crs
    pj["coordinate_system"] = dict(cs, axis=[axes[1], axes[0]])
    return CRS.from_json_dict(pj)


def _vertical_key_name(code: int, p: Path) -> tuple[str | None, float | None]:
    """Name and metres per unit of a ``VerticalCSTypeGeoKey`` value (None: not given).

    The value is an EPSG vertical CRS (``5703`` NAVD88 height), an EPSG vertical
    datum as GeoTIFF 1.0 allowed (``5103`` North American Vertical Datum 1988,
    unit from ``VerticalUnitsGeoKey``), or a GeoTIFF 1.0 ellipsoid code
    (``5030`` WGS 84 ellipsoid: ellipsoidal heights).
    """
    found: CRS | None = None
    with contextlib.suppress(*_PYPROJ_LOOKUP_ERRORS):
        found = CRS.from_epsg(code)
    if found is not None and found.is_vertical:
        return found.name, _unit_factor(found)
    datum: Datum | None = None
    with contextlib.suppress(*_PYPROJ_LOOKUP_ERRORS):
        datum = Datum.from_epsg(code)
    if datum is not None and "vertical" in datum.type_name.lower():
        return datum.name, None
    if code in _GEOTIFF_ELLIPSOID_VERTCS:
        ellipsoid: Ellipsoid | None = None
        with contextlib.suppress(*_PYPROJ_LOOKUP_ERRORS):
            ellipsoid = Ellipsoid.from_epsg(code + 2000)
        if ellipsoid is not None:
            return f"ellipsoidal height ({ellipsoid.name})", None
    what = f"EPSG:{code} is a {found.type_name}" if found is not None else "not an EPSG code"
    logger.warning(
        "%s: VerticalCSTypeGeoKey %d names no vertical CRS or datum (%s); the vertical "
        "datum is unknown. Give it with a compound --lidar-crs such as EPSG:<horizontal>+5703",
        p,
        code,
        what,
    )
    return None, None


def _vertical_unit(vert: CRS | None, header: Any, p: Path) -> tuple[float | None, str | None]:
    """Metres per z unit and the vertical datum's name, from the CRS or the GeoTIFF keys.

    Parameters
    ----------
    vert : pyproj.CRS or None
        Vertical part of a compound CRS.
    header : laspy.LasHeader
        Read for ``VerticalCSTypeGeoKey`` / ``VerticalUnitsGeoKey`` without ``vert``.
    p : Path
        The file, for log messages.

    Returns
    -------
    (float or None, str or None)
        None for what the file does not say.
    """
    if vert is not None:
        return _unit_factor(vert), vert.name
    keys = _geokeys(header)
    vdatum: str | None = None
    vfac: float | None = None
    vcs = keys.get(_VERTICAL_CS_KEY)
    if vcs is not None and vcs != _USER_DEFINED:
        vdatum, vfac = _vertical_key_name(vcs, p)
    vu = keys.get(_VERTICAL_UNITS_KEY)
    if vu is not None and vu != _USER_DEFINED and vu in _linear_units_by_code():
        vfac = _linear_units_by_code()[vu]
    return vfac, vdatum


def lidar_info(path: str | os.PathLike[str], crs: Any = None, *, scan: bool = False) -> LidarInfo:
    """Read the header of a LAS/LAZ file.

    Parameters
    ----------
    path : path-like
    crs : CRS-like, optional
        Overrides the file's CRS, or supplies it when the file has none.
    scan : bool
        Also read all points for :attr:`LidarInfo.has_ground_class` and
        :attr:`LidarInfo.intensity_range` (not stored in LAS headers).

    Raises
    ------
    InputFileError
        Missing, truncated or not a LAS/LAZ file.
    CRSError
        The file has no CRS and none is given, or the CRS is unknown.
    """
    p = Path(path)
    header = _read_header(p)
    horiz, vert = _split_crs(_file_crs(header, crs, p))
    hfac = None if horiz.is_geographic else _unit_factor(horiz)
    vfac, vdatum = _vertical_unit(vert, header, p)
    assumed = vfac is None
    if vfac is None:
        vfac = 1.0 if hfac is None else hfac
        logger.info(
            "%s: no vertical unit in the file; assuming the horizontal unit (%g m per unit) for z",
            p,
            vfac,
        )

    mins, maxs = header.mins, header.maxs
    info = LidarInfo(
        path=p,
        crs=horiz,
        point_count=int(header.point_count),
        bounds=(float(mins[0]), float(mins[1]), float(maxs[0]), float(maxs[1])),
        horizontal_unit_m=hfac,
        vertical_unit_m=float(vfac),
        vertical_unit_assumed=assumed,
        vertical_datum=vdatum,
        z_range_m=(float(mins[2]) * vfac, float(maxs[2]) * vfac),
        point_format=int(header.point_format.id),
        version=str(header.version),
    )
    if scan:
        info = _scan(info)
    return info


def _header_crs(header: Any, p: Path, *, strict: bool = True) -> CRS | None:
    """The header's CRS, in the x/y unit its GeoTIFF keys give (None without a CRS).

    Parameters
    ----------
    header : laspy.LasHeader
    p : Path
        The file, for messages.
    strict : bool
        Raise on GeoTIFF keys that contradict each other; False (a ``--lidar-crs``
        replaces the header's CRS anyway) only logs.

    Raises
    ------
    CRSError
        With ``strict``, when the unit key and the extent disagree (see the module notes).
    """
    try:
        got = header.parse_crs()
    except Exception as exc:  # laspy/pyproj raise many kinds on odd keys
        logger.warning("%s: cannot parse the CRS in the LAS header (%s)", p, exc)
        return None
    if got is None:
        return None
    crs = parse_crs(got, what=f"{p}: header CRS")
    if _has_wkt(header) or crs.is_compound or not crs.is_projected:
        return crs  # a WKT CRS carries its own unit; the GeoTIFF unit key is for EPSG codes
    return _with_geokey_unit(crs, header, p, strict)


def _has_wkt(header: Any) -> bool:
    """Whether the header holds an OGC WKT CRS record (which laspy prefers to GeoTIFF keys)."""
    import laspy

    records = list(header.vlrs) + list(getattr(header, "evlrs", None) or [])
    return any(isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr) for v in records)


def _with_geokey_unit(crs: CRS, header: Any, p: Path, strict: bool) -> CRS:
    """``crs`` with its axes in the unit of ``ProjLinearUnitsGeoKey``, when that differs.

    The key states the unit of the stored x/y; an EPSG code names projection and
    datum. The CRS with the code's projection and datum and the key's unit is
    exact, not a guess: its map projection is defined in metres whatever the
    unit of the axes, so, for instance, NAD83 / California zone 3 (EPSG:26943)
    with ``ProjLinearUnitsGeoKey`` 9003 is EPSG:2227, NAD83 / California zone 3
    (ftUS), exactly. Reading the points in the code's metres instead would put
    them thousands of kilometres away. Only when the header extent lies in the
    CRS's area of use with the code's unit but not with the key's do the keys
    contradict each other, and the user must say which holds.
    """
    code = _geokeys(header).get(_PROJ_LINEAR_UNITS_KEY)
    unit = _linear_units().get(code) if code is not None else None
    have = _unit_factor(crs)
    if unit is None or math.isclose(have, unit[1], rel_tol=1e-12):
        return crs
    assert code is not None
    try:
        fixed = _crs_in_unit(crs.to_wkt(), code)
    except (*_PYPROJ_LOOKUP_ERRORS, KeyError) as exc:
        raise CRSError(
            f"{p}: ProjLinearUnitsGeoKey {code} ({unit[0]}) differs from the unit of the header "
            f"CRS {crs.name!r} and no CRS in that unit can be made ({exc}); pass the CRS of "
            f"the points with --lidar-crs"
        ) from exc
    have_name = crs.axis_info[0].unit_name if crs.axis_info else "metre"
    mins, maxs = header.mins, header.maxs
    bounds = (float(mins[0]), float(mins[1]), float(maxs[0]), float(maxs[1]))
    if strict and not _in_area_of_use(bounds, fixed) and _in_area_of_use(bounds, crs):
        raise CRSError(
            f"{p}: the GeoTIFF keys disagree on the unit of x/y: ProjectedCSTypeGeoKey "
            f"{_geokeys(header).get(_PROJECTED_CS_KEY)} is {crs.name!r} in {have_name}, "
            f"ProjLinearUnitsGeoKey {code} says {unit[0]}; the header extent {bounds} lies in "
            f"the CRS's area of use only in {have_name}. Pass the right CRS with --lidar-crs "
            f"({_crs_ref(crs)} for {have_name}, {_crs_ref(fixed)} for {unit[0]})"
        )
    logger.log(
        logging.INFO if strict else logging.DEBUG,
        "%s: the header CRS %r is in %s but ProjLinearUnitsGeoKey %d gives x/y in %s; "
        "reading them in %r (override with --lidar-crs)",
        p,
        crs.name,
        have_name,
        code,
        unit[0],
        fixed.name,
    )
    return fixed


def _crs_ref(crs: CRS) -> str:
    """``EPSG:N`` when the CRS has a code, else its name, for messages."""
    code = crs.to_epsg(min_confidence=100)
    return f"EPSG:{code}" if code is not None else repr(crs.name)


@lru_cache(maxsize=32)
def _crs_in_unit(wkt: str, unit_code: int) -> CRS:
    """The projected CRS ``wkt`` with its axes in EPSG linear unit ``unit_code``.

    The EPSG CRS of that definition when there is one (e.g. the "(ftUS)" State
    Plane CRS), else the derived CRS, named after the original and the unit.
    """
    name, factor = _linear_units()[unit_code]
    pj = CRS.from_wkt(wkt).to_json_dict()
    unit = {
        "type": "LinearUnit",
        "name": name,
        "conversion_factor": factor,
        "id": {"authority": "EPSG", "code": unit_code},
    }
    cs = dict(pj["coordinate_system"])
    cs["axis"] = [dict(axis, unit=unit) for axis in cs["axis"]]
    pj = {k: v for k, v in pj.items() if k != "id"}
    pj.update(coordinate_system=cs, name=f"{pj.get('name', 'unnamed')} (in {name})")
    derived = CRS.from_json_dict(pj)
    # Confidence < 100 only for the other name; ``equals`` checks the definition itself.
    for match in derived.list_authority(min_confidence=50):
        epsg = CRS.from_authority(match.auth_name, match.code)
        if epsg.equals(derived):
            return epsg
    return derived


def _in_area_of_use(bounds: Bounds, crs: CRS) -> bool:
    """Whether the centre of ``bounds`` (in ``crs``) lies in the CRS's area of use.

    True when the CRS has no area of use or the centre cannot be placed (nothing
    to contradict).
    """
    aou = crs.area_of_use
    cx, cy = (bounds[0] + bounds[2]) / 2.0, (bounds[1] + bounds[3]) / 2.0
    if aou is None or not (math.isfinite(cx) and math.isfinite(cy)):
        return True
    try:
        lon, lat = transform_points([cx], [cy], crs, "EPSG:4326")
    except CRSError:
        return False
    lo, la = float(lon[0]), float(lat[0])
    m = _AREA_MARGIN_DEG
    if not (math.isfinite(lo) and math.isfinite(la)) or not (aou.south - m <= la <= aou.north + m):
        return False
    if aou.west <= aou.east:
        return aou.west - m <= lo <= aou.east + m
    return lo >= aou.west - m or lo <= aou.east + m  # across the antimeridian


def _laz_backends() -> tuple[Any, ...]:
    """LAZ decoders to try, lazrs's multi-threaded one first (plain LAS needs none).

    laspy picks the first available; naming the order makes the parallel decoder the one
    used wherever lazrs is installed (a declared dependency), whatever laspy's default.
    """
    import laspy

    order = (laspy.LazBackend.LazrsParallel, laspy.LazBackend.Lazrs, laspy.LazBackend.Laszip)
    return tuple(b for b in order if b.is_available())


def _scan(info: LidarInfo) -> LidarInfo:
    import laspy

    lo, hi, ground = np.inf, -np.inf, False
    try:
        with laspy.open(info.path, laz_backend=_laz_backends()) as reader:
            extent = _ExtentCheck.of(info.path, reader.header)
            for pts in reader.chunk_iterator(1_000_000):
                if len(pts) == 0:
                    continue
                extent.add(np.asarray(pts.x), np.asarray(pts.y), info.point_count)
                inten = np.asarray(pts.intensity)
                lo, hi = min(lo, float(inten.min())), max(hi, float(inten.max()))
                ground = ground or bool(np.any(np.asarray(pts.classification) == GROUND_CLASS))
    except TrailblazerError:
        raise  # the extent check's, naming the file
    except _laspy_errors() as exc:
        raise InputFileError(info.path, f"cannot read points ({exc})") from exc
    rng = (lo, hi) if np.isfinite(lo) else None
    return replace(info, has_ground_class=ground, intensity_range=rng)


def _as_paths(paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]]) -> list[Path]:
    if isinstance(paths, (str, os.PathLike)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def lidar_bounds(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    dst_crs: Any = None,
    crs: Any = None,
) -> Bounds:
    """Union of the header extents of LiDAR files, in ``dst_crs``.

    Parameters
    ----------
    paths : path or sequence of paths
    dst_crs : CRS-like, optional
        CRS of the result (default: the first file's CRS).
    crs : CRS-like, optional
        CRS of the files when their headers lack one (see :func:`lidar_info`).
    """
    plist = _as_paths(paths)
    if not plist:
        raise InputFileError("<no files>", "no LiDAR files given")
    infos = [lidar_info(p, crs) for p in plist]
    dst = parse_crs(dst_crs) if dst_crs is not None else infos[0].crs
    boxes = [_bounds_in(i, dst) for i in infos]
    arr = np.asarray(boxes, dtype=np.float64)
    return (
        float(arr[:, 0].min()),
        float(arr[:, 1].min()),
        float(arr[:, 2].max()),
        float(arr[:, 3].max()),
    )


def _bounds_in(info: LidarInfo, dst: CRS) -> Bounds:
    """The header extent of a file in ``dst``.

    Raises
    ------
    CRSError
        Naming the file, when its extent cannot be transformed (a wrong CRS).
    """
    if info.crs == dst:
        return info.bounds
    try:
        return transform_bounds(info.bounds, info.crs, dst)
    except CRSError as exc:
        raise _crs_mismatch(info, dst, exc) from exc


def _crs_mismatch(info: LidarInfo, dst: CRS, exc: CRSError) -> CRSError:
    return CRSError(
        f"{info.path}: its points cannot be placed in {dst.name!r} from the file's CRS "
        f"{info.crs.name!r} ({exc}); the CRS is probably wrong: pass the right one with "
        f"--lidar-crs"
    )


def iter_lidar_points(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    grid_crs: Any,
    *,
    crs: Any = None,
    chunk_size: int = 1_000_000,
    bounds: Bounds | None = None,
    progress: Callable[[int], None] | None = None,
) -> Iterator[PointChunk]:
    """Stream the points of LAS/LAZ files, reprojected to ``grid_crs``, z in metres.

    Parameters
    ----------
    paths : path or sequence of paths
        Any number of tiles; each may have its own CRS.
    grid_crs : CRS-like
        CRS of the output x/y.
    crs : CRS-like, optional
        CRS for every file (overrides/supplies the header CRS).
    chunk_size : int
        Points read per chunk.
    bounds : (minx, miny, maxx, maxy), optional
        In ``grid_crs``: files whose extent misses it are skipped, points outside
        are dropped.
    progress : callable, optional
        Called with the number of points read after each chunk.

    Yields
    ------
    PointChunk
        One per chunk read (possibly empty when ``bounds`` drops all its points).

    Raises
    ------
    InputFileError
        A file is missing, not LAS/LAZ, or truncated/corrupt while reading.
    CRSError
        A file has no CRS and ``crs`` is not given.
    """
    import laspy

    if chunk_size <= 0:
        raise InputFileError("<chunk_size>", f"chunk_size must be positive, got {chunk_size}")
    dst = parse_crs(grid_crs, what="grid CRS")
    plist = _as_paths(paths)
    infos = [lidar_info(p, crs) for p in plist]  # validate every file before reading any
    for src_index, info in enumerate(infos):
        if bounds is not None and not _overlaps(_bounds_in(info, dst), bounds):
            logger.debug("%s: outside the requested bounds, skipped", info.path)
            continue
        try:
            with laspy.open(info.path, laz_backend=_laz_backends()) as reader:
                extent = _ExtentCheck.of(info.path, reader.header)
                for pts in reader.chunk_iterator(chunk_size):
                    n = len(pts)
                    if n == 0:
                        continue
                    x, y = np.asarray(pts.x), np.asarray(pts.y)
                    extent.add(x, y, info.point_count)  # before ``bounds`` drops any
                    try:
                        chunk = _convert(pts, x, y, info, dst, src_index, bounds)
                    except CRSError as exc:
                        raise _crs_mismatch(info, dst, exc) from exc
                    if progress is not None:
                        progress(n)
                    yield chunk  # also when empty after ``bounds``: it carries the max
        except TrailblazerError:
            raise  # already names the file (a CRSError is a ValueError too)
        except _laspy_errors() as exc:
            raise InputFileError(
                info.path, f"cannot read points, the file is truncated or corrupt ({exc})"
            ) from exc


def _overlaps(a: Bounds, b: Bounds) -> bool:
    """Whether two boxes in one CRS meet."""
    return a[0] <= b[2] and a[2] >= b[0] and a[1] <= b[3] and a[3] >= b[1]


def _convert(
    pts: Any,
    x: np.ndarray,
    y: np.ndarray,
    info: LidarInfo,
    dst: CRS,
    src_index: int,
    bounds: Bounds | None,
) -> PointChunk:
    """``pts`` (their x/y already scaled: ``x``, ``y``) as a chunk in ``dst``, within ``bounds``."""
    x, y = transform_points(x, y, info.crs, dst)
    z = np.asarray(pts.z, dtype=np.float64)
    if info.vertical_unit_m != 1.0:
        z = z * info.vertical_unit_m
    inten = np.asarray(pts.intensity).astype(np.float32)
    cls = np.asarray(pts.classification).astype(np.uint8, copy=False)
    imax = float(inten.max()) if inten.size else None
    if bounds is not None:
        keep = (x >= bounds[0]) & (x <= bounds[2]) & (y >= bounds[1]) & (y <= bounds[3])
        if not keep.all():
            x, y, z, inten, cls = x[keep], y[keep], z[keep], inten[keep], cls[keep]
    return PointChunk(x, y, z, inten, cls, src_index, info.vertical_datum, imax)
