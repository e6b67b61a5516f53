"""Benchmark: a real site of 10^8 cells from raw inputs to every export (issue 19).

The workload is made at run time from real data in the shared folder, and nothing large is
committed: the two SRTM tiles of North Bayreuth and its OpenStreetMap extract
(``../shared/data/dem/srtm3``, ``osm/north-bayreuth.osm.gz``) as a site of 10 × 10 km round
the demo route at 1 m cells, 10^4 × 10^4 = 10^8 cells, with the demo's three waypoints.
``trailblazer run`` builds it in a child process:

* features: DEM + OSM, block by block (the whole stack would need about 5 GB);
* costmap: the default model, block by block;
* route: the hierarchical planner from the costmap file (``plan_route_file``, auto);
* exports: the COG, Nav2 map, OccupancyGrid JSON, every route format, picture and HTML map.

Reported: wall time per stage (the run's own timings), the peak resident memory of the whole
process tree during each stage (sampled every 0.5 s from /proc, Dask workers included), and
the files' sizes. ``--workers N`` runs the block stages on a local Dask cluster instead.

Run: ``.venv/bin/python benchmarks/bench_site_large.py [--quick] [--resolution 1]
[--workers N] [-o results.json]``. Here (2 cores) the full run takes about an hour;
``--quick`` (10 m, 10^6 cells) a minute.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _memory import tree_rss_mib

#: The child: runs the site, printing each stage's start (for the memory sampler) and the
#: summary, as JSON lines.
CHILD = """
import json, sys, time
from trailblazer.blocks import Engine
from trailblazer.site.pipeline import run_site
workers = int(sys.argv[2]) or None
def on_stage(stage, what):
    print(json.dumps({"stage": stage, "what": what, "t": time.time()}), flush=True)
res = run_site(sys.argv[1], force=True, on_stage=on_stage, engine=Engine(workers=workers))
print(json.dumps({"summary": res.summary, "t": time.time()}, default=str), flush=True)
"""


#: The site: 10 × 10 km of UTM 32N round the demo route (inside the OSM extract).
BOUNDS = (677605.0, 5537110.0, 687605.0, 5547110.0)


def site_toml(resolution: float) -> str:
    """The config of the 10 × 10 km site at ``resolution`` metres, on the shared data."""
    from trailblazer.resources import find_shared_data
    from trailblazer.site.defaults import DEMO_WAYPOINTS

    root = find_shared_data()
    if root is None:
        sys.exit("shared data not found (set TRAILBLAZER_DATA)")
    dems = [root / "dem" / "srtm3" / f"{n}.hgt.zip" for n in ("N49E011", "N50E011")]
    osm = root / "osm" / "north-bayreuth.osm.gz"
    wps = ", ".join(f"[{lon}, {lat}]" for lon, lat in DEMO_WAYPOINTS)
    return (
        f'[site]\nname = "north-bayreuth-10km-{resolution:g}m"\nresolution = {resolution}\n'
        f'crs = "EPSG:32632"\nbounds = {list(BOUNDS)}\nbounds_crs = "EPSG:32632"\n\n'
        f"[inputs]\ndem = {json.dumps([str(p) for p in dems])}\nosm = {json.dumps(str(osm))}\n\n"
        f'[model]\nname = "default"\n\n[route]\nwaypoints = [{wps}]\n'
        f'waypoints_crs = "EPSG:4326"\nsnap_m = 150.0\n\n[outputs]\ndir = "out"\n'
    )


def run_child(
    site: Path, workers: int
) -> tuple[list[dict[str, object]], list[tuple[float, float]]]:
    """Run the site in a child process; its JSON lines and (time, tree RSS MiB) samples."""
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(site), str(workers)],
        stdout=subprocess.PIPE,
        text=True,
    )
    samples: list[tuple[float, float]] = []
    lines: list[dict[str, object]] = []
    assert proc.stdout is not None
    import threading

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("{"):
                lines.append(json.loads(line))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    while proc.poll() is None:
        samples.append((time.time(), tree_rss_mib()))
        time.sleep(0.5)
    reader.join()
    if proc.returncode != 0:
        sys.exit(f"trailblazer run failed (exit {proc.returncode})")
    return lines, samples


def stage_peaks(
    lines: list[dict[str, object]], samples: list[tuple[float, float]]
) -> dict[str, float]:
    """Peak tree RSS (MiB) sampled while each stage ran."""
    starts = [(float(x["t"]), str(x["stage"])) for x in lines if "stage" in x]  # type: ignore[arg-type]
    end = float(lines[-1]["t"])  # type: ignore[arg-type]
    peaks: dict[str, float] = {}
    for k, (t0, name) in enumerate(starts):
        t1 = starts[k + 1][0] if k + 1 < len(starts) else end
        inside = [r for t, r in samples if t0 <= t <= t1 + 0.5]
        peaks[name] = max(inside, default=float("nan"))
    return peaks


def main() -> None:
    from trailblazer.io.geotiff import read_header

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 m cells (10^6)")
    ap.add_argument("--resolution", type=float, default=1.0, help="metres (1: 10^8 cells)")
    ap.add_argument("--workers", type=int, default=0, help="local Dask workers (0: serial)")
    ap.add_argument("--keep", type=Path, default=None, help="build the site here and keep it")
    ap.add_argument("-o", "--output", type=Path, default=None)
    args = ap.parse_args()
    res = 10.0 if args.quick else args.resolution
    with tempfile.TemporaryDirectory(prefix="tb_site_large_") as tmp:
        site = args.keep or Path(tmp) / "site"
        site.mkdir(parents=True, exist_ok=True)
        (site / "site.toml").write_text(site_toml(res))
        t0 = time.perf_counter()
        lines, samples = run_child(site, args.workers)
        wall = time.perf_counter() - t0
        summary = lines[-1]["summary"]
        out_dir = site / "out"
        sizes = {p.name: p.stat().st_size for p in sorted(out_dir.iterdir()) if p.is_file()}
        shape = read_header(out_dir / "costmap.tif").grid.shape
    peaks = stage_peaks(lines, samples)
    doc = {
        "resolution_m": res,
        "workers": args.workers,
        "shape": list(shape),
        "cells": shape[0] * shape[1],
        "seconds": summary.get("seconds"),  # type: ignore[union-attr]
        "peak_rss_mib": peaks,
        "peak_rss_mib_all": max(r for _, r in samples),
        "wall_s": wall,
        "route": summary.get("route"),  # type: ignore[union-attr]
        "files_bytes": sizes,
    }
    print("| stage | wall (s) | peak RSS (MiB) |\n|---|---|---|")
    for stage, s in (doc["seconds"] or {}).items():  # type: ignore[union-attr]
        print(f"| {stage} | {s:.0f} | {peaks.get(stage, float('nan')):.0f} |")
    peak = doc["peak_rss_mib_all"]
    print(f"{shape[0]} x {shape[1]} cells; whole run: {wall:.0f} s, peak {peak:.0f} MiB")
    out = args.output or Path(tempfile.gettempdir()) / "trailblazer_bench_site_large.json"
    out.write_text(json.dumps(doc, indent=1, default=str))
    print(f"results in {out}")


if __name__ == "__main__":
    main()
