"""``trailblazer train-site`` and ``trailblazer eval-site``: fine-tuning on a real site.

Both read a feature stack (``trailblazer features``) and demonstrations (a GPX
file, or an OSM file whose ways with ``--demo-tags`` are the demonstrations);
see :mod:`trailblazer.training.site`.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

import typer

from trailblazer.cli.app import app
from trailblazer.cli.train import (
    BatchSize,
    Epochs,
    LearningRate,
    ModelOutput,
    ModelRef,
    Overwrite,
    PathCostMargin,
    PathCostWeight,
    ReportOutput,
    Resume,
    Seed,
    Threads,
    TimeBudget,
)

log = logging.getLogger("trailblazer")

SiteStack = Annotated[
    Path, typer.Option("--site", help="Feature stack GeoTIFF of the site (trailblazer features).")
]
Demos = Annotated[
    Path, typer.Option("--demos", help="Demonstrations: a .gpx file or an OSM extract.")
]


def _demo_tags(default: str) -> Any:
    """The ``--demo-tags`` option of both commands; `default` says what it falls back to."""
    return typer.Option(
        "--demo-tags", help=f"OSM ways used as demonstrations ({default}); OSM --demos only."
    )


@app.command("train-site")
def train_site(
    output: ModelOutput,
    site: SiteStack,
    demos: Demos,
    demo_tags: Annotated[str | None, _demo_tags("default highway=track,path")] = None,
    init: Annotated[
        str | None,
        typer.Option(
            "--init",
            help="Model to fine-tune: shipped name or file, or 'none' for a new network "
            "(default: sim, or a new network when --bands are not sim's).",
        ),
    ] = None,
    bands: Annotated[
        str | None,
        typer.Option(
            "--bands",
            help="Stack bands the network reads, in order, e.g. red,green,blue or "
            "red,green,blue,semantic,slope (any of semantic, height, slope, intensity, red, "
            "green, blue, nir; default: the --init model's, sim's four terrain bands).",
        ),
    ] = None,
    epochs: Epochs = 10,
    resume: Resume = False,
    batch_size: BatchSize = 16,
    lr: LearningRate = 5e-4,
    seed: Seed = 0,
    path_cost_weight: PathCostWeight = 0.0,
    path_cost_margin: PathCostMargin = 0.2,
    threads: Threads = 0,
    time_budget: TimeBudget = 0.0,
    overwrite: Overwrite = False,
) -> None:
    """Fine-tune a costmap model on a real site's demonstrations (training blocks only).

    The demonstrated OSM ways are taken out of the inputs; the site is cut into
    train/val/test blocks, stored in the model file for eval-site. Checkpoints, a
    CSV log and a loss-curve PNG are written to OUTPUT.train/ after every epoch; the
    model file (with the init model's slope limit and lethal classes, the bands it
    reads and the site's cell size) when all epochs are done.
    """
    from trailblazer.features.normalize import parse_bands
    from trailblazer.training.site import SiteSource, SiteTrainOptions, train_on_site

    train_on_site(
        source=SiteSource(site, demos, demo_tags),
        output=output,
        init=init,
        options=SiteTrainOptions(
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            seed=seed,
            path_cost_weight=path_cost_weight,
            path_cost_margin=path_cost_margin,
            bands=parse_bands(bands) if bands is not None else None,
        ),
        resume=resume,
        overwrite=overwrite,
        threads=threads,
        time_budget_s=time_budget or None,
    )


@app.command("eval-site")
def eval_site(
    output: ReportOutput,
    site: SiteStack,
    demos: Demos,
    demo_tags: Annotated[str | None, _demo_tags("default: the model's")] = None,
    model: ModelRef = None,
    split: Annotated[
        str, typer.Option("--split", help="Held-out blocks to evaluate: test, val, train or all.")
    ] = "test",
    sim_model: Annotated[
        str | None,
        typer.Option(
            "--sim-model", help="Simulation-only model to compare (default: the model's init)."
        ),
    ] = None,
    released: Annotated[
        Path | None,
        typer.Option("--released", help="Original Trailblazer MSFCN weights, to compare against."),
    ] = None,
    threads: Threads = 0,
    overwrite: Overwrite = False,
) -> None:
    """Evaluate a model against the simulation-only model, the hand-tuned costmap and the
    straight line on a real site's held-out demonstrations.
    """
    from trailblazer.training.site import SiteEvalOptions, SiteSource, eval_on_site

    report = eval_on_site(
        source=SiteSource(site, demos, demo_tags),
        output=output,
        model=model,
        options=SiteEvalOptions(split=split, sim_model=sim_model, released=released),
        overwrite=overwrite,
        threads=threads,
    )
    _log_summary(report["summary"])


def _log_summary(summary: dict[str, dict[str, Any]]) -> None:
    for name, m in summary.items():
        log.info(
            "%-13s MHD median %s m, within 1 cell %s, within 3 cells %s, length ratio %s",
            name,
            m.get("mhd_median_m"),
            m.get("within_1_cell"),
            m.get("within_3_cells"),
            m.get("length_ratio_median"),
        )
