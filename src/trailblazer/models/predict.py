"""Costmaps from feature stacks with a trained network (the library call behind
``trailblazer costmap`` and the site runner's costmap stage).

:func:`predict_costmap` computes a costmap of an in-memory stack; :func:`predict_costmap_file`
computes it from a stack file to a costmap file block by block, so memory does not grow
with the site (blocks can run on Dask workers, :mod:`trailblazer.blocks`). Both run one
function, :func:`_block_costmap`, the whole grid being one block of the former.

Why a block's costs equal the whole grid's
------------------------------------------
Every rule is a function of a cell's own values (unknown pricing, lethal classes, slope
limit, the intensity stand-in, every input normalisation but height) or of a bounded
neighbourhood, read with the block:

* **height** is taken relative to a Gaussian mean truncated at ``int(4 σ + 0.5)`` cells
  (σ = 60 m / cell size; 241 cells at 1 m): the inputs are normalised with that halo
  (:func:`_input_halo`), and the Gaussian sums a cell's neighbours in the same order
  wherever the cell lies, so its inputs are bitwise the whole grid's;
* **the network** (receptive field 7 cells with the shipped architecture; its 2 × 2
  pooling ties each cell to a pooling grid from the grid's first cell) runs on the tiles
  of :func:`~trailblazer.models.costmap_net.predict_tiled` on the *whole* grid, each with
  its ``overlap`` of context cut at the grid's edges: a block computes the whole tiles it
  touches, so each pass gets the very tensor the whole-grid run gives it. A ``block``
  that is a multiple of ``tile`` computes each tile once; other sizes repeat the tiles
  blocks share;
* two decisions read the whole stack: whether intensity is measured anywhere (else the
  stand-in), and which bands are recorded as not measured. A first pass reads those
  bands once (:func:`_file_summary`) and every block gets the answer.

So the costs are bitwise those of the whole grid when torch runs with the same number of
threads (its convolutions sum in an order that depends on it: about 1e-6 apart between
one and two threads). The exception: for a model trained at another cell size, a block's
inputs are resampled by GDAL on the block's window of the model grid and the costs back;
those agree with the whole grid's to float rounding (tested), not bitwise.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.blocks import Engine, Progress, block_windows, run_blocks
from trailblazer.errors import InputError, InputFileError, ModelFileError
from trailblazer.features.normalize import (
    NETWORK_BANDS,
    NOT_MEASURED_TAG,
    STAND_IN_BANDS,
    check_stack_values,
    normalize_stack,
    stack_band_problem,
)
from trailblazer.grid import GridSpec, Window
from trailblazer.io.atomic import check_output
from trailblazer.io.geotiff import RasterHeader, read_header, read_window, write_blocks
from trailblazer.models.files import load_costmap_model, resolve_model
from trailblazer.raster import Raster
from trailblazer.resources import check_memory, format_bytes
from trailblazer.semantic import SemanticClass as S
from trailblazer.semantic import apply_unknown_policy, check_unknown_cost
from trailblazer.sim.vehicle import Surface
from trailblazer.warp import change_resolution, resampling_for

__all__ = [
    "check_network_costs",
    "expected_intensity",
    "inference_memory_bytes",
    "predict_costmap",
    "predict_costmap_file",
    "unknown_mask",
]

log = logging.getLogger(__name__)


def expected_intensity(stack: Raster) -> np.ndarray:
    """The intensity a LiDAR would most likely see on each cell, from the semantic layers.

    Uses the simulator's surface reflectance means (``trailblazer.sim.intensity``, the
    one table both use): roads → road, tracks and paths → trail, other traversable land
    → grass, vegetation → forest, non-traversable → rock, obstacles → building,
    water → water.

    Returns
    -------
    ndarray of float32, shape (rows, cols), values in 0–1
    """
    from trailblazer.sim.intensity import INTENSITY_MEAN

    sem = np.nan_to_num(stack.band("semantic"), nan=0.0).astype(np.int64)
    by_class = {
        S.TRAVERSABLE: Surface.GRASS,
        S.NON_TRAVERSABLE: Surface.ROCK,
        S.VEGETATION: Surface.FOREST,
        S.OBSTACLE: Surface.BUILDING,
        S.WATER: Surface.WATER,
    }
    out = np.full(sem.shape, INTENSITY_MEAN[Surface.GRASS], np.float32)
    for cls, surf in by_class.items():
        out[sem == int(cls)] = INTENSITY_MEAN[surf]
    trav = sem == int(S.TRAVERSABLE)
    for band, surf in (
        ("tracks", Surface.TRAIL),
        ("paths", Surface.TRAIL),
        ("roads", Surface.ROAD),
    ):
        if band in stack:
            out[trav & (np.nan_to_num(stack.band(band)) > 0)] = INTENSITY_MEAN[surf]
    return out


def predict_costmap(
    stack: Raster,
    model: str | os.PathLike[str] | None = None,
    *,
    tile: int = 512,
    overlap: int = 32,
    keep_lethal: bool = False,
    impute_intensity: bool = True,
    unknown_cost: float | None = None,
    device: Any = "cpu",
    source: object | None = None,
) -> Raster:
    """Predict a costmap on a feature stack's grid.

    The network reads the stack bands its model file names (``bands``). When the
    model records the cell size it was trained at (``cell_size_m``) and the stack's
    differs, the inputs are resampled to the model's resolution and the costs back
    to the stack's grid (:func:`trailblazer.warp.change_resolution`: area average to
    coarser cells, bilinear to finer ones, the semantic codes by mode / nearest);
    the passability rules then apply on the stack's own cells.

    The whole grid is one block of :func:`predict_costmap_file`'s computation (the same
    rules, in one copy); use that function for stacks larger than memory.

    Parameters
    ----------
    stack : Raster
        Feature stack with (at least) the semantic band and the bands the model reads.
    model : str or path, optional
        A shipped model's name (``trailblazer models list``), a model file, or
        None for the default model.
    tile, overlap : int
        Tiles (cells) for inputs larger than memory allows, and their overlap.
    keep_lethal : bool
        Keep the network's costs on the semantic classes the model marks lethal
        and on cells steeper than its vehicle's slope limit (by default they
        become ``inf``, impassable).
    impute_intensity : bool
        For a model that reads intensity, on a site without LiDAR (intensity all NaN),
        feed the network the expected intensity of each cell's surface
        (:func:`expected_intensity`) rather than zeros, which the simulation-trained
        model reads as dark, water-like ground.
    unknown_cost : float, optional
        Cost of cells nothing is known about (:func:`unknown_mask`: NaN in a band the
        model reads, or in semantic). None (default): impassable
        (:func:`trailblazer.semantic.apply_unknown_policy`).
    device : str or torch.device
    source : str or path, optional
        The stack's file, named in errors.

    Returns
    -------
    Raster
        Band ``cost`` (positive; ``inf`` = impassable) on ``stack.grid``.

    Raises
    ------
    InputError
        (``InputFileError`` naming ``source`` when given) If the stack lacks a band
        the model reads or records it as not measured
        (:func:`~trailblazer.features.normalize.stack_band_problem`).
    ModelFileError
        If the model file is not a Trailblazer costmap model (see
        :func:`~trailblazer.models.files.load_model_file`), or the network's cost of a
        cell with valid features is not a finite positive number.
    """
    options = _Options(tile, overlap, keep_lethal, impute_intensity, unknown_cost, str(device))
    _check_inference_memory(stack.shape, tile, overlap)
    path = resolve_model(model)
    net, norm, doc = load_costmap_model(path, device=str(device))
    summary = _summary(stack, _summarised(stack))
    job = _plan_job(path, doc, norm, stack.grid, summary, options, source)
    if _cells_of(job.model_grid) > _cells_of(stack.grid):
        _check_inference_memory(job.model_grid.shape, tile, overlap)
    whole = Window(0, 0, *stack.shape)
    costmap, unknown = _block_costmap(job, net, norm, partial(_cells, stack), whole)
    _log_unknown(unknown, costmap.data.size, unknown_cost)
    return costmap


def predict_costmap_file(
    stack_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    model: str | os.PathLike[str] | None = None,
    *,
    block: int = 1024,
    tile: int = 512,
    overlap: int = 32,
    keep_lethal: bool = False,
    impute_intensity: bool = True,
    unknown_cost: float | None = None,
    device: str = "cpu",
    engine: Engine | None = None,
    threads: int | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> Path:
    """A costmap GeoTIFF from a feature stack file, block by block (bounded memory).

    Each block is read with the halo its costs depend on and written as it comes into
    a Cloud-Optimised GeoTIFF (:func:`~trailblazer.io.geotiff.write_blocks`: atomic).
    The costs are :func:`predict_costmap`'s on the whole stack (module docstring).

    Parameters
    ----------
    stack_path : path-like
        Feature stack GeoTIFF (tiled, or in strips of a few rows).
    out_path : path-like
        The costmap GeoTIFF to write (band ``cost``).
    block : int
        Side of the output blocks, cells. A multiple of ``tile`` (rounded up to even)
        computes each network tile once; other sizes work, repeating shared tiles.
    model, tile, overlap, keep_lethal, impute_intensity, unknown_cost, device
        As for :func:`predict_costmap`.
    engine : Engine, optional
        Where blocks run (:class:`trailblazer.blocks.Engine`): serial by default, a
        local Dask cluster or a Dask scheduler. Workers load the model file once each.
    threads : int, optional
        torch threads per block. None: this process's setting when serial, 1 on Dask
        workers (their one core). Costs are bitwise the same for the same ``threads``.
    overwrite : bool
        Replace an existing output.
    progress : callable, optional
        ``progress(blocks_done, blocks_total)``.

    Returns
    -------
    Path

    Raises
    ------
    InputFileError, ModelFileError
        As for :func:`predict_costmap`; also a stack in internal blocks too large to read
        by windows, or a stack or model file that changes during the run.
    OutputExistsError
        If ``out_path`` exists and ``overwrite`` is false (checked before any work).
    InputError, BlockEngineError
        From the engine (:func:`trailblazer.blocks.run_blocks`).
    """
    check_output(out_path, overwrite)
    if block < 1:
        raise InputError(f"block size must be at least 1 cell, got {block}")
    options = _Options(tile, overlap, keep_lethal, impute_intensity, unknown_cost, str(device))
    head = read_header(stack_path)
    _check_layout(head, stack_path)
    path = resolve_model(model)
    net, norm, doc = load_costmap_model(path, device=str(device))
    summary = _file_summary(stack_path, head, _summarised(head), block)
    job = _plan_job(path, doc, norm, head.grid, summary, options, stack_path)
    engine = engine or Engine()
    job = replace(job, threads=threads if threads is not None else (None if engine.serial else 1))
    _check_block_memory(job, block, engine)
    _remember_network(job, net, norm)
    windows = block_windows(head.grid.shape, block)
    log.debug("costmap of %d × %d cells in %d blocks of %d", *head.grid.shape, len(windows), block)
    func = partial(_file_block, job, str(stack_path))
    with contextlib.closing(run_blocks(func, windows, engine, progress=progress)) as results:
        unknown = _write_costmaps(results, out_path, head.grid, overwrite)
    _log_unknown(unknown, _cells_of(head.grid), unknown_cost)
    return Path(out_path)


@dataclass(frozen=True)
class _Options:
    """The caller's inference options (see :func:`predict_costmap`)."""

    tile: int
    overlap: int
    keep_lethal: bool
    impute_intensity: bool
    unknown_cost: float | None
    device: str

    def __post_init__(self) -> None:
        """Checked before the model is loaded, so that a bad option costs no work."""
        if self.tile < 2 or self.overlap < 0:
            raise InputError(
                f"need --tile >= 2 and --overlap >= 0 cells, got {self.tile}, {self.overlap}"
            )
        if self.tile < _SMALL_TILE:  # one network call a tile: a field test's --tile 2 ran 9 min
            log.warning(
                "tile of %d cells: the network runs once per tile, so inference will be slow "
                "(the default is 512; tiles below %d are for tests)",
                self.tile,
                _SMALL_TILE,
            )
        try:
            check_unknown_cost(self.unknown_cost)
        except ValueError as exc:
            raise InputError(f"--unknown-cost: {exc}") from None


#: Tile side (cells) below which inference is warned to be slow.
_SMALL_TILE = 32


@dataclass(frozen=True)
class _Job:
    """What a block needs, decided once for the whole stack (picklable: workers get it).

    ``tile`` and ``overlap`` are :func:`~trailblazer.models.costmap_net.predict_tiled`'s,
    rounded up to even as it does; ``relief_halo`` is the context in model cells that the
    network inputs of a cell depend on (:func:`_input_halo`); ``resampled``: the network
    runs on another grid than the stack's (the model's cell size).
    """

    model: str
    digest: str
    bands: tuple[str, ...]
    read_bands: tuple[str, ...]
    stack_grid: GridSpec
    model_grid: GridSpec
    tile: int
    overlap: int
    relief_halo: int
    impute: bool
    unknown_cost: float | None
    lethal: tuple[int, ...]
    max_slope_deg: float | None
    device: str
    resampled: bool
    threads: int | None = None
    source: str | None = None


def _plan_job(
    path: Path,
    doc: dict[str, Any],
    norm: Any,
    stack_grid: GridSpec,
    summary: Raster,
    options: _Options,
    source: object,
) -> _Job:
    """The :class:`_Job` for a stack on ``stack_grid`` summarised by ``summary``.

    ``summary`` is the stack's :func:`_summary`, on which the whole-stack band rules decide.

    Raises
    ------
    InputError
        (``InputFileError`` naming ``source``) If the stack cannot give the model's bands,
        or its CRS is geographic.
    """
    if stack_grid.crs.is_geographic:  # its cells have no size in metres for the model
        why = (
            f"the stack's CRS, {stack_grid.crs.name}, is geographic (degrees): a costmap "
            "needs cells in metres; rebuild the stack with trailblazer features --crs auto "
            "(the site's UTM zone) or a projected EPSG code"
        )
        raise InputFileError(source, why) if source is not None else InputError(why)
    bands = tuple(doc["bands"])
    _require_bands(summary, bands, path, source)
    impute = (
        "intensity" in bands
        and options.impute_intensity
        and not np.isfinite(summary.band("intensity")).any()
    )
    if impute:
        log.info(
            "no LiDAR intensity on this site: imputing the expected intensity of each "
            "cell's surface (trailblazer.models.predict.expected_intensity)"
        )
    wanted = ("semantic", *bands, "slope", *(_STAND_IN_SOURCES if impute else ()))
    read_bands = tuple(b for b in dict.fromkeys(wanted) if b in summary)
    model_grid = _model_grid(stack_grid, doc["cell_size_m"])
    return _Job(
        model=str(path),
        digest=_file_digest(path),
        bands=bands,
        read_bands=read_bands,
        stack_grid=stack_grid,
        model_grid=model_grid,
        tile=options.tile + options.tile % 2,
        overlap=options.overlap + options.overlap % 2,
        relief_halo=_input_halo(norm, bands, model_grid),
        impute=impute,
        unknown_cost=options.unknown_cost,
        lethal=() if options.keep_lethal else tuple(doc["lethal_semantic"]),
        max_slope_deg=None if options.keep_lethal else doc["max_slope_deg"],
        device=options.device,
        resampled=model_grid is not stack_grid,
        source=None if source is None else str(source),
    )


#: The bands :func:`expected_intensity` reads besides semantic.
_STAND_IN_SOURCES = ("tracks", "paths", "roads")
#: Upsampling of a stack to a model's finer cells beyond which a warning gives the cost
#: (an ``sdd`` model of 0.5 m cells on a 15 m stack ran 900 times the cells in silence).
MAX_QUIET_UPSAMPLING = 4.0
#: Model cells beyond a window's footprint that GDAL's resampling kernels may read.
_RESAMPLING_MARGIN = 2


def _model_grid(stack_grid: GridSpec, cell_size_m: float | None) -> GridSpec:
    """The grid the network runs on: the stack's, or one of the model's cell size over it.

    The grid keeps the stack's extent and has about ``stack cell / model cell`` times as
    many cells per axis (so its cells are the model's size to within the rounding of the
    cell count).
    """
    stack_cell = sum(stack_grid.cell_size_m) / 2.0
    if cell_size_m is None or math.isclose(stack_cell, cell_size_m, rel_tol=1e-6):
        return stack_grid
    grid = stack_grid.scaled(stack_cell / cell_size_m)
    log.info(
        "the model was trained at %g m cells, the stack has %g m: resampling the inputs to "
        "%d x %d cells (%s) and the costs back",
        cell_size_m,
        stack_cell,
        *grid.shape,
        resampling_for(stack_cell, cell_size_m),
    )
    factor = stack_cell / cell_size_m
    if factor > MAX_QUIET_UPSAMPLING:
        log.warning(
            "the stack's %g m cells are %.0f times the model's %g m: the network runs on "
            "%.3g cells, %.0f times the stack's (and sees no detail the stack lacks), so "
            "this takes about that much longer; a stack built at the model's cell size "
            "(features --resolution %g) is faster and better",
            stack_cell,
            factor,
            cell_size_m,
            grid.shape[0] * grid.shape[1],
            grid.shape[0] * grid.shape[1] / (stack_grid.shape[0] * stack_grid.shape[1]),
            cell_size_m,
        )
    return grid


def _input_halo(norm: Any, bands: Sequence[str], grid: GridSpec) -> int:
    """Cells of context the network inputs of a cell depend on, on ``grid``.

    Every channel of :class:`~trailblazer.features.normalize.FeatureNormalization` is a
    function of its own cell except height, taken relative to a NaN-aware Gaussian mean
    of σ = ``relief_radius_m`` / cell size, which :func:`scipy.ndimage.gaussian_filter`
    truncates at ``int(4 σ + 0.5)`` cells; one more cell is kept for safety.
    """
    if "height" not in bands:
        return 0
    sigma = norm.relief_radius_m / (sum(grid.cell_size_m) / 2.0)
    return int(4.0 * sigma + 0.5) + 1


#: Largest internal block (tile or strip) of a stack read by windows, cells: a window read
#: decompresses every internal block it touches, so a stack stored as one huge strip would
#: be decompressed whole for every block.
_MAX_INTERNAL_BLOCK_CELLS = 1 << 24


def _check_layout(head: RasterHeader, path: str | os.PathLike[str]) -> None:
    """Refuse a stack whose internal blocks are too large to read by windows.

    Raises
    ------
    InputFileError
        Naming the layout and how to rewrite the file tiled.
    """
    rows, cols = head.block_shape
    if rows * cols > _MAX_INTERNAL_BLOCK_CELLS:
        raise InputFileError(
            path,
            f"stored in internal blocks of {rows} × {cols} cells (not tiled), which a "
            "windowed read decompresses whole for every block: rewrite it tiled (gdal_translate "
            "-co TILED=YES -co COMPRESS=DEFLATE IN OUT) or use trailblazer costmap on a "
            "stack made by trailblazer features",
        )


def _cells_of(grid: GridSpec) -> int:
    return grid.shape[0] * grid.shape[1]


def _summarised(stack: Raster | RasterHeader) -> tuple[str, ...]:
    """Bands whose all-NaN-ness the band rules ask about (intensity, those not measured, and
    semantic: a stack without any is refused, its costmap would be wholly impassable)."""
    names = stack.band_names
    listed = str(stack.tags.get(NOT_MEASURED_TAG, "")).split(",")
    wanted = {"intensity", "semantic", *(b.strip() for b in listed)}
    return tuple(b for b in names if b in wanted)


def _summary(stack: Raster, summarised: Sequence[str]) -> Raster:
    """A one-cell stand-in for ``stack`` for the whole-stack rules.

    Same band names and tags (plus its shape); a band is NaN when it is NaN on every
    cell of ``stack`` (for the bands ``summarised``), else 0. The band rules
    (:func:`~trailblazer.features.normalize.stack_band_problem`, the intensity stand-in)
    read only that, so they decide on it as on the whole stack.
    """
    empty = {b for b in summarised if not np.isfinite(stack.band(b)).any()}
    return _summary_of(stack.grid, stack.band_names, dict(stack.tags), empty)


def _summary_of(
    grid: GridSpec, names: Sequence[str], tags: dict[str, Any], empty: set[str]
) -> Raster:
    cell = np.array([[[np.nan if b in empty else 0.0]] for b in names], dtype=np.float32)
    return Raster(cell, grid.subgrid(Window(0, 0, 1, 1)), tuple(names), tags=tags)


def _file_summary(
    path: str | os.PathLike[str], head: RasterHeader, summarised: Sequence[str], block: int
) -> Raster:
    """:func:`_summary` of a stack file: one cheap pass over the ``summarised`` bands.

    Each band is read window by window until a finite cell is found.
    """
    empty: set[str] = set()
    windows = block_windows(head.grid.shape, max(block, 2048))
    for band in summarised:
        if not any(
            np.isfinite(read_window(path, w, [band], grid=head.grid).data).any() for w in windows
        ):
            empty.add(band)
    return _summary_of(head.grid, head.band_names, head.tags, empty)


def _cells(stack: Raster, window: Window, bands: Sequence[str]) -> Raster:
    """The cells of ``window`` of an in-memory stack, every band (a view, no copy)."""
    rows, cols = window.slices
    return Raster(
        stack.data[:, rows, cols],
        stack.grid.subgrid(window),
        stack.band_names,
        stack.nodata,
        stack.tags,
    )


#: ``read(window, bands)``: a stack's cells of ``window`` (at least ``bands``).
_Read = Callable[[Window, Sequence[str]], Raster]


def _block_costmap(
    job: _Job, net: Any, norm: Any, read: _Read, block: Window
) -> tuple[Raster, int]:
    """The costmap of the stack cells ``block`` and how many of them are unknown.

    The network runs on whole tiles of the one tile grid of the model grid (the tiles of
    :func:`~trailblazer.models.costmap_net.predict_tiled` on the whole grid: same
    tensors, same costs), on inputs normalised with ``relief_halo`` cells of context.
    """
    tiles = _tiles_for(job, block)
    on_tiles = Window.covering(tiles)
    context = on_tiles.grown(job.overlap, job.model_grid.shape)
    source = context.grown(job.relief_halo, job.model_grid.shape)
    read_win = _stack_window(job, source, block)
    stack = read(read_win, job.read_bands)
    _check_values(stack, job.source)
    on_model = _on_model_grid(job, stack, source)
    cost = _network_costs_on(job, net, norm, on_model, source, tiles, on_tiles)
    sem = on_model.band("semantic")[on_tiles.relative_to(source).slices]
    origin = (on_tiles.row_off, on_tiles.col_off)
    check_network_costs(cost, np.isfinite(sem), job.model, origin=origin)
    if job.resampled:
        cost = _on_grid(cost, job.model_grid.subgrid(on_tiles), job.stack_grid.subgrid(block))
    else:
        cost = np.ascontiguousarray(cost[block.relative_to(on_tiles).slices])
    cells = _crop(stack, read_win, block)
    unknown = unknown_mask(cells, job.bands)
    try:
        apply_unknown_policy(cost, unknown, job.unknown_cost)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    from trailblazer.models.costmap_net import mark_impassable

    costmap: Raster = mark_impassable(
        cost, cells, lethal=job.lethal, max_slope_deg=job.max_slope_deg
    )
    return costmap, int(unknown.sum())


def _check_values(stack: Raster, source: str | None) -> None:
    """Refuse stack cells whose codes or angles mean nothing (:func:`check_stack_values`)."""
    problem = check_stack_values(stack)
    if problem is not None:
        text = f"the feature stack {problem}"
        raise InputFileError(source, text) if source is not None else InputError(text)


def _crop(stack: Raster, window: Window, inner: Window) -> Raster:
    """The cells ``inner`` of a raster of the cells ``window`` (a view)."""
    rel = inner.relative_to(window)
    rows, cols = rel.slices
    return Raster(
        stack.data[:, rows, cols],
        stack.grid.subgrid(rel),
        stack.band_names,
        stack.nodata,
        stack.tags,
    )


def _tiles_for(job: _Job, block: Window) -> list[Window]:
    """The tiles of the model grid's one tile grid whose costs the cells ``block`` need.

    Tiles are ``tile × tile`` from the grid's first cell, cut at its edges (those of
    :func:`~trailblazer.models.costmap_net.predict_tiled` on the whole grid). Resampled
    costs need the model cells under the block and :data:`_RESAMPLING_MARGIN` more.
    """
    shape = job.model_grid.shape
    need = block
    if job.resampled:
        bounds = job.stack_grid.subgrid(block).bounds
        need = job.model_grid.window(bounds).grown(_RESAMPLING_MARGIN, shape)
    t = job.tile
    rows = range(need.row_off // t, (need.row_off + need.height - 1) // t + 1)
    cols = range(need.col_off // t, (need.col_off + need.width - 1) // t + 1)
    return [
        Window(i * t, j * t, min(t, shape[0] - i * t), min(t, shape[1] - j * t))
        for i in rows
        for j in cols
    ]


def _stack_window(job: _Job, source: Window, block: Window) -> Window:
    """The stack cells to read for the model cells ``source`` and the cells ``block``."""
    if not job.resampled:
        return source
    bounds = job.model_grid.subgrid(source).bounds
    win = job.stack_grid.window(bounds).grown(_RESAMPLING_MARGIN, job.stack_grid.shape)
    return Window.covering([win, block])


def _on_model_grid(job: _Job, stack: Raster, source: Window) -> Raster:
    """The network's input bands (with the intensity stand-in) on the model cells ``source``."""
    inputs = stack.select(list(dict.fromkeys(("semantic", *job.bands))))
    if job.impute:
        inputs = inputs.with_band("intensity", expected_intensity(stack))
    if not job.resampled:
        return inputs
    return change_resolution(inputs, job.model_grid.subgrid(source), categorical=("semantic",))


def _network_costs_on(
    job: _Job,
    net: Any,
    norm: Any,
    on_model: Raster,
    source: Window,
    tiles: Sequence[Window],
    on_tiles: Window,
) -> np.ndarray:
    """The network's costs on the cells ``on_tiles`` (float32), one pass per tile.

    Each pass sees its tile and ``overlap`` cells around it (cut at the grid's edges),
    exactly the tensor :func:`~trailblazer.models.costmap_net.predict_tiled` gives the
    network for that tile on the whole grid.
    """
    from trailblazer.models.costmap_net import predict_tiled

    x = normalize_stack(on_model, norm, job.bands)
    cost = np.empty((on_tiles.height, on_tiles.width), dtype=np.float32)
    with _torch_threads(job.threads):
        for t in tiles:
            around = t.grown(job.overlap, job.model_grid.shape)
            xt = x[(slice(None), *around.relative_to(source).slices)]
            side = max(2, *xt.shape[-2:])
            y = predict_tiled(net, xt, tile=side, overlap=0, device=job.device)
            cost[t.relative_to(on_tiles).slices] = y[t.relative_to(around).slices]
    return cost


@contextlib.contextmanager
def _torch_threads(threads: int | None) -> Iterator[None]:
    """torch's intra-op threads set to ``threads`` inside (unchanged for None), then restored.

    torch's convolutions sum in an order that depends on the thread count (measured: costs
    differ by up to 2.4e-6 between 1 and 2 threads), so equal costs need equal counts.
    """
    if threads is None:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file (a model file: a few hundred kB)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


#: This process's network, by (model file, its digest, device): a Dask worker loads the
#: model file once, for its first block, and keeps it for the rest.
_NETWORKS: dict[tuple[str, str, str], tuple[Any, Any]] = {}


def _remember_network(job: _Job, net: Any, norm: Any) -> None:
    _NETWORKS.clear()
    _NETWORKS[(job.model, job.digest, job.device)] = (net, norm)


def _network(job: _Job) -> tuple[Any, Any]:
    """The job's network and normalisation, loaded once per process.

    Raises
    ------
    ModelFileError
        If the model file is not the one the run started with (changed, or another file
        at that path on this worker's machine).
    """
    key = (job.model, job.digest, job.device)
    if key not in _NETWORKS:
        if _file_digest(job.model) != job.digest:
            raise ModelFileError(
                job.model,
                "not the model file this run started with (it changed, or differs on this "
                "machine): run again with the same file at this path everywhere",
            )
        net, norm, _ = load_costmap_model(Path(job.model), device=job.device)
        _remember_network(job, net, norm)
    return _NETWORKS[key]


def _file_block(job: _Job, path: str, block: Window) -> tuple[Raster, int]:
    """:func:`_block_costmap` of a block of a stack file (a task of the block engine)."""
    net, norm = _network(job)
    return _block_costmap(job, net, norm, partial(_read_stack, path, job.stack_grid), block)


def _read_stack(path: str, grid: GridSpec, window: Window, bands: Sequence[str]) -> Raster:
    return read_window(path, window, bands, grid=grid)


def _write_costmaps(
    results: Iterator[tuple[Window, tuple[Raster, int]]],
    out_path: str | os.PathLike[str],
    grid: GridSpec,
    overwrite: bool,
) -> int:
    """Write each block's costmap as it comes (:func:`write_blocks`); unknown cells in all."""
    unknown = 0
    with contextlib.ExitStack() as files:
        write = None
        for window, (costmap, n) in results:
            if write is None:  # the first block says the bands and tags
                write = files.enter_context(
                    write_blocks(
                        out_path,
                        grid,
                        costmap.band_names,
                        nodata=costmap.nodata,
                        tags=dict(costmap.tags),
                        overwrite=overwrite,
                    )
                )
            write(window, costmap.data)
            unknown += n
    return unknown


def _check_block_memory(job: _Job, block: int, engine: Engine) -> None:
    """Refuse, before any block runs, blocks whose inference would not fit in memory.

    A block's grids hold its cells, up to a tile more, and the halo; a local cluster runs
    ``workers`` blocks at once on this machine (a remote scheduler's memory is its own).
    """
    if engine.scheduler is not None:
        return
    scale = max(job.model_grid.shape[0] / job.stack_grid.shape[0], 1.0)
    side = math.ceil(block * scale) + job.tile + 2 * (job.overlap + job.relief_halo)
    side = min(side, max(job.model_grid.shape))
    need = inference_memory_bytes((side, side), job.tile, job.overlap) * (engine.workers or 1)
    check_memory(
        need,
        f"costmap inference in tiles of {job.tile} cells (+{job.overlap} overlap) and blocks "
        f"of {block} cells, {engine.workers or 1} at a time",
        "use a smaller --tile or --block, or fewer --workers",
    )


def _log_unknown(unknown: int, cells: int, unknown_cost: float | None) -> None:
    if unknown:
        log.info(
            "%d of %d cells have no data in the bands the model reads: %s",
            unknown,
            cells,
            "impassable" if unknown_cost is None else f"cost {unknown_cost:g}",
        )


def _on_grid(cost: np.ndarray, source: GridSpec, target: GridSpec) -> np.ndarray:
    """``cost`` on ``source`` resampled to ``target`` (as it is when the grids are equal)."""
    if source == target:
        return cost
    back = change_resolution(Raster(cost[np.newaxis], source, ("cost",)), target)
    return back.band("cost")


def _require_bands(stack: Raster, bands: tuple[str, ...], model: Path, source: object) -> None:
    """Refuse a stack that cannot give the bands the model reads (one sentence, what to do).

    Raises
    ------
    InputError
        ``InputFileError`` naming ``source`` when given.
    """
    problem = stack_band_problem(stack, ("semantic", *bands))
    if problem is None and "semantic" in stack and not np.isfinite(stack.band("semantic")).any():
        text = (
            "the feature stack has no data in its semantic band (NaN on every cell), so "
            "every cell would be impassable: rebuild it (trailblazer features) from inputs "
            "that cover the site"
        )
        raise InputFileError(source, text) if source is not None else InputError(text)
    if problem is None:
        return
    if "semantic" not in stack and "cost" in stack.band_names:  # a costmap given for a stack
        text = (
            f"is a costmap (its bands: {', '.join(stack.band_names)}), not a feature stack: give "
            "the stack it was made from (trailblazer features ... -o FEATURES.tif)"
        )
        raise InputFileError(source, text) if source is not None else InputError(text)
    also = "" if "semantic" in bands else " (and semantic, for the passability rules)"
    text = (
        f"the model {model} reads the bands {', '.join(bands)}{also}, but the feature stack "
        f"{problem}; or use a model trained on bands this stack has (trailblazer train-site "
        "--bands ...)"
    )
    raise InputFileError(source, text) if source is not None else InputError(text)


#: Peak memory of the network per cell of a tile (float32 activations), bytes; measured
#: about 780 here with the shipped model (``ru_maxrss`` around one pass).
_NETWORK_BYTES_PER_CELL = 1024
#: Memory per cell of the whole grid during inference (inputs, costs, masks), bytes.
_GRID_BYTES_PER_CELL = 64


def inference_memory_bytes(shape: tuple[int, int], tile: int, overlap: int) -> float:
    """Rough peak memory of :func:`predict_costmap` on a grid of ``shape``, bytes."""
    rows, cols = shape
    th = min(tile, rows) + 2 * overlap
    tw = min(tile, cols) + 2 * overlap
    return float(th) * tw * _NETWORK_BYTES_PER_CELL + float(rows) * cols * _GRID_BYTES_PER_CELL


def _check_inference_memory(shape: tuple[int, int], tile: int, overlap: int) -> None:
    """Refuse, before the model is loaded, inference whose tiles would not fit in memory."""
    default_tile = format_bytes(inference_memory_bytes((512, 512), 512, 32))
    check_memory(
        inference_memory_bytes(shape, tile, overlap),
        f"costmap inference in tiles of {tile} cells (+{overlap} overlap) on a "
        f"{shape[0]} × {shape[1]} grid",
        f"use a smaller --tile (a 512-cell tile needs about {default_tile})",
    )


def unknown_mask(stack: Raster, bands: Sequence[str] = NETWORK_BANDS) -> np.ndarray:
    """True on the cells of a feature stack nothing is known about (no-data), for a model.

    The one rule: a cell is unknown when a band the model reads (``bands``) is NaN
    there, or its semantic code is (when the stack has that band: the passability
    rules read it). Intensity never counts
    (:data:`~trailblazer.features.normalize.STAND_IN_BANDS`: it is imputed or read as
    0 where LiDAR saw nothing, :func:`expected_intensity`). For the default bands this
    is the stack's ``valid`` rule (semantic, height and slope known); a model that reads
    only imagery is not stopped by terrain that was never measured.

    Parameters
    ----------
    stack : Raster
    bands : sequence of str
        The bands the model reads (its model file's ``bands``).

    Returns
    -------
    ndarray of bool, shape (rows, cols)
    """
    known = np.ones(stack.shape, dtype=bool)
    counted = [b for b in dict.fromkeys(("semantic", *bands)) if b not in STAND_IN_BANDS]
    for band in counted:
        if band in stack:
            known &= np.isfinite(stack.band(band))
    return ~known


def check_network_costs(
    cost: np.ndarray, valid: np.ndarray, model: object, *, origin: tuple[int, int] = (0, 0)
) -> None:
    """Refuse a network output that is not a finite positive cost on every valid cell.

    Parameters
    ----------
    cost : ndarray (rows, cols)
        The network's costs, before any passability rule.
    valid : ndarray of bool (rows, cols)
        Cells with features (the stack's semantic band is not NaN there).
    model : str or path
        The model file, named in the message.
    origin : (int, int)
        Row and column of ``cost``'s first cell in the whole grid (for a block), so the
        message names the cell of the grid.

    Raises
    ------
    ModelFileError
        Naming how many cells are bad, the first one and its value.

    Examples
    --------
    >>> check_network_costs(np.ones((2, 2)), np.ones((2, 2), bool), "m.pt")
    >>> check_network_costs(np.array([[1.0, np.nan]]), np.array([[True, True]]), "m.pt")
    Traceback (most recent call last):
    ...
    trailblazer.errors.ModelFileError: m.pt: the network's cost is not a finite positive \
number on 1 of 2 cells with valid features (first at row 0, col 1: nan); the model is broken \
(weights too large or damaged): retrain it or use another model
    """
    with np.errstate(invalid="ignore"):
        bad = valid & ~(np.isfinite(cost) & (cost > 0))
    if bad.any():
        r, c = (int(i) for i in np.argwhere(bad)[0])
        raise ModelFileError(
            model,
            f"the network's cost is not a finite positive number on {int(bad.sum())} of "
            f"{int(valid.sum())} cells with valid features (first at row {r + origin[0]}, col "
            f"{c + origin[1]}: {float(cost[r, c])}); the model is broken (weights too large "
            "or damaged): retrain it or use another model",
        )
