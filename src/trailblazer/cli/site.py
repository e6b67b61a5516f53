"""``trailblazer site init`` and ``trailblazer run``: site projects."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from trailblazer.cli.app import app
from trailblazer.cli.features import ConnectTimeoutOpt, SchedulerOpt, WorkersOpt

site_app = typer.Typer(
    help="Site projects: a folder with a site.toml naming inputs and outputs.", no_args_is_help=True
)
app.add_typer(site_app, name="site")


@site_app.command("init")
def init_cmd(
    folder: Path = typer.Argument(..., help="Site folder to create."),
    config: Path | None = typer.Option(
        None, "--config", help="Site config (TOML) to start from; default: the demo site's."
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing site.toml."),
) -> None:
    """Create a site folder holding its site.toml."""
    from trailblazer.site.pipeline import init_site

    path = init_site(folder, config, overwrite=overwrite)
    typer.echo(f"wrote {path}; run it with: trailblazer run {folder}")


@app.command("run")
def run_cmd(
    site: Path = typer.Argument(..., help="Site folder (with site.toml) or a site config file."),
    force: bool = typer.Option(False, "--force", help="Run every stage even if unchanged."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    connect_timeout: ConnectTimeoutOpt = 10.0,
) -> None:
    """Run a site: features → costmap → route → exports, skipping unchanged stages.

    --workers / --scheduler run the blocks of the features and costmap stages on Dask (the
    files of a serial run, costs to float rounding; changing them reruns nothing).
    """
    from trailblazer.blocks import Engine
    from trailblazer.site.pipeline import run_site

    def on_stage(stage: str, what: str) -> None:
        typer.echo(f"{stage:>9}: {'running' if what == 'run' else 'unchanged, skipped'}", err=True)

    engine = Engine(workers=workers, scheduler=scheduler, connect_timeout_s=connect_timeout)
    result = run_site(site, force=force, on_stage=on_stage, engine=engine)
    if json_out:
        typer.echo(json.dumps(result.summary, indent=2, default=str))
        return
    s = result.summary
    typer.echo(
        f"site {s['site']}: ran {', '.join(s['ran']) or 'nothing'}"
        f"{'; skipped ' + ', '.join(s['skipped']) if s['skipped'] else ''}"
    )
    if "route" in s:
        typer.echo(f"route: {s['route']['length_m'] / 1000:.2f} km, cost {s['route']['cost']:.1f}")
        for leg in s.get("legs", []):
            typer.echo(
                f"  leg {leg.get('index')}: {leg['length_m'] / 1000:.2f} km, cost {leg['cost']:.1f}"
            )
    typer.echo(f"outputs in {s['outputs']}")
