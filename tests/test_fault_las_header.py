"""LAS/LAZ headers that contradict their own points: the reader refuses them (exit 2).

Found by fault injection on the real Autzen files (``shared/data/lidar/autzen``): a
header whose point count is smaller than the points the file holds, or whose extent
does not hold the points, used to be read without a word, ``features`` gridding only
the points the header admitted (500 of 1065, or 535 on a half-width grid). Each case
damages a copy in ``tmp_path`` and runs the real command line; the undamaged file (and
damage within the format's rounding) still reads.
"""

from __future__ import annotations

import struct
from pathlib import Path

import laspy
import pytest
from laspy.vlrs.vlr import VLR
from laspy.vlrs.vlrlist import VLRList

from trailblazer.cli.main import main
from trailblazer.errors import InputFileError
from trailblazer.io.lidar import iter_lidar_points, lidar_info

pytestmark = pytest.mark.fault

#: Byte offsets in the LAS header: legacy (uint32) and LAS 1.4 (uint64) point counts,
#: max and min x (doubles).
_COUNT32, _COUNT64, _MAX_X, _MIN_X = 107, 247, 179, 187
#: The real file: its point count and x extent.
_POINTS = 1065
_X_LO, _X_HI = 493994.87, 494993.68


@pytest.fixture
def utm(shared_data: Path) -> Path:
    """autzen-utm.las: LAS 1.2, 1065 points, NAD83 / UTM 10N, no EVLRs."""
    return shared_data / "lidar" / "autzen" / "autzen-utm.las"


def _damaged(src: Path, dst: Path, *edits: tuple[str, int, float]) -> Path:
    """A copy of ``src`` with ``(struct format, offset, value)`` packed into its bytes."""
    buf = bytearray(src.read_bytes())
    for fmt, at, value in edits:
        struct.pack_into(fmt, buf, at, value)
    dst.write_bytes(bytes(buf))
    return dst


def _features(las: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """``trailblazer features --lidar las --resolution 5 -o out``: exit code and stderr."""
    capsys.readouterr()
    rc = main(["features", "--lidar", str(las), "--resolution", "5", "-o", str(out)])
    return rc, capsys.readouterr().err


def _las14(utm: Path, dst: Path, *, evlr: bool = False) -> Path:
    """autzen-utm as LAS 1.4 (format 6: legacy count 0, uint64 count), with an EVLR or not."""
    las = laspy.convert(laspy.read(utm), point_format_id=6, file_version="1.4")
    if evlr:
        las.evlrs = VLRList([VLR("trailblazer", 1, "test", b"z" * 100)])
    las.write(dst)
    return dst


def test_undamaged_file_reads(utm: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    rc, err = _features(utm, tmp_path / "x.tif", capsys)
    assert rc == 0, err
    assert (tmp_path / "x.tif").is_file()
    info = lidar_info(utm, scan=True)
    assert info.point_count == _POINTS
    assert sum(len(ch) for ch in iter_lidar_points(utm, info.crs, chunk_size=100)) == _POINTS


def test_count_smaller_than_points_refused(
    utm: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    las = _damaged(utm, tmp_path / "count.las", ("<I", _COUNT32, 500))
    rc, err = _features(las, tmp_path / "x.tif", capsys)
    assert rc == 2, err
    assert "count.las" in err and "point count (500)" in err and "1065 point records" in err
    assert "damaged" in err and "export it again" in err
    assert not (tmp_path / "x.tif").exists()


def test_count_smaller_by_one_point_refused(utm: Path, tmp_path: Path):
    las = _damaged(utm, tmp_path / "count.las", ("<I", _COUNT32, _POINTS - 1))
    with pytest.raises(InputFileError, match=r"point count \(1064\)"):
        lidar_info(las)


@pytest.mark.parametrize("extra, ok", [(33, True), (34, False)])
def test_trailing_bytes_under_one_record_allowed(utm: Path, tmp_path: Path, extra: int, ok: bool):
    """autzen-utm's records are 34 bytes: 33 stray bytes at the end are no point."""
    las = tmp_path / "tail.las"
    las.write_bytes(utm.read_bytes() + b"\0" * extra)
    if ok:
        assert lidar_info(las).point_count == _POINTS
    else:
        with pytest.raises(InputFileError, match=r"point count \(1065\).*1066 point records"):
            lidar_info(las)


def test_las14_count_smaller_than_points_refused(
    utm: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    src = _las14(utm, tmp_path / "a14.las")
    assert lidar_info(src).point_count == _POINTS
    las = _damaged(src, tmp_path / "count14.las", ("<I", _COUNT32, 500), ("<Q", _COUNT64, 500))
    rc, err = _features(las, tmp_path / "x.tif", capsys)
    assert rc == 2, err
    assert "count14.las" in err and "point count (500)" in err and "1065 point records" in err


def test_las14_count_checked_up_to_the_first_evlr(utm: Path, tmp_path: Path):
    src = _las14(utm, tmp_path / "e14.las", evlr=True)
    assert lidar_info(src).point_count == _POINTS  # the EVLR's bytes are not points
    las = _damaged(src, tmp_path / "count14.las", ("<Q", _COUNT64, 500))
    with pytest.raises(InputFileError, match=r"point count \(500\).*1065 point records.*EVLR"):
        lidar_info(las)


def test_laz_count_short_of_its_chunk_table_refused(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    """autzen_trim.laz: 110,000 points in 3 chunks of 50,000; a count of 500 needs 1 chunk."""
    src = shared_data / "lidar" / "autzen" / "autzen_trim.laz"
    las = _damaged(src, tmp_path / "count.laz", ("<I", _COUNT32, 500))
    rc, err = _features(las, tmp_path / "x.tif", capsys)
    assert rc == 2, err
    assert "count.laz" in err and "point count (500)" in err and "3 chunks of 50000" in err


def test_extent_not_holding_the_points_refused(
    utm: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    las = _damaged(utm, tmp_path / "extent.las", ("<d", _MAX_X, 494500.0))
    rc, err = _features(las, tmp_path / "x.tif", capsys)
    assert rc == 2, err
    assert "extent.las" in err and "outside the LAS header's extent" in err
    assert f"x {_X_LO} to 494500," in err  # the header's
    assert f"all {_POINTS} points reach x {_X_LO} to {_X_HI}," in err  # the points'
    assert "lasinfo -repair_bb" in err and "PDAL" in err
    assert not (tmp_path / "x.tif").exists()
    with pytest.raises(InputFileError, match="outside the LAS header's extent"):
        lidar_info(las, scan=True)


def test_extent_off_by_under_a_scale_step_reads(
    utm: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    """Scale 0.01: a max x 0.005 short of the points is rounding, not damage."""
    las = _damaged(utm, tmp_path / "round.las", ("<d", _MAX_X, _X_HI - 0.005))
    rc, err = _features(las, tmp_path / "x.tif", capsys)
    assert rc == 0, err


@pytest.mark.parametrize("at, value", [(_MAX_X, 1e12), (_MIN_X, -1e12)])
def test_absurd_extent_refused_as_a_damaged_header(
    utm: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], at: int, value: float
):
    """Not the CRS error ("cannot be transformed to longitude/latitude") it used to give."""
    las = _damaged(utm, tmp_path / "absurd.las", ("<d", at, value))
    rc, err = _features(las, tmp_path / "x.tif", capsys)
    assert rc == 2, err
    assert "absurd.las" in err and "extent" in err and "1000000000000.0" in err
    assert "damaged" in err and "lasinfo -repair_bb" in err
    assert "longitude" not in err and "CRS" not in err
