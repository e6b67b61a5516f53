"""Evaluating costmaps against expert demonstrations on held-out worlds.

For every instance and method (the learned ``model``, the ``hand_tuned``
baseline, the ``true_cost`` upper bound) the exact planner
(:func:`trailblazer.planning.search.shortest_path`) plans from the expert's start
to its goal on the method's costmap, with cells of lethal semantic codes
impassable for the learned and hand-tuned maps (the true cost marks its own
lethal cells). Per instance:

``history_l1``
    mean |search history − expert path map| of the differentiable A*
    (``move_cost="geometric"``, eval mode: the whole map) on the costmap —
    the paper's loss;
``path_cost_ratio``
    true cost of the planned path ÷ true cost of the expert path (``inf`` when
    the path crosses a cell that is lethal under the true cost or no path is
    found);
``mhd_m``
    modified Hausdorff distance (Dubuisson & Jain 1994: the larger of the two
    mean nearest-neighbour distances) between planned and expert paths, metres;
``success``
    the path reaches the goal and crosses no lethal cell.

The summary gives, per method, the median ratio, the median MHD, the mean
history L1 and the success rate.

The **hand-tuned** costmap is the traditional linear combination of the
normalised layers (see :func:`hand_tuned_costmap`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from trailblazer.errors import InputError, NoPathError
from trailblazer.sim.experts import path_map

__all__ = [
    "bootstrap_interval",
    "HAND_TUNED_WEIGHTS",
    "hand_tuned_costmap",
    "predict_costmaps",
    "modified_hausdorff",
    "evaluate_costmaps",
    "summarize",
]

log = logging.getLogger(__name__)

#: Weights of the hand-tuned costmap on the normalised channels (see hand_tuned_costmap).
HAND_TUNED_WEIGHTS: dict[str, float] = {
    "bias": 1.0,
    "semantic": 2.0,
    "height": 1.0,
    "slope": 4.0,
    "intensity": 0.0,
}


def hand_tuned_costmap(
    inputs: np.ndarray, weights: Mapping[str, float] = HAND_TUNED_WEIGHTS
) -> np.ndarray:
    """The traditional costmap: a fixed linear combination of the normalised layers.

    ``cost = bias + w_sem · semantic/5 + w_h · |relative height| + w_slope · slope/45°
    + w_int · intensity``, with the default weights 1, 2, 1, 4, 0: flat open
    ground costs 1.4, vegetation 2.2, a 22.5° slope adds 2. Lethal semantic codes
    are blocked separately by the evaluation.

    Parameters
    ----------
    inputs : ndarray (..., 4+, H, W)
        Normalised channels semantic, height, slope, intensity (extra ignored).

    Returns
    -------
    ndarray float64 (..., H, W), >= bias

    Examples
    --------
    >>> x = np.zeros((4, 1, 2)); x[0] = 0.2; x[2, 0, 1] = 0.5
    >>> hand_tuned_costmap(x).round(3).tolist()
    [[1.4, 3.4]]
    """
    x = np.asarray(inputs, dtype=np.float64)
    w = dict(HAND_TUNED_WEIGHTS, **weights)
    return np.asarray(
        w["bias"]
        + w["semantic"] * x[..., 0, :, :]
        + w["height"] * np.abs(x[..., 1, :, :])
        + w["slope"] * x[..., 2, :, :]
        + w["intensity"] * x[..., 3, :, :]
    )


def predict_costmaps(
    model: Any, inputs: np.ndarray, *, batch_size: int = 64, device: str = "cpu"
) -> np.ndarray:
    """Network costs (N, H, W) float32 for normalised inputs (N, C, H, W)."""
    import torch

    out = []
    model.eval()
    with torch.no_grad():
        for k in range(0, len(inputs), batch_size):
            x = torch.from_numpy(np.asarray(inputs[k : k + batch_size], dtype=np.float32))
            out.append(model(x.to(device))[:, 0].cpu().numpy())
    return np.concatenate(out) if out else np.empty((0, *inputs.shape[2:]), np.float32)


def modified_hausdorff(a: np.ndarray, b: np.ndarray, cell_size_m: float = 1.0) -> float:
    """Modified Hausdorff distance between two cell sets (N, 2) and (M, 2), in metres.

    >>> modified_hausdorff(np.array([[0, 0], [0, 1]]), np.array([[1, 0], [1, 1], [1, 2]]), 2.0)
    2.2761
    """
    from scipy.spatial import cKDTree

    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        return math.inf
    dab = cKDTree(b).query(a)[0].mean()
    dba = cKDTree(a).query(b)[0].mean()
    return round(float(max(dab, dba)) * cell_size_m, 4)


def _history_l1(
    costmaps: np.ndarray,
    free: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    path_maps: np.ndarray,
    batch_size: int,
) -> np.ndarray:
    """Per-instance history L1 of the differentiable A* in eval mode."""
    import torch

    from trailblazer.planning.differentiable import DifferentiableAstar

    planner = DifferentiableAstar(move_cost="geometric").eval()
    n, h, w = costmaps.shape
    out = np.empty(n)
    for k in range(0, n, batch_size):
        sl = slice(k, min(k + batch_size, n))
        c = costmaps[sl].astype(np.float64)
        fr = free[sl] & np.isfinite(c)
        fill = np.nanmax(np.where(fr, c, np.nan)) if fr.any() else 1.0
        c = np.where(fr, c, fill)
        m = c.shape[0]
        s = np.zeros((m, 1, h, w), np.float32)
        g = np.zeros((m, 1, h, w), np.float32)
        s[np.arange(m), 0, starts[sl, 0], starts[sl, 1]] = 1
        g[np.arange(m), 0, goals[sl, 0], goals[sl, 1]] = 1
        fr[np.arange(m), starts[sl, 0], starts[sl, 1]] = True
        fr[np.arange(m), goals[sl, 0], goals[sl, 1]] = True
        with torch.no_grad():
            res = planner(
                torch.from_numpy(c.astype(np.float32)[:, None]),
                torch.from_numpy(s),
                torch.from_numpy(g),
                torch.from_numpy(fr.astype(np.float32)[:, None]),
            )
        diff = np.abs(res.histories[:, 0].numpy() - path_maps[sl])
        out[sl] = diff.reshape(m, -1).mean(axis=1)
    return out


def evaluate_costmaps(
    costmaps: Mapping[str, np.ndarray],
    *,
    true_cost: np.ndarray,
    free: np.ndarray,
    paths: list[np.ndarray],
    expert_cost: np.ndarray | None,
    cell_size_m: float,
    history: bool = True,
    batch_size: int = 64,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Per-instance metrics and a summary for each method.

    Parameters
    ----------
    costmaps : mapping name -> ndarray (N, H, W)
        Costs per metre of each method; NaN/inf impassable.
    true_cost : ndarray (N, H, W)
        True costs (``inf`` lethal).
    free : bool ndarray (N, H, W)
        Cells not blocked by lethal semantic codes (applied to every method
        except ``"true_cost"``).
    paths : list of ndarray (N_i, 2)
        Expert paths (start to goal).
    expert_cost : ndarray (N,), optional
        True costs of the expert paths (computed when None).
    cell_size_m : float
    history : bool
        Also compute the history L1 (differentiable A* on each costmap).
    progress : callable, optional
        Called with 1 after each instance of each method.

    Returns
    -------
    dict with ``summary`` (method -> metrics) and ``instances`` (list of dicts).
    """
    from trailblazer.planning.search import path_cost

    n = len(paths)
    h, w = true_cost.shape[1:]
    starts = np.array([p[0] for p in paths], dtype=np.int64)
    goals = np.array([p[-1] for p in paths], dtype=np.int64)
    if expert_cost is None:
        expert_cost = np.array([path_cost(true_cost[i], paths[i], cell_size_m) for i in range(n)])
    pmaps = np.stack([path_map((h, w), p) for p in paths]) if n else np.zeros((0, h, w))
    records: list[dict[str, Any]] = [
        {"instance": i, "expert_cost": float(expert_cost[i]), "methods": {}} for i in range(n)
    ]
    for name, cm in costmaps.items():
        cm, plan = _method_costs(name, cm, true_cost, free)
        hl1 = (
            _history_l1(plan, np.isfinite(plan), starts, goals, pmaps, batch_size)
            if history
            else np.full(n, np.nan)
        )
        for i in range(n):
            pc = _with_ends_open(plan[i], cm[i], (tuple(starts[i]), tuple(goals[i])))
            rec = _plan_record(pc, true_cost[i], paths[i], expert_cost[i], cell_size_m)
            records[i]["methods"][name] = {"history_l1": float(hl1[i]), **rec}
            if progress:
                progress(1)
    return {"summary": summarize(records, list(costmaps)), "instances": records}


def _method_costs(
    name: str, cm: np.ndarray, true_cost: np.ndarray, free: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A method's costs as float64 and the costs planned on (lethal cells blocked).

    The ``"true_cost"`` method keeps its own lethal cells; the others are blocked outside
    ``free``.

    Raises
    ------
    ValueError
        If the costmaps do not have the shape of ``true_cost``.
    """
    cm = np.asarray(cm, dtype=np.float64)
    if cm.shape != true_cost.shape:
        raise ValueError(f"costmap {name!r} has shape {cm.shape}, expected {true_cost.shape}")
    plan = cm.copy() if name == "true_cost" else np.where(free, cm, np.inf)
    return cm, plan


def _with_ends_open(
    plan: np.ndarray, cm: np.ndarray, ends: tuple[tuple[int, ...], tuple[int, ...]]
) -> np.ndarray:
    """A copy of ``plan`` with blocked end cells opened (a recorded path may start on one).

    An opened end takes the method's own cost there, or 1 where that is not finite either.
    """
    pc = plan.copy()
    for end in ends:
        if not np.isfinite(pc[end]):
            pc[end] = cm[end] if np.isfinite(cm[end]) else 1.0
    return pc


def _plan_record(
    plan: np.ndarray,
    true_cost: np.ndarray,
    expert: np.ndarray,
    expert_cost: float,
    cell_size_m: float,
) -> dict[str, Any]:
    """Plan from the expert's start to its goal on ``plan`` and score the path.

    Parameters
    ----------
    plan : ndarray (H, W)
        Costs planned on (ends passable).
    true_cost : ndarray (H, W)
        True costs (``inf`` lethal).
    expert : ndarray (N, 2)
        Expert path.
    expert_cost : float
        Its true cost.
    cell_size_m : float

    Returns
    -------
    dict
        ``reached``, ``path_cost``, ``path_cost_ratio``, ``mhd_m`` and ``success`` (no path:
        not reached, infinite metrics).
    """
    from trailblazer.planning.search import path_cost, shortest_path

    try:
        gp = shortest_path(plan, tuple(expert[0]), tuple(expert[-1]), cell_size=cell_size_m)
    except NoPathError:
        return {
            "reached": False,
            "path_cost": math.inf,
            "path_cost_ratio": math.inf,
            "mhd_m": math.inf,
            "success": False,
        }
    cells = np.asarray(gp.cells)
    tc = path_cost(true_cost, cells, cell_size_m)
    return {
        "reached": True,
        "path_cost": tc,
        "path_cost_ratio": (tc / expert_cost) if expert_cost > 0 else 1.0,
        "mhd_m": modified_hausdorff(cells, expert, cell_size_m),
        "success": bool(np.isfinite(tc)),
    }


def summarize(records: list[dict[str, Any]], methods: list[str]) -> dict[str, dict[str, Any]]:
    """Median ratio, median MHD, mean history L1 and success rate per method."""
    out: dict[str, dict[str, Any]] = {}
    for m in methods:
        rs = [r["methods"][m] for r in records if m in r["methods"]]
        if not rs:
            continue
        ratio = np.array([r["path_cost_ratio"] for r in rs], dtype=np.float64)
        mhd = np.array([r["mhd_m"] for r in rs], dtype=np.float64)
        hl1 = np.array([r["history_l1"] for r in rs], dtype=np.float64)
        ok = np.array([r["success"] for r in rs], dtype=bool)
        fin = ratio[np.isfinite(ratio)]
        out[m] = {
            "n": len(rs),
            "path_cost_ratio_median": float(np.median(ratio)),
            "path_cost_ratio_mean_success": float(fin.mean()) if fin.size else math.inf,
            "path_cost_ratio_p90": float(np.quantile(ratio, 0.9, method="higher")),
            "mhd_median_m": float(np.median(mhd)),
            "history_l1": float(np.nanmean(hl1)) if np.isfinite(hl1).any() else math.nan,
            "success_rate": float(ok.mean()),
        }
    return out


def check_n_boot(n_boot: Any) -> None:
    """Refuse a bootstrap resample count that is not a whole number >= 1 (0 was numpy's
    IndexError, -5 its ValueError, after the whole evaluation had run)."""
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) or n_boot < 1:
        raise InputError(f"n_boot {n_boot!r}: the bootstrap needs a whole number >= 1 of resamples")


def bootstrap_interval(
    values: np.ndarray, statistic: str, n_boot: int, seed: int, alpha: float = 0.05
) -> tuple[float, float, float]:
    """A statistic (``"mean"`` or ``"median"``) and its percentile-bootstrap interval.

    Examples
    --------
    >>> v, lo, hi = bootstrap_interval(np.arange(10.0), "median", 1000, 0)
    >>> v, lo <= v <= hi
    (4.5, True)
    """
    if statistic not in ("mean", "median"):
        raise ValueError(f"statistic must be 'mean' or 'median', got {statistic!r}")
    check_n_boot(n_boot)
    fn = np.mean if statistic == "mean" else np.median
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    stats = np.empty(n_boot)
    for k in range(0, n_boot, 1000):  # chunks bound the memory
        m = min(1000, n_boot - k)
        stats[k : k + m] = fn(v[rng.integers(0, v.size, (m, v.size))], axis=-1)
    lo, hi = np.quantile(stats, [alpha / 2, 1 - alpha / 2])
    return (float(fn(v)), float(lo), float(hi))
