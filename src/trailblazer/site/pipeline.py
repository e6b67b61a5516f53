"""Site projects: one folder, one config, features → costmap → route → exports.

``init_site(folder, config)`` creates ``folder/site.toml``; ``run_site(folder)``
runs the stages in order and skips a stage whose inputs have not changed since
its last successful run (content hashes of its input files and settings, stored
in ``<outputs>/.trailblazer/state.json``).

Each stage is a transaction: it writes its files into a hidden staging folder
beside their destination (:class:`~trailblazer.io.atomic.StagedOutputs`: the
exports beside the outputs, the features, costmap and route beside the state),
and only when all of them are written are they renamed into place, one rename
per file, with Ctrl-C and SIGTERM held until the swap is done and the state
records the stage. A failure, Ctrl-C or SIGTERM leaves the previous outputs as
they were and no temporary files. A crash during the swap itself (SIGKILL, power
loss) can leave a mix of old and new files, each complete; the state still
records the old set, so the next run redoes the stage. Every run first removes
temporaries that killed runs left (see
:func:`~trailblazer.io.atomic.remove_stale_temporaries`).

Every stage stays callable alone: they are the library functions behind
``trailblazer features``, ``costmap``, ``plan`` and ``export``.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trailblazer import __version__
from trailblazer.blocks import Engine
from trailblazer.errors import ConfigError, InputFileError, OutputExistsError, TrailblazerError
from trailblazer.io.atomic import StagedOutputs, remove_stale_temporaries
from trailblazer.io.crs import crs_from_user
from trailblazer.io.dem import gdal_path
from trailblazer.io.geotiff import companion_files, read_raster
from trailblazer.io.observations import Observation, read_observations
from trailblazer.io.route_geojson import parse_route, read_route_geojson
from trailblazer.io.waypoints import read_waypoints
from trailblazer.models.files import resolve_model
from trailblazer.models.predict import predict_costmap_file
from trailblazer.planning.observations import apply_observations
from trailblazer.raster import Raster
from trailblazer.site.config import (
    SiteConfig,
    load_site_config,
    parse_site_config,
    site_config_text,
)
from trailblazer.site.defaults import demo_config_raw
from trailblazer.site.files import CONFIG_NAME, STATE_DIR, observations_path, site_config_path
from trailblazer.site.state import (
    file_digest,
    load_state,
    recorded_path,
    save_state,
    stage_key,
    stored_path,
    write_text,
)
from trailblazer.stack import FeatureInputs, site_grid, write_feature_stack

__all__ = [
    "STAGES",
    "SiteRun",
    "init_site",
    "observed_costmap",
    "run_site",
    "site_config_path",
]

log = logging.getLogger(__name__)

STAGES: tuple[str, ...] = ("features", "costmap", "route", "exports")


@dataclass
class SiteRun:
    """What :func:`run_site` did.

    Attributes
    ----------
    config : SiteConfig
    ran, skipped : list of str
        Stages executed and stages skipped because nothing had changed.
    outputs : dict of str to Path
        Every file the site has (stage products and exports).
    summary : dict
        Figures for people: grid, route cost and length per leg, timings.
    """

    config: SiteConfig
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    outputs: dict[str, Path] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def init_site(
    folder: str | os.PathLike[str],
    config: str | os.PathLike[str] | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Create a site folder with its ``site.toml``.

    Parameters
    ----------
    folder : path-like
        Site folder (created).
    config : path-like, optional
        A site config to start from; it is validated and written with its input
        paths made absolute, so it keeps working from the new folder. Without
        it, the config of the demo site shipped with the package is written.
    overwrite : bool
        Replace an existing ``site.toml``.

    Returns
    -------
    Path of the written config.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputFileError(folder, "exists and is not a folder")
    target = folder / CONFIG_NAME
    if target.exists() and not overwrite:
        raise OutputExistsError(f"{target}: site config exists (use --overwrite to replace it)")
    if config is None:
        raw = demo_config_raw()
        header = "Trailblazer site: the demo site shipped with the package (North Bayreuth)."
    else:
        cfg = load_site_config(config)
        raw = _absolute_raw(cfg)
        header = f"Trailblazer site, from {cfg.path}"
    text = site_config_text(raw, header=header)
    try:  # what we write must read back: check before anything is written
        parse_site_config(text, target)
    except TrailblazerError as exc:
        raise ConfigError(
            f"{target}: not written: the config made from {config or 'the demo site'} does not "
            f"load ({exc}); fix that config, or report this if it loads on its own"
        ) from exc
    write_text(target, text, overwrite=overwrite)
    return target


def _absolute_raw(cfg: SiteConfig) -> dict[str, Any]:
    raw = json.loads(json.dumps(cfg.raw))
    inputs = raw.get("inputs", {})
    for key in ("dem", "lidar"):
        vals = getattr(cfg, key)
        if key in inputs:
            inputs[key] = [str(v) for v in vals]
    for key in ("image", "osm", "osm_classes", "segmenter", "lidar_crs"):
        if key in inputs:
            inputs[key] = str(getattr(cfg, key))
    if "route" in raw and "waypoints_file" in raw["route"]:
        raw["route"]["waypoints_file"] = str(cfg.waypoints_file)
    if "model" in raw:
        raw["model"]["name"] = cfg.model
    raw.setdefault("outputs", {})["dir"] = "out"
    return dict(raw)


# ------------------------------------------------------------------------- stages
def _stage_features(cfg: SiteConfig, folder: Path, engine: Engine | None) -> dict[str, Path]:
    inputs = FeatureInputs(
        lidar=cfg.lidar,
        dem=cfg.dem,
        image=cfg.image,
        osm=cfg.osm,
        osm_classes=cfg.osm_classes,
        segmenter=cfg.segmenter,
        lidar_crs=crs_from_user(cfg.lidar_crs, what="lidar_crs") if cfg.lidar_crs else None,
        intensity_range=None if cfg.intensity_max is None else (0.0, cfg.intensity_max),
    )
    # the whole grid when it fits in memory, else block by block (the same cells)
    grid = site_grid(
        inputs, cfg.resolution, cfg.crs, cfg.bounds, cfg.bounds_crs, check_memory=False
    )
    written = write_feature_stack(
        inputs, grid, folder / "features.tif", engine=engine, overwrite=True
    )
    return {"features": written.path}


def _stage_costmap(
    cfg: SiteConfig, folder: Path, features: Path, engine: Engine | None
) -> dict[str, Path]:
    # block by block (bounded memory); the costs of predict_costmap on the whole stack
    out = predict_costmap_file(
        features,
        folder / "costmap.tif",
        _model_name(cfg),
        unknown_cost=cfg.unknown_cost,
        engine=engine,
        overwrite=True,
    )
    return {"costmap": out}


def _costmap_settings(cfg: SiteConfig) -> dict[str, Any]:
    """Settings of the costmap stage (its key); a default policy keeps earlier keys valid."""
    settings: dict[str, Any] = {"model": cfg.model}
    if cfg.unknown_cost is not None:
        settings["unknown_cost"] = cfg.unknown_cost
    return settings


def _model_name(cfg: SiteConfig) -> str | None:
    """The config's model; ``"default"`` means the package's default model."""
    return None if cfg.model == "default" else cfg.model


def _route_waypoints(cfg: SiteConfig) -> tuple[Any, Any, list[str] | None]:
    """The route's waypoints, their CRS and their names (a file's ``name`` column, if any)."""
    import numpy as np

    if cfg.waypoints_file is not None:
        wp = read_waypoints(cfg.waypoints_file, crs=cfg.waypoints_crs)
        return wp.xy, wp.crs, wp.names
    return np.asarray(cfg.waypoints, dtype=np.float64), cfg.waypoints_crs, None


def _stage_route(cfg: SiteConfig, folder: Path, costmap_path: Path) -> dict[str, Path]:
    from trailblazer.export.route import write_route_geojson
    from trailblazer.planning.inflation import inflate
    from trailblazer.planning.route import plan_route
    from trailblazer.planning.route_file import plan_route_file

    xy, crs, names = _route_waypoints(cfg)
    if cfg.inflation_m == 0 and not _observations(cfg):
        # the model's costmap as it is: planned from the file (the exact planner when it fits
        # in memory, with the costmap's only copy in its search array; else hierarchical)
        route = plan_route_file(
            costmap_path, xy, crs=crs, snap_radius_m=cfg.snap_m, names=names
        ).route
    else:
        costmap = observed_costmap(cfg, read_raster(costmap_path))
        if cfg.inflation_m > 0:
            costmap = inflate(costmap, cfg.inflation_m)
        route = plan_route(costmap, xy, crs=crs, snap_radius_m=cfg.snap_m, names=names)
    path = folder / "route.geojson"
    return {"route": write_route_geojson(route, path, overwrite=True, names=names)}


def _stage_exports(
    cfg: SiteConfig, folder: Path, features: Path, costmap_path: Path, route_path: Path | None
) -> dict[str, Path]:
    from trailblazer.export.bundle import export_all, read_picture_stack

    # the exports draw two of the stack's bands, on the pictures' grid: reading all twelve at
    # full size would hold 4.8 GB for nothing on a 10^8-cell site
    stack = read_picture_stack(features)
    costmap = observed_costmap(cfg, read_raster(costmap_path))
    route = read_route_geojson(route_path) if route_path is not None else None
    written = export_all(
        costmap,
        folder,
        route,
        stack=stack,
        nav2_mode=cfg.nav2_mode,  # type: ignore[arg-type]
        title=f"Trailblazer — {cfg.name}",
        overwrite=True,
        attribution=_attribution(cfg),
    )
    return {f"export:{k}": v for k, v in written.items()}


def _observations(cfg: SiteConfig) -> list[Observation]:
    """The site's observations, in order (none when it has no observations file)."""
    p = observations_path(cfg)
    return read_observations(p) if p.exists() else []


def observed_costmap(cfg: SiteConfig, costmap: Raster) -> Raster:
    """The model's costmap of a site with the site's observations applied.

    The rule is :func:`trailblazer.planning.observations.apply_observations`; the route and
    exports stages read this, as ``trailblazer serve`` does, so the two agree.

    Raises
    ------
    InputFileError
        A damaged observations file, or an observation outside the site (naming it).
    """
    observations = _observations(cfg)
    try:
        return apply_observations(costmap, observations)
    except InputFileError:
        raise
    except TrailblazerError as exc:
        raise InputFileError(observations_path(cfg), str(exc)) from None


def _observation_files(cfg: SiteConfig) -> tuple[dict[str, Any], list[Path]]:
    """What the route and exports stage keys take of the observations: a flag and the file.

    A file that holds none (``serve`` leaves one after its last observation is undone or
    deleted) counts as no file: the stages are not rerun for it.
    """
    p = observations_path(cfg)
    if not p.exists() or not _observations(cfg):  # no entry: keys as without observations
        return {}, []
    return {"observations": True}, [p]


def _attribution(cfg: SiteConfig) -> str:
    parts = []
    if cfg.osm is not None:
        parts.append("© OpenStreetMap contributors (ODbL)")
    if cfg.dem:
        parts.append("elevation: " + ", ".join(p.name for p in cfg.dem))
    if cfg.lidar:
        parts.append(f"LiDAR: {len(cfg.lidar)} tile(s)")
    if cfg.image is not None:
        parts.append(f"imagery: {cfg.image.name}")
    return "; ".join(parts)


# ---------------------------------------------------------------------------- run
@dataclass
class _Stages:
    """Runs a site's stages in turn: skips a fresh one, records each one that ran.

    Attributes
    ----------
    state_path : Path
        The stage state file (``<outputs>/.trailblazer/state.json``).
    result : SiteRun
        Gets each stage's name (ran or skipped) and outputs.
    force : bool
        Run every stage even if nothing changed.
    on_stage : callable, optional
        ``on_stage(stage, "run" | "skip")`` before each stage.
    state : dict
        The stage state, as read from ``state_path`` and updated after each stage.
    timings : dict of str to float
        Seconds each stage that ran took.
    """

    state_path: Path
    result: SiteRun
    force: bool = False
    on_stage: Callable[[str, str], None] | None = None
    state: dict[str, Any] = field(init=False)
    timings: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.state = load_state(self.state_path)

    def _fresh(self, name: str, key: str) -> dict[str, Path] | None:
        """The outputs of the stage's last run when its key and their hashes still match."""
        prev = self.state.get(name, {})
        outputs = {k: recorded_path(v, self.state_path) for k, v in prev.get("outputs", {}).items()}
        fresh = (
            not self.force
            and prev.get("key") == key
            and outputs
            and all(
                p.exists() and file_digest(p) == prev.get("hashes", {}).get(k)
                for k, p in outputs.items()
            )
        )
        return outputs if fresh else None

    def run(
        self, name: str, key: str, dest: Path, fn: Callable[[Path], dict[str, Path]]
    ) -> dict[str, Path]:
        """Run stage ``name`` (``fn`` writes its files) unless it is fresh; return its outputs.

        The stage is a transaction: ``fn(folder)`` writes into a staging folder beside
        ``dest``; its files are renamed into ``dest`` only when it returned, and the state
        records them right after, with signals held (see the module doc).

        Parameters
        ----------
        name : str
            One of :data:`STAGES`.
        key : str
            Hash of the stage's inputs (:func:`~trailblazer.site.state.stage_key`).
        dest : Path
            The folder the stage's files go to.
        fn : callable
            ``fn(folder)`` runs the stage, writes its files directly into ``folder`` and
            returns them by name.

        Returns
        -------
        dict of str to Path
            The stage's files in ``dest``.
        """
        outputs = self._fresh(name, key)
        if outputs is not None:
            self.result.skipped.append(name)
            if self.on_stage:
                self.on_stage(name, "skip")
            log.info("%s: unchanged, skipped", name)
        else:
            if self.on_stage:
                self.on_stage(name, "run")
            t0 = time.perf_counter()
            before = dict(self.state.get(name, {}))
            with StagedOutputs(dest, name) as staging:
                staged = fn(staging.path)
                hashes = {k: file_digest(v) for k, v in staged.items()}
                outputs = staging.commit(
                    staged, then=lambda final: self._record(name, key, final, hashes)
                )
            self._remove_dropped(before, outputs)
            self.timings[name] = time.perf_counter() - t0
            release_freed_memory()
            self.result.ran.append(name)
            log.info("%s: done in %.1f s", name, self.timings[name])
        self.result.outputs.update(outputs)
        return outputs

    def _remove_dropped(self, before: dict[str, Any], outputs: dict[str, Path]) -> None:
        """Remove the files the stage's previous run wrote that this run did not: the Nav2
        image of another ``nav2_mode`` stayed beside a yaml naming the new one. Only a file
        still as that run wrote it (its recorded hash) is removed."""
        kept = {p.resolve() for p in outputs.values()}
        own = self.state_path.parent.parent.resolve()  # this site's outputs folder
        for k, v in before.get("outputs", {}).items():
            old = recorded_path(v, self.state_path)
            if old.resolve() in kept or not old.is_file():
                continue
            if not old.resolve().is_relative_to(own):  # an older state's path to another site
                continue
            if file_digest(old) == before.get("hashes", {}).get(k):
                old.unlink()
                log.info("removed %s, which this run of the stage no longer writes", old)

    def _record(
        self, name: str, key: str, outputs: dict[str, Path], hashes: dict[str, str]
    ) -> None:
        """Record in the state file that stage ``name`` produced ``outputs``."""
        self.state[name] = {
            "key": key,
            "outputs": {k: stored_path(v, self.state_path) for k, v in outputs.items()},
            "hashes": hashes,
        }
        save_state(self.state_path, self.state)


def release_freed_memory() -> None:
    """Hand the memory a finished stage freed back to the operating system (glibc only).

    glibc keeps freed heap memory for reuse, and after large blocks are freed it serves
    blocks of a megabyte (GDAL's cached tiles) from the heap instead of fresh mappings, so a
    stage's peak would stay resident through the next stages: on a 10^8-cell site the
    exports started 1.5 GB higher than in a process of their own. ``malloc_trim(0)`` returns
    it; elsewhere (macOS, musl) this does nothing.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim(0)
    except (OSError, AttributeError):  # no glibc: nothing to trim
        return


def _work_dir(out: Path) -> Path:
    """Create the output folder and its state folder; return the state folder.

    Raises
    ------
    InputFileError
        If the output folder cannot be created or is not writable.
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputFileError(out, f"cannot create the output folder ({exc.strerror})") from exc
    if not os.access(out, os.W_OK):
        raise InputFileError(out, "output folder is not writable")
    work = out / STATE_DIR
    work.mkdir(exist_ok=True)
    return work


def _remove_leftovers(out: Path, work: Path, state: dict[str, Any]) -> None:
    """Remove the temporaries and staging folders that killed runs left in the site's folders."""
    from trailblazer.export.bundle import EXPORT_NAMES

    names = {"features.tif", "costmap.tif", "route.geojson", "state.json", "costmap_nav2.pgm"}
    names |= {"costmap_nav2.png", *EXPORT_NAMES.values()}
    names |= {Path(v).name for st in state.values() for v in st.get("outputs", {}).values()}
    removed = remove_stale_temporaries(out, names) + remove_stale_temporaries(work, names)
    if removed:
        log.info(
            "removed %d temporary file(s) an interrupted run left: %s",
            len(removed),
            ", ".join(str(p) for p in removed),
        )


def _features_key(cfg: SiteConfig) -> str:
    """Stage key of the feature stack: grid settings and every input file."""
    settings = {
        k: getattr(cfg, k) for k in ("resolution", "crs", "bounds", "bounds_crs", "lidar_crs")
    }
    if cfg.intensity_max is not None:  # (absent: the keys of sites built before it stay)
        settings["intensity_max"] = cfg.intensity_max
    in_files = [
        *cfg.dem,
        *cfg.lidar,
        *(p for p in (cfg.image, cfg.osm, cfg.osm_classes, cfg.segmenter) if p is not None),
        *([Path(cfg.lidar_crs)] if cfg.lidar_crs and Path(cfg.lidar_crs).is_absolute() else []),
        *_raster_companions(cfg),
    ]
    return stage_key(settings, in_files, __version__)


def _raster_companions(cfg: SiteConfig) -> list[Path]:
    """The files GDAL reads beside the DEMs and the image (``.aux.xml``, world files)."""
    found: list[Path] = []
    for path in [*cfg.dem, *([cfg.image] if cfg.image is not None else [])]:
        try:
            name = gdal_path(path) if path in cfg.dem else None
            found += companion_files(path, gdal_name=name)
        except InputFileError:  # not a raster GDAL opens: its stage says so, in its words
            continue
    return found


def _route_key(cfg: SiteConfig, costmap_path: Path) -> str:
    """Stage key of the route: waypoints, inflation and snapping, the costmap and waypoint file."""
    wp_settings = {
        "waypoints": cfg.waypoints,
        "crs": cfg.waypoints_crs,
        "inflation_m": cfg.inflation_m,
        "snap_m": cfg.snap_m,
    }
    obs_flag, obs_files = _observation_files(cfg)
    wp_files = [costmap_path] + ([cfg.waypoints_file] if cfg.waypoints_file else []) + obs_files
    return stage_key({**wp_settings, **obs_flag}, wp_files, __version__)


def _exports_key(cfg: SiteConfig, files: list[Path]) -> str:
    """Stage key of the exports: settings, the files exported, the observations, and the list
    of exports itself (a new format, e.g. GPX, is written at the next run)."""
    from trailblazer.export.bundle import EXPORT_NAMES

    obs_flag, obs_files = _observation_files(cfg)
    # not the outputs folder's path: the state file lives in it, so another folder has its
    # own state, and a moved or copied site keeps its exports (it rewrote them all)
    settings = {"nav2_mode": cfg.nav2_mode, "name": cfg.name, **obs_flag}
    settings["exports"] = sorted(EXPORT_NAMES.values())
    return stage_key(settings, files + obs_files, __version__)


def run_site(
    site: str | os.PathLike[str],
    *,
    force: bool = False,
    on_stage: Callable[[str, str], None] | None = None,
    engine: Engine | None = None,
) -> SiteRun:
    """Run a site's stages, skipping those whose inputs are unchanged.

    Parameters
    ----------
    site : path-like
        The site folder (holding ``site.toml``) or a config file.
    force : bool
        Run every stage even if nothing changed.
    on_stage : callable, optional
        ``on_stage(stage, "run" | "skip")`` before each stage (CLI progress).
    engine : Engine, optional
        Where the blocks of the features and costmap stages run (default serial, in this
        process; :class:`~trailblazer.blocks.Engine` for local Dask workers or a running
        scheduler). The files are the same whatever the engine (the costs to float32
        rounding: torch sums in another order on another number of threads), so it is not
        part of the stages' keys: changing it reruns nothing.

    Returns
    -------
    SiteRun
    """
    cfg = load_site_config(site_config_path(site))
    out = cfg.out_dir
    work = _work_dir(out)
    result = SiteRun(config=cfg)
    stages = _Stages(work / "state.json", result, force, on_stage)
    _remove_leftovers(out, work, stages.state)
    feats = stages.run(
        "features", _features_key(cfg), work, lambda folder: _stage_features(cfg, folder, engine)
    )["features"]
    model_path = resolve_model(_model_name(cfg))
    cost = stages.run(
        "costmap",
        stage_key(_costmap_settings(cfg), [feats, model_path], __version__),
        work,
        lambda folder: _stage_costmap(cfg, folder, feats, engine),
    )["costmap"]
    route_path: Path | None = None
    if cfg.waypoints or cfg.waypoints_file is not None:
        route_path = stages.run(
            "route", _route_key(cfg, cost), work, lambda folder: _stage_route(cfg, folder, cost)
        )["route"]
    stages.run(
        "exports",
        _exports_key(cfg, [feats, cost] + ([route_path] if route_path else [])),
        out,
        lambda folder: _stage_exports(cfg, folder, feats, cost, route_path),
    )
    result.summary = _summary(cfg, result, stages.timings, route_path)
    return result


def _summary(
    cfg: SiteConfig, run: SiteRun, timings: dict[str, float], route_path: Path | None
) -> dict[str, Any]:
    summary: dict[str, Any] = {
        "site": cfg.name,
        "ran": run.ran,
        "skipped": run.skipped,
        "seconds": {k: round(v, 2) for k, v in timings.items()},
        "outputs": str(cfg.out_dir),
    }
    if route_path is not None:
        geom = parse_route(read_route_geojson(route_path))
        summary["route"] = {"cost": geom.cost, "length_m": geom.length_m}
        summary["legs"] = [
            {"index": leg.index, "cost": leg.cost, "length_m": leg.length_m} for leg in geom.legs
        ]
    return summary
