"""Planning instances of the Stanford Drone Dataset, made as Neural A* published them.

Yonetani et al. (ICML 2021) evaluated learned planners on SDD with instances from
``omron-sinicx/planning-datasets`` (``planning_datasets_utils/SDD.py``,
``generate_sdd_instances.py``, parameters ``-w 64 -ml 0.5 -mm 128 -ms 300``). This module
follows that generator step by step (:func:`video_crops`):

1. Every track id, in order of first appearance, is split into its *visible runs*
   (rows with ``lost == 0``, labelled with :func:`scipy.ndimage.label`; occluded rows stay).
   The reader (:mod:`trailblazer.io.sdd`) delivers those runs as tracks.
2. A run is the sequence of its box centres. A run longer than ``max_steps`` rows (300:
   10 s at 30 fps) is cut to a random window of ``max_steps`` rows.
3. ``side = max extent + 2 × margin`` (the larger of the x and y extents, margin 50 px):
   the crop is the square of that side centred on the run's bounding box; where it would
   reach past the top or the left of the image it is instead placed so that it ends at the
   box's far side + margin, clamped to the image size (the published rule, which may start
   the crop before the image: those pixels are black, as Pillow's crop gives them).
4. The run is kept when its start and goal differ, its start-to-goal L1 length is more than
   ``min_length_ratio`` (0.5) of its L1 path length, and its extent is more than
   ``min_extent_px`` (128) pixels.
5. The crop is resized to ``size × size`` (64) with Pillow's default (bicubic) filter; the
   run is scaled into crop cells and clipped to ``[0, size - 1]``; the *trajectory image* is
   the set of cells hit by the run densified five times (linear interpolation); start and goal
   are the cells of the run's first and last points.

Differences from the published generator, all deliberate:

* The random windows of step 2 come from ``numpy.random.RandomState(seed)`` (seed 0, as
  published) drawn in the order of the videos here; the published run drew them over all 60
  SDD videos (8 scenes), so runs longer than 300 rows get other windows than theirs.
* Each instance also carries ``path``: the trajectory as an 8-connected cell path from start
  to goal with loops cut out (:func:`~trailblazer.features.trajectories.simplify_cells`),
  which the exact planner's metrics and the path-cost loss need. The published metric uses
  the trajectory image, and so does :mod:`trailblazer.evaluation.sdd`.
* Each instance records its ground resolution, ``m_per_cell = side × m_per_px / size``.
* Each instance also carries ``visitation``: where *every* track of its video passes in the
  crop (:func:`visitation_image`), a training target of the learned costmap
  (:func:`~trailblazer.training.losses.visitation_cost_loss`). No metric reads it.

Examples
--------
>>> spec = CropSpec()
>>> spec.size, spec.margin_px, spec.max_steps, spec.min_length_ratio, spec.min_extent_px
(64, 50, 300, 0.5, 128)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from trailblazer.errors import InputError
from trailblazer.io.sdd import SDDTrack, SDDVideo

__all__ = [
    "CropSpec",
    "SDDCrops",
    "video_crops",
    "sdd_crops",
    "crop_box",
    "trajectory_image",
    "track_points",
    "visitation_image",
    "fold_scenes",
    "require_crops",
]


@dataclass(frozen=True)
class CropSpec:
    """Parameters of the published instance generator (see the module docstring).

    Parameters
    ----------
    size : int
        Side of the resized crop in cells (``W``, 64).
    margin_px : int
        Margin around the run's bounding box in image pixels (50).
    max_steps : int
        Longest run in rows (300); longer runs are cut to a random window.
    min_length_ratio : float
        Smallest start-to-goal / path L1 length ratio kept (exclusive, 0.5).
    min_extent_px : int
        Smallest extent of the run in pixels (exclusive, 128).
    seed : int
        Seed of the random windows.
    """

    size: int = 64
    margin_px: int = 50
    max_steps: int = 300
    min_length_ratio: float = 0.5
    min_extent_px: int = 128
    seed: int = 0

    def __post_init__(self) -> None:
        if self.size < 4 or self.margin_px < 0 or self.max_steps < 2 or self.min_extent_px < 0:
            raise InputError(f"crop parameters out of range: {self}")
        if not 0.0 <= self.min_length_ratio < 1.0:
            raise InputError(f"min_length_ratio must be in [0, 1), got {self.min_length_ratio}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (stored in benchmark results)."""
        return asdict(self)


@dataclass
class SDDCrops:
    """``N`` planning instances on ``size × size`` image crops.

    Attributes
    ----------
    images : ndarray float32 (N, 3, S, S)
        RGB scaled 0–1 (value / 255, as the published data loader).
    traj_images : ndarray bool (N, S, S)
        Cells the trajectory passes (the published ``traj_image``).
    starts, goals : ndarray int64 (N, 2)
        (row, col) of the first and last trajectory points.
    paths : list of ndarray int64 (K_i, 2)
        The trajectory as an 8-connected path from start to goal.
    trajs : list of ndarray float64 (M_i, 2)
        The trajectory in crop cells, (x = col, y = row), clipped to ``[0, S - 1]``.
    length_ratio : ndarray float64 (N,)
        Start-to-goal over path L1 length, in pixels.
    m_per_cell : ndarray float64 (N,)
        Ground size of a crop cell in metres.
    scene, video, label : ndarray of str (N,)
    track_id, segment : ndarray int64 (N,)
    visitation : ndarray float32 (N, S, S)
        Density in [0, 1] of all the tracks of the crop's video (:func:`visitation_image`).
    corner : ndarray float64 (N, 2)
        Top-left corner (x, y) of each crop in its video's image pixels (:func:`crop_box`).
    side : ndarray float64 (N,)
        Side of each crop in image pixels.
    """

    images: np.ndarray
    traj_images: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    paths: list[np.ndarray]
    trajs: list[np.ndarray]
    length_ratio: np.ndarray
    m_per_cell: np.ndarray
    scene: np.ndarray
    video: np.ndarray
    label: np.ndarray
    track_id: np.ndarray
    segment: np.ndarray
    visitation: np.ndarray
    corner: np.ndarray
    side: np.ndarray

    def __len__(self) -> int:
        return len(self.starts)

    @property
    def size(self) -> int:
        """Side of the crops in cells."""
        return int(self.images.shape[-1])

    def subset(self, index: np.ndarray | Sequence[int]) -> SDDCrops:
        """The instances ``index`` (a boolean mask or integer indices), in that order."""
        idx = np.asarray(index)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        take = [int(i) for i in idx]
        return SDDCrops(
            images=self.images[idx],
            traj_images=self.traj_images[idx],
            starts=self.starts[idx],
            goals=self.goals[idx],
            paths=[self.paths[i] for i in take],
            trajs=[self.trajs[i] for i in take],
            length_ratio=self.length_ratio[idx],
            m_per_cell=self.m_per_cell[idx],
            scene=self.scene[idx],
            video=self.video[idx],
            label=self.label[idx],
            track_id=self.track_id[idx],
            segment=self.segment[idx],
            visitation=self.visitation[idx],
            corner=self.corner[idx],
            side=self.side[idx],
        )

    @classmethod
    def concatenate(cls, parts: Iterable[SDDCrops], size: int = 64) -> SDDCrops:
        """One set of the instances of ``parts`` (an empty set of side ``size`` if none)."""
        ps = [p for p in parts if len(p)]
        if not ps:
            return _empty(size)
        return SDDCrops(
            images=np.concatenate([p.images for p in ps]),
            traj_images=np.concatenate([p.traj_images for p in ps]),
            starts=np.concatenate([p.starts for p in ps]),
            goals=np.concatenate([p.goals for p in ps]),
            paths=[q for p in ps for q in p.paths],
            trajs=[q for p in ps for q in p.trajs],
            length_ratio=np.concatenate([p.length_ratio for p in ps]),
            m_per_cell=np.concatenate([p.m_per_cell for p in ps]),
            scene=np.concatenate([p.scene for p in ps]),
            video=np.concatenate([p.video for p in ps]),
            label=np.concatenate([p.label for p in ps]),
            track_id=np.concatenate([p.track_id for p in ps]),
            segment=np.concatenate([p.segment for p in ps]),
            visitation=np.concatenate([p.visitation for p in ps]),
            corner=np.concatenate([p.corner for p in ps]),
            side=np.concatenate([p.side for p in ps]),
        )


def _empty(size: int) -> SDDCrops:
    z2 = np.zeros((0, 2), np.int64)
    return SDDCrops(
        images=np.zeros((0, 3, size, size), np.float32),
        traj_images=np.zeros((0, size, size), bool),
        starts=z2,
        goals=z2.copy(),
        paths=[],
        trajs=[],
        length_ratio=np.zeros(0),
        m_per_cell=np.zeros(0),
        scene=np.zeros(0, dtype=str),
        video=np.zeros(0, dtype=str),
        label=np.zeros(0, dtype=str),
        track_id=np.zeros(0, np.int64),
        segment=np.zeros(0, np.int64),
        visitation=np.zeros((0, size, size), np.float32),
        corner=np.zeros((0, 2)),
        side=np.zeros(0),
    )


def crop_box(
    traj: np.ndarray, image_size: tuple[int, int], margin_px: int
) -> tuple[np.ndarray, float]:
    """The published crop of a run: its top-left corner (x, y) and its side in pixels.

    Parameters
    ----------
    traj : ndarray (M, 2)
        Box centres (x, y) in pixels.
    image_size : (width, height)
        Of the whole image, in pixels.
    margin_px : int

    Returns
    -------
    (ndarray (2,), float)
        Corner and side (``max extent + 2 margin``).

    Examples
    --------
    >>> corner, side = crop_box(np.array([[100.0, 200.0], [300.0, 250.0]]), (1000, 800), 50)
    >>> corner.tolist(), side
    ([50.0, 75.0], 300.0)
    >>> crop_box(np.array([[10.0, 200.0], [210.0, 250.0]]), (1000, 800), 50)[0].tolist()
    [-40.0, 75.0]
    """
    lo, hi = traj.min(axis=0), traj.max(axis=0)
    extent = float(np.max(hi - lo))
    centre = lo + (hi - lo) / 2.0
    if np.all(centre - extent / 2.0 - margin_px > 0):
        corner = centre - extent / 2.0 - margin_px
    else:  # published: anchored at the far side, clamped to the image (may start before it)
        far = np.minimum(centre + extent / 2.0 + margin_px, np.asarray(image_size, np.float64))
        corner = far - extent - 2 * margin_px
    return corner, extent + 2.0 * margin_px


def trajectory_image(traj_cells: np.ndarray, size: int) -> np.ndarray:
    """Cells (S, S) hit by a trajectory (x, y) in cells, densified five times, as published.

    >>> trajectory_image(np.array([[0.0, 0.0], [3.0, 0.0]]), 4).astype(int).tolist()[0]
    [1, 1, 1, 1]
    """
    n = len(traj_cells)
    fine = np.arange(n * 5)
    coarse = np.arange(0, 5 * n, 5)
    x = np.interp(fine, coarse, traj_cells[:, 0])
    y = np.interp(fine, coarse, traj_cells[:, 1])
    hist = np.histogram2d(y, x, bins=[np.arange(size + 1), np.arange(size + 1)])[0]
    out: np.ndarray = hist > 0
    return out


def _connected_path(traj_cells: np.ndarray, size: int) -> np.ndarray:
    """The trajectory (x, y) as one 8-connected (row, col) path from start to goal."""
    from trailblazer.features.trajectories import polyline_cells

    pieces = polyline_cells(traj_cells[:, ::-1], (size, size), max_loop_cells=size * size)
    if len(pieces) > 1:  # pragma: no cover - every loop is cut and the crop holds the track
        raise InputError(f"a trajectory split into {len(pieces)} pieces in its crop")
    if pieces:
        path: np.ndarray = pieces[0]
        return path
    start = np.floor(traj_cells[0, ::-1]).astype(np.int64)
    single: np.ndarray = start[None, :].copy()  # start == goal: a single cell
    return single


def track_points(video: SDDVideo) -> tuple[np.ndarray, np.ndarray]:
    """Every track's box centres densified to steps of at most one pixel, and their track ids.

    Returns
    -------
    (ndarray float64 (P, 2), ndarray int64 (P,))
        Points (x, y) in image pixels, and the id of the track each belongs to.
    """
    pts, ids = [np.zeros((0, 2))], [np.zeros(0, np.int64)]
    for t in video.tracks:
        xy = np.asarray(t.xy_px, np.float64)
        seg = np.diff(xy, axis=0)
        n = np.maximum(1, np.ceil(np.abs(seg).max(axis=1, initial=0.0))).astype(np.int64)
        rep = np.repeat(np.arange(len(seg)), n)
        frac = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + 1) / np.repeat(n, n)
        dense = np.vstack([xy[:1], xy[rep] + seg[rep] * frac[:, None]])
        pts.append(dense)
        ids.append(np.full(len(dense), t.track_id, np.int64))
    return np.vstack(pts), np.concatenate(ids)


#: Gaussian blur of the visitation counts, in crop cells.
VISITATION_SIGMA_CELLS = 1.0
#: Quantile of a crop's blurred counts that maps to density 1.
VISITATION_QUANTILE = 0.99


def visitation_image(
    points: np.ndarray, ids: np.ndarray, corner: np.ndarray, side: float, size: int
) -> np.ndarray:
    """Density (S, S) in [0, 1] of the tracks ``points`` in the crop ``corner``, ``side``.

    Each cell counts the tracks that cross it (a track once, however long it stays), the
    counts are blurred by a Gaussian of :data:`VISITATION_SIGMA_CELLS` and divided by their
    :data:`VISITATION_QUANTILE` quantile, then clipped to 1: the crop's busiest cells are 1
    whatever the traffic of the video, so crops of quiet and busy videos weigh alike.

    Examples
    --------
    >>> pts = np.array([[5.0, 5.0], [6.0, 5.0], [5.0, 5.0]])
    >>> v = visitation_image(pts, np.array([1, 1, 2]), np.zeros(2), 8.0, 8)
    >>> float(v.max()), bool(v[5, 5] >= v[5, 6] > v[0, 0])
    (1.0, True)
    """
    from scipy import ndimage

    cell = np.floor((points - corner) / side * size).astype(np.int64)
    inside = ((cell >= 0) & (cell < size)).all(axis=1)
    flat = cell[inside, 1] * size + cell[inside, 0]
    pairs = np.unique(np.stack([ids[inside], flat], axis=1), axis=0)
    counts = np.bincount(pairs[:, 1], minlength=size * size).reshape(size, size)
    dens = ndimage.gaussian_filter(counts.astype(np.float64), VISITATION_SIGMA_CELLS)
    top = float(np.quantile(dens, VISITATION_QUANTILE))
    if top <= 0:
        return np.zeros((size, size), np.float32)
    out: np.ndarray = np.clip(dens / top, 0.0, 1.0).astype(np.float32)
    return out


def _window(traj: np.ndarray, max_steps: int, rng: np.random.RandomState) -> np.ndarray:
    if len(traj) > max_steps:
        start = int(rng.randint(0, len(traj) - max_steps))  # as numpy.random.randint
        return traj[start : start + max_steps]
    return traj


def _keep(traj: np.ndarray, spec: CropSpec) -> tuple[bool, float]:
    """Whether a run passes the published filters, and its length ratio."""
    all_length = float(np.abs(np.diff(traj, axis=0)).sum())
    sg_length = float(np.abs(traj[-1] - traj[0]).sum())
    ratio = sg_length / (all_length + 1e-5)
    extent = float(np.max(traj.max(axis=0) - traj.min(axis=0)))
    return (sg_length > 0 and ratio > spec.min_length_ratio and extent > spec.min_extent_px), ratio


def _crop_image(image: Any, corner: np.ndarray, side: float, size: int) -> np.ndarray:
    """(3, S, S) float32 0–1: Pillow's crop (box rounded, outside black) resized (bicubic)."""
    roi = (float(corner[0]), float(corner[1]), float(corner[0] + side), float(corner[1] + side))
    arr = np.asarray(image.crop(roi).resize((size, size)), dtype=np.float32)
    out: np.ndarray = np.ascontiguousarray(arr.transpose(2, 0, 1)) / np.float32(255.0)
    return out


def _instance(
    image: Any,
    run: np.ndarray,
    spec: CropSpec,
    m_per_px: float,
    ratio: float,
    tracks: tuple[np.ndarray, np.ndarray],
) -> dict[str, Any]:
    size = spec.size
    corner, side = crop_box(run, image.size, spec.margin_px)
    cells = np.clip((run - corner) / side * size, 0.0, size - 1)
    path = _connected_path(cells, size)
    return {
        "image": _crop_image(image, corner, side, size),
        "traj_image": trajectory_image(cells, size),
        "start": np.floor(cells[0, ::-1]).astype(np.int64),
        "goal": np.floor(cells[-1, ::-1]).astype(np.int64),
        "path": path,
        "traj": cells,
        "ratio": ratio,
        "m_per_cell": side * m_per_px / size,
        "visitation": visitation_image(*tracks, corner, side, size),
        "corner": corner,
        "side": side,
    }


def video_crops(video: SDDVideo, spec: CropSpec, rng: np.random.RandomState) -> SDDCrops:
    """The published instances of one video (see the module docstring)."""
    from PIL import Image

    image = Image.fromarray(np.asarray(video.image, dtype=np.uint8), mode="RGB")
    kept: list[tuple[SDDTrack, dict[str, Any]]] = []
    points = track_points(video)
    for track in video.tracks:
        run = _window(np.asarray(track.xy_px, np.float64), spec.max_steps, rng)
        if len(run) < 2:
            continue
        ok, ratio = _keep(run, spec)
        if ok:
            kept.append((track, _instance(image, run, spec, video.m_per_px, ratio, points)))
    if not kept:
        return _empty(spec.size)
    n = len(kept)
    inst = [k[1] for k in kept]
    return SDDCrops(
        images=np.stack([i["image"] for i in inst]),
        traj_images=np.stack([i["traj_image"] for i in inst]),
        starts=np.stack([i["start"] for i in inst]),
        goals=np.stack([i["goal"] for i in inst]),
        paths=[i["path"] for i in inst],
        trajs=[i["traj"] for i in inst],
        length_ratio=np.array([i["ratio"] for i in inst]),
        m_per_cell=np.array([i["m_per_cell"] for i in inst]),
        scene=np.array([video.scene] * n),
        video=np.array([video.video] * n),
        label=np.array([t.label for t, _ in kept]),
        track_id=np.array([t.track_id for t, _ in kept], np.int64),
        segment=np.array([t.segment for t, _ in kept], np.int64),
        visitation=np.stack([i["visitation"] for i in inst]),
        corner=np.stack([i["corner"] for i in inst]).astype(np.float64),
        side=np.array([i["side"] for i in inst], np.float64),
    )


def sdd_crops(videos: Iterable[SDDVideo], spec: CropSpec | None = None) -> SDDCrops:
    """The published instances of every video, one random stream in the order given."""
    spec = spec or CropSpec()
    rng = np.random.RandomState(spec.seed)
    crops = SDDCrops.concatenate((video_crops(v, spec, rng) for v in videos), spec.size)
    if len(crops) and not np.isfinite(crops.m_per_cell).all():  # pragma: no cover - reader checks
        raise InputError("an SDD video has no finite scale")
    return crops


def require_crops(crops: SDDCrops, root: object, purpose: str) -> SDDCrops:
    """``crops``, refused when there are none (``purpose``: "evaluate", "train on", ...).

    Raises
    ------
    InputError
        If no track of the folder ``root`` passes the published crop rules.
    """
    if len(crops) == 0:
        raise InputError(f"{root}: no track passes the published crop rules; nothing to {purpose}")
    return crops


def fold_scenes(crops: SDDCrops) -> list[str]:
    """The scenes of ``crops`` in sorted order (one leave-one-scene-out fold each)."""
    return sorted({str(s) for s in crops.scene})
