"""``trailblazer costmap`` gives the site pipeline's costmap, and refuses bad outputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trailblazer.cli.main import main
from trailblazer.errors import InputError
from trailblazer.io.geotiff import read_raster
from trailblazer.models.predict import predict_costmap
from trailblazer.site.defaults import demo_inputs


@pytest.fixture(scope="module")
def demo_stack(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo site's feature stack at 120 m (no LiDAR: intensity is imputed)."""
    out = tmp_path_factory.mktemp("stack") / "features.tif"
    files = demo_inputs()
    dem, osm = str(files["dem"]), str(files["osm"])
    rc = main(["features", "--dem", dem, "--osm", osm, "--resolution", "120", "-o", str(out)])
    assert rc == 0
    return out


def test_costmap_command_matches_the_pipeline(demo_stack: Path, tmp_path: Path) -> None:
    out = tmp_path / "costmap.tif"
    assert main(["costmap", "-f", str(demo_stack), "-o", str(out)]) == 0
    cli = read_raster(out).band("cost")
    # what the site pipeline's costmap stage does (site/pipeline.py)
    pipeline = predict_costmap(read_raster(demo_stack)).band("cost")
    np.testing.assert_array_equal(cli, pipeline)
    # the old command read four bands only: the intensity stand-in then missed the roads,
    # tracks and paths bands, and the costmaps differed
    four = read_raster(demo_stack, bands=["semantic", "height", "slope", "intensity"])
    assert not np.array_equal(predict_costmap(four).band("cost"), cli, equal_nan=True)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--tile", "0"], "--tile"),
        (["--tile", "1"], "--tile"),  # was accepted, then refused after the model loaded
        (["--overlap", "-1"], "--overlap"),
        (["--unknown-cost", "-2"], "--unknown-cost"),
        (["-o", "costmap.png"], "name it *.tif or *.tiff"),
    ],
)
def test_bad_options_refused(
    demo_stack: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    args: list[str],
    message: str,
) -> None:
    argv = ["costmap", "-f", str(demo_stack)]
    if "-o" not in args:
        argv += ["-o", str(tmp_path / "c.tif")]
    argv += [str(tmp_path / a) if a.endswith(".png") else a for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_inference_options_checked_before_the_model(monkeypatch: pytest.MonkeyPatch) -> None:
    """A bad unknown cost or tile costs no model load (a field test waited for it)."""
    import trailblazer.models.predict as pm
    from trailblazer.errors import InputError

    def no_load(*a: object, **k: object) -> None:
        raise AssertionError("the model was loaded")

    monkeypatch.setattr(pm, "load_costmap_model", no_load)
    for kw in ({"unknown_cost": float("nan")}, {"tile": 1}):
        with pytest.raises(InputError, match="--unknown-cost|--tile"):  # not the missing file's
            pm.predict_costmap_file("missing.tif", "out.tif", **kw)  # type: ignore[arg-type]


def test_features_output_name_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = demo_inputs()
    out = tmp_path / "stack.png"
    rc = main(["features", "--dem", str(files["dem"]), "--resolution", "120", "-o", str(out)])
    assert rc == 2
    assert "name it *.tif or *.tiff" in capsys.readouterr().err
    assert not out.exists()


def test_inference_too_large_refused_up_front(
    demo_stack: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    import trailblazer.resources as res

    monkeypatch.setattr(res, "available_memory_bytes", lambda: 2**20)  # 1 MiB left
    out = tmp_path / "c.tif"
    assert main(["costmap", "-f", str(demo_stack), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "costmap inference in tiles of 512" in err and "--tile" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("band", "value", "message"),
    [
        ("semantic", 9.0, "holds 30 semantic values outside the semantic codes 0-5 (e.g. 9)"),
        ("semantic", 1.5, "semantic values outside the semantic codes 0-5 (e.g. 1.5)"),
        ("slope", -3.0, "holds 30 slope values outside 0-90 degrees (e.g. -3)"),
        ("semantic", np.nan, "no data in its semantic band (NaN on every cell)"),
    ],
)
@pytest.mark.parametrize("block", [None, "16"])
def test_stack_values_that_mean_nothing_are_refused(
    demo_stack: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    band: str,
    value: float,
    message: str,
    block: str | None,
) -> None:
    """A semantic code of 9 or 1.5, a negative slope, or no semantic data at all: exit 2
    naming the stack (each gave a costmap with exit 0, the last a wholly impassable one)."""
    from trailblazer.io.geotiff import write_raster
    from trailblazer.raster import Raster

    stack = read_raster(demo_stack)
    data = stack.data.copy()
    i = stack.band_names.index(band)
    if np.isnan(value):
        data[i] = np.nan
    else:
        data[i, 10:13, 20:30] = value
    bad = tmp_path / "bad.tif"
    write_raster(Raster(data, stack.grid, stack.band_names, stack.nodata, stack.tags), bad)
    out = tmp_path / "c.tif"
    argv = ["costmap", "-f", str(bad), "-o", str(out), *(["--block", block] if block else [])]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "bad.tif" in err and message in err, err
    assert not out.exists()


def test_a_geographic_stack_is_named_with_the_fix(
    demo_stack: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """It said "'WGS 84' is geographic: its units are degrees, not lengths", naming neither
    the file nor what to do."""
    from trailblazer.grid import GridSpec
    from trailblazer.io.geotiff import write_raster
    from trailblazer.raster import Raster

    stack = read_raster(demo_stack)
    h, w = stack.shape
    geo = GridSpec.from_bounds((11.5, 49.98, 11.5 + w * 1e-3, 49.98 + h * 1e-3), 1e-3, "EPSG:4326")
    bad = tmp_path / "geo.tif"
    write_raster(Raster(stack.data, geo, stack.band_names, stack.nodata, stack.tags), bad)
    for block in ([], ["--block", "32"]):
        assert main(["costmap", "-f", str(bad), "-o", str(tmp_path / "c.tif"), *block]) == 2
        err = capsys.readouterr().err
        assert "geo.tif: the stack's CRS, WGS 84, is geographic" in err, err
        assert "features --crs auto" in err
    with pytest.raises(InputError, match="is geographic .*--crs auto"):
        predict_costmap(Raster(stack.data, geo, stack.band_names, stack.nodata, stack.tags))


def test_a_tiny_tile_is_warned_of(demo_stack: Path, caplog: pytest.LogCaptureFixture) -> None:
    """--tile 2 was accepted and ran for minutes without a word (a field test)."""
    stack = read_raster(demo_stack)
    with caplog.at_level("WARNING", logger="trailblazer.models.predict"):
        small = predict_costmap(stack, tile=16, overlap=8)
    assert "tile of 16 cells" in caplog.text and "inference will be slow" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="trailblazer.models.predict"):
        predict_costmap(stack)
    assert "inference will be slow" not in caplog.text
    assert small.shape == stack.shape


def test_a_costmap_given_as_the_stack_is_named(
    demo_stack: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """It advised --osm, --dem and --lidar for a file that is a costmap."""
    cm = tmp_path / "c.tif"
    assert main(["costmap", "-f", str(demo_stack), "-o", str(cm)]) == 0
    capsys.readouterr()
    assert main(["costmap", "-f", str(cm), "-o", str(tmp_path / "again.tif")]) == 2
    err = capsys.readouterr().err
    assert "c.tif: is a costmap (its bands: cost), not a feature stack" in err, err
