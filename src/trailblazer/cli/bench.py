"""``trailblazer bench`` commands: benchmarks with published reference figures."""

from __future__ import annotations

from pathlib import Path

import typer

from trailblazer.cli.app import app

bench = typer.Typer(help="Benchmarks against published results.", no_args_is_help=True)
app.add_typer(bench, name="bench")


@bench.command("mp")
def mp_command(
    data: Path = typer.Option(..., "--data", help="Folder of the MP *_032_moore_c8.npz files."),
    map_type: str = typer.Option(
        "all", "--map-type", help="Map type (file stem before _032_), comma list or 'all'."
    ),
    epochs: int = typer.Option(50, "--epochs", min=1, help="Training epochs per map type."),
    encoder: str = typer.Option("unet", "--encoder", help="unet (VGG-16-BN, paper) or cnn."),
    precision: str = typer.Option(
        "fp32",
        "--precision",
        help="Encoder precision: fp32 (as published) or bf16 (bfloat16 autocast; faster on "
        "CPUs with AMX / AVX-512 BF16).",
    ),
    max_maps: int = typer.Option(
        0, "--max-maps", min=0, help="Use only the first N maps of each split (0: all)."
    ),
    seed: int = typer.Option(1234, "--seed", help="Training seed."),
    n_bootstrap: int = typer.Option(
        10000, "--bootstrap", min=100, help="Bootstrap resamples for the intervals."
    ),
    output: Path = typer.Option(..., "-o", "--output", help="Results JSON (resumed if present)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Start afresh."),
) -> None:
    """Train and evaluate Neural A* on the MP dataset (ICML 2021 protocol); print the table."""
    from trailblazer.evaluation.mp import MPConfig, run_benchmark
    from trailblazer.io.atomic import check_output

    check_output(output, overwrite=True)  # its folder must exist; an existing file is resumed
    cfg = MPConfig(
        encoder=encoder,
        epochs=epochs,
        seed=seed,
        n_bootstrap=n_bootstrap,
        max_maps=max_maps or None,
        precision=precision,
    )
    types = None if map_type == "all" else [m.strip() for m in map_type.split(",") if m.strip()]
    res = run_benchmark(
        data,
        types,
        cfg,
        output,
        overwrite=overwrite,
        progress=lambda msg: typer.echo(msg, err=True),
    )
    typer.echo(res["table"])
