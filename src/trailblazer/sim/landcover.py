"""Land cover consistent with terrain: forest, scrub, grass, bare soil, mud, rock.

Rules (each with random per-world thresholds, so worlds differ):

* **rock** on the steepest ground and on high, exposed crests;
* **bare soil** on steep or exposed ground below the rock line;
* **mud** on flat, wet ground beside water (wetness from flow accumulation and
  low relative height);
* **forest** where a vegetation noise field is high and the ground is not too
  steep, **scrub** on its fringe; **grass** elsewhere.

Water and buildings are placed by :mod:`~trailblazer.sim.hydrology` and
:mod:`~trailblazer.sim.roads`.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from trailblazer.sim.terrain import fractal_noise
from trailblazer.sim.vehicle import Surface

__all__ = ["land_cover", "relative_height"]


def relative_height(z: np.ndarray, sigma_cells: float) -> np.ndarray:
    """Elevation above the Gaussian local mean (metres), ``(H, W)``."""
    return np.asarray(z - ndimage.gaussian_filter(z, sigma_cells, mode="nearest"))


def land_cover(
    ground: np.ndarray,
    slope: np.ndarray,
    water: np.ndarray,
    accumulation: np.ndarray,
    rng: np.random.Generator,
    *,
    max_slope_deg: float = 25.0,
) -> np.ndarray:
    """Surface classes (:class:`~trailblazer.sim.vehicle.Surface`) of each cell.

    Parameters
    ----------
    ground : ndarray (H, W)
        Ground elevation, metres.
    slope : ndarray (H, W)
        Ground slope, degrees.
    water : bool ndarray (H, W)
        Lakes and rivers.
    accumulation : ndarray (H, W)
        D8 flow accumulation (cells).
    rng : numpy Generator
    max_slope_deg : float
        Vehicle slope limit, used to place rock on ground steeper than it.

    Returns
    -------
    ndarray of uint8 (H, W)
    """
    shape = ground.shape
    rel = relative_height(ground, max(shape) / 6.0)
    rel_n = rel / (rel.std() + 1e-9)
    veg = fractal_noise(shape, rng, beta=2.4)
    rough = fractal_noise(shape, rng, beta=1.8)
    wet = np.log1p(accumulation) / np.log1p(accumulation.max() + 1.0)
    near_water = ndimage.binary_dilation(water, iterations=int(rng.integers(1, 4))) & ~water

    surface = np.full(shape, Surface.GRASS, dtype=np.uint8)
    forest_q = rng.uniform(0.0, 1.4)  # higher = less forest
    scrub_w = rng.uniform(0.3, 0.9)
    forest = (veg > forest_q) & (slope < max_slope_deg + 5)
    scrub = (veg > forest_q - scrub_w) & ~forest
    surface[scrub] = Surface.SCRUB
    surface[forest] = Surface.FOREST

    bare_slope = rng.uniform(14.0, 22.0)
    bare = ((slope > bare_slope + 4 * rough) | (rel_n > 1.6 + 0.5 * rough)) & ~forest
    surface[bare] = Surface.BARE
    rock = (slope > max_slope_deg + 3 + 4 * rough) | ((rel_n > 2.2 + 0.4 * rough) & (rough > 0.8))
    surface[rock] = Surface.ROCK

    mud = (near_water | ((wet > 0.55) & (rel_n < -0.5))) & (slope < 8) & (rough > -0.6)
    mud &= rng.uniform(size=()) < 0.8  # some worlds have no mud
    surface[mud & ~rock] = Surface.MUD
    surface[water] = Surface.WATER
    return surface
