"""HTML pages: the bundled Leaflet assets, and writing a page atomically.

Trailblazer's HTML maps are single files: Leaflet's JavaScript and CSS (shipped unmodified
in ``trailblazer/data/web/vendor/leaflet``, see its README for provenance and licence) are
inlined, and the images the CSS refers to become data URIs, so a page opens from ``file://``
with no network and nothing beside it.
"""

from __future__ import annotations

import base64
import os
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from trailblazer.errors import InputFileError
from trailblazer.io.atomic import atomic_path
from trailblazer.resources import package_data

__all__ = ["LeafletAssets", "leaflet_assets", "write_html"]

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class LeafletAssets:
    """Leaflet's script and stylesheet, ready to inline.

    Attributes
    ----------
    js : str
        ``leaflet.js``.
    css : str
        ``leaflet.css`` with its ``url(images/...)`` references as data URIs.
    version : str
        Leaflet version (from the script's banner).
    license : str
        Leaflet's licence text.
    """

    js: str
    css: str
    version: str
    license: str


@lru_cache(maxsize=1)
def leaflet_assets() -> LeafletAssets:
    """Read the bundled Leaflet files (cached).

    Raises
    ------
    InputFileError
        If a bundled file is missing (a broken installation).
    """
    folder = package_data("web", "vendor", "leaflet")

    def read(name: str) -> str:
        p = folder / name
        try:
            return p.read_text(encoding="utf-8")
        except OSError as exc:
            raise InputFileError(p, f"bundled Leaflet file is missing ({exc})") from exc

    js, css, lic = read("leaflet.js"), read("leaflet.css"), read("LICENSE")

    def inline(m: re.Match[str]) -> str:
        p = folder / m.group(1)
        try:
            data = base64.b64encode(p.read_bytes()).decode("ascii")
        except OSError as exc:
            raise InputFileError(p, f"bundled Leaflet image is missing ({exc})") from exc
        return f"url(data:image/png;base64,{data})"

    css = re.sub(r"url\((images/[\w.-]+\.png)\)", inline, css)
    m = re.search(r"Leaflet (\d+\.\d+\.\d+)", js)
    return LeafletAssets(js=js, css=css, version=m.group(1) if m else "unknown", license=lic)


def write_html(text: str, path: PathLike, *, overwrite: bool = False) -> Path:
    """Write an HTML page (UTF-8) atomically; return its path."""
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
