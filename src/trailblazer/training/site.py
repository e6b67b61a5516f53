"""Real-site fine-tuning and evaluation (what ``trailblazer train/eval --site`` run).

``trailblazer train --init M --site F --demos D [--demo-tags ...] -o out.pt`` calls
:func:`train_on_site`; ``trailblazer eval --model M --site F --demos D --split
test|all -o report.json`` calls :func:`eval_on_site`. Both read the feature
stack (GeoTIFF from ``trailblazer features``) and the demonstrations (a GPX file,
or an OSM file whose ways with ``--demo-tags`` are the demonstrations), take
demonstrated OSM ways out of the inputs
(:func:`trailblazer.training.real.remove_demonstrated_bands`) and cut the site
into train/val/test blocks (:class:`trailblazer.training.real.SplitSpec`). The
blocks and crop settings are stored in the fine-tuned model file, so ``eval``
finds the same held-out blocks.

Training writes, like ``trailblazer train --data``, a checkpoint, a CSV log and
a loss-curve PNG to ``OUTPUT.train/`` after every epoch (``resume=True``
continues exactly), and the model file when all epochs are done.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputError, InputFileError, ModelFileError
from trailblazer.evaluation.metrics import HAND_TUNED_WEIGHTS, hand_tuned_costmap, predict_costmaps
from trailblazer.features.normalize import FeatureNormalization
from trailblazer.grid import transform_bounds
from trailblazer.io.atomic import check_output
from trailblazer.io.geotiff import read_raster
from trailblazer.io.gpx import read_gpx
from trailblazer.io.osm import read_osm
from trailblazer.io.osm_classes import load_class_table
from trailblazer.models.files import (
    load_costmap_model,
    load_model_file,
    load_released_msfcn,
    resolve_model,
    save_model_file,
    write_json,
)
from trailblazer.semantic import free_mask
from trailblazer.training.run import check_run_dir, epoch_writer, git_commit, resume_trainer

__all__ = ["SiteData", "load_site_data", "train_on_site", "eval_on_site"]

log = logging.getLogger(__name__)

PathLike = str | os.PathLike[str]

_OSM_SUFFIXES = (".osm", ".pbf", ".gz", ".bz2", ".xml")
#: Defaults of real-site training at ~30 m cells (crop 32 cells ≈ 1 km).
SITE_DEFAULTS: dict[str, Any] = {
    "crop": 32,
    "block_cells": 64,
    "fractions": (0.65, 0.1, 0.25),
    "split_seed": 0,
    "segment_length_m": None,
    "min_length_m": None,
}


@dataclass
class SiteData:
    """A site ready for instances: the leak-free stack and the demonstrations."""

    stack: Any  # Raster with the demonstrated bands removed
    trajectories: list[Any]  # list of Trajectory
    demo_kind: str  # "gpx" or "osm"
    demo_tags: tuple[tuple[str, str], ...]
    removed_bands: tuple[str, ...]


def load_site_data(
    site: PathLike,
    demos: PathLike,
    *,
    demo_tags: str | Sequence[str] | None = None,
    osm_classes: PathLike | None = None,
    max_speed_mps: float | None = None,
    max_gap_m: float | None = None,
    merge_ways: bool = True,
) -> SiteData:
    """Read a feature stack and its demonstrations; remove demonstrated ways from the inputs.

    Parameters
    ----------
    site : path
        Feature-stack GeoTIFF (``trailblazer features``).
    demos : path
        ``.gpx`` file, or an OSM file (``.osm``, ``.osm.gz``, ``.osm.bz2``,
        ``.osm.pbf``) whose ways with ``demo_tags`` are the demonstrations.
    demo_tags : str or list of str, optional
        ``"highway=track,path"`` (the default) — OSM demonstrations only.
    osm_classes : path, optional
        OSM class table override (as given to ``trailblazer features``).
    max_speed_mps, max_gap_m : float, optional
        GPX cleaning (see :func:`trailblazer.features.trajectories.clean_fixes`).
    merge_ways : bool
        Join OSM ways that continue one another into longer demonstrations.

    Raises
    ------
    InputFileError
        For unreadable files, or when no demonstration falls on the site.
    """
    from trailblazer.features import trajectories as tj
    from trailblazer.training.real import demonstrated_bands, remove_demonstrated_bands

    stack = read_raster(site)
    if stack.grid.crs.is_geographic:
        raise InputFileError(site, "the feature stack must be on a projected grid (metres)")
    dpath = Path(demos)
    suffix = dpath.suffix.lower()
    removed: tuple[str, ...] = ()
    tags: tuple[tuple[str, str], ...] = ()
    if suffix == ".gpx":
        if demo_tags:
            raise InputError("--demo-tags applies to OSM demonstrations, not to a GPX file")
        kw: dict[str, Any] = {"max_gap_m": max_gap_m}
        if max_speed_mps is not None:
            kw["max_speed_mps"] = max_speed_mps
        trajs = tj.gpx_trajectories(read_gpx(dpath), stack.grid, **kw)
        kind = "gpx"
    elif suffix in _OSM_SUFFIXES:
        tags = tj.parse_demo_tags(demo_tags)
        table = load_class_table(osm_classes)
        bbox = transform_bounds(stack.grid.bounds, stack.grid.crs, "EPSG:4326")
        osm = read_osm(dpath, bbox_lonlat=bbox)
        trajs = tj.osm_way_trajectories(osm, stack.grid, tags, merge=merge_ways)
        removed = demonstrated_bands(tags, table)
        stack = remove_demonstrated_bands(stack, removed, table)
        kind = "osm"
    else:
        raise InputFileError(
            dpath,
            "demonstrations must be a .gpx file or an OpenStreetMap "
            "file (.osm, .osm.gz, .osm.bz2, .osm.pbf)",
        )
    if not trajs:
        what = f" with {','.join(f'{k}={v}' for k, v in tags)}" if tags else ""
        raise InputFileError(dpath, f"no demonstration{what} falls on the site {site}")
    log.info(
        "%s: %d demonstration(s) on the site%s",
        dpath,
        len(trajs),
        f"; removed bands {removed} from the inputs" if removed else "",
    )
    return SiteData(stack, trajs, kind, tags, removed)


def _spec_from(params: dict[str, Any]) -> Any:
    from trailblazer.training.real import SplitSpec

    return SplitSpec(
        int(params["block_cells"]), tuple(params["fractions"]), int(params["split_seed"])
    )


def _instances(data: SiteData, split: str, params: dict[str, Any]) -> Any:
    from trailblazer.training.real import site_instances

    return site_instances(
        data.stack,
        data.trajectories,
        split=split,
        spec=_spec_from(params),
        crop=int(params["crop"]),
        segment_length_m=params["segment_length_m"],
        min_length_m=params["min_length_m"],
        restrict_crops=True,
    )


def train_on_site(
    *,
    init: str | PathLike | None,
    site: PathLike,
    demos: PathLike,
    output: PathLike,
    demo_tags: str | Sequence[str] | None = None,
    epochs: int = 20,
    batch_size: int = 16,
    lr: float = 5e-4,
    seed: int = 0,
    crop: int = SITE_DEFAULTS["crop"],
    block_cells: int = SITE_DEFAULTS["block_cells"],
    fractions: tuple[float, float, float] = SITE_DEFAULTS["fractions"],
    split_seed: int = SITE_DEFAULTS["split_seed"],
    segment_length_m: float | None = None,
    g_ratio: float = 0.9,
    path_cost_weight: float = 0.0,
    path_cost_margin: float = 0.2,
    osm_classes: PathLike | None = None,
    resume: bool = False,
    overwrite: bool = False,
    threads: int = 0,
    time_budget_s: float | None = None,
    progress: Callable[[int, int, float], None] | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Fine-tune a costmap model on a real site's training blocks.

    Parameters
    ----------
    init : str or path, optional
        Model to start from: a shipped name (default ``sim``) or a model file.
    site, demos, demo_tags, osm_classes
        See :func:`load_site_data`.
    output : path
        Model file to write; checkpoints, ``log.csv`` and ``loss.png`` go to
        ``OUTPUT.train/``.
    epochs, batch_size, lr, seed
        Training options (Adam, cosine schedule, dihedral augmentation).
    g_ratio : float
        Weight of the path cost in the differentiable A*'s ``f`` (0.5: A*; closer to 1
        makes the search follow the costs more than the straight-line heuristic). The
        default 0.9 worked on North Bayreuth, where 0.5 collapsed to uniform costs
        (docs/recipe_bayreuth.md).
    path_cost_weight, path_cost_margin : float
        Weight and margin of the path-cost margin term added to the history loss
        (:func:`trailblazer.training.losses.path_cost_margin_loss`; weight 0: the
        paper's loss alone).
    crop, block_cells, fractions, split_seed, segment_length_m
        Instances and blocks (see :func:`trailblazer.training.real.site_instances`).
    resume : bool
        Continue the run in ``OUTPUT.train/`` (the data is rebuilt identically).
    time_budget_s : float, optional
        Stop after the epoch that passes this many seconds (resume later).

    Returns
    -------
    dict
        ``finished``, ``epoch``, ``history``, ``model`` (path or None),
        ``instances`` (counts per split).
    """
    import torch

    from trailblazer.training.trainer import TrainConfig, Trainer

    if threads > 0:
        torch.set_num_threads(int(threads))
    out = Path(output)
    work = out.with_name(out.name + ".train")
    if not resume:
        check_output(out, overwrite)
        check_run_dir(work, overwrite=overwrite, create=False)  # fail before reading data
    init_path = resolve_model(init)
    init_doc = load_model_file(init_path)
    norm = FeatureNormalization.from_dict(init_doc["normalization"])
    params = {
        "crop": int(crop),
        "block_cells": int(block_cells),
        "fractions": [float(f) for f in fractions],
        "split_seed": int(split_seed),
        "segment_length_m": segment_length_m,
        "min_length_m": None,
    }
    data = load_site_data(site, demos, demo_tags=demo_tags, osm_classes=osm_classes)
    train_in = _instances(data, "train", params)
    val_in = _instances(data, "val", params)
    if len(train_in) == 0:
        raise InputError(
            f"no training instance on {site}: the demonstrations are too short "
            f"or the blocks too small for {crop}-cell crops"
        )
    train_ds = train_in.to_dataset(norm)
    val_ds = val_in.to_dataset(norm)
    log.info(
        "fine-tuning on %d training and %d validation segments (crops of %d cells)",
        len(train_ds),
        len(val_ds),
        train_in.crop,
    )

    if resume:
        trainer = resume_trainer(work, epochs=epochs, device=device)
    else:
        work.mkdir(exist_ok=True)  # checked before the data was read
        # No weight decay: the history loss's gradients are tiny (a mean over every cell of
        # every crop), so Adam's L2 term would outweigh them and drag the weights instead.
        cfg = TrainConfig(
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            weight_decay=0.0,
            crop=0,
            augment=True,
            val_fraction=0.0,
            seed=seed,
            g_ratio=float(g_ratio),
            path_cost_weight=float(path_cost_weight),
            path_cost_margin=float(path_cost_margin),
            net=dict(init_doc["config"]),
        )
        trainer = Trainer(cfg, channels=train_ds.channels, device=device)
        trainer.model.load_state_dict(init_doc["state_dict"])
        if len(val_ds):
            trainer.best_val = trainer.validate(val_ds)  # fine-tuning must beat its start
            trainer.best_state = {
                k: v.detach().clone() for k, v in trainer.model.state_dict().items()
            }
            log.info("validation loss of the initial model: %.5f", trainer.best_val)
    init_val = trainer.best_val if not trainer.history else None

    trainer.fit(
        train_ds,
        val_ds,
        on_epoch_end=epoch_writer(work, "Fine-tuning on a real site"),
        progress=progress,
        time_budget_s=time_budget_s,
    )
    cfg = trainer.config
    finished = trainer.epoch >= cfg.epochs
    counts = {"train": len(train_ds), "val": len(val_ds)}
    model_path = None
    if finished:
        hist = trainer.history
        vals = [h["val_loss"] for h in hist]
        best = int(np.nanargmin(vals)) if hist and np.isfinite(vals).any() else len(hist) - 1
        kept_init = bool(hist) and trainer.best_val < min(vals)  # no epoch beat the start
        meta = {
            "data": {
                "site": str(site),
                "demos": str(demos),
                "demo_kind": data.demo_kind,
                "demo_tags": [f"{k}={v}" for k, v in data.demo_tags],
                "removed_bands": list(data.removed_bands),
                "instances": counts,
            },
            "site_training": {
                **params,
                "segment_length_m": train_in.meta["segment_length_m"],
                "min_length_m": train_in.meta["min_length_m"],
                "crop": train_in.crop,
                "demo_tags": [f"{k}={v}" for k, v in data.demo_tags],
                "removed_bands": list(data.removed_bands),
            },
            "init": {
                "path": str(init_path),
                "name": str(init) if init else "sim",
                "commit": init_doc.get("metadata", {}).get("commit"),
            },
            "command": " ".join(["trailblazer", *sys.argv[1:]]) if sys.argv else "",
            "commit": git_commit(),
            "seed": cfg.seed,
            "train_config": cfg.to_dict(),
            "epochs": trainer.epoch,
            "train_seconds": round(sum(h["epoch_s"] for h in hist), 1),
            "best_epoch": 0 if kept_init else best + 1,
            "train_loss": hist[best]["train_loss"] if hist else None,
            "val_loss": trainer.best_val
            if kept_init
            else (hist[best]["val_loss"] if hist else None),
            "initial_val_loss": init_val,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "torch": str(torch.__version__),
        }
        model_path = save_model_file(
            out,
            trainer.final_state(),
            config=trainer.net_config.to_dict(),
            normalization=norm.to_dict(),
            lethal_semantic=list(init_doc.get("lethal_semantic", [])),
            max_slope_deg=init_doc.get("max_slope_deg"),
            metadata=meta,
            overwrite=overwrite or resume,
        )
        log.info(
            "wrote %s (%s)",
            model_path,
            "no epoch beat the initial model: its weights are kept"
            if kept_init
            else f"best epoch {best + 1}",
        )
    else:
        log.info("stopped after epoch %d of %d: continue with --resume", trainer.epoch, cfg.epochs)
    return {
        "finished": finished,
        "epoch": trainer.epoch,
        "history": trainer.history,
        "model": str(model_path) if model_path else None,
        "instances": counts,
    }


def eval_on_site(
    *,
    model: str | PathLike | None,
    site: PathLike,
    demos: PathLike,
    output: PathLike | None,
    split: str = "test",
    demo_tags: str | Sequence[str] | None = None,
    sim_model: str | PathLike | None = None,
    released: PathLike | None = None,
    osm_classes: PathLike | None = None,
    crop: int | None = None,
    lethal: Sequence[int] = (),
    overwrite: bool = False,
    threads: int = 0,
    progress: Callable[[int], None] | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Evaluate a model and the baselines on a real site's held-out demonstrations.

    Parameters
    ----------
    model : str or path, optional
        The model to evaluate (shipped name or file; default ``sim``).
    site, demos, demo_tags, osm_classes
        See :func:`load_site_data`. The demonstrated ways are removed from the
        inputs of every method.
    output : path, optional
        JSON report to write.
    split : {"test", "val", "train", "all"}
        ``test`` uses the held-out blocks recorded in ``model`` (or the default
        blocks for a model not fine-tuned on a site); ``all`` every demonstration.
    sim_model : str or path, optional
        The ``sim_only`` baseline (default: the model ``model`` was fine-tuned
        from, else the shipped default).
    released : path, optional
        The original released MSFCN weights (``released`` method).
    crop : int, optional
        Crop side (default: the model's training crop, else 32).
    lethal : sequence of int
        Semantic codes no method may enter (default none).

    Returns
    -------
    dict
        The report (``summary`` maps each method to ``mhd_median_m``,
        ``within_1_cell``, ``within_3_cells``, ``length_ratio_median``).
    """
    import torch

    from trailblazer.evaluation.real import evaluate_site, released_inputs

    if output is not None:
        check_output(output, overwrite)
    if threads > 0:
        torch.set_num_threads(int(threads))
    net, norm, mdoc = load_costmap_model(model, device=device)
    meta = mdoc.get("metadata", {})
    trained = meta.get("site_training")
    params = {**SITE_DEFAULTS, **(trained or {})}
    if "fractions" in params:
        params["fractions"] = tuple(params["fractions"])
    if crop is not None:
        params["crop"] = int(crop)
    if split in ("test", "val") and trained is None:
        log.warning(
            "the model was not fine-tuned on a site: using the default blocks for split %r", split
        )
    if demo_tags is None and trained is not None and trained.get("demo_tags"):
        demo_tags = list(trained["demo_tags"])
    sim_ref = sim_model
    if sim_ref is None:  # the model it was fine-tuned from, else the shipped default
        init_meta = meta.get("init") or {}
        cands = [init_meta.get("path"), init_meta.get("name"), None]
        for cand in cands:
            try:
                sim_ref = str(resolve_model(cand))
                break
            except ModelFileError:
                continue
        else:
            raise InputError(
                "no model for the sim_only baseline: the model's init and the "
                "default model are not available; give --sim-model"
            )
    sim_net, sim_norm, _ = load_costmap_model(sim_ref, device=device)

    data = load_site_data(site, demos, demo_tags=demo_tags, osm_classes=osm_classes)
    inst = _instances(data, split, params)
    if len(inst) == 0:
        raise InputError(
            f"no {split} instance on {site} (demonstrations too short, or no "
            f"crop of {params['crop']} cells fits the {split} blocks)"
        )
    x = inst.normalized(norm)
    maps: dict[str, np.ndarray] = {
        "model": predict_costmaps(net, x, device=device),
        "sim_only": predict_costmaps(sim_net, inst.normalized(sim_norm), device=device),
        "hand_tuned": hand_tuned_costmap(x),
    }
    if released is not None:
        rnet = load_released_msfcn(released)
        xr = released_inputs(data.stack, inst.origins, inst.crop)
        with torch.no_grad():
            maps["released"] = np.concatenate(
                [
                    rnet.costmap(torch.from_numpy(xr[k : k + 64]))[:, 0].numpy()
                    for k in range(0, len(xr), 64)
                ]
            )
    blocked = None
    if lethal:
        blocked = ~free_mask(np.nan_to_num(inst.layers[:, 0], nan=0).astype(np.int64), lethal)
    res = evaluate_site(
        maps, inst.paths, inst.cell_size_m, blocked=blocked, sources=inst.sources, progress=progress
    )
    order = ["model", "sim_only", "hand_tuned", "straight_line", "released"]
    res["summary"] = {m: res["summary"][m] for m in order if m in res["summary"]}
    report = {
        "site": str(site),
        "demos": str(demos),
        "split": split,
        "model": str(resolve_model(model)),
        "model_metadata": {
            k: meta.get(k) for k in ("commit", "seed", "epochs", "train_seconds", "val_loss")
        },
        "sim_model": str(resolve_model(sim_ref)),
        "released": str(released) if released is not None else None,
        "demo_kind": data.demo_kind,
        "demo_tags": [f"{k}={v}" for k, v in data.demo_tags],
        "removed_bands": list(data.removed_bands),
        "instances_count": len(inst),
        "crop": inst.crop,
        "cell_size_m": inst.cell_size_m,
        "split_spec": inst.meta["split_spec"],
        "segment_length_m": inst.meta["segment_length_m"],
        "lethal_semantic": [int(c) for c in lethal],
        "hand_tuned_weights": HAND_TUNED_WEIGHTS,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        **res,
    }
    if output is not None:
        write_json(report, output, overwrite)
    return report
