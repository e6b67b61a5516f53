"""Procedural off-road worlds with hidden true costs and expert demonstrations.

Modules: :mod:`~trailblazer.sim.terrain` (fractal terrain),
:mod:`~trailblazer.sim.hydrology` (rivers, lakes), :mod:`~trailblazer.sim.landcover`,
:mod:`~trailblazer.sim.roads`, :mod:`~trailblazer.sim.intensity`,
:mod:`~trailblazer.sim.vehicle` (surfaces, vehicle profiles), :mod:`~trailblazer.sim.cost`
(true cost), :mod:`~trailblazer.sim.experts` and :mod:`~trailblazer.sim.world` (all of it
together). Arrays in, arrays out; :mod:`trailblazer.sim.files` stores datasets.
"""

from trailblazer.sim.vehicle import Surface, VehicleProfile
from trailblazer.sim.world import (
    SimConfig,
    SimInstance,
    World,
    generate_instance,
    generate_instances,
    generate_world,
)

__all__ = [
    "Surface",
    "VehicleProfile",
    "SimConfig",
    "SimInstance",
    "World",
    "generate_instance",
    "generate_instances",
    "generate_world",
]
