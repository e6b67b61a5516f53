"""Real trajectories as cell paths: GPS tracks and OSM ways onto a grid.

A demonstration for the costmap learner is a *cell path*: an ``(N, 2)`` array
of ``(row, col)`` cells, each 8-adjacent to the next, no cell twice. This module
turns recorded trajectories into such paths on a
:class:`~trailblazer.grid.GridSpec`:

1. **Project** the fixes (WGS 84 longitude/latitude) onto the grid
   (:func:`trailblazer.grid.transform_points` and
   :meth:`GridSpec.fractional_rowcol`: no cell arithmetic here).
2. **Clean** GPS fixes (:func:`clean_fixes`): drop non-finite fixes, exact
   repeats of the previous fix, and fixes implying an impossible speed (faster
   than ``max_speed_mps`` from the last kept fix), and optionally split the
   track at gaps longer than ``max_gap_m``; shorter gaps are filled by the
   straight line between fixes. A :class:`CleaningReport` counts what each
   rule dropped: :func:`gpx_trajectories` logs it as a warning, and when no
   demonstration is left its error says which rule dropped the fixes and what
   to change.
3. **Densify** the polyline (:func:`polyline_cells`): sample it every half cell,
   so consecutive samples fall in the same or 8-adjacent cells and every cell
   kept contains a point of the line (its centre lies within √2/2 cell of it);
   samples off the grid split the path (fixes off the grid are dropped, the
   part of a line between an on-grid and an off-grid fix is kept up to the
   edge).
4. **Simplify** (:func:`simplify_cells`): drop repeated cells, cut out small
   loops (GPS jitter while standing), split at large loops back (an
   out-and-back walk becomes two demonstrations), and drop corner cells whose
   neighbours are already 8-adjacent, so the path makes no detour a
   8-connected planner would not make.
5. **Cut** long paths into segments of a target length (:func:`cut_segments`).

OSM ways (e.g. ``highway=track``) go through steps 1, 3 and 4
(:func:`osm_way_trajectories`, tags chosen with :func:`parse_demo_tags`).

Examples
--------
>>> from trailblazer.grid import GridSpec
>>> g = GridSpec.from_bounds((0, 0, 100, 100), 10, "EPSG:32632")
>>> polyline_cells(np.array([[0.5, 0.5], [0.5, 5.5], [5.5, 5.5]]), g.shape)[0].tolist()
[[0, 0], [0, 1], [0, 2], [0, 3], [0, 4], [1, 5], [2, 5], [3, 5], [4, 5], [5, 5]]
>>> parse_demo_tags("highway=track,path")
(('highway', 'track'), ('highway', 'path'))
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

from trailblazer.errors import InputError, InputFileError
from trailblazer.grid import GridSpec, transform_bounds, transform_points

if TYPE_CHECKING:
    import geopandas as gpd

    from trailblazer.io.gpx import GpxTrack
    from trailblazer.io.osm import OsmData

__all__ = [
    "DEFAULT_DEMO_TAGS",
    "as_cells",
    "DEFAULT_MAX_SPEED_MPS",
    "CleaningReport",
    "Trajectory",
    "clean_fixes",
    "cut_segments",
    "gpx_trajectories",
    "is_connected_path",
    "osm_way_trajectories",
    "parse_demo_tags",
    "path_length_m",
    "polyline_cells",
    "project_lonlat",
    "simplify_cells",
    "speed_filter",
]

log = logging.getLogger(__name__)

#: OSM ways used as demonstrations when no ``--demo-tags`` are given.
DEFAULT_DEMO_TAGS: tuple[tuple[str, str], ...] = (("highway", "track"), ("highway", "path"))
#: Fastest plausible ground speed (m/s) of a recorded trajectory: 180 km/h.
DEFAULT_MAX_SPEED_MPS = 50.0
_EARTH_RADIUS_M = 6371008.8
_SAMPLE_STEP = 0.5  # cells between densified samples (< 1 keeps samples 8-adjacent)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A demonstration on a grid.

    Attributes
    ----------
    cells : ndarray of int64, shape (N, 2)
        ``(row, col)`` cells, start to end; consecutive cells 8-adjacent, no
        cell twice.
    source : str
        Where it came from (``"tracks.gpx#trk0/seg0"``, ``"osm way 1234"``).
    kind : str
        ``"gpx"`` or the OSM tag, e.g. ``"highway=track"``.
    """

    cells: np.ndarray
    source: str
    kind: str

    def __len__(self) -> int:
        return int(self.cells.shape[0])


# ---------------------------------------------------------------------- tags
def parse_demo_tags(spec: str | Iterable[str] | None) -> tuple[tuple[str, str], ...]:
    """OSM ``key=value`` pairs from ``"highway=track,path"``-style text.

    A bare value inherits the key before it: ``"highway=track,path,waterway=stream"``
    is ``highway=track``, ``highway=path``, ``waterway=stream``. ``None`` or an
    empty string gives :data:`DEFAULT_DEMO_TAGS`.

    Raises
    ------
    InputError
        For an item without a key (``"track"`` first) or an empty key or value.

    >>> parse_demo_tags(["highway=track", "waterway=stream"])
    (('highway', 'track'), ('waterway', 'stream'))
    """
    if spec is None:
        return DEFAULT_DEMO_TAGS
    items = [
        s.strip()
        for part in ([spec] if isinstance(spec, str) else spec)
        for s in str(part).split(",")
        if s.strip()
    ]
    if not items:
        return DEFAULT_DEMO_TAGS
    out: list[tuple[str, str]] = []
    key: str | None = None
    for item in items:
        if "=" in item:
            k, v = (s.strip() for s in item.split("=", 1))
            key = k
        else:
            v = item
        if not key or not v:
            raise InputError(
                f"--demo-tags: bad item {item!r} in {spec!r} "
                f"(expected key=value[,value...], e.g. highway=track,path)"
            )
        if (key, v) not in out:
            out.append((key, v))
    return tuple(out)


# ---------------------------------------------------------------- projection
def project_lonlat(
    lon: np.ndarray, lat: np.ndarray, grid: GridSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Fractional ``(row, col)`` on ``grid`` of WGS 84 points (cell ``i`` spans ``[i, i+1)``)."""
    x, y = transform_points(lon, lat, "EPSG:4326", grid.crs)
    return grid.fractional_rowcol(x, y)


# ------------------------------------------------------------------ cleaning
@numba.njit(cache=True)
def _dist_m(lon0: float, lat0: float, lon1: float, lat1: float) -> float:
    # Local equirectangular distance: within 0.1 % of the geodesic for fixes a few km apart.
    k = math.pi / 180.0
    x = (lon1 - lon0) * k * math.cos(0.5 * (lat0 + lat1) * k)
    y = (lat1 - lat0) * k
    return _EARTH_RADIUS_M * math.sqrt(x * x + y * y)


@numba.njit(cache=True)
def _speed_ok(lon: np.ndarray, lat: np.ndarray, t: np.ndarray, i: int, j: int, vmax: float) -> bool:
    if not (math.isfinite(t[i]) and math.isfinite(t[j])):
        return True
    d = _dist_m(lon[i], lat[i], lon[j], lat[j])
    dt = abs(t[j] - t[i])
    return bool(d <= vmax * max(dt, 1.0))  # fixes are timed to the second at best


@numba.njit(cache=True)
def _speed_keep(lon: np.ndarray, lat: np.ndarray, t: np.ndarray, vmax: float) -> np.ndarray:
    # Sequential by nature (each fix is judged against the last one kept): numba loop.
    n = lon.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    if n == 0:
        return keep
    # Anchor: the first fix consistent with its successor (an outlier cannot be the anchor).
    a = 0
    while a < n - 1 and not _speed_ok(lon, lat, t, a, a + 1, vmax):
        a += 1
    keep[a] = True
    last = a
    for i in range(a + 1, n):
        if _speed_ok(lon, lat, t, last, i, vmax):
            keep[i] = True
            last = i
    last = a
    for i in range(a - 1, -1, -1):
        if _speed_ok(lon, lat, t, i, last, vmax):
            keep[i] = True
            last = i
    return keep


def speed_filter(
    lon: np.ndarray,
    lat: np.ndarray,
    seconds: np.ndarray | None,
    max_speed_mps: float = DEFAULT_MAX_SPEED_MPS,
) -> np.ndarray:
    """Mask of the fixes kept when dropping those that imply impossible speeds.

    A fix is dropped when reaching it from the last kept fix needs a speed above
    ``max_speed_mps``. The pass starts at the first fix consistent with its
    successor (so a bad first fix is dropped too) and runs forwards and
    backwards from there. Fixes without a time (NaN) are kept.

    Parameters
    ----------
    lon, lat : ndarray (N,)
        WGS 84 degrees.
    seconds : ndarray (N,) or None
        Time of each fix in seconds (any origin); None keeps every fix.
    max_speed_mps : float
        Fastest plausible speed, metres per second.

    Returns
    -------
    ndarray of bool, shape (N,)

    Examples
    --------
    >>> lon = np.array([11.0, 11.0001, 11.5, 11.0003, 11.0004])   # fix 2 jumps ~36 km
    >>> lat = np.full(5, 50.0)
    >>> speed_filter(lon, lat, np.arange(5.0) * 10, 30.0).tolist()
    [True, True, False, True, True]
    """
    if not (math.isfinite(max_speed_mps) and max_speed_mps > 0):
        raise InputError(f"max speed must be a positive number of m/s, got {max_speed_mps}")
    lo = np.ascontiguousarray(lon, dtype=np.float64)
    la = np.ascontiguousarray(lat, dtype=np.float64)
    if seconds is None:
        return np.ones(lo.shape[0], dtype=bool)
    t = np.ascontiguousarray(seconds, dtype=np.float64)
    if not (lo.shape == la.shape == t.shape):
        raise InputError(f"lon {lo.shape}, lat {la.shape} and time {t.shape} differ in shape")
    out: np.ndarray = _speed_keep(lo, la, t, float(max_speed_mps))
    return out


@dataclass(eq=False)
class CleaningReport:
    """What cleaning GPS tracks dropped, rule by rule.

    :func:`clean_fixes` adds each track's counts to a report given to it;
    :func:`gpx_trajectories` adds the fixes off the grid and the pieces too
    short to be a demonstration, logs the report and puts it in its error.

    Attributes
    ----------
    tracks, fixes : int
        Tracks and fixes cleaned.
    non_finite : int
        Fixes without a finite longitude and latitude.
    duplicates : int
        Exact repeats (position and time) of the previous fix.
    too_fast : int
        Fixes implying a speed over ``max_speed_mps`` (:func:`speed_filter`).
    same_time : int
        Fixes at another position but at the same time as the previous one
        (a sign of rounded or broken timestamps).
    max_speed_mps : float
        The speed limit used.
    off_grid : int
        Kept fixes that lie off the grid.
    short_pieces : int
        Pieces of track dropped for covering fewer than ``min_cells`` cells.
    min_cells : int
        That limit.
    speeds : list of ndarray
        Speeds (m/s) implied between consecutive fixes, one array per track.
    lon_lat : list of (float, float, float, float)
        Each track's extent, ``(lon_min, lat_min, lon_max, lat_max)`` (finite fixes).
    """

    tracks: int = 0
    fixes: int = 0
    non_finite: int = 0
    duplicates: int = 0
    too_fast: int = 0
    same_time: int = 0
    max_speed_mps: float = DEFAULT_MAX_SPEED_MPS
    off_grid: int = 0
    short_pieces: int = 0
    min_cells: int = 2
    speeds: list[np.ndarray] = field(default_factory=list)
    lon_lat: list[tuple[float, float, float, float]] = field(default_factory=list)

    def add_track(
        self, n: int, finite: int, repeats: int, keep: np.ndarray, same_time: int, vmax: float
    ) -> None:
        """Count one track: ``n`` fixes, ``finite`` of them finite, ``keep`` the speed mask."""
        self.tracks += 1
        self.fixes += n
        self.non_finite += n - finite
        self.duplicates += repeats
        self.too_fast += int((~keep).sum())
        self.same_time += same_time
        self.max_speed_mps = vmax

    @property
    def dropped(self) -> int:
        """Fixes dropped by any rule (off the grid included)."""
        return self.non_finite + self.duplicates + self.too_fast + self.off_grid

    @property
    def worth_a_warning(self) -> bool:
        """Whether a rule beyond repeats and the site's edge dropped anything."""
        return bool(self.non_finite or self.too_fast or self.short_pieces)

    def describe(self, site_lonlat: tuple[float, float, float, float] | None = None) -> str:
        """The counts in words, each with what to change.

        Parameters
        ----------
        site_lonlat : (lon_min, lat_min, lon_max, lat_max), optional
            The grid's extent, named when fixes lie off it.

        Examples
        --------
        >>> r = CleaningReport(tracks=1, fixes=10, non_finite=2)
        >>> print(r.describe().replace(": ", ":\\n"))
        cleaning dropped 2 of 10 GPS fixes in 1 track(s):
        2 without a finite longitude/latitude (damaged fixes in the file)
        """
        parts = []
        if self.non_finite:
            parts.append(
                f"{self.non_finite} without a finite longitude/latitude (damaged fixes in the file)"
            )
        if self.duplicates:
            parts.append(f"{self.duplicates} exact repeat(s) of the previous fix")
        if self.too_fast:
            parts.append(self._too_fast_text())
        if self.off_grid:
            parts.append(self._off_grid_text(site_lonlat))
        if self.short_pieces:
            parts.append(
                f"{self.short_pieces} piece(s) of what was left cover fewer than "
                f"{self.min_cells} cells (a track standing still, or crossing only a corner of "
                "the site)"
            )
        head = (
            f"cleaning dropped {self.dropped} of {self.fixes} GPS fixes in {self.tracks} track(s)"
        )
        return head + (": " + "; ".join(parts) if parts else "")

    def _too_fast_text(self) -> str:
        v = np.concatenate(self.speeds) if self.speeds else np.empty(0)
        v = v[np.isfinite(v)]
        top = f"{v.max():.1f}" if v.size else "?"
        med = f"{np.median(v):.1f}" if v.size else "?"
        same = (
            f"; {self.same_time} fix(es) repeat the time of the previous fix at another "
            "position, so check the file's timestamps"
            if self.same_time
            else ""
        )
        return (
            f"{self.too_fast} implying a speed over max_speed_mps = {self.max_speed_mps:g} m/s "
            f"(the highest implied speed is {top} m/s, the median {med} m/s{same}): if the "
            f"recording really moves that fast (a car, a drone), raise the maximum speed "
            f"(max_speed_mps) above the median; otherwise the dropped fixes are GPS jumps"
        )

    def _off_grid_text(self, site: tuple[float, float, float, float] | None) -> str:
        ext = np.asarray(self.lon_lat, dtype=np.float64).reshape(-1, 4)
        span = (
            f"the fixes span lon {ext[:, 0].min():.5f} to {ext[:, 2].max():.5f}, "
            f"lat {ext[:, 1].min():.5f} to {ext[:, 3].max():.5f}"
            if len(ext)
            else "the fixes"
        )
        cover = (
            f"; the site covers lon {site[0]:.5f} to {site[2]:.5f}, lat {site[1]:.5f} to "
            f"{site[3]:.5f}"
            if site is not None
            else ""
        )
        return (
            f"{self.off_grid} off the grid ({span}{cover}): check that the GPX file belongs to "
            "this site, or make the site's bounds cover the track"
        )


def _step_speeds(lon: np.ndarray, lat: np.ndarray, t: np.ndarray | None) -> np.ndarray:
    """Speed (m/s) implied between consecutive fixes, as :func:`speed_filter` judges it."""
    if t is None or lon.size < 2:
        return np.empty(0)
    k = math.pi / 180.0
    dx = np.diff(lon) * k * np.cos(0.5 * (lat[1:] + lat[:-1]) * k)
    dy = np.diff(lat) * k
    dt = np.abs(np.diff(t))
    with np.errstate(invalid="ignore"):
        v = _EARTH_RADIUS_M * np.hypot(dx, dy) / np.maximum(dt, 1.0)
    out: np.ndarray = v[np.isfinite(dt)]
    return out


def _repeats(lo: np.ndarray, la: np.ndarray, t: np.ndarray | None) -> tuple[np.ndarray, int]:
    """Mask of fixes that exactly repeat the previous one, and how many others share its time."""
    same_pos = (lo[1:] == lo[:-1]) & (la[1:] == la[:-1])
    if t is None:
        return np.concatenate([[False], same_pos]), 0
    same_t = (t[1:] == t[:-1]) | (np.isnan(t[1:]) & np.isnan(t[:-1]))
    rep = np.concatenate([[False], same_pos & same_t])
    return rep, int((same_t & ~same_pos & np.isfinite(t[1:])).sum())


def clean_fixes(
    lon: np.ndarray,
    lat: np.ndarray,
    seconds: np.ndarray | None = None,
    *,
    max_speed_mps: float = DEFAULT_MAX_SPEED_MPS,
    max_gap_m: float | None = None,
    report: CleaningReport | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Clean a GPS track: drop bad fixes, split at long gaps.

    Parameters
    ----------
    lon, lat : ndarray (N,)
        WGS 84 degrees.
    seconds : ndarray (N,), optional
        Fix times in seconds (NaN where unknown); without it no speed check.
    max_speed_mps : float
        Fixes implying a faster speed are dropped (:func:`speed_filter`).
    max_gap_m : float, optional
        Split the track where consecutive kept fixes lie further apart; by
        default every gap is filled by the straight line between its fixes.
    report : CleaningReport, optional
        Gets this track's counts added: fixes without a finite position,
        exact repeats of the previous fix, fixes implying a speed over
        ``max_speed_mps``.

    Returns
    -------
    list of (lon, lat)
        The pieces of the track, each with at least one fix.

    Examples
    --------
    >>> r = CleaningReport()
    >>> lon, lat = np.array([11.0, 11.0, 11.0001, 11.5]), np.full(4, 50.0)
    >>> pieces = clean_fixes(lon, lat, np.array([0.0, 0.0, 10.0, 20.0]), report=r)
    >>> [len(a) for a, _ in pieces], r.duplicates, r.too_fast
    ([2], 1, 1)
    """
    lo = np.asarray(lon, dtype=np.float64)
    la = np.asarray(lat, dtype=np.float64)
    n_in = lo.size
    ok = np.isfinite(lo) & np.isfinite(la)
    t = None if seconds is None else np.asarray(seconds, dtype=np.float64)[ok]
    lo, la = lo[ok], la[ok]
    rep, same_time = _repeats(lo, la, t)
    lo, la = lo[~rep], la[~rep]
    t = None if t is None else t[~rep]
    keep = speed_filter(lo, la, t, max_speed_mps)
    if report is not None:
        report.add_track(n_in, int(ok.sum()), int(rep.sum()), keep, same_time, max_speed_mps)
        report.speeds.append(_step_speeds(lo, la, t))
        if lo.size:
            report.lon_lat.append((lo.min(), la.min(), lo.max(), la.max()))
    if (~keep).any():
        log.debug(
            "dropped %d of %d fixes implying speeds above %g m/s",
            int((~keep).sum()),
            keep.size,
            max_speed_mps,
        )
    lo, la = lo[keep], la[keep]
    if lo.size == 0:
        return []
    if max_gap_m is None or lo.size < 2:
        return [(lo, la)]
    k = math.pi / 180.0
    dx = np.diff(lo) * k * np.cos(0.5 * (la[1:] + la[:-1]) * k)
    dy = np.diff(la) * k
    gap = _EARTH_RADIUS_M * np.hypot(dx, dy) > max_gap_m
    cuts = np.flatnonzero(gap) + 1
    return [(a, b) for a, b in zip(np.split(lo, cuts), np.split(la, cuts), strict=True)]


# -------------------------------------------------------------- densifying
@numba.njit(cache=True)
def _simplify(cells: np.ndarray, max_loop: int) -> tuple[np.ndarray, np.ndarray]:
    # Sequential walk with back-tracking (a stack): no vectorised form, hence numba.
    n = cells.shape[0]
    out = np.empty((n, 2), dtype=np.int64)
    starts = np.zeros(n + 1, dtype=np.int64)  # indices in `out` where pieces begin
    n_starts = 1
    if n == 0:
        return out[:0], starts[:1]
    r0 = cells[:, 0].min()
    c0 = cells[:, 1].min()
    hh = cells[:, 0].max() - r0 + 1
    ww = cells[:, 1].max() - c0 + 1
    pos = np.full((hh, ww), -1, np.int64)  # index in `out` of a cell on the current path
    seen = np.zeros((hh, ww), np.int64)  # step at which that cell was (re)reached
    m = 0
    base = 0  # start of the current piece in `out`
    step = 0  # steps walked (changes of cell)
    for i in range(n):
        r = cells[i, 0]
        c = cells[i, 1]
        if m > base and out[m - 1, 0] == r and out[m - 1, 1] == c:
            continue
        step += 1
        p = pos[r - r0, c - c0]
        if p >= 0:
            if step - seen[r - r0, c - c0] <= max_loop:
                # back on a cell reached a few steps ago: cut the loop out
                for k in range(p + 1, m):
                    pos[out[k, 0] - r0, out[k, 1] - c0] = -1
                m = p + 1
                seen[r - r0, c - c0] = step
                continue
            # a long loop back (or walking back the way it came): a new piece starts here
            for k in range(base, m):
                pos[out[k, 0] - r0, out[k, 1] - c0] = -1
            base = m
            starts[n_starts] = m
            n_starts += 1
        while m - base >= 2 and max(abs(out[m - 2, 0] - r), abs(out[m - 2, 1] - c)) <= 1:
            m -= 1  # the corner cell out[m - 1] is a detour
            pos[out[m, 0] - r0, out[m, 1] - c0] = -1
        out[m, 0] = r
        out[m, 1] = c
        pos[r - r0, c - c0] = m
        seen[r - r0, c - c0] = step
        m += 1
    starts[n_starts] = m
    return out[:m], starts[: n_starts + 1]


def simplify_cells(cells: np.ndarray, *, max_loop_cells: int = 12) -> list[np.ndarray]:
    """Simple 8-connected paths from a chain of same-or-adjacent cells.

    Repeated consecutive cells are dropped; a return to a cell reached at most
    ``max_loop_cells`` steps earlier cuts out the loop (GPS jitter); a return
    after a longer loop ends the path there and starts a new one (an
    out-and-back walk gives two paths: walking back along the path is a
    sequence of ever longer loops, so the piece splits after about
    ``max_loop_cells / 2`` cells of retracing, losing that tip); a cell whose
    predecessor and successor are 8-adjacent is dropped (a corner no shortest
    8-connected path would turn).

    Parameters
    ----------
    cells : ndarray of int, shape (N, 2)
        Consecutive cells equal or 8-adjacent (as from densified samples).
    max_loop_cells : int
        Longest loop, in cells, that is cut out rather than split at.

    Returns
    -------
    list of ndarray of int64, shape (K, 2)
        Pieces, each 8-connected with no cell twice.

    Raises
    ------
    InputError
        If two consecutive cells are not 8-adjacent.

    Examples
    --------
    >>> simplify_cells(np.array([[0, 0], [0, 1], [1, 1], [1, 2], [1, 1], [2, 2]]))[0].tolist()
    [[0, 0], [1, 1], [2, 2]]
    """
    a = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(a) >= 2 and (np.abs(np.diff(a, axis=0)).max() > 1):
        raise InputError("cells are not a chain of same-or-8-adjacent cells")
    out, starts = _simplify(a, int(max_loop_cells))
    return [
        out[starts[k] : starts[k + 1]].copy()
        for k in range(len(starts) - 1)
        if starts[k + 1] > starts[k]
    ]


def _densify(rc: np.ndarray, step: float = _SAMPLE_STEP) -> np.ndarray:
    """Samples along a polyline of fractional (row, col) vertices, ``step`` cells apart."""
    if len(rc) < 2:
        return rc.copy()
    d = np.diff(rc, axis=0)
    n = np.maximum(1, np.ceil(np.abs(d).max(axis=1) / step)).astype(np.int64)
    seg = np.repeat(np.arange(len(d)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    pts = rc[seg] + d[seg] * (k / n[seg])[:, None]
    return np.vstack([pts, rc[-1:]])


def polyline_cells(
    rc: np.ndarray,
    shape: tuple[int, int],
    *,
    max_loop_cells: int = 12,
    min_cells: int = 2,
) -> list[np.ndarray]:
    """Cell paths of a polyline given in fractional grid coordinates.

    Parameters
    ----------
    rc : ndarray of float, shape (K, 2)
        Vertices as fractional ``(row, col)`` (from :func:`project_lonlat`);
        non-finite vertices are dropped.
    shape : (rows, cols)
        The grid's shape; the parts of the line off it are dropped (the path is
        split there).
    max_loop_cells : int
        See :func:`simplify_cells`.
    min_cells : int
        Shorter pieces are dropped.

    Returns
    -------
    list of ndarray of int64, shape (N, 2)
        Simple 8-connected cell paths, in the order of the line.
    """
    a = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
    a = a[np.isfinite(a).all(axis=1)]
    if len(a) == 0:
        return []
    pts = _densify(a)
    cells = np.floor(pts).astype(np.int64)
    on = (
        (cells[:, 0] >= 0)
        & (cells[:, 0] < shape[0])
        & (cells[:, 1] >= 0)
        & (cells[:, 1] < shape[1])
    )
    # Runs of on-grid samples: each becomes its own path.
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.view(np.int8), [0]])))
    out: list[np.ndarray] = []
    for s, e in zip(edges[::2], edges[1::2], strict=True):
        for piece in simplify_cells(cells[s:e], max_loop_cells=max_loop_cells):
            if len(piece) >= min_cells:
                out.append(piece)
    return out


def is_connected_path(cells: np.ndarray) -> bool:
    """Whether consecutive cells are 8-adjacent (and distinct) and no cell repeats.

    >>> is_connected_path(np.array([[0, 0], [1, 1], [1, 2]]))
    True
    >>> is_connected_path(np.array([[0, 0], [0, 2]]))
    False
    """
    a = np.asarray(cells).reshape(-1, 2)
    if len(a) < 2:
        return len(a) == 1
    step = np.abs(np.diff(a, axis=0)).max(axis=1)
    return bool((step == 1).all() and len(np.unique(a, axis=0)) == len(a))


# ------------------------------------------------------------ trajectories
def gpx_trajectories(
    tracks: Sequence[GpxTrack],
    grid: GridSpec,
    *,
    max_speed_mps: float = DEFAULT_MAX_SPEED_MPS,
    max_gap_m: float | None = None,
    max_loop_cells: int = 12,
    min_cells: int = 2,
) -> list[Trajectory]:
    """Cell paths on ``grid`` from GPX tracks (:func:`trailblazer.io.gpx.read_gpx`).

    Each track is cleaned (:func:`clean_fixes`), projected and densified
    (:func:`polyline_cells`); parts off the grid are dropped. What cleaning
    dropped (a :class:`CleaningReport`) is logged, as a warning when fixes
    were dropped for a bad position, an impossible speed, or pieces too short.

    Raises
    ------
    InputFileError
        When the tracks have fixes but none gives a path on the grid, naming
        the GPX file, how many fixes each rule dropped (the highest speed
        seen, the extents of the track and of the grid) and what to change.
    """
    out: list[Trajectory] = []
    report = CleaningReport(max_speed_mps=max_speed_mps, min_cells=min_cells)
    for trk in tracks:
        secs = trk.seconds() if len(trk) else None
        for lon, lat in clean_fixes(
            trk.lon,
            trk.lat,
            secs,
            max_speed_mps=max_speed_mps,
            max_gap_m=max_gap_m,
            report=report,
        ):
            r, c = project_lonlat(lon, lat, grid)
            report.off_grid += int(
                (~((r >= 0) & (r < grid.shape[0]) & (c >= 0) & (c < grid.shape[1]))).sum()
            )
            pieces = polyline_cells(
                np.column_stack([r, c]), grid.shape, max_loop_cells=max_loop_cells, min_cells=1
            )
            short = [len(p) < min_cells for p in pieces]
            report.short_pieces += sum(short)
            out.extend(
                Trajectory(p, trk.source, "gpx")
                for p, s in zip(pieces, short, strict=True)
                if not s
            )
    _log_or_raise(report, out, tracks, grid)
    log.info("%d GPX track(s) -> %d cell path(s) on the grid", len(tracks), len(out))
    return out


def _log_or_raise(
    report: CleaningReport, out: list[Trajectory], tracks: Sequence[GpxTrack], grid: GridSpec
) -> None:
    """Warn about what cleaning dropped, or raise when nothing is left of fixes there were."""
    if report.fixes == 0 or (out and report.dropped == 0 and not report.short_pieces):
        return
    text = report.describe(transform_bounds(grid.bounds, grid.crs, "EPSG:4326"))
    if not out:
        files = sorted({t.source.rsplit("#", 1)[0] for t in tracks})
        raise InputFileError(", ".join(files), f"no demonstration falls on the grid: {text}")
    (log.warning if report.worth_a_warning else log.info)("%s", text)


def _matching_ways(osm: OsmData, wanted: set[str]) -> gpd.GeoDataFrame:
    """The line features (LineString/MultiLineString) whose kind or a tag is in ``wanted``.

    Returns
    -------
    geopandas.GeoDataFrame
        Rows of ``osm.features`` (possibly none).
    """
    feats = osm.features
    lines = feats[feats.geometry.geom_type.isin(["LineString", "MultiLineString"])]
    kinds = lines["kind"].to_numpy()
    tag_col = lines["tags"].to_numpy()
    hit = np.array(
        [
            k in wanted or any(f"{tk}={tv}" in wanted for tk, tv in t.items())
            for k, t in zip(kinds, tag_col, strict=True)
        ],
        dtype=bool,
    )
    return lines[hit]


def _projected_parts(lines: np.ndarray, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """Vertices of single-part lines as fractional grid ``(row, col)``, split by line.

    Parameters
    ----------
    lines : ndarray of object, shape (n,)
        LineStrings in EPSG:4326.
    grid : GridSpec

    Returns
    -------
    rc : ndarray of float64, shape (K, 2)
        All vertices, line after line.
    bounds : ndarray of int, shape (n + 1,)
        Line ``k``'s vertices are ``rc[bounds[k] : bounds[k + 1]]``.
    """
    import shapely

    coords, part_of = shapely.get_coordinates(lines, return_index=True)
    r, c = project_lonlat(coords[:, 0], coords[:, 1], grid)
    rc = np.column_stack([r, c])
    bounds = np.searchsorted(part_of, np.arange(len(lines) + 1))
    return rc, bounds


def _line_paths(
    lines: np.ndarray, grid: GridSpec, max_loop_cells: int, min_cells: int
) -> Iterator[tuple[int, np.ndarray]]:
    """``(k, cells)`` for each cell path on ``grid`` of each single-part line ``lines[k]``.

    One iteration per line (not per point); ``max_loop_cells`` and ``min_cells`` as in
    :func:`polyline_cells`.
    """
    rc, bounds = _projected_parts(lines, grid)
    for k in range(len(lines)):
        for p in polyline_cells(
            rc[bounds[k] : bounds[k + 1]],
            grid.shape,
            max_loop_cells=max_loop_cells,
            min_cells=min_cells,
        ):
            yield k, p


def _merged_trajectories(
    geoms: np.ndarray, grid: GridSpec, wanted: set[str], max_loop_cells: int, min_cells: int
) -> list[Trajectory]:
    """Cell paths of the ways ``geoms`` joined where they continue one another.

    Parameters
    ----------
    geoms : ndarray of object, shape (n,)
        The ways' (Multi)LineStrings in EPSG:4326.
    grid : GridSpec
    wanted : set of str
        The ``key=value`` tags; their sorted ``|``-join is each path's ``kind``.
    max_loop_cells, min_cells : int
        See :func:`polyline_cells`.

    Returns
    -------
    list of Trajectory
    """
    import shapely

    merged = shapely.get_parts(
        shapely.line_merge(shapely.multilinestrings(shapely.get_parts(geoms)))
    )
    kind_all = "|".join(sorted(wanted))
    out = [
        Trajectory(p, f"osm merged line {k}", kind_all)
        for k, p in _line_paths(merged, grid, max_loop_cells, min_cells)
    ]
    log.info(
        "%d OSM way(s) with %s, merged into %d line(s) -> %d cell path(s) on the grid",
        len(geoms),
        kind_all,
        len(merged),
        len(out),
    )
    return out


def _wanted_kind(kind: str, tags: dict[str, str], wanted: set[str]) -> str:
    """``kind`` if wanted, else the first of the feature's ``key=value`` tags that is."""
    if kind in wanted:
        return kind
    return next(f"{tk}={tv}" for tk, tv in tags.items() if f"{tk}={tv}" in wanted)


def _separate_trajectories(
    sel: gpd.GeoDataFrame, grid: GridSpec, wanted: set[str], max_loop_cells: int, min_cells: int
) -> list[Trajectory]:
    """Cell paths of each way of ``sel`` on its own.

    Parameters
    ----------
    sel : geopandas.GeoDataFrame
        The matching ways (rows of :attr:`OsmData.features`).
    grid : GridSpec
    wanted : set of str
        The ``key=value`` tags; each path's ``kind`` is the way's matching one.
    max_loop_cells, min_cells : int
        See :func:`polyline_cells`.

    Returns
    -------
    list of Trajectory
    """
    import shapely

    geoms = np.asarray(sel.geometry.array, dtype=object)
    parts, feat_of = shapely.get_parts(geoms, return_index=True)
    kinds = sel["kind"].to_numpy()
    tag_col = sel["tags"].to_numpy()
    ids = sel["osm_id"].to_numpy()
    otypes = sel["osm_type"].to_numpy()
    out: list[Trajectory] = []
    for k, p in _line_paths(parts, grid, max_loop_cells, min_cells):
        feat = int(feat_of[k])
        kind = _wanted_kind(str(kinds[feat]), tag_col[feat], wanted)
        out.append(Trajectory(p, f"osm {otypes[feat]} {ids[feat]}", kind))
    log.info(
        "%d OSM way(s) with %s -> %d cell path(s) on the grid",
        len(sel),
        ",".join(sorted(wanted)),
        len(out),
    )
    return out


def osm_way_trajectories(
    osm: OsmData,
    grid: GridSpec,
    tags: Iterable[tuple[str, str]] = DEFAULT_DEMO_TAGS,
    *,
    merge: bool = False,
    max_loop_cells: int = 12,
    min_cells: int = 2,
) -> list[Trajectory]:
    """Cell paths on ``grid`` of the OSM ways carrying one of ``tags``.

    Parameters
    ----------
    osm : OsmData
        From :func:`trailblazer.io.osm.read_osm`.
    grid : GridSpec
    tags : iterable of (key, value)
        E.g. :func:`parse_demo_tags` of ``"highway=track,path"``.
    merge : bool
        Join ways that continue one another (end to end, where no third way
        meets: :func:`shapely.line_merge`) into longer trajectories, whatever
        their tag; ``kind`` is then the tags joined by ``|``.
    max_loop_cells, min_cells : int
        See :func:`polyline_cells`.

    Returns
    -------
    list of Trajectory
        ``kind`` is the matching ``key=value``; parts off the grid are dropped.
    """
    wanted = {f"{k}={v}" for k, v in tags}
    if len(osm.features) == 0:
        return []
    sel = _matching_ways(osm, wanted)
    if len(sel) == 0:
        return []
    if merge:
        geoms = np.asarray(sel.geometry.array, dtype=object)
        return _merged_trajectories(geoms, grid, wanted, max_loop_cells, min_cells)
    return _separate_trajectories(sel, grid, wanted, max_loop_cells, min_cells)


# ---------------------------------------------------------------- segments
def path_length_m(cells: np.ndarray, cell_size_m: float) -> float:
    """Length of a cell path in metres (steps of 1 or √2 cells of ``cell_size_m``)."""
    a = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    if len(a) < 2:
        return 0.0
    return float(np.hypot(*np.diff(a, axis=0).T).sum() * cell_size_m)


def cut_segments(
    cells: np.ndarray,
    target_length_m: float,
    cell_size_m: float,
    *,
    min_length_m: float = 0.0,
) -> list[np.ndarray]:
    """Cut a cell path into consecutive segments of about ``target_length_m``.

    The path is cut into ``ceil(length / target)`` pieces of equal length (so
    every piece is at most ``target_length_m`` long, give or take one step);
    consecutive pieces share their boundary cell. Pieces shorter than
    ``min_length_m`` are dropped.

    Parameters
    ----------
    cells : ndarray (N, 2)
    target_length_m, cell_size_m : float
    min_length_m : float

    Returns
    -------
    list of ndarray (K, 2)

    Examples
    --------
    >>> p = np.column_stack([np.zeros(11, int), np.arange(11)])   # 10 steps of 30 m
    >>> [len(s) for s in cut_segments(p, 120.0, 30.0)]
    [4, 5, 4]
    """
    if not (target_length_m > 0 and cell_size_m > 0):
        raise InputError(
            f"segment length and cell size must be positive ({target_length_m}, {cell_size_m})"
        )
    a = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(a) < 2:
        return []
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(a, axis=0).T))]) * cell_size_m
    total = float(cum[-1])
    k = max(1, math.ceil(total / target_length_m - 1e-9))
    want = total * np.arange(1, k) / k
    cuts = np.clip(np.searchsorted(cum, want), 1, len(a) - 1)
    cuts = np.where(want - cum[cuts - 1] < cum[cuts] - want, cuts - 1, cuts)  # nearest cell
    idx = np.unique(np.concatenate([[0], cuts, [len(a) - 1]]))
    segs = [a[i : j + 1] for i, j in itertools.pairwise(idx)]
    return [s for s in segs if len(s) >= 2 and path_length_m(s, cell_size_m) >= min_length_m]


def as_cells(paths: Iterable[Any]) -> list[np.ndarray]:
    """The ``cells`` of :class:`Trajectory` objects (arrays pass through)."""
    return [np.asarray(p.cells if isinstance(p, Trajectory) else p, dtype=np.int64) for p in paths]
