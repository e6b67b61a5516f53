"""``trailblazer export ...``: write a costmap and a route in the formats other tools read."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from trailblazer.cli.app import (
    GEOTIFF_SUFFIXES,
    HTML_SUFFIXES,
    JSON_SUFFIXES,
    PICTURE_SUFFIXES,
    app,
    check_output_file,
    check_suffix,
)

log = logging.getLogger(__name__)

export_app = typer.Typer(
    help="Export a costmap and a route: Cloud-Optimised GeoTIFF, GeoJSON, GeoPackage, CSV, "
    "KML, GPX, Nav2/ROS map_server maps, OccupancyGrid JSON, pictures and a self-contained "
    "HTML map.",
    no_args_is_help=True,
)
app.add_typer(export_app, name="export")

_OVERWRITE = typer.Option(False, "--overwrite", help="Replace existing outputs.")
_COSTMAP = typer.Argument(..., help="Costmap GeoTIFF.")
_ROUTE = typer.Option(None, "--route", help="Route GeoJSON.")
_PICTURE_TITLE = typer.Option(None, "--title", help="Picture title.")
_BAND = typer.Option(
    None, "--band", help="Cost band of the costmap GeoTIFF (default: its only band, or cost)."
)
_MODE = typer.Option(
    "raw",
    "--mode",
    help="map_server mode: raw (PGM, exact 0–100 and −1), scale (PNG with "
    "alpha, exact), trinary (PGM, free/occupied/unknown).",
)
_COST_RANGE = typer.Option(
    None,
    "--cost-range",
    help="LO HI: costs mapped to occupancy 0 and 99 (default: the costmap's finite min and max).",
)
_LETHAL = typer.Option(None, "--lethal-cost", help="Costs at or above it become occupancy 100.")
_FRAME = typer.Option(
    "utm",
    "--frame",
    help="Map frame: utm (origin in UTM metres) or local (origin 0,0; the UTM "
    "offset recorded in the YAML comments / JSON).",
)


def _choice(value: str, allowed: tuple[str, ...], option: str) -> Any:
    from trailblazer.errors import InputError

    if value not in allowed:
        raise InputError(f"{option} must be one of {list(allowed)}, got {value!r}")
    return value


_MODES = ("raw", "scale", "trinary")
_FRAMES = ("utm", "local")


def _read_costmap(path: Path, band: str | None) -> Any:
    """The costmap GeoTIFF with its cost band (``band``, its only band, or ``cost``: the
    planner's rule) named ``cost``."""
    from trailblazer.errors import InputError, InputFileError
    from trailblazer.io.geotiff import read_raster
    from trailblazer.planning.search import cost_band
    from trailblazer.raster import Raster

    r = read_raster(path, masked_to_nan=True)
    try:
        name = cost_band(r, band)
    except InputError as exc:
        raise InputFileError(path, f"{exc} (use --band)") from None
    if name not in r.band_names:
        raise InputFileError(path, f"no band {name!r}; bands are {r.band_names} (use --band)")
    r = r.select([name])
    return Raster(r.data.astype("float32"), r.grid, ("cost",), float("nan"), r.tags)


def _read_stack(path: Path | None) -> Any:
    if path is None:
        return None
    from trailblazer.io.geotiff import read_raster

    r = read_raster(path, masked_to_nan=True)
    keep = [b for b in ("semantic", "height") if b in r.band_names]
    return r.select(keep) if keep else None


def _read_image(path: Path | None, grid: Any) -> Any:
    if path is None:
        return None
    from trailblazer.io.imagery import read_image

    return read_image(path, grid=grid)


def _route(path: Path | None) -> Any:
    if path is None:
        return None
    from trailblazer.io.route_geojson import read_route_geojson

    return read_route_geojson(path)


def _echo(paths: Any) -> None:
    items = (
        paths.values()
        if isinstance(paths, dict)
        else (paths if isinstance(paths, (list, tuple)) else [paths])
    )
    for p in items:
        typer.echo(str(p))


def _write_occupancy(
    writer: Callable[..., Any],
    costmap: Path,
    output: Path,
    band: str | None,
    cost_range: tuple[float, float] | None,
    lethal_cost: float | None,
    frame: str,
    overwrite: bool,
    *,
    mode: str | None = None,
    **options: Any,
) -> None:
    """The body of ``export nav2`` and ``export occupancy``: ``writer`` on the cost band.

    The output is checked first, then the costmap read, then ``--mode`` (when given) and
    ``--frame``; ``options`` go to ``writer`` as they are.
    """
    from trailblazer.io.atomic import check_output

    check_output(output, overwrite)
    cost = _read_costmap(costmap, band)
    if mode is not None:
        options["mode"] = _choice(mode, _MODES, "--mode")
    options["frame"] = _choice(frame, _FRAMES, "--frame")
    _echo(
        writer(
            cost,
            output,
            cost_range=cost_range,
            lethal_cost=lethal_cost,
            overwrite=overwrite,
            **options,
        )
    )


@export_app.command("cog")
def cog_cmd(
    costmap: Path = _COSTMAP,
    output: Path = typer.Option(..., "-o", "--output", help="Cloud-Optimised GeoTIFF to write."),
    band: str | None = _BAND,
    overwrite: bool = _OVERWRITE,
) -> None:
    """Write the cost band as a Cloud-Optimised GeoTIFF (NaN nodata, inf impassable)."""
    from trailblazer.export.bundle import write_costmap_cog

    check_output_file(output, GEOTIFF_SUFFIXES, "a Cloud-Optimised GeoTIFF", overwrite)
    _echo(write_costmap_cog(_read_costmap(costmap, band), output, overwrite=overwrite))


@export_app.command("route")
def route_cmd(
    route: Path = typer.Argument(..., help="Route GeoJSON (from trailblazer plan)."),
    output: Path = typer.Option(
        ...,
        "-o",
        "--output",
        help="File to write; the format follows the suffix: .geojson, "
        ".gpkg, .csv (plus <stem>_waypoints.csv), .kml, .gpx.",
    ),
    crs: str | None = typer.Option(
        None,
        "--crs",
        help="Projected CRS of .gpkg/.csv (default: the route's costmap's, else its UTM zone).",
    ),
    max_route_points: int = typer.Option(
        250,
        "--max-route-points",
        help=".gpx: most points of the route (<rte>); many GPS units take 250.",
    ),
    overwrite: bool = _OVERWRITE,
) -> None:
    """Write a route and its waypoints as GeoJSON, GeoPackage, CSV, KML or GPX."""
    from trailblazer.errors import InputError
    from trailblazer.export import route as er
    from trailblazer.io.atomic import check_output

    check_output(output, overwrite)
    r = _route(route)
    suffix = output.suffix.lower()
    if suffix in (".geojson", ".json"):
        _echo(er.write_route_geojson(r, output, overwrite=overwrite))
    elif suffix == ".gpkg":
        _echo(er.write_route_gpkg(r, output, crs=crs, overwrite=overwrite))
    elif suffix == ".csv":
        _echo(er.write_route_csv(r, output, crs=crs, overwrite=overwrite))
    elif suffix == ".kml":
        _echo(er.write_route_kml(r, output, overwrite=overwrite))
    elif suffix == ".gpx":
        _echo(er.write_route_gpx(r, output, max_route_points=max_route_points, overwrite=overwrite))
    else:
        raise InputError(
            f"{output}: unknown route format {suffix!r}; use .geojson, .gpkg, .csv, .kml or .gpx"
        )


@export_app.command("nav2")
def nav2_cmd(
    costmap: Path = _COSTMAP,
    output: Path = typer.Option(..., "-o", "--output", help="map YAML to write (image beside)."),
    mode: str = _MODE,
    cost_range: tuple[float, float] | None = _COST_RANGE,
    lethal_cost: float | None = _LETHAL,
    frame: str = _FRAME,
    band: str | None = _BAND,
    overwrite: bool = _OVERWRITE,
) -> None:
    """Write a Nav2/ROS map_server map (YAML + PGM/PNG) whose cells load as 0–100 and −1."""
    from trailblazer.export.nav2 import write_nav2_map

    args = (costmap, output, band, cost_range, lethal_cost, frame, overwrite)
    _write_occupancy(write_nav2_map, *args, mode=mode)


@export_app.command("occupancy")
def occupancy_cmd(
    costmap: Path = _COSTMAP,
    output: Path = typer.Option(..., "-o", "--output", help="JSON file to write."),
    cost_range: tuple[float, float] | None = _COST_RANGE,
    lethal_cost: float | None = _LETHAL,
    frame: str = _FRAME,
    frame_id: str = typer.Option("map", "--frame-id", help="header.frame_id."),
    band: str | None = _BAND,
    overwrite: bool = _OVERWRITE,
) -> None:
    """Write the nav_msgs/OccupancyGrid fields as JSON (for users without ROS)."""
    from trailblazer.export.nav2 import write_occupancy_json

    check_suffix(output, JSON_SUFFIXES, "OccupancyGrid JSON")
    args = (costmap, output, band, cost_range, lethal_cost, frame, overwrite)
    _write_occupancy(write_occupancy_json, *args, frame_id=frame_id)


@export_app.command("figure")
def figure_cmd(
    costmap: Path = _COSTMAP,
    output: Path = typer.Option(..., "-o", "--output", help="Picture to write (.png, .pdf, .svg)."),
    route: Path | None = typer.Option(None, "--route", help="Route GeoJSON to draw."),
    stack: Path | None = typer.Option(
        None, "--stack", help="Feature stack GeoTIFF: its height band gives the hillshade."
    ),
    image: Path | None = typer.Option(
        None, "--image", help="RGB imagery as the background instead of the hillshade."
    ),
    title: str | None = _PICTURE_TITLE,
    band: str | None = _BAND,
    overwrite: bool = _OVERWRITE,
) -> None:
    """Draw the costmap and the route over a hillshade or the imagery, waypoints numbered."""
    from trailblazer.export.bundle import write_route_figure

    check_output_file(output, PICTURE_SUFFIXES, "a picture", overwrite)
    cm = _read_costmap(costmap, band)
    st = _read_stack(stack)
    height = st.select(["height"]) if st is not None and "height" in st.band_names else None
    _echo(
        write_route_figure(
            cm,
            _route(route),
            output,
            height=height,
            image=_read_image(image, cm.grid),
            title=title,
            overwrite=overwrite,
        )
    )


@export_app.command("curves")
def curves_cmd(
    log_csv: Path = typer.Argument(..., help="Training log CSV (epoch, train_loss, val_loss)."),
    output: Path = typer.Option(..., "-o", "--output", help="Picture to write."),
    title: str | None = _PICTURE_TITLE,
    overwrite: bool = _OVERWRITE,
) -> None:
    """Draw training curves from a training log."""
    from trailblazer.export.curves import write_training_curves

    check_suffix(output, PICTURE_SUFFIXES, "a picture")
    _echo(write_training_curves(log_csv, output, title=title, overwrite=overwrite))


@export_app.command("html")
def html_cmd(
    costmap: Path = _COSTMAP,
    output: Path = typer.Option(..., "-o", "--output", help="HTML page to write."),
    route: Path | None = _ROUTE,
    stack: Path | None = typer.Option(
        None, "--stack", help="Feature stack GeoTIFF (hillshade and semantic layers)."
    ),
    image: Path | None = typer.Option(None, "--image", help="RGB imagery layer."),
    title: str = typer.Option("Trailblazer", "--title", help="Page title."),
    attribution: str | None = typer.Option(
        None, "--attribution", help="Data attribution shown on the map."
    ),
    band: str | None = _BAND,
    overwrite: bool = _OVERWRITE,
) -> None:
    """Write a self-contained HTML map (Leaflet inlined, no network needed to view it)."""
    from trailblazer.export.bundle import write_html_map

    check_output_file(output, HTML_SUFFIXES, "an HTML map", overwrite)
    cm = _read_costmap(costmap, band)
    _echo(
        write_html_map(
            cm,
            _route(route),
            output,
            stack=_read_stack(stack),
            image=_read_image(image, cm.grid),
            title=title,
            attribution=attribution,
            overwrite=overwrite,
        )
    )


@export_app.command("all")
def all_cmd(
    costmap: Path = _COSTMAP,
    out_dir: Path = typer.Option(..., "-o", "--output", help="Folder to write into (created)."),
    route: Path | None = _ROUTE,
    stack: Path | None = typer.Option(None, "--stack", help="Feature stack GeoTIFF."),
    image: Path | None = typer.Option(None, "--image", help="RGB imagery."),
    crs: str | None = typer.Option(
        None, "--crs", help="CRS of the GeoPackage/CSV (default: the costmap's)."
    ),
    mode: str = _MODE,
    cost_range: tuple[float, float] | None = _COST_RANGE,
    lethal_cost: float | None = _LETHAL,
    frame: str = _FRAME,
    title: str = typer.Option("Trailblazer", "--title", help="Picture and page title."),
    attribution: str | None = typer.Option(None, "--attribution", help="Data attribution."),
    no_pictures: bool = typer.Option(False, "--no-pictures", help="Skip route.png and map.html."),
    band: str | None = _BAND,
    overwrite: bool = _OVERWRITE,
) -> None:
    """Write every export of a site into one folder."""
    from trailblazer.export.bundle import export_all

    cm = _read_costmap(costmap, band)
    written = export_all(
        cm,
        out_dir,
        _route(route),
        stack=_read_stack(stack),
        image=_read_image(image, cm.grid),
        crs=crs,
        nav2_mode=_choice(mode, _MODES, "--mode"),
        cost_range=cost_range,
        lethal_cost=lethal_cost,
        frame=_choice(frame, _FRAMES, "--frame"),
        title=title,
        attribution=attribution,
        pictures=not no_pictures,
        overwrite=overwrite,
    )
    typer.echo(f"wrote {len(written)} files into {out_dir}:")
    _echo(written)
