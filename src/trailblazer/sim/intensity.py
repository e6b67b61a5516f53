"""LiDAR-like return intensity per surface, with noise.

Each surface has a mean reflectance and a spread; a smooth field (moisture,
sensor gain drift) is added on top of per-cell noise, and the result is
clipped to the 0–1 range of a scaled intensity layer. The means are chosen so
that surfaces sharing a semantic code (road, trail, bare soil, grass and mud are
all "traversable") differ in intensity but not monotonically with their cost:
no single linear weight on intensity sorts them.

Examples
--------
>>> import numpy as np
>>> s = np.full((8, 8), Surface.ROAD, np.uint8)
>>> i = lidar_intensity(s, np.random.default_rng(0))
>>> bool(((i >= 0) & (i <= 1)).all()) and abs(float(i.mean()) - 0.52) < 0.1
True
"""

from __future__ import annotations

import numpy as np

from trailblazer.sim.terrain import fractal_noise
from trailblazer.sim.vehicle import Surface  # noqa: F401  (used by the doctest)

__all__ = ["INTENSITY_MEAN", "INTENSITY_STD", "lidar_intensity"]

#: Mean scaled intensity per Surface value.
INTENSITY_MEAN = np.array([0.32, 0.68, 0.52, 0.44, 0.38, 0.18, 0.12, 0.80, 0.60, 0.03])
#: Per-cell standard deviation per Surface value.
INTENSITY_STD = np.array([0.05, 0.05, 0.04, 0.05, 0.06, 0.08, 0.04, 0.05, 0.10, 0.02])


def lidar_intensity(
    surface: np.ndarray, rng: np.random.Generator, *, drift: float = 0.04
) -> np.ndarray:
    """Scaled intensity (0–1) of each cell.

    Parameters
    ----------
    surface : ndarray uint8 (H, W)
        :class:`~trailblazer.sim.vehicle.Surface` codes.
    rng : numpy Generator
    drift : float
        Standard deviation of the smooth field added everywhere.

    Returns
    -------
    ndarray of float32 (H, W)
    """
    mean = INTENSITY_MEAN[surface]
    std = INTENSITY_STD[surface]
    val = mean + std * rng.standard_normal(surface.shape)
    val += drift * fractal_noise(surface.shape, rng, beta=2.5)
    out: np.ndarray = np.clip(val, 0.0, 1.0).astype(np.float32)
    return out
