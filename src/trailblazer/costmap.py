"""Costmaps from feature stacks with a trained network (the library call behind
``trailblazer costmap`` and the site runner's costmap stage)."""

from __future__ import annotations

import os
from typing import Any

from trailblazer.raster import Raster

__all__ = ["predict_costmap"]


def predict_costmap(
    stack: Raster,
    model: str | os.PathLike[str] | None = None,
    *,
    tile: int = 512,
    overlap: int = 32,
    keep_lethal: bool = False,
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
        (by default they become ``inf``, impassable).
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
    from trailblazer.io.model_file import load_costmap_model
    from trailblazer.models.costmap_net import costmap_raster

    net, norm, doc = load_costmap_model(model, device=str(device))
    lethal = () if keep_lethal else tuple(doc.get("lethal_semantic", (2, 4, 5)))
    inputs = stack.select(["semantic", "height", "slope", "intensity"])
    out: Raster = costmap_raster(net, norm, inputs, tile=tile, overlap=overlap, lethal=lethal,
                                 device=device)
    return out
