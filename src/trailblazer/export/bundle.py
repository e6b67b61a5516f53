"""Every export of a site in one place: costmap, route, ROS maps, pictures, HTML map.

The format modules do the work (:mod:`~trailblazer.export.route`,
:mod:`~trailblazer.export.nav2`, :mod:`~trailblazer.export.curves`,
:mod:`~trailblazer.io.html`); this module adds the Cloud-Optimised GeoTIFF of the
costmap and :func:`export_all`, which writes the whole set into a folder.

:func:`export_all` is a transaction: every output is checked before any is
written (a refused overwrite leaves the folder as it was), the files are written
into a hidden staging folder inside the output folder (same file system) and
renamed into place only when all of them were written
(:class:`~trailblazer.io.atomic.StagedOutputs`). A failure, Ctrl-C or SIGTERM
leaves the previous exports exactly as they were and no temporary files. Each
rename replaces one file atomically (POSIX); a crash during the swap itself,
which takes microseconds, can leave a mix of old and new files, each complete.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputError
from trailblazer.export.nav2 import (
    NAV2_MODES,
    Frame,
    Mode,
    occupancy_from_costmap,
    write_nav2_map,
    write_occupancy_json,
)
from trailblazer.export.route import (
    write_route_csv,
    write_route_geojson,
    write_route_gpkg,
    write_route_gpx,
    write_route_kml,
)
from trailblazer.grid import parse_crs, transform_points
from trailblazer.io.atomic import StagedOutputs, check_output, made_folder
from trailblazer.io.geotiff import read_header, read_raster, write_raster
from trailblazer.io.html import write_html
from trailblazer.io.route_geojson import parse_route
from trailblazer.planning.search import negative_cost_problem
from trailblazer.raster import Raster
from trailblazer.viz.html_map import build_html_map, site_overlays

__all__ = [
    "EXPORT_NAMES",
    "check_on_costmap",
    "export_all",
    "read_picture_stack",
    "write_costmap_cog",
    "write_html_map",
    "write_route_figure",
]

log = logging.getLogger(__name__)
PathLike = str | os.PathLike[str]

#: File names :func:`export_all` writes, by key (the Nav2 image follows the mode).
EXPORT_NAMES: dict[str, str] = {
    "costmap_cog": "costmap.tif",
    "nav2_yaml": "costmap_nav2.yaml",
    "occupancy_json": "costmap_occupancy.json",
    "route_geojson": "route.geojson",
    "route_gpkg": "route.gpkg",
    "route_csv": "route.csv",
    "waypoints_csv": "route_waypoints.csv",
    "route_kml": "route.kml",
    "route_gpx": "route.gpx",
    "route_png": "route.png",
    "map_html": "map.html",
}

#: The bands of a feature stack that :func:`export_all` draws (the hillshade, a map layer).
PICTURE_STACK_BANDS = ("height", "semantic")
#: The finest grid the pictures draw a stack on: the HTML map samples each layer to at most
#: twice its 2048-pixel side first (:func:`trailblazer.viz.html_map.site_overlays`).
PICTURE_STACK_CELLS = (2 * 2048) ** 2


def read_picture_stack(path: PathLike) -> Raster | None:
    """The bands of a feature stack file that the pictures of :func:`export_all` draw.

    A stack of more than :data:`PICTURE_STACK_CELLS` cells is read onto a coarser grid over
    the same area (heights bilinear, classes nearest) as GDAL reads it, so the exports of a
    large site never hold it at full size (two float32 bands of 10^8 cells are 0.8 GB);
    a smaller one is read as it is.

    Returns
    -------
    Raster or None
        The stack's bands among :data:`PICTURE_STACK_BANDS`, or None when it has neither.
    """
    names = read_header(path).band_names
    parts = [
        read_raster(path, bands=[b], max_cells=PICTURE_STACK_CELLS, resampling=how)
        for b, how in zip(PICTURE_STACK_BANDS, ("bilinear", "nearest"), strict=True)
        if b in names
    ]
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    data = np.concatenate([p.data.astype(np.float32, copy=False) for p in parts])
    first = parts[0]
    return Raster(
        data, first.grid, tuple(n for p in parts for n in p.band_names), first.nodata, first.tags
    )


def write_costmap_cog(
    costmap: Raster, path: PathLike, *, band: str = "cost", overwrite: bool = False
) -> Path:
    """Write the cost band as a Cloud-Optimised GeoTIFF (float32, NaN nodata, overviews).

    Impassable cells keep ``+inf``; unknown cells are NaN (the nodata value), a numeric
    nodata of the costmap's included.

    Raises
    ------
    InputError
        If the band is missing or holds negative costs (which ``plan`` and the Nav2 export
        refuse: the rule of :func:`trailblazer.planning.search.negative_cost_problem`).
    """

    if band not in costmap.band_names:
        raise InputError(f"costmap has no band {band!r}; bands are {costmap.band_names}")
    r = costmap.select([band])
    values = r.data.astype("float32")
    values[~r.valid_mask(band)[np.newaxis]] = np.nan  # a numeric nodata: unknown, as NaN
    problem = negative_cost_problem(values[0])
    if problem:
        raise InputError(f"costmap band {band!r} has {problem}")
    r = Raster(values, r.grid, r.band_names, float("nan"), r.tags)
    return write_raster(r, path, overwrite=overwrite, cog=True)


def write_route_figure(
    costmap: Raster,
    route: Mapping[str, Any] | None,
    path: PathLike,
    *,
    height: Any = None,
    image: Any = None,
    title: str | None = None,
    overwrite: bool = False,
    dpi: int = 130,
) -> Path:
    """Draw :func:`trailblazer.viz.route.route_figure` and save it (format from the suffix)."""
    from trailblazer.io.figures import save_figure
    from trailblazer.viz.route import route_figure

    check_output(path, overwrite)
    check_on_costmap(costmap, route, height if isinstance(height, Raster) else None)
    fig = route_figure(costmap, route, height=height, image=image, title=title)
    return save_figure(fig, path, overwrite=overwrite, dpi=dpi)


def write_html_map(
    costmap: Raster,
    route: Mapping[str, Any] | None,
    path: PathLike,
    *,
    stack: Raster | None = None,
    image: Raster | None = None,
    title: str = "Trailblazer",
    attribution: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Build the self-contained HTML map of a site (:mod:`trailblazer.viz.html_map`), write it."""

    check_output(path, overwrite)
    check_on_costmap(costmap, route, stack)
    overlays = site_overlays(costmap, stack=stack, image=image)
    text = build_html_map(overlays, route, title=title, attribution=attribution)
    return write_html(text, path, overwrite=overwrite)


def _export_paths(
    out: Path,
    nav2_mode: Mode,
    *,
    route: Mapping[str, Any] | None,
    pictures: bool,
    overwrite: bool,
) -> dict[str, Path]:
    """The files :func:`export_all` will write, each checked (and the options) before any is.

    Parameters
    ----------
    out : Path
        The output folder.
    nav2_mode : {"raw", "scale", "trinary"}
        Nav2 map mode (it decides the image's suffix).
    route : dict or None
        The route (checked), or None when no route exports are written.
    pictures : bool
        Whether the picture and page are written.
    overwrite : bool
        Whether existing files may be replaced.

    Returns
    -------
    dict of str to Path
        By key of :data:`EXPORT_NAMES` (the Nav2 image is not listed).

    Raises
    ------
    InputError
        If the Nav2 mode is unknown or the route malformed.
    OutputExistsError
        If a file exists and ``overwrite`` is false.
    """
    if nav2_mode not in NAV2_MODES:
        raise InputError(f"Nav2 map mode must be one of {sorted(NAV2_MODES)}, got {nav2_mode!r}")
    if route is not None:
        parse_route(route)
    keys = ["costmap_cog", "nav2_yaml", "occupancy_json"]
    if route is not None:
        keys += [
            "route_geojson",
            "route_gpkg",
            "route_csv",
            "waypoints_csv",
            "route_kml",
            "route_gpx",
        ]
    if pictures:
        keys += ["route_png", "map_html"]
    paths = {k: out / EXPORT_NAMES[k] for k in keys}
    nav2_image = paths["nav2_yaml"].with_suffix(NAV2_MODES[nav2_mode][0])
    for p in [*paths.values(), nav2_image]:
        check_output(p, overwrite)
    return paths


def _projected_crs(crs: Any, costmap: Raster) -> Any:
    """The CRS of the GeoPackage and CSV: ``crs``, else the costmap's; it must be projected."""
    site_crs = parse_crs(crs if crs is not None else costmap.grid.crs, what="export CRS")
    if site_crs.is_geographic:
        raise InputError(
            f"exports need a projected (metre) CRS for GeoPackage/CSV, got {site_crs.name!r}"
        )
    return site_crs


def check_on_costmap(
    costmap: Raster, route: Mapping[str, Any] | None = None, stack: Raster | None = None
) -> None:
    """Refuse a route or a feature stack that lies wholly off the costmap (another site's).

    A figure drew such a route's legend and no line, and the HTML map put both far apart,
    with exit 0. A route or stack that overlaps the costmap in part is drawn as it is.

    Raises
    ------
    InputError
        If no vertex of ``route`` lies on the costmap, or ``stack`` does not overlap it.
    """
    grid = costmap.grid
    if route is not None:
        geom = parse_route(route)
        x, y = transform_points(geom.lon, geom.lat, "EPSG:4326", grid.crs)
        if not grid.contains(x, y).any():
            raise InputError(
                f"the route ({geom.lon.size} vertices, lon {geom.lon.min():.5f}.."
                f"{geom.lon.max():.5f}, lat {geom.lat.min():.5f}..{geom.lat.max():.5f}) lies "
                f"wholly off the costmap {grid.bounds} ({grid.crs.name}): give the route "
                "planned on this costmap"
            )
    if stack is not None and not grid.overlaps(stack.grid.bounds, stack.grid.crs):
        raise InputError(
            f"the feature stack {stack.grid.bounds} ({stack.grid.crs.name}) lies wholly off "
            f"the costmap {grid.bounds} ({grid.crs.name}): give this site's stack"
        )


def export_all(
    costmap: Raster,
    out_dir: PathLike,
    route: Mapping[str, Any] | None = None,
    *,
    stack: Raster | None = None,
    image: Raster | None = None,
    crs: Any = None,
    nav2_mode: Mode = "raw",
    cost_range: tuple[float, float] | None = None,
    lethal_cost: float | None = None,
    frame: Frame = "utm",
    title: str = "Trailblazer",
    attribution: str | None = None,
    pictures: bool = True,
    overwrite: bool = False,
) -> dict[str, Path]:
    """Write every export of a site into ``out_dir`` (created if missing).

    Parameters
    ----------
    costmap : Raster
        Band ``cost`` on the site's UTM grid.
    out_dir : path-like
    route : dict, optional
        Route FeatureCollection (WGS 84); without it only the costmap exports are written.
    stack : Raster, optional
        Feature stack on any grid: its ``height`` band gives the hillshade,
        ``semantic`` a map layer.
    image : Raster, optional
        RGB imagery (picture background and map layer).
    crs : CRS-like, optional
        CRS of the GeoPackage and CSV; default the costmap's (the site's UTM zone).
    nav2_mode, cost_range, lethal_cost, frame
        See :func:`trailblazer.export.nav2.write_nav2_map`.
    title, attribution
        Picture/page title; data attribution shown on the HTML map.
    pictures : bool
        Also write ``route.png`` and ``map.html``.
    overwrite : bool
        Replace existing files (otherwise an existing one stops the export before
        anything is written).

    Returns
    -------
    dict of str to Path
        Keys of :data:`EXPORT_NAMES` (plus ``nav2_image``) that were written.

    Raises
    ------
    OutputExistsError
        If an output exists and ``overwrite`` is false (nothing is written).
    OutputWriteError
        If a file cannot be written (disk full, file size limit, read-only folder): the
        previous exports are unchanged.
    """

    check_on_costmap(costmap, route, stack)
    with made_folder(out_dir) as out:  # a failure leaves no empty folder behind
        exporter = _Exporter(
            costmap=costmap,
            route=route,
            paths=_export_paths(
                out, nav2_mode, route=route, pictures=pictures, overwrite=overwrite
            ),
            stack=stack,
            image=image,
            site_crs=_projected_crs(crs, costmap),
            nav2_mode=nav2_mode,
            cost_range=cost_range,
            lethal_cost=lethal_cost,
            frame=frame,
            title=title,
            attribution=attribution,
            pictures=pictures,
        )
        with StagedOutputs(out, "exports") as staging:
            written = staging.commit(exporter.write(staging.path), overwrite=overwrite)
        log.info("wrote %d export files into %s", len(written), out)
        return written


@dataclass
class _Exporter:
    """The files of one :func:`export_all` call, written in turn into a staging folder.

    Attributes
    ----------
    costmap, route
        What is exported (see :func:`export_all`).
    paths : dict of str to Path
        Where (from :func:`_export_paths`); :meth:`write` moves them into its folder.
    stack, image, site_crs, nav2_mode, cost_range, lethal_cost, frame, title, attribution
        The options of :func:`export_all`, checked (``site_crs`` from :func:`_projected_crs`).
    pictures : bool
        See :func:`export_all`.
    written : dict of str to Path
        Each file, as soon as it is written.
    """

    costmap: Raster
    route: Mapping[str, Any] | None
    paths: dict[str, Path]
    stack: Raster | None
    image: Raster | None
    site_crs: Any
    nav2_mode: Mode
    cost_range: tuple[float, float] | None
    lethal_cost: float | None
    frame: Frame
    title: str
    attribution: str | None
    pictures: bool
    overwrite: bool = True  # the staging folder starts empty
    written: dict[str, Path] = field(default_factory=dict)

    def write(self, folder: Path) -> dict[str, Path]:
        """Write every file into ``folder`` (a staging folder: a failure leaves it to go).

        Returns
        -------
        dict of str to Path
            What was written (see :func:`export_all`), in ``folder``.
        """
        self.paths = {k: folder / p.name for k, p in self.paths.items()}
        self._costmap_files()
        if self.route is not None:
            self._route_files(self.route)
        if self.pictures:
            self._pictures()
        return self.written

    def _costmap_files(self) -> None:
        """Write the COG, the Nav2 map and the OccupancyGrid JSON."""
        w, paths, overwrite = self.written, self.paths, self.overwrite
        w["costmap_cog"] = write_costmap_cog(
            self.costmap, paths["costmap_cog"], overwrite=overwrite
        )
        occ = occupancy_from_costmap(
            self.costmap, cost_range=self.cost_range, lethal_cost=self.lethal_cost
        )
        w["nav2_yaml"], w["nav2_image"] = write_nav2_map(
            occ, paths["nav2_yaml"], mode=self.nav2_mode, frame=self.frame, overwrite=overwrite
        )
        w["occupancy_json"] = write_occupancy_json(
            occ, paths["occupancy_json"], frame=self.frame, overwrite=overwrite
        )

    def _route_files(self, route: Mapping[str, Any]) -> None:
        """Write the route as GeoJSON, GeoPackage, CSV (route and waypoints), KML and GPX."""
        w, paths, overwrite, crs = self.written, self.paths, self.overwrite, self.site_crs
        w["route_geojson"] = write_route_geojson(route, paths["route_geojson"], overwrite=overwrite)
        w["route_gpkg"] = write_route_gpkg(route, paths["route_gpkg"], crs=crs, overwrite=overwrite)
        w["route_csv"], w["waypoints_csv"] = write_route_csv(
            route,
            paths["route_csv"],
            crs=crs,
            waypoints_path=paths["waypoints_csv"],
            overwrite=overwrite,
        )
        w["route_kml"] = write_route_kml(
            route, paths["route_kml"], name=self.title, overwrite=overwrite
        )
        w["route_gpx"] = write_route_gpx(
            route, paths["route_gpx"], name=self.title, overwrite=overwrite
        )

    def _pictures(self) -> None:
        """Write the route picture (over the imagery or the hillshade) and the HTML map."""
        stack = self.stack
        height = stack.select(["height"]) if stack is not None and "height" in stack else None
        writers = {
            "route_png": partial(write_route_figure, height=height),
            "map_html": partial(write_html_map, stack=stack, attribution=self.attribution),
        }
        for key, write in writers.items():
            self.written[key] = write(
                self.costmap,
                self.route,
                self.paths[key],
                image=self.image,
                title=self.title,
                overwrite=self.overwrite,
            )
