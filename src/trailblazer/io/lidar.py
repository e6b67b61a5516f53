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

import logging
import os
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from pyproj import CRS

from trailblazer.errors import CRSError, InputFileError
from trailblazer.grid import Bounds, parse_crs, transform_bounds, transform_points

__all__ = ["LidarInfo", "PointChunk", "lidar_info", "iter_lidar_points", "lidar_bounds"]

logger = logging.getLogger(__name__)

#: LAS classification code of ground points (ASPRS).
GROUND_CLASS = 2

_VERTICAL_CS_KEY = 4096
_VERTICAL_UNITS_KEY = 4099
_USER_DEFINED = 32767

# Errors laspy/lazrs raise on broken files (lazrs.LazrsError is a RuntimeError).
_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    RuntimeError,
    EOFError,
    struct.error,
)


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
def _linear_units_by_code() -> dict[int, float]:
    from pyproj.database import get_units_map

    out: dict[int, float] = {}
    for unit in get_units_map(auth_name="EPSG", category="linear").values():
        try:
            out[int(unit.code)] = float(unit.conv_factor)
        except (TypeError, ValueError):
            continue
    return out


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
    """Raise InputFileError when the file is shorter than its header says."""
    size = path.stat().st_size
    offset = int(header.offset_to_point_data)
    compressed = header.point_format.id >= 128 or any(
        getattr(v, "record_id", None) == 22204 for v in header.vlrs
    )
    if not compressed:
        need = offset + int(header.point_count) * int(header.point_format.size)
        if size < need:
            raise InputFileError(path, f"file is truncated ({size} bytes, header needs {need})")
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


def _read_header(p: Path) -> Any:
    """The laspy header of a LAS/LAZ file, after checking the file is complete.

    Raises
    ------
    InputFileError
        Missing, truncated or not a LAS/LAZ file.
    """
    import laspy

    if not p.is_file():
        raise InputFileError(p, "LiDAR file does not exist")
    try:
        with laspy.open(p) as reader:
            header = reader.header
    except _laspy_errors() as exc:
        raise InputFileError(p, f"not a readable LAS/LAZ file ({exc})") from exc
    _check_truncated(p, header)
    return header


def _file_crs(header: Any, crs: Any, p: Path) -> CRS:
    """The CRS of the points: ``crs`` when given, else the header's.

    A header CRS that ``crs`` overrides is logged.

    Raises
    ------
    CRSError
        The file has no CRS and none is given, or the CRS is unknown.
    """
    if crs is not None:
        full = parse_crs(crs, what=f"{p}: --lidar-crs")
        file_crs = _header_crs(header)
        if file_crs is not None and file_crs != full:
            logger.info("%s: CRS %r from the header overridden by %r", p, file_crs.name, full.name)
        return full
    file_crs = _header_crs(header)
    if file_crs is None:
        raise CRSError(f"{p}: LiDAR file has no CRS; pass --lidar-crs")
    return file_crs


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
        try:
            vcrs = CRS.from_epsg(vcs)
            vdatum = vcrs.name
            vfac = _unit_factor(vcrs)
        except Exception:  # pyproj raises several kinds; treat as unknown
            logger.warning("%s: unknown VerticalCSTypeGeoKey %s", p, vcs)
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


def _header_crs(header: Any) -> CRS | None:
    try:
        got = header.parse_crs()
    except Exception as exc:  # laspy/pyproj raise many kinds on odd keys
        logger.warning("cannot parse the CRS in a LAS header (%s)", exc)
        return None
    return parse_crs(got) if got is not None else None


def _scan(info: LidarInfo) -> LidarInfo:
    import laspy

    lo, hi, ground = np.inf, -np.inf, False
    try:
        with laspy.open(info.path) as reader:
            for pts in reader.chunk_iterator(1_000_000):
                if len(pts) == 0:
                    continue
                inten = np.asarray(pts.intensity)
                lo, hi = min(lo, float(inten.min())), max(hi, float(inten.max()))
                ground = ground or bool(np.any(np.asarray(pts.classification) == GROUND_CLASS))
    except _laspy_errors() as exc:
        raise InputFileError(info.path, f"cannot read points ({exc})") from exc
    rng = (lo, hi) if np.isfinite(lo) else None
    from dataclasses import replace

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
    boxes = [transform_bounds(i.bounds, i.crs, dst) if i.crs != dst else i.bounds for i in infos]
    arr = np.asarray(boxes, dtype=np.float64)
    return (
        float(arr[:, 0].min()),
        float(arr[:, 1].min()),
        float(arr[:, 2].max()),
        float(arr[:, 3].max()),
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
        if bounds is not None:
            fb = info.bounds if info.crs == dst else transform_bounds(info.bounds, info.crs, dst)
            if not (
                fb[0] <= bounds[2]
                and fb[2] >= bounds[0]
                and fb[1] <= bounds[3]
                and fb[3] >= bounds[1]
            ):
                logger.debug("%s: outside the requested bounds, skipped", info.path)
                continue
        try:
            with laspy.open(info.path) as reader:
                for pts in reader.chunk_iterator(chunk_size):
                    n = len(pts)
                    if n == 0:
                        continue
                    chunk = _convert(pts, info, dst, src_index, bounds)
                    if progress is not None:
                        progress(n)
                    yield chunk  # also when empty after ``bounds``: it carries the max
        except _laspy_errors() as exc:
            raise InputFileError(
                info.path, f"cannot read points, the file is truncated or corrupt ({exc})"
            ) from exc


def _convert(
    pts: Any, info: LidarInfo, dst: CRS, src_index: int, bounds: Bounds | None
) -> PointChunk:
    x, y = transform_points(np.asarray(pts.x), np.asarray(pts.y), info.crs, dst)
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
