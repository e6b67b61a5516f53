"""Simulated datasets on disk: compressed ``.npz`` shards plus a JSON manifest.

Layout of a dataset folder::

    manifest.json          format, version, seed, count, simulator config, grid, shards
    shard_00000.npz        arrays of instances 0 … n-1 (compressed)
    shard_00001.npz        …

Each shard holds, for its ``n`` instances of ``H × W`` cells: ``index`` (n,),
``semantic`` uint8 (n, H, W), ``height``/``slope``/``intensity``/``true_cost``
float32 (n, H, W) (``inf`` = impassable), ``surface`` uint8 (n, H, W),
``start``/``goal`` int32 (n, 2), ``expert_cost`` float64 (n,), ``path_len``
int32 (n,) and ``paths`` int16 (n, L, 2), padded with −1.

Shards are written atomically and the manifest last, so a folder with a
manifest is complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer import __version__
from trailblazer.errors import InputFileError, OutputExistsError
from trailblazer.io.atomic import atomic_path, staged_folder
from trailblazer.resources import check_memory
from trailblazer.sim.world import SimConfig, generate_instances, sim_grid

__all__ = [
    "FORMAT",
    "SimShard",
    "instances_to_shard",
    "write_shard",
    "write_manifest",
    "prepare_dataset_dir",
    "sim_memory_bytes",
    "staged_dataset_dir",
    "read_manifest",
    "iter_shards",
    "read_sim_dataset",
    "generate_sim_dataset",
]

#: Value of ``manifest["format"]``.
FORMAT = "trailblazer-sim-dataset"
_VERSION = 1
_LAYERS = ("semantic", "height", "slope", "intensity", "true_cost", "surface")


@dataclass(frozen=True, eq=False)
class SimShard:
    """Arrays of a block of instances (see the module docstring for shapes)."""

    index: np.ndarray
    semantic: np.ndarray
    height: np.ndarray
    slope: np.ndarray
    intensity: np.ndarray
    true_cost: np.ndarray
    surface: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    expert_cost: np.ndarray
    path_len: np.ndarray
    paths: np.ndarray

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def path(self, i: int) -> np.ndarray:
        """Path cells (N, 2) int64 of instance ``i`` of the shard."""
        return self.paths[i, : int(self.path_len[i])].astype(np.int64)

    @staticmethod
    def concatenate(shards: Sequence[SimShard]) -> SimShard:
        """One shard holding all instances of ``shards`` in order."""
        if not shards:
            raise ValueError("no shards to concatenate")
        lmax = max(s.paths.shape[1] for s in shards)
        paths = [
            np.pad(s.paths, ((0, 0), (0, lmax - s.paths.shape[1]), (0, 0)), constant_values=-1)
            for s in shards
        ]
        kw: dict[str, np.ndarray] = {
            f: np.concatenate([getattr(s, f) for s in shards])
            for f in SimShard.__dataclass_fields__
            if f != "paths"
        }
        return SimShard(paths=np.concatenate(paths), **kw)


def instances_to_shard(instances: Sequence[Any]) -> SimShard:
    """Stack :class:`~trailblazer.sim.world.SimInstance` objects into a shard."""
    if not instances:
        raise ValueError("no instances")
    n = len(instances)
    lmax = max(len(i.demo.cells) for i in instances)
    paths = np.full((n, lmax, 2), -1, dtype=np.int16)
    for k, inst in enumerate(instances):
        paths[k, : len(inst.demo.cells)] = inst.demo.cells
    w = [i.world for i in instances]
    return SimShard(
        index=np.array([x.index for x in w], dtype=np.int64),
        semantic=np.stack([x.semantic for x in w]).astype(np.uint8),
        height=np.stack([x.height for x in w]).astype(np.float32),
        slope=np.stack([x.slope for x in w]).astype(np.float32),
        intensity=np.stack([x.intensity for x in w]).astype(np.float32),
        true_cost=np.stack([x.true_cost for x in w]).astype(np.float32),
        surface=np.stack([x.surface for x in w]).astype(np.uint8),
        start=np.array([i.demo.start for i in instances], dtype=np.int32),
        goal=np.array([i.demo.goal for i in instances], dtype=np.int32),
        expert_cost=np.array([i.demo.cost for i in instances], dtype=np.float64),
        path_len=np.array([len(i.demo.cells) for i in instances], dtype=np.int32),
        paths=paths,
    )


def prepare_dataset_dir(path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Check an output dataset folder before any work; nothing is created or deleted.

    Raises
    ------
    OutputExistsError
        If the folder is not empty and ``overwrite`` is false, or it holds files but no
        dataset (its ``manifest.json``): ``overwrite`` replaces a dataset, never another
        folder (the whole folder is replaced).
    InputFileError
        If it is a file, or its parent folder does not exist.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputFileError(p, "output dataset path exists and is not a folder")
    if p.is_dir() and any(p.iterdir()):
        if not overwrite:
            raise OutputExistsError(f"{p}: output folder is not empty (use --overwrite)")
        if not (p / "manifest.json").is_file():
            raise OutputExistsError(
                f"{p}: the folder holds files but no dataset (no manifest.json); --overwrite "
                "replaces a dataset folder whole, so give a new or empty folder"
            )
    if not p.parent.is_dir():
        raise InputFileError(p, f"parent folder {p.parent} does not exist")
    return p


@contextlib.contextmanager
def staged_dataset_dir(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """A staging folder beside ``path`` that replaces it only when the block succeeds.

    The dataset is written into a hidden sibling folder (same file system); on success the
    previous folder (if any, with ``overwrite``) is moved aside and the staging folder renamed
    into place, then the previous one is removed. On any failure or interruption the
    staging folder is removed and ``path`` is left exactly as it was
    (:func:`~trailblazer.io.atomic.staged_folder`).

    Raises
    ------
    OutputExistsError, InputFileError
        As :func:`prepare_dataset_dir`.
    """
    target = prepare_dataset_dir(path, overwrite)
    with staged_folder(target) as stage:
        yield stage


def write_shard(shard: SimShard, folder: str | os.PathLike[str], number: int) -> Path:
    """Write a shard as ``shard_{number:05d}.npz`` (compressed, atomic)."""
    target = Path(folder) / f"shard_{number:05d}.npz"
    arrays = {f: getattr(shard, f) for f in SimShard.__dataclass_fields__}
    with atomic_path(target, overwrite=True) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]
    return target


def write_manifest(
    folder: str | os.PathLike[str],
    *,
    seed: int,
    config: dict[str, Any],
    grid: dict[str, Any],
    shards: list[dict[str, Any]],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``manifest.json`` (last, atomically): the dataset is then complete."""
    target = Path(folder) / "manifest.json"
    doc = {
        "format": FORMAT,
        "version": _VERSION,
        "seed": int(seed),
        "count": int(sum(s["count"] for s in shards)),
        "config": config,
        "grid": grid,
        "shards": shards,
        **(extra or {}),
    }
    with atomic_path(target, overwrite=True) as tmp:
        tmp.write_text(json.dumps(doc, indent=1))
    return target


def read_manifest(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest of a dataset folder.

    Raises
    ------
    InputFileError
        If the folder has no readable Trailblazer manifest.
    """
    p = Path(folder)
    m = p / "manifest.json"
    if not p.is_dir():
        raise InputFileError(p, "dataset folder does not exist")
    if not m.is_file():
        raise InputFileError(p, "no manifest.json: not a (complete) Trailblazer sim dataset")
    try:
        doc: dict[str, Any] = json.loads(m.read_text())
    except (OSError, ValueError) as exc:
        raise InputFileError(m, f"unreadable manifest ({exc})") from exc
    if doc.get("format") != FORMAT:
        raise InputFileError(m, f"not a Trailblazer sim dataset (format {doc.get('format')!r})")
    if int(doc.get("version", 0)) > _VERSION:
        raise InputFileError(m, f"dataset version {doc.get('version')} is newer than supported")
    return doc


def iter_shards(folder: str | os.PathLike[str]) -> Iterator[SimShard]:
    """The shards of a dataset, in order."""
    p = Path(folder)
    doc = read_manifest(p)
    for entry in doc["shards"]:
        f = p / entry["file"]
        try:
            with np.load(f, allow_pickle=False) as z:
                arrays = {k: z[k] for k in SimShard.__dataclass_fields__}
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
            raise InputFileError(f, f"unreadable dataset shard ({exc})") from exc
        shard = SimShard(**arrays)
        if len(shard) != int(entry["count"]):
            raise InputFileError(
                f, f"shard holds {len(shard)} instances, manifest says {entry['count']}"
            )
        yield shard


def read_sim_dataset(
    folder: str | os.PathLike[str], limit: int | None = None
) -> tuple[dict[str, Any], SimShard]:
    """The manifest and all instances (up to ``limit``) as one :class:`SimShard`."""
    doc = read_manifest(folder)
    parts: list[SimShard] = []
    n = 0
    for s in iter_shards(folder):
        parts.append(s)
        n += len(s)
        if limit is not None and n >= limit:
            break
    if not parts:
        raise InputFileError(folder, "dataset has no instances")
    shard = SimShard.concatenate(parts)
    if limit is not None and len(shard) > limit:
        shard = SimShard(**{f: getattr(shard, f)[:limit] for f in SimShard.__dataclass_fields__})
    return doc, shard


def generate_sim_dataset(
    folder: str | os.PathLike[str],
    count: int,
    *,
    seed: int = 0,
    config: Any = None,
    workers: int = 1,
    shard_size: int = 500,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Generate ``count`` simulated instances into a dataset folder, shard by shard.

    Parameters
    ----------
    folder : path
        Output folder (created; must be empty unless ``overwrite``).
    count : int
    seed : int
    config : SimConfig, optional
    workers : int
        Worker processes.
    shard_size : int
        Instances per shard.
    overwrite : bool
    progress : callable, optional
        Called with the number of instances finished.

    Returns
    -------
    dict
        The manifest.
    """
    cfg = config or SimConfig()
    if count < 1:
        raise InputFileError(folder, f"count must be >= 1, got {count}")
    check_memory(
        sim_memory_bytes(cfg.shape, workers=max(workers, 1), shard=min(shard_size, count)),
        f"simulated worlds of {cfg.shape[0]} × {cfg.shape[1]} cells",
        "use a smaller --size (the paper's worlds are 64 × 64) or a smaller --shard-size",
    )
    t0 = time.perf_counter()
    with staged_dataset_dir(folder, overwrite) as stage:
        shards = _write_shards(stage, count, seed, cfg, workers, shard_size, progress)
        write_manifest(
            stage,
            seed=seed,
            config=cfg.to_dict(),
            grid=sim_grid(cfg.shape, float(cfg.cell_size_m)).to_dict(),
            shards=shards,
            extra={
                "generator": f"trailblazer {__version__}",
                "seconds": round(time.perf_counter() - t0, 2),
            },
        )
    return read_manifest(folder)


def sim_memory_bytes(shape: tuple[int, int], *, workers: int, shard: int) -> float:
    """Rough peak memory of generating worlds of ``shape``, bytes.

    About 200 bytes a cell for one world being generated (terrain octaves, hydrology and
    the expert's search, in float64) in each worker, plus 24 bytes a cell for each world
    held in the shard being assembled.
    """
    cells = float(shape[0]) * float(shape[1])
    return cells * (200.0 * workers + 24.0 * shard)


def _write_shards(
    out: Path,
    count: int,
    seed: int,
    cfg: Any,
    workers: int,
    shard_size: int,
    progress: Callable[[int], None] | None,
) -> list[dict[str, Any]]:
    """Generate and write the shards of a dataset into ``out``; their manifest entries."""
    shards: list[dict[str, Any]] = []
    for k, first in enumerate(range(0, count, shard_size)):
        n = min(shard_size, count - first)
        inst = generate_instances(
            n,
            seed=seed,
            config=cfg,
            start_index=first,
            workers=workers,
            chunk=max(1, min(100, -(-n // max(workers, 1)))),
            progress=progress,
        )
        f = write_shard(instances_to_shard(inst), out, k)
        shards.append({"file": f.name, "count": n, "first_index": first})
    return shards
