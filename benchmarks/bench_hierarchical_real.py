"""The hierarchical planner's cost excess over the exact planner on a real costmap.

Run: ``.venv/bin/python benchmarks/bench_hierarchical_real.py [--quick] [--legs N]
[--resolution M]`` (about 30 s; ``--quick``: 20 legs)

``bench_large.py`` measures the excess on random costmaps, where cheap ground is spread
evenly. A real costmap is not like that: its cheapest ground is a network of thin tracks and
roads, one or two cells wide, which the coarse grid's block means wash out. This builds the
demo's real inputs (SRTM + OpenStreetMap of North Bayreuth) at ``--resolution`` metres
(default 10: 715 x 811 cells), predicts the costmap with the default model, and plans
``--legs`` random legs (seeded) with both planners from the same file. It prints the median,
90th percentile and maximum excess of the hierarchical cost over the exact one; with
``--out DIR`` the files and ``hierarchical_real.json`` are kept there (else in a temporary
folder, removed at the end).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from trailblazer.cli.main import main as cli
from trailblazer.io.geotiff import read_raster
from trailblazer.planning.route_file import plan_route_file
from trailblazer.site.defaults import demo_inputs


def build_costmap(folder: Path, resolution: float) -> Path:
    """The demo site's stack and default-model costmap at ``resolution`` metres."""
    files = demo_inputs()
    stack, costmap = folder / "stack.tif", folder / "costmap.tif"
    argv = ["-q", "features", "--dem", str(files["dem"]), "--osm", str(files["osm"])]
    if cli([*argv, "--resolution", str(resolution), "-o", str(stack)]) != 0:
        sys.exit("features failed")
    if cli(["-q", "costmap", "-f", str(stack), "-o", str(costmap)]) != 0:
        sys.exit("costmap failed")
    return costmap


def random_legs(costmap: Path, n: int, seed: int) -> list[np.ndarray]:
    """``n`` legs between random passable cell centres at least a third of the map apart."""
    r = read_raster(costmap)
    cost = r.band("cost")
    rows, cols = np.nonzero(np.isfinite(cost))
    rng = np.random.default_rng(seed)
    span = min(cost.shape) / 3
    legs: list[np.ndarray] = []
    while len(legs) < n:
        i, j = rng.integers(0, rows.size, 2)
        if np.hypot(rows[i] - rows[j], cols[i] - cols[j]) < span:
            continue
        x, y = r.grid.xy(np.array([rows[i], rows[j]]), np.array([cols[i], cols[j]]))
        legs.append(np.column_stack([x, y]))
    return legs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 legs")
    ap.add_argument("--legs", type=int, default=100)
    ap.add_argument("--resolution", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="folder to keep the files in")
    args = ap.parse_args()
    if args.quick:
        args.legs = min(args.legs, 20)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        run(args, args.out)
        return
    with tempfile.TemporaryDirectory(prefix="bench_hier_real_") as tmp:
        run(args, Path(tmp))


def run(args: argparse.Namespace, folder: Path) -> None:
    """Build the costmap in ``folder``, plan the legs, print and write the figures."""
    costmap = build_costmap(folder, args.resolution)
    excess, t_exact, t_hier = [], 0.0, 0.0
    for leg in random_legs(costmap, args.legs, args.seed):
        t0 = time.perf_counter()
        exact = plan_route_file(costmap, leg, planner="exact").route.cost
        t1 = time.perf_counter()
        hier = plan_route_file(costmap, leg, planner="hierarchical").route.cost
        t2 = time.perf_counter()
        t_exact, t_hier = t_exact + t1 - t0, t_hier + t2 - t1
        excess.append(100.0 * (hier - exact) / exact)
    e = np.asarray(excess)
    res = {
        "resolution_m": args.resolution,
        "shape": list(read_raster(costmap).shape),
        "legs": int(e.size),
        "excess_percent": {
            "median": float(np.median(e)),
            "p90": float(np.percentile(e, 90)),
            "max": float(e.max()),
            "share_over_1": float(np.mean(e > 1.0)),
        },
        "seconds": {"exact": t_exact, "hierarchical": t_hier},
    }
    (folder / "hierarchical_real.json").write_text(json.dumps(res, indent=2) + "\n")
    x = res["excess_percent"]
    print(
        f"hierarchical vs exact on the demo costmap at {args.resolution:g} m "
        f"({res['shape'][0]} x {res['shape'][1]}), {e.size} random legs: cost excess median "
        f"{x['median']:.2f} %, 90th percentile {x['p90']:.2f} %, max {x['max']:.1f} %; "
        f"{100 * x['share_over_1']:.0f} % of legs over 1 %. Time: exact {t_exact:.1f} s, "
        f"hierarchical {t_hier:.1f} s"
    )


if __name__ == "__main__":
    main()
