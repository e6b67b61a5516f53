"""``trailblazer site init`` + ``trailblazer run`` end to end on the shipped real site."""

from __future__ import annotations

import json
import os
import stat
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from trailblazer.cli.main import main
from trailblazer.grid import transform_points
from trailblazer.io.geotiff import read_raster
from trailblazer.site.defaults import DEMO_WAYPOINTS

GEOD_M_PER_DEG_LAT = 111_200.0


def dist_m(lon1, lat1, lon2, lat2):
    dlat = (np.asarray(lat2) - lat1) * GEOD_M_PER_DEG_LAT
    dlon = (np.asarray(lon2) - lon1) * GEOD_M_PER_DEG_LAT * np.cos(np.radians(lat1))
    return np.hypot(dlat, dlon)


@pytest.fixture(scope="module")
def site_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("site") / "bayreuth"
    assert main(["site", "init", str(folder)]) == 0
    assert main(["run", str(folder)]) == 0
    return folder


def test_all_stages_and_exports(site_run):
    out = site_run / "out"
    for name in (
        "costmap.tif",
        "costmap_nav2.yaml",
        "costmap_nav2.pgm",
        "costmap_occupancy.json",
        "route.geojson",
        "route.gpkg",
        "route.csv",
        "route_waypoints.csv",
        "route.kml",
        "route.png",
        "map.html",
    ):
        assert (out / name).is_file(), name
    cost = read_raster(out / "costmap.tif")
    feats = read_raster(out / ".trailblazer" / "features.tif")
    assert cost.grid == feats.grid and cost.grid.crs.to_epsg() == 32632
    c = cost.band("cost")
    assert np.nanmin(c) > 0


def test_waypoints_come_back_in_place(site_run):
    doc = json.loads((site_run / "out" / "route.geojson").read_text())
    wps = sorted(
        (f for f in doc["features"] if f["properties"]["kind"] == "waypoint"),
        key=lambda f: f["properties"]["index"],
    )
    assert len(wps) == len(DEMO_WAYPOINTS)
    for f, (lon, lat) in zip(wps, DEMO_WAYPOINTS, strict=True):
        if f["properties"].get("snapped"):
            continue
        lo, la = f["geometry"]["coordinates"]
        assert dist_m(lon, lat, lo, la) < 1.0
    route = next(f for f in doc["features"] if f["properties"]["kind"] == "route")
    assert route["properties"]["length_m"] > 5000
    legs = [f for f in doc["features"] if f["properties"]["kind"] == "leg"]
    assert len(legs) == 2
    assert sum(f["properties"]["cost"] for f in legs) == pytest.approx(route["properties"]["cost"])
    # The UTM CSV says the same as the GeoJSON.
    rows = (site_run / "out" / "route_waypoints.csv").read_text().splitlines()
    header = rows[0].split(",")
    first = dict(zip(header, rows[1].split(","), strict=True))
    x, y = transform_points(
        [DEMO_WAYPOINTS[0][0]], [DEMO_WAYPOINTS[0][1]], "EPSG:4326", "EPSG:32632"
    )
    assert abs(float(first["easting"]) - x[0]) < 1 and abs(float(first["northing"]) - y[0]) < 1


def test_nav2_pair_matches_costmap(site_run):
    import yaml

    out = site_run / "out"
    meta = yaml.safe_load((out / "costmap_nav2.yaml").read_text())
    cost = read_raster(out / "costmap.tif")
    from PIL import Image

    assert (out / meta["image"]).read_bytes()[:2] == b"P5"
    pix = np.asarray(Image.open(out / meta["image"]))
    h, w = pix.shape
    assert (h, w) == cost.shape and pix.dtype == np.uint8
    assert meta["resolution"] == pytest.approx(cost.grid.res[0])
    minx, miny, _, _ = cost.grid.bounds
    assert meta["origin"][0] == pytest.approx(minx) and meta["origin"][1] == pytest.approx(miny)
    occ = json.loads((out / "costmap_occupancy.json").read_text())
    data = np.asarray(occ["data"], np.int16).reshape(h, w)[::-1]  # JSON rows start in the south
    assert data.min() >= -1 and data.max() <= 100
    # raw mode: the pixel is the occupancy, 255 = unknown (-1).
    np.testing.assert_array_equal(np.where(pix == 255, -1, pix), data)
    c = cost.band("cost")
    finite = np.isfinite(c)
    # Costlier cells never get a lower occupancy.
    order = np.argsort(c[finite])
    assert np.all(np.diff(data[finite][order]) >= 0)


def test_kml_and_html(site_run):
    root = ET.parse(site_run / "out" / "route.kml").getroot()
    assert root.tag.endswith("kml")
    text = (site_run / "out" / "map.html").read_text()
    assert "<script" in text and "http://" not in text.replace("http://www.w3.org", "")


#: Every stage of a site run, in order.
ALL_STAGES = ["features", "costmap", "route", "exports"]


def _run_json(site, capsys) -> dict:
    """``trailblazer run SITE --json``: its summary (the run must succeed)."""
    assert main(["run", str(site), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_second_run_does_no_work(site_run, capsys):
    before = {p: p.stat().st_mtime_ns for p in (site_run / "out").iterdir() if p.is_file()}
    summary = _run_json(site_run, capsys)
    assert summary["ran"] == [] and summary["skipped"] == ALL_STAGES
    after = {p: p.stat().st_mtime_ns for p in (site_run / "out").iterdir() if p.is_file()}
    assert before == after


def test_changed_waypoints_rerun_route_only(site_run, tmp_path, capsys):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(site_run, copy)
    cfg = copy / "site.toml"
    cfg.write_text(cfg.read_text().replace('dir = "out"', f'dir = "{copy / "out"}"'))
    # Re-point the state to the copied outputs, then move one waypoint.
    state = copy / "out" / ".trailblazer" / "state.json"
    state.write_text(state.read_text().replace(str(site_run), str(copy)))
    text = cfg.read_text()
    cfg.write_text(text.replace(str(DEMO_WAYPOINTS[1][0]), str(DEMO_WAYPOINTS[1][0] + 0.004)))
    assert main(["run", str(copy), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["skipped"] == ["features", "costmap"]
    assert summary["ran"] == ["route", "exports"]


def test_waypoints_file_names_reach_the_exports(site_run, tmp_path, capsys):
    """A ``waypoints_file``'s ``name`` column names the waypoints in every route export, as
    ``plan --waypoints`` does (``run`` wrote "waypoint 1", "waypoint 2", ...)."""
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(site_run, copy)
    cfg = copy / "site.toml"
    names = ("village", "ridge", "lake")
    (copy / "wp.csv").write_text(
        "name,lon,lat\n"
        + "".join(f"{n},{x},{y}\n" for n, (x, y) in zip(names, DEMO_WAYPOINTS, strict=True))
    )
    text = cfg.read_text().replace('dir = "out"', f'dir = "{copy / "out"}"')
    wps = ", ".join(f"[{x}, {y}]" for x, y in DEMO_WAYPOINTS)
    assert f"waypoints = [{wps}]" in text
    cfg.write_text(text.replace(f"waypoints = [{wps}]", 'waypoints_file = "wp.csv"'))
    state = copy / "out" / ".trailblazer" / "state.json"
    state.write_text(state.read_text().replace(str(site_run), str(copy)))
    assert main(["run", str(copy)]) == 0
    doc = json.loads((copy / "out" / "route.geojson").read_text())
    points = [f["properties"]["name"] for f in doc["features"] if f["geometry"]["type"] == "Point"]
    assert tuple(points) == names
    csv_names = [
        row.split(",")[1]
        for row in (copy / "out" / "route_waypoints.csv").read_text().splitlines()[1:]
    ]
    assert tuple(csv_names) == names
    gpx = ET.parse(copy / "out" / "route.gpx").getroot()
    ns = {"g": "http://www.topografix.com/GPX/1/1"}
    assert tuple(w.findtext("g:name", namespaces=ns) for w in gpx.findall("g:wpt", ns)) == names


def test_bad_config_key_names_key_and_line(tmp_path, capsys):
    p = tmp_path / "site.toml"
    p.write_text("[site]\nresolution = 30\n\n[inputs]\ndem = 'x.tif'\n")
    rc = main(["run", str(p)])
    err = capsys.readouterr().err
    assert rc == 2 and "site.toml:5" in err and "x.tif" in err
    p.write_text("[site]\nresolution = 30\nresolutoin = 3\n")
    rc = main(["run", str(p)])
    err = capsys.readouterr().err
    assert rc == 2 and "site.toml:3" in err and "resolutoin" in err


def test_model_not_ours(tmp_path, capsys):
    import pickle

    folder = tmp_path / "s"
    assert main(["site", "init", str(folder)]) == 0
    evil = tmp_path / "evil.pt"
    evil.write_bytes(pickle.dumps({"a": 1}))
    cfg = folder / "site.toml"
    cfg.write_text(cfg.read_text().replace('name = "default"', f'name = "{evil}"'))
    rc = main(["run", str(folder)])
    err = capsys.readouterr().err
    assert rc == 2 and "evil.pt" in err
    assert not (folder / "out" / "costmap.tif").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_output_not_writable(tmp_path, capsys):
    folder = tmp_path / "s"
    assert main(["site", "init", str(folder)]) == 0
    (folder / "out").mkdir()
    (folder / "out").chmod(stat.S_IRUSR | stat.S_IXUSR)
    rc = main(["run", str(folder)])
    assert rc == 2 and "not writable" in capsys.readouterr().err


def test_unwritable_output_path_is_a_file(tmp_path, capsys):
    """An output folder that is a file: a clear error (works as root too)."""
    folder = tmp_path / "s"
    assert main(["site", "init", str(folder)]) == 0
    (folder / "out").write_text("not a folder")
    rc = main(["run", str(folder)])
    err = capsys.readouterr().err
    assert rc == 2 and "out" in err


def test_site_init_refuses_existing(tmp_path, capsys):
    folder = tmp_path / "s"
    assert main(["site", "init", str(folder)]) == 0
    assert main(["site", "init", str(folder)]) == 2
    assert "exists" in capsys.readouterr().err
    assert Path(folder / "site.toml").is_file()


def test_demo_command(tmp_path, capsys):
    """`trailblazer demo` (`make demo`): every export and picture; a rerun does no work."""
    out = tmp_path / "demo_out"
    assert main(["demo", str(out)]) == 0
    for name in (
        "features.png",
        "route.png",
        "map.html",
        "training_curves.png",
        "costmap.tif",
        "route.geojson",
        "costmap_nav2.yaml",
        "route.kml",
    ):
        assert (out / name).is_file(), name
    capsys.readouterr()
    mtimes = {p: p.stat().st_mtime_ns for p in out.iterdir() if p.is_file()}
    assert main(["demo", str(out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.iterdir() if p.is_file()} == mtimes


def test_demo_refuses_a_folder_it_did_not_make(tmp_path, capsys):
    """A user's site folder, or one holding other files, is not replaced (a field test's
    site.toml and route.geojson were overwritten without --overwrite)."""
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "site.toml").write_text("[site]\nresolution = 30\n")
    (mine / "route.geojson").write_text("{}")
    assert main(["demo", str(mine)]) == 2
    assert "a site config the demo did not write" in capsys.readouterr().err
    other = tmp_path / "other"
    other.mkdir()
    (other / "route.geojson").write_text("{}")
    assert main(["demo", str(other)]) == 2
    assert "holds files and no demo site.toml" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert main(["demo", str(tmp_path / "afile")]) == 2
    assert "is a file" in capsys.readouterr().err
    assert (mine / "site.toml").read_text() == "[site]\nresolution = 30\n"
    assert sorted(p.name for p in other.iterdir()) == ["route.geojson"]


def test_stage_keys_follow_the_name_and_a_crs_file(tmp_path: Path) -> None:
    """The site's name is written into the exports (HTML title, GPX, KML), and a lidar_crs
    file's text decides the grid: changing either reruns the stage (a field test's rename
    and edited .wkt were skipped as unchanged)."""
    from trailblazer.site.config import load_site_config
    from trailblazer.site.pipeline import _exports_key, _features_key

    (tmp_path / "dem.tif").write_bytes(b"")
    (tmp_path / "srs.wkt").write_text("EPSG:2994")
    text = "[site]\nname = '{}'\nresolution = 3\n[inputs]\ndem = 'dem.tif'\nlidar_crs = 'srs.wkt'\n"
    cfg_file = tmp_path / "site.toml"
    cfg_file.write_text(text.format("a"))
    a = load_site_config(cfg_file)
    cfg_file.write_text(text.format("b"))
    b = load_site_config(cfg_file)
    assert _exports_key(a, []) != _exports_key(b, [])
    before = _features_key(b)
    (tmp_path / "srs.wkt").write_text("EPSG:2992")
    assert _features_key(b) != before


def _copy_site(site_run: Path, copy: Path) -> Path:
    """A copy of the run site whose config and state point at its own outputs."""
    import shutil

    shutil.copytree(site_run, copy)
    cfg = copy / "site.toml"
    cfg.write_text(cfg.read_text().replace('dir = "out"', f'dir = "{copy / "out"}"'))
    state = copy / "out" / ".trailblazer" / "state.json"
    state.write_text(state.read_text().replace(str(site_run), str(copy)))
    return copy


def _outputs(site: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(site)): p.read_bytes() for p in sorted(site.rglob("*")) if p.is_file()
    }


@pytest.mark.parametrize("failure", [KeyboardInterrupt, OSError])
def test_failed_exports_keep_previous_exports(site_run, tmp_path, monkeypatch, failure):
    """Ctrl-C or an error in the middle of the exports stage: the previous exports stay as they
    were (the field failure: 9 of 11 earlier files gone), the state does not record the stage,
    no temporary file is left, and the next run redoes the exports."""
    import trailblazer.export.bundle as bundle
    from trailblazer.site.pipeline import run_site

    copy = _copy_site(site_run, tmp_path / "copy")
    cfg = copy / "site.toml"
    cfg.write_text(cfg.read_text().replace(str(DEMO_WAYPOINTS[1][0]), "11.556"))
    state = copy / "out" / ".trailblazer" / "state.json"
    exports_before = json.loads(state.read_text())["exports"]
    before = {k: v for k, v in _outputs(copy).items() if not k.startswith("out/.trailblazer")}

    def interrupted(*args, **kwargs):
        raise failure(28, "No space left on device") if failure is OSError else failure()

    monkeypatch.setattr(bundle, "write_route_kml", interrupted)
    with pytest.raises(failure):
        run_site(copy)
    after = _outputs(copy)
    assert {k: v for k, v in after.items() if not k.startswith("out/.trailblazer")} == before
    assert not [p for p in copy.rglob(".*") if ".tmp" in p.name]
    assert json.loads(state.read_text())["exports"] == exports_before
    monkeypatch.undo()
    result = run_site(copy)
    assert result.ran == ["exports"] and result.skipped == ["features", "costmap", "route"]
    assert (copy / "out" / "route.kml").read_bytes() != before["out/route.kml"]


def test_run_removes_leftovers_of_killed_runs(site_run, tmp_path, capsys):
    """Temporaries a killed run left (this version's with a dead pid, an older version's
    without one) are removed by the next run; a live process's are kept."""
    import subprocess
    import sys
    import time

    import trailblazer.io.atomic as atomic

    copy = _copy_site(site_run, tmp_path / "copy")
    out, work = copy / "out", copy / "out" / ".trailblazer"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    tag = f"{dead.pid}-{atomic._HOST}-abcdefgh"
    left = [
        work / f".features.tif.{tag}.tmp.tif",
        out / f".exports.{tag}.tmp",
        work / ".costmap.tif.k2j3l4m5.tmp.tif",  # an older version's (58 and 72 MB in the field)
        out / ".costmap.tif.k2j3l4m5.tmp.tif",
        out / ".costmap.tif.k2j3l4m5.tmp.tif.aux.xml",
    ]
    live = out / f".route.kml.{os.getppid()}-{atomic._HOST}-abcdefgh.tmp.kml"
    for p in [*left, live]:
        if p.suffix == ".tmp":
            p.mkdir()
            (p / "route.png").write_bytes(b"half")
        else:
            p.write_bytes(b"x" * 1000)
        # older than this process (an older version's temporaries are told by that): its
        # start, not the clock, since a slow suite runs this test long after it
        then = min(time.time(), atomic._PROCESS_START) - 600
        os.utime(p, (then, then))
    assert main(["run", str(copy), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["skipped"][:3] == ["features", "costmap", "route"]
    assert not any(p.exists() for p in left)
    assert live.exists()


def test_init_checks_the_config_before_writing(tmp_path, monkeypatch):
    """`site init` never writes a site.toml its own loader rejects."""
    import trailblazer.site.pipeline as pipeline
    from trailblazer.errors import ConfigError

    monkeypatch.setattr(
        pipeline, "site_config_text", lambda raw, header="": "[site]\nresolution = -30\n"
    )
    with pytest.raises(ConfigError, match=r"site.toml: not written: .*resolution"):
        pipeline.init_site(tmp_path / "s")
    assert not (tmp_path / "s" / "site.toml").exists()


def test_init_from_config_with_control_characters(tmp_path, capsys):
    """A name TOML can hold only escaped (a newline, a control character) survives init."""
    from trailblazer.site.config import load_site_config
    from trailblazer.site.defaults import demo_inputs

    src = tmp_path / "src.toml"
    name = 'North "Bayreuth"\nline two\x01'
    src.write_text(
        "[site]\n"
        f"name = {json.dumps(name)}\n"
        "resolution = 30\n"
        "[inputs]\n"
        f"dem = {json.dumps(str(demo_inputs()['dem']))}\n"
    )
    assert main(["site", "init", str(tmp_path / "s"), "--config", str(src)]) == 0
    assert load_site_config(tmp_path / "s" / "site.toml").name == name


def test_release_freed_memory_is_harmless_without_glibc(monkeypatch):
    import ctypes

    from trailblazer.site.pipeline import release_freed_memory

    release_freed_memory()  # glibc here: trims, returns nothing

    def no_libc(*args, **kwargs):
        raise OSError("no such library")

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    assert release_freed_memory() is None


def test_feature_key_reads_the_files_gdal_reads_beside_the_image(tmp_path):
    """An edited world file or .aux.xml changes where the image lies: the features stage runs
    again (its key hashed the image's own bytes only, and the stack went stale)."""
    from PIL import Image

    from trailblazer.site.config import load_site_config
    from trailblazer.site.pipeline import _features_key

    Image.fromarray(np.zeros((20, 30, 3), np.uint8)).save(tmp_path / "photo.png")
    (tmp_path / "photo.pgw").write_text("2\n0\n0\n-2\n500001\n4100039\n")
    (tmp_path / "photo.png.aux.xml").write_text("<PAMDataset><SRS>EPSG:32610</SRS></PAMDataset>\n")
    (tmp_path / "site.toml").write_text(
        '[site]\nresolution = 4.0\n\n[inputs]\nimage = "photo.png"\n'
    )
    cfg = load_site_config(tmp_path / "site.toml")
    key = _features_key(cfg)
    assert _features_key(cfg) == key  # reading the image writes nothing beside it
    (tmp_path / "photo.pgw").write_text("2\n0\n0\n-2\n500301\n4100039\n")
    moved = _features_key(cfg)
    assert moved != key
    (tmp_path / "photo.png.aux.xml").write_text("<PAMDataset><SRS>EPSG:32611</SRS></PAMDataset>\n")
    assert _features_key(cfg) != moved


def test_a_moved_or_copied_site_is_its_own(site_run, tmp_path, capsys):
    """The state file records the outputs relative to the outputs folder: a moved site skips
    every stage (it reran them all), and a copy reads its own files (its state named the
    original's, so serve showed the original's costmap)."""
    import shutil

    from trailblazer.site.files import built_site

    copy = tmp_path / "copy"
    shutil.copytree(site_run, copy)
    summary = _run_json(copy, capsys)
    assert summary["ran"] == [] and summary["skipped"] == ALL_STAGES
    built = built_site(copy)
    for path in (built.features, built.costmap, built.route):
        assert path is not None and path.resolve().is_relative_to(copy.resolve()), path
    moved = tmp_path / "moved"
    copy.rename(moved)
    assert _run_json(moved, capsys)["ran"] == []


def test_intensity_max_fixes_the_lidar_scale(tmp_path):
    """``[inputs] intensity_max`` is the stack's intensity scale (a site cropped to part of
    its tiles read another maximum, 190 instead of 420, and priced the same ground 2x), and a
    new key of the features stage; a site without it keeps its key."""
    from trailblazer.site.config import load_site_config
    from trailblazer.site.pipeline import _features_key

    (tmp_path / "dem.tif").write_bytes(b"")
    text = "[site]\nresolution = 3\n[inputs]\ndem = 'dem.tif'\n"
    (tmp_path / "site.toml").write_text(text)
    plain = load_site_config(tmp_path / "site.toml")
    (tmp_path / "site.toml").write_text(text + "intensity_max = 65535\n")
    fixed = load_site_config(tmp_path / "site.toml")
    assert fixed.intensity_max == 65535.0 and plain.intensity_max is None
    assert _features_key(fixed) != _features_key(plain)


def test_outputs_a_stage_no_longer_writes_are_removed(site_run, tmp_path):
    """Another nav2_mode writes another Nav2 image: the previous one went stale beside a yaml
    that names the new one (found by a field test); it is removed, and nothing else is."""
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(site_run, copy)
    out = copy / "out"
    assert (out / "costmap_nav2.pgm").is_file()
    (out / "notes.txt").write_text("the team's own file")
    cfg = copy / "site.toml"
    cfg.write_text(cfg.read_text().replace("[outputs]", '[outputs]\nnav2_mode = "scale"'))
    assert main(["run", str(copy)]) == 0
    assert (out / "costmap_nav2.png").is_file() and not (out / "costmap_nav2.pgm").exists()
    assert "costmap_nav2.png" in (out / "costmap_nav2.yaml").read_text()
    assert (out / "notes.txt").read_text() == "the team's own file"


def test_a_stage_removes_no_file_of_another_site(site_run, tmp_path):
    """A copy whose state (as older versions wrote it) names the original's files absolutely:
    what its stages no longer write is the original's, and stays."""
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(site_run, copy)
    state = copy / "out" / ".trailblazer" / "state.json"
    doc = json.loads(state.read_text())
    for rec in doc.values():
        rec["outputs"] = {
            k: str((site_run / "out" / ".trailblazer" / v).resolve())
            for k, v in rec["outputs"].items()
        }
    state.write_text(json.dumps(doc))
    cfg = copy / "site.toml"
    cfg.write_text(cfg.read_text().replace("[outputs]", '[outputs]\nnav2_mode = "scale"'))
    assert main(["run", str(copy)]) == 0
    assert (site_run / "out" / "costmap_nav2.pgm").is_file()
    assert (copy / "out" / "costmap_nav2.png").is_file()
