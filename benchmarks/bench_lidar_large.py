"""Benchmark: the LiDAR path block by block over many tiles (issue 19).

The workload is made at run time from real data and nothing large is committed: the four
BCTS tiles (``../shared/data/lidar/bcts``, 2.8 M points over 0.2 km²) repeated by translation
into a square of ``--side-km`` kilometres (10 km: 10^8 cells at 1 m, 1,920 tiles, 1.3 × 10^9
points). A copy is the tile's bytes with the x/y offsets and bounds of its LAS header
changed, so no point is decoded to make it.

``trailblazer features --lidar ... --block 1024`` then builds the stack in a child process
(serially, or on ``--workers N`` local Dask workers). Reported: wall time, the peak resident
memory of the process tree (sampled every 0.5 s from /proc, workers included), the blocks,
and the whole grid's estimated need (``stack._stack_peak_bytes``) for comparison.

Run: ``.venv/bin/python benchmarks/bench_lidar_large.py [--side-km 10] [--workers N]
[--keep DIR] [-o results.json]``; ``--quick`` is 1 km (10^6 cells, 80 tiles).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _memory import tree_rss_mib

#: Byte offsets in the LAS 1.0–1.4 public header block (the LAS specification, table 3):
#: x/y offsets, then max x, min x, max y, min y, each a little-endian double.
_X_OFFSET, _Y_OFFSET, _MAX_X, _MIN_X, _MAX_Y, _MIN_Y = 155, 163, 179, 187, 195, 203
#: Step between copies of the four tiles, metres (their union is 207 × 1063 m).
STEP_X, STEP_Y = 210.0, 1065.0


def translated_copy(src: Path, dst: Path, dx: float, dy: float) -> None:
    """``src`` moved by (dx, dy) metres: its bytes with the header's offsets and bounds shifted.

    Written by hand: laspy rewrites a LAZ file only by decoding and encoding every point; a
    translation changes six doubles of the header (points are integers scaled and offset).
    """
    shutil.copyfile(src, dst)
    with open(dst, "r+b") as f:
        for pos, d in (
            (_X_OFFSET, dx),
            (_Y_OFFSET, dy),
            (_MAX_X, dx),
            (_MIN_X, dx),
            (_MAX_Y, dy),
            (_MIN_Y, dy),
        ):
            f.seek(pos)
            (v,) = struct.unpack("<d", f.read(8))
            f.seek(pos)
            f.write(struct.pack("<d", v + d))


def make_tiles(folder: Path, side_km: float) -> list[Path]:
    """The BCTS tiles repeated over a square of ``side_km``; checks one copy with laspy."""
    import laspy

    from trailblazer.resources import find_shared_data

    root = find_shared_data()
    if root is None:
        sys.exit("shared data not found (set TRAILBLAZER_DATA)")
    tiles = sorted((root / "lidar" / "bcts").glob("bcts_*.laz"))
    nx = max(1, math.ceil(side_km * 1000 / STEP_X))
    ny = max(1, math.ceil(side_km * 1000 / STEP_Y))
    out = []
    for i in range(nx):
        for j in range(ny):
            for t in tiles:
                dst = folder / f"{t.stem}_{i:03d}_{j:03d}.laz"
                translated_copy(t, dst, i * STEP_X, j * STEP_Y)
                out.append(dst)
    with laspy.open(tiles[0]) as a, laspy.open(out[-len(tiles)]) as b:
        moved = b.read()
        orig = a.read()
        assert abs((moved.x[0] - orig.x[0]) - (nx - 1) * STEP_X) < 1e-6, "translation failed"
        assert abs((moved.y[0] - orig.y[0]) - (ny - 1) * STEP_Y) < 1e-6, "translation failed"
    return out


def run_features(
    tiles: list[Path], output: Path, side_km: float, workers: int
) -> dict[str, object]:
    """``trailblazer features`` on ``tiles`` in a child process: wall time and peak tree RSS."""
    import laspy

    from trailblazer.io.lidar import lidar_info

    with laspy.open(tiles[0]) as r:
        x0, y0 = float(r.header.mins[0]), float(r.header.mins[1])
    bounds = (x0, y0, x0 + side_km * 1000, y0 + side_km * 1000)
    crs = f"EPSG:{lidar_info(tiles[0]).crs.to_epsg()}"  # the tiles' own: no reprojection
    cmd = [
        sys.executable,
        "-m",
        "trailblazer",
        "features",
        *[a for t in tiles for a in ("--lidar", str(t))],
        "--resolution",
        "1",
        "--crs",
        crs,
        "--bounds",
        *(f"{v:.2f}" for v in bounds),
        "--block",
        "1024",
        "-o",
        str(output),
        "--overwrite",
    ]
    if workers:
        cmd += ["--workers", str(workers)]
    t0 = time.perf_counter()
    log = output.parent / "features.log"  # a file, not a pipe nobody reads while it runs
    with open(log, "w") as err_file:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file, text=True)
        peak = 0.0
        while proc.poll() is None:
            peak = max(peak, tree_rss_mib())
            time.sleep(0.5)
    wall = time.perf_counter() - t0
    err = log.read_text()
    if proc.returncode != 0:
        sys.exit(f"trailblazer features failed ({proc.returncode}):\n{err[-3000:]}")
    return {"wall_s": wall, "peak_rss_mib": peak, "bounds": bounds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side-km", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="1 km (10^6 cells)")
    ap.add_argument("--workers", type=int, default=0, help="local Dask workers (0: serial)")
    ap.add_argument("--keep", type=Path, help="make the tiles here and keep them")
    ap.add_argument("-o", "--output", type=Path)
    args = ap.parse_args()
    side = 1.0 if args.quick else args.side_km
    folder = args.keep or Path(tempfile.mkdtemp(prefix="tb-lidar-large-"))
    folder.mkdir(parents=True, exist_ok=True)
    try:
        t0 = time.perf_counter()
        tiles = make_tiles(folder, side)
        made = time.perf_counter() - t0
        res = run_features(tiles, folder / "features.tif", side, args.workers)
        from trailblazer.io.geotiff import read_header
        from trailblazer.stack import _stack_peak_bytes

        grid = read_header(folder / "features.tif").grid
        res.update(
            side_km=side,
            tiles=len(tiles),
            tiles_mb=round(sum(t.stat().st_size for t in tiles) / 1e6, 1),
            tiles_made_s=round(made, 1),
            shape=list(grid.shape),
            cells=grid.shape[0] * grid.shape[1],
            workers=args.workers,
            whole_grid_estimate_mib=round(_stack_peak_bytes(grid) / 2**20),
        )
    finally:
        if args.keep is None:
            shutil.rmtree(folder, ignore_errors=True)
    print(json.dumps(res, indent=1))
    if args.output:
        args.output.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
