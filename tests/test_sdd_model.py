"""The shipped ``sdd`` model: its file, its card, and a costmap of any RGB photo with it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.windows import Window

from trailblazer.cli.main import main
from trailblazer.io.geotiff import read_raster
from trailblazer.models.files import (
    DEFAULT_MODEL,
    ShippedModel,
    load_costmap_model,
    load_model_file,
    read_model_card,
    resolve_model,
    save_model_file,
    shipped_models,
)


def _sdd() -> ShippedModel:
    return next(m for m in shipped_models() if m.name == "sdd")


def test_sdd_is_shipped_named_and_not_the_default() -> None:
    m = _sdd()
    assert DEFAULT_MODEL == "sim" and not m.default
    card = read_model_card(m)
    for words in ("Stanford Drone Dataset", "CC BY-NC-SA", "trailblazer train-sdd", "bench sdd"):
        assert words in card, words


def test_sdd_model_file_round_trip(tmp_path: Path) -> None:
    doc = load_model_file(resolve_model("sdd"))
    assert doc["bands"] == ["red", "green", "blue"] and doc["config"]["in_channels"] == 3
    meta = doc["metadata"]
    assert "CC BY-NC-SA" in meta["licence"] and meta["name"] == "sdd"
    assert doc["cell_size_m"] == pytest.approx(meta["crop_m_per_cell"]["median"])
    assert meta["crop_m_per_cell"]["min"] <= doc["cell_size_m"] <= meta["crop_m_per_cell"]["max"]
    copy = tmp_path / "copy.pt"
    fields = {k: doc[k] for k in ("config", "normalization", "lethal_semantic", "metadata")}
    save_model_file(
        copy, doc["state_dict"], bands=doc["bands"], cell_size_m=doc["cell_size_m"], **fields
    )
    again = load_model_file(copy)
    assert again["bands"] == doc["bands"] and again["cell_size_m"] == doc["cell_size_m"]
    net, _, _ = load_costmap_model(copy)
    ref, _, _ = load_costmap_model("sdd")
    import torch

    x = torch.rand(1, 3, 40, 40, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert torch.equal(net(x), ref(x))


@pytest.mark.shared_data
def test_costmap_of_an_rgb_photo_with_sdd(shared_data: Path, tmp_path: Path) -> None:
    """The Autzen photo (1 ft pixels) on 1 m cells: resampled to the model's resolution."""
    photo = shared_data / "imagery" / "autzen" / "autzen.jpg"
    if not photo.is_file():
        pytest.skip(f"{photo} not in the shared data")
    with rasterio.open(photo) as ds:
        t = ds.transform
        window = Window(1500, 1500, 200, 160)  # 61 x 49 m
        pixels = ds.read(window=window)
        profile = {
            "driver": "GTiff",
            "width": 200,
            "height": 160,
            "count": 3,
            "dtype": "uint8",
            "crs": ds.crs,
            "transform": t @ Affine.translation(1500, 1500),
            "photometric": "RGB",
        }
    crop = tmp_path / "crop.tif"
    with rasterio.open(crop, "w", **profile) as out:
        out.write(pixels)
    stack = tmp_path / "features.tif"
    assert main(["features", "--image", str(crop), "--resolution", "1", "-o", str(stack)]) == 0
    costmap = tmp_path / "costmap.tif"
    assert main(["costmap", "-f", str(stack), "-m", "sdd", "-o", str(costmap)]) == 0
    cost = read_raster(costmap)
    assert cost.grid == read_raster(stack).grid  # back on the stack's own cells
    c = cost.band("cost")
    assert np.isfinite(c).all() and (c > 0).all() and c.std() > 0


def test_a_much_coarser_stack_is_warned_of_with_the_cost(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # a 0.5 m model on a 15 m stack ran 900 times the cells with no word
    from trailblazer.grid import GridSpec
    from trailblazer.models.predict import _model_grid

    stack = GridSpec.from_bounds((500000, 4000000, 501500, 4001500), 15.0, "EPSG:32611")
    with caplog.at_level("WARNING", logger="trailblazer.models.predict"):
        grid = _model_grid(stack, 0.5)
    assert grid.shape == (30 * stack.shape[0], 30 * stack.shape[1])
    assert "15 m cells are 30 times the model's 0.5 m" in caplog.text
    assert "900 times the stack's" in caplog.text and "--resolution 0.5" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="trailblazer.models.predict"):
        _model_grid(stack, 5.0)  # 3 times: said at INFO only
    assert not caplog.records
