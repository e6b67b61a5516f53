"""``trailblazer serve``: plan and replan on the map in a browser."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from trailblazer.cli.app import app


@app.command("serve")
def serve_cmd(
    site: Annotated[Path, typer.Argument(help="Site folder `trailblazer run` has built.")],
    host: Annotated[
        str, typer.Option(help="Address to listen on; any but 127.0.0.1 needs the token.")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port (0: any free port).", min=0, max=65535)] = 8765,
    speed: Annotated[
        float, typer.Option(help="Speed on the cheapest ground, m/s (time estimates).")
    ] = 2.0,
) -> None:
    """Serve a site's planning page: click waypoints, mark areas, replan, download.

    Observations are saved to SITE/observations.geojson; `trailblazer run` applies them.
    Stop with Ctrl-C.
    """
    from trailblazer.serve.server import ServeInfo, serve_site

    def ready(info: ServeInfo) -> None:
        typer.echo(f"Trailblazer serve: open {info.url}", err=False)
        if info.token:
            typer.echo(f"token: {info.token} (every request needs it)")
        typer.echo("Ctrl-C stops the server.")

    serve_site(site, host=host, port=port, speed_mps=speed, on_ready=ready)
