"""The Typer application every command module registers itself on.

Command modules keep their top-level imports light (no torch, no
transformers): heavy libraries are imported inside the command functions, so
that e.g. ``trailblazer plan`` never imports torch.
"""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(
    name="trailblazer",
    help="Off-road costmaps and long-range routes for ground robots from open overhead data.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


@app.callback()
def _root(
    verbose: int = typer.Option(
        0, "--verbose", "-v", count=True, help="More log output (-vv: debug)."
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Only errors."),
) -> None:
    """Trailblazer command-line interface."""
    import logging

    level = logging.ERROR if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", force=True)
    logging.captureWarnings(True)


#: File name endings of the outputs each kind of file may have.
GEOTIFF_SUFFIXES = (".tif", ".tiff")
GEOJSON_SUFFIXES = (".geojson", ".json")
PICTURE_SUFFIXES = (".png", ".pdf", ".svg")
HTML_SUFFIXES = (".html", ".htm")
JSON_SUFFIXES = (".json",)


def check_output_file(
    path: Path, suffixes: tuple[str, ...], what: str, overwrite: bool = False
) -> None:
    """Refuse an output file before any work: a name of another format (:func:`check_suffix`),
    an existing file without ``overwrite``, a folder in its place or a missing folder
    (:func:`trailblazer.io.atomic.check_output`).

    Raises
    ------
    InputError
        Naming the path and what to do.
    """
    from trailblazer.io.atomic import check_output

    check_suffix(path, suffixes, what)
    check_output(path, overwrite)


def check_suffix(path: Path, suffixes: tuple[str, ...], what: str) -> None:
    """Refuse an output whose name says another format (``-o f.png`` for a GeoTIFF).

    Raises
    ------
    InputError
        Naming the path, what it would hold and the endings allowed.
    """
    from trailblazer.errors import InputError

    if path.suffix.lower() not in suffixes:
        raise InputError(
            f"{path}: {what} would be written under a name ending in "
            f"{path.suffix or '(nothing)'!r}; name it *{' or *'.join(suffixes)}"
        )
