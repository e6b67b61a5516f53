"""``trailblazer bench sdd`` and ``trailblazer train-sdd``: the Stanford Drone benchmark.

``bench sdd`` trains and tests every leave-one-scene-out fold
(:func:`trailblazer.training.sdd.run_sdd_benchmark`); ``train-sdd`` trains the costmap on
every scene (:func:`trailblazer.training.sdd.train_sdd_model`), as the shipped ``sdd`` model
was made. ``trailblazer eval --model M --sdd DIR`` evaluates one model
(:mod:`trailblazer.cli.train`).
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

from trailblazer.cli.app import app
from trailblazer.cli.bench import bench
from trailblazer.cli.train import (
    Epochs,
    Labels,
    ModelOutput,
    Overwrite,
    Seed,
    Threads,
    labels_option,
)

SddData = Annotated[
    Path,
    typer.Option("--data", help="SDD folder: <scene>/<video>/{reference.jpg,annotations.txt}."),
]
VisitationWeight = Annotated[
    float,
    typer.Option(
        "--visitation-weight",
        min=0.0,
        help="Weight of the visitation term of ours: costs regressed onto the density of all "
        "the training tracks that cross a crop (0: off).",
    ),
]
VisitationContrast = Annotated[
    float,
    typer.Option(
        "--visitation-contrast",
        min=0.0,
        help="Cost of a cell no track crosses over one every track crosses, minus 1.",
    ),
]

MaxCost = Annotated[
    float,
    typer.Option(
        "--max-cost",
        min=1.0,
        help="Upper bound of ours' costs (the network's sigmoid); the visitation contrast must "
        "stay below it minus 1.",
    ),
]


@bench.command("sdd")
def sdd_command(
    data: SddData,
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Results JSON (resumed if present).")
    ],
    epochs: Epochs = 30,
    neural_astar_epochs: Annotated[
        int, typer.Option("--neural-astar-epochs", min=1, help="Neural A* epochs (published 20).")
    ] = 20,
    methods: Annotated[
        str, typer.Option("--methods", help="Comma list of methods, or 'all'.")
    ] = "all",
    scenes: Annotated[
        str,
        typer.Option(
            "--scenes",
            help="Held-out scenes, comma list, or 'all'; a video name (video0) holds out that "
            "video of every scene (the published intra-scene split).",
        ),
    ] = "all",
    labels: Labels = "all",
    visitation_weight: VisitationWeight = 300.0,
    visitation_contrast: VisitationContrast = 8.0,
    max_cost: MaxCost = 10.0,
    seed: Seed = 100,
    n_bootstrap: Annotated[
        int, typer.Option("--bootstrap", min=100, help="Bootstrap resamples.")
    ] = 2000,
    threads: Threads = 0,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Start afresh.")] = False,
) -> None:
    """Leave-one-scene-out SDD benchmark (Neural A* protocol); write JSON + table, print it.

    The table (Markdown) is written beside the JSON, with the suffix .md.
    """
    from trailblazer.io.atomic import check_output
    from trailblazer.training.run import set_threads
    from trailblazer.training.sdd import METHODS, SDDBenchConfig, run_sdd_benchmark

    check_output(output, overwrite=True)  # its folder must exist; an existing file is resumed
    set_threads(threads)
    cfg = SDDBenchConfig(
        epochs=epochs,
        neural_astar_epochs=neural_astar_epochs,
        seed=seed,
        n_boot=n_bootstrap,
        methods=METHODS if methods == "all" else tuple(m.strip() for m in methods.split(",")),
        scenes=None if scenes == "all" else tuple(s.strip() for s in scenes.split(",")),
        labels=labels_option(labels),
        visitation_weight=visitation_weight,
        visitation_contrast=visitation_contrast,
        ours_max_cost=max_cost,
    )
    res = run_sdd_benchmark(
        data, cfg, output, overwrite=overwrite, progress=lambda m: typer.echo(m, err=True)
    )
    typer.echo(res["table"])


@app.command("train-sdd")
def train_sdd(
    data: SddData,
    output: ModelOutput,
    epochs: Epochs = 30,
    labels: Labels = "all",
    visitation_weight: VisitationWeight = 300.0,
    visitation_contrast: VisitationContrast = 8.0,
    max_cost: MaxCost = 10.0,
    seed: Seed = 100,
    threads: Threads = 0,
    overwrite: Overwrite = False,
) -> None:
    """Train the imagery costmap (bands red, green, blue) on every SDD scene's crops."""
    from trailblazer.io.atomic import check_output
    from trailblazer.training.run import set_threads
    from trailblazer.training.sdd import SDDBenchConfig, train_sdd_model

    check_output(output, overwrite=overwrite)
    set_threads(threads)
    cfg = SDDBenchConfig(
        epochs=epochs,
        seed=seed,
        labels=labels_option(labels),
        visitation_weight=visitation_weight,
        visitation_contrast=visitation_contrast,
        ours_max_cost=max_cost,
    )
    meta = train_sdd_model(
        data,
        output,
        cfg,
        overwrite=overwrite,
        command=shlex.join(["trailblazer", *sys.argv[1:]]),
        progress=lambda m: typer.echo(m, err=True),
    )
    typer.echo(
        f"{output}: trained on {meta['n_train']} crops ({meta['train_s']:.0f} s), "
        f"cell size {meta['crop_m_per_cell']['median']:.3f} m"
    )
