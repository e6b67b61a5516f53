"""Expert demonstrations: optimal (or slightly noisy) paths under the true cost.

An expert drives between a start and a goal far apart, both on passable
cells connected to each other. The optimal expert follows the exact shortest
path under the true cost (:func:`trailblazer.planning.search.shortest_path`: move
cost = step length × mean of the two cells' costs, 8-connected); a noisy
expert plans on the true cost multiplied by a smooth log-normal field, giving
a plausible, slightly suboptimal path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trailblazer.errors import NoPathError
from trailblazer.sim.terrain import fractal_noise

__all__ = ["Demonstration", "sample_start_goal", "expert_path", "path_cost", "path_map"]


@dataclass(frozen=True)
class Demonstration:
    """One expert run.

    Attributes
    ----------
    start, goal : (row, col)
    cells : ndarray int64 (N, 2)
        Path cells from start to goal.
    cost : float
        Cost of the path under the true cost.
    """

    start: tuple[int, int]
    goal: tuple[int, int]
    cells: np.ndarray
    cost: float


def sample_start_goal(
    cost: np.ndarray,
    rng: np.random.Generator,
    *,
    cell_size_m: float = 1.0,
    min_dist_frac: float = 0.6,
    tries: int = 20,
) -> tuple[tuple[int, int], tuple[int, int]]:
    """A start and a goal, connected and at least ``min_dist_frac × min(H, W)`` cells apart.

    The goal is drawn among passable cells, then the start among the passable
    cells that can reach it (exact cost-to-go) and are far enough away.

    Raises
    ------
    NoPathError
        If no such pair was found in ``tries`` attempts.
    """
    from trailblazer.planning.search import cost_to_go

    h, w = cost.shape
    free = np.flatnonzero(np.isfinite(cost).ravel())
    if free.size < 2:
        raise NoPathError("the world has fewer than two passable cells")
    min_d = min_dist_frac * min(h, w)
    rows, cols = np.indices((h, w))
    for _ in range(tries):
        g = int(free[rng.integers(0, free.size)])
        gr, gc = divmod(g, w)
        far = np.hypot(rows - gr, cols - gc) >= min_d
        if not far.any():
            continue
        ctg = cost_to_go(cost, np.array([[gr, gc]]), cell_size=cell_size_m)
        cand = np.flatnonzero((far & np.isfinite(ctg)).ravel())
        if cand.size == 0:
            continue
        s = int(cand[rng.integers(0, cand.size)])
        return divmod(s, w), (gr, gc)
    raise NoPathError(f"no connected start/goal pair {min_d:.0f} cells apart in {tries} tries")


def expert_path(
    cost: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    cell_size_m: float = 1.0,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> Demonstration:
    """The expert's path from ``start`` to ``goal``.

    Parameters
    ----------
    cost : ndarray (H, W)
        True cost per metre (``inf`` impassable).
    start, goal : (row, col)
    cell_size_m : float
    noise : float
        0 for the optimal expert; otherwise the standard deviation of the log
        of a smooth multiplicative perturbation of the cost the expert plans on.
    rng : numpy Generator
        Required when ``noise > 0``.

    Raises
    ------
    NoPathError
        If the goal cannot be reached.
    """
    from trailblazer.planning.search import shortest_path

    plan_cost = cost
    if noise > 0:
        if rng is None:
            raise ValueError("a noisy expert needs an rng")
        plan_cost = cost * np.exp(noise * fractal_noise(cost.shape, rng, beta=2.0))
    p = shortest_path(plan_cost, start, goal, cell_size=cell_size_m)
    cells = np.asarray(p.cells, dtype=np.int64)
    true = p.cost if noise == 0 else path_cost(cost, cells, cell_size_m)
    return Demonstration(
        (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1])), cells, float(true)
    )


def path_cost(cost: np.ndarray, cells: np.ndarray, cell_size_m: float = 1.0) -> float:
    """Cost of a cell path: sum of step length × mean of the two cells' costs.

    The planner's rule, :func:`trailblazer.planning.search.path_cost`, under this module's
    name (``cell_size_m`` for the simulator's square cells).

    >>> c = np.ones((3, 3))
    >>> round(path_cost(c, np.array([[0, 0], [1, 1], [1, 2]]), 2.0), 4)
    4.8284
    """
    from trailblazer.planning.search import path_cost as planner_path_cost

    return planner_path_cost(cost, cells, cell_size_m)


def path_map(shape: tuple[int, int], cells: np.ndarray) -> np.ndarray:
    """A float32 map with 1 on the path cells, 0 elsewhere."""
    m = np.zeros(shape, dtype=np.float32)
    cells = np.asarray(cells, dtype=np.int64)
    if cells.size:
        m[cells[:, 0], cells[:, 1]] = 1.0
    return m
