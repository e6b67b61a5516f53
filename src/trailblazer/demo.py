"""The demo: the product run end to end on the real site shipped with the package.

The site is 7 × 5.5 km of North Bayreuth (SRTM elevation + OpenStreetMap, see
``trailblazer/data/demo/README.md``). :func:`run_demo` writes a site config into
the output folder and runs it (:func:`trailblazer.site.run_site`): feature stack,
costmap from the shipped default model, a route through three waypoints, and
every export and picture. A second run with nothing changed does no work.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from trailblazer.datasets import package_data

__all__ = ["DEMO_RESOLUTION_M", "DEMO_WAYPOINTS", "demo_config_raw", "demo_inputs", "run_demo"]

log = logging.getLogger(__name__)

DEMO_RESOLUTION_M = 30.0
#: Lon/lat of the demo route: from the north-west village across the forested
#: hills to the south-east.
DEMO_WAYPOINTS: tuple[tuple[float, float], ...] = (
    (11.507, 50.024), (11.552, 50.003), (11.594, 49.986))


def demo_inputs() -> dict[str, Path]:
    """Paths of the shipped demo site's files."""
    return {"dem": package_data("demo", "bayreuth_dem.tif"),
            "osm": package_data("demo", "bayreuth.osm.gz")}


def demo_config_raw(out_dir: str = "out") -> dict[str, Any]:
    """The demo site's config as TOML-ready sections (absolute input paths)."""
    files = demo_inputs()
    return {
        "site": {"name": "north-bayreuth-demo", "resolution": DEMO_RESOLUTION_M, "crs": "auto"},
        "inputs": {"dem": [str(files["dem"])], "osm": str(files["osm"])},
        "model": {"name": "default"},
        "route": {"waypoints": [list(w) for w in DEMO_WAYPOINTS], "waypoints_crs": "EPSG:4326",
                  "snap_m": 150.0},
        "outputs": {"dir": out_dir},
    }


def run_demo(out: Path) -> list[Path]:
    """Run the demo into folder ``out``; return the files it holds."""
    from trailblazer.io.figures import save_figure
    from trailblazer.io.geotiff import read_raster
    from trailblazer.io.site_config import site_config_text
    from trailblazer.io.site_state import file_digest, text_digest, write_text
    from trailblazer.site import run_site
    from trailblazer.viz.preview import feature_preview

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = out / "site.toml"
    text = site_config_text(demo_config_raw("."),
                            header="The demo site (written by `trailblazer demo`).")
    if not config.exists() or file_digest(config) != text_digest(text):
        write_text(config, text, overwrite=True)
    result = run_site(config)
    features_png = out / "features.png"
    if "features" in result.ran or not features_png.exists():
        stack = read_raster(result.outputs["features"])
        fig = feature_preview(stack, title="North Bayreuth — feature stack (SRTM + OSM, 30 m)")
        save_figure(fig, features_png, overwrite=True)
    curves = out / "training_curves.png"
    log_csv = package_data("models", "sim_training_log.csv")
    if not curves.exists() and log_csv.is_file():
        from trailblazer.io.export_curves import write_training_curves

        write_training_curves(log_csv, curves, columns=("train_loss", "val_loss", "lr"),
                              title="Default model 'sim': training loss per epoch (history L1 "
                                    "+ path-cost margin)")
    log.info("demo summary: %s", result.summary)
    files = (config, features_png, curves, *result.outputs.values())
    return sorted({Path(p).resolve() for p in files if Path(p).exists()})
