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
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from trailblazer.errors import InputError, NoOverlapError
from trailblazer.grid import GridSpec, Window, transform_points
from trailblazer.raster import Raster
from trailblazer.segmentation.model import on_8bit_scale

__all__ = [
    "ScoreModel",
    "blend_window",
    "window_starts",
    "segment_array",
    "segment_raster",
    "project_max_class",
    "segment_image_to_grid",
    "SegmentationPlan",
    "SEMANTIC_TAGS",
]

log = logging.getLogger(__name__)

#: Tags recorded on semantic rasters made here.
SEMANTIC_TAGS = {
    "semantic_codes": "0 unknown, 1 traversable, 2 non-traversable, 3 vegetation, "
    "4 obstacle, 5 water",
}

#: Image pixels a block's footprint grows by beyond the pixels its cells' box meets (the
#: box's edges are curved in the image's CRS; 21 points an edge bound them to far less).
_FOOTPRINT_PAD = 2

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


def _window_layout(
    shape: tuple[int, int], window: int, overlap: int
) -> tuple[tuple[int, int], np.ndarray, np.ndarray]:
    """Where the sliding windows of an image of ``shape`` fall: the one rule of both
    :func:`segment_array` and :class:`SegmentationPlan`.

    Returns
    -------
    size : (int, int)
        Window rows and columns (the window, or the image where it is smaller).
    rows, cols : ndarray of int64
        Window offsets (:func:`window_starts`, step ``window - overlap``).
    """
    wh, ww = min(window, shape[0]), min(window, shape[1])
    stride = window - overlap
    return (wh, ww), window_starts(shape[0], wh, stride), window_starts(shape[1], ww, stride)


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

    Missing values (non-finite or ``nodata``) are replaced by ``fill`` before scoring; the
    others are put on the model's scale by the image's data type (:func:`on_8bit_scale`).
    """
    wh, ww = size
    raw = np.stack([img[:, r0 : r0 + wh, c0 : c0 + ww] for c0 in cols])
    bad = ~np.isfinite(raw)
    if nodata is not None and not math.isnan(float(nodata)):
        bad |= raw == nodata
    batch = on_8bit_scale(raw)  # the scale the model reads, by the image's data type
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
    (wh, ww), rows, cols = _window_layout((H, W), window, overlap)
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
    src = semantic.grid
    whole_src, whole_dst = Window(0, 0, *src.shape), Window(0, 0, *grid.shape)
    return _max_class(codes, src, whole_src, grid, whole_dst, chunk_pixels)


def _max_class(
    codes: np.ndarray,
    src: GridSpec,
    src_window: Window,
    dst: GridSpec,
    dst_window: Window,
    chunk_pixels: int = 1 << 20,
) -> np.ndarray:
    """:func:`project_max_class` of the pixels ``src_window`` of ``src`` onto the cells
    ``dst_window`` of ``dst``.

    Centres are those of the whole grids, so a cell of a window gets what it gets when the
    whole grids are projected, wherever its pixels lie in ``src_window``.

    Parameters
    ----------
    codes : ndarray of int, shape (src_window.height, src_window.width)
    src, dst : GridSpec
    src_window, dst_window : Window
    chunk_pixels : int
        Centres transformed per chunk.

    Returns
    -------
    ndarray of uint8, shape (dst_window.height, dst_window.width)
    """
    codes = codes.astype(np.uint8, copy=False)
    out = np.zeros((dst_window.height, dst_window.width), dtype=np.uint8)
    flat = out.reshape(-1)
    # Source pixel centres binned into target cells (vectorised scatter-max).
    step = max(1, int(chunk_pixels) // src_window.width)
    for r0 in range(0, src_window.height, step):
        r1 = min(src_window.height, r0 + step)
        idx = _local(_centres_in(src, dst, _rows(src_window, r0, r1)), dst, dst_window)
        ok = idx >= 0
        np.maximum.at(flat, idx[ok], codes[r0:r1][ok])
    # The source pixel under each target cell's centre (fills cells finer than pixels).
    src_flat = codes.reshape(-1)
    step = max(1, int(chunk_pixels) // dst_window.width)
    for r0 in range(0, dst_window.height, step):
        r1 = min(dst_window.height, r0 + step)
        idx = _local(_centres_in(dst, src, _rows(dst_window, r0, r1)), src, src_window)
        ok = idx >= 0
        block = out[r0:r1]
        block[ok] = np.maximum(block[ok], src_flat[idx[ok]])
    return out


def _rows(window: Window, r0: int, r1: int) -> Window:
    """Rows ``r0:r1`` of ``window`` (offsets in it), as a window of the whole grid."""
    return Window(window.row_off + r0, window.col_off, r1 - r0, window.width)


def _local(idx: np.ndarray, grid: GridSpec, window: Window) -> np.ndarray:
    """Flat indices of ``grid`` (-1 off it) as flat indices of ``window`` (-1 outside)."""
    if window == Window(0, 0, *grid.shape):
        return idx
    r, c = np.divmod(idx, grid.shape[1])
    r -= window.row_off
    c -= window.col_off
    inside = (idx >= 0) & (r >= 0) & (r < window.height) & (c >= 0) & (c < window.width)
    out: np.ndarray = np.where(inside, r * window.width + c, -1)
    return out


def _centres_in(a: GridSpec, b: GridSpec, cells: Window) -> np.ndarray:
    """Flat cell index in ``b`` (-1 outside) of the centres of ``a``'s ``cells``.

    Returns an int64 array of shape ``(cells.height, cells.width)``.
    """
    rs, cs = cells.slices
    rr, cc = np.meshgrid(np.arange(rs.start, rs.stop), np.arange(cs.start, cs.stop), indexing="ij")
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
    plan = SegmentationPlan.of(
        image_raster.grid,
        grid,
        window=window,
        overlap=overlap,
        batch_size=batch_size,
        margin=margin,
    )
    rs, cs = plan.crop.slices
    sub = Raster(
        image_raster.data[:, rs, cs], plan.crop_grid, image_raster.band_names, image_raster.nodata
    )
    return plan.segment(model, sub, progress=progress)


@dataclass(frozen=True)
class SegmentationPlan:
    """Where :func:`segment_image_to_grid` puts its windows, so any block of the grid can be
    segmented alone and get the whole grid's codes.

    The whole grid segments the image pixels ``crop`` (the grid's footprint grown by a
    margin) with windows at offsets ``rows`` × ``cols`` of the crop, scored ``batch_size``
    at a time along each row of windows. :meth:`block_codes` scores, for one block of
    cells, the same windows in the same batches and adds their weighted scores in the same
    order, so every pixel's blended scores, its class, and each cell's maximum class are
    those of the whole grid bit for bit. A window meeting several blocks is scored for
    each (windows of 512, blocks of 1024 cells at 1.8 pixels a cell: 1.47 times the whole
    grid's window scores on the Autzen photo).

    Attributes
    ----------
    image : GridSpec
        The image's own grid.
    grid : GridSpec
        The feature grid.
    crop : Window
        The image pixels segmented.
    window, overlap : int
        The sliding windows' size and overlap, pixels.
    size : (int, int)
        Window rows and columns (the window, or the crop where it is smaller).
    rows, cols : tuple of int
        Offsets of the windows in the crop (:func:`window_starts`).
    batch_size : int
        Windows scored per model call.
    floor : float
        Floor of the blend window.
    """

    image: GridSpec
    grid: GridSpec
    crop: Window
    window: int
    overlap: int
    size: tuple[int, int]
    rows: tuple[int, ...]
    cols: tuple[int, ...]
    batch_size: int
    floor: float = 0.05

    @classmethod
    def of(
        cls,
        image: GridSpec,
        grid: GridSpec,
        *,
        window: int = 512,
        overlap: int = 128,
        batch_size: int = 2,
        margin: int = 64,
        floor: float = 0.05,
    ) -> SegmentationPlan:
        """The plan of :func:`segment_image_to_grid` for an image on ``image`` and ``grid``.

        Raises
        ------
        NoOverlapError
            If the image does not overlap the grid.
        InputError
            If the window settings are not valid.
        """
        window, overlap, batch_size = _window_args(window, overlap, batch_size)
        crop = image.window(grid.bounds, bounds_crs=grid.crs).grown(margin, image.shape)
        size, rows, cols = _window_layout((crop.height, crop.width), window, overlap)
        starts = (tuple(rows.tolist()), tuple(cols.tolist()))
        return cls(image, grid, crop, window, overlap, size, *starts, batch_size, floor)

    @property
    def crop_grid(self) -> GridSpec:
        """The grid of the crop's pixels."""
        return self.image.subgrid(self.crop)

    def segment(
        self, model: ScoreModel, crop: Raster, *, progress: Progress | None = None
    ) -> Raster:
        """The whole grid's semantic raster from the crop's pixels.

        Parameters
        ----------
        model : ScoreModel
        crop : Raster
            The image's pixels ``crop`` (e.g. ``read_image(path, window=plan.crop)``).
        progress : callable, optional
            ``progress(windows_done, windows_total)``.

        Returns
        -------
        Raster
            Band ``semantic`` (uint8 codes, 0 off the image) on ``grid``.

        Raises
        ------
        InputError
            If ``crop`` is not the crop's shape, or lacks a band of the model.
        """
        if crop.shape != (self.crop.height, self.crop.width):
            raise InputError(f"image pixels of shape {crop.shape} for the crop {self.crop}")
        codes = segment_array(
            model,
            _model_bands(model, crop),
            window=self.window,
            overlap=self.overlap,
            batch_size=self.batch_size,
            nodata=crop.nodata,
            floor=self.floor,
            progress=progress,
        )
        whole = Window(0, 0, *self.crop_grid.shape)
        out = _max_class(codes, self.crop_grid, whole, self.grid, Window(0, 0, *self.grid.shape))
        return _semantic_raster(out, self.grid)

    def footprint(self, window: Window) -> Window | None:
        """The crop's pixels (offsets in the crop) the codes of ``window``'s cells come from.

        Every pixel whose centre falls in one of the cells, or under a cell's centre, is in
        it; None where the cells miss the crop.
        """
        box = self.grid.subgrid(window).bounds
        try:
            fp = self.crop_grid.window(box, bounds_crs=self.grid.crs)
        except NoOverlapError:
            return None
        return fp.grown(_FOOTPRINT_PAD, (self.crop.height, self.crop.width))

    def batches(self, footprint: Window) -> list[tuple[int, list[int]]]:
        """The whole grid's batches ``(row, cols)`` holding a window that meets ``footprint``.

        In the whole grid's order: rows of windows down, batches along each row.
        """
        wh, ww = self.size
        (r0, r1), (c0, c1) = ((s.start, s.stop) for s in footprint.slices)
        n, out = len(self.cols), []
        for r in self.rows:
            if r >= r1 or r + wh <= r0:
                continue
            for b0 in range(0, n, self.batch_size):
                cs = list(self.cols[b0 : b0 + self.batch_size])
                if any(c < c1 and c + ww > c0 for c in cs):
                    out.append((r, cs))
        return out

    def source(self, batches: list[tuple[int, list[int]]]) -> Window:
        """The crop's pixels the windows of ``batches`` (:meth:`batches`, not empty) cover."""
        wh, ww = self.size
        return Window.covering([Window(r, c, wh, ww) for r, row in batches for c in row])

    def block_codes(
        self, model: ScoreModel, read: Callable[[Window], Raster], window: Window
    ) -> np.ndarray:
        """The semantic codes of ``window``'s cells: the whole grid's, bit for bit.

        Parameters
        ----------
        model : ScoreModel
            The model of the whole grid.
        read : callable
            ``read(pixels)``: the image's native pixels in ``pixels`` (a window of
            ``image``, every band, the image's nodata), as the whole grid reads them.
        window : Window
            Cells of ``grid``.

        Returns
        -------
        ndarray of uint8, shape (window.height, window.width)
            Codes 1–5; 0 off the image.
        """
        fp = self.footprint(window)
        if fp is None:
            return np.zeros((window.height, window.width), np.uint8)
        batches = self.batches(fp)
        src = self.source(batches)
        src_shape = (src.height, src.width)
        at = Window(src.row_off + self.crop.row_off, src.col_off + self.crop.col_off, *src_shape)
        image = read(at)
        data = _model_bands(model, image)
        if data.shape[1:] != src_shape:
            raise InputError(f"read {data.shape[1:]} image pixels for the window {at}")
        acc = _blended_scores(model, data, image.nodata, self, batches, src, fp)
        codes = (np.argmax(acc, axis=0) + 1).astype(np.uint8)
        in_src = fp.relative_to(src).slices
        codes[~_valid_pixels(data[:, in_src[0], in_src[1]], image.nodata)] = 0
        return _max_class(codes, self.crop_grid, fp, self.grid, window)


def _blended_scores(
    model: ScoreModel,
    data: np.ndarray,
    nodata: float | None,
    plan: SegmentationPlan,
    batches: list[tuple[int, list[int]]],
    src: Window,
    footprint: Window,
) -> np.ndarray:
    """The blended scores of the ``footprint`` pixels, as :func:`segment_array` adds them.

    Parameters
    ----------
    data : ndarray, shape (bands, src.height, src.width)
        The model's bands of the crop's pixels ``src``.
    batches : list
        :meth:`SegmentationPlan.batches` of ``footprint``, scored in turn.
    src, footprint : Window
        Pixels of the crop.

    Returns
    -------
    ndarray of float32, shape (classes, footprint.height, footprint.width)
    """
    wh, ww = plan.size
    weights = blend_window(wh, ww, plan.floor)
    fill = np.asarray(model.mean, dtype=np.float32)[:, None, None]
    acc: np.ndarray | None = None
    for r, cs in batches:
        at = [c - src.col_off for c in cs]
        scores = _score_windows(model, data, r - src.row_off, at, (wh, ww), fill, nodata)
        if acc is None:
            acc = np.zeros((scores.shape[1], footprint.height, footprint.width), np.float32)
        for k, c in enumerate(cs):
            common = Window(r, c, wh, ww).overlap(footprint)
            if common is not None:
                (wr, wc), (fr, fc) = common
                # Element by element, the float32 products the whole grid adds.
                acc[:, fr, fc] += scores[k][:, wr, wc] * weights[wr, wc]
    if acc is None:
        raise InputError("no window of the image meets the block")
    return acc
