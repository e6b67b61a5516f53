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
    output: Path = typer.Option(..., "--output", "-o", help="Model file to write (.pt)."),
    data: Path | None = typer.Option(
        None, "--data", help="Simulated dataset folder (trailblazer sim)."
    ),
    site: Path | None = typer.Option(
        None, "--site", help="Real site: feature stack GeoTIFF (with --demos)."
    ),
    demos: Path | None = typer.Option(
        None, "--demos", help="Real demonstrations: a .gpx file or an OSM extract."
    ),
    demo_tags: str | None = typer.Option(
        None, "--demo-tags", help="OSM ways used as demonstrations, e.g. highway=track,path."
    ),
    init: str | None = typer.Option(
        None, "--init", help="Model to fine-tune from with --site (shipped name or file)."
    ),
    epochs: int = typer.Option(10, "--epochs", help="Total number of epochs."),
    resume: bool = typer.Option(
        False, "--resume", help="Continue from the checkpoint in OUTPUT.train/."
    ),
    batch_size: int | None = typer.Option(
        None, "--batch-size", help="Batch size (default 32; 16 with --site)."
    ),
    lr: float | None = typer.Option(
        None, "--lr", help="Initial learning rate (default 1e-3; 5e-4 with --site)."
    ),
    optimizer: str = typer.Option("adam", "--optimizer", help="adam, adamw or sgd."),
    schedule: str = typer.Option("cosine", "--schedule", help="cosine, step or constant."),
    crop: int = typer.Option(32, "--crop", help="Square crop side in cells (0: whole worlds)."),
    val_fraction: float = typer.Option(0.1, "--val-fraction"),
    seed: int = typer.Option(0, "--seed"),
    path_cost_weight: float = typer.Option(
        0.0,
        "--path-cost-weight",
        help="Weight of the path-cost margin term added to the paper's history loss "
        "(0: the paper's loss alone).",
    ),
    path_cost_margin: float = typer.Option(
        0.2, "--path-cost-margin", help="Margin of that term (0-1)."
    ),
    max_slope: float = typer.Option(
        -1.0,
        "--max-slope",
        help="Cells steeper than this (degrees) are impassable for the planners; "
        "-1: the simulated vehicle's limit; 0: no slope rule. With --site the init "
        "model's limit is kept.",
    ),
    max_cost: float = typer.Option(
        10.0,
        "--max-cost",
        help="Upper bound of the network's cost output (sigmoid range [0.01, MAX]) with "
        "--data; --site keeps the init model's network.",
    ),
    limit: int = typer.Option(0, "--limit", help="Use only the first N instances (0: all)."),
    threads: int = typer.Option(0, "--threads", help="torch threads (0: leave as is)."),
    time_budget: float = typer.Option(
        0.0,
        "--time-budget",
        help="Stop after the epoch that passes this many seconds (resume later); 0: no limit.",
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing model file."),
) -> None:
    """Train a costmap network on demonstrations (the paper's history L1 loss, plus an
    optional path-cost margin term: --path-cost-weight).

    Checkpoints, a CSV log and a loss-curve PNG are written to OUTPUT.train/ after
    every epoch; the model file is written when all epochs are done.
    """
    from trailblazer.errors import InputError
    from trailblazer.io.atomic import check_output

    if (data is None) == (site is None):
        raise InputError("give either --data (simulated worlds) or --site with --demos")
    if not resume:
        check_output(output, overwrite)
    if site is not None:
        from trailblazer.training.site import train_on_site

        if demos is None:
            raise InputError("--site needs --demos (a .gpx file or an OSM extract)")
        train_on_site(
            init=init,
            site=site,
            demos=demos,
            output=output,
            demo_tags=demo_tags,
            epochs=epochs,
            seed=seed,
            resume=resume,
            overwrite=overwrite,
            threads=threads,
            time_budget_s=time_budget or None,
            **{k: v for k, v in (("lr", lr), ("batch_size", batch_size)) if v is not None},
            path_cost_weight=path_cost_weight,
            path_cost_margin=path_cost_margin,
        )
        return
    from trailblazer.models.costmap_net import CostmapNetConfig
    from trailblazer.training.run import run_training

    assert data is not None
    run_training(
        data=data,
        output=output,
        work_dir=_work_dir(output),
        epochs=epochs,
        resume=resume,
        options={
            "batch_size": batch_size or 32,
            "lr": lr or 1e-3,
            "optimizer": optimizer,
            "schedule": schedule,
            "crop": crop,
            "val_fraction": val_fraction,
            "seed": seed,
            "path_cost_weight": path_cost_weight,
            "path_cost_margin": path_cost_margin,
            "net": {**CostmapNetConfig().to_dict(), "max_cost": max_cost},
        },
        max_slope_deg=None if max_slope < 0 else max_slope,
        limit=limit or None,
        threads=threads,
        time_budget_s=time_budget or None,
        overwrite=overwrite,
    )


@app.command("eval")
def evaluate(
    output: Path = typer.Option(..., "--output", "-o", help="Report JSON to write."),
    data: Path | None = typer.Option(None, "--data", help="Held-out simulated dataset folder."),
    site: Path | None = typer.Option(
        None, "--site", help="Real site: feature stack GeoTIFF (with --demos)."
    ),
    demos: Path | None = typer.Option(
        None, "--demos", help="Real demonstrations: a .gpx file or an OSM extract."
    ),
    demo_tags: str | None = typer.Option(
        None, "--demo-tags", help="OSM ways used as demonstrations."
    ),
    split: str = typer.Option(
        "test", "--split", help="Held-out blocks to evaluate: test, val, train or all."
    ),
    sim_model: str | None = typer.Option(
        None, "--sim-model", help="Simulation-only model to compare (default: sim)."
    ),
    released: Path | None = typer.Option(
        None, "--released", help="Original Trailblazer MSFCN weights, to compare against."
    ),
    model: str = typer.Option(
        None, "--model", "-m", help="Shipped model name or model file (default: 'sim')."
    ),
    limit: int = typer.Option(0, "--limit", help="Evaluate the first N instances (0: all)."),
    no_history: bool = typer.Option(
        False, "--no-history", help="Skip the differentiable-A* history L1."
    ),
    threads: int = typer.Option(0, "--threads", help="torch threads (0: leave as is)."),
    overwrite: bool = typer.Option(False, "--overwrite"),
) -> None:
    """Evaluate a model against the hand-tuned and true-cost baselines on held-out worlds."""
    import logging

    from trailblazer.errors import InputError
    from trailblazer.io.atomic import check_output

    if (data is None) == (site is None):
        raise InputError("give either --data (simulated worlds) or --site with --demos")
    check_output(output, overwrite)
    log = logging.getLogger("trailblazer")
    if site is not None:
        from trailblazer.training.site import eval_on_site

        if demos is None:
            raise InputError("--site needs --demos (a .gpx file or an OSM extract)")
        rep = eval_on_site(
            model=model,
            site=site,
            demos=demos,
            output=output,
            split=split,
            demo_tags=demo_tags,
            sim_model=sim_model,
            released=released,
            overwrite=overwrite,
            threads=threads,
        )
        for name, m in rep["summary"].items():
            log.info(
                "%-13s MHD median %s m, within 1 cell %s, within 3 cells %s, length ratio %s",
                name,
                m.get("mhd_median_m"),
                m.get("within_1_cell"),
                m.get("within_3_cells"),
                m.get("length_ratio_median"),
            )
        return
    from trailblazer.training.run import run_evaluation

    assert data is not None
    report = run_evaluation(
        model=model,
        data=data,
        output=output,
        limit=limit or None,
        history=not no_history,
        threads=threads,
        overwrite=overwrite,
    )
    for name, s in report["summary"].items():
        log.info(
            "%-10s ratio %.3f  mhd %.1f m  history L1 %.4f  success %.3f",
            name,
            s["path_cost_ratio_median"]
            if s["path_cost_ratio_median"] is not None
            else float("inf"),
            s["mhd_median_m"] if s["mhd_median_m"] is not None else float("inf"),
            s["history_l1"] if s["history_l1"] is not None else float("nan"),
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
