"""Compiled kernels behind :mod:`trailblazer.grid` (private; imported lazily by it)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def flat_cell_index(
    x: np.ndarray, y: np.ndarray, inv: np.ndarray, rows: int, cols: int, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Flat cell index ``row * cols + col`` of each point, -1 off the grid or for NaN.

    Hand-written because numpy needs six passes and five temporaries for the inverse
    affine, floor, bounds test and flattening that this does in one pass.
    """
    a, b, c, d, e, f = inv[0], inv[1], inv[2], inv[3], inv[4], inv[5]
    for k in range(x.shape[0]):
        col = a * x[k] + b * y[k] + c
        row = d * x[k] + e * y[k] + f
        if row >= 0.0 and col >= 0.0 and row < rows and col < cols:
            out[k] = np.int64(row) * cols + np.int64(col)  # truncation == floor here
        else:
            out[k] = -1
