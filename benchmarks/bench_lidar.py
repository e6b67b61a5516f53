"""Benchmark: LiDAR points per second, binning alone and LAZ -> grids end to end.

Run: ``.venv/bin/python benchmarks/bench_lidar.py [--quick]``

Rows:

- ``python loop``: the baseline, a per-point Python loop (``grid.rowcol`` per point,
  dict of per-cell sums) on a small sample;
- ``numpy bincount``: ``grid.rowcol`` + mask + two ``np.bincount`` calls (count, sum);
- ``CellAccumulator``: Trailblazer's binning (numba), random and spatially coherent
  (scan-strip ordered, like real LiDAR) point orders;
- ``laspy decode only``: laspy/lazrs decompression, the floor for reading;
- ``read LAZ``: :func:`iter_lidar_points` (decode + reproject + z to metres) on the four
  BCTS tiles;
- ``grid_lidar e2e``: LAZ -> all six feature bands at 1 m.

Ratios are against the Python loop, measured in the same process.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from trailblazer.features.binning import CellAccumulator
from trailblazer.features.lidar import grid_lidar
from trailblazer.grid import GridSpec
from trailblazer.io.lidar import iter_lidar_points, lidar_bounds, lidar_info
from trailblazer.resources import find_shared_data


def _best(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _python_loop(grid: GridSpec, x: np.ndarray, y: np.ndarray, v: np.ndarray) -> dict:
    rows, cols = grid.shape
    sums: dict[tuple[int, int], list[float]] = {}
    for xi, yi, vi in zip(x.tolist(), y.tolist(), v.tolist(), strict=True):
        r, c = grid.rowcol(xi, yi)
        r, c = int(r), int(c)
        if 0 <= r < rows and 0 <= c < cols:
            acc = sums.setdefault((r, c), [0.0, 0.0])
            acc[0] += 1.0
            acc[1] += vi
    return sums


def _bincount(grid: GridSpec, x: np.ndarray, y: np.ndarray, v: np.ndarray) -> None:
    rows, cols = grid.shape
    r, c = grid.rowcol(x, y)
    ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    idx = (r * cols + c)[ok]
    np.bincount(idx, minlength=rows * cols)
    np.bincount(idx, weights=v[ok], minlength=rows * cols)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller inputs, fewer repeats")
    args = ap.parse_args()
    n = 2_000_000 if args.quick else 10_000_000
    n_loop = 20_000 if args.quick else 100_000
    repeat = 2 if args.quick else 3

    rng = np.random.default_rng(0)
    grid = GridSpec.from_bounds((0, 0, 1000, 1000), 1.0, "EPSG:32632")  # 1 M cells
    x = rng.uniform(-10, 1010, n)
    y = rng.uniform(-10, 1010, n)
    z = rng.normal(100, 10, n)
    order = np.lexsort((x, np.floor(y / 20)))  # 20 m scan strips
    xc, yc, zc = x[order], y[order], z[order]

    warm = CellAccumulator(grid, ("z",))
    warm.add(x[:100], y[:100], z=z[:100])  # compile / load the numba cache

    rows: list[tuple[str, int, float]] = []
    t = _best(lambda: _python_loop(grid, x[:n_loop], y[:n_loop], z[:n_loop]), 1)
    rows.append(("python loop (count+sum)", n_loop, t))
    rows.append(("numpy bincount (count+sum)", n, _best(lambda: _bincount(grid, x, y, z), repeat)))

    def acc(xx: np.ndarray, yy: np.ndarray, zz: np.ndarray, minmax: bool) -> None:
        CellAccumulator(grid, ("z",), minmax=minmax).add(xx, yy, z=zz)

    rows.append(("CellAccumulator sum, random", n, _best(lambda: acc(x, y, z, False), repeat)))
    rows.append(
        ("CellAccumulator sum+min+max, random", n, _best(lambda: acc(x, y, z, True), repeat))
    )
    rows.append(("CellAccumulator sum, coherent", n, _best(lambda: acc(xc, yc, zc, False), repeat)))
    rows.append(
        ("CellAccumulator sum+min+max, coherent", n, _best(lambda: acc(xc, yc, zc, True), repeat))
    )

    data = find_shared_data()
    if data is None:
        print("shared data not found: skipping the LAZ end-to-end rows")
    else:
        tiles = sorted((data / "lidar" / "bcts").glob("bcts_*.laz"))
        crs = lidar_info(tiles[0]).crs
        g1 = GridSpec.from_bounds(lidar_bounds(tiles), 1.0, crs)
        total = sum(lidar_info(p).point_count for p in tiles)

        def read() -> None:
            for _ in iter_lidar_points(tiles, g1.crs):
                pass

        def laspy_only() -> None:
            import laspy

            for p in tiles:
                with laspy.open(p) as reader:
                    for _ in reader.chunk_iterator(1_000_000):
                        pass

        rows.append(("laspy decode only (floor)", total, _best(laspy_only, 1 if args.quick else 2)))
        rows.append(("read LAZ (BCTS 4 tiles)", total, _best(read, 1 if args.quick else 2)))
        rows.append(
            (
                "grid_lidar e2e LAZ->6 bands 1 m",
                total,
                _best(
                    lambda: grid_lidar(iter_lidar_points(tiles, g1.crs), g1), 1 if args.quick else 2
                ),
            )
        )

    base = rows[0][1] / rows[0][2]
    print(f"{'case':40s} {'points':>11s} {'seconds':>9s} {'Mpts/s':>9s} {'x loop':>9s}")
    for name, npts, sec in rows:
        rate = npts / sec
        print(f"{name:40s} {npts:11,d} {sec:9.3f} {rate / 1e6:9.2f} {rate / base:9.0f}")


if __name__ == "__main__":
    main()
