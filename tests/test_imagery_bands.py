"""Imagery reflectance bands on the stack, and network input bands chosen at training.

The scaling rule per data type against hand-computed values; the band order and the GeoTIFF
band descriptions; stacks without imagery unchanged (the demo's digests, recorded before
imagery bands existed); the ``bands`` / ``cell_size_m`` fields of model files; the
normalisation of any band list; the no-data rule per model; the resampling rule; and the
missing-band errors through the real CLI entry point.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
import torch
from affine import Affine

from trailblazer.cli.main import main
from trailblazer.errors import InputError, InputFileError, ModelFileError
from trailblazer.features.normalize import (
    NETWORK_BANDS,
    FeatureNormalization,
    normalize_stack,
    parse_bands,
    stack_band_problem,
)
from trailblazer.features.reflectance import reflectance_rule, to_reflectance
from trailblazer.grid import GridSpec, transform_points
from trailblazer.io.geotiff import read_raster
from trailblazer.models import files as mf
from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig, predict_tiled
from trailblazer.models.predict import predict_costmap, unknown_mask
from trailblazer.raster import Raster
from trailblazer.stack import FEATURE_BANDS
from trailblazer.warp import change_resolution, resampling_for

RGB = ("red", "green", "blue")
CRS = "EPSG:32632"
X0, Y0 = 600000.0, 5000000.0
#: Image pixels of 2 m, 24 rows x 32 columns; the stacks use 4 m cells (2 x 2 pixels each).
ROWS, COLS, PIXEL, CELL = 24, 32, 2.0, 4.0
BOUNDS = (X0, Y0, X0 + COLS * PIXEL, Y0 + ROWS * PIXEL)


def _image(path: Path, data: np.ndarray, write_geotiff: Callable[..., Path], **kw: Any) -> Path:
    transform = Affine(PIXEL, 0.0, X0, 0.0, -PIXEL, BOUNDS[3])
    return write_geotiff(path, data, crs=CRS, transform=transform, **kw)


def _features(out: Path, *options: object) -> int:
    bounds = [str(v) for v in BOUNDS]
    argv = ["features", *map(str, options), "--resolution", str(CELL), "--crs", CRS]
    return main([*argv, "--bounds", *bounds, "-o", str(out)])


def _blocks(a: np.ndarray) -> np.ndarray:
    """Hand-computed area average of 2 x 2 pixels, float64."""
    a = a.astype(np.float64)
    return (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]) / 4.0


# ----------------------------------------------------------------------- the scaling rule
def test_scaling_rule_per_data_type() -> None:
    u8 = to_reflectance(np.array([0, 51, 128, 255], np.uint8), "uint8", source="a.tif")
    np.testing.assert_allclose(u8, [0.0, 0.2, 128 / 255, 1.0], rtol=1e-7)
    u16 = to_reflectance(np.array([0, 13107, 65535], np.uint16), "uint16", source="b.tif")
    np.testing.assert_allclose(u16, [0.0, 0.2, 1.0], rtol=1e-7)
    f = to_reflectance(np.array([-0.5, 0.25, 1.5, np.nan]), "float32", source="c.tif")
    np.testing.assert_array_equal(f, np.array([0.0, 0.25, 1.0, np.nan], np.float32))
    assert f.dtype == np.float32 and u8.dtype == np.float32
    # area-averaged values (floats) of an integer image scale the same way
    avg = to_reflectance(np.array([12.75]), "uint8", source="a.tif")
    np.testing.assert_allclose(avg, [0.05], rtol=1e-6)
    assert reflectance_rule("uint8") == "value / 255"
    assert reflectance_rule("uint16") == "value / 65535"
    assert "float reflectance" in reflectance_rule("float64")
    for dtype in ("int16", "uint32", "int8"):
        with pytest.raises(InputFileError, match=rf"d\.tif: image data type {dtype} has no fixed"):
            to_reflectance(np.zeros(3), dtype, source="d.tif")


def test_rgb_bands_after_the_twelve_with_descriptions(
    tmp_path: Path, write_geotiff: Callable[..., Path]
) -> None:
    rng = np.random.default_rng(3)
    pixels = rng.integers(0, 256, (3, ROWS, COLS)).astype(np.uint8)
    photo = _image(tmp_path / "photo.tif", pixels, write_geotiff, photometric="RGB")
    out = tmp_path / "f.tif"
    assert _features(out, "--image", photo) == 0
    with rasterio.open(out) as ds:
        assert ds.descriptions == (*FEATURE_BANDS, *RGB)
    stack = read_raster(out)
    assert stack.shape == (ROWS // 2, COLS // 2)
    for i, band in enumerate(RGB):
        np.testing.assert_allclose(stack.band(band), _blocks(pixels[i]) / 255.0, atol=1e-6)
    assert stack.tags["imagery_source"] == "photo.tif"
    assert stack.tags["imagery_bands"] == "red,green,blue"
    assert stack.tags["imagery_scale"].startswith("uint8: value / 255")
    # imagery alone: the terrain is not invented, and tagged as not measured
    assert stack.tags["not_measured"] == "height,slope,intensity"
    for band in ("height", "slope", "intensity"):
        assert np.isnan(stack.band(band)).all(), band
    assert not stack.band("valid").any()


def test_nir_and_uint16_with_a_dem(tmp_path: Path, write_geotiff: Callable[..., Path]) -> None:
    rng = np.random.default_rng(4)
    pixels = rng.integers(0, 65536, (4, ROWS, COLS)).astype(np.uint16)
    photo = _image(tmp_path / "rgbn.tif", pixels, write_geotiff)
    heights = (300 + rng.uniform(0, 5, (1, ROWS, COLS))).astype(np.float32)
    dem = _image(tmp_path / "dem.tif", heights, write_geotiff)
    out = tmp_path / "f.tif"
    assert _features(out, "--image", photo, "--dem", dem) == 0
    stack = read_raster(out)
    assert stack.band_names == (*FEATURE_BANDS, *RGB, "nir")
    for i, band in enumerate((*RGB, "nir")):
        np.testing.assert_allclose(stack.band(band), _blocks(pixels[i]) / 65535.0, atol=1e-6)
    assert "not_measured" not in stack.tags  # the DEM measured height and slope
    assert np.isfinite(stack.band("height")).all()


def test_float_image_is_reflectance(tmp_path: Path, write_geotiff: Callable[..., Path]) -> None:
    pixels = np.full((3, ROWS, COLS), 0.5, np.float32)
    pixels[0, :2, :2] = [[2.0, 2.0], [2.0, 2.0]]  # clipped to 1
    pixels[1, :2, :2] = -1.0  # clipped to 0
    photo = _image(tmp_path / "refl.tif", pixels, write_geotiff)
    out = tmp_path / "f.tif"
    assert _features(out, "--image", photo) == 0
    stack = read_raster(out)
    assert stack.band("red")[0, 0] == 1.0 and stack.band("green")[0, 0] == 0.0
    assert stack.band("blue")[0, 0] == pytest.approx(0.5)


def test_image_refusals(
    tmp_path: Path, write_geotiff: Callable[..., Path], capsys: pytest.CaptureFixture[str]
) -> None:
    cases = {
        "int16.tif": (np.zeros((3, ROWS, COLS), np.int16), "data type int16 has no fixed"),
        "gray.tif": (np.zeros((1, ROWS, COLS), np.uint8), "needs red, green and blue"),
    }
    for name, (data, message) in cases.items():
        photo = _image(tmp_path / name, data, write_geotiff)
        out = tmp_path / f"{name}.stack.tif"
        assert _features(out, "--image", photo) == 2, name
        err = capsys.readouterr().err
        assert message in err and name in err and "Traceback" not in err, err
        assert not out.exists()


#: Digests of the demo's feature stack and costmap (float32 data, band names, tags),
#: recorded with the code before imagery bands existed (commit eb3db7c), and again when DEMs and
#: imagery became warped with GDAL's exact coordinate transformation (issue 19: its default
#: approximation made a cell depend on the extent of the grid it was warped onto, so blocks
#: differed from the whole grid; heights moved by up to 0.76 m, mean 7 cm), and again when the
#: demo DEM was cut on the SRTM tiles' own samples (2026-12-25: every height had sat half a
#: sample, 46 m north and 30 m west, off its place; the grid became 237 x 270), and when its
#: grid became the OSM extract's box (2026-12-25: 195 x 247; the DEM's bounds had left a rim
#: without land cover).
#: sha256 of the demo's feature stack (pixels, band names, tags): numpy and GDAL only, so
#: bitwise the same on every machine.
DEMO_FEATURES_DIGEST = "3ba1e39c7b33e2b2046e590f06e83c4df6d2e40c411dd53c44b8a640058f5b81"
#: The demo costmap, summarised: passable and impassable cell counts exactly, and the mean and
#: quantiles (1, 50, 99 %) of the passable costs. The network's float32 sums change in their last
#: bits with torch's thread count and the CPU's instruction set, so these are compared to 1e-5.
DEMO_COSTMAP = {"finite": 44554, "impassable": 3611, "mean": 0.8480694803121692}
DEMO_COSTMAP_QUANTILES = (0.22450490966439246, 0.5022853910923004, 3.452477247715)


def _digest(raster: Raster) -> str:
    h = hashlib.sha256(raster.data.tobytes())
    h.update(json.dumps([list(raster.band_names), dict(raster.tags)], sort_keys=True).encode())
    return h.hexdigest()


@pytest.mark.slow
def test_the_demo_is_unchanged(tmp_path: Path) -> None:
    """A stack without imagery has exactly today's bands; the demo's stack is bitwise equal and
    its costmap equal to float32 noise."""
    out = tmp_path / "demo_out"
    assert main(["demo", str(out)]) == 0
    stack = read_raster(out / ".trailblazer" / "features.tif")
    assert _digest(stack) == DEMO_FEATURES_DIGEST
    assert stack.band_names == FEATURE_BANDS
    cost = read_raster(out / ".trailblazer" / "costmap.tif").band("cost").astype(np.float64)
    fin = np.isfinite(cost)
    assert int(fin.sum()) == DEMO_COSTMAP["finite"]
    assert int((~fin).sum()) == DEMO_COSTMAP["impassable"]
    assert cost[fin].mean() == pytest.approx(DEMO_COSTMAP["mean"], rel=1e-5)
    quantiles = np.quantile(cost[fin], [0.01, 0.5, 0.99])
    assert quantiles == pytest.approx(DEMO_COSTMAP_QUANTILES, rel=1e-5)


# ------------------------------------------------------------------------ model files
def _net(bands: tuple[str, ...], seed: int = 0) -> CostmapNet:
    torch.manual_seed(seed)
    return CostmapNet(CostmapNetConfig(in_channels=len(bands)))


def _save(path: Path, bands: tuple[str, ...], cell: float | None = None, **kw: Any) -> Path:
    net = kw.pop("net", None) or _net(bands)
    return mf.save_model_file(
        path,
        net.state_dict(),
        config=net.config.to_dict(),
        normalization=FeatureNormalization().to_dict(),
        lethal_semantic=[2, 4, 5],
        bands=bands,
        cell_size_m=cell,
        **kw,
    )


def test_bands_and_cell_size_round_trip(tmp_path: Path) -> None:
    doc = mf.load_model_file(_save(tmp_path / "rgb.pt", ("red", "green", "blue", "slope"), 0.5))
    assert doc["bands"] == ["red", "green", "blue", "slope"] and doc["cell_size_m"] == 0.5
    assert doc["version"] == mf.MODEL_VERSION == 2
    doc = mf.load_model_file(_save(tmp_path / "any.pt", NETWORK_BANDS))
    assert doc["bands"] == list(NETWORK_BANDS) and doc["cell_size_m"] is None
    # a version-1 file (no such fields) reads the four terrain bands at any resolution
    net = _net(NETWORK_BANDS)
    old = {"format": mf.MODEL_FORMAT, "version": 1, "state_dict": net.state_dict()}
    old |= {"config": net.config.to_dict(), "normalization": FeatureNormalization().to_dict()}
    torch.save(old, tmp_path / "v1.pt")
    doc = mf.load_model_file(tmp_path / "v1.pt")
    assert doc["bands"] == list(NETWORK_BANDS) and doc["cell_size_m"] is None


@pytest.mark.parametrize(
    ("bands", "cell", "message"),
    [
        (("red", "green", "elevation"), None, "unknown band.*elevation"),
        (("red", "green"), None, r"names 2 band\(s\).*reads 3 input layers"),
        (("red", "red", "green"), None, "red named twice"),
        (("red", "green", "blue"), 0.0, "positive number of metres, got 0.0"),
        (("red", "green", "blue"), -2.0, "positive number of metres"),
        (("red", "green", "blue"), math.nan, "positive number of metres"),
        (("red", "green", "blue"), math.inf, "positive number of metres"),
    ],
)
def test_save_refuses_bad_bands_and_cell_sizes(
    tmp_path: Path, bands: tuple[str, ...], cell: float, message: str
) -> None:
    path = tmp_path / "m.pt"
    with pytest.raises(InputError, match=message) as err:
        _save(path, bands, cell, net=_net(RGB))
    assert str(err.value).startswith(f"{path}: model file not written")
    assert not path.exists()


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"bands": "red,green,blue"}, "must be a list of band names"),
        ({"bands": ["red", "green", "nope"]}, "unknown band"),
        ({"bands": ["red", "green", "blue", "nir"]}, "reads 3 input layers"),
        ({"bands": [1, 2, 3]}, "non-empty list of band names"),
        ({"cell_size_m": "2"}, "'cell_size_m' must be None"),
        ({"cell_size_m": True}, "'cell_size_m' must be None"),
        ({"cell_size_m": 0}, "'cell_size_m' must be None"),
    ],
)
def test_load_refuses_bad_bands_and_cell_sizes(
    tmp_path: Path, fields: dict[str, Any], message: str
) -> None:
    net = _net(RGB)
    doc = {"format": mf.MODEL_FORMAT, "version": 2, "state_dict": net.state_dict()}
    doc |= {"config": net.config.to_dict(), "normalization": FeatureNormalization().to_dict()}
    doc |= {"bands": list(RGB), **fields}
    path = tmp_path / "bad.pt"
    torch.save(doc, path)
    with pytest.raises(ModelFileError, match=message) as err:
        mf.load_model_file(path)
    assert str(err.value).startswith(f"{path}: model file field") and "\n" not in str(err.value)


# ---------------------------------------------------------------------- normalisation
def test_normalisation_of_any_band_list() -> None:
    rng = np.random.default_rng(0)
    shape = (2, 9, 11)
    layers = {
        "semantic": rng.integers(0, 6, shape).astype(np.float32),
        "height": rng.uniform(100, 140, shape),
        "slope": rng.uniform(0, 60, shape),
        "intensity": rng.uniform(0, 1, shape),
        "red": rng.uniform(0, 1, shape),
        "green": rng.uniform(0, 1, shape),
        "blue": rng.uniform(0, 1, shape),
        "nir": rng.uniform(0, 1, shape),
    }
    layers["red"][0, 0, 0] = np.nan
    layers["height"][1, 2, 3] = np.nan
    n = FeatureNormalization()
    terrain = n.apply(*(layers[b] for b in NETWORK_BANDS), cell_size_m=5.0)
    bands = ("blue", "slope", "red", "semantic", "height", "nir", "intensity", "green")
    x = n.apply_bands(layers, bands, cell_size_m=5.0)
    assert x.shape == (2, len(bands), 9, 11) and x.dtype == np.float32
    for i, b in enumerate(bands):
        if b in NETWORK_BANDS:  # the terrain channels by today's rule, exactly
            np.testing.assert_array_equal(x[:, i], terrain[:, NETWORK_BANDS.index(b)])
        else:  # reflectance as it is, NaN -> 0
            np.testing.assert_array_equal(x[:, i], np.nan_to_num(layers[b]).astype(np.float32))
    assert x[0, bands.index("red"), 0, 0] == 0.0
    with pytest.raises(InputError, match="unknown band"):
        n.apply_bands(layers, ("red", "elevation"), cell_size_m=5.0)
    with pytest.raises(InputError, match="no layer for band"):
        n.apply_bands({"red": layers["red"]}, ("red", "green"), cell_size_m=5.0)
    assert parse_bands("Red, green,blue") == RGB
    with pytest.raises(InputError, match="--bands: band"):
        parse_bands("red,red")


def _stack(*, rgb: bool = True, terrain: bool = True, cell: float = CELL) -> Raster:
    rows, cols = 16, 20
    grid = GridSpec.from_bounds((X0, Y0, X0 + cols * cell, Y0 + rows * cell), cell, CRS)
    rng = np.random.default_rng(7)
    layers: dict[str, np.ndarray] = {"semantic": np.ones((rows, cols))}
    nan = np.full((rows, cols), np.nan)
    layers["height"] = rng.uniform(0, 3, (rows, cols)) if terrain else nan
    layers["slope"] = rng.uniform(0, 10, (rows, cols)) if terrain else nan
    layers["intensity"] = nan
    if rgb:
        for b in RGB:
            layers[b] = rng.uniform(0, 1, (rows, cols))
    tags = {} if terrain else {"not_measured": "height,slope,intensity"}
    data = np.stack(list(layers.values())).astype(np.float32)
    return Raster(data, grid, tuple(layers), float("nan"), tags)


def test_normalize_stack_picks_the_bands() -> None:
    stack = _stack()
    x = normalize_stack(stack, None, ("green", "slope"))
    np.testing.assert_array_equal(x[0], stack.band("green"))
    np.testing.assert_array_equal(x[1], normalize_stack(stack)[2])


def test_no_data_counts_only_in_the_bands_read() -> None:
    stack = _stack(terrain=False)
    assert not unknown_mask(stack, RGB).any()  # the terrain was never measured
    assert unknown_mask(stack, NETWORK_BANDS).all()  # but this model reads it
    red = stack.band("red").copy()
    red[3, 4] = np.nan
    holed = stack.with_band("red", red)
    assert np.argwhere(unknown_mask(holed, RGB)).tolist() == [[3, 4]]
    assert not unknown_mask(holed, ("green", "blue")).any()
    sem = holed.band("semantic").copy()
    sem[0, 0] = np.nan  # semantic always counts: the passability rules read it
    assert unknown_mask(holed.with_band("semantic", sem), ("green",))[0, 0]
    # intensity never counts (imputed, or 0 where LiDAR saw nothing)
    assert not unknown_mask(_stack(), NETWORK_BANDS).any()


def test_band_problems() -> None:
    assert stack_band_problem(_stack(terrain=False), RGB) is None
    text = stack_band_problem(_stack(rgb=False, terrain=False), ("red", "height", "intensity"))
    assert text is not None
    assert text.startswith("lacks red and does not measure height (no input gave it: NaN)")
    assert "--dem or --lidar for height" in text and "--image PHOTO" in text
    assert "intensity" not in text  # no LiDAR: imputed, not refused
    # a band filled in after the stack was built is measured, whatever the tag says
    filled = _stack(rgb=False, terrain=False).with_band("height", np.zeros((16, 20), np.float32))
    assert stack_band_problem(filled, ("height",)) is None


# ----------------------------------------------------------------------- resampling
def test_the_resampling_rule() -> None:
    assert resampling_for(2.0, 8.0) == "average"
    assert resampling_for(8.0, 2.0) == resampling_for(2.0, 2.0) == "bilinear"
    assert resampling_for(2.0, 8.0, categorical=True) == "mode"
    assert resampling_for(8.0, 2.0, categorical=True) == "nearest"
    fine = _stack(cell=2.0)
    sem = np.ones(fine.shape)
    sem[:2, :2] = [[3, 3], [3, 1]]  # the first 2 x 2 block: mostly 3
    fine = fine.with_band("semantic", sem.astype(np.float32))
    coarse = change_resolution(fine, fine.grid.scaled(0.5), categorical=("semantic",))
    assert coarse.grid.cell_size_m == (4.0, 4.0) and coarse.shape == (8, 10)
    np.testing.assert_allclose(coarse.band("red"), _blocks(fine.band("red")), atol=1e-6)
    assert coarse.band("semantic")[0, 0] == 3 and coarse.band("semantic")[1, 1] == 1
    back = change_resolution(coarse, fine.grid, categorical=("semantic",))
    np.testing.assert_array_equal(  # nearest: each coarse code on its 2 x 2 fine cells
        back.band("semantic"), np.repeat(np.repeat(coarse.band("semantic"), 2, 0), 2, 1)
    )
    flat = coarse.with_band("red", np.full(coarse.shape, 0.25, np.float32))
    np.testing.assert_allclose(change_resolution(flat, fine.grid).band("red"), 0.25)  # bilinear


def test_costmap_resamples_to_the_model_resolution(tmp_path: Path) -> None:
    stack = _stack(terrain=False)  # 4 m cells
    net = _net(RGB, seed=5)
    at_8 = _save(tmp_path / "m8.pt", RGB, 8.0, net=net)
    anywhere = _save(tmp_path / "many.pt", RGB, None, net=net)
    at_4 = _save(tmp_path / "m4.pt", RGB, CELL, net=net)
    cost = predict_costmap(stack, at_8).band("cost")
    # by hand: the inputs to 8 m cells (area average), the network, the costs back (bilinear)
    inputs = change_resolution(stack.select(["semantic", *RGB]), stack.grid.scaled(0.5))
    coarse = predict_tiled(net, normalize_stack(inputs, None, RGB))
    expect = change_resolution(Raster(coarse[None], inputs.grid, ("cost",)), stack.grid)
    np.testing.assert_allclose(cost, expect.band("cost"), rtol=1e-6)
    assert cost.shape == stack.shape and np.isfinite(cost).all()
    same = predict_costmap(stack, anywhere).band("cost")
    np.testing.assert_array_equal(predict_costmap(stack, at_4).band("cost"), same)
    assert not np.allclose(cost, same)


# --------------------------------------------------------------- missing bands (CLI)
@pytest.fixture(scope="module")
def dem_site(
    tmp_path_factory: pytest.TempPathFactory, write_geotiff: Callable[..., Path]
) -> dict[str, Path]:
    """A stack from a DEM alone (no imagery), a GPX walk across it, and an RGB model."""
    d = tmp_path_factory.mktemp("dem_site")
    heights = (300 + np.random.default_rng(1).uniform(0, 5, (1, ROWS, COLS))).astype(np.float32)
    stack = d / "features.tif"
    assert _features(stack, "--dem", _image(d / "dem.tif", heights, write_geotiff)) == 0
    xs, ys = np.linspace(X0 + 4, BOUNDS[2] - 4, 20), np.linspace(Y0 + 4, BOUNDS[3] - 4, 20)
    lon, lat = transform_points(xs, ys, CRS, "EPSG:4326")
    pts = "".join(f'<trkpt lat="{b:.8f}" lon="{a:.8f}"/>' for a, b in zip(lon, lat, strict=True))
    gpx = d / "walk.gpx"
    gpx.write_text(
        '<gpx version="1.1" creator="t" xmlns="http://www.topografix.com/GPX/1/1">'
        f"<trk><trkseg>{pts}</trkseg></trk></gpx>"
    )
    return {"dir": d, "features": stack, "gpx": gpx, "rgb": _save(d / "rgb.pt", RGB)}


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("trailblazer: error: ")]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_missing_bands_through_the_cli(
    dem_site: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    site, gpx, rgb = (str(dem_site[k]) for k in ("features", "gpx", "rgb"))
    line = _refused(["costmap", "-f", site, "-m", rgb, "-o", str(tmp_path / "c.tif")], capsys)
    assert line.startswith(f"trailblazer: error: {site}: the model {rgb} reads the bands red")
    assert "lacks red, green, blue; give --image PHOTO" in line
    assert not (tmp_path / "c.tif").exists()
    argv = ["eval-site", "--site", site, "--demos", gpx, "-m", rgb, "--split", "all"]
    line = _refused([*argv, "-o", str(tmp_path / "r.json")], capsys)
    assert f"{site}: the model {rgb} reads the bands red, green, blue" in line
    assert "lacks red, green, blue" in line and "--image" in line
    argv = ["train-site", "--site", site, "--demos", gpx, "--bands", "red,green,blue"]
    line = _refused([*argv, "-o", str(tmp_path / "m.pt")], capsys)
    assert "the network trained reads the bands red, green, blue" in line and "--image" in line
    assert not (tmp_path / "m.pt.train").exists()
    # sim's init reads other bands than those asked for
    line = _refused([*argv, "--init", "sim", "-o", str(tmp_path / "m.pt")], capsys)
    assert "reads the bands semantic,height,slope,intensity, --bands asks for red" in line
    assert "--init none" in line
    # simulated worlds have no imagery: said before any data is read
    argv = ["eval", "-m", rgb, "--data", str(tmp_path / "no-such-sim"), "-o", str(tmp_path / "r")]
    line = _refused(argv, capsys)
    assert f"{rgb}: not for simulated worlds" in line and "no imagery, so no red" in line
    argv = ["train-site", "--site", site, "--demos", gpx, "--bands", "red,elevation"]
    line = _refused([*argv, "-o", str(tmp_path / "m.pt")], capsys)
    assert "--bands: unknown band(s) elevation" in line


def test_terrain_subset_trains_a_new_network(dem_site: dict[str, Path], tmp_path: Path) -> None:
    """--bands other than sim's and no --init: a new network, and the file records them."""
    from trailblazer.training.site import SiteBlocks, SiteSource, SiteTrainOptions, train_on_site

    out = tmp_path / "slope.pt"
    # the 16 x 12 site holds no default 32-cell crop: smaller crops and blocks

    options = SiteTrainOptions(
        epochs=1, bands=("slope", "height"), blocks=SiteBlocks(crop=8, block_cells=16)
    )
    source = SiteSource(dem_site["features"], dem_site["gpx"])
    result = train_on_site(source=source, output=out, options=options)
    doc = mf.load_model_file(out)
    assert result["finished"] and doc["bands"] == ["slope", "height"]
    assert doc["cell_size_m"] == CELL and doc["config"]["in_channels"] == 2
    assert doc["metadata"]["init"] == {"path": None, "name": "none", "commit": None}
    assert doc["max_slope_deg"] is None and doc["lethal_semantic"] == [2, 4, 5]


def test_preview_shows_the_image_and_what_was_not_measured() -> None:
    from trailblazer.viz.preview import feature_preview

    def titles(stack: Raster) -> list[str]:
        return [ax.get_title() for ax in feature_preview(stack).axes if ax.get_title()]

    assert titles(_stack(terrain=False)) == [
        "semantic",
        "height (not measured)",
        "slope (not measured)",
        "intensity (not measured)",
        "imagery (red, green, blue)",
    ]
    assert titles(_stack(rgb=False)) == [
        "semantic",
        "height",
        "slope",
        "intensity (no LiDAR: hillshade shown)",
    ]
