"""Segmentation of georeferenced images of any size, and projection onto a feature grid.

Sliding windows
    The image is covered by windows of ``window`` pixels overlapping by
    ``overlap``; the last row and column of windows are flush with the image
    edge. Each window's class probabilities are multiplied by a smooth weight
    window (a 2-D Hann window with a floor, so no pixel gets zero weight) and
    summed; the class of a pixel is the arg-max of the blended scores. Blending
    scores, not class indices, means tile seams invent no class (averaging class
    codes, as the original code did, turns 1 and 5 into 3).

Bounded memory
    Windows are processed one row of windows at a time; only a strip of
    ``window`` rows of scores is kept (``5 × window × width`` float32), and rows
    no later window touches are finalised to ``uint8`` codes at once.

Max-class projection
    On a feature grid, a cell takes the highest semantic code among the image
    pixels whose centres fall in it and the pixel under its own centre (so
    cells finer than the image's pixels are filled too).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from trailblazer.errors import InputError
from trailblazer.grid import GridSpec, transform_points
from trailblazer.raster import Raster

__all__ = [
    "ScoreModel",
    "blend_window",
    "window_starts",
    "segment_array",
    "segment_raster",
    "project_max_class",
    "segment_image_to_grid",
    "SEMANTIC_TAGS",
]

log = logging.getLogger(__name__)

#: Tags recorded on semantic rasters made here.
SEMANTIC_TAGS = {
    "semantic_codes": "0 unknown, 1 traversable, 2 non-traversable, 3 vegetation, "
    "4 obstacle, 5 water",
}

#: ``progress(windows_done, windows_total)``.
Progress = Callable[[int, int], None]


class ScoreModel(Protocol):
    """Anything that scores image windows (a :class:`~trailblazer.segmentation.model.Segmenter`).

    ``scores(images (N, bands, h, w)) -> probabilities (N, classes, h, w)``;
    channel ``k`` is semantic code ``k + 1``. ``mean`` gives per-band fill values
    for missing pixels.
    """

    bands: tuple[str, ...]
    mean: tuple[float, ...]

    def scores(self, images: np.ndarray) -> np.ndarray: ...


def blend_window(height: int, width: int, floor: float = 0.05) -> np.ndarray:
    """A smooth 2-D weight window: outer product of Hann windows, at least ``floor``.

    Parameters
    ----------
    height, width : int
        Window shape in pixels.
    floor : float
        Minimum weight (> 0), so every pixel of the image gets some weight even
        at the image border where a single window covers it.

    Returns
    -------
    ndarray of float32, shape (height, width)
        Peak 1 at the centre.

    >>> w = blend_window(4, 6)
    >>> w.shape, float(w.max()) <= 1.0, float(w.min()) >= 0.05
    ((4, 6), True, True)
    """
    if not floor > 0:
        raise InputError(f"blend window floor must be positive, got {floor}")

    def hann(n: int) -> np.ndarray:
        return np.sin(np.pi * (np.arange(n) + 0.5) / n) ** 2

    w = np.outer(hann(height), hann(width))
    return np.maximum(w, floor).astype(np.float32)


def window_starts(length: int, size: int, stride: int) -> np.ndarray:
    """Offsets of windows of ``size`` covering ``length`` with step ``stride``.

    The last window ends exactly at ``length``.

    >>> window_starts(10, 4, 3).tolist()
    [0, 3, 6]
    >>> window_starts(11, 4, 3).tolist()
    [0, 3, 6, 7]
    >>> window_starts(3, 4, 3).tolist()
    [0]
    """
    if size >= length:
        return np.array([0], dtype=np.int64)
    starts = np.arange(0, length - size, stride, dtype=np.int64)
    return np.unique(np.append(starts, length - size))


def _valid_pixels(block: np.ndarray, nodata: float | None) -> np.ndarray:
    """True where at least one band holds data (not NaN, not ``nodata``)."""
    ok = np.ones(block.shape, dtype=bool)
    if np.issubdtype(block.dtype, np.floating):
        ok &= ~np.isnan(block)
    if nodata is not None and not (isinstance(nodata, float) and math.isnan(nodata)):
        ok &= block != nodata
    out: np.ndarray = np.asarray(ok.any(axis=0))
    return out


def _window_args(window: int, overlap: int, batch_size: int) -> tuple[int, int, int]:
    """The sliding-window settings as ints, checked."""
    window, overlap, batch_size = int(window), int(overlap), int(batch_size)
    if window < 1 or not 0 <= overlap < window or batch_size < 1:
        raise InputError(
            f"need window >= 1, 0 <= overlap < window and batch size >= 1; got "
            f"window={window}, overlap={overlap}, batch_size={batch_size}"
        )
    return window, overlap, batch_size


def _score_windows(
    model: ScoreModel,
    img: np.ndarray,
    r0: int,
    cols: list[int],
    size: tuple[int, int],
    fill: np.ndarray,
    nodata: float | None,
) -> np.ndarray:
    """Scores ``(len(cols), classes, wh, ww)`` of the windows at row ``r0`` and ``cols``.

    Missing values (non-finite or ``nodata``) are replaced by ``fill`` before scoring.
    """
    wh, ww = size
    batch = np.stack([img[:, r0 : r0 + wh, c0 : c0 + ww] for c0 in cols]).astype(np.float32)
    bad = ~np.isfinite(batch)
    if nodata is not None and not math.isnan(float(nodata)):
        bad |= batch == np.float32(nodata)
    if bad.any():
        batch = np.where(bad, fill[None], batch)
    s = np.asarray(model.scores(batch), dtype=np.float32)
    if s.ndim != 4 or s.shape[0] != len(cols) or s.shape[2:] != (wh, ww):
        raise InputError(f"model returned scores of shape {s.shape} for windows {batch.shape}")
    return s


class _ScoreStrip:
    """Blended scores of the image rows ``top … top + wh``; finished rows go to ``out``.

    The scores array ``(classes, wh, W)`` is allocated by the first :meth:`add`.
    """

    def __init__(self, img: np.ndarray, nodata: float | None, wh: int, out: np.ndarray) -> None:
        self.img = img
        self.nodata = nodata
        self.wh = wh
        self.out = out
        self.acc: np.ndarray | None = None
        self.top = 0

    def finalise(self, upto: int) -> None:
        """Write the codes of rows ``top … upto`` (arg-max class, 0 where no data)."""
        acc = self.acc
        assert acc is not None
        top = self.top
        n = upto - top
        if n <= 0:
            return
        codes = (np.argmax(acc[:, :n], axis=0) + 1).astype(np.uint8)
        ok = _valid_pixels(self.img[:, top:upto], self.nodata)
        self.out[top:upto] = np.where(ok, codes, 0)

    def move_to(self, r0: int) -> None:
        """Finalise the rows above ``r0`` and shift the strip to start at ``r0``."""
        acc = self.acc
        if acc is not None and r0 > self.top:
            self.finalise(r0)
            d = r0 - self.top
            acc[:, : self.wh - d] = acc[:, d:]
            acc[:, self.wh - d :] = 0.0
            self.top = r0

    def add(self, scores: np.ndarray, cols: list[int], ww: int, weights: np.ndarray) -> None:
        """Add the weighted scores of windows of width ``ww`` starting at ``cols``."""
        if self.acc is None:
            self.acc = np.zeros((scores.shape[1], self.wh, self.out.shape[1]), dtype=np.float32)
        for k, c0 in enumerate(cols):
            self.acc[:, :, c0 : c0 + ww] += scores[k] * weights


def segment_array(
    model: ScoreModel,
    image: np.ndarray,
    *,
    window: int = 512,
    overlap: int = 128,
    batch_size: int = 2,
    nodata: float | None = None,
    floor: float = 0.05,
    progress: Progress | None = None,
) -> np.ndarray:
    """Semantic codes of an image of any size by blended sliding windows.

    Parameters
    ----------
    model : ScoreModel
        E.g. a :class:`~trailblazer.segmentation.model.Segmenter`.
    image : ndarray, shape (bands, H, W)
        The model's bands, in its order, in the image's own units.
    window : int
        Window size in pixels (windows shrink to the image when it is smaller).
    overlap : int
        Overlap of neighbouring windows in pixels (``0 <= overlap < window``).
    batch_size : int
        Windows scored per model call.
    nodata : float, optional
        Pixel value marking missing data; pixels where every band is missing
        (or NaN) get code 0. Missing values are filled with the band mean
        before scoring.
    floor : float
        Floor of the blend window (see :func:`blend_window`).
    progress : callable, optional
        ``progress(windows_done, windows_total)``.

    Returns
    -------
    ndarray of uint8, shape (H, W)
        Semantic codes 1–5 (0 where the image has no data).

    Notes
    -----
    Working memory is about ``(classes + 1) × window × W`` float32 plus one batch
    of windows, whatever the image height.
    """
    img = np.asarray(image)
    if img.ndim != 3:
        raise InputError(f"image must be (bands, rows, cols), got shape {img.shape}")
    nb, H, W = img.shape
    if nb != len(model.bands):
        raise InputError(f"image has {nb} bands, the model reads {len(model.bands)}")
    window, overlap, batch_size = _window_args(window, overlap, batch_size)
    wh, ww = min(window, H), min(window, W)
    stride = window - overlap
    rows = window_starts(H, wh, stride)
    cols = window_starts(W, ww, stride)
    weights = blend_window(wh, ww, floor)
    fill = np.asarray(model.mean, dtype=np.float32)[:, None, None]
    out = np.zeros((H, W), dtype=np.uint8)
    strip = _ScoreStrip(img, nodata, wh, out)
    total, done = len(rows) * len(cols), 0
    for r0 in rows.tolist():
        strip.move_to(r0)
        for b0 in range(0, len(cols), batch_size):
            cs = cols[b0 : b0 + batch_size].tolist()
            scores = _score_windows(model, img, r0, cs, (wh, ww), fill, nodata)
            strip.add(scores, cs, ww, weights)
            done += len(cs)
            if progress is not None:
                progress(done, total)
    strip.finalise(H)
    return out


def _model_bands(model: ScoreModel, image: Raster) -> np.ndarray:
    missing = [b for b in model.bands if b not in image.band_names]
    if missing:
        raise InputError(
            f"the image lacks band(s) {missing} the model was trained on "
            f"(model bands {list(model.bands)}, image bands "
            f"{list(image.band_names)})"
        )
    return image.select(list(model.bands)).data


def _semantic_raster(codes: np.ndarray, grid: GridSpec) -> Raster:
    """A one-band ``semantic`` raster of segmenter codes on ``grid``."""
    return Raster(
        codes[np.newaxis],
        grid,
        ("semantic",),
        None,
        {**SEMANTIC_TAGS, "semantic_source": "segformer"},
    )


def segment_raster(
    model: ScoreModel,
    image: Raster,
    *,
    window: int = 512,
    overlap: int = 128,
    batch_size: int = 2,
    progress: Progress | None = None,
) -> Raster:
    """Segment a georeferenced image into a one-band semantic raster on the same grid.

    Parameters
    ----------
    model : ScoreModel
        E.g. a :class:`~trailblazer.segmentation.model.Segmenter`; the image must
        hold every band it was trained on (extra bands are ignored).
    image : Raster
        Bands named as the model's (``red``, ``green``, ``blue``, ``nir``...).
    window, overlap, batch_size, progress
        See :func:`segment_array`.

    Returns
    -------
    Raster
        Band ``semantic`` (uint8 codes 0–5) on ``image.grid``.

    Raises
    ------
    InputError
        If a band the model needs is missing from the image.
    """
    data = _model_bands(model, image)
    codes = segment_array(
        model,
        data,
        window=window,
        overlap=overlap,
        batch_size=batch_size,
        nodata=image.nodata,
        progress=progress,
    )
    return _semantic_raster(codes, image.grid)


def project_max_class(
    semantic: Raster, grid: GridSpec, *, chunk_pixels: int = 1 << 20
) -> np.ndarray:
    """Project semantic codes onto another grid, each cell taking its highest class.

    A cell takes the maximum code among the source pixels whose centres fall in
    it and the source pixel under the cell's own centre; cells off the source
    get 0. The source is processed in row chunks, so memory stays bounded.

    Parameters
    ----------
    semantic : Raster
        One band of semantic codes (uint8) on its own grid (any CRS).
    grid : GridSpec
        Target grid (any CRS).
    chunk_pixels : int
        Source pixels transformed per chunk.

    Returns
    -------
    ndarray of uint8, shape ``grid.shape``

    Examples
    --------
    >>> from trailblazer.grid import GridSpec
    >>> src = GridSpec.from_bounds((0, 0, 4, 4), 1, "EPSG:32632")
    >>> codes = np.array([[1, 1, 3, 1], [1, 2, 1, 1], [5, 1, 1, 1], [1, 1, 1, 4]], np.uint8)
    >>> dst = GridSpec.from_bounds((0, 0, 4, 4), 2, "EPSG:32632")
    >>> project_max_class(Raster(codes, src, ("semantic",)), dst).tolist()
    [[2, 3], [5, 4]]
    """
    codes = np.asarray(semantic.data[0])
    if not np.issubdtype(codes.dtype, np.integer):
        raise InputError(f"semantic codes must be integers, got {codes.dtype}")
    codes = codes.astype(np.uint8, copy=False)
    src = semantic.grid
    out = np.zeros(grid.shape, dtype=np.uint8)
    flat = out.reshape(-1)
    # Source pixel centres binned into target cells (vectorised scatter-max).
    step = max(1, int(chunk_pixels) // src.shape[1])
    for r0 in range(0, src.shape[0], step):
        idx = _centres_in(src, grid, r0, min(src.shape[0], r0 + step))
        ok = idx >= 0
        np.maximum.at(flat, idx[ok], codes[r0 : r0 + idx.shape[0]][ok])
    # The source pixel under each target cell's centre (fills cells finer than pixels).
    src_flat = codes.reshape(-1)
    step = max(1, int(chunk_pixels) // grid.shape[1])
    for r0 in range(0, grid.shape[0], step):
        idx = _centres_in(grid, src, r0, min(grid.shape[0], r0 + step))
        ok = idx >= 0
        block = out[r0 : r0 + idx.shape[0]]
        block[ok] = np.maximum(block[ok], src_flat[idx[ok]])
    return out


def _centres_in(a: GridSpec, b: GridSpec, r0: int, r1: int) -> np.ndarray:
    """Flat cell index in ``b`` (-1 outside) of the centres of ``a``'s rows ``r0:r1``.

    Returns an int64 array of shape ``(r1 - r0, a.width)``.
    """
    rr, cc = np.meshgrid(np.arange(r0, r1), np.arange(a.shape[1]), indexing="ij")
    x, y = a.xy(rr, cc)
    if a.crs != b.crs:
        x, y = transform_points(x, y, a.crs, b.crs)
    return b.cell_index(x.ravel(), y.ravel()).reshape(rr.shape)


def segment_image_to_grid(
    model: ScoreModel,
    image_raster: Raster,
    grid: GridSpec,
    *,
    window: int = 512,
    overlap: int = 128,
    batch_size: int = 2,
    margin: int = 64,
    progress: Progress | None = None,
) -> Raster:
    """Segment the part of an image under ``grid`` and project it with the max-class rule.

    Parameters
    ----------
    model : ScoreModel
        E.g. a loaded :class:`~trailblazer.segmentation.model.Segmenter`.
    image_raster : Raster
        Georeferenced image holding the model's bands.
    grid : GridSpec
        The feature grid.
    window, overlap, batch_size, progress
        See :func:`segment_array`.
    margin : int
        Image pixels of context kept around the grid's footprint.

    Returns
    -------
    Raster
        Band ``semantic`` (uint8 codes, 0 off the image) on ``grid``.

    Raises
    ------
    NoOverlapError
        If the image does not overlap the grid.
    InputError
        If the image lacks a band the model was trained on.
    """
    _model_bands(model, image_raster)  # fail before any work
    win = image_raster.grid.window(grid.bounds, bounds_crs=grid.crs)
    sub_win = win.grown(margin, image_raster.shape)
    rs, cs = sub_win.slices
    sub = Raster(
        image_raster.data[:, rs, cs],
        image_raster.grid.subgrid(sub_win),
        image_raster.band_names,
        image_raster.nodata,
    )
    sem = segment_raster(
        model, sub, window=window, overlap=overlap, batch_size=batch_size, progress=progress
    )
    return _semantic_raster(project_max_class(sem, grid), grid)
