"""Benchmark: SegFormer inference on the real Autzen photo (3248 x 4385 RGB, 1 ft/pixel).

For each encoder (random weights: speed does not depend on them) it measures

- the raw network throughput on single 512 x 512 windows (the baseline),
- the whole-image blended sliding-window inference (``segment_raster``), with its
  megapixels per second and the ratio to the raw throughput (the cost of the
  overlap and the blending),
- the peak resident memory of a fresh process doing the whole-image run, next to
  the size the image's score array would take if it were held whole.

Run: ``.venv/bin/python benchmarks/bench_segmentation.py [--quick]`` (``--quick`` uses a
1024 x 1024 crop). Each encoder runs in its own child process so peak RSS is its own.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


def _photo() -> Path:
    from trailblazer.resources import find_shared_data

    root = find_shared_data()
    if root is None:
        sys.exit("shared data not found (set TRAILBLAZER_DATA)")
    return root / "imagery" / "autzen" / "autzen.jpg"


def _run(preset: str, quick: bool, window: int, overlap: int, threads: int, q: mp.Queue) -> None:
    import numpy as np
    import torch

    from trailblazer.grid import Window
    from trailblazer.io.imagery import read_image
    from trailblazer.raster import Raster
    from trailblazer.segmentation import make_segmenter, segment_raster

    torch.set_num_threads(threads)
    img = read_image(_photo())
    if quick:
        h, w = img.shape
        win = Window(h // 2 - 512, w // 2 - 512, 1024, 1024)
        rs, cs = win.slices
        img = Raster(img.data[:, rs, cs].copy(), img.grid.subgrid(win), img.band_names, img.nodata)
    seg = make_segmenter(preset, ("red", "green", "blue"), seed=0)
    x = np.random.default_rng(0).uniform(0, 255, (1, 3, window, window)).astype(np.float32)
    seg.scores(x)  # warm-up
    reps = 3
    t0 = time.perf_counter()
    for _ in range(reps):
        seg.scores(x)
    raw_s = (time.perf_counter() - t0) / reps
    t0 = time.perf_counter()
    sem = segment_raster(seg, img, window=window, overlap=overlap, batch_size=2)
    tiled_s = time.perf_counter() - t0
    counts = np.bincount(sem.data[0].ravel(), minlength=6).tolist()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    q.put(
        {
            "preset": preset,
            "shape": img.shape,
            "raw_mps": window * window / raw_s / 1e6,
            "tiled_s": tiled_s,
            "tiled_mps": img.shape[0] * img.shape[1] / tiled_s / 1e6,
            "rss_mb": rss_mb,
            "counts": counts,
            "params_m": sum(p.numel() for p in seg.model.parameters()) / 1e6,
        }
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1024 x 1024 crop of the photo")
    ap.add_argument("--presets", default="mit-b0,mit-b2")
    ap.add_argument("--window", type=int, default=512)
    ap.add_argument("--overlap", type=int, default=64)
    ap.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    args = ap.parse_args()
    ctx = mp.get_context("spawn")
    rows = []
    for preset in args.presets.split(","):
        q: mp.Queue = ctx.Queue()
        p = ctx.Process(
            target=_run, args=(preset, args.quick, args.window, args.overlap, args.threads, q)
        )
        p.start()
        res = q.get()
        p.join()
        rows.append(res)
    h, w = rows[0]["shape"]
    print(
        f"SegFormer inference on Autzen photo {'crop ' if args.quick else ''}{w} x {h} "
        f"({h * w / 1e6:.1f} MP), window {args.window}, overlap {args.overlap}, "
        f"{args.threads} torch thread(s), random weights"
    )
    print(
        f"{'encoder':<8}{'params M':>9}{'raw MP/s':>10}{'tiled MP/s':>12}{'ratio':>7}"
        f"{'time s':>8}{'peak RSS MB':>13}"
    )
    for r in rows:
        print(
            f"{r['preset']:<8}{r['params_m']:9.1f}{r['raw_mps']:10.3f}{r['tiled_mps']:12.3f}"
            f"{r['tiled_mps'] / r['raw_mps']:7.2f}{r['tiled_s']:8.1f}{r['rss_mb']:13.0f}"
        )
    full_scores_mb = 5 * h * w * 4 / 2**20
    image_mb = 3 * h * w / 2**20
    print(
        f"(image in memory {image_mb:.0f} MB; a whole-image float32 score array would be "
        f"{full_scores_mb:.0f} MB; ratio = tiled / raw single-window throughput)"
    )


if __name__ == "__main__":
    main()
