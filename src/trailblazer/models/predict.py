"""Costmaps from feature stacks with a trained network (the library call behind
``trailblazer costmap`` and the site runner's costmap stage)."""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputError, InputFileError, ModelFileError
from trailblazer.features.normalize import NETWORK_BANDS, STAND_IN_BANDS, stack_band_problem
from trailblazer.grid import GridSpec
from trailblazer.models.files import load_costmap_model, resolve_model
from trailblazer.raster import Raster
from trailblazer.resources import check_memory, format_bytes
from trailblazer.semantic import SemanticClass as S
from trailblazer.semantic import apply_unknown_policy
from trailblazer.sim.vehicle import Surface
from trailblazer.warp import change_resolution, resampling_for

__all__ = [
    "check_network_costs",
    "expected_intensity",
    "inference_memory_bytes",
    "predict_costmap",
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
    _check_inference_memory(stack.shape, tile, overlap)
    path = resolve_model(model)
    net, norm, doc = load_costmap_model(path, device=str(device))
    bands = tuple(doc["bands"])
    _require_bands(stack, bands, path, source)
    inputs = _model_inputs(stack, bands, impute_intensity)
    on_model = _at_model_resolution(inputs, doc["cell_size_m"], tile, overlap)
    cost = _checked_network_costs(
        net, norm, on_model, bands, path, tile=tile, overlap=overlap, device=device
    )
    cost = _on_grid(cost, on_model.grid, stack.grid)
    _price_unknown(cost, stack, bands, unknown_cost)
    return _apply_passability(cost, stack, doc, keep_lethal)


def _checked_network_costs(
    net: Any,
    norm: Any,
    inputs: Raster,
    bands: tuple[str, ...],
    model: Path,
    *,
    tile: int,
    overlap: int,
    device: Any,
) -> np.ndarray:
    """The network's costs on the grid of ``inputs``, refused unless finite and positive.

    Raises
    ------
    ModelFileError
        Naming ``model`` (:func:`check_network_costs`).
    """
    from trailblazer.models.costmap_net import network_costs

    cost: np.ndarray = network_costs(
        net, norm, inputs, bands=bands, tile=tile, overlap=overlap, device=device
    )
    check_network_costs(cost, np.isfinite(inputs.band("semantic")), model)
    return cost


def _on_grid(cost: np.ndarray, source: GridSpec, target: GridSpec) -> np.ndarray:
    """``cost`` on ``source`` resampled to ``target`` (as it is when the grids are equal)."""
    if source == target:
        return cost
    back = change_resolution(Raster(cost[np.newaxis], source, ("cost",)), target)
    return back.band("cost")


def _apply_passability(
    cost: np.ndarray, stack: Raster, doc: dict[str, Any], keep_lethal: bool
) -> Raster:
    """The costmap raster with the model's lethal classes and slope limit as ``inf``.

    ``keep_lethal`` keeps the network's costs there; ``cost`` is changed in place.
    """
    from trailblazer.models.costmap_net import mark_impassable

    lethal = () if keep_lethal else tuple(doc["lethal_semantic"])
    max_slope = None if keep_lethal else doc["max_slope_deg"]
    out: Raster = mark_impassable(cost, stack, lethal=lethal, max_slope_deg=max_slope)
    return out


def _require_bands(stack: Raster, bands: tuple[str, ...], model: Path, source: object) -> None:
    """Refuse a stack that cannot give the bands the model reads (one sentence, what to do).

    Raises
    ------
    InputError
        ``InputFileError`` naming ``source`` when given.
    """
    problem = stack_band_problem(stack, ("semantic", *bands))
    if problem is None:
        return
    also = "" if "semantic" in bands else " (and semantic, for the passability rules)"
    text = (
        f"the model {model} reads the bands {', '.join(bands)}{also}, but the feature stack "
        f"{problem}; or use a model trained on bands this stack has (trailblazer train-site "
        "--bands ...)"
    )
    raise InputFileError(source, text) if source is not None else InputError(text)


def _model_inputs(stack: Raster, bands: tuple[str, ...], impute_intensity: bool) -> Raster:
    """The bands the network reads and semantic, with the intensity stand-in when it applies."""
    inputs = stack.select(list(dict.fromkeys(("semantic", *bands))))
    if (
        "intensity" in bands
        and impute_intensity
        and not np.isfinite(inputs.band("intensity")).any()
    ):
        log.info(
            "no LiDAR intensity on this site: imputing the expected intensity of each "
            "cell's surface (trailblazer.models.predict.expected_intensity)"
        )
        inputs = inputs.with_band("intensity", expected_intensity(stack))
    return inputs


def _at_model_resolution(
    inputs: Raster, cell_size_m: float | None, tile: int, overlap: int
) -> Raster:
    """``inputs`` on a grid of the model's cell size over the same area (as they are without).

    The grid keeps the stack's extent and has about ``stack cell / model cell`` times as
    many cells per axis (so its cells are the model's size to within the rounding of the
    cell count); memory is checked again for a finer grid.
    """
    stack_cell = sum(inputs.grid.cell_size_m) / 2.0
    if cell_size_m is None or math.isclose(stack_cell, cell_size_m, rel_tol=1e-6):
        return inputs
    grid = inputs.grid.scaled(stack_cell / cell_size_m)
    log.info(
        "the model was trained at %g m cells, the stack has %g m: resampling the inputs to "
        "%d x %d cells (%s) and the costs back",
        cell_size_m,
        stack_cell,
        *grid.shape,
        resampling_for(stack_cell, cell_size_m),
    )
    if grid.shape[0] * grid.shape[1] > inputs.shape[0] * inputs.shape[1]:
        _check_inference_memory(grid.shape, tile, overlap)
    return change_resolution(inputs, grid, categorical=("semantic",))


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


def _price_unknown(
    cost: np.ndarray, stack: Raster, bands: Sequence[str], unknown_cost: float | None
) -> None:
    """Apply the no-data policy to ``cost`` in place (see :func:`unknown_mask`)."""
    unknown = unknown_mask(stack, bands)
    if unknown.any():
        log.info(
            "%d of %d cells have no data in the bands the model reads: %s",
            int(unknown.sum()),
            unknown.size,
            "impassable" if unknown_cost is None else f"cost {unknown_cost:g}",
        )
    try:
        apply_unknown_policy(cost, unknown, unknown_cost)
    except ValueError as exc:
        raise InputError(str(exc)) from None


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


def check_network_costs(cost: np.ndarray, valid: np.ndarray, model: object) -> None:
    """Refuse a network output that is not a finite positive cost on every valid cell.

    Parameters
    ----------
    cost : ndarray (rows, cols)
        The network's costs, before any passability rule.
    valid : ndarray of bool (rows, cols)
        Cells with features (the stack's semantic band is not NaN there).
    model : str or path
        The model file, named in the message.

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
            f"{int(valid.sum())} cells with valid features (first at row {r}, col {c}: "
            f"{float(cost[r, c])}); the model is broken (weights too large or damaged): "
            "retrain it or use another model",
        )
