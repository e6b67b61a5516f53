"""Where the exact planner keeps a grid's cells in its flat arrays: row-major, or in tiles.

The planner's arrays (costs, distances, parents) hold the padded grid: the ``(H, W)`` cells and a
one-cell border of ``inf`` around them (see :mod:`trailblazer.planning._kernels`). A
:class:`Layout` says in which order: row-major (what the incremental planner and the field
kernels read), or in tiles of 64 × 64 cells, which the path searches of :mod:`.search` use
(faster on every size measured, 1.3–1.4× at 16384²; the kernels' module docstring says why).

The order itself is one function, :func:`trailblazer.planning._kernels._node_of` (and its
inverse ``_cell_of``), compiled for the kernels; this module calls them on arrays, and moves
whole rows in and out with reshapes that tests check against them.
Grid cells here are unpadded ``(row, col)``; flat indices and ``padded_cell`` are padded.
"""

from __future__ import annotations

import itertools
import os
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from trailblazer.planning import _kernels as K

#: Tiles of ``2**TILE_SHIFT`` squared cells (64²: 32 KiB of float64 distances a tile).
TILE_SHIFT = 6
#: Arrays of at least this many bytes are filled by :func:`filled` on several threads.
PARALLEL_FILL_BYTES = 1 << 27


def filled(n: int, value: float, dtype: npt.DTypeLike = np.float64) -> np.ndarray:
    """``np.full(n, value, dtype)``, filled in parts on up to 4 threads when it is large.

    The first touch of a fresh array is the kernel mapping its pages, serial in one thread:
    at 16384² the planner's 3.5 GB of arrays took about 3.5 s here. numpy's ``fill``
    releases the GIL, so threads filling their own parts map the pages side by side
    (written by hand: numpy has no threaded fill).
    """
    out = np.empty(n, dtype=dtype)
    parts = min(4, os.cpu_count() or 1, max(1, out.nbytes // PARALLEL_FILL_BYTES))
    if parts == 1:
        out.fill(value)
        return out
    bounds = np.linspace(0, n, parts + 1).astype(np.int64)
    chunks = [out[a:b] for a, b in itertools.pairwise(bounds.tolist())]
    threads = [threading.Thread(target=c.fill, args=(value,)) for c in chunks[1:]]
    for t in threads:
        t.start()
    chunks[0].fill(value)
    for t in threads:
        t.join()
    return out


@dataclass(frozen=True)
class Layout:
    """The order of a padded ``(H, W)`` grid's cells in the planner's flat arrays.

    Attributes
    ----------
    shape : (int, int)
        The grid's ``(H, W)``, unpadded.
    shift : int
        0: row-major; else tiles of ``2**shift`` × ``2**shift`` cells.
    """

    shape: tuple[int, int]
    shift: int = TILE_SHIFT

    @classmethod
    def row_major(cls, shape: tuple[int, int]) -> Layout:
        """The row-major layout of an ``(H, W)`` grid."""
        return cls((int(shape[0]), int(shape[1])), 0)

    @property
    def padded(self) -> tuple[int, int]:
        """Rows and columns of the padded grid, rounded up to whole tiles."""
        h, w = self.shape[0] + 2, self.shape[1] + 2
        if self.shift == 0:
            return h, w
        t = 1 << self.shift
        return -(-h // t) * t, -(-w // t) * t

    @property
    def stride(self) -> int:
        """The kernels' ``stride``: the padded width (row-major) or the tiles in a row."""
        return self.padded[1] >> self.shift

    @property
    def size(self) -> int:
        """Length of a flat array in this layout."""
        hp, wp = self.padded
        return hp * wp

    def full(self, value: float, dtype: npt.DTypeLike = np.float64) -> np.ndarray:
        """A flat array of this layout holding ``value`` everywhere (:func:`filled`)."""
        return filled(self.size, value, dtype)

    def index(self, cells: npt.ArrayLike) -> np.ndarray:
        """Flat indices of grid cells.

        Parameters
        ----------
        cells : array_like of int, shape (N, 2) or (2,)
            Unpadded ``(row, col)``.

        Returns
        -------
        ndarray of int64, shape (N,) (or a 0-d array for one cell)
        """
        rc = np.asarray(cells, dtype=np.int64)
        out: np.ndarray = K._node_of(rc[..., 0] + 1, rc[..., 1] + 1, self.stride, self.shift)
        return out

    def padded_cell(self, u: int) -> tuple[int, int]:
        """Padded ``(row, col)`` of the flat index ``u``."""
        r, c = K.cell_of(int(u), self.stride, self.shift)
        return int(r), int(c)

    def cells(self, idx: npt.ArrayLike) -> np.ndarray:
        """Unpadded ``(row, col)`` of flat indices, ``(N, 2)`` int64."""
        r, c = K._cell_of(np.asarray(idx, dtype=np.int64), self.stride, self.shift)
        return np.stack([r - 1, c - 1], axis=-1).astype(np.int64)

    def _tiles(self, flat: np.ndarray) -> np.ndarray:
        """``flat`` as ``(tile rows, T, tiles a row, T)``: padded row ``tr * T + i``, column
        ``tc * T + j`` at ``[tr, i, tc, j]`` (a strided view, no copy)."""
        t = 1 << self.shift
        hp, wp = self.padded
        return flat.reshape(hp // t, wp // t, t, t).transpose(0, 2, 1, 3)

    def put_rows(self, flat: np.ndarray, row: int, rows: np.ndarray) -> None:
        """Write the grid rows ``row ...`` (``rows``, shape ``(n, W)``) into ``flat``."""
        h, w = self.shape
        n = rows.shape[0]
        if rows.shape != (n, w) or not 0 <= row <= h - n:
            raise ValueError(f"rows of shape {rows.shape} at row {row} do not fit a grid {h} x {w}")
        if self.shift == 0:
            flat.reshape(self.padded)[row + 1 : row + 1 + n, 1 : w + 1] = rows
            return
        t = 1 << self.shift
        tiles = self._tiles(flat)
        pr = row + 1  # padded row of rows[0]
        while n > 0:
            tr, i = divmod(pr, t)
            k = min(n, t - i)
            band = tiles[tr, i : i + k].reshape(k, -1)  # a copy: tiles' rows are not contiguous
            band[:, 1 : w + 1] = rows[:k]
            tiles[tr, i : i + k] = band.reshape(k, tiles.shape[2], t)
            rows, n, pr = rows[k:], n - k, pr + k

    def to_grid(self, flat: np.ndarray) -> np.ndarray:
        """The ``(H, W)`` grid of a flat array (a copy)."""
        h, w = self.shape
        if self.shift == 0:
            return flat.reshape(self.padded)[1 : h + 1, 1 : w + 1].copy()
        tiles = self._tiles(flat)
        hp, wp = self.padded
        grid: np.ndarray = tiles.reshape(hp, wp)[1 : h + 1, 1 : w + 1]
        return grid

    def view(self, flat: np.ndarray) -> Any:
        """The grid's cells of ``flat`` indexed as an ``(H, W)`` array: ``v[rows, cols]``.

        Row-major: a numpy view. Tiles: a :class:`TiledView` (integer, array and slice
        indexing, read only), so routes and waypoint snapping read costs without a copy.
        """
        if self.shift == 0:
            h, w = self.shape
            return flat.reshape(self.padded)[1 : h + 1, 1 : w + 1]
        return TiledView(flat, self)


class TiledView:
    """Read-only ``(H, W)`` indexing of a flat array in a tiled :class:`Layout`.

    ``view[r, c]`` with ints, integer arrays (broadcast) or slices gives what ``grid[r, c]``
    gives on the ``(H, W)`` array (a copy, never a view).
    """

    def __init__(self, flat: np.ndarray, layout: Layout) -> None:
        self._flat = flat
        self._layout = layout
        self.shape = layout.shape
        self.dtype = flat.dtype

    def __getitem__(self, key: tuple[Any, Any]) -> Any:
        rows, cols = key
        h, w = self.shape
        sliced = isinstance(rows, slice) or isinstance(cols, slice)
        r = np.arange(h, dtype=np.int64)[rows] if isinstance(rows, slice) else np.asarray(rows)
        c = np.arange(w, dtype=np.int64)[cols] if isinstance(cols, slice) else np.asarray(cols)
        if sliced and r.ndim and c.ndim:  # as numpy: a slice with an array is an outer product
            r, c = r[:, None], c[None, :]
        r, c = np.broadcast_arrays(r.astype(np.int64), c.astype(np.int64))
        r = np.where(r < 0, r + h, r)
        c = np.where(c < 0, c + w, c)
        if np.any((r < 0) | (r >= h) | (c < 0) | (c >= w)):
            raise IndexError(f"cell index outside the {h} x {w} grid")
        return self._flat[self._layout.index(np.stack([r, c], axis=-1))]
