"""Dense reference implementation of the differentiable A* of Neural A* (the test oracle).

A straightforward transcription of the published algorithm (Yonetani et al., ICML 2021,
Algorithm 1 and its repository's semantics), written for clarity, not speed: every step is
a set of full-map tensor operations and autograd records all of them.

Per step, for every sample:
  * f = g_ratio * g + (1 - g_ratio) * h with h = heuristic + cost and g detached;
  * selection: straight-through softmax of -f / sqrt(W) over the open set; its value is
    the one-hot of the open node of smallest f (ties: smallest flat index);
  * histories = clamp(histories + selection, 0, 1);
  * the selected node leaves the open set unless it is the goal;
  * each free 8-neighbour that is neither open nor closed, or open with g > g2, gets
    g = g2 (g2 = g_sel + cost_sel, or the geometric move cost), parent = selected node,
    and joins the open set;
  * the loop stops at the first step where every sample selected its goal or has an empty
    open set (where the published code would divide 0 by 0), or after the step budget.
Paths: from the goal, follow parents ``steps - 1`` times (parents start as the goal index).

``exact_st=False`` forms the straight-through value as the published code does,
``(y_hard - y).detach() + y``; its value at the selected cell can round to 1 + 1 ulp, which
makes the clamp block the gradient there (see tests/test_differentiable_astar.py).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F


class DenseOutput(NamedTuple):
    histories: torch.Tensor  # (B, 1, H, W)
    paths: torch.Tensor  # (B, 1, H, W)
    expansions: torch.Tensor  # (B,)
    success: torch.Tensor  # (B,)
    steps: int


def dense_heuristic(goal_maps: torch.Tensor, tb_factor: float = 0.001) -> torch.Tensor:
    """Chebyshev + tb_factor * Euclidean distance to the goal, (B, H, W) float32."""
    B, H, W = goal_maps.shape
    rows = torch.arange(H, dtype=torch.float32).view(1, H, 1).expand(B, H, W)
    cols = torch.arange(W, dtype=torch.float32).view(1, 1, W).expand(B, H, W)
    gr = (rows * goal_maps).sum((1, 2)).view(B, 1, 1)
    gc = (cols * goal_maps).sum((1, 2)).view(B, 1, 1)
    dy = (rows - gr).abs()
    dx = (cols - gc).abs()
    return torch.maximum(dy, dx) + tb_factor * torch.sqrt(dy * dy + dx * dx)


def _neighbours(x: torch.Tensor) -> torch.Tensor:
    """Sum over the 8 neighbours of each cell (zero padding), (B, H, W)."""
    k = torch.ones(1, 1, 3, 3, dtype=x.dtype)
    k[0, 0, 1, 1] = 0
    return F.conv2d(x.unsqueeze(1), k, padding=1)[:, 0]


def dense_astar(
    cost_maps: torch.Tensor,
    start_maps: torch.Tensor,
    goal_maps: torch.Tensor,
    obstacles_maps: torch.Tensor,
    g_ratio: float = 0.5,
    Tmax: float = 1.0,
    training: bool = True,
    move_cost: str = "published",
    exact_st: bool = True,
) -> DenseOutput:
    """Run the dense differentiable A*; all maps (B, 1, H, W); gradients flow to cost_maps."""
    cost = cost_maps[:, 0]
    start = start_maps[:, 0].float()
    goal = goal_maps[:, 0].float()
    free = obstacles_maps[:, 0].float()
    B, H, W = cost.shape
    n = H * W
    heur = dense_heuristic(goal)
    h = heur + cost
    g = torch.zeros(B, H, W)
    open_ = start.clone()
    hist = torch.zeros(B, H, W)
    goal_idx = goal.reshape(B, -1).argmax(-1)
    parents = goal_idx.view(B, 1).expand(B, n).clone()
    budget = max(1, int(Tmax * W * W)) if training else n
    sqrt_w = math.sqrt(W)
    rows = torch.arange(H, dtype=torch.float32).view(1, H, 1)
    cols = torch.arange(W, dtype=torch.float32).view(1, 1, W)
    steps = 0
    for t in range(budget):
        steps = t + 1
        f = g_ratio * g + (1 - g_ratio) * h
        is_open = open_ > 0
        has_open = is_open.reshape(B, -1).any(-1)
        f_sel = torch.where(is_open, f.detach(), torch.inf).reshape(B, -1)
        sel_idx = f_sel.argmin(-1)
        hard = F.one_hot(sel_idx, n).float() * has_open.view(B, 1).float()
        logits = torch.where(is_open, -f / sqrt_w, -torch.inf).reshape(B, -1)
        y = torch.softmax(torch.where(has_open.view(B, 1), logits, 0.0), -1)
        y = y * has_open.view(B, 1).float()
        if exact_st:
            sel = hard + (y - y.detach())
        else:
            sel = (hard - y).detach() + y
        sel = sel.reshape(B, H, W)
        hard = hard.reshape(B, H, W)
        at_goal = (hard * goal).sum((1, 2)) > 0.5
        hist = torch.clamp(hist + sel, 0, 1)
        closed = hist.detach() > 0.5
        open_ = open_ - hard * (~at_goal).view(B, 1, 1).float()
        # neighbours of the selected node and their tentative g
        nb = (_neighbours(hard) > 0.5) & (free > 0.5)
        g_sel = (g * hard).sum((1, 2)).view(B, 1, 1)
        c_sel = (cost.detach() * hard).sum((1, 2)).view(B, 1, 1)
        if move_cost == "published":
            g2 = (g_sel + c_sel).expand(B, H, W)
        else:
            sr = (rows * hard).sum((1, 2)).view(B, 1, 1)
            sc = (cols * hard).sum((1, 2)).view(B, 1, 1)
            diag = ((rows - sr).abs() + (cols - sc).abs()) > 1.5
            step = torch.where(
                diag, torch.tensor(math.sqrt(2.0), dtype=torch.float32), torch.tensor(1.0)
            )
            g2 = g_sel + step * (0.5 * (c_sel + cost.detach()))
        now_open = open_ > 0.5
        upd = nb & ((~now_open & ~closed) | (now_open & (g > g2)))
        g = torch.where(upd, g2, g).detach()
        open_ = torch.where(upd, torch.ones_like(open_), open_)
        parents = torch.where(upd.reshape(B, -1), sel_idx.view(B, 1), parents)
        empty = open_.reshape(B, -1).sum(-1) == 0
        if bool((at_goal | empty | ~has_open).all()):
            break
    # backtracking, as published: goal, then steps - 1 parent hops
    paths = torch.zeros(B, n)
    paths[torch.arange(B), goal_idx] = 1
    loc = parents[torch.arange(B), goal_idx]
    for _ in range(steps - 1):
        paths[torch.arange(B), loc] = 1
        loc = parents[torch.arange(B), loc]
    hist_hard = hist.detach() > 0.5
    success = hist_hard.reshape(B, -1)[torch.arange(B), goal_idx]
    return DenseOutput(
        hist.unsqueeze(1),
        paths.reshape(B, 1, H, W),
        hist_hard.reshape(B, -1).sum(-1),
        success,
        steps,
    )
