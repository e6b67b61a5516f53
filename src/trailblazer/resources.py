"""Where Trailblazer finds data: files shipped in the package, and the shared real data.

The shared data folder (real public LiDAR, DEMs, imagery, OSM, GPX, the MP
benchmark; see its README) is looked for in ``$TRAILBLAZER_DATA`` and then in
``shared/data`` beside or above the working directory and the source tree.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

__all__ = ["find_shared_data", "package_data"]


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
