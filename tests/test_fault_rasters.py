"""Fault suite for the raster readers (imagery, GeoTIFF stacks and costmaps) and the site config.

Damaged files — truncated at random offsets, bytes flipped, wrong extensions, empty, extreme
values — either read or raise a :class:`~trailblazer.errors.TrailblazerError` naming the file;
never another exception, never a hang. Through the CLI the same files exit 2 without a traceback.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
from hypothesis import given, settings
from hypothesis import strategies as st

from trailblazer.cli.main import main
from trailblazer.errors import TrailblazerError
from trailblazer.grid import GridSpec
from trailblazer.io.geotiff import read_raster, write_raster
from trailblazer.io.imagery import image_info, read_image
from trailblazer.raster import Raster
from trailblazer.site.config import parse_site_config

pytestmark = pytest.mark.fault

GRID = GridSpec.from_bounds((600000, 5000000, 600000 + 2 * 48, 5000000 + 2 * 40), 2.0, "EPSG:32632")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """A small RGB image and a small costmap, as GeoTIFF bytes."""
    folder = tmp_path_factory.mktemp("rasters")
    rng = np.random.default_rng(0)
    rgb = Raster(rng.integers(0, 255, (3, 40, 48)).astype(np.uint8), GRID, ("red", "green", "blue"))
    cost = Raster(rng.uniform(1, 10, (1, 40, 48)).astype(np.float32), GRID, ("cost",))
    out = {}
    for name, raster in (("image.tif", rgb), ("costmap.tif", cost)):
        out[name] = write_raster(raster, folder / name).read_bytes()
    return out


def _readers() -> dict[str, Callable[[Path], Any]]:
    return {
        "image.tif": lambda p: (image_info(p), read_image(p)),
        "costmap.tif": lambda p: read_raster(p, masked_to_nan=True),
    }


def _check(reader: Callable[[Path], Any], path: Path, no_hang: Any) -> str:
    with no_hang():
        try:
            reader(path)
        except TrailblazerError as exc:
            assert str(path) in str(exc) or path.name in str(exc), exc
            return "refused"
    return "read"


#: The damaged files, by the name they are written under (and read by, see ``_readers``).
_NAMES = ["image.tif", "costmap.tif"]
#: The ``read_as`` fixture: write bytes under a name, read them; ``"read"`` or ``"refused"``.
_ReadAs = Callable[[str, bytes], str]


@pytest.fixture
def read_as(tmp_path: Path, no_hang: Any) -> _ReadAs:
    """``read_as(name, raw)``: write ``raw`` as ``tmp_path/name`` and :func:`_check` its reader."""

    def read(name: str, raw: bytes) -> str:
        path = tmp_path / name
        path.write_bytes(raw)
        return _check(_readers()[name], path, no_hang)

    return read


def _damage_cases(max_examples: int) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Both files, ``max_examples`` hypothesis cases of damage each (``data`` draws it)."""

    def cases(test: Callable[..., None]) -> Callable[..., None]:
        test = pytest.mark.parametrize("name", _NAMES)(test)
        test = given(data=st.data())(test)
        return settings(settings.get_profile("fault"), max_examples=max_examples)(test)

    return cases


@_damage_cases(60)
def test_truncated(
    name: str, data: st.DataObject, files: dict[str, bytes], read_as: _ReadAs
) -> None:
    raw = files[name]
    read_as(name, raw[: data.draw(st.integers(0, len(raw) - 1))])


@_damage_cases(120)
def test_bit_flips(
    name: str, data: st.DataObject, files: dict[str, bytes], read_as: _ReadAs
) -> None:
    raw = bytearray(files[name])
    head = data.draw(st.booleans())  # the header and tags, or anywhere
    span = min(len(raw), 512) if head else len(raw)
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, span - 1))
        raw[i] ^= 1 << data.draw(st.integers(0, 7))
    read_as(name, bytes(raw))


@pytest.mark.parametrize("name", _NAMES)
@pytest.mark.parametrize(
    "content", [b"", b"not a raster at all\n", b"\x89PNG\r\n\x1a\n" + b"\0" * 64, b"II*\0" * 4]
)
def test_not_rasters(name: str, content: bytes, read_as: _ReadAs) -> None:
    assert read_as(name, content) == "refused"


def test_missing_and_folder(tmp_path: Path, no_hang: Any) -> None:
    for reader in _readers().values():
        assert _check(reader, tmp_path / "missing.tif", no_hang) == "refused"
        (tmp_path / "dir.tif").mkdir(exist_ok=True)
        assert _check(reader, tmp_path / "dir.tif", no_hang) == "refused"
        with pytest.raises(TrailblazerError, match="is a folder"):  # GDAL: "not recognized"
            reader(tmp_path / "dir.tif")


def _features_from_image(image: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> int:
    """``trailblazer features --image IMAGE`` on GRID: exit 0, or 2 with one line naming it."""
    bounds = [str(v) for v in GRID.bounds]
    argv = ["features", "--image", str(image), "--resolution", "4", "--crs", "EPSG:32632"]
    rc = main([*argv, "--bounds", *bounds, "-o", str(out)])
    err = capsys.readouterr().err
    assert rc in (0, 2) and "Traceback" not in err, err
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.startswith("trailblazer: error: ")]
        assert len(lines) == 1 and image.name in lines[0], err
    assert (rc == 0) == out.exists()
    return rc


@settings(settings.get_profile("fault"), max_examples=40)
@given(data=st.data())
def test_damaged_image_through_features(
    data: st.DataObject,
    files: dict[str, bytes],
    tmp_path: Path,
    no_hang: Any,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A truncated or bit-flipped image as --image: a stack with 0-1 reflectance, or refused."""
    raw = bytearray(files["image.tif"])
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        for _ in range(data.draw(st.integers(1, 8))):
            raw[data.draw(st.integers(0, len(raw) - 1))] ^= 1 << data.draw(st.integers(0, 7))
    image, out = tmp_path / "image.tif", tmp_path / "stack.tif"
    image.write_bytes(bytes(raw))
    out.unlink(missing_ok=True)
    with no_hang():
        if _features_from_image(image, out, capsys) == 0:
            stack = read_raster(out)
            for band in stack.band_names[12:]:
                v = stack.band(band)[np.isfinite(stack.band(band))]
                assert v.size == 0 or (v.min() >= 0 and v.max() <= 1), band


@pytest.mark.parametrize(
    ("dtype", "values", "outcome"),
    [
        ("int16", (-5, 300), "refused"),
        ("int32", (0, 70000), "refused"),
        ("float64", (np.nan, np.inf, -np.inf, -3.0, 1e300), "read"),
        ("float32", (np.nan, 0.5), "read"),
        ("uint16", (0, 65535), "read"),
    ],
)
def test_image_data_types_through_features(
    dtype: str,
    values: tuple[float, ...],
    outcome: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Data types without a fixed reflectance scale are refused; extreme floats clip to 0-1."""
    pixels = np.resize(np.array(values, dtype=dtype), (3, 40, 48))
    image = tmp_path / "odd.tif"
    profile = {"crs": "EPSG:32632", "transform": GRID.transform, "driver": "GTiff"}
    with rasterio.open(image, "w", count=3, height=40, width=48, dtype=dtype, **profile) as ds:
        ds.write(pixels)
    rc = _features_from_image(image, tmp_path / "stack.tif", capsys)
    assert rc == (2 if outcome == "refused" else 0)
    if rc == 0:
        v = np.stack([read_raster(tmp_path / "stack.tif").band(b) for b in ("red", "blue")])
        v = v[np.isfinite(v)]  # inf beside -inf averages to NaN: no data
        assert v.size == 0 or (v.min() >= 0 and v.max() <= 1)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, -1.0, 3.4e38])
def test_extreme_costs_through_plan(
    value: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Extreme cost values: a route, or exit 2/3 with one line; never a traceback."""
    cost = np.full((40, 48), 2.0, np.float32)
    cost[10:30, 20:28] = value
    write_raster(Raster(cost[np.newaxis], GRID, ("cost",)), tmp_path / "c.tif")
    xs, ys = GRID.xy(np.array([20, 20]), np.array([2, 45]))
    wps = tmp_path / "wp.csv"
    wps.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in zip(xs, ys, strict=True)))
    argv = ["plan", "--costmap", str(tmp_path / "c.tif"), "--waypoints", str(wps)]
    rc = main([*argv, "-o", str(tmp_path / "r.geojson")])
    err = capsys.readouterr().err
    assert rc in (0, 2, 3), err
    assert "Traceback" not in err
    assert (rc == 0) == (tmp_path / "r.geojson").exists()


@pytest.mark.parametrize("command", ["plan", "cog", "features"])
def test_complex_pixels_are_refused(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A complex64 costmap or DEM: exit 2 naming the file and the type (the imaginary part was
    dropped with a numpy ComplexWarning, and the real part planned or exported)."""
    path = tmp_path / "c.tif"
    with rasterio.open(
        path, "w", driver="GTiff", width=48, height=40, count=1, dtype="complex64",
        crs="EPSG:32632", transform=GRID.transform,
    ) as ds:  # fmt: skip
        ds.write(np.full((1, 40, 48), 2 + 1j, np.complex64))
    xs, ys = GRID.xy(np.array([20, 20]), np.array([2, 45]))
    wps = tmp_path / "wp.csv"
    wps.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in zip(xs, ys, strict=True)))
    out = tmp_path / "out.tif"
    argv = {
        "plan": ["plan", "--costmap", str(path), "--waypoints", str(wps), "-o", f"{out}.geojson"],
        "cog": ["export", "cog", str(path), "-o", str(out)],
        "features": ["features", "--dem", str(path), "--resolution", "4", "-o", str(out)],
    }[command]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and "c.tif" in err and "complex" in err, err
    assert not list(tmp_path.glob("out*"))


@pytest.mark.parametrize("name", ["image.tif", "costmap.tif"])
def test_wrong_extension_through_cli(
    name: str, files: dict[str, bytes], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A feature stack that is really an image, or a costmap given as features."""
    path = tmp_path / "stack.tif"
    path.write_bytes(files[name])
    rc = main(["costmap", "-f", str(path), "-o", str(tmp_path / "out.tif")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and "stack.tif" in err


@settings(settings.get_profile("fault"), max_examples=150)
@given(
    text=st.one_of(
        st.text(max_size=300),
        st.binary(max_size=300).map(lambda b: b.decode("latin-1")),
        st.sampled_from(
            [
                '[site]\nresolution = "30"\n',
                "[site]\nresolution = 1e400\n",
                "[site]\nresolution = 30\n[route]\nwaypoints = [[1e400, 2]]\n",
                "[site]\n" + "a = [" * 5000 + "]" * 5000,
                '[site]\nresolution = 30\n[inputs]\ndem = ["\\u0000"]\n',
            ]
        ),
    )
)
def test_site_config_text(text: str, tmp_path_factory: pytest.TempPathFactory) -> None:
    """Any text as a site.toml: a config, or a ConfigError naming the file."""
    path = tmp_path_factory.getbasetemp() / "site.toml"
    try:
        parse_site_config(text, path)
    except TrailblazerError as exc:
        assert "site.toml" in str(exc)
