"""``trailblazer costmap``: a learned costmap GeoTIFF from a feature stack."""

from __future__ import annotations

from pathlib import Path

import typer

from trailblazer.cli.app import GEOTIFF_SUFFIXES, app, check_suffix


@app.command("costmap")
def costmap(
    features: Path = typer.Option(
        ...,
        "--features",
        "-f",
        help="Feature stack GeoTIFF (trailblazer features) with the bands the model reads.",
    ),
    output: Path = typer.Option(..., "--output", "-o", help="Costmap GeoTIFF to write."),
    model: str = typer.Option(
        None, "--model", "-m", help="Shipped model name or model file (default: 'sim')."
    ),
    tile: int = typer.Option(512, "--tile", min=1, help="Tile side in cells for large inputs."),
    overlap: int = typer.Option(32, "--overlap", min=0, help="Tile overlap in cells."),
    keep_lethal: bool = typer.Option(
        False,
        "--keep-lethal",
        help="Do not make lethal semantic classes and cells "
        "steeper than the model's slope limit impassable.",
    ),
    unknown_cost: float | None = typer.Option(
        None,
        "--unknown-cost",
        help="Cost of cells with no terrain or semantic data (LiDAR voids, no DEM); "
        "default: impassable.",
    ),
    overwrite: bool = typer.Option(False, "--overwrite"),
) -> None:
    """Predict a costmap on the features' grid (inf = impassable).

    The model reads the stack bands its file names (default model: semantic, height,
    slope, intensity); a model trained at another cell size gets its inputs resampled
    to that size and the costmap back to the stack's grid.
    """
    from trailblazer.errors import BandError, InputFileError
    from trailblazer.io.atomic import check_output
    from trailblazer.io.geotiff import read_raster, write_raster
    from trailblazer.models.predict import predict_costmap

    check_suffix(output, GEOTIFF_SUFFIXES, "a costmap GeoTIFF")
    check_output(output, overwrite)
    # The whole stack, read as the site pipeline's costmap stage reads it: the model picks its
    # bands, and the intensity stand-in sees the roads/tracks/paths bands.
    stack = read_raster(features)
    try:
        costmap = predict_costmap(
            stack,
            model,
            tile=tile,
            overlap=overlap,
            keep_lethal=keep_lethal,
            unknown_cost=unknown_cost,
            source=features,
        )
    except BandError as exc:
        raise InputFileError(
            features, f"not a feature stack ({exc.args[0]}): make one with trailblazer features"
        ) from None
    write_raster(costmap, output, overwrite=overwrite)
