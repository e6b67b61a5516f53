"""Benchmark: how close to real SDD tracks any costmap can bring the exact planner (issue 18).

Not a method: an *oracle* that sees the held-out tracks. For each published crop, the costmap
is ``1 + k · (1 − density)``, the density being that of every *other* track of the same video
(:func:`trailblazer.evaluation.sdd_crops.visitation_image` without the crop's own track): a
costmap that knew where the other people of that scene walk, which no model trained on other
scenes can beat on average. It bounds what the learned costmap of ``bench sdd`` can reach
with the same planner and metrics, and shows the trade-off between the tracks that bend and
the nearly straight ones. The straight line and uniform costs are the baselines of the run.

Run: ``.venv/bin/python benchmarks/bench_sdd_ceiling.py [--quick] [-k 0.1 0.3 1 3]``
(``--quick``: the scene quad only). About a minute for all 711 crops.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from trailblazer.evaluation.sdd_crops import SDDCrops
from trailblazer.io.sdd import SDDVideo


def oracle_costmaps(crops: SDDCrops, videos: Sequence[SDDVideo], contrast: float) -> np.ndarray:
    """``1 + contrast · (1 − density of the other tracks of the video)`` of every crop."""
    from trailblazer.evaluation.sdd_crops import track_points, visitation_image

    points = {(v.scene, v.video): track_points(v) for v in videos}
    out = np.empty((len(crops), crops.size, crops.size))
    for i in range(len(crops)):
        pts, ids = points[(str(crops.scene[i]), str(crops.video[i]))]
        other = ids != crops.track_id[i]
        d = visitation_image(pts[other], ids[other], crops.corner[i], crops.side[i], crops.size)
        out[i] = 1.0 + contrast * (1.0 - d)
    return out


def main() -> None:
    from trailblazer.evaluation.sdd import (
        BENDING_CELLS,
        baseline_costmaps,
        evaluate_methods,
        straight_line_offsets,
        summarize_records,
    )
    from trailblazer.evaluation.sdd_crops import sdd_crops
    from trailblazer.io.sdd import read_sdd
    from trailblazer.resources import find_shared_data

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the scene quad only")
    ap.add_argument("-k", "--contrast", type=float, nargs="+", default=[0.1, 0.3, 1.0, 3.0])
    ap.add_argument("-o", "--output", type=Path, default=None)
    args = ap.parse_args()
    root = find_shared_data()
    if root is None or not (root / "sdd").is_dir():
        sys.exit("shared SDD data not found (set TRAILBLAZER_DATA)")
    t0 = time.perf_counter()
    videos = read_sdd(root / "sdd", scenes=["quad"] if args.quick else None)
    crops = sdd_crops(videos)
    base = baseline_costmaps(crops)
    maps: dict[str, np.ndarray | None] = {
        "straight_line": base["straight_line"],
        "uniform": base["uniform"],
    }
    for k in args.contrast:
        maps[f"oracle k={k:g}"] = oracle_costmaps(crops, list(videos), k)
    bending = straight_line_offsets(crops) >= BENDING_CELLS
    summary = summarize_records(evaluate_methods(crops, maps), bending, n_boot=500)
    print(f"{len(crops)} crops, {int(bending.sum())} bend ({time.perf_counter() - t0:.0f} s)")
    print("| costmap | bending: MHD median (m) | all: MHD median (m) | all: simplified (m) |")
    print("|---|---|---|---|")
    for name in maps:
        b, a = summary["bending"][name], summary["all"][name]
        print(
            f"| {name} | {b['mhd_median_m']:.2f} | {a['mhd_median_m']:.2f} "
            f"| {a['mhd_simplified_median_m']:.2f} |"
        )
    out = args.output or Path(__file__).parent / "results" / "sdd_ceiling.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"n_crops": len(crops), "summary": summary}, indent=1))


if __name__ == "__main__":
    main()
