"""Evaluating costmaps on a real site against recorded trajectories.

For every held-out segment of a real trajectory (an instance of
:func:`trailblazer.training.real.site_instances`) and every method, the exact
planner (:func:`trailblazer.planning.search.shortest_path`) plans from the
segment's first cell to its last on the method's costmap of the crop, and the
planned path is compared with the recorded one:

``mhd_m``
    modified Hausdorff distance between the two paths, metres
    (:func:`trailblazer.evaluation.metrics.modified_hausdorff`);
``within_1_cell``, ``within_3_cells``
    share of the recorded path's cells within 1 (3) cells (Euclidean, cell
    centres) of a cell of the planned path;
``length_ratio``
    planned length ÷ recorded length.

Methods:

``model``
    the network being evaluated (usually fine-tuned on the site's training blocks);
``sim_only``
    the simulation-trained model it started from;
``hand_tuned``
    :func:`trailblazer.evaluation.metrics.hand_tuned_costmap` of the normalised layers;
``straight_line``
    no costmap: the straight 8-connected line from start to goal;
``released``
    the original released MSFCN weights with their own input convention
    (:func:`released_inputs`), output min–max normalised per crop.

No cell is impassable unless ``lethal`` codes are given: recorded paths cross
streams and villages, so every method must keep its plan off bad ground by cost.

The summary gives, per method, ``mhd_median_m``, ``within_1_cell`` and
``within_3_cells`` (means over instances), ``length_ratio_median``, ``n`` and
``failures`` (instances without a path).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from trailblazer.errors import NoPathError
from trailblazer.evaluation.metrics import modified_hausdorff
from trailblazer.features.trajectories import path_length_m
from trailblazer.raster import Raster

__all__ = [
    "METHODS",
    "SUMMARY_KEYS",
    "path_metrics",
    "released_inputs",
    "straight_line_cells",
    "evaluate_site",
    "summarize_site",
]

log = logging.getLogger(__name__)

#: Methods of a real-site report, in report order.
METHODS: tuple[str, ...] = ("model", "sim_only", "hand_tuned", "straight_line", "released")
#: Keys of each method's summary.
SUMMARY_KEYS: tuple[str, ...] = (
    "mhd_median_m",
    "within_1_cell",
    "within_3_cells",
    "length_ratio_median",
)


def straight_line_cells(start: Sequence[int], goal: Sequence[int]) -> np.ndarray:
    """The 8-connected straight line of cells from ``start`` to ``goal`` (both included).

    >>> straight_line_cells((0, 0), (2, 4)).tolist()
    [[0, 0], [1, 1], [1, 2], [2, 3], [2, 4]]
    """
    from skimage.draw import line

    rr, cc = line(int(start[0]), int(start[1]), int(goal[0]), int(goal[1]))  # type: ignore[no-untyped-call]
    return np.column_stack([rr, cc]).astype(np.int64)


def path_metrics(planned: np.ndarray, recorded: np.ndarray, cell_size_m: float) -> dict[str, float]:
    """Distances between a planned and a recorded cell path.

    Parameters
    ----------
    planned, recorded : ndarray (N, 2), (M, 2)
        Cell paths.
    cell_size_m : float

    Returns
    -------
    dict
        ``mhd_m``, ``within_1_cell``, ``within_3_cells``, ``length_ratio``.

    Examples
    --------
    >>> rec = np.array([[0, 0], [0, 1], [0, 2], [0, 3]])
    >>> m = path_metrics(np.array([[0, 0], [1, 1], [1, 2], [0, 3]]), rec, 10.0)
    >>> m["within_1_cell"], m["within_3_cells"], round(m["length_ratio"], 3)
    (1.0, 1.0, 1.276)
    """
    from scipy.spatial import cKDTree

    p = np.asarray(planned, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(recorded, dtype=np.float64).reshape(-1, 2)
    d = cKDTree(p).query(r)[0]
    rec_len = path_length_m(r, cell_size_m)
    return {
        "mhd_m": modified_hausdorff(p, r, cell_size_m),
        "within_1_cell": float(np.mean(d <= 1.0 + 1e-9)),
        "within_3_cells": float(np.mean(d <= 3.0 + 1e-9)),
        "length_ratio": path_length_m(p, cell_size_m) / rec_len if rec_len > 0 else math.nan,
    }


def released_inputs(stack: Raster, origins: np.ndarray, crop: int) -> np.ndarray:
    """Crops in the released MSFCN's input convention, (M, 4, S, S) float32.

    Channels: intensity, mean height, slope, each min–max normalised over the
    whole site (as the original code did per site), then semantic code / 11.
    A layer without data (all NaN, e.g. intensity without LiDAR) becomes 0.
    """

    def minmax(a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=np.float64)
        fin = np.isfinite(a)
        if not fin.any():
            return np.zeros(a.shape, np.float32)
        lo, hi = float(a[fin].min()), float(a[fin].max())
        out = (a - lo) / (hi - lo) if hi > lo else np.zeros(a.shape)
        return np.nan_to_num(out, nan=0.0).astype(np.float32)

    site = np.stack(
        [
            minmax(stack.band("intensity")),
            minmax(stack.band("height")),
            minmax(stack.band("slope")),
            np.nan_to_num(stack.band("semantic"), nan=0.0).astype(np.float32) / 11.0,
        ]
    )
    s = int(crop)
    out = (
        np.stack([site[:, r : r + s, c : c + s] for r, c in np.asarray(origins).reshape(-1, 2)])
        if len(origins)
        else np.zeros((0, 4, s, s), np.float32)
    )
    return np.ascontiguousarray(out, dtype=np.float32)


def evaluate_site(
    costmaps: Mapping[str, np.ndarray],
    paths: Sequence[np.ndarray],
    cell_size_m: float,
    *,
    straight_line: bool = True,
    blocked: np.ndarray | None = None,
    sources: Sequence[str] | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Plan on each method's costmaps and compare with the recorded paths.

    Parameters
    ----------
    costmaps : mapping of method name to ndarray (M, S, S)
        Positive costs per metre; NaN or inf cells are impassable.
    paths : sequence of ndarray (N_i, 2)
        Recorded segments (start to goal) in crop cells.
    cell_size_m : float
    straight_line : bool
        Add the ``straight_line`` method.
    blocked : ndarray of bool (M, S, S), optional
        Cells no method may enter (start and goal cells are always open).
    sources : sequence of str, optional
        Trajectory of each instance, copied into the per-instance records.
    progress : callable, optional
        Called with 1 after each instance.

    Returns
    -------
    dict
        ``{"summary": {method: {...}}, "instances": [...]}``.
    """
    from trailblazer.planning.search import shortest_path

    names = [*costmaps, *(["straight_line"] if straight_line else [])]
    records: list[dict[str, Any]] = []
    for i, rec_path in enumerate(paths):
        rec_path = np.asarray(rec_path, dtype=np.int64)
        start = (int(rec_path[0, 0]), int(rec_path[0, 1]))
        goal = (int(rec_path[-1, 0]), int(rec_path[-1, 1]))
        row: dict[str, Any] = {
            "instance": i,
            "start": list(start),
            "goal": list(goal),
            "recorded_length_m": path_length_m(rec_path, cell_size_m),
            "methods": {},
        }
        if sources is not None:
            row["source"] = sources[i]
        for name in names:
            if name == "straight_line":
                planned = straight_line_cells(start, goal)
            else:
                cost = np.asarray(costmaps[name][i], dtype=np.float64).copy()
                cost[~np.isfinite(cost)] = np.inf
                if blocked is not None:
                    cost[blocked[i]] = np.inf
                for cell in (start, goal):
                    if not np.isfinite(cost[cell]):
                        fin = cost[np.isfinite(cost)]
                        cost[cell] = float(fin.max()) if fin.size else 1.0
                try:
                    planned = np.asarray(
                        shortest_path(cost, start, goal, cell_size=cell_size_m).cells
                    )
                except NoPathError:
                    row["methods"][name] = {
                        "reached": False,
                        "mhd_m": math.inf,
                        "within_1_cell": 0.0,
                        "within_3_cells": 0.0,
                        "length_ratio": math.inf,
                    }
                    continue
            row["methods"][name] = {"reached": True, **path_metrics(planned, rec_path, cell_size_m)}
        records.append(row)
        if progress is not None:
            progress(1)
    return {"summary": summarize_site(records, names), "instances": records}


def summarize_site(
    records: Sequence[Mapping[str, Any]], methods: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """Per method: median MHD, mean within-1/3-cell shares, median length ratio."""
    out: dict[str, dict[str, Any]] = {}
    for m in methods:
        rs = [r["methods"][m] for r in records if m in r["methods"]]
        if not rs:
            out[m] = {k: math.nan for k in SUMMARY_KEYS} | {"n": 0, "failures": 0}
            continue
        col = {
            k: np.array([r[k] for r in rs], dtype=np.float64)
            for k in ("mhd_m", "within_1_cell", "within_3_cells", "length_ratio")
        }
        out[m] = {
            "mhd_median_m": float(np.median(col["mhd_m"])),
            "mhd_mean_m": float(np.mean(col["mhd_m"])),
            "within_1_cell": float(np.mean(col["within_1_cell"])),
            "within_3_cells": float(np.mean(col["within_3_cells"])),
            "length_ratio_median": float(np.median(col["length_ratio"])),
            "n": len(rs),
            "failures": int(sum(not r["reached"] for r in rs)),
        }
    return out
