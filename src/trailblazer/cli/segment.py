"""``trailblazer segment`` commands: train, predict and evaluate SegFormer segmenters.

Heavy libraries (torch, transformers) are imported inside the commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from trailblazer.cli.app import GEOTIFF_SUFFIXES, app, check_output_file

if TYPE_CHECKING:
    from trailblazer.segmentation.dataset import PatchDataset
    from trailblazer.segmentation.flair import FlairSample
    from trailblazer.segmentation.model import Segmenter
    from trailblazer.segmentation.train import EpochMetrics

segment_app = typer.Typer(
    help="Semantic maps from overhead imagery (SegFormer, five off-road superclasses).",
    no_args_is_help=True,
)
app.add_typer(segment_app, name="segment")


def _bands(text: str) -> tuple[str, ...]:
    from trailblazer.errors import InputError

    names = tuple(b.strip().lower() for b in text.split(",") if b.strip())
    if not names:
        raise InputError("--bands: give at least one band name (e.g. red,green,blue)")
    return names


FlairOpt = Annotated[Path, typer.Option("--flair", help="Folder of FLAIR-format patches.")]
ModelDirOpt = Annotated[Path, typer.Option("--model", help="Model directory (segment train).")]
BatchSizeOpt = Annotated[int, typer.Option("--batch-size")]
OverwriteOpt = Annotated[bool, typer.Option("--overwrite")]
ThreadsOpt = Annotated[
    int | None, typer.Option("--threads", min=1, help="torch CPU threads (default: as is).")
]


def _train_val_samples(
    flair: Path, val_fraction: float, seed: int
) -> tuple[list[FlairSample], list[FlairSample]]:
    """The train and val patches of a FLAIR folder.

    Without a val split, ``val_fraction`` of the training patches (drawn with
    ``seed``) are held out for validation.
    """
    import numpy as np

    from trailblazer.errors import InputError
    from trailblazer.segmentation.flair import scan_flair

    samples = scan_flair(flair)
    tr = [s for s in samples if s.split == "train"]
    va = [s for s in samples if s.split == "val"]
    if not tr:
        raise InputError(
            f"{flair}: no training patches (splits found: {sorted({s.split for s in samples})})"
        )
    if not va and val_fraction > 0 and len(tr) > 1:
        rng = np.random.default_rng(seed)
        n_val = max(1, int(round(val_fraction * len(tr))))
        pick = set(rng.choice(len(tr), size=n_val, replace=False).tolist())
        va = [s for i, s in enumerate(tr) if i in pick]
        tr = [s for i, s in enumerate(tr) if i not in pick]
    return tr, va


def _segmenter_to_train(
    ckpt: Path,
    resume: bool,
    names: tuple[str, ...],
    preset: str,
    train_ds: PatchDataset,
    seed: int,
) -> Segmenter:
    """The checkpoint's segmenter with ``resume``, else a new one normalised on ``train_ds``."""
    from trailblazer.errors import InputError, InputFileError
    from trailblazer.segmentation.dataset import band_statistics
    from trailblazer.segmentation.files import load_checkpoint, segmenter_from_checkpoint
    from trailblazer.segmentation.model import make_segmenter

    if resume and not ckpt.exists():
        raise InputFileError(ckpt, "--resume: no checkpoint to resume from")
    if resume:
        seg: Segmenter = segmenter_from_checkpoint(load_checkpoint(ckpt), source=ckpt)
        if seg.bands != names:
            raise InputError(
                f"--resume: the checkpoint was trained on bands {list(seg.bands)}, "
                f"not {list(names)}"
            )
        typer.echo(f"resuming from {ckpt}")
        return seg
    mean, std = band_statistics(train_ds, seed=seed)
    return make_segmenter(preset, names, mean=mean, std=std, seed=seed)


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.2f}"


def _show_epoch(m: EpochMetrics) -> None:
    """Echo one epoch's training loss and validation scores."""
    line = f"epoch {m.epoch:3d}  loss {m.train_loss:.4f}  ({m.seconds:.1f} s)"
    if m.val is not None:
        loss = m.val["loss"]
        iou = "  ".join(f"{k} {_pct(v)}" for k, v in m.val["iou"].items())
        line += (
            f"  val loss {'n/a' if loss is None else f'{loss:.4f}'}  mIoU "
            f"{_pct(m.val['miou'])}  acc {_pct(m.val['accuracy'])}  IoU% {iou}"
        )
    typer.echo(line)


@segment_app.command("train")
def train_cmd(
    flair: FlairOpt,
    output: Annotated[Path, typer.Option("--output", "-o", help="Model directory to write.")],
    epochs: Annotated[int, typer.Option("--epochs", help="Number of epochs.")] = 10,
    preset: Annotated[str, typer.Option("--preset", help="Encoder: mit-b0 … mit-b5.")] = "mit-b0",
    bands: Annotated[
        str, typer.Option("--bands", help="Image bands, from red,green,blue,nir,elevation.")
    ] = "red,green,blue",
    batch_size: BatchSizeOpt = 8,
    lr: Annotated[float, typer.Option("--lr", help="AdamW learning rate.")] = 2e-4,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    val_fraction: Annotated[
        float,
        typer.Option(
            "--val-fraction", help="Share of training patches held out when there is no val split."
        ),
    ] = 0.1,
    max_steps: Annotated[
        int | None, typer.Option("--max-steps", help="Batches per epoch at most.")
    ] = None,
    no_augment: Annotated[bool, typer.Option("--no-augment", help="No flips / rotations.")] = False,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue from the checkpoint in -o.")
    ] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace a model in -o.")] = False,
    threads: ThreadsOpt = None,
) -> None:
    """Train a SegFormer on FLAIR-format data; per-epoch loss, IoU, mIoU and accuracy."""
    from trailblazer.errors import InputError, OutputExistsError
    from trailblazer.segmentation.files import save_segmenter
    from trailblazer.segmentation.flair import flair_dataset
    from trailblazer.segmentation.train import TrainConfig, train
    from trailblazer.training.run import set_threads

    names = _bands(bands)
    ckpt = output / "checkpoint.pt"
    if (output / "trailblazer.json").exists() and not (overwrite or resume):
        raise OutputExistsError(
            f"{output}: a model is already saved here "
            "(use --overwrite, or --resume to continue training)"
        )
    if not 0 <= val_fraction < 1:
        raise InputError(f"--val-fraction must lie in [0, 1), got {val_fraction}")
    config = TrainConfig(  # checked before the data is read or the folder made
        epochs=epochs, batch_size=batch_size, lr=lr, seed=seed, max_steps_per_epoch=max_steps
    )
    set_threads(threads or 0)
    tr, va = _train_val_samples(flair, val_fraction, seed)
    typer.echo(f"FLAIR patches: {len(tr)} train, {len(va)} val; bands {','.join(names)}")
    train_ds = flair_dataset(tr, names, augment=not no_augment, seed=seed)
    val_ds = flair_dataset(va, names) if va else None
    seg = _segmenter_to_train(ckpt, resume, names, preset, train_ds, seed)
    output.mkdir(parents=True, exist_ok=True)
    history = train(
        seg,
        train_ds,
        val_ds,
        config=config,
        checkpoint_path=ckpt,
        resume=resume,
        on_epoch=_show_epoch,
    )
    save_segmenter(seg, output, overwrite=True)
    typer.echo(f"wrote {output} ({len(history)} epochs)")


@segment_app.command("predict")
def predict_cmd(
    model: ModelDirOpt,
    image: Annotated[
        Path, typer.Option("--image", help="Georeferenced image (GeoTIFF, JPEG+aux).")
    ],
    output: Annotated[Path, typer.Option("--output", "-o", help="Semantic GeoTIFF to write.")],
    window: Annotated[int, typer.Option("--window", help="Window size in pixels.")] = 512,
    overlap: Annotated[int, typer.Option("--overlap", help="Window overlap in pixels.")] = 128,
    batch_size: Annotated[int, typer.Option("--batch-size", help="Windows per forward pass.")] = 2,
    overwrite: OverwriteOpt = False,
    threads: ThreadsOpt = None,
) -> None:
    """Segment an image into semantic codes (0 unknown, 1 traversable … 5 water)."""
    import numpy as np

    from trailblazer.errors import InputError, InputFileError
    from trailblazer.io.geotiff import write_raster
    from trailblazer.io.imagery import read_image
    from trailblazer.segmentation.files import load_segmenter
    from trailblazer.segmentation.inference import segment_raster
    from trailblazer.segmentation.superclasses import SUPERCLASS_NAMES
    from trailblazer.training.run import set_threads

    check_output_file(output, GEOTIFF_SUFFIXES, "a semantic GeoTIFF", overwrite)
    set_threads(threads or 0)
    seg = load_segmenter(model)
    img = read_image(image)
    try:
        sem = segment_raster(seg, img, window=window, overlap=overlap, batch_size=batch_size)
    except InputError as exc:
        if "lacks band" in str(exc):
            raise InputFileError(image, str(exc)) from exc
        raise
    write_raster(sem.with_tags(model=model.name, image=image.name), output, overwrite=overwrite)
    counts = np.bincount(sem.data[0].ravel(), minlength=6)
    share = ", ".join(
        f"{SUPERCLASS_NAMES[k]} {100 * counts[k] / counts.sum():.1f}%"
        for k in range(6)
        if counts[k]
    )
    typer.echo(f"wrote {output} ({sem.shape[0]} x {sem.shape[1]}): {share}")


@segment_app.command("eval")
def eval_cmd(
    model: ModelDirOpt,
    flair: FlairOpt,
    split: Annotated[
        str,
        typer.Option("--split", help="train, val, test, all, or auto (test, else val, else all)."),
    ] = "auto",
    batch_size: BatchSizeOpt = 8,
    json_out: Annotated[
        Path | None, typer.Option("--json", help="Also write the scores as JSON.")
    ] = None,
    overwrite: OverwriteOpt = False,
    threads: ThreadsOpt = None,
) -> None:
    """Per-superclass IoU on FLAIR-format data, beside the paper's figures."""
    import json

    from trailblazer.errors import InputError
    from trailblazer.io.atomic import atomic_path, check_output
    from trailblazer.segmentation.files import load_segmenter
    from trailblazer.segmentation.flair import flair_dataset, scan_flair
    from trailblazer.segmentation.train import evaluate
    from trailblazer.training.run import set_threads

    if split not in ("auto", "all", "train", "val", "test"):
        raise InputError(f"--split must be train, val, test, all or auto, got {split!r}")
    if json_out is not None:
        check_output(json_out, overwrite)
    set_threads(threads or 0)
    seg = load_segmenter(model)
    samples = scan_flair(flair)
    if split == "auto":
        have = {s.split for s in samples}
        split = "test" if "test" in have else ("val" if "val" in have else "all")
    chosen = samples if split == "all" else [s for s in samples if s.split == split]
    if not chosen:
        raise InputError(f"{flair}: no patches in split {split!r}")
    res = evaluate(seg, flair_dataset(chosen, seg.bands), batch_size=batch_size)
    typer.echo(f"{model}: {len(chosen)} {split} patches, bands {','.join(seg.bands)}")
    typer.echo(res.table())
    if json_out is not None:
        with atomic_path(json_out, overwrite) as tmp:
            tmp.write_text(
                json.dumps({"split": split, "patches": len(chosen), **res.to_dict()}, indent=2)
            )
