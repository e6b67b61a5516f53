"""`trailblazer serve` through the real entry point, and its page in a real browser.

The browser is Debian's ``chromium`` driven by Playwright (``executable_path``; no browser
download). Without chromium the browser test is skipped, and under ``CI=true`` it fails.
Set ``TRAILBLAZER_SCREENSHOT=path.png`` to keep the test's screenshot (the README's).
"""

from __future__ import annotations

import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import gpxpy
import pytest
from shapely.geometry import LineString, Polygon

from trailblazer.io.observations import read_observations
from trailblazer.io.route_geojson import parse_route, read_route_geojson

pytestmark = pytest.mark.xdist_group("demo_built")


def _as_from_a_shell() -> None:
    """The child starts with Ctrl-C at its default, as a shell starts it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Server:
    """``python -m trailblazer serve SITE --port 0 ...`` in a child process."""

    def __init__(self, site: Path, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "trailblazer", "serve", str(site), "--port", "0", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_as_from_a_shell,
        )
        self.lines: list[str] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.proc.stdout], [], [], deadline - time.monotonic())
            if not ready:  # silent past the deadline: a hang, not a slow start
                break
            line = self.proc.stdout.readline()  # type: ignore[union-attr]
            if not line:
                break
            self.lines.append(line)
            m = re.search(r"open (http://\S+)", line)
            if m:
                self.url = m.group(1)
                return
        self.proc.kill()
        raise AssertionError(f"server did not start: {self.lines} {self.proc.stderr.read()}")  # type: ignore[union-attr]

    @property
    def base(self) -> str:
        return self.url.split("?")[0].rstrip("/")

    def stop(self, sig: int = signal.SIGINT) -> tuple[int, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            _, err = self.proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        return self.proc.returncode, err


def _get(url: str, token: str | None = None) -> tuple[int, bytes]:
    req = urllib.request.Request(url)
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


# ---------------------------------------------------------------------------- the command
def test_serve_on_loopback_needs_no_token_and_stops_on_ctrl_c(demo_site):
    srv = Server(demo_site)
    try:
        assert srv.url.startswith("http://127.0.0.1:") and "token" not in srv.url
        status, body = _get(srv.base + "/api/state")
        assert status == 200 and len(json.loads(body)["legs"]) == 2
        status, body = _get(srv.base + "/openapi.json")
        assert status == 200 and "/api/observations" in json.loads(body)["paths"]
    finally:
        rc, err = srv.stop(signal.SIGINT)
    assert rc == 130, err


def test_serve_elsewhere_needs_the_token(demo_site):
    srv = Server(demo_site, "--host", "127.0.0.2")
    try:
        token = srv.url.split("token=")[1]
        assert srv.url.startswith("http://127.0.0.2:") and len(token) >= 24
        for path in ("/", "/api/state", "/openapi.json"):
            status, body = _get(srv.base + path)
            assert status == 401 and json.loads(body)["error"]["type"] == "unauthorized", path
        assert _get(srv.base + "/api/state", token)[0] == 200
        assert _get(srv.url)[0] == 200  # the printed URL carries it
    finally:
        rc, err = srv.stop(signal.SIGTERM)
    assert rc == 130, err


def test_serve_an_unbuilt_site_is_a_clear_error(tmp_path):
    from trailblazer.cli.main import main

    assert main(["site", "init", str(tmp_path / "s")]) == 0
    proc = subprocess.run(
        [sys.executable, "-m", "trailblazer", "serve", str(tmp_path / "s")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "has not been built" in proc.stderr and "trailblazer run" in proc.stderr


def test_serve_a_busy_port_is_a_clear_error(demo_site, tmp_path):
    srv = Server(demo_site)
    try:
        port = srv.base.rsplit(":", 1)[1]
        other = shutil.copytree(demo_site, tmp_path / "copy")  # the site itself is locked
        proc = subprocess.run(
            [sys.executable, "-m", "trailblazer", "serve", str(other), "--port", port],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2 and "cannot listen" in proc.stderr, proc.stderr
    finally:
        srv.stop()


def test_one_server_a_site(demo_site):
    """Two servers of one site each wrote its observations file whole, dropping the other's
    observations; the second is refused, and the lock goes with its holder, however it ends."""
    srv = Server(demo_site)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "trailblazer", "serve", str(demo_site), "--port", "0"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, proc.stderr
        assert "another `trailblazer serve` has this site open" in proc.stderr, proc.stderr
    finally:
        srv.proc.kill()  # SIGKILL: no cleanup runs, the OS drops the lock
        srv.proc.wait(timeout=30)
    again = Server(demo_site)
    assert again.stop()[0] == 130


# ---------------------------------------------------------------------------- the browser
def _settle(page) -> None:
    page.wait_for_function("window.TB_STATE && document.body.dataset.pending === '0'")


def _click_lonlat(page, lon: float, lat: float) -> None:
    pt = page.evaluate(
        "([lat, lon]) => { var p = TB_MAP.latLngToContainerPoint([lat, lon]); return [p.x, p.y]; }",
        [float(lat), float(lon)],
    )
    box = page.locator("#map").bounding_box()
    page.mouse.click(box["x"] + pt[0], box["y"] + pt[1])


def _route_line(state) -> LineString:
    f = next(f for f in state["route"]["features"] if f["properties"]["kind"] == "route")
    return LineString(f["geometry"]["coordinates"])


def test_plan_mark_undo_reload_download_in_chromium(demo_site, tmp_path, chromium, chromium_flags):
    """The issue's browser scenario on the demo site."""
    from playwright.sync_api import sync_playwright

    exe = chromium
    planned = parse_route(read_route_geojson(demo_site / "route.geojson"))
    n = len(planned.lon)
    targets = [(planned.lon[i], planned.lat[i]) for i in (n // 8, n // 2, n - 1 - n // 8)]
    srv = Server(demo_site)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, args=chromium_flags)
            page = browser.new_page(viewport={"width": 1280, "height": 800}, accept_downloads=True)
            page.goto(srv.url)
            _settle(page)
            page.click("#tb-clear")
            _settle(page)
            assert page.locator(".tb-wp").count() == 0
            # three waypoints by clicking
            for lon, lat in targets:
                _click_lonlat(page, lon, lat)
                _settle(page)
            state = page.evaluate("TB_STATE")
            assert len(state["waypoints"]) == 3, page.inner_text("#tb-message")
            assert page.locator(".tb-wp").count() == 3
            assert page.locator("#tb-legs tbody tr").count() == 2
            assert page.locator("path.tb-leg").count() == 2
            assert re.search(r"km, cost [\d.]+, .*min", page.inner_text("#tb-total"))
            before = _route_line(state)
            # a polygon across the first leg, marked impassable
            leg1 = next(f for f in state["route"]["features"] if f["properties"]["kind"] == "leg")
            mid = leg1["geometry"]["coordinates"][len(leg1["geometry"]["coordinates"]) // 2]
            d = 0.0035
            corners = [
                (mid[0] - d, mid[1] - d),
                (mid[0] + d, mid[1] - d),
                (mid[0] + d, mid[1] + d),
                (mid[0] - d, mid[1] + d),
            ]
            page.select_option("#tb-action", "impassable")
            page.click("#tb-draw")
            for lon, lat in corners:
                _click_lonlat(page, lon, lat)
            page.click("#tb-finish")
            _settle(page)
            state = page.evaluate("TB_STATE")
            area = Polygon(state["observations"]["features"][0]["geometry"]["coordinates"][0])
            assert before.intersects(area)
            assert not _route_line(state).intersects(area)
            assert page.locator(".tb-obs-item").count() == 1
            assert len(state["waypoints"]) == 3  # drawing added no waypoint
            shot = tmp_path / "serve.png"
            page.screenshot(path=str(shot))
            if os.environ.get("TRAILBLAZER_SCREENSHOT"):
                shutil.copyfile(shot, os.environ["TRAILBLAZER_SCREENSHOT"])
            # undo, then mark it again
            page.click("#tb-undo")
            _settle(page)
            assert page.locator(".tb-obs-item").count() == 0
            assert _route_line(page.evaluate("TB_STATE")).equals(before)
            page.click("#tb-draw")
            for lon, lat in corners:
                _click_lonlat(page, lon, lat)
            page.click("#tb-finish")
            _settle(page)
            # reload: the observation is still there, the route still avoids it
            page.reload()
            _settle(page)
            assert page.locator(".tb-obs-item").count() == 1
            assert not _route_line(page.evaluate("TB_STATE")).intersects(area)
            assert len(read_observations(demo_site / "observations.geojson")) == 1
            # an error shows in the page: a waypoint inside the impassable area
            _click_lonlat(page, mid[0], mid[1])
            _settle(page)
            assert "impassable" in page.inner_text("#tb-message")
            assert len(page.evaluate("TB_STATE")["waypoints"]) == 3
            # drag waypoint 2 a little: it moves and the route follows
            wp2 = page.evaluate("TB_STATE")["waypoints"][1]
            marker = page.locator(".tb-wp").nth(1).bounding_box()
            cx, cy = marker["x"] + marker["width"] / 2, marker["y"] + marker["height"] / 2
            page.mouse.move(cx, cy)
            page.mouse.down()
            page.mouse.move(cx + 15, cy + 10, steps=5)
            page.mouse.move(cx + 30, cy + 20, steps=5)
            page.mouse.up()
            _settle(page)
            moved = page.evaluate("TB_STATE")
            assert moved["waypoints"][1] != wp2, page.inner_text("#tb-message")
            assert moved["waypoints"][1][0] > wp2[0] and moved["waypoints"][1][1] < wp2[1]
            assert moved["undo"] == "move waypoint 2"
            page.click("#tb-undo")
            _settle(page)
            assert page.evaluate("TB_STATE")["waypoints"][1] == wp2
            # right-click deletes a waypoint; undo brings it back
            page.locator(".tb-wp").nth(1).click(button="right")
            _settle(page)
            assert page.locator(".tb-wp").count() == 2
            page.click("#tb-undo")
            _settle(page)
            assert page.locator(".tb-wp").count() == 3
            # the GPX download
            with page.expect_download() as info:
                page.click("a[data-export='route.gpx']")
            gpx = gpxpy.parse(Path(info.value.path()).read_text())
            assert len(gpx.waypoints) == 3 and gpx.tracks and gpx.routes
            errors = page.evaluate("TB_ERRORS")
            assert not [e for e in errors if "console.error" not in e], errors
            browser.close()
    finally:
        srv.stop()


def test_an_observation_note_is_shown_as_text(demo_site, chromium, chromium_flags):
    """A note is the user's text: a note holding HTML must not run (it did, through
    Leaflet's tooltip, in a field test: a script could read the page's token)."""
    from playwright.sync_api import sync_playwright

    lon, lat = 11.545, 50.012  # inside the demo site
    ring = [[lon, lat], [lon + 0.004, lat], [lon + 0.004, lat + 0.003], [lon, lat + 0.003]]
    note = '<img src=x onerror="window.__tb_xss = 1">flooded'
    body = {
        "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]},
        "action": "scale",
        "factor": 2,
        "note": note,
    }
    srv = Server(demo_site)
    try:
        req = urllib.request.Request(
            srv.base + "/api/observations",
            data=json.dumps(body).encode(),
            headers={"Content-Type": "application/json"},
            method="POST",
        )
        with urllib.request.urlopen(req, timeout=60) as r:
            assert r.status == 201
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=chromium_flags)
            page = browser.new_page()
            page.goto(srv.url)
            _settle(page)
            page.evaluate(
                "TB_MAP.eachLayer(function (l) { if (l.getTooltip && l.getTooltip()) {"
                " l.openTooltip(); } })"
            )
            page.wait_for_timeout(300)  # an <img src=x> would have failed to load by now
            tips = page.locator(".leaflet-tooltip").all_inner_texts()
            assert any(note in t for t in tips), tips
            assert page.locator(".leaflet-tooltip img").count() == 0
            assert page.evaluate("window.__tb_xss") is None
            browser.close()
    finally:
        srv.stop()


def test_a_read_only_site_is_served_without_the_lock(demo_site, monkeypatch, caplog):
    """A site folder that cannot hold the lock file is still served (its observations
    cannot be saved, so no server can drop another's), with a warning; another failure to
    take the lock is an error naming the lock file."""
    import errno

    import filelock

    from trailblazer.errors import InputFileError
    from trailblazer.serve.server import SERVE_LOCK, _site_lock
    from trailblazer.site.files import built_site

    site = built_site(demo_site)

    def refuse(code: int):
        def acquire(self, *a, **k):  # type: ignore[no-untyped-def]
            raise OSError(code, os.strerror(code), self.lock_file)

        return acquire

    monkeypatch.setattr(filelock.FileLock, "acquire", refuse(errno.EROFS))
    with caplog.at_level("WARNING", logger="trailblazer.serve.server"), _site_lock(site):
        pass
    assert "read-only" in caplog.text and "cannot be saved" in caplog.text
    monkeypatch.setattr(filelock.FileLock, "acquire", refuse(errno.EIO))
    with pytest.raises(InputFileError, match="cannot take the site's serve lock") as info:
        with _site_lock(site):
            pass
    assert info.value.path.endswith(SERVE_LOCK)
