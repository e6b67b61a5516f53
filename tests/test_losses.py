"""The path-cost margin loss (maximum margin planning) against plain path-cost oracles."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from trailblazer.planning.search import shortest_path
from trailblazer.sim.experts import path_cost
from trailblazer.training.losses import path_cost_margin_loss, path_weight_map


def _random_walk(rng: np.random.Generator, n: int, size: int) -> np.ndarray:
    steps = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)])
    p = [np.array([size // 2, size // 2])]
    for k in rng.integers(0, 8, n):
        p.append(np.clip(p[-1] + steps[k], 0, size - 1))
    cells = np.array(p)
    keep = np.r_[True, np.any(np.diff(cells, axis=0) != 0, axis=1)]  # drop clipped repeats
    return cells[keep]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 30))
def test_weight_map_gives_the_geometric_path_cost(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    cells = _random_walk(rng, n, 12)
    cost = rng.uniform(0.1, 5.0, (12, 12))
    w = path_weight_map(cells, cost.shape)
    # Oracle: the simulator's step-by-step path cost (cell size 1).
    assert float((w * cost).sum()) == pytest.approx(path_cost(cost, cells, 1.0), rel=1e-12)


def _batch(cost: np.ndarray) -> torch.Tensor:
    return torch.tensor(cost[None, None], dtype=torch.float64, requires_grad=True)


def test_zero_when_the_expert_is_cheapest_by_the_margin() -> None:
    cost = np.full((9, 9), 5.0)
    seg = np.array([(4, c) for c in range(9)])
    cost[4, :] = 1.0  # a cheap corridor: any detour costs far more than 20 % extra
    c = _batch(cost)
    loss = path_cost_margin_loss(c, torch.ones_like(c), [seg], margin=0.2)
    assert float(loss.detach()) == 0.0


def test_penalises_a_cheaper_alternative_with_the_right_gradient() -> None:
    cost = np.ones((9, 9))
    seg = np.array([(4, 0), (3, 1), (2, 2), (2, 3), (2, 4), (2, 5), (2, 6), (3, 7), (4, 8)])
    c = _batch(cost)
    loss = path_cost_margin_loss(c, torch.ones_like(c), [seg], margin=0.2)
    # Oracle: log(C(expert) / C_aug(best)) with the planner run on the augmented costs.
    on = np.zeros((9, 9), bool)
    on[seg[:, 0], seg[:, 1]] = True
    aug = np.where(on, cost, 0.8 * cost)
    best = np.asarray(shortest_path(aug, (4, 0), (4, 8)).cells)
    expect = np.log(path_cost(cost, seg, 1.0) / path_cost(aug, best, 1.0))
    assert float(loss.detach()) == pytest.approx(expect, rel=1e-9) and expect > 0
    loss.backward()
    g = c.grad[0, 0].numpy()
    assert (g[on & ~np.isin(np.arange(81).reshape(9, 9), best[:, 0] * 9 + best[:, 1])] > 0).all()
    off_best = np.zeros((9, 9), bool)
    off_best[best[:, 0], best[:, 1]] = True
    assert (g[off_best & ~on] < 0).all()  # make the shortcut dearer
    # Blocking the shortcut row leaves only detours: the loss falls.
    free = np.ones((9, 9))
    free[4, 1:8] = 0
    free[3, 2:7] = 0
    c2 = _batch(cost)
    blocked = path_cost_margin_loss(c2, torch.tensor(free[None, None]), [seg], margin=0.2)
    assert float(blocked.detach()) < float(loss.detach())


def test_margin_range_and_short_segments() -> None:
    c = _batch(np.ones((4, 4)))
    with pytest.raises(ValueError):
        path_cost_margin_loss(c, torch.ones_like(c), [np.array([[0, 0], [1, 1]])], margin=1.0)
    assert float(path_cost_margin_loss(c, torch.ones_like(c), [np.array([[0, 0]])]).detach()) == 0.0


def test_minimising_the_margin_makes_the_expert_path_optimal() -> None:
    # Descend on free log-costs: the loss reaches 0, and then the exact planner's path on
    # the learned costs is the expert's (a detour it would never take on uniform costs).
    seg = np.array(
        [(6, 0), (5, 1), (4, 2), (3, 3), (3, 4), (3, 5), (3, 6), (3, 7), (4, 8), (5, 9), (6, 10)]
    )
    logc = torch.zeros(1, 1, 11, 11, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([logc], lr=0.1)
    free = torch.ones(1, 1, 11, 11)
    for _ in range(300):
        opt.zero_grad()
        loss = path_cost_margin_loss(logc.exp(), free, [seg], margin=0.2)
        if float(loss.detach()) == 0.0:
            break
        loss.backward()
        opt.step()
    assert float(loss.detach()) == 0.0
    learned = logc.detach().exp()[0, 0].numpy()
    planned = np.asarray(shortest_path(learned, (6, 0), (6, 10)).cells)
    np.testing.assert_array_equal(planned, seg)


def test_corridor_tolerance_forgives_wobbles_within_it() -> None:
    # a recorded walk that wobbles one row off the straight line, on uniform costs
    seg = np.array([[2, 0], [2, 1], [1, 2], [2, 3], [3, 4], [2, 5], [2, 6], [2, 7]])
    cost = torch.ones(1, 1, 5, 8, requires_grad=True)
    free = torch.ones(1, 1, 5, 8)
    # as the path itself the wobbles cost more than the straight line: a positive loss
    assert float(path_cost_margin_loss(cost, free, [seg], margin=0.0).detach()) > 0
    # as a corridor of one cell the straight line lies inside it: nothing to learn
    assert float(path_cost_margin_loss(cost, free, [seg], 0.0, tolerance_cells=1)) == 0.0
    # a cheap shortcut leaving the corridor is still penalised, and descent raises its cost
    c = torch.ones(1, 1, 5, 8)
    c[0, 0, 4, 1:7] = 0.1
    c.requires_grad_(True)
    loss = path_cost_margin_loss(c, free, [seg], 0.0, tolerance_cells=1)
    assert float(loss) > 0
    loss.backward()
    assert c.grad is not None and float(c.grad[0, 0, 4, 1]) < 0  # (4, 1) is off the corridor
    with pytest.raises(ValueError, match="tolerance_cells"):
        path_cost_margin_loss(cost, free, [seg], 0.0, tolerance_cells=-1)


# ------------------------------------------------------------ the visitation term
def test_visitation_loss_is_zero_on_its_target_and_pulls_towards_it() -> None:
    from trailblazer.training.losses import visitation_cost_loss

    vis = torch.tensor([[[[1.0, 0.5, 0.0]]]])
    target = 1.0 + 3.0 * (1.0 - vis)  # 1, 2.5, 4
    assert float(visitation_cost_loss(target, vis, 3.0)) == pytest.approx(0.0, abs=1e-12)
    cost = torch.tensor([[[[2.0, 2.5, 2.0]]]], requires_grad=True)
    loss = visitation_cost_loss(cost, vis, 3.0)
    assert float(loss.detach()) == pytest.approx((np.log(2.0) ** 2 + np.log(0.5) ** 2) / 3)
    loss.backward()  # type: ignore[no-untyped-call]
    g = cost.grad
    assert g is not None
    # too costly where everybody walks, too cheap where nobody does, right in between
    assert g[0, 0, 0, 0] > 0 and g[0, 0, 0, 2] < 0 and float(g[0, 0, 0, 1]) == 0.0


def test_dataset_carries_the_visitation_through_crops_and_symmetries() -> None:
    from trailblazer.training.dataset import PathDataset

    rng = np.random.default_rng(0)
    images = rng.random((2, 3, 24, 24)).astype(np.float32)
    paths = [np.array([[2, 2], [3, 3], [4, 4]]), np.array([[20, 5], [20, 6], [21, 7]])]
    # the visitation is the inputs' first channel: it must come out transformed alike
    ds = PathDataset(
        images,
        np.ones((2, 24, 24), bool),
        paths,
        np.arange(2),
        cell_size_m=1.0,
        visitation=images[:, 0].copy(),
    )
    for crop in (0, 16):
        b = ds.batch([0, 1], crop=crop, epoch=3, seed=1, augment=True)
        assert b.visitation is not None and b.inputs.shape[1] == 3
        assert torch.equal(b.visitation[:, 0], b.inputs[:, 0])
        assert ds.subset([1]).visitation is ds.visitation
    plain = PathDataset(images, np.ones((2, 24, 24), bool), paths, np.arange(2), cell_size_m=1.0)
    assert plain.batch([0], crop=0, epoch=0, seed=0).visitation is None
    with pytest.raises(Exception, match="visitation shape"):
        PathDataset(
            images,
            np.ones((2, 24, 24), bool),
            paths,
            np.arange(2),
            cell_size_m=1.0,
            visitation=np.zeros((2, 23, 24), np.float32),
        )


def test_trainer_visitation_term_moves_costs_towards_the_density() -> None:
    from trailblazer.models.costmap_net import CostmapNetConfig
    from trailblazer.training.dataset import PathDataset
    from trailblazer.training.trainer import TrainConfig, Trainer

    rng = np.random.default_rng(1)
    n, s = 6, 12
    x = rng.random((n, 3, s, s)).astype(np.float32) * 0.2
    vis = np.zeros((n, s, s), np.float32)
    vis[:, :, 4:8] = 1.0  # people walk down a stripe, bright in channel 1
    x[:, 1] += vis
    paths = [np.array([[1, 1], [2, 2], [3, 3]])] * n
    ds = PathDataset(
        x, np.ones((n, s, s), bool), paths, np.arange(n), cell_size_m=1.0, visitation=vis
    )
    cfg = dict(
        epochs=15,
        batch_size=2,
        lr=1e-3,
        crop=0,
        seed=0,
        schedule="constant",
        net=CostmapNetConfig(in_channels=3).to_dict(),
    )

    def gap(weight: float) -> float:
        t = Trainer(TrainConfig(**cfg, visitation_weight=weight), channels=3)
        t.fit(ds, ds)
        with torch.no_grad():
            c = t.model.eval()(torch.from_numpy(x))[:, 0].numpy()
        return float(np.log(c[vis == 0]).mean() - np.log(c[vis == 1]).mean())

    # with the term, unvisited cells end about 4 times costlier (log 4 = 1.39); without, not
    assert gap(10.0) > 1.0 and abs(gap(0.0)) < 0.5
    with pytest.raises(Exception, match="visitation_contrast"):
        TrainConfig(visitation_contrast=0.0)


def test_visitation_contrast_must_fit_the_networks_output_range() -> None:
    """Costs regressed onto 1 … 1 + contrast need a sigmoid bound above 1 + contrast.

    Past it the sigmoid saturates on the unvisited cells and the network stops learning
    (seen on SDD: contrast 16 against max_cost 10, the loss constant from epoch 4).
    """
    from trailblazer.errors import ConfigError
    from trailblazer.models.costmap_net import CostmapNetConfig
    from trailblazer.training.trainer import TrainConfig

    with pytest.raises(
        ConfigError, match=r"visitation_contrast \(--visitation-contrast\) 16 .* max_cost 10"
    ):
        TrainConfig(visitation_weight=1.0, visitation_contrast=16.0)
    with pytest.raises(ConfigError, match="max_cost 10"):
        TrainConfig(visitation_weight=1.0, visitation_contrast=9.0)  # top of 10: at the bound
    wide = CostmapNetConfig(max_cost=20.0).to_dict()
    TrainConfig(visitation_weight=1.0, visitation_contrast=16.0, net=wide)
    TrainConfig(visitation_weight=1.0, visitation_contrast=8.0)
    TrainConfig(visitation_weight=0.0, visitation_contrast=16.0)  # the term is off
    unbounded = CostmapNetConfig(output="softplus").to_dict()
    TrainConfig(visitation_weight=1.0, visitation_contrast=16.0, net=unbounded)
    high_floor = CostmapNetConfig(min_cost=1.5).to_dict()
    with pytest.raises(ConfigError, match="min_cost 1.5"):
        TrainConfig(visitation_weight=1.0, visitation_contrast=3.0, net=high_floor)
