"""Peak memory of benchmark processes and of their worker trees, from ``/proc`` (Linux).

Shared by the benchmarks that compare whole-grid and windowed runs (``bench_costmap_blocks.py``,
``bench_features_blocks.py``, ``bench_large.py``).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

__all__ = ["TreeSampler", "tree_rss_mib", "vm_hwm_mib"]


def vm_hwm_mib() -> float:
    """This process's peak resident memory, MiB (``VmHWM``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def tree_rss_mib() -> float:
    """Resident memory of this process and all its descendants now, MiB (from /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(d.name))
        rss[int(d.name)] = int(fields[21]) * os.sysconf("SC_PAGE_SIZE")
    total, todo = 0, [os.getpid()]
    while todo:
        pid = todo.pop()
        total += rss.get(pid, 0)
        todo += children.get(pid, [])
    return total / 2**20


class TreeSampler(threading.Thread):
    """Samples :func:`tree_rss_mib` every ``every`` seconds; ``peak`` is the largest."""

    def __init__(self, every: float = 0.25) -> None:
        super().__init__(daemon=True)
        self.every, self.peak, self.stop = every, 0.0, threading.Event()

    def run(self) -> None:
        while not self.stop.wait(self.every):
            self.peak = max(self.peak, tree_rss_mib())
