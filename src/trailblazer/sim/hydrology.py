"""Where water flows and pools: depression filling, D8 flow accumulation, rivers, lakes.

Depressions are filled by morphological reconstruction (scikit-image): water
pools in them up to their spill level, and cells flooded deeper than a
threshold become lakes. Flow accumulation routes every cell's unit of rain to
its steepest downhill neighbour (D8) on the filled surface; cells draining a
large enough area become rivers, which carve their valleys.

Examples
--------
>>> z = np.array([[5., 5, 5, 5], [5, 1, 2, 5], [5, 2, 3, 5], [5, 5, 5, 0]])
>>> f = fill_depressions(z)
>>> float(f[1, 1])   # the pit fills up to the spill point through the corner
3.0
>>> acc = flow_accumulation(np.add.outer(np.arange(5.0), np.zeros(3)))
>>> acc[1:, 1].tolist()      # the middle column drains towards row 0, the lowest
[4.0, 3.0, 2.0, 1.0]
"""

from __future__ import annotations

import numba
import numpy as np
from scipy import ndimage
from skimage.morphology import reconstruction

from trailblazer.planning._kernels import heap_pop, heap_push

__all__ = ["drainage", "fill_depressions", "flow_accumulation", "water_bodies"]


def fill_depressions(z: np.ndarray) -> np.ndarray:
    """Elevation with every closed depression filled to its spill level.

    Water may leave the grid through its border. Uses grey-level
    reconstruction by erosion from the border (scikit-image).

    Parameters
    ----------
    z : ndarray (H, W), metres

    Returns
    -------
    ndarray of float64 (H, W), ``>= z``
    """
    z = np.asarray(z, dtype=np.float64)
    seed = np.full_like(z, z.max())
    seed[0, :], seed[-1, :], seed[:, 0], seed[:, -1] = z[0, :], z[-1, :], z[:, 0], z[:, -1]
    out: np.ndarray = reconstruction(seed, z, method="erosion")  # type: ignore[no-untyped-call]
    return out


# Priority-flood with an epsilon gradient and D8 accumulation are written by hand:
# they are sequential passes (a heap, then a topological order) that no installed
# library provides. The heap is the planner's (trailblazer.planning._kernels, inlined:
# clear this module's numba cache after editing it). The flood visits cells in
# ascending filled elevation, so its reverse is a topological order of the drainage.
@numba.njit(cache=True)
def _priority_flood(z: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    h, w = z.shape
    n = h * w
    filled = np.empty(n)
    seen = np.zeros(n, dtype=np.bool_)
    order = np.empty(n, dtype=np.int64)
    hk = np.empty(n)
    hv = np.empty(n, dtype=np.int64)
    size = 0
    zf = z.ravel()
    for u in range(n):
        r = u // w
        c = u - r * w
        if r == 0 or c == 0 or r == h - 1 or c == w - 1:
            seen[u] = True
            filled[u] = zf[u]
            size = heap_push(hk, hv, size, zf[u], u)
    k = 0
    while size > 0:
        u = hv[0]
        base = hk[0]
        size = heap_pop(hk, hv, size)
        order[k] = u
        k += 1
        r = u // w
        c = u - r * w
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                rr = r + dr
                cc = c + dc
                if rr < 0 or rr >= h or cc < 0 or cc >= w:
                    continue
                v = rr * w + cc
                if seen[v]:
                    continue
                seen[v] = True
                fv = max(zf[v], base + eps)
                filled[v] = fv
                size = heap_push(hk, hv, size, fv, v)
    return filled.reshape(h, w), order


@numba.njit(cache=True)
def _d8_accumulate(z: np.ndarray, order: np.ndarray, diag: float) -> np.ndarray:  # pragma: no cover
    h, w = z.shape
    acc = np.ones(h * w)
    for k in range(order.shape[0] - 1, -1, -1):
        u = order[k]
        r = u // w
        c = u - r * w
        best = 0.0
        target = -1
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                if dr == 0 and dc == 0:
                    continue
                rr = r + dr
                cc = c + dc
                if rr < 0 or rr >= h or cc < 0 or cc >= w:
                    continue
                dist = diag if (dr != 0 and dc != 0) else 1.0
                drop = (z[r, c] - z[rr, cc]) / dist
                if drop > best:
                    best = drop
                    target = rr * w + cc
        if target >= 0:
            acc[target] += acc[u]
    return acc.reshape(h, w)


def drainage(z: np.ndarray, eps: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Depression-filled elevation that drains everywhere, and D8 flow accumulation.

    Every cell of the filled surface (priority-flood with an ``eps`` rise per
    step across flats) has a path strictly downhill to the border, so water
    from every cell leaves the grid.

    Parameters
    ----------
    z : ndarray (H, W), metres
    eps : float
        Rise in metres imposed per cell across filled flats.

    Returns
    -------
    filled : ndarray float64 (H, W), ``>= z``
    accumulation : ndarray float64 (H, W)
        Number of cells draining through each cell (itself included), >= 1.
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    filled, order = _priority_flood(z, float(eps))
    return filled, np.asarray(_d8_accumulate(filled, order, float(np.sqrt(2.0))))


def flow_accumulation(z: np.ndarray, cell_size_m: float = 1.0) -> np.ndarray:
    """Number of cells draining through each cell (itself included), D8 routing.

    Depressions are filled first (see :func:`drainage`), so all water reaches
    the border.

    Parameters
    ----------
    z : ndarray (H, W), metres
    cell_size_m : float
        Cell size (unused by D8 on square cells; kept for symmetry).

    Returns
    -------
    ndarray of float64 (H, W), >= 1
    """
    return drainage(z)[1]


def water_bodies(
    z: np.ndarray,
    cell_size_m: float,
    *,
    lake_depth_m: float = 0.8,
    river_area_frac: float = 0.05,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lakes where depressions pool, rivers where flow accumulates.

    Parameters
    ----------
    z : ndarray (H, W), metres
    cell_size_m : float
    lake_depth_m : float
        Minimum depth of pooled water to count as a lake.
    river_area_frac : float
        A cell becomes river when it drains this fraction of the grid.
    rng : numpy Generator, optional
        Adds a tiny random jitter so flats drain in varied directions.

    Returns
    -------
    lakes : bool ndarray (H, W)
    rivers : bool ndarray (H, W)
    accumulation : float64 ndarray (H, W)
    """
    jitter = rng.uniform(0.0, 1e-3, z.shape) if rng is not None else 0.0
    filled, acc = drainage(z + jitter)
    lakes = (filled - z) > lake_depth_m
    lakes = ndimage.binary_opening(lakes)  # drop one-cell puddles
    rivers = (acc >= river_area_frac * z.size) & ~lakes
    return lakes, rivers, acc
