"""A costmap GeoTIFF read by window, for planning on maps larger than memory.

:class:`CostmapFile` opens a costmap (a COG or any GeoTIFF; tiled ones read fastest) without
reading its cells. Planning code then reads what it needs: every cell straight into the padded
float32 array of the exact planner (:meth:`CostmapFile.read_padded`, no second copy of the
map), block aggregates for a coarse plan (:meth:`CostmapFile.block_stats`), or the cells of a
corridor (:meth:`CostmapFile.read_rows`). Each read applies the costmap rules of
:func:`trailblazer.planning.route.plan_route` to the cells it returns: no-data and NaN are
impassable (or cost ``unknown_cost``), negative costs and passable cells of cost 0 are refused.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
import rasterio
from rasterio.errors import RasterioIOError
from rasterio.windows import Window as RioWindow

from trailblazer.errors import InputError, InputFileError
from trailblazer.grid import GridSpec, Window, parse_crs
from trailblazer.io.geotiff import (
    WHOLE_READ_CACHE_BYTES,
    beyond_float32,
    open_raster,
    unreadable_pixels,
)
from trailblazer.planning.layout import Layout
from trailblazer.planning.search import cost_band_of, negative_cost_problem
from trailblazer.semantic import apply_unknown_policy, check_unknown_cost

__all__ = ["CostmapFile"]

#: Rows read at once when a file is scanned whole (rounded up to the file's block height).
_STRIP_ROWS = 512


@dataclass(frozen=True)
class CostmapFile:
    """A costmap GeoTIFF on disk: its grid, its cost band and how it is laid out.

    Attributes
    ----------
    path : Path
        The file.
    grid : GridSpec
        Its grid (rows, cols, CRS, transform).
    band : int
        1-based index of the cost band.
    band_name : str
    nodata : float or None
        The band's no-data value.
    block_rows, block_cols : int
        The file's block (tile or strip) shape; reads aligned to it decode each block once.
    unknown_cost : float or None
        Cost given to no-data cells (None: impassable).
    """

    path: Path
    grid: GridSpec
    band: int
    band_name: str
    nodata: float | None
    block_rows: int
    block_cols: int
    unknown_cost: float | None = None

    @classmethod
    def open(
        cls,
        path: str | os.PathLike[str],
        band: str | None = None,
        *,
        unknown_cost: float | None = None,
    ) -> CostmapFile:
        """Describe a costmap file (reads its header only).

        Parameters
        ----------
        path : path-like
        band : str, optional
            The cost band's name; default: the only band, or the band named ``cost``.
        unknown_cost : float, optional
            Cost of no-data cells (default: impassable).

        Raises
        ------
        InputFileError
            Not a raster, no CRS, or no such band.
        """
        p = Path(path)
        with open_raster(p, kind="a costmap GeoTIFF") as ds:
            if ds.crs is None:
                raise InputFileError(p, "raster has no CRS (georeferencing is missing)")
            names = [d if d else f"band{i + 1}" for i, d in enumerate(ds.descriptions)]
            idx = _band_index(p, names, band)
            grid = GridSpec(parse_crs(ds.crs, what=str(p)), ds.transform, (ds.height, ds.width))
            brows, bcols = ds.block_shapes[idx - 1]
            nodata = ds.nodatavals[idx - 1]
        try:
            check_unknown_cost(unknown_cost)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        return cls(p, grid, idx, names[idx - 1], nodata, int(brows), int(bcols), unknown_cost)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the grid."""
        return self.grid.shape

    # ------------------------------------------------------------------ reads
    def read(self, window: Window) -> np.ndarray:
        """The costs of one window, float32, ``inf`` = impassable (the planning rules applied).

        Raises
        ------
        InputFileError
            Unreadable pixels, negative costs, or passable cells of cost 0 (naming the cell).
        """
        with self.reader() as read:
            return read(window)

    @contextlib.contextmanager
    def reader(self) -> Iterator[Callable[[Window], np.ndarray]]:
        """:meth:`read` of many windows on one open file (a scan opens it once, not per strip)."""
        # GDAL decodes the window's blocks on every core (2x on 2 cores for deflate). Its
        # block cache is kept small: a scan decodes each block once, and the default (5 %
        # of RAM) only held copies, 0.6 GB of the exact planner's peak at 16384² here.
        with (
            rasterio.Env(GDAL_NUM_THREADS="ALL_CPUS", GDAL_CACHEMAX=WHOLE_READ_CACHE_BYTES),
            open_raster(self.path, kind="a costmap GeoTIFF") as ds,
        ):

            def read(window: Window) -> np.ndarray:
                rio = RioWindow(window.col_off, window.row_off, window.width, window.height)  # type: ignore[no-untyped-call]
                try:
                    raw = ds.read(self.band, window=rio)
                except RasterioIOError as exc:
                    raise unreadable_pixels(self.path, exc) from exc
                return self._costs(raw, window)

            yield read

    def scan(self, windows: Iterable[Window]) -> Iterator[tuple[Window, np.ndarray]]:
        """:meth:`read` of each window in turn, the next one decoded while the caller works.

        One thread reads ahead by one window (GDAL's decoding and the checks release the
        GIL), so the caller's work on a window overlaps the next one's decoding (a scan of
        block sums over 16384² cells: 1.1-1.3x faster); memory is two windows.
        """
        todo = iter(windows)
        with self.reader() as read, ThreadPoolExecutor(max_workers=1) as ahead:
            win = next(todo, None)
            job = ahead.submit(read, win) if win is not None else None
            try:
                while win is not None and job is not None:
                    cost = job.result()
                    nxt = next(todo, None)
                    job = ahead.submit(read, nxt) if nxt is not None else None
                    yield win, cost
                    win = nxt
            finally:
                if job is not None:
                    job.cancel()

    def strips(self, rows: int = _STRIP_ROWS) -> Iterator[Window]:
        """Full-width windows of about ``rows`` rows, aligned to the file's blocks, top down."""
        step = max(1, math.ceil(rows / self.block_rows)) * self.block_rows
        h, w = self.shape
        for r0 in range(0, h, step):
            yield Window(r0, 0, min(step, h - r0), w)

    def read_padded(self, layout: Layout | None = None) -> tuple[np.ndarray, Layout]:
        """Every cell, read strip by strip into the exact planner's padded float32 array.

        Parameters
        ----------
        layout : Layout, optional
            The array's order (:mod:`trailblazer.planning.layout`); default tiles.

        Returns
        -------
        costp : ndarray of float32, shape (layout.size,)
            The map's only copy in memory, ``inf`` where impassable and around the grid.
        layout : Layout
        """
        layout = Layout(self.shape) if layout is None else layout
        if layout.shape != self.shape:
            raise ValueError(f"layout of a {layout.shape} grid for a {self.shape} costmap")
        costp = layout.full(np.inf, np.float32)
        for win, cost in self.scan(self.strips()):
            layout.put_rows(costp, win.row_off, cost)
        return costp, layout

    def block_stats(self, factor: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per block of ``factor × factor`` cells: mean and least passable cost, passable share.

        One scan of the file.

        Parameters
        ----------
        factor : int
            Block side in cells (edge blocks may be smaller).

        Returns
        -------
        mean : ndarray of float64, shape (ceil(H / factor), ceil(W / factor))
            Mean cost of the block's passable cells (``inf`` when it has none).
        passable : ndarray of float64, same shape
            Share of the block's cells that are passable, in [0, 1].
        least : ndarray of float64, same shape
            The block's smallest passable cost (``inf`` when it has none).
        """
        h, w = self.shape
        ch, cw = -(-h // factor), -(-w // factor)
        total = np.zeros((ch, cw))
        count = np.zeros((ch, cw))
        cells = np.zeros((ch, cw))
        least = np.full((ch, cw), np.inf)
        strips = self.strips(math.lcm(factor, self.block_rows))
        for win, cost in self.scan(strips):
            _block_accumulate(cost, win.row_off, factor, total, count, cells, least)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(count > 0, total / np.maximum(count, 1), np.inf)
        return mean, count / cells, least

    def read_rows(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """The cells of row ``r`` from column ``lo[r]`` to ``hi[r]`` (inclusive), concatenated.

        Rows with ``hi < lo`` hold nothing. Reads go strip by strip over each strip's column
        span, so memory stays near the cells returned plus one strip of that span.

        Returns
        -------
        ndarray of float32, shape (sum(max(hi - lo + 1, 0)),)
        """
        if len(lo) != self.shape[0] or len(hi) != self.shape[0]:
            raise InputError(f"column spans for {len(lo)} rows; the costmap has {self.shape[0]}")
        widths = np.maximum(hi - lo + 1, 0)
        out = np.empty(int(widths.sum()), dtype=np.float32)
        starts = np.concatenate([[0], np.cumsum(widths)[:-1]])
        for win, part in self.scan(self._spans(lo, hi, widths)):
            for r in range(win.row_off, win.row_off + win.height):
                if widths[r] > 0:
                    c0 = win.col_off
                    out[starts[r] : starts[r] + widths[r]] = part[
                        r - win.row_off, lo[r] - c0 : hi[r] - c0 + 1
                    ]
        return out

    def _spans(self, lo: np.ndarray, hi: np.ndarray, widths: np.ndarray) -> Iterator[Window]:
        """Per strip of the file's block rows holding cells of ``lo … hi``: its column span."""
        for win in self.strips(self.block_rows):
            rs = np.arange(win.row_off, win.row_off + win.height)
            rs = rs[widths[rs] > 0]
            if len(rs) > 0:
                c0, c1 = int(lo[rs].min()), int(hi[rs].max())
                yield Window(win.row_off, c0, win.height, c1 - c0 + 1)

    # ------------------------------------------------------------------ rules
    def _costs(self, raw: np.ndarray, window: Window) -> np.ndarray:
        """Raw band values → planning costs (the rules of ``plan_route``), checked."""
        if raw.dtype == np.float64:  # float32 would make them inf (impassable), silently
            self._refuse(
                beyond_float32(raw),
                raw,
                window,
                "cost(s) beyond float32's range (3.4e38), in which costmap files are planned "
                "(they would become impassable): rescale the costs",
            )
        cost = raw.astype(np.float32, copy=False)
        if (self.nodata is None or math.isnan(self.nodata)) and _all_positive(cost):
            return cost  # no unknown, negative or zero cell: nothing to apply or refuse
        unknown = np.isnan(cost)
        if self.nodata is not None and not math.isnan(self.nodata):
            unknown |= raw == self.nodata
        if unknown.any():
            cost = apply_unknown_policy(cost, unknown, self.unknown_cost)
        problem = negative_cost_problem(cost, (window.row_off, window.col_off))
        if problem:
            raise InputFileError(self.path, f"band {self.band_name!r} has {problem}")
        self._refuse(
            cost == 0,
            cost,
            window,
            "cell(s) of cost 0: a path through them costs nothing, so the route there would "
            "be arbitrary; costs must be positive",
        )
        return cost

    def _refuse(self, bad: np.ndarray, cost: np.ndarray, window: Window, why: str) -> None:
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise InputFileError(
                self.path,
                f"band {self.band_name!r} has {why} (e.g. {float(cost[r, c])!r} at row "
                f"{window.row_off + r}, col {window.col_off + c})",
            )


def _band_index(path: Path, names: list[str], band: str | None) -> int:
    """1-based index of the cost band (the rule of :func:`.search.cost_band`)."""
    try:
        name = cost_band_of(names, band)
    except InputError as exc:
        raise InputFileError(path, str(exc)) from None
    if name not in names:
        raise InputFileError(path, f"no band {name!r}; bands are {names}")
    return names.index(name) + 1


@numba.njit(cache=True, nogil=True)
def _all_positive(cost: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Whether every cell of a 2-D array is > 0 (``inf`` is; NaN, negatives and 0 are not):
    one pass where the rules' numpy checks take five."""
    for i in range(cost.shape[0]):
        for j in range(cost.shape[1]):
            if not cost[i, j] > 0:
                return False
    return True


@numba.njit(cache=True, nogil=True)
def _block_accumulate(
    cost: np.ndarray,
    row_off: int,
    factor: int,
    total: np.ndarray,
    count: np.ndarray,
    cells: np.ndarray,
    least: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Add a strip's passable costs, passable cells and cells to their blocks' sums, and
    lower each block's least cost to the strip's.

    One pass without temporaries (numpy's reshape-and-sum needs several strip-sized arrays);
    each row's run of cells in a block is summed before its block is updated
    (:func:`_run_sums`).
    """
    w = cost.shape[1]
    for i in range(cost.shape[0]):
        br = (row_off + i) // factor
        for bc in range((w + factor - 1) // factor):
            j0 = bc * factor
            j1 = min(j0 + factor, w)
            t, k, low = _run_sums(cost, i, j0, j1)
            cells[br, bc] += j1 - j0
            total[br, bc] += t
            count[br, bc] += k
            if low < least[br, bc]:
                least[br, bc] = low


@numba.njit(inline="always", cache=True)
def _run_sums(cost: np.ndarray, i: int, j0: int, j1: int) -> tuple[float, int, float]:
    """Sum, count and least of the passable (finite) costs ``cost[i, j0:j1]``.

    Four running sums in a fixed order, without branches: four times the throughput of one
    sum's chain of additions (a scan of 16384² spent 1.6 s here), and the same result on
    every machine, which a compiler's reordering (``fastmath``) would not promise.
    """
    t0 = t1 = t2 = t3 = 0.0
    k = 0
    low = np.inf  # an impassable cell (inf) never lowers it
    j = j0
    while j + 4 <= j1:
        v0, v1 = np.float64(cost[i, j]), np.float64(cost[i, j + 1])
        v2, v3 = np.float64(cost[i, j + 2]), np.float64(cost[i, j + 3])
        t0 += v0 if v0 < np.inf else 0.0
        t1 += v1 if v1 < np.inf else 0.0
        t2 += v2 if v2 < np.inf else 0.0
        t3 += v3 if v3 < np.inf else 0.0
        k += int(v0 < np.inf) + int(v1 < np.inf) + int(v2 < np.inf) + int(v3 < np.inf)
        low = min(low, min(v0, v1), min(v2, v3))
        j += 4
    while j < j1:
        v = np.float64(cost[i, j])
        t0 += v if v < np.inf else 0.0
        k += int(v < np.inf)
        low = min(low, v)
        j += 1
    return (t0 + t1) + (t2 + t3), k, low
