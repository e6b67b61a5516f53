"""Where Trailblazer finds data: files shipped in the package, and the shared real data.

The shared data folder (real public LiDAR, DEMs, imagery, OSM, GPX, the MP
benchmark; see its README) is looked for in ``$TRAILBLAZER_DATA`` and then in
``shared/data`` beside or above the working directory and the source tree.
"""

from __future__ import annotations

import contextlib
import os
from importlib import resources
from pathlib import Path

from trailblazer.errors import ResourceError

__all__ = ["available_memory_bytes", "check_memory", "find_shared_data", "package_data"]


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


def available_memory_bytes() -> int:
    """Memory this process can still use, in bytes (``MemAvailable`` on Linux).

    Falls back to the physical memory size where ``/proc/meminfo`` is absent.
    """
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/meminfo").read_text(encoding="ascii").splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))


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
    if nbytes > fraction * avail:
        raise ResourceError(
            f"{what} would need about {_gib(nbytes)} of memory, but {_gib(avail)} is "
            f"available: {advice}"
        )


def _gib(nbytes: float) -> str:
    return f"{nbytes / 2**30:,.1f} GiB" if nbytes >= 2**28 else f"{nbytes / 2**20:,.0f} MiB"
