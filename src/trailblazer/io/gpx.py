"""Read GPS tracks from GPX files (gpxpy).

:func:`read_gpx` returns one :class:`GpxTrack` per non-empty track segment
(``<trkseg>``) of a file, with longitude, latitude, elevation and time arrays.
Routes (``<rte>``) are read as well when a file has no track points, since some
tools export recorded trips as routes. Fixes without a time, or with a time outside
the ``datetime64[ns]`` range (1677-2262: a damaged year), get ``NaT``.

Examples
--------
>>> import tempfile, pathlib
>>> text = ('<gpx version="1.1" creator="t" xmlns="http://www.topografix.com/GPX/1/1">'
...         '<trk><name>a</name><trkseg>'
...         '<trkpt lat="50.0" lon="11.5"><time>2020-01-01T00:00:00Z</time></trkpt>'
...         '<trkpt lat="50.001" lon="11.5"><time>2020-01-01T00:01:00Z</time></trkpt>'
...         '</trkseg></trk></gpx>')
>>> with tempfile.TemporaryDirectory() as d:
...     p = pathlib.Path(d) / "t.gpx"
...     _ = p.write_text(text)
...     tracks = read_gpx(p)
>>> len(tracks), tracks[0].name, tracks[0].lat.tolist()
(1, 'a', [50.0, 50.001])
>>> float(tracks[0].seconds()[-1])
60.0
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputFileError
from trailblazer.resources import check_memory

__all__ = ["GPX_PARSE_BYTES_PER_BYTE", "GpxTrack", "read_gpx"]

log = logging.getLogger(__name__)

#: Memory parsing a GPX file takes per byte of the file (measured 11-17 with gpxpy; a file
#: that would need more than is available is refused before it is read).
GPX_PARSE_BYTES_PER_BYTE = 20


@dataclass(frozen=True, eq=False)
class GpxTrack:
    """The fixes of one GPX track segment (or route).

    Attributes
    ----------
    lon, lat : ndarray of float64, shape (N,)
        WGS 84 degrees.
    ele : ndarray of float64, shape (N,)
        Elevation in metres (NaN where the file gives none).
    time : ndarray of datetime64[ns], shape (N,)
        UTC time of each fix (``NaT`` where the file gives none).
    name : str
        The track's (or route's) name, or ``""``.
    source : str
        ``"<file>#trk<i>/seg<j>"`` (or ``#rte<i>``): where the fixes came from.
    """

    lon: np.ndarray
    lat: np.ndarray
    ele: np.ndarray
    time: np.ndarray
    name: str
    source: str

    def __len__(self) -> int:
        return int(self.lon.shape[0])

    @property
    def has_time(self) -> bool:
        """Whether every fix has a time."""
        return bool(len(self) > 0 and not np.isnat(self.time).any())

    def seconds(self) -> np.ndarray:
        """Seconds since the first fix (float64, NaN where a fix has no time)."""
        if len(self) == 0:
            return np.empty(0)
        t = self.time.astype("datetime64[ns]").astype(np.int64).astype(np.float64)
        t[np.isnat(self.time)] = np.nan
        finite = np.isfinite(t)
        t0 = t[finite][0] if finite.any() else 0.0
        return np.asarray((t - t0) / 1e9)


_EPOCH = _dt.datetime(1970, 1, 1)
_US = _dt.timedelta(microseconds=1)
#: Range of datetime64[ns]: 1677-09-21 to 2262-04-11, in microseconds since 1970.
_NS_RANGE_US = (-(2**63) // 1000 + 1, (2**63 - 1) // 1000)


def _epoch_us(t: _dt.datetime) -> int | None:
    """Microseconds since 1970 (UTC) of a gpxpy datetime, or None if it has no valid offset."""
    try:
        off = t.utcoffset()
    except (ValueError, TypeError, OverflowError):  # an offset of 24 h or more
        return None
    us = (t.replace(tzinfo=None) - _EPOCH) // _US
    return us - (off // _US if off is not None else 0)


def _utc_ns(times: Sequence[_dt.datetime | None]) -> tuple[np.ndarray, int]:
    """datetime64[ns] (UTC, naive) from gpxpy datetimes (aware or naive) or None.

    Returns the times and how many were out of the datetime64[ns] range (1677-2262) or had an
    invalid UTC offset: those become ``NaT``.
    """
    us = np.full(len(times), np.iinfo(np.int64).min, dtype=np.int64)  # NaT
    bad = 0
    for i, t in enumerate(times):  # gpxpy objects: no vectorised accessor exists
        if t is None:
            continue
        v = _epoch_us(t)
        if v is None or not _NS_RANGE_US[0] <= v <= _NS_RANGE_US[1]:
            bad += 1
            continue
        us[i] = v
    ok = us != np.iinfo(np.int64).min
    us[ok] *= 1000  # now nanoseconds; NaT stays
    return us.view("datetime64[ns]"), bad


def _track(points: Sequence[Any], name: Any, source: str) -> GpxTrack:
    lon = np.array([p.longitude for p in points], dtype=np.float64)
    lat = np.array([p.latitude for p in points], dtype=np.float64)
    ele = np.array(
        [np.nan if p.elevation is None else p.elevation for p in points], dtype=np.float64
    )
    time, bad = _utc_ns([p.time for p in points])
    if bad:
        log.warning(
            "%s: %d fix time(s) outside 1677-2262 or with an invalid UTC offset are taken "
            "as unknown",
            source,
            bad,
        )
    return GpxTrack(lon, lat, ele, time, str(name) if name else "", source)


def _parse(p: Path) -> Any:
    """The gpxpy document of a file; every failure of the parser as an InputFileError."""
    import gpxpy
    import gpxpy.gpx

    try:
        size = p.stat().st_size
        check_memory(
            GPX_PARSE_BYTES_PER_BYTE * size,
            f"reading the GPX file {p} ({size:,} bytes)",
            "split the file into smaller ones, or free memory",
        )
        with p.open("r", encoding="utf-8", errors="strict") as fh:
            return gpxpy.parse(fh)
    except UnicodeDecodeError as exc:
        raise InputFileError.not_utf8(p, "GPX file", exc) from None
    except OSError as exc:
        raise InputFileError.unreadable(p, exc) from exc
    except RecursionError:
        raise InputFileError(p, "not a readable GPX file (XML nested too deeply)") from None
    # gpxpy lets the errors of its value converters and of odd structures through as they
    # come (ValueError, TypeError, AttributeError, ...): all mean a damaged file.
    except (gpxpy.gpx.GPXException, ValueError, TypeError, AttributeError, LookupError) as exc:
        problem = str(exc)
        problem = problem if len(problem) <= 200 else problem[:200] + "..."
        raise InputFileError(
            p, f"not a readable GPX file ({problem}): the file is truncated, damaged or not GPX"
        ) from None


def read_gpx(path: str | os.PathLike[str]) -> list[GpxTrack]:
    """The track segments of a GPX file.

    Parameters
    ----------
    path : path-like
        A GPX 1.0 or 1.1 file.

    Returns
    -------
    list of GpxTrack
        One per track segment with at least one fix, in file order; the
        file's routes instead when it has no track points.

    Raises
    ------
    InputFileError
        If the file is missing, is not UTF-8 GPX XML (truncated, damaged, an
        entity bomb: the XML parser's amplification limit), holds coordinates
        outside the WGS 84 range (or not finite), or has no track or route points.
    ResourceError
        If parsing it would need more memory than is available.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileError(p, "GPX file not found" if not p.exists() else "not a file")
    doc = _parse(p)

    out: list[GpxTrack] = []
    for i, trk in enumerate(doc.tracks):
        for j, seg in enumerate(trk.segments):
            if seg.points:
                out.append(_track(seg.points, trk.name, f"{p}#trk{i}/seg{j}"))
    if not out:
        for i, rte in enumerate(doc.routes):
            if rte.points:
                out.append(_track(rte.points, rte.name, f"{p}#rte{i}"))
    if not out:
        raise InputFileError(p, "GPX file has no track or route points")
    for t in out:
        bad = ~((np.abs(t.lat) <= 90.0) & (np.abs(t.lon) <= 180.0))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputFileError(
                p,
                f"{t.source}: fix {k} has coordinates out of range (lon {t.lon[k]}, lat "
                f"{t.lat[k]}; WGS 84 longitude lies within ±180, latitude within ±90): the file "
                "is damaged",
            )
    log.debug("%s: %d track segment(s), %d fixes", p, len(out), sum(len(t) for t in out))
    return out
