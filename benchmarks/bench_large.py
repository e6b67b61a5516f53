"""Planning on large costmaps from a file: the exact planner's memory and speed, the hierarchical
planner's speed and cost excess (issue 19).

Run: ``.venv/bin/python benchmarks/bench_large.py [--quick] [--out DIR]``

* Costmaps are generated at run time (nothing large is committed): smooth random costs in
  [1, 10] (Gaussian-filtered noise, the costs of ``bench_planner.py``), made strip by strip
  so that generation never holds the map, written as a tiled float32 COG (deflate) into
  ``--out`` (default: ``$TMPDIR/trailblazer_bench_large``; 1.2 GB at 16384², 4.9 GB at
  32768²), and kept there for the next run.
* **Exact from a COG, corner to corner**: ``plan_route_file(planner="exact")`` in a child
  process (peak RSS: that process's ``VmHWM``), cells settled per second; and the same search
  with its arrays row-major (the layout before tiles, ``--child row-major``): the tiles'
  speed-up.
* **Hierarchical, same leg**: time, peak RSS, cost excess over the exact cost; the speed-up is
  the ratio of the two times in this run.
* **Cost excess on random long legs** (both planners on the same map and legs, legs at least
  half the map's diagonal): median and maximum excess.
* **10⁹ cells** (without ``--quick``): the hierarchical planner alone on a 32768² COG.

Sizes: ``--quick`` 4096² (both), 2048² legs; full: 16384² (both), 8192² × 100 legs and
32768² (hierarchical). Results are appended to ``DIR/bench_large.json`` as they finish, and a
finished case is not run again (delete the file to rerun); times are wall-clock seconds on a
possibly shared machine: compare ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from rasterio import shutil as rio_shutil
from rasterio.windows import Window
from scipy import ndimage

from _memory import vm_hwm_mib
from trailblazer.grid import GridSpec
from trailblazer.warp import to_rasterio_crs

#: Gaussian sigma of the cost noise (cells) and the halo a strip needs for it.
SIGMA = 4.0
HALO = 24
STRIP = 1024


def _strip_noise(n: int, r0: int, r1: int, seed: int) -> np.ndarray:
    """Rows ``r0:r1`` of the ``n × n`` smooth noise field, identical whatever the strip size."""
    a, b = max(r0 - HALO, 0), min(r1 + HALO, n)
    rows = [np.random.default_rng([seed, r]).random(n, dtype=np.float32) for r in range(a, b)]
    smooth = ndimage.gaussian_filter(np.stack(rows), SIGMA, mode="nearest")
    out: np.ndarray = smooth[r0 - a : r0 - a + (r1 - r0)]
    return out


def make_costmap(n: int, path: Path, seed: int = 0) -> Path:
    """A ``n × n`` costmap COG of smooth costs in [1, 10] at 1 m, written strip by strip."""
    if path.exists():
        return path
    grid = GridSpec.from_bounds(
        (500000.0, 5000000.0, 500000.0 + n, 5000000.0 + n), 1.0, "EPSG:32632"
    )
    lo, hi = 0.5 - 0.05, 0.5 + 0.05  # the filtered noise's practical range (clipped)
    tiled = path.with_suffix(".tiled.tif")
    profile = {
        "driver": "GTiff",
        "width": n,
        "height": n,
        "count": 1,
        "dtype": "float32",
        "crs": to_rasterio_crs(grid.crs),
        "transform": grid.transform,
        "tiled": True,
        "blockxsize": 256,
        "blockysize": 256,
        "compress": "deflate",
        "predictor": 3,
        "BIGTIFF": "YES",
    }
    with rasterio.open(tiled, "w", **profile) as dst:
        dst.set_band_description(1, "cost")
        for r0 in range(0, n, STRIP):
            r1 = min(r0 + STRIP, n)
            z = np.clip((_strip_noise(n, r0, r1, seed) - lo) / (hi - lo), 0.0, 1.0)
            dst.write((1.0 + 9.0 * z).astype(np.float32), 1, window=Window(0, r0, n, r1 - r0))
    with rasterio.open(tiled) as src:
        rio_shutil.copy(
            src,
            path,
            driver="COG",
            compress="DEFLATE",
            blocksize=256,
            overview_resampling="average",
            BIGTIFF="YES",
        )
    tiled.unlink()
    return path


def _corner_leg(n: int) -> np.ndarray:
    """World coordinates of the cells (1, 1) and (n - 2, n - 2) of the benchmark grid."""
    return np.array([[500001.5, 5000000.0 + n - 1.5], [500000.0 + n - 1.5, 5000001.5]])


def random_legs(n: int, k: int, seed: int = 1) -> list[np.ndarray]:
    """``k`` legs with ends at least half the diagonal apart, world coordinates."""
    rng = np.random.default_rng(seed)
    legs: list[np.ndarray] = []
    while len(legs) < k:
        a, b = rng.integers(0, n, (2, 2))
        if np.hypot(*(a - b)) >= 0.5 * n * np.sqrt(2):
            xy = [[500000.5 + c, 5000000.0 + n - 0.5 - r] for r, c in (a, b)]
            legs.append(np.array(xy))
    return legs


# ----------------------------------------------------------------------------- child process
def child(args: argparse.Namespace) -> None:
    """Plan legs on one costmap with one planner; print a JSON line per leg, then the RSS."""
    from trailblazer.planning.route_file import plan_route_file

    legs = json.loads(Path(args.legs).read_text())
    for xy in legs:
        t = time.perf_counter()
        if args.child == "row-major":
            route = _exact_row_major(args.costmap, np.array(xy))
        else:
            route = plan_route_file(args.costmap, np.array(xy), planner=args.child).route
        dt = time.perf_counter() - t
        settled = sum(leg.expanded for leg in route.legs)
        print(json.dumps({"cost": route.cost, "time": dt, "settled": settled}), flush=True)
    print(json.dumps({"peak_rss": peak_rss()}), flush=True)


def _exact_row_major(costmap: str, xy: np.ndarray) -> Any:
    """The exact planner of ``plan_route_file(planner="exact")`` with its arrays row-major (the
    layout before tiles): the baseline of the tiles' speed-up."""
    from trailblazer.planning.costmap_file import CostmapFile
    from trailblazer.planning.layout import Layout
    from trailblazer.planning.route import route_on_padded

    cm = CostmapFile.open(costmap)
    costp, layout = cm.read_padded(Layout.row_major(cm.shape))
    return route_on_padded(costp, layout, cm.grid, xy, None, None, 8, "auto", None)


def peak_rss() -> int:
    """This process's peak resident memory, bytes (``VmHWM``: unlike ``getrusage``'s maxrss
    after a fork and exec, it does not include the parent's)."""
    return int(vm_hwm_mib() * 2**20)


def run_child(costmap: Path, planner: str, legs: list[np.ndarray]) -> dict[str, Any]:
    """Run :func:`child` in a fresh process; its legs and peak RSS."""
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump([leg.tolist() for leg in legs], f)
    # warm numba's cache on a tiny map first, so compile time is not counted
    cmd = [
        sys.executable,
        __file__,
        "--child",
        planner,
        "--costmap",
        str(costmap),
        "--legs",
        f.name,
    ]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    os.unlink(f.name)
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return {"legs": rows[:-1], "peak_rss": rows[-1]["peak_rss"]}


# ----------------------------------------------------------------------------- cases
def _done(results: dict[str, Any], key: str) -> bool:
    if key in results:
        print(f"{key}: done earlier ({json.dumps(results[key])[:120]}...)")
        return True
    return False


def corner_case(n: int, folder: Path, results: dict[str, Any], save: Any) -> None:
    """Exact and hierarchical corner to corner on ``n²``."""
    key = f"corner_{n}"
    if _done(results, key):
        return
    cm = make_costmap(n, folder / f"cost_{n}.tif")
    leg = [_corner_leg(n)]
    ex = run_child(cm, "exact", leg)
    rm = run_child(cm, "row-major", leg)
    hi = run_child(cm, "hierarchical", leg)
    e, h, b = ex["legs"][0], hi["legs"][0], rm["legs"][0]
    assert b["cost"] == e["cost"], "tiles and row-major must give the same path"
    results[key] = {
        "cells": n * n,
        "exact_time_s": e["time"],
        "exact_rss_gb": ex["peak_rss"] / 1e9,
        "exact_settled_per_s": e["settled"] / e["time"],
        "row_major_time_s": b["time"],
        "tiles_speedup": b["time"] / e["time"],
        "hier_time_s": h["time"],
        "hier_rss_gb": hi["peak_rss"] / 1e9,
        "speedup": e["time"] / h["time"],
        "excess": h["cost"] / e["cost"] - 1,
    }
    save()


def legs_case(n: int, k: int, folder: Path, results: dict[str, Any], save: Any) -> None:
    """Cost excess of the hierarchical planner on ``k`` random long legs of ``n²``."""
    key = f"legs_{n}x{k}"
    if _done(results, key):
        return
    cm = make_costmap(n, folder / f"cost_{n}.tif")
    legs = random_legs(n, k)
    ex = run_child(cm, "exact", legs)
    hi = run_child(cm, "hierarchical", legs)
    excess = np.array(
        [h["cost"] / e["cost"] - 1 for e, h in zip(ex["legs"], hi["legs"], strict=True)]
    )
    te = sum(e["time"] for e in ex["legs"])
    th = sum(h["time"] for h in hi["legs"])
    results[key] = {
        "legs": k,
        "excess_median": float(np.median(excess)),
        "excess_max": float(excess.max()),
        "exact_optimal_share": float(np.mean(excess <= 1e-9)),
        "exact_time_s": te,
        "hier_time_s": th,
        "speedup": te / th,
    }
    save()


def giant_case(n: int, folder: Path, results: dict[str, Any], save: Any) -> None:
    """The hierarchical planner alone, corner to corner on ``n²`` (exact cannot fit)."""
    key = f"hier_{n}"
    if _done(results, key):
        return
    t = time.perf_counter()
    cm = make_costmap(n, folder / f"cost_{n}.tif")
    gen = time.perf_counter() - t
    hi = run_child(cm, "hierarchical", [_corner_leg(n)])
    h = hi["legs"][0]
    results[key] = {
        "cells": n * n,
        "generate_s": gen,
        "hier_time_s": h["time"],
        "hier_rss_gb": hi["peak_rss"] / 1e9,
        "cost": h["cost"],
    }
    save()


def report(results: dict[str, Any]) -> None:
    for key, r in results.items():
        print(
            key,
            " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()),
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--child", default=None)
    ap.add_argument("--costmap", default=None)
    ap.add_argument("--legs", default=None)
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    folder = args.out or Path(tempfile.gettempdir()) / "trailblazer_bench_large"
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "bench_large.json"
    results: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}

    def save() -> None:
        out.write_text(json.dumps(results, indent=1))
        report({k: v for k, v in results.items() if k == list(results)[-1]})

    make_costmap(256, folder / "warm.tif")
    run_child(folder / "warm.tif", "exact", [_corner_leg(256)])  # compile numba's cache
    run_child(folder / "warm.tif", "hierarchical", [_corner_leg(256)])
    if args.quick:
        corner_case(4096, folder, results, save)
        legs_case(2048, 20, folder, results, save)
    else:
        corner_case(16384, folder, results, save)
        legs_case(8192, 100, folder, results, save)
        giant_case(32768, folder, results, save)
    print(f"\nresults in {out}")
    report(results)


if __name__ == "__main__":
    main()
