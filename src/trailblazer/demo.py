"""The demo: the product run end to end on the real site shipped with the package.

The site is 7 × 5.5 km of North Bayreuth (SRTM elevation + OpenStreetMap, see
``trailblazer/data/demo/README.md``).
"""

from __future__ import annotations

import logging
from pathlib import Path

from trailblazer.datasets import package_data

__all__ = ["DEMO_RESOLUTION_M", "demo_inputs", "run_demo"]

log = logging.getLogger(__name__)

DEMO_RESOLUTION_M = 30.0


def demo_inputs() -> dict[str, Path]:
    """Paths of the shipped demo site's files."""
    return {"dem": package_data("demo", "bayreuth_dem.tif"),
            "osm": package_data("demo", "bayreuth.osm.gz")}


def run_demo(out: Path) -> list[Path]:
    """Run the demo into folder ``out`` (created; its outputs replaced); return written files."""
    from trailblazer.io.figures import save_figure
    from trailblazer.io.geotiff import write_raster
    from trailblazer.stack import FeatureInputs, build_feature_stack, site_grid
    from trailblazer.viz.preview import feature_preview

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = demo_inputs()
    inputs = FeatureInputs(dem=[files["dem"]], osm=files["osm"])
    grid = site_grid(inputs, DEMO_RESOLUTION_M)
    stack = build_feature_stack(inputs, grid)
    written = [write_raster(stack, out / "features.tif", overwrite=True)]
    fig = feature_preview(stack, title="North Bayreuth — feature stack (SRTM + OSM, 30 m)")
    written.append(save_figure(fig, out / "features.png", overwrite=True))
    return written
