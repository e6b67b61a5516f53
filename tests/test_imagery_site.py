"""An imagery-only site end to end through the CLI, on the real Autzen aerial photo.

The photo (shared data: 1 ft pixels, NAD83(HARN) Oregon Lambert, georeferenced by its
.aux.xml) is cropped to a 335 m square north of the stadium, where a four-lane road runs
east-west and a driveway leaves it northwards; the stacks use 6 m cells (about 53 x 53),
so every command takes seconds. The demonstration is a GPX walk the test constructs: east
to west along the road, then north up the driveway (both located on the photo by eye:
the road's centre line at y = 852,555 ft, the driveway at x = 636,495 ft).

No DEM and no LiDAR: height, slope and intensity are NaN and tagged as not measured, the
default model (which reads them) is refused, and a model trained on ``red,green,blue``
predicts, plans, evaluates and runs as a site project.
"""

from __future__ import annotations

import json
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.windows import Window

from trailblazer.cli.main import main
from trailblazer.grid import transform_points
from trailblazer.io.geotiff import read_raster
from trailblazer.models.files import load_model_file
from trailblazer.stack import FEATURE_BANDS

pytestmark = pytest.mark.shared_data

#: The crop, in the photo's CRS (international feet).
CROP = (636200.0, 852000.0, 637300.0, 853100.0)
#: The demonstration's corners (feet): the road's east end, the driveway's foot, its top.
WALK = [(637250.0, 852555.0), (636495.0, 852555.0), (636495.0, 852980.0)]
RES = 6


def _gpx(points: np.ndarray, crs: str) -> str:
    """A GPX track through ``points`` (x, y in ``crs``), one fix a second."""
    lon, lat = transform_points(points[:, 0], points[:, 1], crs, "EPSG:4326")
    fixes = "".join(
        f'<trkpt lat="{b:.8f}" lon="{a:.8f}"><time>2024-05-01T10:{i // 60:02d}:{i % 60:02d}Z'
        "</time></trkpt>"
        for i, (a, b) in enumerate(zip(lon, lat, strict=True))
    )
    return (
        '<gpx version="1.1" creator="trailblazer tests" xmlns="http://www.topografix.com/GPX/1/1">'
        f"<trk><name>road and driveway</name><trkseg>{fixes}</trkseg></trk></gpx>"
    )


def _dense(corners: list[tuple[float, float]], step_ft: float = 4.0) -> np.ndarray:
    """Points every ``step_ft`` feet (about 1.2 m: a walk at 1.2 m/s) along the corners."""
    out = []
    for (x0, y0), (x1, y1) in pairwise(corners):
        n = int(np.hypot(x1 - x0, y1 - y0) // step_ft)
        t = np.linspace(0.0, 1.0, n, endpoint=False)
        out.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
    return np.concatenate([*out, np.array([corners[-1]])])


@pytest.fixture(scope="module")
def autzen(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The cropped photo (uint8 RGB GeoTIFF), the GPX walk and its waypoints, and the stack."""
    photo = shared_data / "imagery" / "autzen" / "autzen.jpg"
    if not photo.is_file():
        pytest.skip(f"{photo} not in the shared data")
    d = tmp_path_factory.mktemp("autzen")
    with rasterio.open(photo) as ds:
        t = ds.transform  # north-up, 1 ft pixels
        col, row = round((CROP[0] - t.c) / t.a), round((CROP[3] - t.f) / t.e)
        size = round((CROP[2] - CROP[0]) / t.a), round((CROP[1] - CROP[3]) / t.e)
        window = Window(col, row, *size)
        pixels = ds.read(window=window)
        crs = ds.crs.to_wkt()
        profile = {
            "driver": "GTiff",
            "width": pixels.shape[2],
            "height": pixels.shape[1],
            "count": 3,
            "dtype": "uint8",
            "crs": ds.crs,
            "transform": t @ Affine.translation(col, row),
            "photometric": "RGB",
        }
    crop = d / "crop.tif"
    with rasterio.open(crop, "w", **profile) as out:
        out.write(pixels)
    gpx = d / "walk.gpx"
    gpx.write_text(_gpx(_dense(WALK), crs))
    lon, lat = transform_points([WALK[0][0], WALK[-1][0]], [WALK[0][1], WALK[-1][1]], crs, 4326)
    wp = d / "waypoints.csv"
    wp.write_text(f"name,lon,lat\nroad,{lon[0]:.8f},{lat[0]:.8f}\nup,{lon[1]:.8f},{lat[1]:.8f}\n")
    stack = d / "features.tif"
    assert main(["features", "--image", str(crop), "--resolution", str(RES), "-o", str(stack)]) == 0
    return {"dir": d, "crop": crop, "gpx": gpx, "waypoints": wp, "stack": stack}


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def test_imagery_only_stack(autzen: dict[str, Path]) -> None:
    stack = read_raster(autzen["stack"])
    assert stack.band_names == (*FEATURE_BANDS, "red", "green", "blue")
    assert 50 <= stack.shape[0] <= 56 and 50 <= stack.shape[1] <= 56
    assert stack.tags["not_measured"] == "height,slope,intensity"
    assert stack.tags["imagery_source"] == "crop.tif" and stack.tags["semantic_source"] == "none"
    for band in ("height", "slope", "intensity"):
        assert np.isnan(stack.band(band)).all(), band  # not invented
    rgb = np.stack([stack.band(b) for b in ("red", "green", "blue")])
    assert np.isfinite(rgb).all() and 0.0 <= rgb.min() and rgb.max() <= 1.0
    # the photo lies where it belongs: the road is grey, the lawns north and south-west green
    with rasterio.open(autzen["crop"]) as ds:
        crs = ds.crs.to_wkt()
    places = {"road": (636900.0, 852555.0), "lawn": (636850.0, 852700.0)}
    places |= {"road east": (637100.0, 852560.0), "lawn south-west": (636300.0, 852300.0)}
    for name, (x, y) in places.items():
        gx, gy = transform_points([x], [y], crs, stack.grid.crs)
        r, c = (int(v[0]) for v in stack.grid.rowcol(gx, gy))
        red, green, blue = rgb[:, r, c]
        if name.startswith("road"):
            assert green - red < 0.02, (name, rgb[:, r, c])
        else:
            assert green - max(red, blue) > 0.04, (name, rgb[:, r, c])


@pytest.mark.slow
def test_imagery_only_site_end_to_end(
    autzen: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    stack, gpx = autzen["stack"], autzen["gpx"]
    # the default model reads terrain this site does not measure: refused, saying why
    rc, err = _run(["costmap", "-f", stack, "-o", tmp_path / "sim.tif"], capsys)
    assert rc == 2 and "does not measure height, slope" in err and "--dem or --lidar" in err
    assert not (tmp_path / "sim.tif").exists()

    # bands that hold one value over the site (intensity is a stand-in here, semantic all
    # unknown): training "succeeded" into a flat costmap; refused, before any epoch
    for flat in ("intensity", "intensity,semantic"):
        argv = ["train-site", "--site", stack, "--demos", gpx, "--bands", flat]
        rc, err = _run([*argv, "--epochs", "1", "-o", tmp_path / "flat.pt"], capsys)
        assert rc == 2 and "hold one value over the whole site" in err, err
        assert not (tmp_path / "flat.pt").exists()

    model = tmp_path / "rgb.pt"
    argv = ["train-site", "--site", stack, "--demos", gpx, "--bands", "red,green,blue"]
    rc, err = _run([*argv, "--epochs", "2", "--threads", "1", "-o", model], capsys)
    assert rc == 0, err
    doc = load_model_file(model)
    assert doc["bands"] == ["red", "green", "blue"] and doc["cell_size_m"] == RES
    assert doc["metadata"]["init"]["name"] == "none"

    report = tmp_path / "report.json"
    argv = ["eval-site", "--model", model, "--site", stack, "--demos", gpx, "--split", "all"]
    rc, err = _run([*argv, "-o", report], capsys)
    assert rc == 0, err
    rep = json.loads(report.read_text())
    assert rep["bands"] == ["red", "green", "blue"] and rep["instances_count"] >= 2
    assert list(rep["summary"]) == ["model", "hand_tuned", "straight_line"]
    assert "does not measure height, slope" in rep["left_out"]["sim_only"]
    for method in rep["summary"].values():
        assert method["n"] == rep["instances_count"] and method["failures"] == 0

    costmap = tmp_path / "costmap.tif"
    rc, err = _run(["costmap", "-f", stack, "-m", model, "-o", costmap], capsys)
    assert rc == 0, err
    cost = read_raster(costmap).band("cost")
    # NaN height does not make the site impassable: the model does not read it
    assert np.isfinite(cost).all() and (cost > 0).all()
    route = tmp_path / "route.geojson"
    argv = ["plan", "--costmap", costmap, "--waypoints", autzen["waypoints"], "-o", route]
    rc, err = _run(argv, capsys)
    assert rc == 0, err
    legs = [f for f in json.loads(route.read_text())["features"] if f["geometry"]]
    assert legs and all(f["geometry"]["type"] in ("LineString", "Point") for f in legs)


@pytest.mark.slow
def test_imagery_only_site_project(
    autzen: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``site init`` / ``run`` with an image and no terrain, and a model reading RGB."""
    from trailblazer.training.site import SiteBlocks, SiteSource, SiteTrainOptions, train_on_site

    model = tmp_path / "rgb.pt"
    options = SiteTrainOptions(epochs=1, bands=("red", "green", "blue"), blocks=SiteBlocks())
    train_on_site(source=SiteSource(autzen["stack"], autzen["gpx"]), output=model, options=options)
    lon, lat = np.loadtxt(autzen["waypoints"], delimiter=",", skiprows=1, usecols=(1, 2)).T.tolist()
    config = tmp_path / "site.toml"
    config.write_text(
        '[site]\nname = "autzen-imagery"\nresolution = 6.0\n\n'
        f'[inputs]\nimage = "{autzen["crop"]}"\n\n'
        f'[model]\nname = "{model}"\n\n'
        f"[route]\nwaypoints = [[{lon[0]}, {lat[0]}], [{lon[1]}, {lat[1]}]]\n"
        'waypoints_crs = "EPSG:4326"\nsnap_m = 30.0\n'
    )
    site = tmp_path / "project"
    rc, err = _run(["site", "init", site, "--config", config], capsys)
    assert rc == 0, err
    rc, err = _run(["run", site, "--json"], capsys)
    assert rc == 0, err
    out = site / "out"
    for name in ("costmap.tif", "route.geojson", "map.html", "route.png", "costmap_nav2.yaml"):
        assert (out / name).is_file(), name
    stack = read_raster(out / ".trailblazer" / "features.tif")
    assert stack.band_names[-3:] == ("red", "green", "blue")
    assert np.isfinite(read_raster(out / "costmap.tif").band("cost")).all()
    assert "imagery: crop.tif" in (out / "map.html").read_text()
