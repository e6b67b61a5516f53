"""Throughput of the world simulator (worlds/s) against a single-process baseline.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--quick] [--workers 2]``.
The baseline is the same generator in this process (one worker); the table
also shows the share of time of the main stages, measured on a sample.
"""

from __future__ import annotations

import argparse
import time


def _stage_times(n: int, size: int) -> dict[str, float]:
    import numpy as np

    from trailblazer.planning.search import shortest_path
    from trailblazer.sim.hydrology import water_bodies
    from trailblazer.sim.terrain import fractal_noise, terrain_height
    from trailblazer.sim.world import SimConfig, generate_instance

    rng = np.random.default_rng(0)
    out: dict[str, float] = {}
    t = time.perf_counter()
    for _ in range(n):
        fractal_noise((size, size), rng)
    out["one noise field"] = (time.perf_counter() - t) / n
    z = terrain_height((size, size), 4.0, rng)
    t = time.perf_counter()
    for _ in range(n):
        water_bodies(z, 4.0, rng=rng)
    out["hydrology"] = (time.perf_counter() - t) / n
    cost = rng.uniform(1, 10, (size, size))
    t = time.perf_counter()
    for _ in range(n):
        shortest_path(cost, (0, 0), (size - 1, size - 1), cell_size=4.0)
    out["one exact path"] = (time.perf_counter() - t) / n
    cfg = SimConfig(size=size)
    t = time.perf_counter()
    for i in range(n):
        generate_instance(0, index=i, config=cfg)
    out["whole instance"] = (time.perf_counter() - t) / n
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer worlds")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--count", type=int, default=0, help="worlds per run (default 400/100)")
    args = ap.parse_args()

    from trailblazer.sim.world import SimConfig, generate_instances

    n = args.count or (100 if args.quick else 400)
    cfg = SimConfig(size=args.size)
    generate_instances(4, seed=99, config=cfg)  # compile numba kernels, warm caches
    t = time.perf_counter()
    generate_instances(n, seed=0, config=cfg, workers=1)
    t1 = time.perf_counter() - t
    t = time.perf_counter()
    generate_instances(
        n, seed=0, config=cfg, workers=args.workers, chunk=max(1, n // (4 * args.workers))
    )
    tw = time.perf_counter() - t
    print(f"Simulator throughput, {args.size} x {args.size} worlds with one expert each")
    print(f"{'run':<28}{'worlds':>8}{'seconds':>10}{'worlds/s':>10}{'ratio':>8}")
    print(f"{'1 process (baseline)':<28}{n:>8}{t1:>10.2f}{n / t1:>10.1f}{1.0:>8.2f}")
    print(f"{f'{args.workers} workers':<28}{n:>8}{tw:>10.2f}{n / tw:>10.1f}{t1 / tw:>8.2f}")
    print(f"projected time for 4,000 worlds with {args.workers} workers: {4000 * tw / n:.1f} s")
    print()
    st = _stage_times(10 if args.quick else 30, args.size)
    whole = st["whole instance"]
    print(f"{'stage (1 process)':<28}{'ms':>10}{'share of instance':>20}")
    for k, v in st.items():
        print(f"{k:<28}{v * 1e3:>10.2f}{v / whole:>20.2f}")


if __name__ == "__main__":
    main()
