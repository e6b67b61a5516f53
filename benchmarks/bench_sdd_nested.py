"""Benchmark: the SDD benchmark with the visitation contrast chosen without the held-out scene.

``bench_sdd.py`` runs every fold at one visitation contrast, chosen once on the gates fold.
This runs the whole choice inside each fold (nested cross-validation), so that the pooled
figure estimates the procedure, choice included, on scenes it never saw:

1. For each held-out scene F, the validation scene V is the one of the other four with the
   most tracks that bend (straight line >= 2 cells from the track).
2. Each candidate (contrast 3 and 8 with CostmapNet's cost bound of 10; contrast 16 with
   the bound at 20, since the visitation term's costs reach ``1 + contrast``) is trained on
   the three scenes that are neither F nor V and scored on V: the median MHD of ours on V's
   tracks that bend. The lowest wins (ties: the smaller contrast).
3. F's fold is trained on the four other scenes at the chosen candidate and tested on F, with
   the straight line, uniform costs and the hand-tuned costmap on the same crops.

Every training writes its JSON under ``benchmarks/results/sdd_nested/`` when it ends, and a
run again resumes from them. The summary (selection, pooled and per-fold tables) goes to
``benchmarks/results/sdd_nested.json`` and ``sdd_nested.md``. On the 2-core CPU: about an
hour with ``--workers 2`` (15 inner and 5 outer trainings of 30 epochs). ``--quick``
runs one held-out scene (quad) with two candidates and 2 epochs, to check the pipeline.

Run: ``.venv/bin/python benchmarks/bench_sdd_nested.py [--quick] [--workers 2] [--held-out S,...]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

#: (label, visitation contrast, cost bound of ours), in the order ties are broken.
CANDIDATES = (("3", 3.0, 10.0), ("8", 8.0, 10.0), ("16m20", 16.0, 20.0))
#: The methods of the outer folds (Neural A*: see bench_sdd.py).
OUTER_METHODS = ("straight_line", "uniform", "hand_tuned", "ours")


def _train(
    root: str, out: str, scene: str, methods: tuple[str, ...], cand: str, epochs: int
) -> str:
    """One ``run_sdd_benchmark`` of ``scene`` held out (a worker process, one thread)."""
    import torch

    from trailblazer.training.sdd import SDDBenchConfig, run_sdd_benchmark

    torch.set_num_threads(1)
    _, contrast, bound = next(c for c in CANDIDATES if c[0] == cand)
    cfg = SDDBenchConfig(
        epochs=epochs,
        scenes=(scene,),
        methods=methods,
        visitation_contrast=contrast,
        ours_max_cost=bound,
    )
    run_sdd_benchmark(root, cfg, out)
    return out


def _without(root: Path, scene: str, where: Path) -> Path:
    """A folder of links to every scene of ``root`` but ``scene`` (and its other files)."""
    d = where / f"data_without_{scene}"
    d.mkdir(parents=True, exist_ok=True)
    for p in root.iterdir():
        link = d / p.name
        if p.name != scene and not link.exists():
            link.symlink_to(p.resolve())
    return d


def _bending_counts(root: Path) -> dict[str, int]:
    """Tracks that bend per scene, by the published crops."""
    import numpy as np

    from trailblazer.evaluation.sdd import BENDING_CELLS, straight_line_offsets
    from trailblazer.training.sdd import SDDBenchConfig, load_sdd_crops

    crops = load_sdd_crops(root, SDDBenchConfig())
    bend = straight_line_offsets(crops) >= BENDING_CELLS
    return {str(s): int(bend[crops.scene == s].sum()) for s in np.unique(crops.scene)}


def _done(path: Path, scene: str, methods: tuple[str, ...]) -> bool:
    if not path.exists():
        return False
    recs = json.loads(path.read_text()).get("folds", {}).get(scene, {}).get("records", {})
    return all(m in recs for m in methods)


def _run_all(jobs: list[tuple[str, str, str, tuple[str, ...], str, int]], workers: int) -> None:
    """Run the jobs whose results are missing, ``workers`` at a time, reporting each end."""
    todo = [j for j in jobs if not _done(Path(j[1]), j[2], j[3])]
    t0 = time.perf_counter()
    print(f"{len(jobs) - len(todo)} of {len(jobs)} trainings resumed from their files", flush=True)
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        for out in pool.map(_train, *zip(*todo, strict=True)) if todo else []:
            print(f"[{time.perf_counter() - t0:7.0f} s] {Path(out).name}", flush=True)


def _inner_score(path: Path, scene: str) -> float:
    fold = json.loads(path.read_text())["summary"]["per_fold"][scene]
    return float(fold["bending"]["ours"]["mhd_median_m"])


def _summary(outer: dict[str, tuple[Path, str]], scores: dict[str, dict[str, float]]) -> Any:
    """Pool the outer folds (each at its chosen candidate) into one summary and table."""
    from trailblazer.training.sdd import SDDBenchConfig, format_sdd_table, summarize_results

    merged: dict[str, Any] = {"folds": {}}
    for scene, (path, _) in outer.items():
        merged["folds"][scene] = json.loads(path.read_text())["folds"][scene]
    summary = summarize_results(merged, OUTER_METHODS, SDDBenchConfig())
    selection = {
        s: {"chosen": cand, "validation_bending_mhd_median_m": scores[s]}
        for s, (_, cand) in outer.items()
    }
    return {"selection": selection, "summary": summary}, format_sdd_table(summary)


def main() -> None:
    from trailblazer.io.atomic import atomic_path
    from trailblazer.resources import find_shared_data

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="quad held out, 2 candidates, 2 epochs")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2, help="trainings at once (one thread each)")
    ap.add_argument("--held-out", default="all", help="held-out scenes, comma list, or all")
    ap.add_argument("-o", "--output", type=Path, default=None, help="results folder")
    args = ap.parse_args()
    shared = find_shared_data()
    if shared is None or not (shared / "sdd").is_dir():
        sys.exit("shared SDD data not found (set TRAILBLAZER_DATA)")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    root = shared / "sdd"
    results = args.output or Path(__file__).parent / "results"
    work = results / ("sdd_nested_quick" if args.quick else "sdd_nested")
    work.mkdir(parents=True, exist_ok=True)
    epochs = 2 if args.quick else args.epochs
    cands = [c[0] for c in CANDIDATES[:2]] if args.quick else [c[0] for c in CANDIDATES]

    counts = _bending_counts(root)
    held = ["quad"] if args.quick else sorted(counts)
    if args.held_out != "all":
        held = [s.strip() for s in args.held_out.split(",") if s.strip()]
        unknown = sorted(set(held) - set(counts))
        if unknown:
            sys.exit(f"--held-out: no scene {unknown} in {root} (scenes: {sorted(counts)})")
    val = {f: max((s for s in counts if s != f), key=lambda s: (counts[s], s)) for f in held}
    inner = {
        (f, c): (str(_without(root, f, work)), str(work / f"inner_{f}_{val[f]}_k{c}.json"))
        for f in held
        for c in cands
    }
    _run_all(
        [(d, o, val[f], ("straight_line", "ours"), c, epochs) for (f, c), (d, o) in inner.items()],
        args.workers,
    )
    scores = {f: {c: _inner_score(Path(inner[f, c][1]), val[f]) for c in cands} for f in held}
    chosen = {f: min(cands, key=lambda c: (scores[f][c], cands.index(c))) for f in held}
    outer = {f: (work / f"outer_{f}_k{chosen[f]}.json", chosen[f]) for f in held}
    _run_all(
        [(str(root), str(p), f, OUTER_METHODS, c, epochs) for f, (p, c) in outer.items()],
        args.workers,
    )
    doc, table = _summary(outer, scores)
    stem = "sdd_nested_quick" if args.quick else "sdd_nested"
    with atomic_path(results / f"{stem}.json", overwrite=True) as tmp:
        tmp.write_text(json.dumps(doc, indent=1))
    with atomic_path(results / f"{stem}.md", overwrite=True) as tmp:
        tmp.write_text(table + "\n")
    for f in held:
        marks = ", ".join(f"{c}: {scores[f][c]:.3f} m" for c in cands)
        print(f"held out {f}: validated on {val[f]} ({marks}) -> {chosen[f]}")
    print(table)


if __name__ == "__main__":
    main()
