"""``trailblazer train``, ``trailblazer eval`` and ``trailblazer models``."""

from __future__ import annotations

from pathlib import Path

import typer

from trailblazer.cli.app import app

models_app = typer.Typer(help="Costmap models shipped with Trailblazer.", no_args_is_help=True)
app.add_typer(models_app, name="models")


def _work_dir(output: Path) -> Path:
    return output.with_name(output.name + ".train")


@app.command("train")
def train(
    data: Path = typer.Option(..., "--data", help="Simulated dataset folder (trailblazer sim)."),
    output: Path = typer.Option(..., "--output", "-o", help="Model file to write (.pt)."),
    epochs: int = typer.Option(10, "--epochs", help="Total number of epochs."),
    resume: bool = typer.Option(False, "--resume",
                                help="Continue from the checkpoint in OUTPUT.train/."),
    batch_size: int = typer.Option(32, "--batch-size"),
    lr: float = typer.Option(1e-3, "--lr", help="Initial learning rate."),
    optimizer: str = typer.Option("adam", "--optimizer", help="adam, adamw or sgd."),
    schedule: str = typer.Option("cosine", "--schedule", help="cosine, step or constant."),
    crop: int = typer.Option(32, "--crop", help="Square crop side in cells (0: whole worlds)."),
    val_fraction: float = typer.Option(0.1, "--val-fraction"),
    seed: int = typer.Option(0, "--seed"),
    limit: int = typer.Option(0, "--limit", help="Use only the first N instances (0: all)."),
    threads: int = typer.Option(0, "--threads", help="torch threads (0: leave as is)."),
    time_budget: float = typer.Option(0.0, "--time-budget",
                                      help="Stop after the epoch that passes this many "
                                           "seconds (resume later); 0: no limit."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing model file."),
) -> None:
    """Train a costmap network on simulated demonstrations (the paper's history L1 loss).

    Checkpoints, a CSV log and a loss-curve PNG are written to OUTPUT.train/ after
    every epoch; the model file is written when all epochs are done.
    """
    from trailblazer.io.atomic import check_output
    from trailblazer.training.run import run_training

    if not resume:
        check_output(output, overwrite)
    run_training(data=data, output=output, work_dir=_work_dir(output), epochs=epochs,
                 resume=resume, options={"batch_size": batch_size, "lr": lr,
                                         "optimizer": optimizer, "schedule": schedule,
                                         "crop": crop, "val_fraction": val_fraction,
                                         "seed": seed},
                 limit=limit or None, threads=threads,
                 time_budget_s=time_budget or None, overwrite=overwrite)


@app.command("eval")
def evaluate(
    data: Path = typer.Option(..., "--data", help="Held-out simulated dataset folder."),
    output: Path = typer.Option(..., "--output", "-o", help="Report JSON to write."),
    model: str = typer.Option(None, "--model", "-m",
                              help="Shipped model name or model file (default: 'sim')."),
    limit: int = typer.Option(0, "--limit", help="Evaluate the first N instances (0: all)."),
    no_history: bool = typer.Option(False, "--no-history",
                                    help="Skip the differentiable-A* history L1."),
    threads: int = typer.Option(0, "--threads", help="torch threads (0: leave as is)."),
    overwrite: bool = typer.Option(False, "--overwrite"),
) -> None:
    """Evaluate a model against the hand-tuned and true-cost baselines on held-out worlds."""
    import logging

    from trailblazer.io.atomic import check_output
    from trailblazer.training.run import run_evaluation

    check_output(output, overwrite)
    report = run_evaluation(model=model, data=data, output=output, limit=limit or None,
                            history=not no_history, threads=threads, overwrite=overwrite)
    log = logging.getLogger("trailblazer")
    for name, s in report["summary"].items():
        log.info("%-10s ratio %.3f  mhd %.1f m  history L1 %.4f  success %.3f", name,
                 s["path_cost_ratio_median"] if s["path_cost_ratio_median"] is not None
                 else float("inf"), s["mhd_median_m"] if s["mhd_median_m"] is not None
                 else float("inf"), s["history_l1"] if s["history_l1"] is not None
                 else float("nan"), s["success_rate"])


@models_app.command("list")
def list_models() -> None:
    """Name the shipped models (the default is marked *)."""
    from trailblazer.io.model_file import read_model_card, shipped_models

    models = shipped_models()
    if not models:
        typer.echo("no shipped models")
        return
    for m in models:
        card = read_model_card(m)
        title = next((ln.lstrip("# ").strip() for ln in card.splitlines() if ln.strip()), "")
        typer.echo(f"{'*' if m.default else ' '} {m.name:<10} {m.path}  {title}")
