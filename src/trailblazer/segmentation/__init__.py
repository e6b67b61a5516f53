"""Semantic maps from overhead imagery: SegFormer with Trailblazer's five off-road superclasses.

- :mod:`~trailblazer.segmentation.superclasses`: FLAIR's 19 classes → semantic codes 1–5.
- :mod:`~trailblazer.segmentation.model`: SegFormer built from a config, :class:`Segmenter`.
- :mod:`~trailblazer.segmentation.dataset`: patch datasets with flips / quarter turns.
- :mod:`~trailblazer.segmentation.train`: training loop, IoU / mIoU / accuracy, checkpoints.
- :mod:`~trailblazer.segmentation.inference`: blended sliding-window inference and the
  max-class projection onto a feature grid (:func:`segment_image_to_grid`).

Reading FLAIR data and saving models is in :mod:`trailblazer.segmentation.flair` and
:mod:`trailblazer.segmentation.files`. Importing this package does not import torch.
"""

from __future__ import annotations

from trailblazer.segmentation.dataset import PatchDataset, augment_pair, band_statistics
from trailblazer.segmentation.inference import (
    blend_window,
    project_max_class,
    segment_array,
    segment_image_to_grid,
    segment_raster,
)
from trailblazer.segmentation.model import MIT_PRESETS, Segmenter, make_segmenter
from trailblazer.segmentation.superclasses import (
    FLAIR_CLASSES,
    SUPERCLASS_NAMES,
    TABLE_VERSION,
    flair_to_semantic,
)
from trailblazer.segmentation.train import EvalResult, TrainConfig, evaluate, train

__all__ = [
    "FLAIR_CLASSES",
    "MIT_PRESETS",
    "SUPERCLASS_NAMES",
    "TABLE_VERSION",
    "EvalResult",
    "PatchDataset",
    "Segmenter",
    "TrainConfig",
    "augment_pair",
    "band_statistics",
    "blend_window",
    "evaluate",
    "flair_to_semantic",
    "make_segmenter",
    "project_max_class",
    "segment_array",
    "segment_image_to_grid",
    "segment_raster",
    "train",
]
