"""Costmaps from feature stacks with a trained network (the library call behind
``trailblazer costmap`` and the site runner's costmap stage)."""

from __future__ import annotations

import logging
import os
from typing import Any

import numpy as np

from trailblazer.models.files import load_costmap_model
from trailblazer.raster import Raster
from trailblazer.semantic import LETHAL_SEMANTIC
from trailblazer.semantic import SemanticClass as S
from trailblazer.sim.vehicle import Surface

__all__ = ["expected_intensity", "predict_costmap"]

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
    device : str or torch.device

    Returns
    -------
    Raster
        Band ``cost`` (positive; ``inf`` = impassable) on ``stack.grid``.

    Raises
    ------
    ModelFileError
        If the model file is not a Trailblazer costmap model.
    """
    from trailblazer.models.costmap_net import costmap_raster

    net, norm, doc = load_costmap_model(model, device=str(device))
    lethal = () if keep_lethal else tuple(doc.get("lethal_semantic", LETHAL_SEMANTIC))
    inputs = stack.select(["semantic", "height", "slope", "intensity"])
    if impute_intensity and not np.isfinite(inputs.band("intensity")).any():
        log.info(
            "no LiDAR intensity on this site: imputing the expected intensity of each "
            "cell's surface (trailblazer.models.predict.expected_intensity)"
        )
        inputs = inputs.with_band("intensity", expected_intensity(stack))
    max_slope = None if keep_lethal else doc.get("max_slope_deg")
    out: Raster = costmap_raster(
        net,
        norm,
        inputs,
        tile=tile,
        overlap=overlap,
        lethal=lethal,
        max_slope_deg=max_slope,
        device=device,
    )
    return out
