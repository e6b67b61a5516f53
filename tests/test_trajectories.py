"""GPX tracks and OSM ways become clean, connected cell paths on the right cells."""

from __future__ import annotations

import gzip
import itertools
import re
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from trailblazer.errors import InputError, InputFileError
from trailblazer.features import trajectories as tj
from trailblazer.grid import GridSpec, transform_points
from trailblazer.io.gpx import read_gpx

UTM = "EPSG:32632"
X0, Y0 = 680_000.0, 5_540_000.0  # near lon 11.5, lat 50.0


# ----------------------------------------------------------------- helpers
def _lonlat(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return transform_points(np.asarray(x) + X0, np.asarray(y) + Y0, UTM, "EPSG:4326")


def _write_gpx(
    path: Path, lon: np.ndarray, lat: np.ndarray, seconds: np.ndarray | None, version: str = "1.1"
) -> Path:
    pts = []
    for k, (a, b) in enumerate(zip(lon, lat, strict=True)):
        t = ""
        if seconds is not None:
            s = int(seconds[k])
            t = f"<time>2021-05-01T{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}Z</time>"
        pts.append(f'<trkpt lat="{b:.8f}" lon="{a:.8f}"><ele>400</ele>{t}</trkpt>')
    ns = (
        "http://www.topografix.com/GPX/1/1"
        if version == "1.1"
        else "http://www.topografix.com/GPX/1/0"
    )
    path.write_text(
        f'<?xml version="1.0"?><gpx version="{version}" creator="test" '
        f'xmlns="{ns}"><trk><name>walk</name><trkseg>{"".join(pts)}'
        f"</trkseg></trk></gpx>"
    )
    return path


def _grid(size_m: float = 3000.0, res: float = 30.0) -> GridSpec:
    return GridSpec.from_bounds((X0, Y0, X0 + size_m, Y0 + size_m), res, UTM)


def _centre_distance_cells(cells: np.ndarray, grid: GridSpec, line: shapely.Geometry) -> np.ndarray:
    """Distance (in cells) of each cell's centre to a line in grid coordinates."""
    x, y = grid.xy(cells[:, 0], cells[:, 1])
    return np.asarray(shapely.distance(shapely.points(x, y), line)) / grid.res[0]


def _assert_valid(cells: np.ndarray, grid: GridSpec) -> None:
    assert cells.ndim == 2 and cells.shape[1] == 2 and len(cells) >= 2
    assert tj.is_connected_path(cells), "not a simple 8-connected path"
    assert (cells >= 0).all() and (cells[:, 0] < grid.shape[0]).all()
    assert (cells[:, 1] < grid.shape[1]).all()


def _walk(n: int = 200, speed: float = 1.5, dt: float = 10.0) -> tuple[np.ndarray, ...]:
    """A curved walk in UTM metres relative to (X0, Y0), one fix every dt seconds."""
    t = np.arange(n) * dt
    s = t * speed
    x = 300.0 + s * 0.8
    y = 400.0 + s * 0.6 + 150.0 * np.sin(s / 400.0)
    return x, y, t


# --------------------------------------------------------------------- GPX
@pytest.mark.parametrize("name", ["korita-zbevnica.gpx", "around-visnjan-with-car.gpx"])
def test_real_gpx_become_connected_paths_on_the_track(shared_data: Path, name: str) -> None:
    tracks = read_gpx(shared_data / "gpx" / name)
    assert tracks and all(len(t) for t in tracks)
    lon = np.concatenate([t.lon for t in tracks])
    lat = np.concatenate([t.lat for t in tracks])
    grid = GridSpec.from_bounds(
        (lon.min(), lat.min(), lon.max(), lat.max()), 30.0, "auto", bounds_crs="EPSG:4326"
    )
    trajs = tj.gpx_trajectories(tracks, grid)
    assert trajs
    for trk in tracks:
        mine = [t for t in trajs if t.source == trk.source]
        if len(trk) < 2:
            continue
        assert mine, f"{trk.source} gave no path"
        x, y = transform_points(trk.lon, trk.lat, "EPSG:4326", grid.crs)
        line = shapely.LineString(np.column_stack([x, y]))
        for t in mine:
            _assert_valid(t.cells, grid)
            # every cell lies on the recorded line (its centre within ~1 cell of it)
            assert _centre_distance_cells(t.cells, grid, line).max() <= 0.75
    # the paths cover the track: most fixes lie in or next to a path cell
    cells = np.concatenate([t.cells for t in trajs])
    x, y = transform_points(lon, lat, "EPSG:4326", grid.crs)
    r, c = grid.rowcol(x, y)
    d = np.abs(np.stack([r, c], 1)[:, None, :] - cells[None, :, :]).max(-1).min(1)
    assert np.mean(d <= 1) > 0.95


def test_synthetic_gpx_with_jumps_is_cleaned(tmp_path: Path) -> None:
    x, y, t = _walk()
    clean_line = shapely.LineString(np.column_stack([x + X0, y + Y0]))
    xj, yj = x.copy(), y.copy()
    jumps = [0, 37, 38, 120, 199]  # the first and last fixes too, and two in a row
    xj[jumps] += np.array([900.0, -1200.0, -1150.0, 800.0, 700.0])
    yj[jumps] += np.array([600.0, 900.0, 950.0, -900.0, 1000.0])
    lon, lat = _lonlat(xj, yj)
    p = _write_gpx(tmp_path / "noisy.gpx", lon, lat, t)
    grid = _grid()
    (trk,) = read_gpx(p)
    assert trk.has_time and trk.seconds()[-1] == pytest.approx(t[-1])

    trajs = tj.gpx_trajectories([trk], grid, max_speed_mps=5.0)
    assert len(trajs) == 1
    cells = trajs[0].cells
    _assert_valid(cells, grid)
    assert _centre_distance_cells(cells, grid, clean_line).max() <= 0.75
    # without cleaning the jumps drag the path kilometres off the walk
    raw = tj.gpx_trajectories([trk], grid, max_speed_mps=1e6)
    far = max(_centre_distance_cells(r.cells, grid, clean_line).max() for r in raw)
    assert far > 10


def test_speed_filter_drops_exactly_the_jumps() -> None:
    x, y, t = _walk(100)
    x[[0, 50, 51]] += 5000.0
    lon, lat = _lonlat(x, y)
    keep = tj.speed_filter(lon, lat, t, 5.0)
    assert keep.tolist() == [i not in (0, 50, 51) for i in range(100)]
    assert tj.speed_filter(lon, lat, None, 5.0).all()
    with pytest.raises(InputError):
        tj.speed_filter(lon, lat, t, 0.0)


def test_gaps_are_filled_or_split(tmp_path: Path) -> None:
    x, y, t = _walk()
    keep = np.r_[0:80, 130:200]  # ~600 m without a fix
    lon, lat = _lonlat(x[keep], y[keep])
    (trk,) = read_gpx(_write_gpx(tmp_path / "gap.gpx", lon, lat, t[keep], version="1.0"))
    grid = _grid()
    filled = tj.gpx_trajectories([trk], grid, max_speed_mps=5.0)
    assert len(filled) == 1
    _assert_valid(filled[0].cells, grid)
    split = tj.gpx_trajectories([trk], grid, max_speed_mps=5.0, max_gap_m=300.0)
    assert len(split) == 2
    gap_a = grid.rowcol(x[79] + X0, y[79] + Y0)
    gap_b = grid.rowcol(x[130] + X0, y[130] + Y0)
    assert tuple(split[0].cells[-1]) == tuple(int(v) for v in gap_a)
    assert tuple(split[1].cells[0]) == tuple(int(v) for v in gap_b)


def test_fixes_off_the_grid_are_dropped(tmp_path: Path) -> None:
    x = np.linspace(-600.0, 1500.0, 80)  # starts 600 m west of the grid
    y = np.full_like(x, 450.0)
    lon, lat = _lonlat(x, y)
    (trk,) = read_gpx(_write_gpx(tmp_path / "edge.gpx", lon, lat, None))
    assert not trk.has_time
    grid = _grid(1000.0)
    (traj,) = tj.gpx_trajectories([trk], grid)
    _assert_valid(traj.cells, grid)
    row = int(grid.rowcol(X0 + 500.0, Y0 + 450.0)[0])
    assert traj.cells[0].tolist() == [row, 0]  # enters at the west edge
    assert traj.cells[-1, 1] == grid.shape[1] - 1  # leaves at the east edge
    assert (traj.cells[:, 0] == row).all()


# ------------------------------------------------- cleaning says what it dropped
def test_all_fixes_too_fast_names_the_rule_the_speed_and_the_setting(tmp_path: Path) -> None:
    x, y, t = _walk(60, speed=25.0, dt=1.0)  # a car at 25 m/s, but max speed set to 5 m/s
    lon, lat = _lonlat(x, y)
    p = _write_gpx(tmp_path / "car.gpx", lon, lat, t)
    with pytest.raises(InputFileError) as exc:
        tj.gpx_trajectories(read_gpx(p), _grid(), max_speed_mps=5.0)
    msg = str(exc.value)
    assert str(p) in msg
    assert "59 implying a speed over max_speed_mps = 5 m/s" in msg
    assert re.search(r"highest implied speed is (2\d|3\d)\.\d m/s", msg)
    assert "raise the maximum speed" in msg


def test_track_off_the_grid_names_both_extents(tmp_path: Path) -> None:
    x, y, t = _walk(50)
    lon, lat = _lonlat(x + 20_000.0, y)  # 20 km east of the site
    p = _write_gpx(tmp_path / "elsewhere.gpx", lon, lat, t)
    with pytest.raises(InputFileError, match="50 off the grid") as exc:
        tj.gpx_trajectories(read_gpx(p), _grid())
    assert "the site covers lon" in str(exc.value) and "the fixes span lon" in str(exc.value)
    assert "site's bounds" in str(exc.value)


def test_some_fixes_dropped_gives_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    x, y, t = _walk()
    x[[40, 90, 91]] += 3000.0
    lon, lat = _lonlat(x, y)
    p = _write_gpx(tmp_path / "jumps.gpx", lon, lat, t)
    with caplog.at_level("WARNING", logger="trailblazer.features.trajectories"):
        trajs = tj.gpx_trajectories(read_gpx(p), _grid(), max_speed_mps=5.0)
    assert trajs
    (rec,) = [r for r in caplog.records if r.levelname == "WARNING"]
    assert "dropped 3 of 200 GPS fixes" in rec.getMessage()
    assert "3 implying a speed over max_speed_mps = 5 m/s" in rec.getMessage()


def test_clean_fixes_reports_each_rule() -> None:
    x, y, t = _walk(20)
    lon, lat = _lonlat(x, y)
    lon = np.insert(lon, 5, lon[4])  # an exact repeat
    lat = np.insert(lat, 5, lat[4])
    t = np.insert(t, 5, t[4])
    lon[10] = np.nan
    report = tj.CleaningReport()
    (piece,) = tj.clean_fixes(lon, lat, t, max_speed_mps=5.0, report=report)
    assert len(piece[0]) == 19
    assert (report.tracks, report.fixes, report.duplicates, report.non_finite) == (1, 21, 1, 1)
    assert report.too_fast == 0 and report.dropped == 2
    assert "1 exact repeat(s)" in report.describe()


def test_site_training_error_says_why_no_demonstration_is_left(tmp_path: Path) -> None:
    from trailblazer.io.geotiff import write_raster
    from trailblazer.raster import Raster
    from trailblazer.training.site import load_site_data

    grid = _grid()
    site = write_raster(
        Raster(np.zeros((1, *grid.shape), np.float32), grid, ("slope",)), tmp_path / "site.tif"
    )
    x, y, t = _walk(60, speed=1.5, dt=10.0)
    lon, lat = _lonlat(x, y)
    p = _write_gpx(tmp_path / "walk.gpx", lon, lat, np.zeros_like(t))  # every fix at 00:00:00
    with pytest.raises(InputFileError) as exc:
        load_site_data(site, p, max_speed_mps=5.0)
    msg = str(exc.value)
    assert str(p) in msg and "implying a speed over max_speed_mps = 5 m/s" in msg
    assert "repeat the time of the previous fix" in msg


def test_out_and_back_walk_gives_two_paths() -> None:
    rc = np.array([[5.5, 2.5], [5.5, 40.5], [5.6, 2.5]])
    pieces = tj.polyline_cells(rc, (20, 50))
    assert len(pieces) == 2
    for p in pieces:
        assert tj.is_connected_path(p)
    assert pieces[0][0].tolist() == [5, 2] and pieces[1][-1].tolist() == [5, 2]


@pytest.mark.parametrize(
    "text,problem",
    [
        ("this is not xml", "not a readable GPX"),
        (
            '<?xml version="1.0"?><gpx version="1.1" creator="t" '
            'xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg></trkseg></trk></gpx>',
            "no track or route points",
        ),
        (
            '<?xml version="1.0"?><gpx version="1.1" creator="t" '
            'xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg><trkpt lat="95" lon="11">'
            "</trkpt></trkseg></trk></gpx>",
            "out of range",
        ),
    ],
)
def test_bad_gpx_files_name_the_file(tmp_path: Path, text: str, problem: str) -> None:
    p = tmp_path / "bad.gpx"
    p.write_text(text)
    with pytest.raises(InputFileError, match=problem) as exc:
        read_gpx(p)
    assert str(p) in str(exc.value)


def test_missing_and_binary_gpx(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="not found"):
        read_gpx(tmp_path / "nope.gpx")
    p = tmp_path / "bin.gpx"
    p.write_bytes(gzip.compress(b"<gpx/>"))
    with pytest.raises(InputFileError, match=str(p)):
        read_gpx(p)


# ---------------------------------------------------------------- OSM ways
def _osm_xml(ways: dict[str, list[tuple[float, float]]]) -> str:
    """OSM XML with one way per tag value (highway=<value>), vertices in UTM metres."""
    nodes, wxml, nid = [], [], 1
    for wid, (value, pts) in enumerate(ways.items(), start=100):
        refs = []
        lon, lat = _lonlat(np.array([p[0] for p in pts]), np.array([p[1] for p in pts]))
        for a, b in zip(lon, lat, strict=True):
            nodes.append(f'<node id="{nid}" lat="{b:.8f}" lon="{a:.8f}" version="1"/>')
            refs.append(f'<nd ref="{nid}"/>')
            nid += 1
        kind = value.split("#")[0]
        wxml.append(
            f'<way id="{wid}" version="1">{"".join(refs)}<tag k="highway" v="{kind}"/></way>'
        )
    return '<?xml version="1.0"?><osm version="0.6">' + "".join(nodes) + "".join(wxml) + "</osm>"


def test_osm_ways_become_paths_on_their_cells(tmp_path: Path) -> None:
    from trailblazer.features.semantic_grid import rasterize_osm
    from trailblazer.io.osm import read_osm
    from trailblazer.io.osm_classes import load_class_table

    ways = {  # vertices off cell edges (7 m), so rounding cannot move them to a neighbour
        "track": [(107.0, 107.0), (907.0, 137.0), (1507.0, 807.0), (1487.0, 1707.0)],
        "path": [(207.0, 1907.0), (267.0, 1007.0), (1007.0, 1057.0)],
        "track#2": [(1707.0, 207.0), (2607.0, 2607.0), (3407.0, 2707.0)],  # leaves the grid
        "residential": [(107.0, 2507.0), (2007.0, 2507.0)],  # not a demo
    }
    p = tmp_path / "site.osm"
    p.write_text(_osm_xml(ways))
    osm = read_osm(p)
    grid = _grid(3000.0, 25.0)
    trajs = tj.osm_way_trajectories(osm, grid, tj.parse_demo_tags("highway=track,path"))
    assert sorted({t.kind for t in trajs}) == ["highway=path", "highway=track"]
    assert len(trajs) == 3
    raster = rasterize_osm(osm, grid, load_class_table())
    linear = (raster.band("tracks") > 0) | (raster.band("paths") > 0)
    for t in trajs:
        _assert_valid(t.cells, grid)
        wid = int(t.source.split()[-1])
        pts = list(ways.values())[wid - 100]
        line = shapely.LineString([(a + X0, b + Y0) for a, b in pts])
        assert _centre_distance_cells(t.cells, grid, line).max() <= 0.75
        # the cells are where the semantic layer burns that way
        assert linear[t.cells[:, 0], t.cells[:, 1]].all()
        # the ends are the cells of the way's ends (clipped at the grid's edge)
        r0, c0 = grid.rowcol(pts[0][0] + X0, pts[0][1] + Y0)
        assert t.cells[0].tolist() == [int(r0), int(c0)]
    # the way leaving the grid ends on the grid's east edge
    assert max(t.cells[-1, 1] for t in trajs) == grid.shape[1] - 1
    only_paths = tj.osm_way_trajectories(osm, grid, [("highway", "path")])
    assert [t.kind for t in only_paths] == ["highway=path"]
    merged = tj.osm_way_trajectories(
        osm, grid, tj.parse_demo_tags("highway=track,path"), merge=True
    )
    assert sum(len(t) for t in merged) >= sum(len(t) for t in trajs) - len(trajs)


def test_real_osm_tracks_are_valid_paths(shared_data: Path) -> None:
    from trailblazer.io.osm import read_osm

    bbox = (11.50, 49.98, 11.56, 50.02)
    osm = read_osm(shared_data / "osm" / "north-bayreuth.osm.gz", bbox_lonlat=bbox)
    grid = GridSpec.from_bounds(bbox, 30.0, "auto", bounds_crs="EPSG:4326")
    trajs = tj.osm_way_trajectories(osm, grid)
    assert len(trajs) > 20
    sel = osm.features[osm.features["kind"].isin(["highway=track", "highway=path"])]
    geoms = {f"osm way {i}": g for i, g in zip(sel["osm_id"], sel.geometry, strict=True)}
    for t in trajs:
        _assert_valid(t.cells, grid)
        g = geoms[t.source]
        lon, lat = np.asarray(g.coords).T
        x, y = transform_points(lon, lat, "EPSG:4326", grid.crs)
        assert _centre_distance_cells(t.cells, grid, shapely.LineString(np.c_[x, y])).max() <= 0.75


def test_parse_demo_tags() -> None:
    assert tj.parse_demo_tags(None) == tj.DEFAULT_DEMO_TAGS
    assert tj.parse_demo_tags("highway=track,path,waterway=stream") == (
        ("highway", "track"),
        ("highway", "path"),
        ("waterway", "stream"),
    )
    with pytest.raises(InputError):
        tj.parse_demo_tags("track")
    with pytest.raises(InputError):
        tj.parse_demo_tags("highway=")


# ------------------------------------------------------ properties, segments
@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 45), st.floats(-5, 45)), min_size=2, max_size=12))
def test_polyline_cells_property(vertices: list[tuple[float, float]]) -> None:
    rc = np.asarray(vertices, dtype=np.float64)
    shape = (40, 40)
    line = shapely.LineString(rc[:, ::-1]) if len(np.unique(rc, axis=0)) > 1 else None
    for p in tj.polyline_cells(rc, shape, min_cells=1):
        assert tj.is_connected_path(p)
        assert (p >= 0).all() and (p < 40).all()
        if line is not None:
            centres = shapely.points(p[:, 1] + 0.5, p[:, 0] + 0.5)
            assert shapely.distance(centres, line).max() <= np.sqrt(0.5) + 1e-6
        # no corner a shortest 8-connected path would cut
        if len(p) >= 3:
            assert (np.abs(p[2:] - p[:-2]).max(axis=1) == 2).all()


def test_cut_segments_cover_the_path() -> None:
    cells = tj.polyline_cells(np.array([[2.5, 2.5], [2.5, 90.5], [60.5, 90.5]]), (80, 100))[0]
    total = tj.path_length_m(cells, 30.0)
    segs = tj.cut_segments(cells, 600.0, 30.0)
    assert len(segs) == int(np.ceil(total / 600.0))
    lengths = [tj.path_length_m(s, 30.0) for s in segs]
    assert max(lengths) <= 600.0 + 45.0 and min(lengths) >= 600.0 / 2
    joined = np.concatenate([segs[0]] + [s[1:] for s in segs[1:]])
    assert np.array_equal(joined, cells)
    assert all(np.array_equal(a[-1], b[0]) for a, b in itertools.pairwise(segs))
    assert tj.cut_segments(cells[:3], 600.0, 30.0, min_length_m=100.0) == []
