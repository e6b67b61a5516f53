"""The embedded default site: North Bayreuth, shipped with the package.

7 × 5.5 km of SRTM elevation and OpenStreetMap (see ``trailblazer/data/demo/README.md``):
its input files, its route's waypoints and its site config. ``trailblazer demo``
(:mod:`trailblazer.site.demo`) runs it; ``trailblazer site init`` without a config writes it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trailblazer.resources import package_data

__all__ = [
    "DEMO_BOUNDS",
    "DEMO_RESOLUTION_M",
    "DEMO_WAYPOINTS",
    "demo_config_raw",
    "demo_inputs",
]

DEMO_RESOLUTION_M = 30.0
#: Lon/lat box of the demo's OpenStreetMap extract (``tools/make_demo_data.py``'s ``BBOX``):
#: the site's grid. The DEM reaches 0.01° beyond it, so the grid's edges have heights; a grid
#: on the DEM's own bounds had a rim of cells (31 %) beyond the OSM data, without land cover.
DEMO_BOUNDS: tuple[float, float, float, float] = (11.50, 49.98, 11.60, 50.03)
#: Lon/lat of the demo route: from the north-west village across the forested
#: hills to the south-east.
DEMO_WAYPOINTS: tuple[tuple[float, float], ...] = (
    (11.507, 50.024),
    (11.552, 50.003),
    (11.594, 49.986),
)


def demo_inputs() -> dict[str, Path]:
    """Paths of the shipped demo site's files."""
    return {
        "dem": package_data("demo", "bayreuth_dem.tif"),
        "osm": package_data("demo", "bayreuth.osm.gz"),
    }


def demo_config_raw(out_dir: str = "out") -> dict[str, Any]:
    """The demo site's config as TOML-ready sections (absolute input paths)."""
    files = demo_inputs()
    return {
        "site": {
            "name": "north-bayreuth-demo",
            "resolution": DEMO_RESOLUTION_M,
            "crs": "auto",
            "bounds": list(DEMO_BOUNDS),
            "bounds_crs": "EPSG:4326",
        },
        "inputs": {"dem": [str(files["dem"])], "osm": str(files["osm"])},
        "model": {"name": "default"},
        "route": {
            "waypoints": [list(w) for w in DEMO_WAYPOINTS],
            "waypoints_crs": "EPSG:4326",
            "snap_m": 150.0,
        },
        "outputs": {"dir": out_dir},
    }
