"""Costmaps from feature stacks with a trained network (the library call behind
``trailblazer costmap`` and the site runner's costmap stage)."""

from __future__ import annotations

import logging
import os
from typing import Any

import numpy as np

from trailblazer.errors import InputError, ModelFileError
from trailblazer.features.normalize import NETWORK_BANDS
from trailblazer.models.files import load_costmap_model, resolve_model
from trailblazer.raster import Raster
from trailblazer.resources import check_memory, format_bytes
from trailblazer.semantic import SemanticClass as S
from trailblazer.semantic import apply_unknown_policy
from trailblazer.sim.vehicle import Surface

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
) -> Raster:
    """Predict a costmap on a feature stack's grid.

    Parameters
    ----------
    stack : Raster
        Feature stack with (at least) bands semantic, height, slope, intensity.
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
        On a site without LiDAR (intensity all NaN), feed the network the expected
        intensity of each cell's surface (:func:`expected_intensity`) rather than
        zeros, which the simulation-trained model reads as dark, water-like ground.
    unknown_cost : float, optional
        Cost of cells nothing is known about (:func:`unknown_mask`: no height, slope or
        semantic code, e.g. LiDAR voids over lakes). None (default): impassable
        (:func:`trailblazer.semantic.apply_unknown_policy`).
    device : str or torch.device

    Returns
    -------
    Raster
        Band ``cost`` (positive; ``inf`` = impassable) on ``stack.grid``.

    Raises
    ------
    ModelFileError
        If the model file is not a Trailblazer costmap model (see
        :func:`~trailblazer.models.files.load_model_file`), does not read the four
        network bands, or the network's cost of a cell with valid features is not
        a finite positive number.
    """
    from trailblazer.models.costmap_net import mark_impassable, network_costs

    _check_inference_memory(stack.shape, tile, overlap)
    path = resolve_model(model)
    net, norm, doc = load_costmap_model(path, device=str(device))
    channels = int(doc["config"]["in_channels"])
    if channels != len(NETWORK_BANDS):
        raise ModelFileError(
            path,
            f"the network reads {channels} input layers; a costmap is predicted from the "
            f"{len(NETWORK_BANDS)} bands {', '.join(NETWORK_BANDS)}: use a model trained on them",
        )
    lethal = () if keep_lethal else tuple(doc["lethal_semantic"])
    inputs = stack.select(list(NETWORK_BANDS))
    if impute_intensity and not np.isfinite(inputs.band("intensity")).any():
        log.info(
            "no LiDAR intensity on this site: imputing the expected intensity of each "
            "cell's surface (trailblazer.models.predict.expected_intensity)"
        )
        inputs = inputs.with_band("intensity", expected_intensity(stack))
    max_slope = None if keep_lethal else doc["max_slope_deg"]
    cost = network_costs(net, norm, inputs, tile=tile, overlap=overlap, device=device)
    check_network_costs(cost, np.isfinite(stack.band("semantic")), path)
    _price_unknown(cost, stack, unknown_cost)
    out: Raster = mark_impassable(cost, inputs, lethal=lethal, max_slope_deg=max_slope)
    return out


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


def _price_unknown(cost: np.ndarray, stack: Raster, unknown_cost: float | None) -> None:
    """Apply the no-data policy to ``cost`` in place (see :func:`unknown_mask`)."""
    unknown = unknown_mask(stack)
    if unknown.any():
        log.info(
            "%d of %d cells have no terrain or semantic data: %s",
            int(unknown.sum()),
            unknown.size,
            "impassable" if unknown_cost is None else f"cost {unknown_cost:g}",
        )
    try:
        apply_unknown_policy(cost, unknown, unknown_cost)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def unknown_mask(stack: Raster) -> np.ndarray:
    """True on the cells of a feature stack nothing is known about (no-data).

    A cell is unknown when its semantic code, height or slope is NaN (the stack's
    ``valid`` band is 0 there). Intensity is not needed (it is imputed, see
    :func:`expected_intensity`).

    Returns
    -------
    ndarray of bool, shape (rows, cols)
    """
    known = np.ones(stack.shape, dtype=bool)
    for band in ("semantic", "height", "slope"):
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
