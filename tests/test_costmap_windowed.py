"""Windowed costmaps (``predict_costmap_file``) equal the whole-grid ``predict_costmap``.

Bitwise on the demo stacks, for blocks of any size (smaller than the network's receptive
field, odd, not dividing the grid, not a multiple of the tile), with the height relief's
halo shown to matter; to float rounding for a model trained at another cell size (GDAL
resamples each block's window). Also: no seams against a single untiled network pass,
bounded reads, a COG out, and the refusals (untiled stack, a file that changed, a
failure mid-run leaving the previous output).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
import torch

import trailblazer.models.predict as predict
from trailblazer.cli.main import main
from trailblazer.errors import InputFileError, ModelFileError
from trailblazer.features.normalize import FeatureNormalization
from trailblazer.grid import GridSpec, Window
from trailblazer.io.geotiff import read_raster, read_window, write_raster
from trailblazer.models import files as mf
from trailblazer.models.files import load_costmap_model, resolve_model
from trailblazer.models.predict import predict_costmap, predict_costmap_file
from trailblazer.raster import Raster
from trailblazer.site.defaults import demo_inputs


@pytest.fixture(autouse=True)
def one_torch_thread() -> Any:
    """Both paths at one torch thread: equal thread counts give equal sums (and on a loaded
    2-core machine one thread is many times faster on small tiles)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _features(out: Path, resolution: int) -> Path:
    files = demo_inputs()
    argv = ["features", "--dem", str(files["dem"]), "--osm", str(files["osm"])]
    assert main([*argv, "--resolution", str(resolution), "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def stacks(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The demo stack at 120 m and at 30 m (237 × 270 cells), and the 30 m one relabelled
    to 4 m cells (the height relief then reaches 61 cells: the halo matters)."""
    d = tmp_path_factory.mktemp("stacks")
    s120, s30 = _features(d / "s120.tif", 120), _features(d / "s30.tif", 30)
    r = read_raster(s30)
    t = r.grid.transform
    g4 = GridSpec(r.grid.crs, type(t)(4.0, 0.0, t.c, 0.0, -4.0, t.f), r.shape)
    s4 = write_raster(Raster(r.data, g4, r.band_names, r.nodata, r.tags), d / "s4.tif")
    return {"120": s120, "30": s30, "4": s4}


def _windowed(stack: Path, out: Path, **kw: Any) -> np.ndarray:
    predict_costmap_file(stack, out, overwrite=True, **kw)
    cost: np.ndarray = read_raster(out).band("cost")
    return cost


@pytest.mark.parametrize(
    ("res", "tile", "overlap", "block"),
    [
        ("120", 512, 32, 1024),  # the defaults: one block
        ("120", 16, 8, 5),  # blocks smaller than the receptive field (7), odd, 12 x 14
        ("30", 64, 16, 128),  # a multiple of the tile, not dividing 237 x 270
        ("30", 64, 16, 100),  # not a multiple of the tile: shared tiles recomputed
        ("4", 64, 16, 96),  # height relief of 61 cells: the halo is needed
    ],
)
def test_windowed_is_bitwise_the_whole_grid(
    stacks: dict[str, Path], tmp_path: Path, res: str, tile: int, overlap: int, block: int
) -> None:
    whole = predict_costmap(read_raster(stacks[res]), tile=tile, overlap=overlap).band("cost")
    got = _windowed(stacks[res], tmp_path / "c.tif", block=block, tile=tile, overlap=overlap)
    assert got.dtype == np.float32 and got.shape == whole.shape
    assert np.isinf(whole).any() and np.isfinite(whole).any()
    np.testing.assert_array_equal(got, whole)


def test_the_options_apply_per_block(stacks: dict[str, Path], tmp_path: Path) -> None:
    """``keep_lethal``, ``unknown_cost`` and no intensity stand-in, windowed as whole."""
    stack = read_raster(stacks["30"])
    cols = np.arange(stack.shape[1])
    stack = stack.with_band("height", np.where(cols < 9, np.nan, stack.band("height")))
    path = write_raster(stack, tmp_path / "holes.tif")
    kw: dict[str, Any] = {"tile": 64, "overlap": 16, "keep_lethal": True, "unknown_cost": 5.0}
    for impute in (True, False):
        whole = predict_costmap(stack, impute_intensity=impute, **kw).band("cost")
        got = _windowed(path, tmp_path / "c.tif", block=100, impute_intensity=impute, **kw)
        np.testing.assert_array_equal(got, whole)
        assert np.isfinite(got).all() and (got[:, :9] == 5.0).all()


def test_the_relief_halo_is_what_makes_it_exact(
    stacks: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without the height halo the blocks' inputs differ: the test above can see it."""
    kw: dict[str, Any] = {"block": 96, "tile": 64, "overlap": 16}
    whole = predict_costmap(read_raster(stacks["4"]), tile=64, overlap=16).band("cost")
    monkeypatch.setattr(predict, "_input_halo", lambda *a: 0)
    got = _windowed(stacks["4"], tmp_path / "c.tif", **kw)
    finite = np.isfinite(whole)
    assert np.abs(got[finite] - whole[finite]).max() > 1e-3


def _receptive_radius(net: torch.nn.Module, size: int = 48) -> int:
    """The farthest output cell a one-cell change of the input reaches (both parities)."""
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.uniform(0, 1, (1, net.in_channels, size, size)).astype(np.float32))
    reach = 0
    with torch.no_grad():
        base = net(x)[0, 0]
        for r, c in ((24, 24), (25, 25)):
            y = x.clone()
            y[0, :, r, c] += 1.0
            rows, cols = np.nonzero((net(y)[0, 0] != base).numpy())
            reach = max(reach, int(np.abs(rows - r).max()), int(np.abs(cols - c).max()))
    return reach


def test_network_receptive_field_fits_the_default_overlap() -> None:
    net, _, _ = load_costmap_model(resolve_model("sim"))
    radius = _receptive_radius(net.eval())
    assert radius == 7  # conv1 2 + conv2 1 + conv3 1 + attention 3 (pooled branch: 6)
    assert radius <= 32


def test_no_seams_against_one_untiled_pass(stacks: dict[str, Path], tmp_path: Path) -> None:
    """Small tiles and blocks vs the network on the whole grid at once: equal to rounding,
    and no larger at block edges than anywhere else."""
    single = predict_costmap(read_raster(stacks["30"]), tile=4096).band("cost")
    got = _windowed(stacks["30"], tmp_path / "c.tif", block=48, tile=48, overlap=16)
    both = np.isfinite(single) & np.isfinite(got)
    assert (np.isinf(single) == np.isinf(got)).all()
    diff = np.zeros(single.shape)
    diff[both] = np.abs(got[both].astype(np.float64) - single[both])
    assert diff.max() <= 1e-5
    # a seam: cells on either side of a block (and tile) edge further off than the rest
    edges = np.zeros(single.shape, bool)
    edges[47::48, :] = edges[48::48, :] = edges[:, 47::48] = edges[:, 48::48] = True
    assert diff[edges].max() <= max(diff[~edges].max(), 1e-6)


def _model_at(path: Path, cell: float) -> Path:
    net, norm, doc = load_costmap_model(resolve_model("sim"))
    return mf.save_model_file(
        path,
        net.state_dict(),
        config=net.config.to_dict(),
        normalization=norm.to_dict(),
        lethal_semantic=doc["lethal_semantic"],
        max_slope_deg=doc["max_slope_deg"],
        bands=doc["bands"],
        cell_size_m=cell,
    )


@pytest.mark.parametrize("cell", [60.0, 20.0])
def test_a_model_at_another_cell_size_agrees_to_rounding(
    stacks: dict[str, Path], tmp_path: Path, cell: float
) -> None:
    """GDAL resamples each block's window: float rounding apart (measured 1.4e-6), no more."""
    model = _model_at(tmp_path / "m.pt", cell)
    whole = predict_costmap(read_raster(stacks["30"]), model, tile=64, overlap=16).band("cost")
    got = _windowed(stacks["30"], tmp_path / "c.tif", model=model, block=50, tile=64, overlap=16)
    assert (np.isinf(got) == np.isinf(whole)).all() and (np.isnan(got) == np.isnan(whole)).all()
    finite = np.isfinite(whole)
    np.testing.assert_allclose(got[finite], whole[finite], rtol=5e-6, atol=0)


def test_reads_stay_within_a_block_and_its_halo(
    stacks: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sizes: list[int] = []

    def spy(path: Any, window: Window, bands: Any, **kw: Any) -> Raster:
        if len(bands) > 1:  # not the first pass over intensity, one band
            sizes.append(window.height * window.width)
        return read_window(path, window, bands, **kw)

    monkeypatch.setattr(predict, "read_window", spy)
    predict_costmap_file(stacks["4"], tmp_path / "c.tif", block=64, tile=64, overlap=16)
    grid = read_raster(stacks["4"]).grid
    halo = 16 + predict._input_halo(FeatureNormalization(), ("height",), grid)
    assert max(sizes) <= (64 + 2 * halo) ** 2
    assert max(sizes) < grid.shape[0] * grid.shape[1]


def test_output_is_a_cog_with_overviews(stacks: dict[str, Path], tmp_path: Path) -> None:
    r = read_raster(stacks["30"])
    # the same cells twice each way, on a grid of the same cell size
    grid = GridSpec(r.grid.crs, r.grid.transform, (2 * r.shape[0], 2 * r.shape[1]))
    big = Raster(np.tile(r.data, (1, 2, 2)), grid, r.band_names, r.nodata, r.tags)
    stack = write_raster(big, tmp_path / "big.tif")
    out = tmp_path / "c.tif"
    predict_costmap_file(stack, out, block=256, tile=128, overlap=16)
    with rasterio.open(out) as ds:
        assert ds.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert ds.overviews(1) and ds.block_shapes[0] == (256, 256)
        assert ds.descriptions == ("cost",)
    back = read_raster(out)
    assert back.tags == {"units": "relative cost per metre"} and back.grid == grid
    np.testing.assert_array_equal(
        back.band("cost"), predict_costmap(big, tile=128, overlap=16).band("cost")
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.tif", "c.tif"]


def test_failure_mid_run_keeps_the_previous_output(
    stacks: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "c.tif"
    out.write_bytes(b"previous")
    real = predict._block_costmap
    calls = []

    def third_fails(*a: Any) -> Any:
        calls.append(1)
        if len(calls) == 3:
            raise InputFileError("s30.tif", "unreadable block (test)")
        return real(*a)

    monkeypatch.setattr(predict, "_block_costmap", third_fails)
    with pytest.raises(InputFileError, match="unreadable block"):
        predict_costmap_file(stacks["30"], out, block=64, tile=64, overlap=16, overwrite=True)
    assert out.read_bytes() == b"previous" and [p.name for p in tmp_path.iterdir()] == ["c.tif"]


def test_a_stack_in_one_huge_strip_is_refused(
    stacks: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    r = read_raster(stacks["30"])
    one_strip = tmp_path / "strip.tif"
    profile = {"driver": "GTiff", "width": r.shape[1], "height": r.shape[0], "count": r.count}
    with rasterio.open(
        one_strip,
        "w",
        **profile,
        dtype="float32",
        crs=r.grid.crs.to_wkt(),
        transform=r.grid.transform,
        blockysize=r.shape[0],
        compress="deflate",
    ) as ds:
        ds.write(r.data)
        ds.descriptions = r.band_names
    monkeypatch.setattr(predict, "_MAX_INTERNAL_BLOCK_CELLS", 10_000)
    layout = (
        rf"strip\.tif: stored in internal blocks of {r.shape[0]} × {r.shape[1]} cells \(not tiled\)"
    )
    with pytest.raises(InputFileError, match=layout + ".*gdal_translate -co TILED=YES"):
        predict_costmap_file(one_strip, tmp_path / "c.tif")
    assert not (tmp_path / "c.tif").exists()


def test_a_file_that_changed_is_refused(stacks: dict[str, Path]) -> None:
    other = read_raster(stacks["120"]).grid
    with pytest.raises(InputFileError, match=r"s30\.tif: its grid is .* not .* the file changed"):
        read_window(stacks["30"], Window(0, 0, 4, 4), ["semantic"], grid=other)
    rows, cols = read_raster(stacks["30"]).shape
    with pytest.raises(InputFileError, match=f"is not inside its {rows} × {cols} grid"):
        read_window(stacks["30"], Window(230, 0, 10, 4), ["semantic"])


def test_a_model_file_that_changed_is_refused(stacks: dict[str, Path], tmp_path: Path) -> None:
    """A worker finding another file at the model's path refuses it (digest), not uses it."""
    model = _model_at(tmp_path / "m.pt", 30.0)
    grid = read_raster(stacks["120"]).grid
    job = predict._Job(
        model=str(model),
        digest="0" * 64,
        bands=("semantic",),
        read_bands=("semantic",),
        stack_grid=grid,
        model_grid=grid,
        tile=2,
        overlap=0,
        relief_halo=0,
        impute=False,
        unknown_cost=None,
        lethal=(),
        max_slope_deg=None,
        device="cpu",
        resampled=False,
    )
    with pytest.raises(ModelFileError, match=r"m\.pt: not the model file this run started with"):
        predict._network(job)


def test_cli_windowed_matches_the_pipeline(stacks: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "c.tif"
    argv = ["costmap", "-f", str(stacks["30"]), "-o", str(out), "--tile", "64", "--overlap", "16"]
    assert main([*argv, "--block", "100"]) == 0
    whole = predict_costmap(read_raster(stacks["30"]), tile=64, overlap=16).band("cost")
    np.testing.assert_array_equal(read_raster(out).band("cost"), whole)
    assert main([*argv, "--block", "0"]) == 2
    assert os.listdir(tmp_path) == ["c.tif"]
