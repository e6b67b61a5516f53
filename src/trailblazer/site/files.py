"""Where a site's files are: its config, its state, its observations, and what a run built.

Light on purpose (no torch, no GDAL beyond reading the config): ``trailblazer serve`` finds a
built site's files through :func:`built_site` without loading the pipeline.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from trailblazer.errors import InputFileError
from trailblazer.io.observations import OBSERVATIONS_FILE
from trailblazer.site.config import SiteConfig, load_site_config
from trailblazer.site.state import load_state, recorded_path

__all__ = [
    "CONFIG_NAME",
    "STATE_DIR",
    "BuiltSite",
    "built_site",
    "observations_path",
    "site_config_path",
]

#: The state folder in a site's outputs folder (stage state, intermediate files).
STATE_DIR = ".trailblazer"
#: The config file of a site folder.
CONFIG_NAME = "site.toml"


def site_config_path(site: str | os.PathLike[str]) -> Path:
    """The config of a site folder (or the file itself when given one)."""
    p = Path(site)
    return p / CONFIG_NAME if p.is_dir() else p


def observations_path(cfg: SiteConfig) -> Path:
    """Where a site's observations are (``observations.geojson`` beside its config)."""
    return cfg.path.parent / OBSERVATIONS_FILE


@dataclass(frozen=True)
class BuiltSite:
    """The files of a site that :func:`run_site` has built.

    Attributes
    ----------
    config : SiteConfig
    features, costmap : Path
        The feature stack and the model's costmap (before observations).
    route : Path or None
        The planned route (None when the site has no waypoints).
    observations : Path
        Where the site's observations are kept (the file may not exist yet).
    """

    config: SiteConfig
    features: Path
    costmap: Path
    route: Path | None
    observations: Path


def built_site(site: str | os.PathLike[str]) -> BuiltSite:
    """The files of a built site (its folder, or its config file).

    Raises
    ------
    ConfigError, InputFileError
        A bad config; a site that has not been built (the message gives the command that
        builds it) or whose files are gone.
    """
    cfg = load_site_config(site_config_path(site))
    state_file = cfg.out_dir / STATE_DIR / "state.json"
    state = load_state(state_file)
    outputs: dict[str, Path] = {}
    for stage in ("features", "costmap", "route"):
        recorded = state.get(stage, {}).get("outputs", {})
        outputs.update({k: recorded_path(v, state_file) for k, v in recorded.items()})
    for key in ("features", "costmap", *(["route"] if "route" in outputs else [])):
        if key not in outputs or not outputs[key].is_file():
            raise InputFileError(
                cfg.path.parent,
                f"the site has not been built (no {key} file): run `trailblazer run "
                f"{cfg.path.parent}` first",
            )
    return BuiltSite(
        cfg, outputs["features"], outputs["costmap"], outputs.get("route"), observations_path(cfg)
    )
