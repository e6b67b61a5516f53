"""Benchmark of the exact grid planner against scikit-image's MCP_Geometric and pyastar2d.

Run: ``.venv/bin/python benchmarks/bench_planner.py [--quick]``

* Smooth random costs in [1, 10] (Gaussian-filtered noise), start and goal in opposite corners,
  sizes 1024², 4096² and (without ``--quick``, memory permitting) 8192².
* Baselines in the same process, on the same legs: ``skimage.graph.MCP_Geometric`` (same edge
  cost: length × mean of the two cells) and ``pyastar2d`` (C++; its edge cost is the target
  cell's weight, so its path differs — a speed anchor only; skipped with a message when absent).
* Incremental replanning: a 100 × 100 observation on the path of a 4096² map, ``GlobalCostmap``
  (observe + plan) against a full A* replan.
* End to end: a cold ``trailblazer plan`` process on a 4096² GeoTIFF with three waypoints
  against MCP_Geometric's search alone on the same two legs.

Times are wall-clock seconds on a possibly shared machine: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import itertools
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import ParamSpec, TypedDict, TypeVar

import numpy as np
from scipy import ndimage

from trailblazer.grid import GridSpec
from trailblazer.io.geotiff import write_raster
from trailblazer.planning.incremental import GlobalCostmap
from trailblazer.planning.search import shortest_path
from trailblazer.raster import Raster

try:  # benchmark-only dependency
    import pyastar2d
except ImportError:  # pragma: no cover - depends on the environment
    pyastar2d = None


def smooth_costs(n: int, seed: int = 0) -> np.ndarray:
    """``(n, n)`` float64 costs in [1, 10], spatially correlated."""
    rng = np.random.default_rng(seed)
    c = ndimage.gaussian_filter(rng.random((n, n), dtype=np.float32), 4).astype(np.float64)
    c -= c.min()
    c *= 9.0 / c.max()
    c += 1.0
    out: np.ndarray = c
    return out


def mem_available_gb() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return 0.0


P = ParamSpec("P")
R = TypeVar("R")


def timed(fn: Callable[P, R], *a: P.args, **k: P.kwargs) -> tuple[float, R]:
    """Wall-clock seconds of ``fn(*a, **k)`` and its result."""
    t = time.perf_counter()
    out = fn(*a, **k)
    return time.perf_counter() - t, out


def mcp_cost(cost: np.ndarray, s: tuple[int, int], g: tuple[int, int]) -> float:
    from skimage.graph import MCP_Geometric

    m = MCP_Geometric(cost)
    cum, _ = m.find_costs([s], [g])
    return float(cum[g])


class SizeRow(TypedDict):
    """One map size of :func:`bench_sizes`: seconds and cells settled of each planner."""

    n: int
    cells: int
    astar: float
    astar_settled: int
    dijkstra: float
    dijkstra_settled: int
    mcp: float
    pyastar2d: float


def bench_sizes(sizes: list[int]) -> list[SizeRow]:
    rows: list[SizeRow] = []
    for n in sizes:
        cost = smooth_costs(n)
        s, g = (0, 0), (n - 1, n - 1)
        cells = n * n
        t_a, pa = timed(shortest_path, cost, s, g, method="astar")
        t_d, pd = timed(shortest_path, cost, s, g, method="dijkstra")
        t_m, cm = timed(mcp_cost, cost, s, g)
        assert abs(pa.cost - cm) <= 1e-9 * cm and abs(pd.cost - cm) <= 1e-9 * cm
        t_p = float("nan")
        if pyastar2d is not None:
            w32 = cost.astype(np.float32)
            t_p, _ = timed(pyastar2d.astar_path, w32, s, g, allow_diagonal=True)
            del w32
        rows.append(
            {
                "n": n,
                "cells": cells,
                "astar": t_a,
                "astar_settled": pa.expanded,
                "dijkstra": t_d,
                "dijkstra_settled": pd.expanded,
                "mcp": t_m,
                "pyastar2d": t_p,
            }
        )
        del cost
    return rows


def bench_incremental(n: int) -> dict[str, float]:
    cost = smooth_costs(n, seed=1)
    grid = GridSpec.from_bounds((0, 0, n, n), 1.0, "EPSG:32633")
    cm = Raster(cost, grid, ("cost",))
    gx, gy = grid.xy(n - 1, n - 1)
    sx, sy = grid.xy(0, 0)
    t_init, gm = timed(GlobalCostmap, cm, (float(gx), float(gy)))
    t_first, p0 = timed(gm.plan, (float(sx), float(sy)))
    # a 100 x 100 observation centred on the current path: costs x5 (an impassable riverbed
    # would be the same work); the replanned path must detour or pay
    mid = p0.cells[len(p0.cells) // 2]
    r0, c0 = int(mid[0]) - 50, int(mid[1]) - 50
    sub = grid.subgrid(grid.window((c0, n - r0 - 100, c0 + 100, n - r0)))
    obs = Raster(cost[r0 : r0 + 100, c0 : c0 + 100] * 5.0, sub, ("cost",))
    t0 = time.perf_counter()
    gm.observe(obs, rule="replace")
    t_obs = time.perf_counter() - t0
    t_inc, p1 = timed(gm.plan, (float(sx), float(sy)))
    expanded_inc = gm.last_expanded
    t_full, pf = timed(shortest_path, np.array(gm.costs), (0, 0), (n - 1, n - 1), method="auto")
    assert abs(p1.cost - pf.cost) <= 1e-9 * pf.cost, (p1.cost, pf.cost)
    # an obstacle lowering: the observation cleared (costs back down) exercises the repair
    t0 = time.perf_counter()
    gm.observe(Raster(cost[r0 : r0 + 100, c0 : c0 + 100] * 0.5, sub, ("cost",)), rule="replace")
    t_obs2 = time.perf_counter() - t0
    t_inc2, p2 = timed(gm.plan, (float(sx), float(sy)))
    t_full2, pf2 = timed(shortest_path, np.array(gm.costs), (0, 0), (n - 1, n - 1), method="auto")
    assert abs(p2.cost - pf2.cost) <= 1e-9 * pf2.cost
    return {
        "n": n,
        "init": t_init,
        "first": t_first,
        "obs_up": t_obs,
        "plan_up": t_inc,
        "full_up": t_full,
        "exp_up": expanded_inc,
        "settled_full": pf.expanded,
        "obs_down": t_obs2,
        "plan_down": t_inc2,
        "full_down": t_full2,
        "relaxed_down": gm.last_relaxed,
    }


def _plan_cli(cmd: list[str], costmap: Path, waypoints: Path, out: Path) -> None:
    """Run ``trailblazer -q plan`` (quiet) on a costmap and a waypoint CSV."""
    args = ["-q", "plan", "--costmap", str(costmap), "--waypoints", str(waypoints), "-o", str(out)]
    subprocess.run([*cmd, *args], check=True)


def bench_cli(n: int) -> dict[str, float]:
    cost = smooth_costs(n, seed=2)
    grid = GridSpec.from_bounds((500000, 4000000, 500000 + n, 4000000 + n), 1.0, "EPSG:32632")
    exe = str(Path(sys.executable).with_name("trailblazer"))
    cmd = [exe] if Path(exe).exists() else [sys.executable, "-m", "trailblazer"]
    with tempfile.TemporaryDirectory() as d:
        tif = Path(d) / "cost.tif"
        write_raster(Raster(cost.astype(np.float32), grid, ("cost",)), tif)
        wp_cells = [(0, 0), (n - 1, n // 2), (0, n - 1)]
        x, y = grid.xy([c[0] for c in wp_cells], [c[1] for c in wp_cells])
        wp = Path(d) / "wp.csv"
        wp.write_text("x,y\n" + "".join(f"{a},{b}\n" for a, b in zip(x, y, strict=True)))
        # warm the numba on-disk cache on a tiny map, so the timed run is a cold process that
        # loads compiled code (as any run after installation does)
        small = Path(d) / "small.tif"
        g2 = GridSpec.from_bounds((500000, 4000000, 500064, 4000064), 1.0, "EPSG:32632")
        write_raster(Raster(np.ones((64, 64), np.float32), g2, ("cost",)), small)
        wp2 = Path(d) / "wp2.csv"
        wp2.write_text("x,y\n500000.5,4000063.5\n500063.5,4000000.5\n")
        _plan_cli(cmd, small, wp2, Path(d) / "small.geojson")
        t0 = time.perf_counter()
        _plan_cli(cmd, tif, wp, Path(d) / "route.geojson")
        t_cli = time.perf_counter() - t0
    c32 = cost.astype(np.float32).astype(np.float64)  # the costs the CLI reads
    t0 = time.perf_counter()
    for a, b in itertools.pairwise(wp_cells):
        mcp_cost(c32, a, b)
    t_mcp = time.perf_counter() - t0
    return {"n": n, "cli": t_cli, "mcp_legs": t_mcp}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip 8192²")
    ap.add_argument(
        "--part",
        choices=["all", "sizes", "incremental", "cli"],
        default="all",
        help="run one part only",
    )
    args = ap.parse_args()
    sizes = [1024, 4096]
    if not args.quick:
        avail = mem_available_gb()
        if avail >= 8.0:
            sizes.append(8192)
        else:
            print(f"skipping 8192²: {avail:.1f} GB available, needs ~6 GB")
    if pyastar2d is None:
        print(
            "pyastar2d not installed: its column is skipped (pip install pyastar2d; benchmark-only)"
        )
    # compile (or load from the numba cache) before timing
    shortest_path(np.ones((8, 8)), (0, 0), (7, 7))
    shortest_path(np.ones((8, 8)), (0, 0), (7, 7), method="dijkstra")

    if args.part in ("all", "sizes"):
        run_sizes(sizes)
    if args.part in ("all", "incremental"):
        run_incremental()
    if args.part in ("all", "cli"):
        run_cli()


def run_sizes(sizes: list[int]) -> None:
    print(f"\nExact planning, smooth random costs, corner to corner (pid {os.getpid()})")
    hdr = (
        f"{'size':>6} {'A* s':>7} {'A* Mcell/s':>11} {'Dij s':>7} {'Dij Mcell/s':>11} "
        f"{'MCP s':>7} {'pyastar2d s':>11} {'MCP/A*':>7} {'pyastar/A*':>10} {'MCP/Dij':>8} "
        f"{'pyastar/Dij':>11}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in bench_sizes(sizes):
        n, a, d, m, p = r["n"], r["astar"], r["dijkstra"], r["mcp"], r["pyastar2d"]
        print(
            f"{n:>5}² {a:7.2f} {r['astar_settled'] / a / 1e6:11.2f} {d:7.2f} "
            f"{r['dijkstra_settled'] / d / 1e6:11.2f} {m:7.2f} {p:11.2f} "
            f"{m / a:7.2f} {p / a:10.2f} {m / d:8.2f} {p / d:11.2f}"
        )
    print(
        "Mcell/s = cells settled per second (both settle ~all cells on these maps). A*: binary"
        " heap; Dijkstra: bucket queue (the CLI's --method auto)."
    )


def run_incremental() -> None:
    r = bench_incremental(4096)
    print("\nIncremental replanning, 4096², 100 × 100 observation on the path")
    print(
        f"  GlobalCostmap setup (cost-to-go from the goal): {r['init']:.2f} s; "
        f"first plan {r['first'] * 1e3:.1f} ms"
    )
    print(
        f"  costs x5 : observe {r['obs_up'] * 1e3:.1f} ms + replan {r['plan_up'] * 1e3:.1f} ms "
        f"({r['exp_up']:.0f} settled) vs full plan {r['full_up']:.2f} s "
        f"({r['settled_full']:.0f} settled): "
        f"{r['full_up'] / (r['obs_up'] + r['plan_up']):.0f}x faster"
    )
    print(
        f"  costs /10: observe {r['obs_down'] * 1e3:.1f} ms ({r['relaxed_down']:.0f} cells "
        f"repaired) + replan {r['plan_down'] * 1e3:.1f} ms vs full plan {r['full_down']:.2f} s: "
        f"{r['full_down'] / (r['obs_down'] + r['plan_down']):.0f}x faster"
    )


def run_cli() -> None:
    c = bench_cli(4096)
    print("\nEnd to end, 4096² GeoTIFF, 3 waypoints")
    print(
        f"  cold `trailblazer plan` process: {c['cli']:.2f} s; MCP_Geometric search alone on "
        f"the same 2 legs: {c['mcp_legs']:.2f} s; ratio CLI/MCP = "
        f"{c['cli'] / c['mcp_legs']:.2f} (goal < 0.33)"
    )


if __name__ == "__main__":
    main()
