"""``trailblazer sim`` commands: simulated off-road worlds with experts."""

from __future__ import annotations

from pathlib import Path

import typer

from trailblazer.cli.app import app

sim_app = typer.Typer(
    help="Simulated off-road worlds with expert demonstrations.", no_args_is_help=True
)
app.add_typer(sim_app, name="sim")


@sim_app.command("generate")
def generate(
    count: int = typer.Option(4000, "--count", "-n", help="Number of instances (worlds)."),
    size: int = typer.Option(64, "--size", help="World side in cells."),
    seed: int = typer.Option(
        0, "--seed", min=0, help="Random seed (use other seeds for test sets)."
    ),
    output: Path = typer.Option(..., "--output", "-o", help="Output dataset folder."),
    cell_size: float = typer.Option(4.0, "--cell-size", help="Cell size in metres."),
    max_slope: float = typer.Option(25.0, "--max-slope", help="Vehicle slope limit, degrees."),
    expert_noise: float = typer.Option(
        0.0, "--expert-noise", min=0.0, help="0: optimal experts; >0: noisy experts."
    ),
    workers: int = typer.Option(2, "--workers", "-j", min=1, help="Worker processes."),
    shard_size: int = typer.Option(500, "--shard-size", min=1, help="Instances per shard file."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing dataset."),
) -> None:
    """Generate a dataset of worlds (features, start, goal, expert path, true cost)."""
    import logging

    from tqdm import tqdm

    from trailblazer.sim.files import generate_sim_dataset
    from trailblazer.sim.vehicle import VehicleProfile
    from trailblazer.sim.world import SimConfig

    cfg = SimConfig(
        size=size,
        cell_size_m=cell_size,
        expert_noise=expert_noise,
        vehicle=VehicleProfile(max_slope_deg=max_slope),
    )
    with tqdm(total=count, unit="world", disable=None) as bar:
        man = generate_sim_dataset(
            output,
            count,
            seed=seed,
            config=cfg,
            workers=workers,
            shard_size=shard_size,
            overwrite=overwrite,
            progress=bar.update,
        )
    logging.getLogger("trailblazer").info(
        "wrote %d instances to %s in %.1f s", man["count"], output, man["seconds"]
    )
