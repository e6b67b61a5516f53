"""LiDAR point chunks to feature grids: height, intensity, density, ground, slope.

Takes the :class:`~trailblazer.io.lidar.PointChunk` stream of
:func:`trailblazer.io.lidar.iter_lidar_points` (or any iterable of objects with
the same fields) and accumulates every chunk into one grid, so tiles join
seamlessly.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from trailblazer.errors import InputError, NoOverlapError
from trailblazer.features.binning import CellAccumulator
from trailblazer.features.terrain import fill_holes, slope_degrees
from trailblazer.grid import Bounds, GridSpec, Window
from trailblazer.raster import Raster

if TYPE_CHECKING:
    from trailblazer.io.lidar import PointChunk

__all__ = [
    "LIDAR_BANDS",
    "LidarSurvey",
    "grid_lidar",
    "grid_lidar_window",
    "intensity_bounds",
    "survey_lidar",
]

logger = logging.getLogger(__name__)

#: Bands of :func:`grid_lidar`, in order.
LIDAR_BANDS = ("height", "intensity", "count", "density", "ground", "slope")

GROUND_CLASS = 2
#: First halo of a block, cells (:func:`grid_lidar_window`): the ground's holes under most
#: roofs and canopies are filled from within it, so a block reads its tiles once.
LIDAR_HALO = 32


@dataclass
class _Read:
    """What a stream of point chunks read, on the grid or not.

    Attributes
    ----------
    imax : float
        Largest intensity read (``-inf`` without points).
    read : int
        Points read (after the reader's ``bounds``).
    datums : set of str
        Vertical datums the chunks name.
    """

    imax: float = -np.inf
    read: int = 0
    datums: set[str] = field(default_factory=set)

    def count(self, ch: PointChunk) -> bool:
        """Add ``ch`` to the counts; False when it holds no point."""
        seen = getattr(ch, "intensity_max_read", None)
        if seen is not None:
            self.imax = max(self.imax, float(seen))
        if len(ch) == 0:
            return False
        self.read += len(ch)
        self.imax = max(self.imax, float(np.max(ch.intensity)))
        if ch.vertical_datum:
            self.datums.add(ch.vertical_datum)
        return True


@dataclass
class _Sums:
    """Per-cell sums of a point stream.

    Attributes
    ----------
    acc : CellAccumulator
        All points: ``z`` (m) and ``intensity``.
    gacc : CellAccumulator
        Ground points (class 2): ``z`` (m).
    seen : _Read
        What the stream read.
    """

    acc: CellAccumulator
    gacc: CellAccumulator
    seen: _Read = field(default_factory=_Read)


def _accumulate(chunks: Iterable[PointChunk], grid: GridSpec) -> _Sums:
    """Add every chunk's points to per-cell accumulators on ``grid``.

    Raises
    ------
    NoOverlapError
        If no point falls on the grid.
    """
    s = _Sums(
        CellAccumulator(grid, ("z", "intensity"), minmax=False),
        CellAccumulator(grid, ("z",), minmax=False),
    )
    for ch in chunks:
        if not s.seen.count(ch):
            continue
        s.acc.add(ch.x, ch.y, z=ch.z, intensity=ch.intensity)
        g = ch.classification == GROUND_CLASS
        if g.any():
            s.gacc.add(ch.x[g], ch.y[g], z=ch.z[g])
    if s.acc.points_inside == 0:
        raise _no_points(s.seen.read, grid)
    return s


def _no_points(read: int, grid: GridSpec) -> NoOverlapError:
    return NoOverlapError(
        f"no LiDAR points fall on the grid ({read} points read, grid {grid.bounds})"
    )


def intensity_bounds(
    intensity_range: tuple[float, float] | None, imax: float
) -> tuple[float, float]:
    """``(lo, hi)`` of the intensity mapped to 0..1: ``intensity_range``, or ``(0, imax)``.

    Raises
    ------
    InputError
        If the range is empty.
    """
    if intensity_range is None:
        intensity_range = (0.0, imax if imax > 0 else 1.0)
    lo, hi = (float(v) for v in intensity_range)
    if not (hi > lo and math.isfinite(hi) and math.isfinite(lo)):
        raise InputError(
            f"intensity range {lo:g} to {hi:g} is empty: the raw intensity that maps to 1 "
            f"(--intensity-max) must be a finite number above the one that maps to 0 ({lo:g})"
        )
    return lo, hi


def grid_lidar(
    chunks: Iterable[PointChunk],
    grid: GridSpec,
    *,
    intensity_range: tuple[float, float] | None = None,
    fill_max_distance_cells: float | None = None,
) -> Raster:
    """Grid LiDAR points into feature bands.

    Parameters
    ----------
    chunks : iterable of PointChunk
        Points in the grid's CRS, z in metres.
    grid : GridSpec
    intensity_range : (lo, hi), optional
        Sensor intensity range mapped to 0..1. Default ``(0, max)`` with ``max``
        the largest intensity of all input points (also those off the grid).
    fill_max_distance_cells : float, optional
        Limit for filling ground holes (default: fill every hole inside the
        data footprint).

    Returns
    -------
    Raster
        float32 bands :data:`LIDAR_BANDS`:

        - ``height``: mean z of all points (m), NaN where no points;
        - ``intensity``: mean intensity scaled by the range, clipped to 0..1;
        - ``count``: points per cell (0, not NaN, where empty);
        - ``density``: points per square metre (per-row cell areas on geographic grids);
        - ``ground``: mean z of ground points (class 2) when the data has any,
          else of all points, with holes filled (nearest) inside the data
          footprint (cells with points, plus enclosed empty areas); NaN outside;
        - ``slope``: degrees, from ``ground``.

        Tags: ``vertical_datum``, ``units``, ``intensity_range``, ``point_count``
        (points on the grid), ``points_read``, ``ground_source``.

    Raises
    ------
    NoOverlapError
        If no point falls on the grid.
    InputError
        If the intensity range is empty.
    """
    s = _accumulate(chunks, grid)
    lo, hi = intensity_bounds(intensity_range, s.seen.imax)
    ground_class = s.gacc.points_inside > 0
    if not ground_class:
        logger.info("no ground-classified points on the grid; ground = mean height")
    raw = _lidar_layers(s, ground_class, lo, hi, grid.cell_sizes_m())
    footprint = ndimage.binary_fill_holes(raw["count"] > 0)
    ground = _filled_ground(raw["ground"], footprint, fill_max_distance_cells)
    data = _band_stack(raw, ground, slope_degrees(ground, grid))
    tags = _lidar_tags(
        s.seen.datums, lo, hi, s.acc.points_inside, s.gacc.points_inside, s.seen.read, ground_class
    )
    return Raster(data, grid, LIDAR_BANDS, float("nan"), tags)


def _lidar_layers(
    s: _Sums, ground_class: bool, lo: float, hi: float, cell_sizes: tuple[np.ndarray, np.ndarray]
) -> dict[str, np.ndarray]:
    """The cell-by-cell layers of accumulated points (float64): ``height``, ``intensity``,
    ``count``, ``density`` and ``ground`` before its holes are filled (class-2 points when
    the grid has any, else all points). ``cell_sizes`` are the grid's (dx, dy) per row."""
    count = s.acc.count()
    height = s.acc.mean("z")
    dx, dy = cell_sizes
    return {
        "height": height,
        "intensity": np.clip((s.acc.mean("intensity") - lo) / (hi - lo), 0.0, 1.0),
        "count": count.astype(np.float64),
        "density": count / (dx * dy)[:, None],
        "ground": s.gacc.mean("z") if ground_class else height,
    }


def _filled_ground(
    raw: np.ndarray, footprint: np.ndarray, fill_max_distance_cells: float | None = None
) -> np.ndarray:
    """The ground surface: holes filled (nearest) inside the data footprint, NaN outside."""
    ground = fill_holes(raw, max_distance_cells=fill_max_distance_cells)
    ground[~footprint] = np.nan
    return ground


def _band_stack(raw: dict[str, np.ndarray], ground: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """The float32 bands :data:`LIDAR_BANDS` from the layers of :func:`_lidar_layers`."""
    bands = {**raw, "ground": ground, "slope": slope}
    return np.stack([bands[b] for b in LIDAR_BANDS]).astype(np.float32)


def _lidar_tags(
    datums: set[str], lo: float, hi: float, inside: int, ground: int, read: int, ground_class: bool
) -> dict[str, str]:
    """The tags of :func:`grid_lidar` (see there)."""
    return {
        "vertical_datum": ", ".join(sorted(datums)) if datums else "unknown",
        "units": "height,ground: m; intensity: 0-1; count: points; density: points/m2; "
        "slope: degrees",
        "intensity_range": f"{lo:g},{hi:g}",
        "point_count": str(inside),
        "ground_point_count": str(ground),
        "points_read": str(read),
        "ground_source": "class 2" if ground_class else "all points (no ground class)",
    }


# ------------------------------------------------------------------ block by block
@dataclass(frozen=True)
class LidarSurvey:
    """What every block of a LiDAR grid takes from all the points (:func:`survey_lidar`).

    Attributes
    ----------
    grid : GridSpec
        The whole grid.
    lo, hi : float
        The intensity range mapped to 0..1.
    ground_class : bool
        Whether the grid has ground points (class 2): the ground surface is theirs, else
        that of all points.
    footprint_bits : ndarray of uint8, shape (rows, ceil(cols / 8))
        The data footprint (cells with points plus the empty areas they enclose), one bit
        a cell (:func:`numpy.packbits` of each row): 12.5 MB for 10^8 cells.
    tags : dict of str to str
        The tags of :func:`grid_lidar` on the whole grid.
    """

    grid: GridSpec
    lo: float
    hi: float
    ground_class: bool
    footprint_bits: np.ndarray
    tags: dict[str, str]

    def footprint(self, window: Window) -> np.ndarray:
        """The footprint's cells of ``window``, bool (height, width)."""
        rows, cols = window.slices
        bits = np.unpackbits(self.footprint_bits[rows], axis=1, count=self.grid.shape[1])
        return bits[:, cols].astype(bool)


def survey_lidar(
    chunks: Iterable[PointChunk],
    grid: GridSpec,
    *,
    intensity_range: tuple[float, float] | None = None,
) -> LidarSurvey:
    """One pass over every point for what :func:`grid_lidar_window` cannot see in a block.

    The intensity range (its default is the largest intensity read), whether the grid has
    ground points, the footprint (whose enclosed holes are filled) and the counts of the
    tags are properties of all the points; this pass holds one byte a cell while it
    fills the footprint's holes, and keeps a bit a cell.

    Raises
    ------
    NoOverlapError
        If no point falls on the grid.
    InputError
        If the intensity range is empty.
    """
    rows, cols = grid.shape
    has = np.zeros(rows * cols, dtype=bool)
    seen = _Read()
    inside, ground = 0, 0
    for ch in chunks:
        if not seen.count(ch):
            continue
        idx = grid.cell_index(ch.x, ch.y)
        on = idx >= 0
        has[idx[on]] = True
        inside += int(np.count_nonzero(on))
        ground += int(np.count_nonzero(on & (ch.classification == GROUND_CLASS)))
    if inside == 0:
        raise _no_points(seen.read, grid)
    lo, hi = intensity_bounds(intensity_range, seen.imax)
    footprint = ndimage.binary_fill_holes(has.reshape(rows, cols))
    del has
    tags = _lidar_tags(seen.datums, lo, hi, inside, ground, seen.read, ground > 0)
    return LidarSurvey(grid, lo, hi, ground > 0, np.packbits(footprint, axis=1), tags)


def grid_lidar_window(
    read_points: Callable[[Bounds], Iterable[PointChunk]],
    survey: LidarSurvey,
    window: Window,
    *,
    halo: int = LIDAR_HALO,
) -> Raster:
    """:func:`grid_lidar`'s bands of the cells of ``window``, from the points near it.

    Bitwise the whole grid's cells (tested on the BCTS tiles): points are located by the
    whole grid's :meth:`~trailblazer.grid.GridSpec.cell_index` and summed in the order
    they are read, the global facts come from ``survey``, and the halo read round the
    window grows (doubling from ``halo`` cells) until every filled ground
    cell the window's slopes read (the window and a cell round it) is certified: its
    nearest ground cell lies nearer than any cell outside the halo (strictly, so that
    ties are decided among the same cells). Each growth reads the points again.

    Parameters
    ----------
    read_points : callable
        ``read_points(bounds)``: the point chunks of the files meeting ``bounds`` (the
        grid's CRS), e.g. :func:`trailblazer.io.lidar.iter_lidar_points` with ``bounds``.
    survey : LidarSurvey
    window : Window
        Cells of ``survey.grid``.
    halo : int
        The first halo, cells (at least 1).

    Returns
    -------
    Raster
        :data:`LIDAR_BANDS` on ``survey.grid.subgrid(window)``, with the survey's tags.
    """
    grid = survey.grid
    halo = max(1, int(halo))
    dx, dy = grid.cell_sizes_m()
    # the slope stencil reads the ground one cell round the window: certify those too
    stencil = window.grown(1, grid.shape)
    while True:
        outer = window.grown(halo, grid.shape)
        sub = grid.subgrid(outer)
        s = _accumulate_window(read_points(sub.bounds), grid, outer)
        sizes = (dx[outer.slices[0]], dy[outer.slices[0]])
        raw = _lidar_layers(s, survey.ground_class, survey.lo, survey.hi, sizes)
        footprint = survey.footprint(outer)
        if _fill_certain(raw["ground"], footprint, stencil.relative_to(outer), outer, grid.shape):
            break
        halo *= 2
    ground = _filled_ground(raw["ground"], footprint)
    core = window.relative_to(outer).slices
    data = _band_stack(raw, ground, slope_degrees(ground, sub))[(slice(None), *core)]
    return Raster(data, grid.subgrid(window), LIDAR_BANDS, float("nan"), dict(survey.tags))


def _accumulate_window(chunks: Iterable[PointChunk], grid: GridSpec, window: Window) -> _Sums:
    """:func:`_accumulate` onto the cells of ``window`` of ``grid``, points located on
    ``grid`` (so that a point on a cell edge lands where it does on the whole grid)."""
    sub = grid.subgrid(window)
    s = _Sums(
        CellAccumulator(sub, ("z", "intensity"), minmax=False),
        CellAccumulator(sub, ("z",), minmax=False),
    )
    cols = grid.shape[1]
    for ch in chunks:
        if len(ch) == 0:
            continue
        idx = grid.cell_index(ch.x, ch.y)
        r, c = idx // cols - window.row_off, idx % cols - window.col_off
        on = (idx >= 0) & (r >= 0) & (r < window.height) & (c >= 0) & (c < window.width)
        local = np.where(on, r * window.width + c, -1)
        s.acc.add_at(local, z=ch.z, intensity=ch.intensity)
        g = ch.classification == GROUND_CLASS
        if g.any():
            s.gacc.add_at(local[g], z=ch.z[g])
    return s


def _fill_certain(
    raw: np.ndarray, footprint: np.ndarray, inner: Window, outer: Window, shape: tuple[int, int]
) -> bool:
    """Whether filling ``raw``'s holes on ``outer`` gives ``inner``'s cells as on the whole grid.

    A cell to fill (in the footprint, no ground of its own) takes its nearest ground cell;
    one outside ``outer`` lies at least as far as the nearest open side of ``outer`` (a
    side that is not the grid's edge), so a nearest cell strictly nearer than that is the
    whole grid's too.
    """
    ok = np.isfinite(raw)
    need = footprint[inner.slices] & ~ok[inner.slices]
    if not need.any():
        return True
    r, c = np.nonzero(need)
    r, c = r + inner.row_off, c + inner.col_off
    reach = np.full(r.shape, np.inf)
    if outer.row_off > 0:
        reach = np.minimum(reach, r + 1)
    if outer.row_off + outer.height < shape[0]:
        reach = np.minimum(reach, outer.height - r)
    if outer.col_off > 0:
        reach = np.minimum(reach, c + 1)
    if outer.col_off + outer.width < shape[1]:
        reach = np.minimum(reach, outer.width - c)
    if not ok.any():
        return bool(np.all(np.isinf(reach)))
    dist = ndimage.distance_transform_edt(~ok)
    return bool(np.all(dist[r, c] < reach))
