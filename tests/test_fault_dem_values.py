"""Fault suite of the DEM reader: impossible heights in a real DEM are refused, not used.

Copies of the real Big Tujunga DEM (30 m, 315-2295 m, shared data) are damaged in ``tmp_path``:
a 100 x 200 block of an undeclared fill value (-9999, 32767, -3.4e38, +-inf) or every height
times 1e30. ``trailblazer features`` must exit 2 naming the file and the value, where it used
to build a stack with heights of -9999 m and slopes near 90 degrees. The same block declared as
the file's nodata reads as no data; NaN is no data as it always was; SRTM voids read as before.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
import rasterio

from trailblazer.cli.main import main
from trailblazer.errors import InputFileError
from trailblazer.grid import GridSpec
from trailblazer.io.dem import HEIGHT_RANGE_M, read_dem, read_dems_on_grid

pytestmark = [pytest.mark.fault, pytest.mark.shared_data]

#: The damaged block: rows and columns of the DEM (1197 x 643 cells).
_ROWS, _COLS = slice(200, 300), slice(400, 600)


def _copy(
    shared_data: Path,
    out: Path,
    value: float | None,
    dtype: str,
    nodata: float | None,
    factor: float = 1.0,
) -> Path:
    """Big Tujunga as ``dtype`` times ``factor``, the block set to ``value``, ``nodata`` set."""
    with rasterio.open(shared_data / "dem/utm/bigtujunga.tif") as ds:
        profile = ds.profile
        data = ds.read(1).astype(dtype)
    if factor != 1.0:
        data *= np.asarray(factor, dtype)
    if value is not None:
        data[_ROWS, _COLS] = value
    profile.update(dtype=dtype, nodata=nodata)
    with rasterio.open(out, "w", **profile) as dst:
        dst.write(data, 1)
    return out


def _features(capsys: pytest.CaptureFixture[str], dem: Path, out: Path) -> tuple[int, str]:
    """``trailblazer features --dem DEM --resolution 60 -o OUT``: exit code and stderr."""
    rc = main(["features", "--dem", str(dem), "--resolution", "60", "-o", str(out)])
    return rc, capsys.readouterr().err


#: (case, fill value, dtype of the copy, factor, what the message must name)
_DAMAGED = [
    ("minus9999", -9999, "int16", 1.0, "-9999"),
    ("32767", 32767, "int16", 1.0, "32767"),
    ("minus3.4e38", -3.4e38, "float32", 1.0, "-3.4e+38"),
    ("plus_inf", np.inf, "float32", 1.0, "inf"),
    ("minus_inf", -np.inf, "float32", 1.0, "-inf"),
    ("times1e30", None, "float32", 1e30, "2.295e+33"),  # the highest height, 2295 m x 1e30
]


@pytest.mark.parametrize(
    ("case", "value", "dtype", "factor", "named"), _DAMAGED, ids=[c[0] for c in _DAMAGED]
)
def test_impossible_heights_refused(
    shared_data: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    case: str,
    value: float | None,
    dtype: str,
    factor: float,
    named: str,
) -> None:
    dem = _copy(shared_data, tmp_path / f"damaged_{case}.tif", value, dtype, None, factor)
    out = tmp_path / "f.tif"
    rc, err = _features(capsys, dem, out)
    assert rc == 2, err
    assert not out.exists()
    assert "Traceback" not in err
    assert f"damaged_{case}.tif" in err and named in err, err
    # How many cells: all of them, or the block (of the 1197 x 643 the command reads).
    assert ("769,671 of 769,671" if value is None else "20,000 of 769,671") in err, err
    assert "gdal_edit.py -a_nodata" in err and "-units" in err, err  # what to do
    # The library reads refuse it too: the whole file, and a grid on the damaged block only.
    with pytest.raises(InputFileError, match=f"damaged_{case}.tif"):
        read_dem(dem)
    with pytest.raises(InputFileError, match="impossible heights"):
        read_dems_on_grid([dem], _block_grid(dem))


def _block_grid(dem: Path) -> GridSpec:
    """A 60 m grid inside the damaged block of ``dem`` (a windowed read)."""
    with rasterio.open(dem) as ds:
        t = ds.transform
    x0, y0 = t @ (_COLS.start + 20, _ROWS.stop - 20)
    x1, y1 = t @ (_COLS.stop - 20, _ROWS.start + 20)
    return GridSpec.from_bounds((x0, y0, x1, y1), 60, "EPSG:32611")


#: (case, value declared as nodata, dtype of the copy)
_DECLARED = [
    ("minus9999", -9999, "int16"),
    ("32767", 32767, "int16"),
    ("minus3.4e38", -3.4e38, "float32"),
    ("plus_inf", np.inf, "float32"),
    ("minus_inf", -np.inf, "float32"),
]


@pytest.mark.parametrize(("case", "value", "dtype"), _DECLARED, ids=[c[0] for c in _DECLARED])
def test_declared_nodata_accepted(
    shared_data: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    case: str,
    value: float,
    dtype: str,
) -> None:
    dem = _copy(shared_data, tmp_path / f"declared_{case}.tif", value, dtype, value)
    out = tmp_path / "f.tif"
    rc, err = _features(capsys, dem, out)
    assert rc == 0, err
    with rasterio.open(out) as ds:
        height = ds.read(ds.descriptions.index("height") + 1)
    assert np.isnan(height).any()  # the block is no data
    lo, hi = np.nanmin(height), np.nanmax(height)
    assert 300 < lo and hi < 2300, (lo, hi)
    h = read_dem(dem).band("height")
    assert np.isnan(h[_ROWS, _COLS]).all()
    assert np.isfinite(h).sum() == h.size - 20_000


def test_nan_block_is_no_data_as_before(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """NaN is no height whether declared or not (as before the check)."""
    dem = _copy(shared_data, tmp_path / "nan_block.tif", np.nan, "float32", None)
    rc, err = _features(capsys, dem, tmp_path / "f.tif")
    assert rc == 0, err
    h = read_dem(dem).band("height")
    assert np.isnan(h[_ROWS, _COLS]).all() and np.isfinite(h).sum() == h.size - 20_000


def test_bounds_are_earths_land_surface() -> None:
    low, high = HEIGHT_RANGE_M
    assert low < -430 and high > 8849  # the Dead Sea shore and Everest are heights


def test_srtm_voids_read_as_before(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An SRTM tile with voids (-32768, the HGT driver's nodata) reads, unzipped and zipped."""
    src = shared_data / "dem/srtm3/N50E011.hgt.zip"
    with zipfile.ZipFile(src) as z:
        z.extract("N50E011.hgt", tmp_path)
    hgt = tmp_path / "N50E011.hgt"
    with rasterio.open(hgt) as ds:
        raw = ds.read(1)
    assert (raw == -32768).sum() > 0  # the tile has voids
    for dem in (hgt, src):
        h = read_dem(dem).band("height")
        np.testing.assert_array_equal(np.isnan(h), raw == -32768)
    rc, err = _features(capsys, hgt, tmp_path / "f.tif")
    assert rc == 0, err
