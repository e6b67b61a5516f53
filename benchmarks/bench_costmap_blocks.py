"""The costmap computed block by block: peak memory and time against the whole grid (issue 19).

Run: ``.venv/bin/python benchmarks/bench_costmap_blocks.py [--quick] [--size N]
[--cases whole windowed dask1 dask2] [--windowed-only N ...] [--block 1024] [--out DIR]``

* The stack is the shipped demo's (SRTM + OSM at 30 m, 236 × 269 cells, no LiDAR) tiled
  mirror-wise to ``N × N`` cells and relabelled 1 m cells (so the height relief reaches its
  full 241 cells), written at run time into ``--out`` (default
  ``$TMPDIR/trailblazer_bench_costmap``; nothing large is committed). ``--quick``: 2048²;
  default: 4096² for all cases, and ``--windowed-only 8192 10240`` (67 M and 105 M cells)
  block by block alone, to show the memory staying flat as the site grows.
* Cases, each in its own child process (peak RSS = its ``VmHWM``; with Dask, the largest
  sum over it and its worker processes, sampled every 0.25 s): ``whole`` (``read_raster``
  + ``predict_costmap`` + ``write_raster``, what ``trailblazer costmap`` did before),
  ``windowed`` (``predict_costmap_file``, serial), ``dask1`` and ``dask2`` (a local cluster
  of 1 and 2 workers). Every case runs torch on one thread per process (``threads=1``), so
  the outputs must be bitwise equal: each is compared with the first case's, strip by strip.

Times are wall-clock seconds on a possibly shared 2-core machine: compare ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from rasterio.windows import Window as RioWindow

from _child import run_child
from _memory import TreeSampler, vm_hwm_mib
from trailblazer.cli.main import main as cli_main
from trailblazer.site.defaults import demo_inputs

#: The cases, in the order they run.
CASES = ("whole", "windowed", "dask1", "dask2")
#: Name of the base stack (the demo at 30 m) in ``--out``.
BASE = "demo30.tif"


def _mirror(n: int, size: int) -> np.ndarray:
    """Indexes ``0..n-1`` folded into ``0..size-1`` back and forth (continuous tiling)."""
    i = np.arange(n) % (2 * size)
    return np.where(i < size, i, 2 * size - 1 - i)


def make_stack(base: Path, out: Path, n: int, strip: int = 1024) -> Path:
    """The base stack tiled mirror-wise to ``n × n`` cells of 1 m, written strip by strip."""
    with rasterio.open(base) as src:
        data = src.read()
        profile = src.profile
        tags = json.loads(src.tags()["TRAILBLAZER_TAGS"])
        names = src.descriptions
    t = profile["transform"]
    profile.update(
        width=n,
        height=n,
        tiled=True,
        blockxsize=256,
        blockysize=256,
        compress="deflate",
        predictor=3,
        transform=rasterio.Affine(1.0, 0.0, t.c, 0.0, -1.0, t.f),
    )
    cols = _mirror(n, data.shape[2])
    tags["resolution_m"] = "1"
    with rasterio.open(out, "w", **profile) as dst:
        for r in range(0, n, strip):
            rows = _mirror(n, data.shape[1])[r : r + strip]
            dst.write(data[:, rows][:, :, cols], window=RioWindow(0, r, n, len(rows)))
        for i, name in enumerate(names, start=1):
            dst.set_band_description(i, name)
        dst.update_tags(TRAILBLAZER_TAGS=json.dumps(tags))
    return out


def run_case(case: str, stack: Path, out: Path, block: int) -> None:
    """Compute one case's costmap of ``stack`` into ``out`` and print a JSON line."""
    import torch

    from trailblazer.blocks import Engine
    from trailblazer.io.geotiff import read_raster, write_raster
    from trailblazer.models.predict import predict_costmap, predict_costmap_file

    torch.set_num_threads(1)
    sampler = TreeSampler()
    sampler.start()
    t0 = time.perf_counter()
    if case == "whole":
        write_raster(predict_costmap(read_raster(stack)), out, overwrite=True)
    else:
        workers = {"windowed": None, "dask1": 1, "dask2": 2}[case]
        engine = Engine(workers=workers)
        predict_costmap_file(stack, out, block=block, engine=engine, threads=1, overwrite=True)
    seconds = time.perf_counter() - t0
    sampler.stop.set()
    with rasterio.open(out) as ds:
        shape = (ds.height, ds.width)
    result = {
        "case": case,
        "shape": list(shape),
        "cells": shape[0] * shape[1],
        "block": None if case == "whole" else block,
        "seconds": round(seconds, 1),
        "peak_rss_mib": round(vm_hwm_mib(), 0),
        "peak_rss_with_workers_mib": round(max(sampler.peak, vm_hwm_mib()), 0),
    }
    print(json.dumps(result), flush=True)


def _child(case: str, stack: Path, out: Path, block: int) -> dict[str, Any]:
    return run_child([sys.executable, __file__, "--case", case, str(stack), str(out), str(block)])


def compare(a: Path, b: Path, strip: int = 1024) -> dict[str, Any]:
    """Two costmap files strip by strip: bitwise equal, cells that differ, largest difference."""
    worst, differ, kinds = 0.0, 0, 0
    with rasterio.open(a) as da, rasterio.open(b) as db:
        for r in range(0, da.height, strip):
            w = RioWindow(0, r, da.width, min(strip, da.height - r))
            x, y = da.read(1, window=w), db.read(1, window=w)
            if np.array_equal(x, y, equal_nan=True):
                continue
            both = np.isfinite(x) & np.isfinite(y)
            differ += int((x[both] != y[both]).sum())
            kinds += int((np.isinf(x) != np.isinf(y)).sum() + (np.isnan(x) != np.isnan(y)).sum())
            worst = max(worst, float(np.abs(x[both] - y[both].astype(np.float64)).max()))
    return {"bitwise": differ == kinds == 0, "cells_differ": differ + kinds, "max_abs": worst}


def summarise(results: list[dict[str, Any]], outs: dict[str, Path]) -> dict[str, Any]:
    """Outputs compared with the first case's, and the ratios of the cases that ran."""
    by = {r["case"]: r for r in results}
    first = next(iter(outs))
    summary: dict[str, Any] = {
        f"{c}_vs_{first}": compare(outs[first], p) for c, p in outs.items() if c != first
    }
    if "whole" in by and "windowed" in by:
        summary["rss_whole_over_windowed"] = round(
            by["whole"]["peak_rss_mib"] / by["windowed"]["peak_rss_mib"], 2
        )
        summary["time_windowed_over_whole"] = round(
            by["windowed"]["seconds"] / by["whole"]["seconds"], 2
        )
    if "dask1" in by and "dask2" in by:
        summary["speedup_dask2_over_dask1"] = round(
            by["dask1"]["seconds"] / by["dask2"]["seconds"], 2
        )
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--quick", action="store_true", help="2048² only")
    ap.add_argument("--size", type=int, default=None, help="side of the stack of all cases")
    ap.add_argument("--windowed-only", type=int, nargs="*", default=None)
    ap.add_argument("--block", type=int, default=1024)
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    ap.add_argument(
        "--out", type=Path, default=Path(tempfile.gettempdir()) / "trailblazer_bench_costmap"
    )
    ap.add_argument("--case", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        case, stack, out, block = args.case
        run_case(case, Path(stack), Path(out), int(block))
        return
    size = args.size or (2048 if args.quick else 4096)
    only = (
        args.windowed_only
        if args.windowed_only is not None
        else ([] if args.quick else [8192, 10240])
    )
    args.out.mkdir(parents=True, exist_ok=True)
    base = args.out / BASE
    if not base.exists():
        files = demo_inputs()
        argv = ["-q", "features", "--dem", str(files["dem"]), "--osm", str(files["osm"])]
        assert cli_main([*argv, "--resolution", "30", "-o", str(base)]) == 0
    stack = make_stack(base, args.out / f"stack_{size}.tif", size)
    outs = {c: args.out / f"cost_{c}_{size}.tif" for c in args.cases}
    results = [_child(c, stack, p, args.block) for c, p in outs.items()]
    print(json.dumps(summarise(results, outs)), flush=True)
    for p in (stack, *outs.values()):
        p.unlink(missing_ok=True)
    for n in only:
        big = make_stack(base, args.out / f"stack_{n}.tif", n)
        results.append(_child("windowed", big, args.out / f"cost_windowed_{n}.tif", args.block))
        big.unlink()
        (args.out / f"cost_windowed_{n}.tif").unlink()
    (args.out / "bench_costmap_blocks.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
