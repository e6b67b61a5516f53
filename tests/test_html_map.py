"""The self-contained HTML map: placement of the overlays, and a real headless browser.

The browser test needs Debian's ``chromium`` (``apt-get install -y chromium``; ``make test``
installs it when missing). Without it the test is skipped, and under ``CI=true`` it fails.
"""

from __future__ import annotations

import html
import io
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from pyproj import Geod, Transformer

from trailblazer.errors import InputError
from trailblazer.export.bundle import write_html_map
from trailblazer.grid import GridSpec
from trailblazer.io.html import leaflet_assets, write_html
from trailblazer.raster import Raster
from trailblazer.viz.html_map import (
    build_html_map,
    costmap_overlay,
    mercator_grid,
    rgba_overlay,
    site_overlays,
)

GEOD = Geod(ellps="WGS84")
TO_MERC = Transformer.from_crs(4326, 3857, always_xy=True)


@pytest.fixture(scope="module")
def site(make_route):
    """A 10 × 8 km UTM 32N site near the zone's eastern side (grid rotated ~2° in lon/lat)."""
    rng = np.random.default_rng(7)
    g = GridSpec.from_bounds((11.80, 49.90, 11.93, 49.97), 50.0, "auto", bounds_crs="EPSG:4326")
    rows, cols = g.shape
    yy, xx = np.mgrid[0:rows, 0:cols]
    cost = (1 + 6 * rng.random(g.shape)).astype(np.float32)
    cost[40:50, 20:120] = np.inf
    cost[:6, :6] = np.nan
    z = 450 + 60 * np.sin(xx / 13.0) + 40 * np.cos(yy / 9.0)
    sem = rng.integers(1, 6, g.shape)
    stack = Raster(np.stack([sem, z]).astype(np.float32), g, ("semantic", "height"))
    route = make_route([(11.82, 49.91), (11.87, 49.94), (11.91, 49.96)], n=2)
    return Raster(cost, g, ("cost",)), stack, route


# ------------------------------------------------------------------------------ placement
def test_overlay_placement_oracle(site):
    """Marked UTM cells land at their own lon/lat in the Web-Mercator overlay image."""
    cost, _, _ = site
    g = cost.grid
    assert g.crs.to_epsg() == 32632
    marks = [(5, 5), (5, g.shape[1] - 6), (g.shape[0] - 6, 5), (g.shape[0] // 2, g.shape[1] // 2)]
    rgba = np.zeros((*g.shape, 4), np.uint8)
    for k, (r, c) in enumerate(marks):
        rgba[r, c] = (10 + 40 * k, 200, 50, 255)
    ov = rgba_overlay(rgba, g, "marks")
    img = np.asarray(Image.open(io.BytesIO(ov.png)))
    south, west, north, east = ov.bounds
    (x0, x1), (y0, y1) = TO_MERC.transform([west, east], [south, north])
    h, w = img.shape[:2]
    for k, (r, c) in enumerate(marks):
        ii, jj = np.nonzero((img[..., 0] == 10 + 40 * k) & (img[..., 3] == 255))
        assert ii.size > 0, f"mark {k} missing"
        mx = x0 + (jj.mean() + 0.5) * (x1 - x0) / w
        my = y1 - (ii.mean() + 0.5) * (y1 - y0) / h
        lon, lat = TO_MERC.transform(mx, my, direction="INVERSE")
        tlon, tlat = g.lonlat(r, c)
        _, _, d = GEOD.inv(lon, lat, float(tlon), float(tlat))
        assert d < 0.75 * 50.0, f"mark {k} is {d:.1f} m from its cell"
    # Outside the UTM raster the image is transparent.
    assert img[0, 0, 3] == 0 or img[-1, -1, 3] == 0


def test_mercator_grid_caps_size(site):
    cost, _, _ = site
    m = mercator_grid(cost.grid, max_pixels=64)
    assert max(m.shape) <= 64 and m.crs.to_epsg() == 3857


def test_page_is_self_contained(site):
    cost, stack, route = site
    page = build_html_map(site_overlays(cost, stack=stack), route, title="t")
    assert leaflet_assets().version == "1.9.4"
    assert "L.imageOverlay" in page and '"kind": "leg"' in page
    assert not re.search(r"<script[^>]*\bsrc=", page)
    assert not re.search(r"<link\b", page)
    assert not re.findall(r"url\((?!data:|#default#VML)", page)
    assert page.count("data:image/png;base64,") >= 3 + 3  # 3 overlays + Leaflet's 3 images


def test_build_html_map_rejects():
    with pytest.raises(InputError, match="at least one"):
        build_html_map([], None)
    with pytest.raises(InputError, match="FeatureCollection"):
        build_html_map([], {"type": "Feature"})


# ------------------------------------------------------------------------------ browser
def _open_in_browser(
    exe: str, flags: list[str], page: Path, profile: Path
) -> tuple[dict, list[str]]:
    """Load ``page`` headless from file:// with #selftest; its status report and console lines."""
    cmd = [
        exe,
        "--headless",
        *flags,
        f"--user-data-dir={profile}",
        "--enable-logging=stderr",
        "--v=0",
        "--host-resolver-rules=MAP * ~NOTFOUND",
        "--virtual-time-budget=15000",
        "--window-size=1000,800",
        "--dump-dom",
        page.resolve().as_uri() + "#selftest",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = re.search(r'<pre id="tb-status">(.*?)</pre>', proc.stdout, re.S)
    assert m, "no status element in the dumped DOM"
    text = html.unescape(m.group(1))
    assert text != "pending", "the page's script never finished"
    console = [ln for ln in proc.stderr.splitlines() if ":CONSOLE" in ln]
    return json.loads(text), console


def test_page_in_headless_chromium(tmp_path, site, chromium, chromium_flags):
    exe = chromium
    cost, stack, route = site
    title = "North </script><b>test</b> site"  # must stay text, not end the script
    page = write_html_map(
        cost, route, tmp_path / "map.html", stack=stack, title=title, attribution="synthetic data"
    )
    status, console = _open_in_browser(exe, chromium_flags, page, tmp_path / "profile")
    assert status["ready"] is True
    assert status["errors"] == [], status["errors"]
    assert console == [], console
    assert status["resources"] == [], "the page fetched something"
    assert status["overlays"] == ["hillshade", "semantic", "costmap"]
    assert status["shown"] == ["hillshade", "costmap"]
    assert status["images"] == 2 and status["imagesLoaded"] == 2
    assert status["toggles"] == {"hillshade": True, "semantic": True, "costmap": True}
    assert status["route"] is True and status["legs"] == 2 and status["waypoints"] == 3
    assert status["routePaths"] == 2 and status["waypointMarkers"] == 3


def test_browser_check_catches_errors(tmp_path, site, chromium, chromium_flags):
    """The browser check can fail: a script error and a network fetch are both reported."""
    exe = chromium
    cost, _, route = site
    text = build_html_map([costmap_overlay(cost)], route)
    text = text.replace(
        "</body>",
        "<script>window.noSuchFunction();</script>"
        '<img src="https://tiles.example.org/1/0/0.png"></body>',
    )
    page = write_html(text, tmp_path / "bad.html")
    status, console = _open_in_browser(exe, chromium_flags, page, tmp_path / "profile")
    assert any("noSuchFunction" in e for e in status["errors"])
    assert any("resource failed" in e for e in status["errors"])
    assert console, "chromium logged no console message for the uncaught error"


def test_site_overlays_with_imagery(site):
    cost, stack, _ = site
    g = cost.grid
    rgb = Raster(np.full((3, *g.shape), 120, np.float32), g, ("red", "green", "blue"))
    ovs = site_overlays(cost, stack=stack, image=rgb)
    assert [o.name for o in ovs] == ["imagery", "hillshade", "semantic", "costmap"]
    assert [o.visible for o in ovs] == [True, False, False, True]
    with pytest.raises(InputError, match="3 bands"):
        site_overlays(cost, image=rgb.select(["red"]))


def test_large_layers_are_sampled_before_colouring(site):
    """A grid of more than (2 max_pixels)² cells is sampled onto a coarser one first: the
    same layers, bounds and legend, and pictures no larger than the cap."""
    cost, stack, _ = site
    full = site_overlays(cost, stack=stack, max_pixels=512)
    small = site_overlays(cost, stack=stack, max_pixels=8)  # 16² cells at most before warping
    assert [o.name for o in small] == [o.name for o in full]
    for a, b in zip(full, small, strict=True):
        assert a.bounds == pytest.approx(b.bounds, abs=0.01)  # the same area (degrees)
        assert (a.legend is None) == (b.legend is None)
        w, h = Image.open(io.BytesIO(b.png)).size
        assert max(w, h) <= 8
