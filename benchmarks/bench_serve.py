"""Benchmark of ``trailblazer serve``: replan latency after one observation, and the server's RSS.

Run: ``.venv/bin/python benchmarks/bench_serve.py [--quick] [--work DIR] [--edits N]``

* Two sites, both built by the real pipeline (``trailblazer run``) from the demo's real inputs
  (SRTM + OpenStreetMap of North Bayreuth, the default model): the demo site (236 × 269 cells
  at 30 m) and a 4096 × 4096 site over the same ground at 1.7 m (16.8 M cells; skipped with
  ``--quick``). They are built once into ``--work`` and reused (the pipeline skips fresh
  stages), so a second run measures only the server.
* A real server (``python -m trailblazer serve SITE --port 0``, a child process) and a client
  on loopback: ``N`` sequential edits (default 200), each ``POST /api/observations`` of one
  area (a square of 60–400 m on or beside the current route: 70 % impassable, 20 % cost × k,
  10 % cleared) and the full state back — the replanned route, legs and observations. The
  latency is the client's wall time of that request; ``replan_ms`` is the server's own planning
  time. p50 and p95 over the edits; RSS (current and peak) of the server process after them.
* Baseline, in this process on the same edits: planning from scratch (``plan_route`` on the
  whole observed costmap, built outside the timer) after each edit, as a server without
  incremental replanning would; compared with the server's ``replan_ms``.

Times are wall-clock on a possibly shared machine: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np

from trailblazer.grid import transform_points
from trailblazer.io.geotiff import read_raster
from trailblazer.io.observations import make_observation
from trailblazer.planning.observations import apply_observations
from trailblazer.planning.route import plan_route
from trailblazer.site.config import site_config_text
from trailblazer.site.defaults import demo_config_raw
from trailblazer.site.files import built_site
from trailblazer.site.pipeline import run_site

#: The 4096² site: a 6963.2 m square of the demo ground in UTM 32N at 1.7 m.
BIG_BOUNDS = (679120.0, 5538630.0, 686083.2, 5545593.2)
BIG_RES = 1.7
GOAL_P95_MS = 150.0


def build_site(folder: Path, big: bool) -> Path:
    """Write the site's config (once) and run it; the pipeline skips what is fresh."""
    folder.mkdir(parents=True, exist_ok=True)
    raw = demo_config_raw(".")
    if big:
        raw["site"].update(
            resolution=BIG_RES, crs="EPSG:32632", bounds=list(BIG_BOUNDS), bounds_crs="EPSG:32632"
        )
        x0, y0, x1, y1 = BIG_BOUNDS
        fx = [0.08, 0.5, 0.92]
        fy = [0.9, 0.45, 0.1]
        raw["route"].update(
            waypoints=[
                [x0 + a * (x1 - x0), y0 + b * (y1 - y0)] for a, b in zip(fx, fy, strict=True)
            ],
            waypoints_crs="EPSG:32632",
        )
        raw["site"]["name"] = "north-bayreuth-4096"
    cfg = folder / "site.toml"
    text = site_config_text(raw, header="bench_serve site")
    if not cfg.exists() or cfg.read_text() != text:
        cfg.write_text(text)
    (folder / "observations.geojson").unlink(missing_ok=True)  # a previous run's edits
    t0 = time.perf_counter()
    result = run_site(folder)
    print(
        f"  built {folder.name}: ran {result.ran or 'nothing'} in {time.perf_counter() - t0:.1f} s"
    )
    return folder


def start_server(site: Path) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "trailblazer", "serve", str(site), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        m = re.search(r"open (http://\S+)", line)
        if m:
            return proc, m.group(1).rstrip("/")
    raise RuntimeError(f"server did not start: {proc.stderr.read() if proc.stderr else ''}")


def request(method: str, url: str, body: object | None = None) -> tuple[dict, float]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(
        url, data=data, method=method, headers={"Content-Type": "application/json"}
    )
    t0 = time.perf_counter()
    with urllib.request.urlopen(req, timeout=600) as r:
        doc = json.loads(r.read())
    return doc, time.perf_counter() - t0


def rss_mb(pid: int) -> tuple[float, float]:
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        k, _, v = line.partition(":")
        fields[k] = v.strip()
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def random_edit(rng: np.random.Generator, state: dict, crs) -> dict:
    route = next(f for f in state["route"]["features"] if f["properties"]["kind"] == "route")
    lon, lat = np.asarray(route["geometry"]["coordinates"]).T
    x, y = transform_points(lon, lat, "EPSG:4326", crs)
    k = int(rng.integers(len(x)))
    half = float(rng.uniform(30, 200))
    cx, cy = x[k] + rng.normal(0, half), y[k] + rng.normal(0, half)
    xs = np.array([cx - half, cx + half, cx + half, cx - half, cx - half])
    ys = np.array([cy - half, cy - half, cy + half, cy + half, cy - half])
    plon, plat = transform_points(xs, ys, crs, "EPSG:4326")
    u = rng.random()
    action = "impassable" if u < 0.7 else ("scale" if u < 0.9 else "clear")
    body = {
        "geometry": {
            "type": "Polygon",
            "coordinates": [np.column_stack([plon, plat]).round(7).tolist()],
        },
        "action": action,
    }
    if action == "scale":
        body["factor"] = float(rng.choice([2.0, 3.0, 5.0]))
    return body


def bench_site(site: Path, edits: int, seed: int = 0) -> dict:
    built = built_site(site)
    model = read_raster(built.costmap)
    crs = model.grid.crs
    rng = np.random.default_rng(seed)
    proc, url = start_server(site)
    try:
        state, _ = request("GET", url + "/api/state")
        rss0 = rss_mb(proc.pid)
        lat, replan, bodies = [], [], []
        cuts = 0
        tries = 0
        while len(lat) < edits and tries < 3 * edits:
            tries += 1
            if state["route"] is None:  # an edit cut the route: take the last one back
                state, _ = request("POST", url + "/api/undo")
                bodies.pop()
                cuts += 1
                continue
            body = random_edit(rng, state, crs)
            try:
                state, dt = request("POST", url + "/api/observations", body)
            except urllib.error.HTTPError as exc:  # e.g. an area over a waypoint's cell
                print("   refused:", json.loads(exc.read())["error"]["message"][:80])
                continue
            lat.append(dt)
            replan.append(state["replan_ms"] / 1000.0)
            bodies.append(body)
        rss, hwm = rss_mb(proc.pid)
        final = state
        if final["route"] is None:  # the last edit cut the route: the baseline leaves it out
            bodies.pop()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    # baseline: a full replan from scratch after each edit, on the same costmaps
    obs = [make_observation(b["geometry"], b["action"], factor=b.get("factor")) for b in bodies]
    n_base = min(len(obs), 20 if model.shape[0] > 1000 else len(obs))
    base = []
    wps = final["waypoints"]
    for i in np.linspace(0, len(obs) - 1, n_base).astype(int):
        cm = apply_observations(model, obs[: i + 1])
        t0 = time.perf_counter()
        plan_route(cm, wps, crs="EPSG:4326")  # the server's kept edits leave a route
        base.append(time.perf_counter() - t0)
    return {
        "site": built.config.name,
        "cells": int(model.shape[0] * model.shape[1]),
        "shape": list(model.shape),
        "edits": len(lat),
        "cut_routes_undone": cuts,
        "latency_p50_ms": 1000 * float(np.percentile(lat, 50)),
        "latency_p95_ms": 1000 * float(np.percentile(lat, 95)),
        "replan_p50_ms": 1000 * float(np.percentile(replan, 50)),
        "replan_p95_ms": 1000 * float(np.percentile(replan, 95)),
        "full_replan_p50_ms": 1000 * float(np.percentile(base, 50)),
        "full_replan_samples": len(base),
        "rss_start_mb": rss0[0],
        "rss_mb": rss,
        "rss_peak_mb": hwm,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="demo site only")
    ap.add_argument("--edits", type=int, default=200)
    ap.add_argument("--work", type=Path, default=Path("/tmp/trailblazer-bench-serve"))
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args()
    print("== trailblazer serve: replan latency after one observation")
    sites = [build_site(args.work / "demo", big=False)]
    if not args.quick:
        sites.append(build_site(args.work / "big4096", big=True))
    results = []
    for site in sites:
        r = bench_site(site, args.edits)
        results.append(r)
        print(
            f"  {r['site']:<22} {r['shape'][0]}×{r['shape'][1]}: {r['edits']} edits, latency "
            f"p50 {r['latency_p50_ms']:.1f} ms, p95 {r['latency_p95_ms']:.1f} ms (server replan "
            f"p50 {r['replan_p50_ms']:.1f} ms, p95 {r['replan_p95_ms']:.1f} ms); full replan "
            f"from scratch p50 {r['full_replan_p50_ms']:.1f} ms "
            f"(×{r['full_replan_p50_ms'] / max(r['replan_p50_ms'], 1e-9):.1f}); server RSS "
            f"{r['rss_mb']:.0f} MB (peak {r['rss_peak_mb']:.0f} MB)"
        )
    demo = results[0]
    verdict = "met" if demo["latency_p95_ms"] <= GOAL_P95_MS else "NOT met"
    print(f"  goal p95 ≤ {GOAL_P95_MS:.0f} ms on the demo site: {verdict}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
