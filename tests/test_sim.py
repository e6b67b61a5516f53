"""The simulator: determinism, consistency of layers, optimal experts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from trailblazer.errors import InputError, NoPathError
from trailblazer.planning.search import cost_to_go, shortest_path
from trailblazer.sim import SimConfig, VehicleProfile, generate_instance, generate_world
from trailblazer.sim.cost import slope_factor, true_cost
from trailblazer.sim.experts import expert_path, path_cost, path_map, sample_start_goal
from trailblazer.sim.hydrology import drainage, fill_depressions, flow_accumulation, water_bodies
from trailblazer.sim.terrain import fractal_noise, slope_deg, terrain_height
from trailblazer.sim.vehicle import SURFACE_SEMANTIC, Surface
from trailblazer.sim.world import generate_instances


def test_world_deterministic_by_seed() -> None:
    a = generate_instance(5, index=2, size=40)
    b = generate_instance(5, index=2, size=40)
    c = generate_instance(6, index=2, size=40)
    for f in ("semantic", "height", "slope", "intensity", "true_cost", "surface"):
        assert np.array_equal(getattr(a.world, f), getattr(b.world, f)), f
    assert np.array_equal(a.demo.cells, b.demo.cells)
    assert not np.array_equal(a.world.height, c.world.height)


def test_parallel_equals_serial() -> None:
    cfg = SimConfig(size=24)
    s = generate_instances(6, seed=3, config=cfg, workers=1)
    p = generate_instances(6, seed=3, config=cfg, workers=2, chunk=2)
    assert [i.world.index for i in p] == list(range(6))
    for x, y in zip(s, p, strict=True):
        assert np.array_equal(x.world.true_cost, y.world.true_cost)
        assert np.array_equal(x.demo.cells, y.demo.cells)


def test_layers_have_feature_stack_meanings() -> None:
    w = generate_world(11, size=48)
    assert w.semantic.dtype == np.uint8 and set(np.unique(w.semantic)) <= {0, 1, 2, 3, 4, 5}
    known = w.semantic > 0
    assert np.array_equal(w.semantic[known], SURFACE_SEMANTIC[w.surface][known])
    assert bool(((w.intensity >= 0) & (w.intensity <= 1)).all())
    assert bool(((w.slope >= 0) & (w.slope < 90)).all())
    # slope is the slope of the height layer on the world's grid
    from trailblazer.features.terrain import slope_degrees

    np.testing.assert_allclose(
        w.slope, slope_degrees(w.height.astype(np.float64), w.grid), atol=1e-3
    )
    lethal = np.isin(w.surface, [Surface.WATER, Surface.BUILDING, Surface.ROCK])
    assert bool(np.isinf(w.true_cost[lethal]).all())
    steep = w.ground_slope > VehicleProfile().max_slope_deg
    assert bool(np.isinf(w.true_cost[steep]).all())
    ok = ~lethal & ~steep
    assert bool((np.isfinite(w.true_cost[ok]) & (w.true_cost[ok] >= 1.0)).all())
    r = w.features()
    assert r.band_names == ("semantic", "height", "slope", "intensity")
    assert r.grid.cell_size_m == (4.0, 4.0)


def test_worlds_are_varied() -> None:
    """Across worlds every surface occurs, and the hidden cost varies within a semantic class."""
    ins = generate_instances(12, seed=0, config=SimConfig(size=48))
    surf = np.concatenate([i.world.surface.ravel() for i in ins])
    assert set(np.unique(surf)) == {int(s) for s in Surface}
    # within "traversable" the true base cost spans more than a factor of 3
    v = VehicleProfile()
    table = v.cost_table()
    trav = surf[SURFACE_SEMANTIC[surf] == 1]
    base = table[trav]
    assert base.max() / base.min() >= 3.0


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_experts_optimal_under_true_cost(noise: float) -> None:
    cfg = SimConfig(size=40, expert_noise=noise)
    for idx in range(4):
        inst = generate_instance(21, index=idx, config=cfg)
        w, d = inst.world, inst.demo
        cost = w.true_cost.astype(np.float64)
        assert tuple(d.cells[0]) == d.start and tuple(d.cells[-1]) == d.goal
        steps = np.abs(np.diff(d.cells, axis=0))
        assert bool((steps.max(axis=1) == 1).all())  # 8-connected, no jumps
        assert bool(np.isfinite(cost[d.cells[:, 0], d.cells[:, 1]]).all())
        assert np.hypot(*(np.subtract(d.start, d.goal))) >= cfg.min_dist_frac * 40 - 1e-9
        ctg = cost_to_go(cost, np.array([d.goal]), cell_size=cfg.cell_size_m)
        np.testing.assert_allclose(path_cost(cost, d.cells, cfg.cell_size_m), d.cost, rtol=1e-9)
        if noise == 0:
            np.testing.assert_allclose(d.cost, ctg[d.start], rtol=1e-9)
        else:  # a noisy expert is never better than optimal
            assert d.cost >= ctg[d.start] * (1 - 1e-9)


def test_expert_and_sampling_errors() -> None:
    cost = np.full((10, 10), np.inf)
    with pytest.raises(NoPathError):
        sample_start_goal(cost, np.random.default_rng(0))
    cost = np.ones((10, 10))
    cost[:, 5] = np.inf
    with pytest.raises(NoPathError):
        expert_path(cost, (0, 0), (0, 9))
    with pytest.raises(InputError):
        generate_world(0, size=4)


def test_true_cost_formula() -> None:
    v = VehicleProfile(max_slope_deg=20.0, slope_penalty=3.0)
    s = np.array([[Surface.FOREST, Surface.ROAD, Surface.ROAD, Surface.BUILDING]], np.uint8)
    slope = np.array([[10.0, 20.0, 20.5, 0.0]])
    c = true_cost(s, slope, v)
    np.testing.assert_allclose(c[0, :2], [8.0 * (1 + 3 * 0.25), 1.0 * 4.0])
    assert np.isinf(c[0, 2]) and np.isinf(c[0, 3])
    assert slope_factor(np.array(0.0), v) == 1.0
    with pytest.raises(InputError):
        VehicleProfile(surface_costs={"GRASS": 1.0})
    assert VehicleProfile.from_dict(v.to_dict()) == v


def test_noise_and_terrain() -> None:
    rng = np.random.default_rng(0)
    n = fractal_noise((30, 50), rng)
    assert n.shape == (30, 50) and abs(n.mean()) < 1e-9 and abs(n.std() - 1) < 1e-9
    rough = np.abs(np.diff(fractal_noise((64, 64), rng, beta=1.0))).mean()
    smooth = np.abs(np.diff(fractal_noise((64, 64), rng, beta=3.5))).mean()
    assert smooth < rough
    z = terrain_height((32, 32), 4.0, rng, relief_m=5.0)
    np.testing.assert_allclose(slope_deg(np.add.outer(np.zeros(5), np.arange(5.0)), 1.0), 45.0)
    assert np.isfinite(z).all()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(6, 20), st.integers(6, 20))
def test_drainage_properties(seed: int, h: int, w: int) -> None:
    """Filling matches scikit-image's reconstruction; every drop of rain leaves the grid."""
    z = np.random.default_rng(seed).normal(size=(h, w)) * 3
    filled, acc = drainage(z, eps=0.0)
    np.testing.assert_allclose(filled, fill_depressions(z), atol=1e-9)
    assert bool((filled >= z - 1e-12).all()) and bool((acc >= 1).all())
    f2, _ = drainage(z)  # with an epsilon rise across flats every interior cell drains
    fp = np.ones((3, 3), bool)
    fp[1, 1] = False
    lowest = ndimage.minimum_filter(f2, footprint=fp, mode="constant", cval=np.inf)
    assert bool((lowest[1:-1, 1:-1] < f2[1:-1, 1:-1]).all())


def test_flow_accumulation_oracle() -> None:
    z = np.add.outer(np.arange(6.0), np.zeros(4))  # a plane tilted towards row 0
    acc = flow_accumulation(z)
    assert acc[:, 1].tolist()[1:] == [5.0, 4.0, 3.0, 2.0, 1.0]
    lakes, _, _ = water_bodies(
        np.pad(np.zeros((6, 6)), 3, constant_values=5.0), 1.0, lake_depth_m=1.0
    )
    assert lakes[4:8, 4:8].all() and not lakes[0].any()


def test_path_map_and_cost() -> None:
    m = path_map((3, 4), np.array([[0, 0], [1, 1]]))
    assert m.sum() == 2 and m[1, 1] == 1
    cost = np.random.default_rng(1).uniform(1, 5, (12, 12))
    gp = shortest_path(cost, (0, 0), (11, 7), cell_size=2.0)
    assert abs(path_cost(cost, gp.cells, 2.0) - gp.cost) < 1e-9
