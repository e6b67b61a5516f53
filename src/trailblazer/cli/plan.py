"""``trailblazer plan`` and ``trailblazer update`` commands (no torch is imported)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from trailblazer.cli.app import (
    GEOJSON_SUFFIXES,
    GEOTIFF_SUFFIXES,
    app,
    check_output_file,
)

log = logging.getLogger("trailblazer.plan")

BandOpt = Annotated[str | None, typer.Option("--band", help="Cost band of a multi-band costmap.")]
MethodOpt = Annotated[str, typer.Option("--method", help="auto, astar or dijkstra (all exact).")]
PlannerOpt = Annotated[
    str,
    typer.Option(
        "--planner",
        help="exact (the whole costmap in memory), hierarchical (coarse plan, then exact in a "
        "corridor; reads the file by window, for maps larger than memory) or auto (exact when "
        "it fits in memory).",
    ),
]


@app.command("plan")
def plan_cmd(
    costmap: Annotated[Path, typer.Option("--costmap", help="Costmap GeoTIFF (projected CRS).")],
    waypoints: Annotated[
        Path,
        typer.Option(
            "--waypoints", help="Waypoints: .csv (x,y or lon,lat) or .geojson (WGS 84 points)."
        ),
    ],
    output: Annotated[Path, typer.Option("--output", "-o", help="Route GeoJSON to write.")],
    waypoints_crs: Annotated[
        str | None,
        typer.Option("--waypoints-crs", help="CRS of CSV x,y columns (default: the costmap's)."),
    ] = None,
    band: BandOpt = None,
    snap: Annotated[
        float | None,
        typer.Option(
            "--snap",
            metavar="RADIUS_M",
            help="Move waypoints on impassable cells to the nearest "
            "passable cell within this radius (metres).",
        ),
    ] = None,
    method: MethodOpt = "auto",
    connectivity: Annotated[int, typer.Option("--connectivity", help="8 or 4.")] = 8,
    simplify: Annotated[
        float | None,
        typer.Option(
            "--simplify",
            metavar="SPACING_M",
            help="Also write sparse vehicle waypoints about this far apart.",
        ),
    ] = None,
    unknown_cost: Annotated[
        float | None,
        typer.Option(
            "--unknown-cost",
            help="Cost of the costmap's no-data cells (default: impassable).",
        ),
    ] = None,
    planner: PlannerOpt = "auto",
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing output.")
    ] = False,
) -> None:
    """Plan a minimum-cost route through waypoints on a costmap and write it as GeoJSON."""
    from trailblazer.export.route import write_route_geojson
    from trailblazer.io.waypoints import read_waypoints
    from trailblazer.planning.route_file import plan_route_file

    check_output_file(output, GEOJSON_SUFFIXES, "a route GeoJSON", overwrite)
    wp = read_waypoints(waypoints, waypoints_crs)
    planned = plan_route_file(
        costmap,
        wp.xy,
        planner=planner,
        band=band,
        crs=wp.crs,
        snap_radius_m=snap,
        connectivity=connectivity,
        method=method,
        names=wp.names,
        unknown_cost=unknown_cost,
        simplify_m=simplify,
    )
    route = planned.route
    write_route_geojson(
        route, output, overwrite=overwrite, names=wp.names, vehicle_waypoints=planned.vehicle
    )
    for s in route.snaps:
        typer.echo(
            f"{wp.names[s.waypoint]} snapped {s.distance_m:.2f} m to a passable cell", err=True
        )
    typer.echo(
        f"{output}: {len(route.legs)} leg(s), cost {route.cost:.6g}, {route.length_m:.1f} m "
        f"({planned.planner} planner)",
        err=True,
    )


@app.command("update")
def update_cmd(
    costmap: Annotated[Path, typer.Option("--costmap", help="Costmap GeoTIFF to update.")],
    observation: Annotated[
        Path,
        typer.Option(
            "--observation",
            help="Local costmap (.tif); impassable polygons (.geojson, WGS 84); or a site's "
            "observations.geojson (impassable, scale, clear: as `trailblazer serve` writes).",
        ),
    ],
    output: Annotated[Path, typer.Option("--output", "-o", help="Updated costmap GeoTIFF.")],
    rule: Annotated[str, typer.Option("--rule", help="replace, max or blend.")] = "replace",
    confidence: Annotated[
        float, typer.Option("--confidence", help="Blend weight in [0, 1].")
    ] = 1.0,
    band: BandOpt = None,
    waypoints: Annotated[
        Path | None,
        typer.Option("--waypoints", help="Replan these waypoints on the updated costmap."),
    ] = None,
    waypoints_crs: Annotated[
        str | None, typer.Option("--waypoints-crs", help="CRS of CSV x,y columns.")
    ] = None,
    route: Annotated[
        Path | None, typer.Option("--route", help="Replanned route GeoJSON to write.")
    ] = None,
    snap: Annotated[
        float | None,
        typer.Option(
            "--snap", metavar="RADIUS_M", help="Snap waypoints on impassable cells (metres)."
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace existing outputs.")
    ] = False,
) -> None:
    """Fuse an observation into a costmap; optionally replan a route on the result."""
    from trailblazer.errors import InputError
    from trailblazer.export.route import write_route_geojson
    from trailblazer.io.geotiff import write_raster
    from trailblazer.io.waypoints import read_waypoints
    from trailblazer.planning.incremental import update_costmap_file
    from trailblazer.planning.route import plan_route

    if (waypoints is None) != (route is None):
        raise InputError("--waypoints and --route go together")
    check_output_file(output, GEOTIFF_SUFFIXES, "an updated costmap GeoTIFF", overwrite)
    if route is not None:
        check_output_file(route, GEOJSON_SUFFIXES, "a route GeoJSON", overwrite)
    updated, n = update_costmap_file(
        costmap, observation, rule=rule, band=band, confidence=confidence
    )
    planned = None
    wp = None
    if waypoints is not None:
        wp = read_waypoints(waypoints, waypoints_crs)
        planned = plan_route(updated, wp.xy, crs=wp.crs, snap_radius_m=snap, names=wp.names)
    write_raster(updated, output, overwrite=overwrite)
    typer.echo(f"{output}: {n} cell(s) changed ({rule})", err=True)
    if planned is not None and route is not None and wp is not None:
        write_route_geojson(planned, route, overwrite=overwrite, names=wp.names)
        typer.echo(f"{route}: cost {planned.cost:.6g}, {planned.length_m:.1f} m", err=True)
