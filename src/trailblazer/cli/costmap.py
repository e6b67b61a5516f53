"""``trailblazer costmap``: a learned costmap GeoTIFF from a feature stack."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path

import typer

from trailblazer.cli.app import GEOTIFF_SUFFIXES, app, check_suffix
from trailblazer.cli.features import ConnectTimeoutOpt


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
    tile: int = typer.Option(512, "--tile", min=2, help="Tile side in cells for large inputs."),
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
    block: int = typer.Option(
        1024, "--block", min=1, help="Cells per block side (a multiple of --tile is fastest)."
    ),
    workers: int | None = typer.Option(
        None, "--workers", "-j", min=1, help="Blocks on a local Dask cluster of N workers."
    ),
    scheduler: str | None = typer.Option(
        None, "--scheduler", help="Blocks on a running Dask scheduler (tcp://HOST:8786)."
    ),
    connect_timeout: ConnectTimeoutOpt = 10.0,
    threads: int | None = typer.Option(
        None, "--threads", min=1, help="torch threads per block (default: all; 1 on Dask)."
    ),
    overwrite: bool = typer.Option(False, "--overwrite"),
) -> None:
    """Predict a costmap on the features' grid (inf = impassable).

    The model reads the stack bands its file names (default model: semantic, height,
    slope, intensity); a model trained at another cell size gets its inputs resampled
    to that size and the costmap back to the stack's grid. Stack and costmap (a COG)
    are read and written block by block: bounded memory, in this process or on Dask
    (whose workers must see the stack and model at the same paths). Equal --threads give
    bitwise equal costmaps.
    """
    from trailblazer.blocks import Engine
    from trailblazer.errors import BandError, InputFileError
    from trailblazer.models.predict import predict_costmap_file

    check_suffix(output, GEOTIFF_SUFFIXES, "a costmap GeoTIFF")
    engine = Engine(workers=workers, scheduler=scheduler, connect_timeout_s=connect_timeout)
    with _block_bar() as progress:
        try:
            predict_costmap_file(
                features,
                output,
                model,
                block=block,
                tile=tile,
                overlap=overlap,
                keep_lethal=keep_lethal,
                unknown_cost=unknown_cost,
                engine=engine,
                threads=threads,
                overwrite=overwrite,
                progress=progress,
            )
        except BandError as exc:
            raise InputFileError(
                features,
                f"not a feature stack ({exc.args[0]}): make one with trailblazer features",
            ) from None


@contextlib.contextmanager
def _block_bar() -> Iterator[Callable[[int, int], None]]:
    """A progress bar of blocks done (shown on a terminal only); yields its callback."""
    from tqdm import tqdm

    with tqdm(unit="block", desc="costmap", disable=None, leave=False) as bar:

        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        yield progress
