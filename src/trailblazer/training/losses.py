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

:func:`visitation_cost_loss` uses every demonstration that crosses an image, not only the
one being planned: where many demonstrations pass, the ground is cheap. It regresses the log
cost onto the log of the costmap a visitation density implies,
``1 + contrast · (1 − density)``: the visitation-matching signal of maximum-entropy inverse
reinforcement learning (Ziebart et al., AAAI 2008; deep MaxEnt IRL, Wulfmeier et al. 2016),
taken as a dense per-cell target. A single path says little about the cells it does not
cross; the density of all the demonstrations says where people go and where they never do.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from trailblazer.errors import NoPathError

__all__ = ["history_l1_loss", "path_weight_map", "path_cost_margin_loss", "visitation_cost_loss"]


def history_l1_loss(histories: torch.Tensor, path_maps: torch.Tensor) -> torch.Tensor:
    """The paper's loss: mean |history − expert path map| over all cells of the batch."""
    return (histories - path_maps).abs().mean()


def visitation_cost_loss(
    cost: torch.Tensor, visitation: torch.Tensor, contrast: float
) -> torch.Tensor:
    """Mean squared log-ratio between ``cost`` and the costmap a visitation density implies.

    ``mean((log cost − log(1 + contrast · (1 − visitation)))²)``: a cell every
    demonstration crosses (density 1) should cost 1, a cell none crosses ``1 + contrast``.
    Log space makes it a ratio, as path costs compare.

    Parameters
    ----------
    cost : Tensor (B, 1, H, W)
        Positive predicted costs.
    visitation : Tensor (B, 1, H, W)
        Demonstration density in [0, 1].
    contrast : float
        Cost of a never-visited cell over a fully visited one, minus 1 (> 0).

    Examples
    --------
    >>> c = torch.tensor([[[[1.0, 4.0]]]])
    >>> float(visitation_cost_loss(c, torch.tensor([[[[1.0, 0.0]]]]), 3.0))
    0.0
    """
    target = 1.0 + contrast * (1.0 - visitation.clamp(0.0, 1.0))
    return (torch.log(cost) - torch.log(target)).pow(2).mean()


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
    cost: torch.Tensor,
    free: torch.Tensor,
    segments: Sequence[np.ndarray],
    margin: float = 0.2,
    tolerance_cells: int = 0,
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
    tolerance_cells : int
        0: the expert is the recorded path itself. ``r > 0``: the expert is a *corridor*,
        the cells within ``r`` cells (Chebyshev) of the recorded path, and ``C(expert)`` is
        the cost of the cheapest path inside it. A recorded trajectory wobbles within the
        walkway it follows, and no costmap read from the ground can make those wobbles the
        cheapest path; with a corridor the loss reaches 0 as soon as the cheapest path
        keeps to the corridor (and cells inside it are not discounted).

    Returns
    -------
    Tensor (scalar)
        0 when every expert path is the cheapest by the margin; samples whose
        segment has fewer than two cells count as 0.

    Examples
    --------
    >>> c = torch.ones(1, 1, 3, 5, requires_grad=True)
    >>> seg = np.array([[0, 0], [1, 1], [1, 2], [1, 3], [0, 4]])  # a detour through row 1
    >>> float(path_cost_margin_loss(c, torch.ones(1, 1, 3, 5), [seg], 0.0)) > 0
    True
    >>> float(path_cost_margin_loss(c, torch.ones(1, 1, 3, 5), [seg], 0.0, tolerance_cells=1))
    0.0
    """
    if not 0 <= margin < 1:
        raise ValueError(f"margin must be in [0, 1), got {margin}")
    if tolerance_cells < 0:
        raise ValueError(f"tolerance_cells must be >= 0, got {tolerance_cells}")
    b, _, h, w = cost.shape
    c = cost.detach().to("cpu", torch.float64).numpy()[:, 0]
    fr = free.detach().cpu().numpy()[:, 0] > 0.5
    w_exp = np.zeros((b, h, w))
    w_alt = np.zeros((b, h, w))
    valid = np.zeros(b, dtype=bool)
    for j, seg in enumerate(segments):  # one or two exact searches per sample (numba inside)
        seg = np.asarray(seg, dtype=np.int64)
        if len(seg) < 2:
            continue
        pair = _expert_and_rival(c[j], fr[j], seg, margin, tolerance_cells)
        if pair is None:  # pragma: no cover - the expert path itself is free
            continue
        w_exp[j], w_alt[j] = pair
        valid[j] = True
    if not valid.any():
        return cost.sum() * 0.0
    cc = cost[:, 0]
    ce = (cc * torch.from_numpy(w_exp).to(cc)).sum(dim=(1, 2))
    ca = (cc * torch.from_numpy(w_alt).to(cc)).sum(dim=(1, 2))
    m = torch.from_numpy(valid).to(cc.device)
    gap = (torch.log(ce[m]) - torch.log(ca[m])).clamp_min(0.0)
    return gap.sum() / b


def _expert_and_rival(
    c: np.ndarray, free: np.ndarray, seg: np.ndarray, margin: float, tolerance: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """Weight maps (H, W) of the expert's cost and of its best rival's augmented cost."""
    from scipy import ndimage

    from trailblazer.planning.search import shortest_path

    h, w = c.shape
    on = np.zeros((h, w), dtype=bool)
    on[seg[:, 0], seg[:, 1]] = True
    start, goal = tuple(seg[0]), tuple(seg[-1])
    expert = seg
    if tolerance > 0:
        on = ndimage.binary_dilation(on, np.ones((3, 3), bool), iterations=tolerance)
        try:
            expert = np.asarray(shortest_path(np.where(on, c, np.inf), start, goal).cells)
        except NoPathError:  # pragma: no cover - the recorded path lies inside
            return None
    factor = np.where(on, 1.0, 1.0 - margin)
    aug = np.where(free | on, c * factor, np.inf)
    try:
        alt = np.asarray(shortest_path(aug, start, goal).cells)
    except NoPathError:  # pragma: no cover - the expert path itself is free
        return None
    return path_weight_map(expert, (h, w)), path_weight_map(alt, (h, w)) * factor
