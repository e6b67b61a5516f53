"""Pictures: the costmap + route figure and the training curves."""

from __future__ import annotations

import io

import matplotlib
import numpy as np
import pytest
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from pyproj import Transformer

from trailblazer.errors import InputError, InputFileError
from trailblazer.export.bundle import write_route_figure
from trailblazer.export.curves import read_training_log, write_training_curves
from trailblazer.grid import GridSpec
from trailblazer.raster import Raster
from trailblazer.viz.curves import training_curves
from trailblazer.viz.route import IMPASSABLE_RGB, cost_norm, costmap_rgba, route_figure

matplotlib.use("Agg")

WAYPOINTS = [(11.5612, 49.9412), (11.5734, 49.9463), (11.5856, 49.9436)]


@pytest.fixture
def route(make_route) -> dict:
    return make_route(WAYPOINTS, n=2)


@pytest.fixture
def site(rng):
    g = GridSpec.from_bounds((683500, 5534800, 686000, 5536600), 20, "EPSG:32632")
    rows, cols = g.shape
    yy, xx = np.mgrid[0:rows, 0:cols]
    cost = (1 + 4 * rng.random(g.shape)).astype(np.float32)
    cost[30:40, 10:90] = np.inf
    cost[:5, :5] = np.nan
    z = (400 + 40 * np.sin(xx / 9.0) + 25 * np.cos(yy / 7.0)).astype(np.float32)
    return Raster(cost, g, ("cost",)), Raster(z, g, ("height",))


def test_costmap_rgba_colours():
    c = np.array([[1.0, 2.0, np.inf, np.nan]])
    rgba = costmap_rgba(c, Normalize(1, 2), alpha=0.5)
    assert rgba.dtype == np.uint8 and rgba.shape == (1, 4, 4)
    assert tuple(rgba[0, 2, :3]) == IMPASSABLE_RGB and rgba[0, 2, 3] == 255
    assert rgba[0, 3, 3] == 0  # unknown is transparent
    assert rgba[0, 0, 3] == 128
    # cheap is greener than expensive (RdYlGn reversed)
    assert rgba[0, 0, 1] > rgba[0, 0, 0] and rgba[0, 1, 0] > rgba[0, 1, 1]


def test_cost_norm_log_for_wide_ranges():
    assert isinstance(cost_norm(np.geomspace(1, 1000, 100)), LogNorm)
    n = cost_norm(np.linspace(1, 5, 100))
    assert type(n) is Normalize and n.vmin < 1.1 and n.vmax > 4.9


def test_route_figure_hillshade(site, route):
    cost, height = site
    fig = route_figure(cost, route, height=height, title="t")
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.texts] == ["0", "1", "2"]
    # waypoint labels sit at the waypoints' UTM coordinates
    tr = Transformer.from_crs(4326, 32632, always_xy=True)
    for t, w in zip(ax.texts, WAYPOINTS, strict=True):
        np.testing.assert_allclose(t.get_position(), tr.transform(*w), atol=1e-6)
    line = next(ln for ln in ax.lines if ln.get_label().startswith("route"))
    np.testing.assert_allclose(line.get_xdata()[0], tr.transform(*WAYPOINTS[0])[0])
    assert len(ax.images) == 2  # hillshade + costmap
    assert ax.get_xlim() == (cost.grid.bounds[0], cost.grid.bounds[2])
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=40)
    assert buf.getvalue()[:8] == b"\x89PNG\r\n\x1a\n"


def test_route_figure_image_background_and_no_route(site):
    cost, _ = site
    rgb = np.zeros((*cost.shape, 3), np.uint8)
    rgb[..., 1] = 200
    fig = route_figure(cost, None, image=rgb)
    assert len(fig.axes[0].images) == 2 and not fig.axes[0].texts
    with pytest.raises(InputError, match="image"):
        route_figure(cost, None, image=np.zeros((3, 4, 4)))


def test_write_route_figure(tmp_path, site, route):
    cost, height = site
    p = write_route_figure(cost, route, tmp_path / "route.png", height=height, dpi=50)
    assert p.read_bytes()[:4] == b"\x89PNG"


def test_training_curves():
    n = 20
    ep = np.arange(1, n + 1)
    val = 1.0 / ep + 0.02 * (ep - 12) ** 2 / n
    fig = training_curves(
        {
            "epoch": ep,
            "train_loss": 1.0 / ep,
            "val_loss": val,
            "lr": np.full(n, 1e-3),
            "note": ["x"] * n,
        }
    )
    assert len(fig.axes) == 2  # losses + other metrics (lr); text column ignored
    labels = [ln.get_label() for ln in fig.axes[0].lines]
    best = int(np.argmin(val))
    assert labels[:2] == ["train", "validation"]
    assert f"epoch {ep[best]}" in labels[2]
    assert [ln.get_label() for ln in fig.axes[1].lines] == ["lr"]
    with pytest.raises(InputError, match="train_loss"):
        training_curves({"epoch": [1, 2]})
    with pytest.raises(InputError, match="rows"):
        training_curves({"epoch": [1, 2], "train_loss": [1.0]})


def test_training_log_csv(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("epoch,train_loss,val_loss\n1,0.9,1.0\n2,0.5,\n3,0.4,0.6\n")
    log = read_training_log(p)
    assert np.isnan(log["val_loss"][1]) and log["epoch"].tolist() == [1, 2, 3]
    out = write_training_curves(p, tmp_path / "curves.png")
    assert out.read_bytes()[:4] == b"\x89PNG"
    bad = tmp_path / "bad.csv"
    bad.write_text("step,loss\n1,2\n")
    with pytest.raises(InputFileError, match="epoch"):
        read_training_log(bad)


def test_cli_curves(tmp_path):
    import trailblazer.cli.export  # noqa: F401
    from trailblazer.cli.main import main

    p = tmp_path / "log.csv"
    p.write_text("epoch,train_loss,val_loss\n1,0.9,1.0\n2,0.5,0.7\n")
    assert main(["export", "curves", str(p), "-o", str(tmp_path / "c.png")]) == 0
    assert (
        main(["export", "curves", str(tmp_path / "nope.csv"), "-o", str(tmp_path / "d.png")]) == 2
    )
