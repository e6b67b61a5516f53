"""Training data, the trainer (paper's loss, checkpoints, exact resume) and evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from trailblazer.evaluation.metrics import (
    evaluate_costmaps,
    hand_tuned_costmap,
    modified_hausdorff,
)
from trailblazer.semantic import free_mask
from trailblazer.sim import SimConfig, generate_instances
from trailblazer.sim.files import instances_to_shard
from trailblazer.training.dataset import PathDataset, _dihedral, segment_in_window
from trailblazer.training.trainer import TrainConfig, Trainer, history_l1_loss

SIZE = 24


@pytest.fixture(scope="module")
def small_data() -> PathDataset:
    inst = generate_instances(24, seed=1, config=SimConfig(size=SIZE))
    return PathDataset.from_shard(instances_to_shard(inst), cell_size_m=4.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 12))
def test_segment_fits_window(seed: int, size: int) -> None:
    rng = np.random.default_rng(seed)
    steps = rng.integers(-1, 2, size=(40, 2))
    steps[(steps == 0).all(axis=1)] = [1, 0]
    path = np.cumsum(steps, axis=0) + 50
    a, b = segment_in_window(path, size, rng)
    seg = path[a : b + 1]
    assert 0 <= a <= b < len(path)
    assert (seg.max(axis=0) - seg.min(axis=0) < size).all()
    if b + 1 < len(path):  # maximal: one more cell would not fit
        ext = path[a : b + 2]
        assert ((ext.max(axis=0) - ext.min(axis=0)) >= size).any()


@pytest.mark.parametrize("t", range(8))
def test_dihedral_keeps_path_on_marked_cells(t: int) -> None:
    rng = np.random.default_rng(t)
    x = rng.normal(size=(4, 9, 9)).astype(np.float32)
    seg = np.array([[0, 1], [1, 2], [2, 2], [3, 3]])
    x[0, seg[:, 0], seg[:, 1]] = 100.0
    free = np.ones((9, 9), bool)
    free[5, 5] = False
    x2, f2, s2 = _dihedral(x, free, seg, t)
    assert (x2[0, s2[:, 0], s2[:, 1]] == 100.0).all() and (x2[0] == 100.0).sum() == 4
    assert f2.sum() == 80 and (np.abs(np.diff(s2, axis=0)).max(axis=1) == 1).all()


def test_batch_contents(small_data: PathDataset) -> None:
    b = small_data.batch(range(5), crop=16, epoch=0, seed=0, augment=True)
    assert b.inputs.shape == (5, 4, 16, 16)
    for m in (b.start_maps, b.goal_maps):
        assert torch.equal(m.sum(dim=(1, 2, 3)), torch.ones(5))
    assert bool(((b.start_maps + b.goal_maps) <= b.path_maps + b.path_maps).all())
    assert bool((b.free_maps >= b.path_maps).all())
    again = small_data.batch(range(5), crop=16, epoch=0, seed=0, augment=True)
    assert torch.equal(b.inputs, again.inputs) and torch.equal(b.path_maps, again.path_maps)
    other = small_data.batch(range(5), crop=16, epoch=1, seed=0, augment=True)
    assert not torch.equal(b.path_maps, other.path_maps)
    full = small_data.batch([0], crop=0, epoch=0, seed=0)
    assert full.inputs.shape == (1, 4, SIZE, SIZE)
    assert int(full.path_maps.sum()) == len(small_data.paths[0])


def test_from_stack_and_split(small_data: PathDataset) -> None:
    inst = generate_instances(1, seed=9, config=SimConfig(size=32))[0]
    ds = PathDataset.from_stack(inst.world.features(), [inst.demo.cells, inst.demo.cells[::-1]])
    assert len(ds) == 2 and ds.channels == 4 and ds.cell_size_m == 4.0
    tr, va = ds.split(0.5)
    assert len(tr) == 1 and len(va) == 1
    tr, va = small_data.split(0.25, seed=3)
    assert len(tr) + len(va) == len(small_data)
    assert not set(tr.image_of.tolist()) & set(va.image_of.tolist())
    assert free_mask(np.array([0, 1, 2, 3, 4, 5])).tolist() == [
        True,
        True,
        False,
        True,
        False,
        False,
    ]


def test_loss_is_mean_l1() -> None:
    h = torch.zeros(2, 1, 3, 3)
    p = torch.zeros(2, 1, 3, 3)
    h[0, 0, 0, 0] = 1
    p[1, 0, 1, 1] = 1
    assert float(history_l1_loss(h, p)) == pytest.approx(2 / 18)


def _cfg(**kw: object) -> TrainConfig:
    base: dict[str, Any] = dict(epochs=2, batch_size=8, crop=16, lr=3e-3, seed=4, val_fraction=0.25)
    base.update(kw)
    return TrainConfig(**base)


def test_short_training_lowers_validation_loss(small_data: PathDataset) -> None:
    tr, va = small_data.split(0.25, seed=0)
    t = Trainer(_cfg(epochs=6))
    start = t.validate(va)
    t.fit(tr, va)
    best = min(h["val_loss"] for h in t.history)
    assert best < 0.8 * start, (start, [h["val_loss"] for h in t.history])


def test_trainer_adds_the_path_cost_margin_term(small_data: PathDataset) -> None:
    from trailblazer.training.losses import path_cost_margin_loss

    b = small_data.batch(list(range(8)), crop=16, epoch=0, seed=0)
    plain = Trainer(_cfg())
    both = Trainer(_cfg(path_cost_weight=2.0, path_cost_margin=0.1))
    both.model.load_state_dict(plain.model.state_dict())
    with torch.no_grad():
        l0, _ = plain._forward(b, train=False)
        l2, _ = both._forward(b, train=False)
        m = path_cost_margin_loss(plain.model.eval()(b.inputs), b.free_maps, b.segments, 0.1)
    assert float(m) > 0
    assert float(l2) == pytest.approx(float(l0) + 2.0 * float(m), rel=1e-5)


@pytest.mark.parametrize("path_cost_weight", [0.0, 1.0])
def test_resume_is_exact(
    small_data: PathDataset,
    tmp_path: Path,
    path_cost_weight: float,
) -> None:
    from trailblazer.models.files import load_checkpoint, save_checkpoint

    tr, va = small_data.split(0.25, seed=0)
    full = Trainer(_cfg(epochs=2, path_cost_weight=path_cost_weight))
    full.fit(tr, va)

    part = Trainer(_cfg(epochs=2, path_cost_weight=path_cost_weight))
    part.fit(tr, va, time_budget_s=0.0)  # stops after the first epoch, like an interruption
    assert part.epoch == 1
    save_checkpoint(part.checkpoint(), tmp_path / "ck.pt")
    resumed = Trainer.from_checkpoint(load_checkpoint(tmp_path / "ck.pt"))
    resumed.fit(tr, va)
    assert resumed.epoch == 2
    for k, v in full.model.state_dict().items():
        assert torch.equal(v, resumed.model.state_dict()[k]), k
    assert [h["val_loss"] for h in full.history] == [h["val_loss"] for h in resumed.history]


def test_trainer_config_errors() -> None:
    from trailblazer.errors import ConfigError

    with pytest.raises(ConfigError):
        TrainConfig(optimizer="lbfgs")
    with pytest.raises(ConfigError):
        TrainConfig.from_dict({"epochs": 2, "bogus": 1})
    t = Trainer(_cfg(epochs=4, schedule="step"))
    assert t.lr_at(0) == 3e-3 and t.lr_at(1) == 1.5e-3
    t = Trainer(_cfg(epochs=5, schedule="cosine"))
    assert t.lr_at(0) == pytest.approx(3e-3) and t.lr_at(4) == pytest.approx(3e-3 * 0.05)


def test_mhd_oracle() -> None:
    a = np.array([[0, 0], [0, 1], [0, 2]])
    assert modified_hausdorff(a, a, 3.0) == 0.0
    b = a + np.array([2, 0])
    assert modified_hausdorff(a, b, 1.5) == pytest.approx(3.0)
    # brute force on random sets
    rng = np.random.default_rng(0)
    p, q = rng.integers(0, 20, (7, 2)), rng.integers(0, 20, (5, 2))
    d = np.hypot(*(p[:, None, :] - q[None, :, :]).transpose(2, 0, 1))
    assert modified_hausdorff(p, q) == pytest.approx(
        max(d.min(1).mean(), d.min(0).mean()), abs=1e-4
    )


def test_evaluate_true_cost_is_optimal(small_data: PathDataset) -> None:
    n = 6
    assert small_data.true_cost is not None and small_data.expert_cost is not None
    x = small_data.images[:n].astype(np.float32)
    tc = np.asarray(small_data.true_cost[:n], dtype=np.float64)
    maps = {"true_cost": tc, "hand_tuned": hand_tuned_costmap(x), "flat": np.ones_like(tc)}
    rep = evaluate_costmaps(
        maps,
        true_cost=tc,
        free=small_data.free[:n],
        paths=small_data.paths[:n],
        expert_cost=small_data.expert_cost[:n],
        cell_size_m=4.0,
    )
    s = rep["summary"]
    assert s["true_cost"]["path_cost_ratio_median"] == pytest.approx(1.0)
    assert s["true_cost"]["success_rate"] == 1.0
    for m in ("hand_tuned", "flat"):
        assert s[m]["path_cost_ratio_median"] >= 1.0 - 1e-9
        assert set(s[m]) >= {"path_cost_ratio_median", "mhd_median_m", "history_l1", "success_rate"}
    assert all(0 <= r["methods"]["flat"]["history_l1"] <= 1 for r in rep["instances"])
