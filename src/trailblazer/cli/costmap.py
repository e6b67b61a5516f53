"""``trailblazer costmap``: a learned costmap GeoTIFF from a feature stack."""

from __future__ import annotations

from pathlib import Path

import typer

from trailblazer.cli.app import app


@app.command("costmap")
def costmap(
    features: Path = typer.Option(
        ..., "--features", "-f", help="Feature stack GeoTIFF (semantic, height, slope, intensity)."
    ),
    output: Path = typer.Option(..., "--output", "-o", help="Costmap GeoTIFF to write."),
    model: str = typer.Option(
        None, "--model", "-m", help="Shipped model name or model file (default: 'sim')."
    ),
    tile: int = typer.Option(512, "--tile", help="Tile side in cells for large inputs."),
    overlap: int = typer.Option(32, "--overlap", help="Tile overlap in cells."),
    keep_lethal: bool = typer.Option(
        False,
        "--keep-lethal",
        help="Do not make lethal semantic classes and cells "
        "steeper than the model's slope limit impassable.",
    ),
    overwrite: bool = typer.Option(False, "--overwrite"),
) -> None:
    """Predict a costmap on the features' grid (inf = impassable)."""
    from trailblazer.io.atomic import check_output
    from trailblazer.io.geotiff import read_raster, write_raster
    from trailblazer.models.predict import predict_costmap

    check_output(output, overwrite)
    stack = read_raster(
        features, bands=["semantic", "height", "slope", "intensity"], masked_to_nan=True
    )
    write_raster(
        predict_costmap(stack, model, tile=tile, overlap=overlap, keep_lethal=keep_lethal),
        output,
        overwrite=overwrite,
    )
