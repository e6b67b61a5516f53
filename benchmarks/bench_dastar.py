"""Speed and peak memory of one Neural A* training step: dense oracle vs the sparse planner.

One training step = forward of the differentiable A* in training mode (budget
``int(Tmax * W * W)`` steps) + L1 loss against a target path map + backward to the cost maps.
The dense oracle is the straightforward transcription of the published formulation kept in
tests/dense_astar_oracle.py; ours is :class:`trailblazer.planning.differentiable.
DifferentiableAstar`. Both see the same problems (MP dataset maps, 64 x 64 ones as 2 x 2
mosaics of them, start and goal in opposite corner regions, costs = sigmoid of noise) and
must give identical histories.

Memory: every measurement runs in its own subprocess; it resets the kernel's peak-RSS
counter (``/proc/self/clear_refs`` = 5) just before the step and reads ``VmHWM`` after it,
so the figure is the resident-memory peak of the step above the process baseline (torch's
CPU allocator returns large blocks to the OS, so tensors are seen; tracemalloc would not
see them). Where the dense oracle would need more than ``--max-dense-gb`` it runs on a
smaller batch (chosen from a worst-case estimate: every sample using the whole step budget);
ours then runs on that batch too, so each ratio compares equal batches, and
per-sample figures are printed for the full batch as well.

    .venv/bin/python benchmarks/bench_dastar.py [--quick] [--max-dense-gb 6]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (H = W, batch, Tmax)
FULL = [(32, 100, 0.25), (64, 25, 0.25), (64, 8, 1.0)]
QUICK = [(16, 20, 0.25), (32, 10, 0.25)]
# The dense oracle keeps ~42 bytes per sample, cell and step alive for the backward pass
# (measured); 48 bounds its worst case (every sample using the whole step budget).
DENSE_BYTES_PER_CELL_STEP = 48


def _rss_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def _problems(size: int, batch: int, seed: int):
    """Maps from the MP dataset (all 8 types; 64 x 64 maps are 2 x 2 mosaics of them) with
    start and goal in opposite corner regions, costs = sigmoid of noise (an untrained
    encoder's output); random 25 %-obstacle maps when the shared data is not present."""
    import numpy as np
    import torch

    from trailblazer.resources import find_shared_data

    rng = np.random.default_rng(seed)
    data = find_shared_data()
    files = sorted((data / "mpd").glob("*_moore_c8.npz")) if data else []
    if files:
        tiles = np.concatenate([np.load(f)["arr_0"][:64] for f in files]).astype(np.float32)
        k = size // 32
        free = np.ones((batch, size, size), np.float32)
        if k >= 1:
            for b in range(batch):
                for i in range(k):
                    for j in range(k):
                        free[b, 32 * i : 32 * (i + 1), 32 * j : 32 * (j + 1)] = tiles[
                            rng.integers(len(tiles))
                        ]
        else:
            free = tiles[rng.integers(len(tiles), size=batch), :size, :size].copy()
    else:
        free = (rng.random((batch, size, size)) > 0.25).astype(np.float32)
    q = max(2, size // 4)
    start = np.zeros_like(free)
    goal = np.zeros_like(free)
    for b in range(batch):
        a = np.argwhere(free[b, :q, :q] > 0)
        z = np.argwhere(free[b, -q:, -q:] > 0)
        r0, c0 = a[rng.integers(len(a))] if len(a) else (0, 0)
        r1, c1 = (z[rng.integers(len(z))] + size - q) if len(z) else (size - 1, size - 1)
        start[b, r0, c0] = goal[b, r1, c1] = 1
        free[b, r0, c0] = free[b, r1, c1] = 1
    cost = 1.0 / (1.0 + np.exp(-rng.normal(size=free.shape)))
    target = (rng.random(free.shape) > 0.9).astype(np.float32)
    return tuple(
        torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)[:, None])
        for x in (cost, start, goal, free, target)
    )


def worker(method: str, size: int, batch: int, tmax: float) -> dict:
    """One measured training step in this (fresh) process."""
    import torch

    torch.set_num_threads(1)
    cost, start, goal, free, target = _problems(size, batch, 0)
    if method == "dense":
        spec = importlib.util.spec_from_file_location(
            "oracle", ROOT / "tests" / "dense_astar_oracle.py"
        )
        oracle = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(oracle)

        def step(c):
            return oracle.dense_astar(c, start, goal, free, Tmax=tmax, training=True).histories
    else:
        from trailblazer.planning.differentiable import DifferentiableAstar

        planner = DifferentiableAstar(Tmax=tmax).train()
        # compile / load the numba kernels outside the measurement
        tiny = _problems(8, 2, 1)
        c0 = tiny[0].clone().requires_grad_(True)
        planner(c0, tiny[1], tiny[2], tiny[3]).histories.sum().backward()

        def step(c):
            return planner(c, start, goal, free).histories

    c = cost.clone().requires_grad_(True)
    Path("/proc/self/clear_refs").write_text("5")
    base = _rss_kb("VmRSS")
    t0 = time.perf_counter()
    hist = step(c)
    loss = torch.nn.functional.l1_loss(hist, target)
    loss.backward()
    dt = time.perf_counter() - t0
    peak = _rss_kb("VmHWM")
    return {
        "seconds": dt,
        "peak_mb": max(0, peak - base) / 1024.0,
        "expansions": float(hist.detach().sum()) / batch,
        "grad_abs_sum": float(c.grad.abs().sum()),
        "hist_sum": float(hist.detach().sum()),
    }


def _run(method: str, size: int, batch: int, tmax: float) -> dict:
    cmd = [sys.executable, __file__, "--worker", method, str(size), str(batch), str(tmax)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument(
        "--max-dense-gb",
        type=float,
        default=6.0,
        help="worst-case memory allowed to the dense oracle (batch is reduced)",
    )
    ap.add_argument("--worker", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        m, s, b, t = args.worker
        print(json.dumps(worker(m, int(s), int(b), float(t))))
        return
    configs = QUICK if args.quick else FULL
    print("One training step (forward + backward), 1 thread each, fresh process per row.")
    hdr = (
        f"{'map':>6} {'batch':>5} {'Tmax':>5} {'method':>7} {'time s':>8} {'peak MB':>9} "
        f"{'s/sample':>9} {'MB/sample':>9} {'exp/sample':>10}"
    )
    print(hdr)
    print("-" * len(hdr))
    ratios = []
    for size, batch, tmax in configs:
        budget = max(1, int(tmax * size * size))
        per_sample = DENSE_BYTES_PER_CELL_STEP * size * size * budget
        dbatch = max(1, min(batch, int(args.max_dense_gb * 1e9 // per_sample)))
        dense = _run("dense", size, dbatch, tmax)
        ours_same = _run("sparse", size, dbatch, tmax)
        rows = [("dense", dbatch, dense), ("ours", dbatch, ours_same)]
        if dbatch != batch:
            rows.append(("ours", batch, _run("sparse", size, batch, tmax)))
        for name, b, r in rows:
            print(
                f"{size:>4}^2 {b:>5} {tmax:>5} {name:>7} {r['seconds']:8.3f} "
                f"{r['peak_mb']:9.1f} {r['seconds'] / b:9.4f} {r['peak_mb'] / b:9.2f} "
                f"{r['expansions']:10.1f}"
            )
        if abs(dense["hist_sum"] - ours_same["hist_sum"]) > 0.5:
            raise SystemExit("dense and sparse histories differ")
        sp = dense["seconds"] / ours_same["seconds"]
        mem = dense["peak_mb"] / max(ours_same["peak_mb"], 0.1)
        ratios.append((size, batch, tmax, dbatch, sp, mem))
    print()
    print(
        f"{'map':>6} {'batch':>5} {'Tmax':>5} {'compared at':>11} {'speed-up':>9} "
        f"{'memory ratio':>12}"
    )
    for size, batch, tmax, dbatch, sp, mem in ratios:
        print(
            f"{size:>4}^2 {batch:>5} {tmax:>5} {'batch ' + str(dbatch):>11} {sp:8.1f}x {mem:11.1f}x"
        )


if __name__ == "__main__":
    main()
