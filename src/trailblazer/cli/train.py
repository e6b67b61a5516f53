"""``trailblazer train``, ``trailblazer eval`` (simulated data) and ``trailblazer models``.

Real sites have their own commands, ``train-site`` and ``eval-site``
(:mod:`trailblazer.cli.train_site`); the options both kinds share are the
``Annotated`` aliases below.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperCommand

from trailblazer.cli.app import app

models_app = typer.Typer(help="Costmap models shipped with Trailblazer.", no_args_is_help=True)
app.add_typer(models_app, name="models")

log = logging.getLogger("trailblazer")

# Options of both training commands (train, train-site) and both evaluations (eval, eval-site).
ModelOutput = Annotated[Path, typer.Option("--output", "-o", help="Model file to write (.pt).")]
ReportOutput = Annotated[Path, typer.Option("--output", "-o", help="Report JSON to write.")]
ModelRef = Annotated[
    str | None,
    typer.Option("--model", "-m", help="Shipped model name or model file (default: 'sim')."),
]
Epochs = Annotated[int, typer.Option("--epochs", help="Total number of epochs.")]
Labels = Annotated[
    str,
    typer.Option("--labels", help="SDD agent labels whose tracks are used, comma list ('all')."),
]


def labels_option(spec: str) -> tuple[str, ...] | None:
    """The labels a ``--labels`` list names; None for ``all``.

    Raises
    ------
    typer.BadParameter
        If it names no label (``","`` meant every label, silently).
    """
    names = tuple(s.strip() for s in spec.split(",") if s.strip())
    if not names:
        raise typer.BadParameter(f"--labels {spec!r} names no label: give labels, or 'all'")
    return None if names == ("all",) else names


Resume = Annotated[
    bool, typer.Option("--resume", help="Continue from the checkpoint in OUTPUT.train/.")
]
BatchSize = Annotated[int, typer.Option("--batch-size", help="Batch size.")]
LearningRate = Annotated[float, typer.Option("--lr", help="Initial learning rate.")]
Seed = Annotated[int, typer.Option("--seed", help="Seed of the weights and the batches.")]
PathCostWeight = Annotated[
    float,
    typer.Option(
        "--path-cost-weight",
        help="Weight of the path-cost margin term added to the paper's history loss "
        "(0: the paper's loss alone).",
    ),
]
PathCostMargin = Annotated[
    float, typer.Option("--path-cost-margin", help="Margin of that term (0-1).")
]
Threads = Annotated[int, typer.Option("--threads", help="torch threads (0: leave as is).")]
TimeBudget = Annotated[
    float,
    typer.Option(
        "--time-budget",
        help="Stop after the epoch that passes this many seconds (resume later); 0: no limit.",
    ),
]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="Replace an existing output file.")]


class _SiteFormMoved(TyperCommand):
    """A simulated-data command that sends its former real-site options to ``NAME-site``."""

    site_options = (
        "--site",
        "--demos",
        "--demo-tags",
        "--init",
        "--split",
        "--sim-model",
        "--released",
    )

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        from trailblazer.errors import InputError

        for arg in args:
            if arg == "--":
                break
            name = arg.split("=", 1)[0]
            if name in self.site_options:
                raise InputError(
                    f"{name} belongs to real sites, which have their own command now: "
                    f"trailblazer {ctx.info_name}-site (see trailblazer {ctx.info_name}-site -h)"
                )
        result: list[str] = super().parse_args(ctx, args)
        return result


def _work_dir(output: Path) -> Path:
    return output.with_name(output.name + ".train")


@app.command("train", cls=_SiteFormMoved)
def train(
    output: ModelOutput,
    data: Annotated[
        Path, typer.Option("--data", help="Simulated dataset folder (trailblazer sim).")
    ],
    epochs: Epochs = 10,
    resume: Resume = False,
    batch_size: BatchSize = 32,
    lr: LearningRate = 1e-3,
    optimizer: Annotated[str, typer.Option("--optimizer", help="adam, adamw or sgd.")] = "adam",
    schedule: Annotated[
        str, typer.Option("--schedule", help="cosine, step or constant.")
    ] = "cosine",
    crop: Annotated[
        int,
        typer.Option("--crop", help="Square crop side in cells, at least 3 (0: whole worlds)."),
    ] = 32,
    val_fraction: Annotated[
        float, typer.Option("--val-fraction", help="Share of the worlds held out for validation.")
    ] = 0.1,
    seed: Seed = 0,
    path_cost_weight: PathCostWeight = 0.0,
    path_cost_margin: PathCostMargin = 0.2,
    max_slope: Annotated[
        float,
        typer.Option(
            "--max-slope",
            help="Cells steeper than this (degrees) are impassable for the planners; "
            "-1: the simulated vehicle's limit; 0: no slope rule.",
        ),
    ] = -1.0,
    max_cost: Annotated[
        float,
        typer.Option(
            "--max-cost",
            help="Upper bound of the network's cost output (sigmoid range [0.01, MAX]).",
        ),
    ] = 10.0,
    limit: Annotated[
        int, typer.Option("--limit", help="Use only the first N instances (0: all).")
    ] = 0,
    threads: Threads = 0,
    time_budget: TimeBudget = 0.0,
    overwrite: Overwrite = False,
) -> None:
    """Train a costmap network on simulated demonstrations (the paper's history L1 loss,
    plus an optional path-cost margin term: --path-cost-weight).

    Checkpoints, a CSV log and a loss-curve PNG are written to OUTPUT.train/ after
    every epoch; the model file is written when all epochs are done. Real sites:
    trailblazer train-site.
    """
    from trailblazer.models.costmap_net import CostmapNetConfig
    from trailblazer.training.run import run_training

    run_training(
        data=data,
        output=output,
        work_dir=_work_dir(output),
        epochs=epochs,
        resume=resume,
        options={
            "batch_size": batch_size,
            "lr": lr,
            "optimizer": optimizer,
            "schedule": schedule,
            "crop": crop,
            "val_fraction": val_fraction,
            "seed": seed,
            "path_cost_weight": path_cost_weight,
            "path_cost_margin": path_cost_margin,
            "net": {**CostmapNetConfig().to_dict(), "max_cost": max_cost},
        },
        max_slope_deg=None if max_slope == -1 else max_slope,
        limit=limit or None,
        threads=threads,
        time_budget_s=time_budget or None,
        overwrite=overwrite,
    )


@app.command("eval", cls=_SiteFormMoved)
def evaluate(
    output: ReportOutput,
    data: Annotated[
        Path | None, typer.Option("--data", help="Held-out simulated dataset folder.")
    ] = None,
    sdd: Annotated[
        Path | None,
        typer.Option(
            "--sdd",
            help="Instead: a folder in the Stanford Drone layout (<scene>/<video>/reference.jpg, "
            "annotations.txt, estimated_scales.yaml); the model must read red,green,blue.",
        ),
    ] = None,
    model: ModelRef = None,
    labels: Labels = "all",
    limit: Annotated[
        int, typer.Option("--limit", help="Evaluate the first N instances (0: all).")
    ] = 0,
    no_history: Annotated[
        bool, typer.Option("--no-history", help="Skip the differentiable-A* history L1.")
    ] = False,
    threads: Threads = 0,
    overwrite: Overwrite = False,
) -> None:
    """Evaluate a model against the baselines on held-out worlds, or on SDD tracks (--sdd).

    Real sites: trailblazer eval-site.
    """
    if (data is None) == (sdd is None):
        raise typer.BadParameter("give one of --data (simulated worlds) or --sdd (SDD folder)")
    if sdd is not None:
        from trailblazer.training.sdd import run_sdd_evaluation

        if limit or no_history:
            raise typer.BadParameter(
                "--limit and --no-history apply to --data (simulated worlds); with --sdd "
                "every published crop of the folder is scored, with no search history"
            )

        report = run_sdd_evaluation(
            model=model,
            root=sdd,
            output=output,
            labels=labels_option(labels),
            threads=threads,
            overwrite=overwrite,
        )
        for section in ("all", "bending"):
            for name, f in report[section].items():
                log.info(
                    "%-8s %-13s n %4d  MHD median %.2f m (%.2f cells)  chamfer %.1f",
                    section,
                    name,
                    f["n"],
                    f["mhd_median_m"],
                    f["mhd_median_cells"],
                    f["chamfer_mean"],
                )
        return
    from trailblazer.training.run import run_evaluation

    assert data is not None  # one of the two was given (checked above)
    if labels != "all":
        raise typer.BadParameter("--labels applies to --sdd (SDD tracks), not to --data")
    report = run_evaluation(
        model=model,
        data=data,
        output=output,
        limit=limit or None,
        history=not no_history,
        threads=threads,
        overwrite=overwrite,
    )
    _log_summary(report["summary"])


def _log_summary(summary: dict[str, dict[str, Any]]) -> None:
    def num(v: float | None, missing: float) -> float:
        return missing if v is None else v

    for name, s in summary.items():
        log.info(
            "%-10s ratio %.3f  mhd %.1f m  history L1 %.4f  success %.3f",
            name,
            num(s["path_cost_ratio_median"], float("inf")),
            num(s["mhd_median_m"], float("inf")),
            num(s["history_l1"], float("nan")),
            s["success_rate"],
        )


@models_app.command("list")
def list_models() -> None:
    """Name the shipped models (the default is marked *)."""
    from trailblazer.models.files import read_model_card, shipped_models

    models = shipped_models()
    if not models:
        typer.echo("no shipped models")
        return
    for m in models:
        card = read_model_card(m)
        title = next((ln.lstrip("# ").strip() for ln in card.splitlines() if ln.strip()), "")
        typer.echo(f"{'*' if m.default else ' '} {m.name:<10} {m.path}  {title}")
