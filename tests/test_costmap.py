"""Costmap prediction on feature stacks (the library call behind ``trailblazer costmap``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trailblazer.errors import ModelFileError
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


# --------------------------------------------------------------------------- broken models
def _save(tmp_path, name="m.pt", state=None, **fields):
    """A model file (default CostmapNet, seed 0) with some fields replaced, as torch.save."""
    import torch

    from trailblazer.features.normalize import FeatureNormalization
    from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig

    torch.manual_seed(0)
    cfg = CostmapNetConfig()
    doc = {
        "format": "trailblazer-costmap-model",
        "version": 1,
        "state_dict": CostmapNet(cfg).state_dict() if state is None else state,
        "config": cfg.to_dict(),
        "normalization": FeatureNormalization().to_dict(),
        "lethal_semantic": [2, 4, 5],
        "max_slope_deg": 25.0,
        "metadata": {},
    }
    doc.update(fields)
    path = tmp_path / name
    torch.save(doc, path)
    return path


def _default_state():
    import torch

    from trailblazer.models.costmap_net import CostmapNet

    torch.manual_seed(0)
    return CostmapNet().state_dict()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_weights_are_refused_at_load(tmp_path, bad):
    from trailblazer.models.files import load_model_file

    state = _default_state()
    state["conv3.weight"][0, 0, 1, 1] = bad
    path = _save(tmp_path, state=state)
    with pytest.raises(ModelFileError, match=r"m\.pt: .*'conv3\.weight' holds 1 non-finite"):
        load_model_file(path)
    sem = np.ones((12, 14))
    with pytest.raises(ModelFileError, match="conv3.weight"):
        predict_costmap(stack_with(sem, np.zeros_like(sem), 0.5), model=path)


def test_non_finite_network_output_is_an_error(tmp_path):
    # Finite weights the loader accepts, so large that the network's sums overflow: the
    # costmap would be all NaN.
    state = _default_state()
    w = state["conv1.weight"]
    w[:] = 3e38
    w[::2] = -3e38
    path = _save(tmp_path, state=state)
    sem = np.ones((12, 14))
    with pytest.raises(ModelFileError, match=r"m\.pt: the network's cost is not a finite positive"):
        predict_costmap(stack_with(sem, np.zeros_like(sem), 0.5), model=path)


def test_network_costs_must_be_positive_where_features_are_valid():
    from trailblazer.models.predict import check_network_costs

    valid = np.ones((3, 4), bool)
    check_network_costs(np.full((3, 4), 0.5, np.float32), valid, "m.pt")
    for bad in (0.0, -1.0, np.inf, np.nan):
        cost = np.full((3, 4), 0.5, np.float32)
        cost[2, 1] = bad
        with pytest.raises(ModelFileError, match=r"m\.pt: .*1 of 12 cells .*row 2, col 1"):
            check_network_costs(cost, valid, "m.pt")
        valid_elsewhere = valid.copy()
        valid_elsewhere[2, 1] = False  # no features there: its cost is not judged
        check_network_costs(cost, valid_elsewhere, "m.pt")


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"lethal_semantic": ["x"]}, "'lethal_semantic' must be a list of semantic codes"),
        ({"lethal_semantic": [2, 9]}, "'lethal_semantic'"),
        ({"lethal_semantic": "2,4,5"}, "'lethal_semantic'"),
        ({"config": "CostmapNet"}, "config must be a dict of CostmapNet fields, got str"),
        ({"config": {"in_channels": "4"}}, "config field 'in_channels' must be an integer"),
        ({"config": {"attention": "yes"}}, "config field 'attention'"),
        ({"config": {"output": "relu"}}, "config field 'output'"),
        ({"config": {"depth": 3}}, r"config has unknown field\(s\) \['depth'\]"),
        ({"normalization": {"slope_scale_deg": "x"}}, "'slope_scale_deg' must be a positive"),
        ({"normalization": {"slope_scale_deg": 0}}, "'slope_scale_deg' must be a positive"),
        ({"normalization": {"scale": 1.0}}, r"unknown parameter\(s\) \['scale'\]"),
        ({"normalization": [5.0]}, "'normalization' must be a FeatureNormalization dict"),
        ({"max_slope_deg": "25"}, "'max_slope_deg' must be None or an angle"),
        ({"max_slope_deg": 120.0}, "'max_slope_deg'"),
        ({"max_slope_deg": float("nan")}, "'max_slope_deg'"),
        ({"metadata": ["x"]}, "'metadata' must be a dict"),
        ({"version": "1"}, "version must be a positive integer"),
        ({"version": 7}, "version 7 is newer"),
        ({"weights": {}}, r"unknown field\(s\) \['weights'\]"),
    ],
)
def test_model_file_fields_are_validated(tmp_path, fields, match):
    from trailblazer.models.files import load_model_file

    path = _save(tmp_path, **fields)
    with pytest.raises(ModelFileError, match=match) as err:
        load_model_file(path)
    assert str(err.value).startswith(f"{path}: ")


def test_weights_of_another_architecture_are_refused(tmp_path):
    import torch

    from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig
    from trailblazer.models.files import load_costmap_model, load_model_file

    no_attention = CostmapNet(CostmapNetConfig(attention=False)).state_dict()
    path = _save(tmp_path, state=no_attention)  # the config says attention=True
    with pytest.raises(ModelFileError, match=r"missing attention\.conv\.weight"):
        load_model_file(path)
    with pytest.raises(ModelFileError, match="another architecture"):
        load_costmap_model(path)
    wide = _default_state()
    wide["conv1.weight"] = torch.zeros(64, 6, 5, 5)
    with pytest.raises(ModelFileError, match=r"'conv1\.weight' has shape \(64, 6, 5, 5\)"):
        load_model_file(_save(tmp_path, "wide.pt", state=wide))
    ints = _default_state()
    ints["conv6.bias"] = torch.zeros(1, dtype=torch.int64)
    with pytest.raises(ModelFileError, match=r"'conv6\.bias' has dtype torch\.int64"):
        load_model_file(_save(tmp_path, "ints.pt", state=ints))


def test_model_with_other_input_layers_is_refused_for_prediction(tmp_path):
    from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig

    cfg = CostmapNetConfig(in_channels=6)
    path = _save(tmp_path, state=CostmapNet(cfg).state_dict(), config=cfg.to_dict())
    sem = np.ones((12, 14))
    with pytest.raises(ModelFileError, match="reads 6 input layers"):
        predict_costmap(stack_with(sem, np.zeros_like(sem), 0.5), model=path)


def test_pickled_objects_are_refused_in_one_sentence(tmp_path):
    import torch

    from trailblazer.models.files import load_checkpoint, load_model_file

    path = tmp_path / "obj.pt"
    torch.save({"format": "trailblazer-costmap-model", "x": Path("x")}, path)
    for load in (load_model_file, load_checkpoint):
        with pytest.raises(ModelFileError) as err:
            load(path)
        msg = str(err.value)
        assert msg.startswith(f"{path}: not a Trailblazer ")
        assert (
            "holds Python objects beyond tensors and plain data, and loading it could run code"
            in msg
        )
        assert "\n" not in msg and "weights_only" not in msg and len(err.value.problem) < 250, msg


def test_unreadable_files_are_model_file_errors(tmp_path):
    from trailblazer.models.files import load_model_file

    text = tmp_path / "passwd"
    text.write_text("root:x:0:0:root:/root:/bin/bash\n" * 3)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    for path, match in ((text, "not a torch file"), (empty, "empty")):
        with pytest.raises(ModelFileError, match=match):
            load_model_file(path)
