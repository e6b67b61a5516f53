"""Costmap prediction on feature stacks (the library call behind ``trailblazer costmap``)."""

from __future__ import annotations

import numpy as np

from trailblazer.grid import GridSpec
from trailblazer.models.predict import expected_intensity, predict_costmap
from trailblazer.raster import Raster
from trailblazer.sim.intensity import INTENSITY_MEAN
from trailblazer.sim.vehicle import Surface
from trailblazer.stack import FEATURE_BANDS


def stack_with(sem: np.ndarray, tracks: np.ndarray, intensity: float = np.nan) -> Raster:
    g = GridSpec.from_bounds(
        (600000, 5540000, 600000 + 30 * sem.shape[1], 5540000 + 30 * sem.shape[0]),
        30,
        "EPSG:32632",
        align=False,
    )
    layers = {b: np.zeros(sem.shape, np.float32) for b in FEATURE_BANDS}
    layers["semantic"] = sem.astype(np.float32)
    layers["tracks"] = tracks.astype(np.float32)
    layers["height"] = np.full(sem.shape, 400, np.float32)
    layers["intensity"] = np.full(sem.shape, intensity, np.float32)
    return Raster(np.stack([layers[b] for b in FEATURE_BANDS]), g, FEATURE_BANDS, float("nan"))


def test_expected_intensity_follows_surfaces():
    sem = np.array([[1, 1, 3, 5], [1, 2, 4, 0]])
    tracks = np.array([[0, 1, 0, 0], [0, 0, 0, 0]])
    e = expected_intensity(stack_with(sem, tracks))
    assert e[0, 0] == np.float32(INTENSITY_MEAN[Surface.GRASS])
    assert e[0, 1] == np.float32(INTENSITY_MEAN[Surface.TRAIL])
    assert e[0, 2] == np.float32(INTENSITY_MEAN[Surface.FOREST])
    assert e[0, 3] == np.float32(INTENSITY_MEAN[Surface.WATER])
    assert e[1, 2] == np.float32(INTENSITY_MEAN[Surface.BUILDING])


def test_predict_costmap_imputes_only_without_lidar():
    rng = np.random.default_rng(0)
    sem = rng.choice([1, 3], size=(40, 48))
    tracks = np.zeros_like(sem)
    tracks[20, :] = 1
    sem[20, :] = 1
    no_lidar = predict_costmap(stack_with(sem, tracks))
    raw = predict_costmap(stack_with(sem, tracks), impute_intensity=False)
    with_lidar = predict_costmap(stack_with(sem, tracks, intensity=0.4))
    c = no_lidar.band("cost")
    assert no_lidar.grid.shape == (40, 48) and np.all(c[np.isfinite(c)] > 0)
    assert not np.allclose(c, raw.band("cost"))  # imputation changed the inputs
    # With real intensity present nothing is imputed: the same as asking not to.
    np.testing.assert_array_equal(
        with_lidar.band("cost"),
        predict_costmap(stack_with(sem, tracks, intensity=0.4), impute_intensity=False).band(
            "cost"
        ),
    )


def test_model_slope_limit_blocks_steep_cells(tmp_path):
    import torch

    from trailblazer.features.normalize import FeatureNormalization
    from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig
    from trailblazer.models.files import save_model_file

    torch.manual_seed(0)
    cfg = CostmapNetConfig()
    path = save_model_file(
        tmp_path / "m.pt",
        CostmapNet(cfg).state_dict(),
        config=cfg.to_dict(),
        normalization=FeatureNormalization().to_dict(),
        lethal_semantic=[2, 4, 5],
        max_slope_deg=20.0,
    )
    sem = np.ones((12, 14))
    stack = stack_with(sem, np.zeros_like(sem))
    slope = np.zeros(sem.shape, np.float32)
    slope[3:5, 6:9] = 21.0  # steeper than the model's vehicle limit
    slope[8, 2] = 19.9
    stack = stack.with_band("slope", slope)
    c = predict_costmap(stack, model=path).band("cost")
    assert np.isinf(c[3:5, 6:9]).all()
    assert np.isfinite(
        np.delete(c.ravel(), np.ravel_multi_index(np.nonzero(slope > 20), c.shape))
    ).all()
    kept = predict_costmap(stack, model=path, keep_lethal=True).band("cost")
    assert np.isfinite(kept).all()
