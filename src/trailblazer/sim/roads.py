"""Roads, trails and buildings.

Roads and trails are corridors laid along least-cost routes between points on
the world's edges (a road builder prefers gentle ground and avoids water,
rock and steep slopes, crossing rivers on bridges); buildings are small blocks
on flat ground beside roads.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from trailblazer.errors import NoPathError
from trailblazer.sim.vehicle import Surface

__all__ = ["edge_point", "lay_corridor", "add_roads_and_buildings"]


def edge_point(shape: tuple[int, int], side: int, rng: np.random.Generator) -> tuple[int, int]:
    """A random cell on side ``side`` (0 top, 1 right, 2 bottom, 3 left)."""
    h, w = shape
    if side == 0:
        return 0, int(rng.integers(0, w))
    if side == 1:
        return int(rng.integers(0, h)), w - 1
    if side == 2:
        return h - 1, int(rng.integers(0, w))
    return int(rng.integers(0, h)), 0


def lay_corridor(
    build_cost: np.ndarray, rng: np.random.Generator, *, cell_size_m: float
) -> np.ndarray:
    """Cells of a least-cost route between two random points on opposite-ish edges.

    Parameters
    ----------
    build_cost : ndarray (H, W)
        Cost of building across each cell (finite everywhere).
    rng : numpy Generator
    cell_size_m : float

    Returns
    -------
    ndarray of int64, shape (N, 2)
        Route cells, start to end.
    """
    from trailblazer.planning.search import shortest_path

    shape = build_cost.shape
    a = int(rng.integers(0, 4))
    b = (a + int(rng.integers(1, 4))) % 4
    start = edge_point(shape, a, rng)
    goal = edge_point(shape, b, rng)
    try:
        return shortest_path(build_cost, start, goal, cell_size=cell_size_m).cells
    except NoPathError:  # pragma: no cover - build costs are finite
        return np.empty((0, 2), dtype=np.int64)


def add_roads_and_buildings(
    surface: np.ndarray,
    slope: np.ndarray,
    rng: np.random.Generator,
    *,
    cell_size_m: float,
    road_prob: float = 0.75,
    max_trails: int = 2,
    building_prob: float = 0.5,
) -> np.ndarray:
    """Surface classes with roads, trails and buildings added.

    Parameters
    ----------
    surface : ndarray uint8 (H, W)
        Natural land cover (modified copy returned).
    slope : ndarray (H, W)
        Ground slope, degrees.
    rng : numpy Generator
    cell_size_m : float
    road_prob : float
        Chance that the world has a road.
    max_trails : int
        Up to this many trails.
    building_prob : float
        Chance of buildings beside the road.

    Returns
    -------
    ndarray of uint8 (H, W)
    """
    out = surface.copy()
    hard = (surface == Surface.WATER) | (surface == Surface.ROCK)
    base = 1.0 + (slope / 10.0) ** 2
    road = np.zeros(surface.shape, dtype=bool)
    if rng.uniform() < road_prob:
        cells = lay_corridor(base + 30.0 * hard, rng, cell_size_m=cell_size_m)
        road[cells[:, 0], cells[:, 1]] = True
        if rng.uniform() < 0.4:  # a wider road
            road = ndimage.binary_dilation(road, structure=ndimage.generate_binary_structure(2, 1))
    trail = np.zeros(surface.shape, dtype=bool)
    for _ in range(int(rng.integers(0, max_trails + 1))):
        cells = lay_corridor(
            0.5 * base + 60.0 * hard + 0.5 * (surface == Surface.FOREST),
            rng,
            cell_size_m=cell_size_m,
        )
        trail[cells[:, 0], cells[:, 1]] = True
    out[trail & ~road] = Surface.TRAIL
    out[road] = Surface.ROAD
    if road.any() and rng.uniform() < building_prob:
        dist = ndimage.distance_transform_edt(~road)
        ok = (dist >= 2) & (dist <= 4) & (slope < 10) & ~hard & ~trail
        cand = np.argwhere(ok)
        h, w = surface.shape
        for _ in range(int(rng.integers(1, 5))):
            if cand.size == 0:
                break
            r, c = cand[int(rng.integers(0, len(cand)))]
            bh, bw = int(rng.integers(2, 4)), int(rng.integers(2, 5))
            block = (slice(r, min(r + bh, h)), slice(c, min(c + bw, w)))
            free = ~(road[block] | trail[block] | hard[block])
            out[block][free] = Surface.BUILDING
    return out
