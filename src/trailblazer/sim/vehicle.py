"""Vehicle profiles and the hidden surface classes of simulated worlds.

A simulated world knows, for every cell, its true *surface* (road, grass,
forest, water, ...). The feature layers only show a coarse, partly ambiguous
view of it (see :mod:`trailblazer.sim.world`); the true traversal cost of a
cell for a vehicle is ``surface base cost × slope penalty`` (see
:mod:`trailblazer.sim.cost`), with lethal surfaces and slopes above the
vehicle's limit impassable.

Examples
--------
>>> v = VehicleProfile()
>>> v.base_cost(Surface.ROAD) < v.base_cost(Surface.GRASS) < v.base_cost(Surface.FOREST)
True
>>> Surface.WATER in v.lethal_surfaces
True
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from trailblazer.errors import InputError
from trailblazer.semantic import SemanticClass

__all__ = ["Surface", "SURFACE_SEMANTIC", "VehicleProfile"]


class Surface(IntEnum):
    """True surface of a simulated cell (hidden from the feature layers)."""

    GRASS = 0
    BARE = 1
    ROAD = 2
    TRAIL = 3
    SCRUB = 4
    FOREST = 5
    MUD = 6
    ROCK = 7
    BUILDING = 8
    WATER = 9


#: Semantic code the feature stack shows for each surface (index = Surface value).
SURFACE_SEMANTIC: np.ndarray = np.array(
    [
        SemanticClass.TRAVERSABLE,  # grass
        SemanticClass.TRAVERSABLE,  # bare soil
        SemanticClass.TRAVERSABLE,  # road
        SemanticClass.TRAVERSABLE,  # trail
        SemanticClass.VEGETATION,  # scrub
        SemanticClass.VEGETATION,  # forest
        SemanticClass.TRAVERSABLE,  # mud: looks like open ground to the classifier
        SemanticClass.NON_TRAVERSABLE,  # rock outcrop
        SemanticClass.OBSTACLE,  # building
        SemanticClass.WATER,  # water
    ],
    dtype=np.uint8,
)

_DEFAULT_COSTS: dict[str, float] = {
    "GRASS": 3.0,
    "BARE": 2.0,
    "ROAD": 1.0,
    "TRAIL": 1.5,
    "SCRUB": 5.0,
    "FOREST": 8.0,
    "MUD": 10.0,
}


@dataclass(frozen=True)
class VehicleProfile:
    """How a vehicle experiences terrain.

    Parameters
    ----------
    name : str
        Profile name.
    max_slope_deg : float
        Steepest ground slope the vehicle can drive, in degrees; steeper cells
        are impassable.
    slope_penalty : float
        ``k`` in the slope factor ``1 + k (slope / max_slope)^2``: the cost
        multiplier at the limit is ``1 + k``.
    surface_costs : mapping of str to float
        Base cost per metre of each passable surface (names of :class:`Surface`).
    lethal : tuple of str
        Surfaces that are impassable.
    """

    name: str = "utv"
    max_slope_deg: float = 25.0
    slope_penalty: float = 4.0
    surface_costs: Mapping[str, float] = field(default_factory=lambda: dict(_DEFAULT_COSTS))
    lethal: tuple[str, ...] = ("ROCK", "BUILDING", "WATER")

    def __post_init__(self) -> None:
        if not 0 < self.max_slope_deg < 90:
            raise InputError(f"max_slope_deg must be in (0, 90), got {self.max_slope_deg}")
        if self.slope_penalty < 0:
            raise InputError(f"slope_penalty must be >= 0, got {self.slope_penalty}")
        names = {s.name for s in Surface}
        unknown = (set(self.surface_costs) | set(self.lethal)) - names
        if unknown:
            raise InputError(f"unknown surfaces {sorted(unknown)}; known: {sorted(names)}")
        missing = names - set(self.surface_costs) - set(self.lethal)
        if missing:
            raise InputError(f"no cost for surfaces {sorted(missing)}")
        if any(not (float(c) > 0 and np.isfinite(c)) for c in self.surface_costs.values()):
            raise InputError("surface costs must be positive and finite")

    @property
    def lethal_surfaces(self) -> frozenset[Surface]:
        """Impassable surfaces."""
        return frozenset(Surface[n] for n in self.lethal)

    def base_cost(self, surface: Surface) -> float:
        """Base cost per metre of ``surface`` (``inf`` when lethal)."""
        if surface.name in self.lethal:
            return float("inf")
        return float(self.surface_costs[surface.name])

    def cost_table(self) -> np.ndarray:
        """Base cost per Surface value, ``inf`` for lethal surfaces (float64, (10,))."""
        return np.array([self.base_cost(s) for s in Surface], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {
            "name": self.name,
            "max_slope_deg": self.max_slope_deg,
            "slope_penalty": self.slope_penalty,
            "surface_costs": dict(self.surface_costs),
            "lethal": list(self.lethal),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> VehicleProfile:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(
                name=str(d["name"]),
                max_slope_deg=float(d["max_slope_deg"]),
                slope_penalty=float(d["slope_penalty"]),
                surface_costs={str(k): float(v) for k, v in d["surface_costs"].items()},
                lethal=tuple(str(s) for s in d["lethal"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"bad vehicle profile {dict(d)}: {exc}") from exc
