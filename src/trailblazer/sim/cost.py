"""The hidden true traversal cost of a simulated world.

``cost = base_cost(surface) × (1 + k (slope / max_slope)^2)`` per metre, with
``inf`` for lethal surfaces (water, buildings, rock) and for ground steeper
than the vehicle's limit.

Examples
--------
>>> import numpy as np
>>> from trailblazer.sim.vehicle import Surface
>>> v = VehicleProfile()
>>> s = np.array([[Surface.ROAD, Surface.GRASS, Surface.WATER]], np.uint8)
>>> true_cost(s, np.array([[0.0, 12.5, 0.0]]), v).tolist()
[[1.0, 6.0, inf]]
"""

from __future__ import annotations

import numpy as np

from trailblazer.sim.vehicle import VehicleProfile

__all__ = ["true_cost", "slope_factor"]


def slope_factor(slope_deg: np.ndarray, vehicle: VehicleProfile) -> np.ndarray:
    """Slope multiplier ``1 + k (slope / limit)^2``, ``inf`` above the limit."""
    s = np.asarray(slope_deg, dtype=np.float64)
    f = 1.0 + vehicle.slope_penalty * (s / vehicle.max_slope_deg) ** 2
    return np.where(s > vehicle.max_slope_deg, np.inf, f)


def true_cost(surface: np.ndarray, slope_deg: np.ndarray, vehicle: VehicleProfile) -> np.ndarray:
    """True cost per metre of every cell.

    Parameters
    ----------
    surface : ndarray uint8 (H, W)
        :class:`~trailblazer.sim.vehicle.Surface` codes.
    slope_deg : ndarray (H, W)
        True ground slope in degrees.
    vehicle : VehicleProfile

    Returns
    -------
    ndarray of float64 (H, W), > 0, ``inf`` where impassable
    """
    return np.asarray(vehicle.cost_table()[surface] * slope_factor(slope_deg, vehicle))
