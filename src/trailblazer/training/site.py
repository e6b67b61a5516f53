"""Real-site fine-tuning and evaluation (what ``trailblazer train-site`` / ``eval-site`` run).

``trailblazer train-site --init M --site F --demos D [--demo-tags ...] -o out.pt``
calls :func:`train_on_site`; ``trailblazer eval-site --model M --site F --demos D
--split test|all -o report.json`` calls :func:`eval_on_site`. Both read the
feature stack (GeoTIFF from ``trailblazer features``) and the demonstrations (a
GPX file, or an OSM file whose ways with ``--demo-tags`` are the
demonstrations), given as a :class:`SiteSource`; take demonstrated OSM ways out
of the inputs (:func:`trailblazer.training.real.remove_demonstrated_bands`) and
cut the site into train/val/test blocks and crops (:class:`SiteBlocks`). The
blocks and crop settings are stored in the fine-tuned model file, so evaluation
finds the same held-out blocks.

Training (:class:`SiteTrainOptions`) writes, like ``trailblazer train``, a
checkpoint, a CSV log and a loss-curve PNG to ``OUTPUT.train/`` after every
epoch (``resume=True`` continues exactly), and the model file when all epochs
are done.

The network's input bands are chosen here (``SiteTrainOptions.bands``, ``train-site
--bands``): by default those of the model fine-tuned (the shipped ``sim`` reads
semantic, height, slope, intensity); other bands, such as ``red,green,blue`` of an
imagery-only site, train a new network from random weights (``--init`` left out,
or ``none``), since no shipped model reads them. The model file records the bands
and the site's cell size (``bands``, ``cell_size_m``). The evaluation refuses a
site that cannot give the evaluated model's bands, and leaves out (naming why) a
baseline model whose bands the site does not measure; the hand-tuned costmap reads
the terrain bands, whose unmeasured terms count 0.

Examples
--------
>>> blocks = SiteBlocks.from_model({"crop": 16, "fractions": [0.8, 0, 0.2], "demo_tags": []})
>>> blocks.crop, blocks.block_cells, blocks.fractions
(16, 64, (0.8, 0.0, 0.2))
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trailblazer.errors import InputError, InputFileError, ModelFileError
from trailblazer.evaluation.metrics import HAND_TUNED_WEIGHTS, hand_tuned_costmap, predict_costmaps
from trailblazer.features.normalize import (
    NETWORK_BANDS,
    FeatureNormalization,
    check_bands,
    stack_band_problem,
)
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
from trailblazer.semantic import LETHAL_SEMANTIC, free_mask
from trailblazer.training.dataset import MIN_CROP
from trailblazer.training.real import (
    RealInstances,
    SplitSpec,
    demonstrated_bands,
    remove_demonstrated_bands,
    site_instances,
)
from trailblazer.training.run import (
    RunFolder,
    best_epoch,
    check_resumed_run,
    check_run_dir,
    check_run_options,
    fit_and_save,
    model_metadata,
    resume_trainer,
    set_threads,
    trained_model_summary,
)

if TYPE_CHECKING:
    from trailblazer.training.dataset import PathDataset
    from trailblazer.training.trainer import TrainConfig, Trainer

__all__ = [
    "SiteBlocks",
    "SiteData",
    "SiteEvalOptions",
    "SiteSource",
    "SiteTrainOptions",
    "eval_on_site",
    "load_site_data",
    "train_on_site",
]

log = logging.getLogger(__name__)

PathLike = str | os.PathLike[str]

_OSM_SUFFIXES = (".osm", ".pbf", ".gz", ".bz2", ".xml")


@dataclass
class SiteData:
    """A site ready for instances: the leak-free stack and the demonstrations."""

    stack: Any  # Raster with the demonstrated bands removed
    trajectories: list[Any]  # list of Trajectory
    demo_kind: str  # "gpx" or "osm"
    demo_tags: tuple[tuple[str, str], ...]
    removed_bands: tuple[str, ...]

    def tag_strings(self) -> list[str]:
        """The demonstration tags as ``key=value`` strings."""
        return [f"{k}={v}" for k, v in self.demo_tags]


@dataclass(frozen=True)
class SiteSource:
    """A site and its demonstrations, as :func:`load_site_data` reads them.

    Parameters
    ----------
    site : path
        Feature-stack GeoTIFF (``trailblazer features``).
    demos : path
        ``.gpx`` file or OSM file of the demonstrations.
    demo_tags : str or list of str, optional
        OSM ways used as demonstrations (default ``highway=track,path``).
    osm_classes : path, optional
        OSM class table override (as given to ``trailblazer features``).
    """

    site: PathLike
    demos: PathLike
    demo_tags: str | Sequence[str] | None = None
    osm_classes: PathLike | None = None

    def load(self) -> SiteData:
        """The site data (:func:`load_site_data`)."""
        return load_site_data(
            self.site, self.demos, demo_tags=self.demo_tags, osm_classes=self.osm_classes
        )


@dataclass(frozen=True)
class SiteBlocks:
    """How a site is cut into instances (stored in fine-tuned model files).

    Defaults suit ~30 m cells (a crop of 32 cells ≈ 1 km). See
    :func:`trailblazer.training.real.site_instances` and
    :class:`~trailblazer.training.real.SplitSpec`.

    Parameters
    ----------
    crop : int
        Crop side in cells.
    block_cells : int
        Side of the square train / val / test blocks in cells.
    fractions : (float, float, float)
        Shares of the blocks for train, val and test.
    split_seed : int
        Seed of the block permutation.
    segment_length_m, min_length_m : float, optional
        Target and minimum segment length (default: from the crop side).
    """

    crop: int = 32
    block_cells: int = 64
    fractions: tuple[float, float, float] = (0.65, 0.1, 0.25)
    split_seed: int = 0
    segment_length_m: float | None = None
    min_length_m: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "crop", int(self.crop))
        object.__setattr__(self, "block_cells", int(self.block_cells))
        object.__setattr__(self, "fractions", tuple(float(f) for f in self.fractions))
        object.__setattr__(self, "split_seed", int(self.split_seed))
        if self.crop < MIN_CROP:
            raise InputError(
                f"the crop side must be at least {MIN_CROP} cells, got {self.crop}: a smaller "
                "crop holds the start and the goal side by side at most"
            )

    @classmethod
    def from_model(cls, trained: Mapping[str, Any] | None, crop: int | None = None) -> SiteBlocks:
        """The blocks a model's ``site_training`` metadata records (defaults without).

        ``crop`` overrides the recorded crop side.
        """
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in (trained or {}).items() if k in names}
        if crop is not None:
            kw["crop"] = crop
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (``fractions`` as a list)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["fractions"] = list(self.fractions)
        return d

    def instances(self, data: SiteData, split: str) -> RealInstances:
        """The instances of ``split`` (crops wholly inside the split's blocks)."""
        return site_instances(
            data.stack,
            data.trajectories,
            split=split,
            spec=SplitSpec(self.block_cells, self.fractions, self.split_seed),
            crop=self.crop,
            segment_length_m=self.segment_length_m,
            min_length_m=self.min_length_m,
            restrict_crops=True,
        )


@dataclass(frozen=True)
class SiteTrainOptions:
    """Options of fine-tuning on a site (stored, as a ``TrainConfig``, in the model file).

    Parameters
    ----------
    epochs, batch_size, lr, seed
        Training options (Adam without weight decay, cosine schedule, dihedral
        augmentation, whole crops).
    g_ratio : float
        Weight of the path cost in the differentiable A*'s ``f`` (0.5: A*; closer to 1
        makes the search follow the costs more than the straight-line heuristic). The
        default 0.9 worked on North Bayreuth, where 0.5 collapsed to uniform costs
        (docs/recipe_bayreuth.md).
    path_cost_weight, path_cost_margin : float
        Weight and margin of the path-cost margin term added to the history loss
        (:func:`trailblazer.training.losses.path_cost_margin_loss`; weight 0: the
        paper's loss alone).
    blocks : SiteBlocks
        Instances and blocks.
    bands : tuple of str, optional
        The stack bands the network reads, in channel order (any of
        :data:`~trailblazer.features.normalize.INPUT_BANDS`). None: the init model's.
        Bands other than the init model's need a new network (``init`` None or
        ``"none"``). On ``resume`` give the bands the run started with.
    """

    epochs: int = 20
    batch_size: int = 16
    lr: float = 5e-4
    seed: int = 0
    g_ratio: float = 0.9
    path_cost_weight: float = 0.0
    path_cost_margin: float = 0.2
    blocks: SiteBlocks = field(default_factory=SiteBlocks)
    bands: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.bands is not None:
            object.__setattr__(self, "bands", check_bands(self.bands, "--bands"))

    def train_config(self, net: dict[str, Any]) -> TrainConfig:
        """The :class:`~trailblazer.training.trainer.TrainConfig` of a new run."""
        from trailblazer.training.trainer import TrainConfig

        # No weight decay: the history loss's gradients are tiny (a mean over every cell of
        # every crop), so Adam's L2 term would outweigh them and drag the weights instead.
        return TrainConfig(
            epochs=self.epochs,
            batch_size=self.batch_size,
            lr=self.lr,
            weight_decay=0.0,
            crop=0,
            augment=True,
            val_fraction=0.0,
            seed=self.seed,
            g_ratio=float(self.g_ratio),
            path_cost_weight=float(self.path_cost_weight),
            path_cost_margin=float(self.path_cost_margin),
            net=dict(net),
        )


@dataclass(frozen=True)
class SiteEvalOptions:
    """What :func:`eval_on_site` evaluates and compares.

    Parameters
    ----------
    split : {"test", "val", "train", "all"}
        ``test`` uses the held-out blocks recorded in the model (or the default
        blocks for a model not fine-tuned on a site); ``all`` every demonstration.
    sim_model : str or path, optional
        The ``sim_only`` baseline (default: the model the evaluated one was
        fine-tuned from, else the shipped default).
    released : path, optional
        The original released MSFCN weights (``released`` method).
    crop : int, optional
        Crop side (default: the model's training crop, else 32).
    lethal : sequence of int
        Semantic codes no method may enter (default none).
    """

    split: str = "test"
    sim_model: str | PathLike | None = None
    released: PathLike | None = None
    crop: int | None = None
    lethal: Sequence[int] = ()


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


def train_on_site(
    *,
    source: SiteSource,
    output: PathLike,
    init: str | PathLike | None = None,
    options: SiteTrainOptions | None = None,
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
    source : SiteSource
        The feature stack and the demonstrations.
    output : path
        Model file to write; checkpoints, ``log.csv`` and ``loss.png`` go to
        ``OUTPUT.train/``.
    init : str or path, optional
        Model to start from: a shipped name or a model file; ``"none"``: a new network
        (random weights from ``options.seed``). Default: ``sim``, or a new network when
        ``options.bands`` are not sim's.
    options : SiteTrainOptions, optional
        Training options and blocks (default :class:`SiteTrainOptions()`).
    resume : bool
        Continue the run in ``OUTPUT.train/`` (the data is rebuilt identically
        from ``options.blocks``). Options or data other than the run began with, but
        ``options.epochs``, are refused (:func:`~trailblazer.training.run.check_resumed_run`).
    time_budget_s : float, optional
        Stop after the epoch that passes this many seconds (resume later).

    Returns
    -------
    dict
        ``finished``, ``epoch``, ``history``, ``model`` (path or None),
        ``instances`` (counts per split).
    """
    opts = options or SiteTrainOptions()
    check_run_options(threads=threads, time_budget_s=time_budget_s)
    out, work = _train_paths(output, resume=resume, overwrite=overwrite)
    init_path, init_doc = _load_init(init, opts.bands)  # a foreign or damaged --init stops here
    bands = tuple(init_doc["bands"])
    opts.train_config(init_doc["config"])  # checks the options
    set_threads(threads)
    norm = FeatureNormalization.from_dict(init_doc["normalization"])
    data = source.load()
    _require_bands(data, bands, source.site, "the network trained")
    _require_varying_bands(data, bands, source.site)
    train_in, train_ds, val_ds = _site_datasets(data, opts.blocks, norm, source.site, bands)
    trainer = _site_trainer(
        work, opts, (init_path, init_doc), train_ds, val_ds, resume=resume, device=device
    )
    init_val = trainer.best_val if not trainer.history and init_path is not None else None
    counts = {"train": len(train_ds), "val": len(val_ds)}
    head = _model_head(source, data, counts, opts.blocks, train_in, (init, init_path, init_doc))
    data_key = _data_key(head, train_in)
    check_resumed_run(work, trainer, data_key=data_key)
    trainer.data_key = data_key
    save = partial(_save_site_model, out=out, head=head, init_val=init_val, init_doc=init_doc)
    save = partial(save, norm=norm, cell_size_m=train_in.cell_size_m)
    with RunFolder(work, resumed=trainer if resume else None) as folder:
        result = fit_and_save(
            trainer,
            train_ds,
            val_ds,
            work=work,
            title="Fine-tuning on a real site",
            save=partial(save, overwrite=overwrite or resume),
            progress=progress,
            time_budget_s=time_budget_s,
            folder=folder,
        )
    return {**result, "instances": counts}


def _train_paths(output: PathLike, *, resume: bool, overwrite: bool) -> tuple[Path, Path]:
    """The model file and its run folder ``OUTPUT.train/``, checked before data is read.

    Raises
    ------
    OutputExistsError
        Unless resuming, if the model file or a run in the folder exists, without ``overwrite``.
    InputFileError
        Unless resuming, if the output folder is missing or not writable.
    """
    out = Path(output)
    work = out.with_name(out.name + ".train")
    if not resume:
        check_output(out, overwrite)
        check_run_dir(work, overwrite=overwrite, create=False)  # fail before reading data
    return out, work


def _model_head(
    source: SiteSource,
    data: SiteData,
    counts: dict[str, int],
    blocks: SiteBlocks,
    train_in: RealInstances,
    init: tuple[str | PathLike | None, Path | None, dict[str, Any]],
) -> dict[str, Any]:
    """The model file's ``data``, ``site_training`` and ``init`` records.

    ``init`` is ``(init as given, its path or None, its model file dict)``.
    """
    given, init_path, init_doc = init
    return {
        "data": _data_record(source, data, counts),
        "site_training": _blocks_record(blocks, train_in, data),
        "init": _init_record(given, init_path, init_doc),
    }


def _data_key(head: dict[str, Any], train_in: RealInstances) -> dict[str, Any]:
    """What a resumed run must train on again: the model head's data without its paths.

    The site and demonstrations are named by their instance counts, demonstration kind
    and tags, blocks and crops, and the grid's cell size: a path may change between
    runs (a folder moved, another working folder) while the data stays the same.
    """
    data = {k: v for k, v in head["data"].items() if k not in ("site", "demos")}
    return {**data, "site_training": head["site_training"], "cell_size_m": train_in.cell_size_m}


def _load_init(
    init: str | PathLike | None, bands: tuple[str, ...] | None
) -> tuple[Path | None, dict[str, Any]]:
    """The model file to fine-tune, or a new network's fields (path None), for ``bands``.

    ``init`` ``"none"``, or left out with ``bands`` other than the default model's
    (:data:`~trailblazer.features.normalize.NETWORK_BANDS`), gives a new network: the
    default :class:`~trailblazer.models.costmap_net.CostmapNetConfig` reading ``bands``
    with the default normalisation, the package's lethal classes and no slope rule.

    Raises
    ------
    ModelFileError
        If the model is missing, damaged, of another architecture (the loader's checks),
        or reads other bands than ``bands``.
    """
    from trailblazer.models.costmap_net import CostmapNetConfig

    new = (init is not None and str(init).lower() == "none") or (
        init is None and bands is not None and bands != NETWORK_BANDS
    )
    if new:
        chosen = bands or NETWORK_BANDS
        log.info("training a new network on the bands %s (random weights)", ", ".join(chosen))
        return None, {
            "config": CostmapNetConfig(in_channels=len(chosen)).to_dict(),
            "normalization": FeatureNormalization().to_dict(),
            "lethal_semantic": list(LETHAL_SEMANTIC),
            "max_slope_deg": None,
            "bands": list(chosen),
            "state_dict": None,
            "metadata": {},
        }
    path = resolve_model(init)
    doc = load_model_file(path)
    if bands is not None and bands != tuple(doc["bands"]):
        raise ModelFileError(
            path,
            f"the model reads the bands {','.join(doc['bands'])}, --bands asks for "
            f"{','.join(bands)}: leave out --init (or give --init none) to train a new network "
            f"on {','.join(bands)}, or give --bands {','.join(doc['bands'])}",
        )
    return path, doc


def _require_bands(data: SiteData, bands: Sequence[str], site: PathLike, reader: str) -> None:
    """Refuse a site whose stack cannot give ``bands`` (what ``reader`` reads).

    Raises
    ------
    InputFileError
        Naming the site, the bands missing or not measured and how to get them.
    """
    problem = stack_band_problem(data.stack, bands)
    if problem is not None:
        raise InputFileError(
            site,
            f"{reader} reads the bands {', '.join(bands)}, but the feature stack {problem}; "
            "or choose bands it has (trailblazer train-site --bands ...)",
        )


def _require_varying_bands(data: SiteData, bands: Sequence[str], site: PathLike) -> None:
    """Refuse training on bands that all hold one value over the site; warn of those that do.

    A network reading only constant inputs learns one cost for every cell: ``--bands
    intensity`` on a stack without LiDAR (intensity is a stand-in there) and ``--bands
    semantic`` on one without land cover trained "successfully" into a flat costmap.

    Raises
    ------
    InputFileError
        If every band of ``bands`` is constant (or has no value) over the site.
    """
    flat = []
    for b in dict.fromkeys(bands):
        values = np.asarray(data.stack.band(b))
        finite = values[np.isfinite(values)]
        if finite.size == 0 or finite.min() == finite.max():
            flat.append(b)
    if not flat:
        return
    said = ", ".join(flat)
    if len(flat) == len(set(bands)):
        raise InputFileError(
            site,
            f"the bands {said} hold one value over the whole site (unmeasured, or a stand-in): "
            "a network reading only them learns one cost for every cell; choose bands that vary "
            "over the site (trailblazer train-site --bands ...)",
        )
    log.warning(
        "%s: the bands %s hold one value over the whole site; the network learns nothing from them",
        site,
        said,
    )


def _site_datasets(
    data: SiteData,
    blocks: SiteBlocks,
    norm: FeatureNormalization,
    site: PathLike,
    bands: Sequence[str],
) -> tuple[RealInstances, PathDataset, PathDataset]:
    """The training instances, and the training and validation datasets of ``bands``.

    Raises
    ------
    InputError
        If the crop is larger than the site, or no training instance fits the blocks.
    """
    rows, cols = data.stack.shape
    if blocks.crop > min(rows, cols):
        raise InputError(
            f"the crop of {blocks.crop} cells is larger than the site {site} ({rows} x "
            f"{cols} cells): cover a larger area with trailblazer features, or fine-tune "
            f"with SiteBlocks(crop={min(rows, cols)}) or less"
        )
    train_in = blocks.instances(data, "train")
    val_in = blocks.instances(data, "val")
    if len(train_in) == 0:
        raise InputError(
            f"no training instance on {site}: the demonstrations are too short "
            f"or the blocks too small for {blocks.crop}-cell crops"
        )
    train_ds = train_in.to_dataset(norm, bands=bands)
    val_ds = val_in.to_dataset(norm, bands=bands)
    log.info(
        "fine-tuning on %d training and %d validation segments (crops of %d cells)",
        len(train_ds),
        len(val_ds),
        train_in.crop,
    )
    return train_in, train_ds, val_ds


def _site_trainer(
    work: Path,
    opts: SiteTrainOptions,
    init: tuple[Path | None, dict[str, Any]],
    train_ds: PathDataset,
    val_ds: PathDataset,
    *,
    resume: bool,
    device: str,
) -> Trainer:
    """The resumed trainer, or a new one holding the init model's weights and validation loss.

    A new network (init path None) keeps the trainer's random weights (seeded) and no
    initial validation loss, so the best epoch is kept.

    Raises
    ------
    ModelFileError
        If the init model's (``(path, model file dict)``) weights do not fit it.
    InputFileError
        If the checkpoint resumed takes other input layers than the site's data.
    """
    from trailblazer.training.trainer import Trainer

    init_path, init_doc = init
    if resume:
        trainer = resume_trainer(work, epochs=opts.epochs, device=device)
        check_resumed_run(work, trainer, opts.train_config(init_doc["config"]))
        if trainer.net_config.in_channels != train_ds.channels:
            raise InputFileError(
                work / "checkpoint.pt",
                f"the run's network takes {trainer.net_config.in_channels} input layers, the "
                f"site's data has {train_ds.channels}: resume it on the site it was started on",
            )
        return trainer
    trainer = Trainer(
        opts.train_config(init_doc["config"]), channels=train_ds.channels, device=device
    )
    if init_path is None:
        return trainer
    try:
        trainer.model.load_state_dict(init_doc["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise ModelFileError(
            init_path, f"its weights do not fit the network ({str(exc).splitlines()[0]})"
        ) from None
    if len(val_ds):
        trainer.best_val = trainer.validate(val_ds)  # fine-tuning must beat its start
        trainer.best_state = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}
        log.info("validation loss of the initial model: %.5f", trainer.best_val)
    return trainer


def _init_record(
    init: str | PathLike | None, path: Path | None, doc: dict[str, Any]
) -> dict[str, Any]:
    """The model file's ``init``: the model fine-tuned (path None, name "none": a new network)."""
    name = str(init) if init else ("sim" if path is not None else "none")
    commit = doc.get("metadata", {}).get("commit")
    return {"path": str(path) if path is not None else None, "name": name, "commit": commit}


def _data_record(source: SiteSource, data: SiteData, counts: dict[str, int]) -> dict[str, Any]:
    """The model file's ``data``: the site, the demonstrations and the instance counts."""
    return {
        "site": str(source.site),
        "demos": str(source.demos),
        "demo_kind": data.demo_kind,
        "demo_tags": data.tag_strings(),
        "removed_bands": list(data.removed_bands),
        "instances": counts,
    }


def _blocks_record(blocks: SiteBlocks, train_in: RealInstances, data: SiteData) -> dict[str, Any]:
    """The model file's ``site_training``: blocks and crops as used, the demonstrations."""
    return {
        **blocks.to_dict(),
        "segment_length_m": train_in.meta["segment_length_m"],
        "min_length_m": train_in.meta["min_length_m"],
        "crop": train_in.crop,
        "demo_tags": data.tag_strings(),
        "removed_bands": list(data.removed_bands),
    }


def _save_site_model(
    trainer: Trainer,
    out: Path,
    head: dict[str, Any],
    *,
    init_val: float | None,
    init_doc: dict[str, Any],
    norm: FeatureNormalization,
    cell_size_m: float,
    overwrite: bool,
) -> Path:
    """Write the fine-tuned model: the best epoch's weights, or the init's if none beat it.

    The model file records the init's bands and the site's cell size ``cell_size_m``.
    """
    hist = trainer.history
    vals = [h["val_loss"] for h in hist]
    best = best_epoch(hist)
    kept_init = bool(hist) and trainer.best_val < min(vals)  # no epoch beat the start
    kept = {
        "best_epoch": 0 if kept_init else best + 1,
        "train_loss": hist[best]["train_loss"] if hist else None,
        "val_loss": trainer.best_val if kept_init else (hist[best]["val_loss"] if hist else None),
        "initial_val_loss": init_val,
    }
    model_path = save_model_file(
        out,
        trainer.final_state(),
        config=trainer.net_config.to_dict(),
        normalization=norm.to_dict(),
        lethal_semantic=list(init_doc.get("lethal_semantic", [])),
        max_slope_deg=init_doc.get("max_slope_deg"),
        bands=init_doc["bands"],
        cell_size_m=cell_size_m,
        metadata=model_metadata(trainer, head, kept),
        overwrite=overwrite,
    )
    log.info(
        "wrote %s (%s)",
        model_path,
        "no epoch beat the initial model: its weights are kept"
        if kept_init
        else f"best epoch {best + 1}",
    )
    return model_path


def eval_on_site(
    *,
    source: SiteSource,
    output: PathLike | None,
    model: str | PathLike | None = None,
    options: SiteEvalOptions | None = None,
    overwrite: bool = False,
    threads: int = 0,
    progress: Callable[[int], None] | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Evaluate a model and the baselines on a real site's held-out demonstrations.

    Parameters
    ----------
    source : SiteSource
        The feature stack and the demonstrations; the demonstrated ways are
        removed from the inputs of every method. Without ``demo_tags``, those the
        model was fine-tuned with.
    output : path, optional
        JSON report to write.
    model : str or path, optional
        The model to evaluate (shipped name or file; default ``sim``).
    options : SiteEvalOptions, optional
        Split, baselines, crop and lethal classes (default :class:`SiteEvalOptions()`).

    Returns
    -------
    dict
        The report (``summary`` maps each method to ``mhd_median_m``,
        ``within_1_cell``, ``within_3_cells``, ``length_ratio_median``).
    """
    opts = options or SiteEvalOptions()
    if output is not None:
        check_output(output, overwrite)
    set_threads(threads)
    evaluated = load_costmap_model(model, device=device)
    meta = evaluated[2].get("metadata", {})
    blocks, source = _as_fine_tuned(meta, opts, source)
    sim_ref = opts.sim_model if opts.sim_model is not None else _sim_baseline(meta)
    sim = load_costmap_model(sim_ref, device=device)

    data = source.load()
    _require_bands(data, evaluated[2]["bands"], source.site, f"the model {resolve_model(model)}")
    _require_training_grid(evaluated[2], meta, opts.split, data.stack.grid, source.site)
    inst = blocks.instances(data, opts.split)
    if len(inst) == 0:
        raise InputError(
            f"no {opts.split} instance on {source.site} (demonstrations too short, or no "
            f"crop of {blocks.crop} cells fits the {opts.split} blocks)"
        )
    maps, left_out = _method_costmaps(evaluated, sim, data, inst, device)
    if opts.released is not None:
        maps["released"] = _released_costmaps(opts.released, data.stack, inst)
    res = _evaluate_methods(maps, inst, opts.lethal, progress)
    report = {
        "site": str(source.site),
        "demos": str(source.demos),
        "split": opts.split,
        "model": str(resolve_model(model)),
        "model_metadata": trained_model_summary(meta),
        "bands": list(evaluated[2]["bands"]),
        "model_cell_size_m": evaluated[2]["cell_size_m"],
        "sim_model": str(resolve_model(sim_ref)),
        "released": str(opts.released) if opts.released is not None else None,
        "left_out": left_out,
        **_instances_record(data, inst),
        "lethal_semantic": [int(c) for c in opts.lethal],
        "hand_tuned_weights": HAND_TUNED_WEIGHTS,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        **res,
    }
    if output is not None:
        write_json(report, output, overwrite)
    return report


def _require_training_grid(
    doc: dict[str, Any], meta: dict[str, Any], split: str, grid: Any, site: object
) -> None:
    """Refuse held-out blocks on cells of another size than the fine-tuning's.

    The blocks are laid in cells: on a stack of 30 m cells, the "test" blocks of a model
    fine-tuned at 60 m cover a part of its training blocks (41 % in a field test).

    Raises
    ------
    InputError
        For split ``test`` or ``val`` of a fine-tuned model on a grid of other cells.
    """
    trained_m = doc.get("cell_size_m")
    if split not in ("test", "val") or meta.get("site_training") is None or not trained_m:
        return
    here = float(grid.cell_size_m[0])
    if not np.isclose(float(trained_m), here, rtol=1e-6):
        raise InputError(
            f"{site}: cells of {here:g} m, but the model was fine-tuned on {float(trained_m):g} m "
            f"cells, and its {split} blocks are laid in cells: here they would cover its "
            "training ground; evaluate on a stack of the fine-tuning's grid (the same "
            "--resolution), or with --split all"
        )


def _method_costmaps(
    evaluated: tuple[Any, FeatureNormalization, dict[str, Any]],
    sim: tuple[Any, FeatureNormalization, dict[str, Any]],
    data: SiteData,
    inst: RealInstances,
    device: str,
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The costmaps of the model, the ``sim_only`` baseline and the hand-tuned costmap.

    Each network reads its own bands. The baseline is left out (the reason is returned
    by method name) when the site does not give its bands; the hand-tuned costmap reads
    the terrain bands (:data:`~trailblazer.features.normalize.NETWORK_BANDS`), those
    not measured count 0.
    """
    net, norm, mdoc = evaluated
    if not np.isclose(mdoc["cell_size_m"] or inst.cell_size_m, inst.cell_size_m, rtol=1e-6):
        log.warning(
            "the model was trained at %g m cells, the site has %g m: it is evaluated at the "
            "site's cells (trailblazer costmap would resample to the model's)",
            mdoc["cell_size_m"],
            inst.cell_size_m,
        )
    maps = {"model": predict_costmaps(net, inst.normalized(norm, mdoc["bands"]), device=device)}
    left_out: dict[str, str] = {}
    sim_net, sim_norm, sim_doc = sim
    problem = stack_band_problem(data.stack, sim_doc["bands"])
    if problem is None:
        x = inst.normalized(sim_norm, sim_doc["bands"])
        maps["sim_only"] = predict_costmaps(sim_net, x, device=device)
    else:
        left_out["sim_only"] = f"it reads {', '.join(sim_doc['bands'])}; the site {problem}"
        log.warning("sim_only baseline left out: %s", left_out["sim_only"])
    maps["hand_tuned"] = hand_tuned_costmap(inst.normalized(norm, NETWORK_BANDS))
    return maps, left_out


def _as_fine_tuned(
    meta: dict[str, Any], opts: SiteEvalOptions, source: SiteSource
) -> tuple[SiteBlocks, SiteSource]:
    """The blocks, and the demonstration tags unless given, the model was fine-tuned with.

    The tags are taken only for OSM demonstrations: a GPX file has none to select.
    """
    trained = meta.get("site_training")
    if opts.split in ("test", "val") and trained is None:
        log.warning(
            "the model was not fine-tuned on a site: using the default blocks for split %r",
            opts.split,
        )
    gpx = Path(source.demos).suffix.lower() == ".gpx"  # tags select OSM ways, not GPX tracks
    if source.demo_tags is None and trained is not None and trained.get("demo_tags") and not gpx:
        source = replace(source, demo_tags=list(trained["demo_tags"]))
    return SiteBlocks.from_model(trained, opts.crop), source


def _evaluate_methods(
    maps: dict[str, np.ndarray],
    inst: RealInstances,
    lethal: Sequence[int],
    progress: Callable[[int], None] | None,
) -> dict[str, Any]:
    """:func:`~trailblazer.evaluation.real.evaluate_site`, methods in the report's order."""
    from trailblazer.evaluation.real import evaluate_site

    blocked = None
    if lethal:
        sem = np.nan_to_num(inst.band("semantic"), nan=0).astype(np.int64)
        blocked = ~free_mask(sem, lethal)
    res = evaluate_site(
        maps, inst.paths, inst.cell_size_m, blocked=blocked, sources=inst.sources, progress=progress
    )
    order = ["model", "sim_only", "hand_tuned", "straight_line", "released"]
    res["summary"] = {m: res["summary"][m] for m in order if m in res["summary"]}
    return res


def _sim_baseline(meta: dict[str, Any]) -> str:
    """The ``sim_only`` baseline: the model ``meta`` was fine-tuned from, else the default."""
    init_meta = meta.get("init") or {}
    for cand in (init_meta.get("path"), init_meta.get("name"), None):
        try:
            return str(resolve_model(cand))
        except ModelFileError:
            continue
    raise InputError(
        "no model for the sim_only baseline: the model's init and the "
        "default model are not available; give --sim-model"
    )


def _released_costmaps(released: PathLike, stack: Any, inst: RealInstances) -> np.ndarray:
    """Costmaps of the original released MSFCN weights on the instances' crops."""
    import torch

    from trailblazer.evaluation.real import released_inputs

    rnet = load_released_msfcn(released)
    xr = released_inputs(stack, inst.origins, inst.crop)
    with torch.no_grad():
        return np.concatenate(
            [
                rnet.costmap(torch.from_numpy(xr[k : k + 64]))[:, 0].numpy()
                for k in range(0, len(xr), 64)
            ]
        )


def _instances_record(data: SiteData, inst: RealInstances) -> dict[str, Any]:
    """What the report says of the demonstrations and the instances evaluated."""
    return {
        "demo_kind": data.demo_kind,
        "demo_tags": data.tag_strings(),
        "removed_bands": list(data.removed_bands),
        "instances_count": len(inst),
        "crop": inst.crop,
        "cell_size_m": inst.cell_size_m,
        "split_spec": inst.meta["split_spec"],
        "segment_length_m": inst.meta["segment_length_m"],
    }
