"""No-data is not ground: cells with no terrain or semantic data are impassable by default,
or cost what the user says — the same in ``costmap``, ``plan`` and ``run``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from trailblazer.cli.main import main
from trailblazer.errors import ConfigError
from trailblazer.grid import transform_points
from trailblazer.io.geotiff import read_raster, write_raster
from trailblazer.io.route_geojson import parse_route, read_route_geojson
from trailblazer.models.predict import predict_costmap, unknown_mask
from trailblazer.raster import Raster
from trailblazer.semantic import free_mask
from trailblazer.site.config import parse_site_config
from trailblazer.site.defaults import demo_inputs


@pytest.fixture(scope="module")
def void_stack(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, tuple[slice, slice]]:
    """The demo stack at 120 m with a 'LiDAR void' (no height, slope: valid 0) in its middle."""
    folder = tmp_path_factory.mktemp("void")
    full = folder / "full.tif"
    files = demo_inputs()
    dem, osm = str(files["dem"]), str(files["osm"])
    assert (
        main(["features", "--dem", dem, "--osm", osm, "--resolution", "120", "-o", str(full)]) == 0
    )
    stack = read_raster(full)
    rows, cols = stack.shape
    void = (slice(rows // 4, 3 * rows // 4), slice(cols // 2 - 3, cols // 2 + 3))
    for band, value in (("height", np.nan), ("slope", np.nan), ("valid", 0.0)):
        values = stack.band(band).copy()
        values[void] = value
        stack = stack.with_band(band, values)
    out = folder / "void.tif"
    write_raster(stack, out)
    return out, void


def test_unknown_cells_are_impassable_by_default(void_stack: tuple[Path, Any]) -> None:
    path, void = void_stack
    stack = read_raster(path)
    assert unknown_mask(stack)[void].all()
    assert unknown_mask(stack).sum() == unknown_mask(stack)[void].size
    cost = predict_costmap(stack).band("cost")
    assert np.isinf(cost[void]).all()
    priced = predict_costmap(stack, unknown_cost=7.5).band("cost")
    lethal = ~free_mask(np.nan_to_num(stack.band("semantic")).astype(np.int64))
    assert (priced[void][~lethal[void]] == 7.5).all()  # lethal classes stay impassable
    assert np.isinf(priced[void][lethal[void]]).all()
    assert (~lethal[void]).sum() > 100
    outside = ~unknown_mask(stack)
    np.testing.assert_array_equal(cost[outside], priced[outside])


def test_bad_unknown_cost_refused(void_stack: tuple[Path, Any], tmp_path: Path) -> None:
    path, _ = void_stack
    for bad in ("0", "-3", "nan"):
        out = tmp_path / f"c{bad}.tif"
        assert main(["costmap", "-f", str(path), "-o", str(out), "--unknown-cost", bad]) == 2
        assert not out.exists()


def _waypoints(path: Path, stack: Raster, void: tuple[slice, slice], inside: bool) -> Path:
    """Two waypoints left and right of the void (or one inside it), as a CSV in the grid CRS."""
    r = (void[0].start + void[0].stop) // 2
    c0, c1 = void[1].start - 8, void[1].stop + 8
    cells = [(r, c0), ((r, (void[1].start + void[1].stop) // 2) if inside else (r, c1))]
    xs, ys = stack.grid.xy(np.array([a for a, _ in cells]), np.array([b for _, b in cells]))
    path.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in zip(xs, ys, strict=True)))
    return path


def _costmap_and_plan(
    path: Path, stack: Raster, void: tuple[slice, slice], tmp_path: Path, route: Path, inside: bool
) -> int:
    """Build the costmap of the stack at `path`, then plan between `_waypoints`; the exit code."""
    costmap = tmp_path / "costmap.tif"
    assert main(["costmap", "-f", str(path), "-o", str(costmap)]) == 0
    wps = _waypoints(tmp_path / "wp.csv", stack, void, inside=inside)
    crs = stack.grid.crs.to_string()
    return main(
        [
            "plan",
            "--costmap",
            str(costmap),
            "--waypoints",
            str(wps),
            "--waypoints-crs",
            crs,
            "-o",
            str(route),
        ]
    )


def test_costmap_and_plan_route_around_a_void(void_stack: tuple[Path, Any], tmp_path: Path) -> None:
    path, void = void_stack
    stack = read_raster(path)
    route = tmp_path / "route.geojson"
    rc = _costmap_and_plan(path, stack, void, tmp_path, route, inside=False)
    assert rc == 0
    geom = parse_route(read_route_geojson(route))
    x, y = transform_points(geom.lon, geom.lat, "EPSG:4326", stack.grid.crs)
    rows, cols = stack.grid.rowcol(np.asarray(x), np.asarray(y))
    in_void = (
        (rows >= void[0].start)
        & (rows < void[0].stop)
        & (cols >= void[1].start)
        & (cols < void[1].stop)
    )
    assert not in_void.any(), "the route crosses cells with no data"


def test_waypoint_in_a_void_is_not_accepted_as_is(
    void_stack: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, void = void_stack
    stack = read_raster(path)
    rc = _costmap_and_plan(path, stack, void, tmp_path, tmp_path / "route.geojson", inside=True)
    err = capsys.readouterr().err
    assert rc in (2, 3), err  # refused, or snapped off only within --snap (none given)
    assert "Traceback" not in err


def test_site_config_unknown_cost(tmp_path: Path) -> None:
    base = '[site]\nresolution = 30\n[inputs]\ndem = "d.tif"\n[model]\n'
    (tmp_path / "d.tif").write_bytes(b"")
    cfg = parse_site_config(base + "unknown_cost = 12.5\n", tmp_path / "site.toml")
    assert cfg.unknown_cost == 12.5
    assert parse_site_config(base, tmp_path / "site.toml").unknown_cost is None
    for bad in ("0", "-1", "nan"):
        with pytest.raises(ConfigError, match="unknown_cost"):
            parse_site_config(base + f"unknown_cost = {bad}\n", tmp_path / "site.toml")


def _small_costmap(tmp_path: Path, values: np.ndarray) -> tuple[Path, Path]:
    from trailblazer.grid import GridSpec

    g = GridSpec.from_bounds(
        (600000, 5000000, 600000 + 2 * 40, 5000000 + 2 * 20), 2.0, "EPSG:32632"
    )
    costmap = tmp_path / "c.tif"
    write_raster(Raster(values.astype(np.float32)[np.newaxis], g, ("cost",)), costmap)
    xs, ys = g.xy(np.array([10, 10]), np.array([2, 37]))
    wps = tmp_path / "wp.csv"
    wps.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in zip(xs, ys, strict=True)))
    return costmap, wps


@pytest.mark.parametrize(
    ("values", "extra", "message"),
    [
        (np.zeros((20, 40)), [], "cost 0"),
        (np.ones((20, 40)), ["--snap", "-5"], "snap radius"),
        (np.ones((20, 40)), ["--snap", "nan"], "snap radius"),
        (np.ones((20, 40)), ["--unknown-cost", "-1"], "unknown cells"),
    ],
)
def test_plan_refuses(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    values: np.ndarray,
    extra: list[str],
    message: str,
) -> None:
    """An all-zero costmap once gave a 107 km zig-zag for 1.85 km; bad radii went unchecked."""
    costmap, wps = _small_costmap(tmp_path, values)
    out = tmp_path / "r.geojson"
    rc = main(["plan", "--costmap", str(costmap), "--waypoints", str(wps), "-o", str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_plan_unknown_cost_prices_nan_cells(tmp_path: Path) -> None:
    values = np.ones((20, 40))
    values[:, 15:25] = np.nan  # a band of no-data across the whole map
    costmap, wps = _small_costmap(tmp_path, values)
    out = tmp_path / "r.geojson"
    argv = ["plan", "--costmap", str(costmap), "--waypoints", str(wps), "-o", str(out)]
    assert main(argv) == 3  # no path: no-data is impassable by default
    assert main([*argv, "--unknown-cost", "4"]) == 0
    route = parse_route(read_route_geojson(out))
    assert route.cost > 0
