"""Neural networks (torch).

Importing this package does not import torch: the names below load their
module on first access.

- :class:`NeuralAstar` — Neural A* (encoder + differentiable A*), ``models.neural_astar``
- :class:`CostmapNet` — the Trailblazer costmap network, ``models.costmap_net``
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__all__ = ["CostmapNet", "NeuralAstar"]

_LAZY = {
    "NeuralAstar": "trailblazer.models.neural_astar",
    "CostmapNet": "trailblazer.models.costmap_net",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
