"""Reading datasets in the FLAIR-one format (IGN's aerial land-cover benchmark).

Layout (as in the official release, where images and labels lie in separate
trees, e.g. ``flair_aerial_train/D006_2020/Z1_NN/img/IMG_000001.tif`` and
``flair_labels_train/D006_2020/Z1_NN/msk/MSK_000001.tif``):

- ``IMG_<id>.tif``: 5 bands, in order red, green, blue, near-infrared,
  elevation (8-bit), georeferenced;
- ``MSK_<id>.tif``: one band of class codes 1–19.

Each image is paired with the mask of the same ``<id>`` wherever both lie under
the given folder. Splits come from the official split lists when the folder
holds them (CSV or text files whose name says ``train``, ``val`` or ``test``,
listing ``IMG_<id>.tif`` paths, e.g. ``flair-1-paths-val.csv``); patches no
list names take their split from the folder names on their path
(``..._train``, ``val``, ``test``...), and ``train`` when none says.
"""

from __future__ import annotations

import csv
import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from affine import Affine
from rasterio.errors import RasterioIOError

from trailblazer.errors import InputError, InputFileError
from trailblazer.grid import GridSpec, parse_crs
from trailblazer.io.geotiff import open_raster, unreadable_pixels
from trailblazer.raster import Raster
from trailblazer.segmentation.dataset import PatchDataset
from trailblazer.segmentation.model import on_8bit_scale
from trailblazer.segmentation.superclasses import flair_to_semantic

__all__ = [
    "FLAIR_BANDS",
    "SPLITS",
    "FlairSample",
    "scan_flair",
    "read_flair_image",
    "read_flair_mask",
    "load_flair_sample",
    "flair_dataset",
]

log = logging.getLogger(__name__)

#: Band names of a FLAIR image, in file order.
FLAIR_BANDS: tuple[str, ...] = ("red", "green", "blue", "nir", "elevation")
#: Split names.
SPLITS: tuple[str, ...] = ("train", "val", "test")

_IMG = re.compile(r"^IMG_(.+)\.tiff?$", re.IGNORECASE)
_MSK = re.compile(r"^MSK_(.+)\.tiff?$", re.IGNORECASE)
_IMG_IN_TEXT = re.compile(r"IMG_([^/\\,;\s]+?)\.tiff?", re.IGNORECASE)
_SPLIT_WORDS = {
    "train": "train",
    "training": "train",
    "val": "val",
    "valid": "val",
    "validation": "val",
    "test": "test",
    "testing": "test",
}


@dataclass(frozen=True)
class FlairSample:
    """One FLAIR patch: its id, image file, mask file (if any) and split."""

    id: str
    image: Path
    mask: Path | None
    split: str


def _split_of_name(name: str) -> str | None:
    words = {_SPLIT_WORDS[w] for w in re.split(r"[^a-z]+", name.lower()) if w in _SPLIT_WORDS}
    return words.pop() if len(words) == 1 else None


def _split_of_path(path: Path, root: Path) -> str | None:
    for part in reversed(path.relative_to(root).parts[:-1]):
        s = _split_of_name(part)
        if s is not None:
            return s
    return None


def _split_lists(root: Path) -> dict[str, str]:
    """``id -> split`` from split-list files (CSV/TXT naming IMG files) under ``root``."""
    out: dict[str, str] = {}
    for f in sorted([*root.rglob("*.csv"), *root.rglob("*.txt")]):
        split = _split_of_name(f.stem)
        if split is None:
            continue
        try:
            text = f.read_text(errors="replace")
        except OSError as exc:
            raise InputFileError(f, f"cannot read split list ({exc})") from exc
        ids = (
            _IMG_IN_TEXT.findall(text)
            if f.suffix.lower() == ".txt"
            else [
                m
                for row in csv.reader(text.splitlines())
                for cell in row[:1]
                for m in _IMG_IN_TEXT.findall(cell)
            ]
        )
        for i in ids:
            prev = out.setdefault(i, split)
            if prev != split:
                raise InputFileError(
                    f, f"patch IMG_{i} is listed in both {prev!r} and {split!r} split lists"
                )
        log.info("split list %s: %d %s patches", f, len(ids), split)
    return out


def scan_flair(root: str | os.PathLike[str], *, require_masks: bool = True) -> list[FlairSample]:
    """Find FLAIR patches under ``root``, pair images with masks and assign splits.

    Parameters
    ----------
    root : path-like
        Folder holding (somewhere below it) ``IMG_<id>.tif`` and ``MSK_<id>.tif``.
    require_masks : bool
        Keep only images that have a mask (images without one are logged).

    Returns
    -------
    list of FlairSample
        Sorted by id.

    Raises
    ------
    InputFileError
        If the folder does not exist, holds no (paired) patches, or an id
        appears twice.
    """
    r = Path(root)
    if not r.is_dir():
        raise InputFileError(r, "FLAIR folder does not exist")
    images: dict[str, Path] = {}
    masks: dict[str, Path] = {}
    for p in r.rglob("*"):
        for pattern, table in ((_IMG, images), (_MSK, masks)):
            m = pattern.match(p.name)
            if m and p.is_file():
                if m.group(1) in table:
                    raise InputFileError(p, f"patch id {m.group(1)} also at {table[m.group(1)]}")
                table[m.group(1)] = p
    if not images:
        raise InputFileError(r, "no FLAIR images (IMG_<id>.tif) under this folder")
    listed = _split_lists(r)
    out = []
    unpaired = 0
    for i in sorted(images):
        mask = masks.get(i)
        if mask is None:
            unpaired += 1
            if require_masks:
                continue
        split = (
            listed.get(i)
            or _split_of_path(images[i], r)
            or (_split_of_path(mask, r) if mask is not None else None)
            or "train"
        )
        out.append(FlairSample(i, images[i], mask, split))
    if unpaired:
        log.warning(
            "%s: %d FLAIR image(s) without a mask%s",
            r,
            unpaired,
            " skipped" if require_masks else "",
        )
    if not out:
        raise InputFileError(r, "no FLAIR image has a matching mask (MSK_<id>.tif)")
    return out


def read_flair_image(path: str | os.PathLike[str], bands: Sequence[str] | None = None) -> Raster:
    """Read a FLAIR image patch (5 bands: red, green, blue, nir, elevation).

    Parameters
    ----------
    path : path-like
    bands : sequence of str, optional
        Bands to return, in that order (default all five).

    Raises
    ------
    InputFileError
        If the file is unreadable, has no georeferencing, or does not have 5 bands.
    InputError
        For an unknown band name.
    """
    p = Path(path)
    names = list(FLAIR_BANDS if bands is None else bands)
    unknown = [b for b in names if b not in FLAIR_BANDS]
    if unknown:
        raise InputError(f"unknown FLAIR band(s) {unknown}; FLAIR bands are {list(FLAIR_BANDS)}")
    with open_raster(p) as ds:
        if ds.crs is None or ds.transform == Affine.identity():
            raise InputFileError(p, "FLAIR image has no georeferencing (no CRS or transform)")
        if ds.count != len(FLAIR_BANDS):
            raise InputFileError(
                p,
                f"a FLAIR image has {len(FLAIR_BANDS)} bands "
                f"({', '.join(FLAIR_BANDS)}); this one has {ds.count}",
            )
        try:
            data = ds.read([FLAIR_BANDS.index(b) + 1 for b in names])
        except RasterioIOError as exc:
            raise unreadable_pixels(p, exc) from exc
        grid = GridSpec(parse_crs(ds.crs, what=str(p)), ds.transform, (ds.height, ds.width))
        nodata = ds.nodata
    return Raster(data, grid, tuple(names), nodata, {"source": p.name})


def read_flair_mask(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a FLAIR mask: one band of class codes 1–19.

    Returns
    -------
    ndarray of uint8, shape (H, W)
        FLAIR codes (map them with
        :func:`trailblazer.segmentation.superclasses.flair_to_semantic`).

    Raises
    ------
    InputFileError
        If the file is unreadable, has several bands, or holds codes outside 1–19.
    """
    p = Path(path)
    with open_raster(p) as ds:
        try:
            data = ds.read(1)
        except RasterioIOError as exc:
            raise unreadable_pixels(p, exc) from exc
        if ds.count != 1:
            raise InputFileError(p, f"a FLAIR mask has one band; this one has {ds.count}")
    if not np.issubdtype(data.dtype, np.integer):
        raise InputFileError(p, f"FLAIR mask must hold integer class codes, not {data.dtype}")
    bad = (data < 1) | (data > 19)
    if bad.any():
        codes = np.unique(data[bad])
        raise InputFileError(
            p,
            f"mask holds code(s) {codes[:10].tolist()} outside FLAIR's "
            f"1–19 ({int(bad.sum())} pixels)",
        )
    out: np.ndarray = data.astype(np.uint8)
    return out


def load_flair_sample(
    sample: FlairSample, bands: Sequence[str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Image ``(bands, H, W)`` (float32 on the 8-bit scale: :func:`on_8bit_scale`) and
    semantic mask ``(H, W)`` (codes 0–5) of a sample.

    Raises
    ------
    InputFileError
        As :func:`read_flair_image` / :func:`read_flair_mask`, or if the sample has
        no mask or its mask's shape differs from the image's.
    """

    image = read_flair_image(sample.image, bands)
    if sample.mask is None:
        raise InputFileError(sample.image, "has no mask (MSK_<id>.tif)")
    mask = read_flair_mask(sample.mask)
    if mask.shape != image.shape:
        raise InputFileError(sample.mask, f"mask is {mask.shape}, its image is {image.shape}")
    return on_8bit_scale(image.data, sample.image), flair_to_semantic(mask)


def flair_dataset(
    samples: Sequence[FlairSample],
    bands: Sequence[str] | None = None,
    *,
    augment: bool = False,
    seed: int = 0,
) -> Any:
    """A :class:`~trailblazer.segmentation.dataset.PatchDataset` reading patches lazily."""

    items = list(samples)
    names = tuple(bands) if bands is not None else FLAIR_BANDS
    return PatchDataset(
        len(items), lambda i: load_flair_sample(items[i], names), augment=augment, seed=seed
    )
