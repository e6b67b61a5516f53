"""Losses for learning costmaps from demonstrations.

:func:`history_l1_loss` is the paper's loss (Neural A*): the mean L1 distance
between the differentiable A*'s search history and the expert's path map. It
rewards a search that expands only along the expert path, which makes costs
low on the path and high around it, but it never compares the *cost* of the
expert path with that of the path an exact planner would take: a costmap can
reach a low history loss while the exact planner still cuts a corner through
something the expert avoided.

:func:`path_cost_margin_loss` adds that comparison, in the manner of maximum
margin planning (Ratliff, Bagnell & Zinkevich, ICML 2006): for each sample it
plans the exact minimum-cost path ``Q`` on the predicted costs made cheaper by
a margin off the expert path (loss-augmented planning), and penalises
``log C(P) − log C_aug(Q)`` where ``P`` is the expert path and ``C`` the
geometric path cost (step length × mean of the two cells' costs, as the
long-range planner uses). The term is zero exactly when the expert path is the
cheapest by at least the margin; it is scale-free (a ratio), so it does not
fight the bounded output of the network, and its gradient raises the costs of
the cells the planner would wrongly take and lowers those of the expert path.
The exact planner runs on the detached costs (numba Dijkstra/A*; no gradient
flows through the choice of ``Q``, as in maximum margin planning).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from trailblazer.errors import NoPathError

__all__ = ["history_l1_loss", "path_weight_map", "path_cost_margin_loss"]


def history_l1_loss(histories: torch.Tensor, path_maps: torch.Tensor) -> torch.Tensor:
    """The paper's loss: mean |history − expert path map| over all cells of the batch."""
    return (histories - path_maps).abs().mean()


def path_weight_map(cells: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Weights ``w`` (H, W) with ``Σ w · cost`` = geometric cost of the path ``cells``.

    A move from ``a`` to ``b`` costs ``|b − a| · (cost[a] + cost[b]) / 2`` (in
    cell units), so every cell gets half the length of each step that touches it.
    ``(cost * w).sum()`` on a tensor is the torch twin (with a gradient) of
    :func:`trailblazer.planning.search.path_cost` with ``cell_size=1``; the steps are
    :func:`~trailblazer.planning.search.step_lengths`.

    Parameters
    ----------
    cells : ndarray (N, 2) int
        8-connected path, start to goal.
    shape : (H, W)

    Returns
    -------
    ndarray float64 (H, W)

    Examples
    --------
    >>> path_weight_map(np.array([[0, 0], [0, 1], [1, 2]]), (2, 3)).round(3).tolist()
    [[0.5, 1.207, 0.0], [0.0, 0.0, 0.707]]
    """
    from trailblazer.planning.search import step_lengths

    cells = np.asarray(cells, dtype=np.int64)
    w = np.zeros(shape, dtype=np.float64)
    if len(cells) < 2:
        return w
    half = 0.5 * step_lengths(cells, 1.0)
    np.add.at(w, (cells[:-1, 0], cells[:-1, 1]), half)
    np.add.at(w, (cells[1:, 0], cells[1:, 1]), half)
    return w


def path_cost_margin_loss(
    cost: torch.Tensor, free: torch.Tensor, segments: Sequence[np.ndarray], margin: float = 0.2
) -> torch.Tensor:
    """Mean over the batch of ``log C(expert) − log C_aug(best path)`` (>= 0).

    Parameters
    ----------
    cost : Tensor (B, 1, H, W)
        Predicted costs (> 0), with gradient.
    free : Tensor (B, 1, H, W)
        1 where the planner may enter a cell.
    segments : sequence of ndarray (N_j, 2)
        Expert path of each sample, start to goal (its cells must be free).
    margin : float in [0, 1)
        Cells off the expert path cost ``1 − margin`` times their cost while
        the competing path is planned.

    Returns
    -------
    Tensor (scalar)
        0 when every expert path is the cheapest by the margin; samples whose
        segment has fewer than two cells count as 0.
    """
    from trailblazer.planning.search import shortest_path

    if not 0 <= margin < 1:
        raise ValueError(f"margin must be in [0, 1), got {margin}")
    b, _, h, w = cost.shape
    c = cost.detach().to("cpu", torch.float64).numpy()[:, 0]
    fr = free.detach().cpu().numpy()[:, 0] > 0.5
    w_exp = np.zeros((b, h, w))
    w_alt = np.zeros((b, h, w))
    valid = np.zeros(b, dtype=bool)
    for j, seg in enumerate(segments):  # one exact search per sample (numba inside)
        seg = np.asarray(seg, dtype=np.int64)
        if len(seg) < 2:
            continue
        on = np.zeros((h, w), dtype=bool)
        on[seg[:, 0], seg[:, 1]] = True
        factor = np.where(on, 1.0, 1.0 - margin)
        aug = np.where(fr[j] | on, c[j] * factor, np.inf)
        try:
            alt = np.asarray(shortest_path(aug, tuple(seg[0]), tuple(seg[-1])).cells)
        except NoPathError:  # pragma: no cover - the expert path itself is free
            continue
        w_exp[j] = path_weight_map(seg, (h, w))
        w_alt[j] = path_weight_map(alt, (h, w)) * factor
        valid[j] = True
    if not valid.any():
        return cost.sum() * 0.0
    cc = cost[:, 0]
    ce = (cc * torch.from_numpy(w_exp).to(cc)).sum(dim=(1, 2))
    ca = (cc * torch.from_numpy(w_alt).to(cc)).sum(dim=(1, 2))
    m = torch.from_numpy(valid).to(cc.device)
    gap = (torch.log(ce[m]) - torch.log(ca[m])).clamp_min(0.0)
    return gap.sum() / b
