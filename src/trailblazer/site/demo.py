"""The demo: the product run end to end on the real site shipped with the package.

The site is 7 × 5.5 km of North Bayreuth (SRTM elevation + OpenStreetMap, see
``trailblazer/data/demo/README.md``). :func:`run_demo` writes a site config into
the output folder and runs it (:func:`trailblazer.site.pipeline.run_site`): feature stack,
costmap from the shipped default model, a route through three waypoints, and
every export and picture. A second run with nothing changed does no work.
"""

from __future__ import annotations

import logging
from pathlib import Path

from trailblazer.errors import InputFileError, OutputExistsError
from trailblazer.export.curves import write_training_curves
from trailblazer.io.geotiff import read_raster
from trailblazer.resources import package_data
from trailblazer.site.config import site_config_text
from trailblazer.site.defaults import demo_config_raw
from trailblazer.site.pipeline import run_site
from trailblazer.site.state import file_digest, text_digest, write_text

__all__ = ["run_demo"]

log = logging.getLogger(__name__)


#: First line of the site config the demo writes: how a demo folder is told from others.
_HEADER = "The demo site (written by `trailblazer demo`)."


def _check_demo_folder(out: Path, config: Path) -> None:
    """Refuse a folder the demo did not make: its files would be replaced.

    Raises
    ------
    InputFileError
        If ``out`` is a file.
    OutputExistsError
        If ``out`` holds a site config the demo did not write, or files and no config.
    """
    if out.exists() and not out.is_dir():
        raise InputFileError(out, "is a file; give the demo a folder (new, or one it made)")
    if config.is_file():
        with open(config, encoding="utf-8", errors="replace") as f:
            first = f.readline().strip()
        if first != f"# {_HEADER}":
            raise OutputExistsError(
                f"{config}: a site config the demo did not write; the demo would replace it "
                "and the site's outputs: give the demo a new folder (or run this site with "
                "`trailblazer run`)"
            )
    elif out.is_dir() and any(out.iterdir()):
        raise OutputExistsError(
            f"{out}: the folder holds files and no demo site.toml; the demo would replace "
            "some of them: give it a new or empty folder"
        )


def run_demo(out: Path) -> list[Path]:
    """Run the demo into folder ``out`` (new, empty, or one it made); return its files.

    Raises
    ------
    OutputExistsError, InputFileError
        If ``out`` is not a folder the demo may write (see :func:`_check_demo_folder`).
    """
    from trailblazer.io.figures import save_figure
    from trailblazer.viz.preview import feature_preview

    out = Path(out)
    config = out / "site.toml"
    _check_demo_folder(out, config)
    out.mkdir(parents=True, exist_ok=True)
    text = site_config_text(demo_config_raw("."), header=_HEADER)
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
        write_training_curves(
            log_csv,
            curves,
            columns=("train_loss", "val_loss", "lr"),
            title="Default model 'sim': training loss per epoch (history L1 + path-cost margin)",
        )
    log.info("demo summary: %s", result.summary)
    files = (config, features_png, curves, *result.outputs.values())
    return sorted({Path(p).resolve() for p in files if Path(p).exists()})
