"""Where Trailblazer finds data: files shipped in the package, and the shared real data.

The shared data folder (real public LiDAR, DEMs, imagery, OSM, GPX, the MP
benchmark; see its README) is looked for in ``$TRAILBLAZER_DATA`` and then in
``shared/data`` beside or above the working directory and the source tree.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from trailblazer.errors import ResourceError

__all__ = [
    "available_memory_bytes",
    "check_memory",
    "find_shared_data",
    "format_bytes",
    "package_data",
]


def package_data(*parts: str) -> Path:
    """Path of a file shipped in ``trailblazer/data``."""
    return Path(str(resources.files("trailblazer").joinpath("data", *parts)))


def find_shared_data() -> Path | None:
    """The shared real-data folder, or None when it is not on this machine."""
    env = os.environ.get("TRAILBLAZER_DATA")
    if env:
        p = Path(env)
        return p if p.is_dir() else None
    starts = [Path.cwd(), Path(__file__).resolve()]
    for start in starts:
        for parent in [start, *start.parents]:
            for cand in (parent / "shared" / "data", parent.parent / "shared" / "data"):
                if (cand / "README.md").is_file():
                    return cand
    return None


def format_bytes(n: float) -> str:
    """``n`` bytes in words: ``"12 bytes"``, ``"3.4 GiB"``."""
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"  # pragma: no cover - the loop returns


def available_memory_bytes() -> int | None:
    """Bytes of memory this process may still use, or None when unknown.

    ``MemAvailable`` of ``/proc/meminfo`` (else the physical memory, from
    ``os.sysconf``), capped by the room left under a cgroup memory limit.
    """
    avail: int | None = None
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        avail = None
    if avail is None:
        try:
            avail = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (AttributeError, ValueError, OSError):
            avail = None
    room = _cgroup_room()
    if room is not None:
        avail = room if avail is None else min(avail, room)
    return avail


def _cgroup_room() -> int | None:
    """Bytes left under this process's cgroup memory limit (v2, else v1), None without one."""
    for limit_file, usage_file in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        try:
            limit = Path(limit_file).read_text(encoding="ascii").strip()
            usage = Path(usage_file).read_text(encoding="ascii").strip()
        except OSError:
            continue
        if not (limit.isdigit() and usage.isdigit()) or int(limit) >= 1 << 60:
            return None  # "max", or v1's "unlimited" (a huge number)
        return max(int(limit) - int(usage), 0)
    return None


def check_memory(nbytes: float, what: str, advice: str, *, fraction: float = 0.8) -> None:
    """Refuse up front work that would need more memory than is available.

    Parameters
    ----------
    nbytes : float
        Estimated peak memory of the work, bytes.
    what : str
        What needs it, for the message (e.g. ``"a 200000 × 180000 grid"``).
    advice : str
        What the user can change (e.g. ``"use a coarser --resolution"``).
    fraction : float
        Share of the available memory the work may take.

    Raises
    ------
    ResourceError
        Naming the size needed, the memory available and the advice.

    Examples
    --------
    >>> check_memory(1e3, "a tiny grid", "nothing")
    """
    avail = available_memory_bytes()
    if avail is not None and nbytes > fraction * avail:
        raise ResourceError(
            f"{what} would need about {format_bytes(nbytes)} of memory, but "
            f"{format_bytes(avail)} is available: {advice}"
        )
