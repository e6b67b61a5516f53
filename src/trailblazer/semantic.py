"""Semantic classes: the per-cell land categories every stage of Trailblazer shares.

The codes are small integers ordered by ascending risk for a ground vehicle, so
"the riskier class wins" is simply the maximum of two codes. They are stored as
``uint8`` rasters; ``0`` means nothing is known about the cell.

Examples
--------
>>> SemanticClass.WATER > SemanticClass.VEGETATION
True
>>> parse_semantic_class("obstacle")
<SemanticClass.OBSTACLE: 4>
>>> SEMANTIC_COLORS[SemanticClass.WATER]
(40, 110, 220)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # matplotlib is imported lazily, only to draw
    from matplotlib.colors import BoundaryNorm, ListedColormap

__all__ = [
    "LETHAL_SEMANTIC",
    "SemanticClass",
    "SEMANTIC_COLORS",
    "SEMANTIC_LABELS",
    "free_mask",
    "apply_unknown_policy",
    "check_unknown_cost",
    "parse_semantic_class",
    "semantic_cmap",
    "semantic_norm",
]


class SemanticClass(IntEnum):
    """Semantic code of a cell, in ascending order of risk."""

    UNKNOWN = 0
    TRAVERSABLE = 1
    NON_TRAVERSABLE = 2
    VEGETATION = 3
    OBSTACLE = 4
    WATER = 5

    @property
    def label(self) -> str:
        """Human-readable name, e.g. ``"non-traversable"``."""
        return SEMANTIC_LABELS[self]


#: Names used in legends.
SEMANTIC_LABELS: dict[SemanticClass, str] = {
    SemanticClass.UNKNOWN: "unknown",
    SemanticClass.TRAVERSABLE: "traversable",
    SemanticClass.NON_TRAVERSABLE: "non-traversable",
    SemanticClass.VEGETATION: "vegetation",
    SemanticClass.OBSTACLE: "obstacle",
    SemanticClass.WATER: "water",
}

#: RGB colour (0-255) of each class for pictures.
SEMANTIC_COLORS: dict[SemanticClass, tuple[int, int, int]] = {
    SemanticClass.UNKNOWN: (215, 215, 215),
    SemanticClass.TRAVERSABLE: (230, 215, 160),
    SemanticClass.NON_TRAVERSABLE: (150, 150, 150),
    SemanticClass.VEGETATION: (40, 140, 60),
    SemanticClass.OBSTACLE: (200, 50, 40),
    SemanticClass.WATER: (40, 110, 220),
}


#: Semantic codes treated as impassable by every planner (non-traversable, obstacle,
#: water): with :func:`free_mask`, the one passability rule of the package.
LETHAL_SEMANTIC: tuple[int, ...] = (
    int(SemanticClass.NON_TRAVERSABLE),
    int(SemanticClass.OBSTACLE),
    int(SemanticClass.WATER),
)


def free_mask(
    semantic: np.ndarray,
    lethal: Sequence[int] = LETHAL_SEMANTIC,
    *,
    slope: np.ndarray | None = None,
    max_slope_deg: float | None = None,
) -> np.ndarray:
    """True where a planner may enter a cell (any shape).

    A cell is blocked when its semantic code is lethal, or, with ``slope`` (degrees,
    same shape) and ``max_slope_deg`` given, when it is steeper than the vehicle's
    limit (NaN slopes are not blocked).

    >>> free_mask(np.array([1, 5, 1]), slope=np.array([3.0, 0.0, 31.0]), max_slope_deg=25).tolist()
    [True, False, False]
    """
    free = ~np.isin(np.asarray(semantic), np.asarray(lethal, dtype=np.int64))
    if max_slope_deg is not None and slope is not None:
        with np.errstate(invalid="ignore"):
            free &= ~(np.asarray(slope) > float(max_slope_deg))
    return free


def apply_unknown_policy(
    cost: np.ndarray, unknown: np.ndarray, unknown_cost: float | None = None
) -> np.ndarray:
    """Price the cells nothing is known about (no-data), by one stated policy.

    A cell is unknown when its terrain (height or slope) or its semantic code is
    missing: a LiDAR void (lakes give no returns), a gap between DEM tiles, the edge
    of the data. By default such a cell is impassable (``inf``): a route never crosses
    ground the inputs say nothing about, and a waypoint there is snapped off it or
    refused. ``unknown_cost`` (a positive cost per metre) lets the user accept the risk
    instead, at that price.

    Parameters
    ----------
    cost : ndarray of float, any shape
        Costs per metre (changed in place and returned).
    unknown : ndarray of bool, the same shape
        True on unknown cells.
    unknown_cost : float, optional
        Cost of an unknown cell; None (default) = impassable.

    Raises
    ------
    ValueError
        If ``unknown_cost`` is not a finite positive number.

    Examples
    --------
    >>> apply_unknown_policy(np.array([1.0, 2.0]), np.array([False, True])).tolist()
    [1.0, inf]
    >>> apply_unknown_policy(np.array([1.0, 2.0]), np.array([False, True]), 5.0).tolist()
    [1.0, 5.0]
    """
    check_unknown_cost(unknown_cost)
    cost[np.asarray(unknown, dtype=bool)] = np.inf if unknown_cost is None else unknown_cost
    return cost


def check_unknown_cost(unknown_cost: float | None) -> None:
    """Refuse a cost of unknown cells that is not a finite positive number (None is allowed).

    Raises
    ------
    ValueError
        Naming the value (callers wrap it in their own error).
    """
    if unknown_cost is not None and not (math.isfinite(unknown_cost) and unknown_cost > 0):
        raise ValueError(
            f"the cost of unknown cells must be a finite positive number, got {unknown_cost!r}"
        )


def parse_semantic_class(value: Any) -> SemanticClass:
    """A :class:`SemanticClass` from its code (``3``) or name (``"vegetation"``).

    Names are case-insensitive; ``-`` and spaces count as ``_``.

    Raises
    ------
    ValueError
        If the value names no class (callers wrap it in their own error).
    """
    if isinstance(value, bool):
        raise ValueError(f"not a semantic class: {value!r}")
    if isinstance(value, int):
        try:
            return SemanticClass(value)
        except ValueError:
            raise ValueError(
                f"semantic code {value} is not one of {[int(c) for c in SemanticClass]}"
            ) from None
    if isinstance(value, str):
        key = value.strip().upper().replace("-", "_").replace(" ", "_")
        if key in SemanticClass.__members__:
            return SemanticClass[key]
        raise ValueError(
            f"unknown semantic class {value!r}; known: {[c.name.lower() for c in SemanticClass]}"
        )
    raise ValueError(f"not a semantic class: {value!r}")


def semantic_cmap() -> ListedColormap:
    """A matplotlib colormap with one colour per class, indexed by code.

    Use it with :func:`semantic_norm` (or ``vmin=-0.5, vmax=5.5``) so each
    integer code maps to its own colour.
    """
    from matplotlib.colors import ListedColormap

    colors = [tuple(v / 255.0 for v in SEMANTIC_COLORS[c]) for c in SemanticClass]
    return ListedColormap(colors, name="trailblazer_semantic")


def semantic_norm() -> BoundaryNorm:
    """A matplotlib norm mapping each integer code to one colour of :func:`semantic_cmap`."""
    from matplotlib.colors import BoundaryNorm

    n = len(SemanticClass)
    return BoundaryNorm([c - 0.5 for c in range(n + 1)], n)
