"""``trailblazer features``: build the georeferenced feature stack of a site."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from trailblazer.cli.app import GEOTIFF_SUFFIXES, app, check_output_file

if TYPE_CHECKING:
    from trailblazer.blocks import Engine
    from trailblazer.grid import GridSpec
    from trailblazer.stack import FeatureInputs, StackOutput

log = logging.getLogger(__name__)

LidarCrsOpt = Annotated[
    str | None,
    typer.Option(
        "--lidar-crs",
        help="CRS of the LiDAR files: EPSG:N, WKT/PROJ text, or a .wkt/.prj file. Supplies one "
        "where a header has none; overrides a header's that differs (with a warning).",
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
    typer.Option(
        "--preview",
        help="Also write a PNG of the four layers side by side (whole-grid stacks only: "
        "not with --block).",
    ),
]
BlockOpt = Annotated[
    int | None,
    typer.Option(
        "--block",
        min=1,
        help="Build the stack in blocks of N × N cells (bounded memory; a tiled "
        "Cloud-Optimised GeoTIFF, the same cells as the whole grid). Default: the whole "
        "grid, or blocks of 1024 when it would not fit in memory. With a --dem as fine as "
        "the cells or finer, the stack is built on the whole grid.",
    ),
]
WorkersOpt = Annotated[
    int | None,
    typer.Option(
        "--workers", "-j", min=1, help="Run blocks on a local Dask cluster of N worker processes."
    ),
]
SchedulerOpt = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        help="Run blocks on a running Dask scheduler (tcp://HOST:8786), whose workers must "
        "see the input files at the same paths.",
    ),
]
ConnectTimeoutOpt = Annotated[
    float,
    typer.Option("--connect-timeout", min=0.1, help="Seconds to wait for --scheduler to answer."),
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
    block: BlockOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    connect_timeout: ConnectTimeoutOpt = 10.0,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace existing outputs.")
    ] = False,
) -> None:
    """Build the feature stack of a site: semantic, height, slope, intensity and more.

    Reads LiDAR tiles, DEMs, imagery and OpenStreetMap onto one grid and writes a
    multi-band GeoTIFF (bands: semantic, height, slope, intensity, landcover, roads,
    tracks, paths, waterways, buildings, density, valid; then red, green, blue[, nir]
    with --image). Without --dem or --lidar, height, slope and intensity are NaN and
    tagged not measured. With --block (or when the whole grid would not fit in
    memory) DEM + OSM stacks are built block by block, serially or on Dask workers.
    """
    from trailblazer.blocks import Engine
    from trailblazer.errors import InputError
    from trailblazer.stack import FeatureInputs, site_grid

    check_output_file(output, GEOTIFF_SUFFIXES, "a feature stack GeoTIFF", overwrite)
    if preview is not None:
        if block is not None:
            raise InputError(
                "--preview draws the whole stack in memory, which --block avoids: drop one"
            )
        check_output_file(preview, (".png",), "a preview picture", overwrite)
    engine = Engine(workers=workers, scheduler=scheduler, connect_timeout_s=connect_timeout)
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
    grid = site_grid(inputs, resolution, crs, bounds, bounds_crs, check_memory=False)
    log.info("grid: %r", grid)
    written = _write_stack(inputs, grid, output, block, engine, overwrite, show_bar=bool(lidar))
    log.info(
        "wrote %s (%d × %d cells%s, semantic from %s)",
        output,
        *grid.shape,
        f" in {written.blocks} blocks" if written.blocks else "",
        written.semantic_source,
    )
    if preview is not None:
        _save_preview(written, preview, overwrite)


def _save_preview(written: StackOutput, preview: Path, overwrite: bool) -> None:
    """Draw the stack's preview PNG (a stack built block by block has none: it logs why)."""
    from trailblazer.io.figures import save_figure
    from trailblazer.viz.preview import feature_preview

    if written.stack is None:
        log.warning("no --preview: the stack was built block by block, never whole in memory")
        return
    save_figure(
        feature_preview(written.stack, title=written.path.name), preview, overwrite=overwrite
    )
    log.info("wrote %s", preview)


def _write_stack(
    inputs: FeatureInputs,
    grid: GridSpec,
    output: Path,
    block: int | None,
    engine: Engine,
    overwrite: bool,
    *,
    show_bar: bool,
) -> StackOutput:
    """The stack written, with a bar of the LiDAR points read (``show_bar``) or of blocks."""
    from tqdm import tqdm

    from trailblazer.stack import write_feature_stack

    points = tqdm(unit=" pts", unit_scale=True, desc="LiDAR", disable=not show_bar, leave=False)
    # The block bar appears with the first block (a whole-grid stack has none).
    blocks = tqdm(unit="block", desc="features", disable=True, leave=False)

    def progress(stage: str, n: int) -> None:
        points.update(n)

    def block_progress(done: int, total: int) -> None:
        nonlocal blocks
        if blocks.disable:
            blocks = tqdm(total=total, unit="block", desc="features", disable=None, leave=False)
        blocks.update(done - blocks.n)

    try:
        return write_feature_stack(
            inputs,
            grid,
            output,
            block=block,
            engine=engine,
            overwrite=overwrite,
            progress=progress,
            block_progress=block_progress,
        )
    finally:
        points.close()
        blocks.close()
