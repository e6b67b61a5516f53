"""Per-cell aggregation of points on a grid: count, sum, mean, min, max.

Points are located on the grid with :meth:`trailblazer.grid.GridSpec.cell_index`
(the one place that converts world coordinates to cells, in one compiled pass
that also drops points off the grid); numba kernels then accumulate. Cell
``(i, j)`` holds the points with ``i <= row < i + 1`` and
``j <= col < j + 1``: a point exactly on the edge between two cells belongs to
the cell on its right/below in index space, and a point on the grid's last
edge is outside.

:class:`CellAccumulator` streams: call :meth:`~CellAccumulator.add` once per
chunk or tile and read the results at the end, so any number of tiles make one
seamless grid.

Examples
--------
>>> g = GridSpec.from_bounds((0, 0, 20, 10), 10, "EPSG:32632")
>>> acc = CellAccumulator(g, ("z",))
>>> acc.add(np.array([1.0, 2.0, 15.0]), np.array([5.0, 5.0, 5.0]), z=np.array([1.0, 3.0, 7.0]))
>>> acc.count().tolist()
[[2, 1]]
>>> acc.mean("z").tolist()
[[2.0, 7.0]]
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numba
import numpy as np

from trailblazer.errors import InputError
from trailblazer.grid import GridSpec

__all__ = ["CellAccumulator", "bin_points"]


@numba.njit(cache=True, nogil=True)
def _count_cells(idx: np.ndarray, count: np.ndarray) -> None:  # pragma: no cover - numba
    for k in range(idx.shape[0]):
        i = idx[k]
        if i >= 0:
            count[i] += 1


@numba.njit(cache=True, nogil=True)
def _acc_sum(idx: np.ndarray, v: np.ndarray, s: np.ndarray) -> None:  # pragma: no cover
    for k in range(idx.shape[0]):
        i = idx[k]
        if i >= 0:
            s[i] += v[k]


@numba.njit(cache=True, nogil=True)
def _acc_all(
    idx: np.ndarray, v: np.ndarray, s: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> None:  # pragma: no cover - numba
    for k in range(idx.shape[0]):
        i = idx[k]
        if i >= 0:
            x = v[k]
            s[i] += x
            if x < lo[i]:
                lo[i] = x
            if x > hi[i]:
                hi[i] = x


class CellAccumulator:
    """Streaming per-cell statistics of point values on a grid.

    Parameters
    ----------
    grid : GridSpec
        Target grid; points are in its CRS.
    names : iterable of str
        Names of the value channels passed to :meth:`add` as keyword arguments.
    minmax : bool
        Also keep per-cell minimum and maximum (a little slower).

    Notes
    -----
    Values are accumulated in float64. NaN values propagate into their cell's
    sum/mean; filter them out beforehand if that is not wanted.
    """

    def __init__(self, grid: GridSpec, names: Iterable[str] = (), *, minmax: bool = True) -> None:
        self.grid = grid
        self.names = tuple(names)
        if len(set(self.names)) != len(self.names):
            raise InputError(f"channel names are not unique: {self.names}")
        self.minmax = bool(minmax)
        n = grid.shape[0] * grid.shape[1]
        self._count = np.zeros(n, dtype=np.int64)
        self._sum = {k: np.zeros(n, dtype=np.float64) for k in self.names}
        self._min = {k: np.full(n, np.inf) for k in self.names} if minmax else {}
        self._max = {k: np.full(n, -np.inf) for k in self.names} if minmax else {}
        self.points_added = 0
        self.points_inside = 0

    def add(self, x: np.ndarray, y: np.ndarray, **values: np.ndarray) -> None:
        """Accumulate points.

        Parameters
        ----------
        x, y : ndarray, shape (n,)
            Coordinates in the grid's CRS. Points off the grid are ignored.
        **values : ndarray, shape (n,)
            One array per channel named at construction (all of them).
        """
        xa = np.asarray(x, dtype=np.float64).ravel()
        ya = np.asarray(y, dtype=np.float64).ravel()
        if xa.shape != ya.shape:
            raise InputError(f"x and y differ in length: {xa.shape} vs {ya.shape}")
        if set(values) != set(self.names):
            raise InputError(f"expected values {self.names}, got {tuple(values)}")
        vals = {}
        for k, v in values.items():
            va = np.asarray(v).ravel()
            if va.shape != xa.shape:
                raise InputError(
                    f"values {k!r} have {va.shape[0]} entries for {xa.shape[0]} points"
                )
            if va.dtype.kind not in "fiu":
                raise InputError(f"values {k!r} must be numeric, got {va.dtype}")
            vals[k] = va
        self._add_at(self.grid.cell_index(xa, ya), vals)

    def add_at(self, idx: np.ndarray, **values: np.ndarray) -> None:
        """Accumulate points already located: ``idx`` their flat cells (-1: not on the grid).

        A block of a larger grid locates points with the larger grid's
        :meth:`~trailblazer.grid.GridSpec.cell_index` (then shifts them into the block), so
        that a point on a cell edge falls in the same cell as on the whole grid.
        """
        ia = np.asarray(idx, dtype=np.int64).ravel()
        vals = {k: np.asarray(v).ravel() for k, v in values.items()}
        if set(vals) != set(self.names) or any(v.shape != ia.shape for v in vals.values()):
            raise InputError(f"expected values {self.names} of {ia.shape[0]} points")
        self._add_at(ia, vals)

    def _add_at(self, idx: np.ndarray, vals: dict[str, np.ndarray]) -> None:
        _count_cells(idx, self._count)
        for k, va in vals.items():
            if self.minmax:
                _acc_all(idx, va, self._sum[k], self._min[k], self._max[k])
            else:
                _acc_sum(idx, va, self._sum[k])
        self.points_added += idx.shape[0]
        self.points_inside = int(self._count.sum())

    # ---------------------------------------------------------------- results
    def _shape(self, a: np.ndarray) -> np.ndarray:
        return a.reshape(self.grid.shape)

    def _check(self, name: str) -> None:
        if name not in self._sum:
            raise KeyError(f"no channel {name!r}; channels are {self.names}")

    def count(self) -> np.ndarray:
        """Points per cell, int64 ``(rows, cols)``."""
        return self._shape(self._count.copy())

    def sum(self, name: str) -> np.ndarray:
        """Sum of a channel per cell, float64 ``(rows, cols)`` (0 where empty)."""
        self._check(name)
        return self._shape(self._sum[name].copy())

    def mean(self, name: str) -> np.ndarray:
        """Mean of a channel per cell, float64 ``(rows, cols)``, NaN where empty."""
        self._check(name)
        cnt = self._count
        out = np.full(cnt.shape, np.nan)
        np.divide(self._sum[name], cnt, out=out, where=cnt > 0)
        return self._shape(out)

    def _extreme(self, store: dict[str, np.ndarray], name: str) -> np.ndarray:
        self._check(name)
        if not self.minmax:
            raise InputError("this accumulator was made with minmax=False")
        out = store[name].copy()
        out[self._count == 0] = np.nan
        return self._shape(out)

    def min(self, name: str) -> np.ndarray:
        """Minimum of a channel per cell, NaN where empty."""
        return self._extreme(self._min, name)

    def max(self, name: str) -> np.ndarray:
        """Maximum of a channel per cell, NaN where empty."""
        return self._extreme(self._max, name)


def bin_points(
    grid: GridSpec,
    x: np.ndarray,
    y: np.ndarray,
    values: np.ndarray | None = None,
    *,
    stats: Iterable[str] = ("count", "mean"),
) -> dict[str, Any]:
    """One-shot per-cell statistics of points.

    Parameters
    ----------
    grid : GridSpec
    x, y : ndarray, shape (n,)
        Coordinates in the grid's CRS.
    values : ndarray, shape (n,), optional
        Needed for any statistic other than ``"count"``.
    stats : iterable of {"count", "sum", "mean", "min", "max"}

    Returns
    -------
    dict of str to ndarray, shape (rows, cols)
    """
    stats = tuple(stats)
    bad = set(stats) - {"count", "sum", "mean", "min", "max"}
    if bad:
        raise InputError(f"unknown statistics {sorted(bad)}")
    need_values = any(s != "count" for s in stats)
    if need_values and values is None:
        raise InputError(f"statistics {stats} need values")
    minmax = "min" in stats or "max" in stats
    acc = CellAccumulator(grid, ("v",) if need_values else (), minmax=minmax)
    if need_values:
        acc.add(x, y, v=np.asarray(values))
    else:
        acc.add(x, y)
    out: dict[str, Any] = {}
    for s in stats:
        out[s] = acc.count() if s == "count" else getattr(acc, s)("v")
    return out
