"""Differentiable A* search with the semantics of Neural A* (Yonetani et al., ICML 2021),
computed sparsely.

The published formulation is dense: at every step it evaluates the straight-through
softmax of ``exp(-f / sqrt(W))`` over the open set, adds the one-hot selection to the
search history (clamped to [0, 1]), expands the selected node's 8 neighbours and updates
``g`` (detached) with full-map tensor operations. Its gradient reaches the costs only
through ``h = heuristic + cost`` inside ``f = g_ratio * g + (1 - g_ratio) * h``.

This module computes the same forward outputs and the same gradient without any dense
step: the search runs in numba with a binary heap (:mod:`._dastar_kernels`), and the
backward pass of a custom :class:`torch.autograd.Function` replays it, adding at each step

    d L / d logit_u += y_u * (a_u - sum_v a_v y_v)      for u in the open set,

where ``logit = -f / sqrt(W)``, ``y`` the softmax over the open set and ``a`` the upstream
gradient of the histories, masked at the goal wherever the dense formulation's
``clamp(hist + sel, 0, 1)`` saturates (the goal stays open once reached and is re-selected
while other samples of the batch are still searching). Then
``dL/dcost = -(1 - g_ratio) / sqrt(W) * dL/dlogit``.

Selection rule (shared with the dense oracle of the test suite): the open node of smallest
float32 ``f``, ties broken by the smallest flat index (row-major). This is the published
argmax of ``exp(-f / sqrt(W))``, stated without the float32 ties that ``exp`` can create.
The search of a sample ends at its goal, at an empty open set (goal unreachable: reported
in ``success``) or at the step budget; the batch runs in lock-step like the dense loop and
stops at the first step where every sample has selected its goal or has an empty open set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from trailblazer.errors import InputError

__all__ = ["AstarOutput", "DifferentiableAstar", "heuristic_maps"]

_MOVE_COSTS = ("published", "geometric")


@dataclass
class AstarOutput:
    """Result of a batched differentiable A* search.

    Attributes
    ----------
    histories : torch.Tensor
        (B, 1, H, W) float, 1 on every selected (expanded) cell; differentiable with
        respect to the cost maps (straight-through, as published).
    paths : torch.Tensor
        (B, 1, H, W) float, 1 on the backtracked path (no gradient).
    expansions : torch.Tensor
        (B,) int64, number of expanded cells (``histories.sum``).
    success : torch.Tensor
        (B,) bool, whether the search reached the goal.
    """

    histories: torch.Tensor
    paths: torch.Tensor
    expansions: torch.Tensor
    success: torch.Tensor


def _heuristic_np(goals: np.ndarray, H: int, W: int, tb_factor: float) -> np.ndarray:
    """float32 (B, H, W) heuristic; the same float32 operations as the torch formulation."""
    gr = (goals // W).astype(np.float32)[:, None, None]
    gc = (goals % W).astype(np.float32)[:, None, None]
    dy = np.abs(np.arange(H, dtype=np.float32)[None, :, None] - gr)
    dx = np.abs(np.arange(W, dtype=np.float32)[None, None, :] - gc)
    dy, dx = np.broadcast_arrays(dy, dx)
    euc = np.sqrt(dy * dy + dx * dx)
    h: np.ndarray = np.maximum(dy, dx) + np.float32(tb_factor) * euc
    return h


def heuristic_maps(
    goal_rows: torch.Tensor,
    goal_cols: torch.Tensor,
    shape: tuple[int, int],
    tb_factor: float = 0.001,
) -> torch.Tensor:
    """Chebyshev distance plus ``tb_factor`` times the Euclidean distance to each goal.

    Parameters
    ----------
    goal_rows, goal_cols : torch.Tensor
        (B,) integer goal coordinates.
    shape : (int, int)
        Map shape (H, W).
    tb_factor : float
        Weight of the Euclidean tie-breaking term.

    Returns
    -------
    torch.Tensor
        (B, H, W) float32, in cells.

    Examples
    --------
    >>> h = heuristic_maps(torch.tensor([0]), torch.tensor([0]), (2, 3))
    >>> [round(v, 4) for v in h[0, 1].tolist()]
    [1.001, 1.0014, 2.0022]
    """
    H, W = shape
    goals = goal_rows.numpy().astype(np.int64) * W + goal_cols.numpy().astype(np.int64)
    return torch.from_numpy(np.ascontiguousarray(_heuristic_np(goals, H, W, tb_factor)))


def _one_hot_index(flat: np.ndarray, name: str) -> np.ndarray:
    ok = (np.count_nonzero(flat, axis=-1) == 1) & (flat.max(-1) == 1)
    if not ok.all():
        bad = int(np.flatnonzero(~ok)[0])
        raise InputError(f"{name}[{bad}] must be one-hot (a single 1, zeros elsewhere)")
    idx: np.ndarray = flat.argmax(-1).astype(np.int64)
    return idx


class _Params(NamedTuple):
    """Search settings shared by the forward pass and its replay."""

    #: ``g_ratio`` and ``1 - g_ratio`` as float32 (the coefficients of ``f``).
    a: np.float32
    b: np.float32
    #: ``g_ratio`` as given (for the gradient scale).
    g_ratio: float
    #: Geometric move costs (else the published ones).
    geometric: bool
    #: Step budget.
    budget: int


#: The search inputs of a batch: costs, ``heuristic + cost``, free cells, starts and goals.
_Inputs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
#: What the forward search returns: histories, parents, step count and per-sample states.
_Results = tuple[np.ndarray, np.ndarray, int, np.ndarray]


def _search(inputs: _Inputs, params: _Params) -> _Results:
    """Run the batched forward search (:func:`._dastar_kernels.search_forward`)."""
    from trailblazer.planning import _dastar_kernels as K

    return K.search_forward(*inputs, params.a, params.b, params.geometric, params.budget)


def _as_histories(hist: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    """Flat (B, H*W) histories or paths as a (B, 1, H, W) float tensor on ``like``'s device."""
    B, _, H, W = like.shape
    out = torch.from_numpy(hist.reshape(B, 1, H, W).astype(np.float32))
    return out.to(device=like.device, dtype=like.dtype)


class _SparseAstarFn(torch.autograd.Function):
    """Histories of the search as a function of the cost maps (see the module docstring)."""

    @staticmethod
    def forward(
        ctx: Any,
        cost: torch.Tensor,
        inputs: _Inputs,
        params: _Params,
    ) -> torch.Tensor:  # type: ignore[override]
        results = _search(inputs, params)
        ctx.saved = (inputs, results[2], results[3][:, 2].copy(), params)
        ctx.results = results
        return _as_histories(results[0], cost[:, None])

    @staticmethod
    def backward(ctx: Any, grad_hist: torch.Tensor) -> tuple[Any, ...]:  # type: ignore[override]
        from trailblazer.planning import _dastar_kernels as K

        saved: tuple[_Inputs, int, np.ndarray, _Params] = ctx.saved
        inputs, n_steps, t_last, params = saved
        G = np.ascontiguousarray(grad_hist.detach().cpu().numpy(), dtype=np.float32)
        B, H, W = inputs[0].shape
        inv_sqrt_w = 1.0 / math.sqrt(W)
        grad_l = K.search_backward(
            *inputs,
            params.a,
            params.b,
            params.geometric,
            n_steps,
            t_last,
            G.reshape(B, H, W),
            inv_sqrt_w,
        )
        grad = grad_l * (-(1.0 - params.g_ratio) * inv_sqrt_w)
        g = torch.from_numpy(grad.reshape(B, H, W)).to(
            device=grad_hist.device, dtype=grad_hist.dtype
        )
        return g, None, None


class DifferentiableAstar(torch.nn.Module):
    """Batched differentiable A* with the published Neural A* semantics, computed sparsely.

    Parameters
    ----------
    g_ratio : float
        Weight of ``g`` in ``f = g_ratio * g + (1 - g_ratio) * h`` (0.5: A*, 0: best-first).
    Tmax : float
        In training mode, the search may run ``max(1, int(Tmax * W * W))`` steps (W = map width,
        as published). In eval mode it searches the whole map (``H * W`` steps).
    move_cost : {"published", "geometric"}
        ``"published"``: a move costs the cost of the expanded cell. ``"geometric"``: a move
        costs its length (1 or sqrt 2) times the mean of the two cells' costs, as the
        long-range planner charges it.
    tb_factor : float
        Weight of the Euclidean tie-breaking term of the heuristic.

    Notes
    -----
    Inputs are (B, 1, H, W): ``cost_maps`` (float, the only input with a gradient),
    one-hot ``start_maps`` and ``goal_maps``, and ``obstacles_maps`` (1 where a cell is
    free, 0 where blocked; a blocked cell is never opened). The search runs on the CPU in
    float32 whatever the device of the inputs; outputs come back on the inputs' device.

    Examples
    --------
    >>> import torch
    >>> B, H, W = 1, 4, 4
    >>> cost = torch.full((B, 1, H, W), 0.5, requires_grad=True)
    >>> start = torch.zeros(B, 1, H, W); start[0, 0, 0, 0] = 1
    >>> goal = torch.zeros(B, 1, H, W); goal[0, 0, 3, 3] = 1
    >>> out = DifferentiableAstar().eval()(cost, start, goal, torch.ones(B, 1, H, W))
    >>> int(out.paths.sum()), bool(out.success[0]), int(out.expansions[0])
    (4, True, 4)
    >>> out.histories.sum().backward(); cost.grad.shape
    torch.Size([1, 1, 4, 4])
    """

    def __init__(
        self,
        g_ratio: float = 0.5,
        Tmax: float = 1.0,
        move_cost: str = "published",
        tb_factor: float = 0.001,
    ) -> None:
        super().__init__()
        if not 0.0 <= g_ratio <= 1.0:
            raise InputError(f"g_ratio must lie in [0, 1], got {g_ratio}")
        if not 0.0 < Tmax <= 1.0:
            raise InputError(f"Tmax must lie in (0, 1], got {Tmax}")
        if move_cost not in _MOVE_COSTS:
            raise InputError(f"move_cost must be one of {_MOVE_COSTS}, got {move_cost!r}")
        self.g_ratio = float(g_ratio)
        self.Tmax = float(Tmax)
        self.move_cost = move_cost
        self.tb_factor = float(tb_factor)

    def extra_repr(self) -> str:
        return f"g_ratio={self.g_ratio}, Tmax={self.Tmax}, move_cost={self.move_cost!r}"

    def budget(self, shape: tuple[int, int]) -> int:
        """Number of search steps allowed on a map of ``shape`` (H, W) in the current mode."""
        H, W = shape
        return max(1, int(self.Tmax * W * W)) if self.training else H * W

    def forward(
        self,
        cost_maps: torch.Tensor,
        start_maps: torch.Tensor,
        goal_maps: torch.Tensor,
        obstacles_maps: torch.Tensor,
    ) -> AstarOutput:
        """Search every sample; see the class docstring for the inputs.

        Returns
        -------
        AstarOutput
        """
        from trailblazer.planning import _dastar_kernels as K

        inputs = _search_inputs(cost_maps, start_maps, goal_maps, obstacles_maps, self.tb_factor)
        H, W = inputs[0].shape[1:]
        params = _Params(
            np.float32(self.g_ratio),
            np.float32(1.0 - self.g_ratio),
            self.g_ratio,
            self.move_cost == "geometric",
            self.budget((H, W)),
        )
        cost = cost_maps[:, 0]
        hist: torch.Tensor
        if torch.is_grad_enabled() and cost.requires_grad:
            # torch's Function.apply is untyped
            hist = _SparseAstarFn.apply(cost, inputs, params)  # type: ignore[no-untyped-call]
            hist_np, parent, n_steps, states = hist.grad_fn.results  # type: ignore[union-attr]
        else:
            hist_np, parent, n_steps, states = _search(inputs, params)
            hist = _as_histories(hist_np, cost_maps)
        paths = _as_histories(K.backtrack(parent, inputs[4], n_steps), cost_maps)
        expansions = torch.from_numpy(hist_np.sum(-1).astype(np.int64)).to(cost_maps.device)
        success = torch.from_numpy(states[:, 1] > 0).to(cost_maps.device)
        return AstarOutput(histories=hist, paths=paths, expansions=expansions, success=success)


def _search_inputs(
    cost_maps: torch.Tensor,
    start_maps: torch.Tensor,
    goal_maps: torch.Tensor,
    obstacles_maps: torch.Tensor,
    tb_factor: float,
) -> _Inputs:
    """The kernels' inputs ``(cost, hh, free, starts, goals)`` of (B, 1, H, W) maps, checked.

    Raises
    ------
    InputError
        Maps of other shapes or empty, non-finite costs, start or goal maps not one-hot,
        obstacle maps not binary.
    """
    for name, t in (
        ("cost_maps", cost_maps),
        ("start_maps", start_maps),
        ("goal_maps", goal_maps),
        ("obstacles_maps", obstacles_maps),
    ):
        if t.ndim != 4 or t.shape[1] != 1:
            raise InputError(f"{name} must have shape (B, 1, H, W), got {tuple(t.shape)}")
        if t.shape != cost_maps.shape:
            raise InputError(
                f"{name} has shape {tuple(t.shape)}, cost_maps {tuple(cost_maps.shape)}"
            )
    B, _, H, W = cost_maps.shape
    if B == 0 or H == 0 or W == 0:
        raise InputError(f"empty input of shape {tuple(cost_maps.shape)}")
    cost_np = np.ascontiguousarray(cost_maps[:, 0].detach().cpu().numpy(), dtype=np.float32)
    if not np.isfinite(cost_np).all():
        raise InputError("cost_maps contains NaN or infinite values")
    starts = _one_hot_index(start_maps.detach().cpu().numpy().reshape(B, -1), "start_maps")
    goals = _one_hot_index(goal_maps.detach().cpu().numpy().reshape(B, -1), "goal_maps")
    obst = obstacles_maps.detach().cpu().numpy().reshape(B, H, W)
    free = np.ascontiguousarray(obst != 0)
    if not ((obst == 0) | (obst == 1)).all():
        raise InputError("obstacles_maps must be binary (1 = free, 0 = blocked)")
    hh = np.ascontiguousarray(_heuristic_np(goals, H, W, tb_factor) + cost_np)
    return cost_np, hh, free, starts, goals
