"""Benchmark: the Stanford Drone leave-one-scene-out costmap benchmark (issue 18).

Runs ``trailblazer bench sdd`` on the shared SDD folder: five folds (one scene held out, the
other four trained on), the straight line, uniform costs, the hand-tuned imagery costmap,
Neural A* (the published SDD setup) and ours, all planned by the same exact planner. Results
go to ``benchmarks/results/sdd.json`` and ``sdd.md``, written after every method of every
fold; an interrupted run resumes where it stopped (run it again).

On the 2-core CPU the whole run takes hours (Neural A*'s U-Net is most of it): run it in the
background, e.g. ``nohup .venv/bin/python benchmarks/bench_sdd.py &``. ``--quick`` runs one
fold (quad, the smallest) with 2 epochs, to check the pipeline in minutes.

Run: ``.venv/bin/python benchmarks/bench_sdd.py [--quick] [--neural-astar-epochs N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main() -> None:
    from trailblazer.resources import find_shared_data
    from trailblazer.training.sdd import SDDBenchConfig, run_sdd_benchmark

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one fold (quad), 2 epochs")
    ap.add_argument("--epochs", type=int, default=30, help="epochs of ours")
    ap.add_argument("--neural-astar-epochs", type=int, default=20, help="published: 20")
    ap.add_argument("-o", "--output", type=Path, default=None)
    args = ap.parse_args()
    root = find_shared_data()
    if root is None or not (root / "sdd").is_dir():
        sys.exit("shared SDD data not found (set TRAILBLAZER_DATA)")
    out = args.output or Path(__file__).parent / "results" / (
        "sdd_quick.json" if args.quick else "sdd.json"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    cfg = SDDBenchConfig(
        epochs=2 if args.quick else args.epochs,
        neural_astar_epochs=2 if args.quick else args.neural_astar_epochs,
        scenes=("quad",) if args.quick else None,
        methods=("straight_line", "uniform", "hand_tuned", "ours", "neural_astar"),
    )
    t0 = time.perf_counter()
    res = run_sdd_benchmark(
        root / "sdd",
        cfg,
        out,
        progress=lambda m: print(f"[{time.perf_counter() - t0:7.0f} s] {m}", flush=True),
    )
    print(res["table"])
    for scene, fold in res["folds"].items():
        for method, t in fold["training"].items():
            if t:
                per = sum(t["epoch_s"]) / len(t["epoch_s"])
                print(f"{scene:8s} {method:13s} {per:6.1f} s/epoch, {t['train_s']:7.0f} s in all")
    print(f"wall time this run: {time.perf_counter() - t0:.0f} s; results: {out}")


if __name__ == "__main__":
    main()
