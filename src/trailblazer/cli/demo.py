"""``trailblazer demo``: run the product on the real demo site shipped with the package."""

from __future__ import annotations

import logging
from pathlib import Path

import typer

from trailblazer.cli.app import app

log = logging.getLogger(__name__)


@app.command("demo")
def demo_cmd(
    out: Path = typer.Argument(Path("demo_out"), help="Folder for the demo's outputs."),
) -> None:
    """Run the shipped North Bayreuth site end to end: features, costmap, a route, every export."""
    from trailblazer.site.demo import run_demo

    written = run_demo(out)
    typer.echo(f"Demo outputs in {out.resolve()}:")
    for p in written:
        typer.echo(f"  {p}")
