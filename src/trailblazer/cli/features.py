"""``trailblazer features``: build the georeferenced feature stack of a site."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from trailblazer.cli.app import GEOTIFF_SUFFIXES, app, check_suffix

if TYPE_CHECKING:
    from trailblazer.grid import GridSpec
    from trailblazer.raster import Raster
    from trailblazer.stack import FeatureInputs

log = logging.getLogger(__name__)

LidarCrsOpt = Annotated[
    str | None,
    typer.Option(
        "--lidar-crs",
        help="CRS of LiDAR files whose header has none: EPSG:N, WKT/PROJ text, or a .wkt/.prj "
        "file.",
    ),
]
ImageOpt = Annotated[
    Path | None,
    typer.Option(
        "--image",
        help="Georeferenced RGB(+NIR) image (GeoTIFF, or JPEG + world file): adds the bands "
        "red, green, blue (and nir), area-averaged and scaled 0-1 by data type (uint8 / 255, "
        "uint16 / 65535, float as reflectance). Alone it makes an imagery-only stack.",
    ),
]
SegmenterOpt = Annotated[
    Path | None,
    typer.Option(
        "--segmenter", help="SegFormer model directory: segment --image for the land cover."
    ),
]
OsmOpt = Annotated[
    Path | None,
    typer.Option("--osm", help="OpenStreetMap extract (.osm, .osm.gz, .osm.bz2, .osm.pbf)."),
]
OsmClassesOpt = Annotated[
    Path | None,
    typer.Option("--osm-classes", help="TOML table overriding the OSM → semantic class table."),
]
GridCrsOpt = Annotated[
    str,
    typer.Option(
        "--crs",
        help="Grid CRS: 'auto' (the WGS 84 UTM zone of the site's centre) or EPSG:N.",
    ),
]
BoundsOpt = Annotated[
    tuple[float, float, float, float] | None,
    typer.Option("--bounds", help="MINX MINY MAXX MAXY of the area (default: the inputs' extent)."),
]
BoundsCrsOpt = Annotated[
    str | None,
    typer.Option(
        "--bounds-crs", help="CRS of --bounds (default: the grid CRS; EPSG:4326 for lon/lat)."
    ),
]
IntensityMaxOpt = Annotated[
    float | None,
    typer.Option(
        "--intensity-max",
        help="Raw intensity that maps to 1 (default: the survey's observed maximum).",
    ),
]
PreviewOpt = Annotated[
    Path | None,
    typer.Option("--preview", help="Also write a PNG of the four layers side by side."),
]


# --lidar, --dem and --resolution keep the ``= typer.Option(...)`` form: a list default
# would be a mutable default (ruff B006), and a required Annotated option cannot follow
# the optional ones without reordering the options.
@app.command("features")
def features_cmd(
    output: Annotated[Path, typer.Option("-o", "--output", help="Feature stack GeoTIFF to write.")],
    lidar: list[Path] = typer.Option(
        [], "--lidar", help="LAS/LAZ tile; repeat for several tiles (merged seamlessly)."
    ),
    lidar_crs: LidarCrsOpt = None,
    dem: list[Path] = typer.Option(
        [],
        "--dem",
        help="DEM (GeoTIFF, SRTM .hgt/.hgt.zip); repeat for several. Fills height "
        "and slope where there is no LiDAR.",
    ),
    image: ImageOpt = None,
    segmenter: SegmenterOpt = None,
    osm: OsmOpt = None,
    osm_classes: OsmClassesOpt = None,
    resolution: float = typer.Option(..., "--resolution", help="Cell size in metres (> 0)."),
    crs: GridCrsOpt = "auto",
    bounds: BoundsOpt = None,
    bounds_crs: BoundsCrsOpt = None,
    intensity_max: IntensityMaxOpt = None,
    preview: PreviewOpt = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace existing outputs.")
    ] = False,
) -> None:
    """Build the feature stack of a site: semantic, height, slope, intensity and more.

    Reads LiDAR tiles, DEMs, imagery and OpenStreetMap onto one grid and writes a
    multi-band GeoTIFF (bands: semantic, height, slope, intensity, landcover, roads,
    tracks, paths, waterways, buildings, density, valid; then red, green, blue[, nir]
    with --image). Without --dem or --lidar, height, slope and intensity are NaN and
    tagged not measured.
    """
    from trailblazer.io.atomic import check_output
    from trailblazer.io.figures import save_figure
    from trailblazer.io.geotiff import write_raster
    from trailblazer.stack import FeatureInputs, site_grid

    check_suffix(output, GEOTIFF_SUFFIXES, "a feature stack GeoTIFF")
    check_output(output, overwrite)
    if preview is not None:
        check_suffix(preview, (".png",), "a preview picture")
        check_output(preview, overwrite)
    from trailblazer.io.crs import crs_from_user

    inputs = FeatureInputs(
        lidar=lidar,
        lidar_crs=crs_from_user(lidar_crs, what="--lidar-crs") if lidar_crs else None,
        dem=dem,
        image=image,
        osm=osm,
        osm_classes=osm_classes,
        segmenter=segmenter,
        intensity_range=(0.0, intensity_max) if intensity_max is not None else None,
    )
    grid = site_grid(inputs, resolution, crs, bounds, bounds_crs)
    log.info("grid: %r", grid)
    stack = _build_stack(inputs, grid, show_bar=bool(lidar))
    write_raster(stack, output, overwrite=overwrite)
    log.info(
        "wrote %s (%d × %d cells, semantic from %s)",
        output,
        *grid.shape,
        stack.tags.get("semantic_source"),
    )
    if preview is not None:
        from trailblazer.viz.preview import feature_preview

        save_figure(feature_preview(stack, title=output.name), preview, overwrite=overwrite)
        log.info("wrote %s", preview)


def _build_stack(inputs: FeatureInputs, grid: GridSpec, *, show_bar: bool) -> Raster:
    """The feature stack, with a progress bar of the LiDAR points read when ``show_bar``."""
    from tqdm import tqdm

    from trailblazer.stack import build_feature_stack

    bar = tqdm(unit=" pts", unit_scale=True, desc="LiDAR", disable=not show_bar, leave=False)

    def progress(stage: str, n: int) -> None:
        bar.update(n)

    try:
        return build_feature_stack(inputs, grid, progress=progress)
    finally:
        bar.close()
