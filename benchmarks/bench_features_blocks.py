"""The feature stack built block by block: peak memory and time against the whole grid (issue 19).

Run: ``.venv/bin/python benchmarks/bench_features_blocks.py [--resolution 2] [--block 1024]
[--windowed-only RES ...] [--out DIR] [--segmenter PRESET]``

* The site is the shipped demo (SRTM + OSM, 7 × 5.5 km), made larger at run time by a finer
  ``--resolution``: 2 m is 3550 × 4040 = 14.3 M cells, 1 m 57 M cells (nothing large is
  committed; the stacks are written into ``--out``, default
  ``$TMPDIR/trailblazer_bench_features``).
* Each case runs in a child process; its peak RSS is that process's ``VmHWM``, and
  ``peak_rss_with_workers_mib`` the largest sum, sampled every 0.25 s, over it and its
  descendants (the Dask nanny and worker processes).
* Cases at ``--resolution``: the whole grid (``write_feature_stack`` without a block),
  blocks serially, blocks on a 2-worker local Dask cluster; the three files are compared
  band by band (bitwise, NaN equal to NaN). ``--windowed-only`` adds resolutions built by
  blocks alone (serially), to show the memory staying flat as the grid grows.
* ``--segmenter mit-b0`` (or another SegFormer preset) runs the same three cases on the
  Autzen photo instead (1 ft pixels, 4385 × 3248; its reflectance bands and the land cover
  of a SegFormer of random weights, seed 0, saved into ``--out``): e.g. ``--resolution 0.55``
  is 1.8 pixels a cell. The blocks score the whole grid's windows that meet them, so their
  time over the whole grid's is the cost of scoring the windows on blocks' edges again.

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
from rasterio.windows import Window

from _child import run_child
from _memory import TreeSampler, vm_hwm_mib
from trailblazer.blocks import Engine
from trailblazer.resources import find_shared_data
from trailblazer.site.defaults import demo_inputs
from trailblazer.stack import FeatureInputs, site_grid, write_feature_stack


def _inputs(segmenter: Path | None) -> FeatureInputs:
    """The demo site's inputs, or the Autzen photo with the segmenter saved at ``segmenter``."""
    if segmenter is None:
        files = demo_inputs()
        return FeatureInputs(dem=[files["dem"]], osm=files["osm"])
    data = find_shared_data()
    if data is None:
        raise SystemExit("--segmenter needs the shared data (../shared/data, or TRAILBLAZER_DATA)")
    photo = data / "imagery" / "autzen" / "autzen.jpg"
    return FeatureInputs(image=photo, segmenter=segmenter)


def _save_segmenter(preset: str, out: Path) -> Path:
    from trailblazer.segmentation.files import save_segmenter
    from trailblazer.segmentation.model import make_segmenter

    path = out / f"segmenter_{preset}"
    if not path.exists():
        save_segmenter(make_segmenter(preset, seed=0), path)
    return path


def run_case(
    resolution: float, block: int | None, workers: int | None, out: Path, segmenter: Path | None
) -> None:
    """Build the stack at ``resolution`` into ``out`` and print a JSON line."""
    inputs = _inputs(segmenter)
    grid = site_grid(inputs, resolution, check_memory=False)
    engine = Engine(workers=workers) if workers else Engine()
    sampler = TreeSampler()
    sampler.start()
    t0 = time.perf_counter()
    written = write_feature_stack(inputs, grid, out, block=block, engine=engine, overwrite=True)
    seconds = time.perf_counter() - t0
    sampler.stop.set()
    print(
        json.dumps(
            {
                "resolution_m": resolution,
                "cells": grid.shape[0] * grid.shape[1],
                "shape": list(grid.shape),
                "block": block,
                "workers": workers,
                "blocks": written.blocks,
                "seconds": round(seconds, 1),
                "peak_rss_mib": round(vm_hwm_mib(), 0),
                "peak_rss_with_workers_mib": round(max(sampler.peak, vm_hwm_mib()), 0),
                "file_mib": round(out.stat().st_size / 2**20, 1),
            }
        ),
        flush=True,
    )


def _child(
    resolution: float, block: int | None, workers: int | None, out: Path, segmenter: Path | None
) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--case", str(resolution), str(block or 0), str(workers or 0)]
    seg = "" if segmenter is None else str(segmenter)
    return run_child([*cmd, str(out), seg])


def compare(a: Path, b: Path, strip: int = 512) -> dict[str, Any]:
    """Bands of two stack files compared strip by strip: bitwise equal, else the max diff."""
    with rasterio.open(a) as da, rasterio.open(b) as db:
        names = da.descriptions
        worst = dict.fromkeys(names, 0.0)
        for r in range(0, da.height, strip):
            w = Window(0, r, da.width, min(strip, da.height - r))
            x, y = da.read(window=w), db.read(window=w)
            for i, name in enumerate(names):
                if not np.array_equal(x[i], y[i], equal_nan=True):
                    d = np.abs(x[i].astype(np.float64) - y[i])
                    worst[name] = max(worst[name], float(np.nanmax(d)))
    return {name: ("bitwise" if v == 0 else v) for name, v in worst.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--resolution", type=float, default=2.0)
    ap.add_argument("--block", type=int, default=1024)
    ap.add_argument("--windowed-only", type=float, nargs="*", default=[])
    ap.add_argument(
        "--out", type=Path, default=Path(tempfile.gettempdir()) / "trailblazer_bench_features"
    )
    ap.add_argument("--segmenter", help="a SegFormer preset: the Autzen photo segmented instead")
    ap.add_argument("--case", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        res, block, workers, out, seg = args.case
        segmenter = Path(seg) if seg else None
        run_case(float(res), int(block) or None, int(workers) or None, Path(out), segmenter)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    seg_dir = None if args.segmenter is None else _save_segmenter(args.segmenter, args.out)
    res = args.resolution
    whole = args.out / f"whole_{res:g}m.tif"
    serial = args.out / f"blocks_{res:g}m.tif"
    dask2 = args.out / f"blocks2_{res:g}m.tif"
    results = [
        _child(res, None, None, whole, seg_dir),
        _child(res, args.block, None, serial, seg_dir),
        _child(res, args.block, 2, dask2, seg_dir),
    ]
    print(json.dumps({"whole_vs_blocks": compare(whole, serial)}), flush=True)
    print(json.dumps({"blocks_vs_2_workers": compare(serial, dask2)}), flush=True)
    for r in args.windowed_only:
        path = args.out / f"blocks_{r:g}m.tif"
        results.append(_child(r, args.block, None, path, seg_dir))
        path.unlink()
    (args.out / "bench_features_blocks.json").write_text(json.dumps(results, indent=1))
    for p in (whole, serial, dask2):
        p.unlink(missing_ok=True)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
