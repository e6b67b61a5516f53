"""Costmaps against real trajectories on the Stanford Drone Dataset crops.

Every method gives a cost per cell of each 64 × 64 crop (:mod:`.sdd_crops`); the same exact
planner (:func:`~trailblazer.planning.search.shortest_path`, 8-connected, a move costs its
length times the mean cost of its two cells) plans from the trajectory's start to its goal, and
the planned path is compared with the trajectory:

``chamfer``
    As published (Neural A*, ``scripts/train_sdd.py``, pytorch3d's ``chamfer_distance`` with its
    defaults): the mean squared distance, in cells, from each planned cell to the nearest cell
    of the trajectory image, plus the same from each trajectory cell to the plan.
``mhd_cells``, ``mhd_m``
    Modified Hausdorff distance (Dubuisson & Jain) between the planned path and the trajectory
    path, in cells and in metres (cells × the crop's ground resolution).
``within_1``, ``within_3``
    Share of trajectory cells within 1 and 3 cells of the plan.
``length_ratio``
    Planned over recorded path length.
``mhd_m_simplified``
    ``mhd_m`` after the planned path is thinned as the route export thins it
    (:func:`~trailblazer.planning.route.simplify_path`, waypoints at most
    :data:`SIMPLIFY_SPACING_CELLS` apart) and redrawn as straight segments: the comparison with
    the straight line that does not penalise the staircase of an 8-connected path.

A track *bends* when the straight line between its ends lies at least
:data:`BENDING_CELLS` (2) cells from it (modified Hausdorff distance, in crop cells).

The straight line is drawn, not planned. ``uniform`` is every cell costing 1. ``hand_tuned`` is
:func:`hand_tuned_imagery_costmap`.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from trailblazer.errors import InputError
from trailblazer.evaluation.metrics import bootstrap_interval, check_n_boot, modified_hausdorff
from trailblazer.evaluation.real import path_metrics, straight_line_cells
from trailblazer.evaluation.sdd_crops import CropSpec, SDDCrops, require_crops, sdd_crops
from trailblazer.io.sdd import read_sdd
from trailblazer.models.files import load_costmap_model

__all__ = [
    "BENDING_CELLS",
    "SIMPLIFY_SPACING_CELLS",
    "BASELINES",
    "chamfer_distance",
    "straight_line_offsets",
    "hand_tuned_imagery_costmap",
    "baseline_costmaps",
    "plan_crops",
    "path_records",
    "evaluate_methods",
    "summarize_records",
    "SDD_BANDS",
    "evaluate_model_on_sdd",
]

#: A track bends when the straight line between its ends lies this far (cells, MHD) from it.
BENDING_CELLS = 2.0
#: Largest along-path spacing (cells) of the waypoints kept by the route simplification.
SIMPLIFY_SPACING_CELLS = 32.0
#: The methods that need no training, in report order.
BASELINES = ("straight_line", "uniform", "hand_tuned")


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Chamfer distance between two cell sets (N, 2) and (M, 2), as pytorch3d computes it.

    ``mean_i min_j |a_i - b_j|² + mean_j min_i |a_i - b_j|²`` (squared cell units).

    Examples
    --------
    >>> chamfer_distance(np.array([[0, 0], [0, 1]]), np.array([[0, 0], [0, 3]]))
    2.5
    """
    from scipy.spatial import cKDTree

    p = np.asarray(a, np.float64).reshape(-1, 2)
    q = np.asarray(b, np.float64).reshape(-1, 2)
    if len(p) == 0 or len(q) == 0:
        return math.inf
    dpq = cKDTree(q).query(p)[0]
    dqp = cKDTree(p).query(q)[0]
    return float((dpq**2).mean() + (dqp**2).mean())


def _mhd_cells(a: np.ndarray, b: np.ndarray) -> float:
    return modified_hausdorff(a, b, 1.0)


def straight_line_offsets(crops: SDDCrops) -> np.ndarray:
    """Modified Hausdorff distance (cells) between each track and its ends' straight line.

    Returns
    -------
    ndarray float64 (N,)
    """
    return np.array(
        [
            _mhd_cells(straight_line_cells(crops.starts[i], crops.goals[i]), crops.paths[i])
            for i in range(len(crops))
        ]
    )


def hand_tuned_imagery_costmap(images: np.ndarray) -> np.ndarray:
    """A hand-written imagery costmap: paved ground cheap, vegetation and dark cells costly.

    With ``r, g, b`` in 0–1, ``brightness = (r + g + b) / 3`` and the excess-green index
    ``exg = 2g − r − b`` (Woebbecke et al. 1995, the usual vegetation index of RGB imagery),

    ``cost = 1 + 4 · clip(exg / 0.15, 0, 1) + 2 · clip((0.35 − brightness) / 0.25, 0, 1)``

    so grey pavement and bare ground (``exg`` ≈ 0, bright) cost 1, lawn and trees up to 5, and
    shadows, dark roofs and asphalt in shade up to 3 more. The weights were set by hand from
    what the SDD images show and were not fitted to any track.

    Parameters
    ----------
    images : ndarray (..., 3, H, W)
        RGB scaled 0–1.

    Returns
    -------
    ndarray float64 (..., H, W), in [1, 7]

    Examples
    --------
    >>> px = np.array([[0.5, 0.5, 0.5], [0.3, 0.6, 0.3], [0.05, 0.05, 0.05]]).T[:, None, :]
    >>> hand_tuned_imagery_costmap(px).round(2).tolist()
    [[1.0, 5.0, 3.0]]
    """
    x = np.asarray(images, np.float64)
    r, g, b = x[..., 0, :, :], x[..., 1, :, :], x[..., 2, :, :]
    exg = 2.0 * g - r - b
    bright = (r + g + b) / 3.0
    cost = 1.0 + 4.0 * np.clip(exg / 0.15, 0.0, 1.0) + 2.0 * np.clip((0.35 - bright) / 0.25, 0, 1)
    out: np.ndarray = cost
    return out


def baseline_costmaps(crops: SDDCrops) -> dict[str, np.ndarray | None]:
    """The costmaps (N, H, W) of :data:`BASELINES` (None for the straight line: not planned)."""
    n, s = len(crops), crops.size
    return {
        "straight_line": None,
        "uniform": np.ones((n, s, s)),
        "hand_tuned": hand_tuned_imagery_costmap(crops.images),
    }


def plan_crops(costs: np.ndarray, crops: SDDCrops) -> list[np.ndarray]:
    """Exact minimum-cost paths (K_i, 2) from each crop's start to its goal on ``costs``."""
    from trailblazer.planning.search import shortest_path

    if costs.shape != (len(crops), crops.size, crops.size):
        raise ValueError(f"costs of shape {costs.shape} for {len(crops)} crops of {crops.size}")
    out = []
    for i in range(len(crops)):
        start = (int(crops.starts[i, 0]), int(crops.starts[i, 1]))
        goal = (int(crops.goals[i, 0]), int(crops.goals[i, 1]))
        out.append(np.asarray(shortest_path(costs[i], start, goal).cells, np.int64))
    return out


def _simplified(path: np.ndarray, cost: np.ndarray | None) -> np.ndarray:
    """The path thinned as the route export thins it, redrawn as straight segments."""
    from trailblazer.planning.route import simplify_path

    if cost is None or len(path) <= 2:
        return path
    keep = simplify_path(path, cost, SIMPLIFY_SPACING_CELLS)
    parts = [straight_line_cells(path[a], path[b])[:-1] for a, b in itertools.pairwise(keep)]
    return np.vstack([*parts, path[-1:]])


def path_records(
    paths: Sequence[np.ndarray], crops: SDDCrops, costs: np.ndarray | None = None
) -> list[dict[str, float]]:
    """The metrics (module docstring) of each planned path against its crop's trajectory."""
    out = []
    for i, path in enumerate(paths):
        m = float(crops.m_per_cell[i])
        rec = path_metrics(path, crops.paths[i], m)
        traj_cells = np.argwhere(crops.traj_images[i])
        simple = _simplified(path, None if costs is None else costs[i])
        out.append(
            {
                "chamfer": chamfer_distance(path, traj_cells),
                "mhd_cells": _mhd_cells(path, crops.paths[i]),
                "mhd_m": rec["mhd_m"],
                "mhd_m_simplified": _mhd_cells(simple, crops.paths[i]) * m,
                "within_1": rec["within_1_cell"],
                "within_3": rec["within_3_cells"],
                "length_ratio": rec["length_ratio"],
            }
        )
    return out


def evaluate_methods(
    crops: SDDCrops,
    costmaps: Mapping[str, np.ndarray | None],
    progress: Callable[[str], None] | None = None,
) -> dict[str, list[dict[str, float]]]:
    """Plan on every method's costmaps and measure; None plans the straight line.

    Returns
    -------
    dict
        Method → one record per crop (see :func:`path_records`).
    """
    out: dict[str, list[dict[str, float]]] = {}
    for name, costs in costmaps.items():
        if costs is None:
            paths = [
                straight_line_cells(crops.starts[i], crops.goals[i]) for i in range(len(crops))
            ]
        else:
            paths = plan_crops(np.asarray(costs, np.float64), crops)
        out[name] = path_records(paths, crops, None if costs is None else np.asarray(costs))
        if progress is not None:
            progress(f"evaluated {name} on {len(crops)} crops")
    return out


#: (summary key, record field, statistic) of each reported figure.
_FIGURES = (
    ("mhd_median_m", "mhd_m", "median"),
    ("mhd_median_cells", "mhd_cells", "median"),
    ("chamfer_mean", "chamfer", "mean"),
    ("mhd_simplified_median_m", "mhd_m_simplified", "median"),
    ("within_1_mean", "within_1", "mean"),
    ("within_3_mean", "within_3", "mean"),
    ("length_ratio_median", "length_ratio", "median"),
)


def summarize_records(
    records: Mapping[str, Sequence[Mapping[str, float]]],
    bending: np.ndarray,
    *,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Sections ``all`` and ``bending``, each method → figures with bootstrap intervals.

    Every figure ``f`` comes with ``f_ci`` = [low, high] (95 %); ``n`` counts the crops.
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for section, mask in (("all", np.ones(len(bending), bool)), ("bending", bending)):
        out[section] = {}
        for method, recs in records.items():
            sel = [r for r, keep in zip(recs, mask, strict=True) if keep]
            fig: dict[str, Any] = {"n": len(sel)}
            for key, field, stat in _FIGURES:
                v, lo, hi = bootstrap_interval(
                    np.array([r[field] for r in sel], np.float64), stat, n_boot, seed
                )
                fig[key] = v
                fig[f"{key}_ci"] = [lo, hi]
            out[section][method] = fig
    return out


#: The bands a model must read to be evaluated on SDD crops.
SDD_BANDS = ("red", "green", "blue")
#: Format tag of ``eval --sdd`` reports.
REPORT_FORMAT = "trailblazer-sdd-eval"


def _rgb_model(model: str | os.PathLike[str], device: str) -> tuple[Any, dict[str, Any]]:
    """The network of a model file that reads exactly red, green, blue."""
    net, _, doc = load_costmap_model(model, device)
    bands = tuple(doc.get("bands", ()))
    if bands != SDD_BANDS:
        raise InputError(
            f"{model}: the model reads the bands {', '.join(bands) or '(unknown)'}, but SDD "
            "crops hold red, green, blue only; use a model trained on them (e.g. --model sdd, "
            "or trailblazer train-sdd)"
        )
    return net, doc


def evaluate_model_on_sdd(
    model: str | os.PathLike[str],
    root: str | os.PathLike[str],
    *,
    labels: Sequence[str] | None = None,
    spec: CropSpec | None = None,
    n_boot: int = 2000,
    seed: int = 0,
    device: str = "cpu",
) -> dict[str, Any]:
    """A model against the baselines on every published crop of every video under ``root``.

    The crops are fed at their own ground resolution (each covers its track and a margin), as
    the benchmark trains on them; the model's ``cell_size_m`` is reported, not applied.

    Parameters
    ----------
    model : str or path
        A shipped model's name or a model file reading ``red, green, blue``.
    root : path
        A folder in the layout of ``shared/data/sdd`` (with ``estimated_scales.yaml``).
    labels : sequence of str, optional
        Agent labels whose tracks are used (default all).

    Returns
    -------
    dict
        ``all`` and ``bending``: each method (``model`` and :data:`BASELINES`) → figures of
        :func:`summarize_records`; ``n_crops``, ``videos`` (crops per scene/video), ``crops``
        (the generator's parameters), ``model_cell_size_m`` and the median crop resolution.
    """
    from trailblazer.evaluation.metrics import predict_costmaps

    check_n_boot(n_boot)  # before the evaluation, not after it
    net, doc = _rgb_model(model, device)
    spec = spec or CropSpec()
    crops = require_crops(sdd_crops(read_sdd(root, labels=labels), spec), root, "evaluate")
    costmaps: dict[str, np.ndarray | None] = {
        "model": predict_costmaps(net, crops.images, device=device).astype(np.float64),
        **baseline_costmaps(crops),
    }
    summary = summarize_records(
        evaluate_methods(crops, costmaps),
        straight_line_offsets(crops) >= BENDING_CELLS,
        n_boot=n_boot,
        seed=seed,
    )
    keys, counts = np.unique(
        np.char.add(np.char.add(crops.scene, "/"), crops.video), return_counts=True
    )
    return {
        "format": REPORT_FORMAT,
        "model": str(model),
        "data": str(root),
        "n_crops": len(crops),
        "videos": {str(k): int(c) for k, c in zip(keys, counts, strict=True)},
        "crops": spec.to_dict(),
        "crop_m_per_cell_median": float(np.median(crops.m_per_cell)),
        "model_cell_size_m": doc.get("cell_size_m"),
        **summary,
    }
