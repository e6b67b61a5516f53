"""``trailblazer features``: build the georeferenced feature stack of a site."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from trailblazer.cli.app import app

log = logging.getLogger(__name__)


@app.command("features")
def features_cmd(
    output: Path = typer.Option(..., "-o", "--output", help="Feature stack GeoTIFF to write."),
    lidar: list[Path] = typer.Option(
        [], "--lidar", help="LAS/LAZ tile; repeat for several tiles (merged seamlessly)."
    ),
    lidar_crs: str | None = typer.Option(
        None,
        "--lidar-crs",
        help="CRS of LiDAR files whose header has none: EPSG:N, WKT/PROJ text, or a .wkt/.prj "
        "file.",
    ),
    dem: list[Path] = typer.Option(
        [],
        "--dem",
        help="DEM (GeoTIFF, SRTM .hgt/.hgt.zip); repeat for several. Fills height "
        "and slope where there is no LiDAR.",
    ),
    image: Path | None = typer.Option(
        None, "--image", help="Georeferenced RGB(+NIR) image (GeoTIFF, or JPEG + world file)."
    ),
    segmenter: Path | None = typer.Option(
        None, "--segmenter", help="SegFormer model directory: segment --image for the land cover."
    ),
    osm: Path | None = typer.Option(
        None, "--osm", help="OpenStreetMap extract (.osm, .osm.gz, .osm.bz2, .osm.pbf)."
    ),
    osm_classes: Path | None = typer.Option(
        None, "--osm-classes", help="TOML table overriding the OSM → semantic class table."
    ),
    resolution: float = typer.Option(..., "--resolution", help="Cell size in metres (> 0)."),
    crs: str = typer.Option(
        "auto",
        "--crs",
        help="Grid CRS: 'auto' (the WGS 84 UTM zone of the site's centre) or EPSG:N.",
    ),
    bounds: tuple[float, float, float, float] | None = typer.Option(
        None, "--bounds", help="MINX MINY MAXX MAXY of the area (default: the inputs' extent)."
    ),
    bounds_crs: str | None = typer.Option(
        None, "--bounds-crs", help="CRS of --bounds (default: the grid CRS; EPSG:4326 for lon/lat)."
    ),
    intensity_max: float | None = typer.Option(
        None,
        "--intensity-max",
        help="Raw intensity that maps to 1 (default: the survey's observed maximum).",
    ),
    preview: Path | None = typer.Option(
        None, "--preview", help="Also write a PNG of the four layers side by side."
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing outputs."),
) -> None:
    """Build the feature stack of a site: semantic, height, slope, intensity and more.

    Reads LiDAR tiles, DEMs, imagery and OpenStreetMap onto one grid and writes a
    multi-band GeoTIFF (bands: semantic, height, slope, intensity, landcover, roads,
    tracks, paths, waterways, buildings, density, valid).
    """
    from trailblazer.io.atomic import check_output
    from trailblazer.io.figures import save_figure
    from trailblazer.io.geotiff import write_raster
    from trailblazer.stack import FeatureInputs, build_feature_stack, site_grid

    check_output(output, overwrite)
    if preview is not None:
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
    from tqdm import tqdm

    bar = tqdm(unit=" pts", unit_scale=True, desc="LiDAR", disable=not lidar, leave=False)

    def progress(stage: str, n: int) -> None:
        bar.update(n)

    try:
        stack = build_feature_stack(inputs, grid, progress=progress)
    finally:
        bar.close()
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
