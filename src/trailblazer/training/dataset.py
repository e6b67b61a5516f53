"""Training samples: (normalised feature crop, start, goal, expert path map).

A :class:`PathDataset` holds normalised feature images ``(C, H, W)`` (made with
the fixed :class:`~trailblazer.features.normalize.FeatureNormalization`), a
free-cell mask per image (cells whose semantic code is not lethal), and expert
paths, each on one image. It comes from a simulated dataset
(:meth:`PathDataset.from_shard`) or from any feature stack plus recorded paths
(:meth:`PathDataset.from_stack`).

Batches of square crops are drawn by :meth:`PathDataset.batch`. A crop holds a
contiguous *segment* of an expert path: the segment's first and last cells are
the start and goal, and the segment is the target path map. A sub-path of an
optimal path is optimal between its end points, and it lies wholly inside the
crop, so it stays a correct demonstration in the crop — no planning is needed
and recorded (real) trajectories work the same way. When the crop is at least
the image size, the whole image and the whole path are used.

All randomness of a batch derives from ``(seed, epoch, sample index)``, so a
resumed training run draws exactly the same batches.

Examples
--------
>>> import numpy as np
>>> x = np.zeros((2, 4, 16, 16), np.float32)
>>> paths = [np.array([[1, 1], [2, 2], [3, 3], [4, 4], [5, 5]]), np.array([[0, 5], [0, 6]])]
>>> ds = PathDataset(x, np.ones((2, 16, 16), bool), paths, np.array([0, 1]), cell_size_m=2.0)
>>> b = ds.batch([0, 1], crop=8, epoch=0, seed=0)
>>> tuple(b.inputs.shape), [int(v) for v in b.path_maps.sum(dim=(1, 2, 3))]
((2, 4, 8, 8), [5, 2])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from trailblazer.errors import InputError
from trailblazer.features.normalize import NETWORK_BANDS, FeatureNormalization, normalize_stack
from trailblazer.raster import Raster
from trailblazer.semantic import LETHAL_SEMANTIC, free_mask

__all__ = ["MIN_CROP", "Batch", "PathDataset", "check_sim_bands", "segment_in_window"]

#: Smallest crop side (cells) worth training on: in a 2-cell crop the start and the goal
#: are neighbours, the search expands just them and every loss is 0; from 3 cells on a
#: segment can bend and the search can stray from it.
MIN_CROP = 3


@dataclass
class Batch:
    """A training batch (torch tensors, float32, on the CPU).

    Attributes
    ----------
    inputs : (B, C, S, S)
    start_maps, goal_maps : (B, 1, S, S) one-hot
    free_maps : (B, 1, S, S), 1 = free
    path_maps : (B, 1, S, S), 1 on the expert path
    segments : list of ndarray (N_j, 2) int64
        The expert segment of each sample, start to goal, in crop cells.
    visitation : (B, 1, S, S), optional
        Demonstration density of each sample's cells in [0, 1] (datasets that have it).
    """

    inputs: torch.Tensor
    start_maps: torch.Tensor
    goal_maps: torch.Tensor
    free_maps: torch.Tensor
    path_maps: torch.Tensor
    segments: list[np.ndarray] = field(default_factory=list)
    visitation: torch.Tensor | None = None


def check_sim_bands(bands: Sequence[str]) -> None:
    """Refuse input bands simulated worlds do not have (they have no imagery).

    Raises
    ------
    InputError
        Naming the bands and where models that read them are trained and evaluated.
    """
    imagery = [b for b in bands if b not in NETWORK_BANDS]
    if imagery:
        raise InputError(
            f"simulated worlds have only the terrain bands {', '.join(NETWORK_BANDS)}, no "
            f"imagery, so no {', '.join(imagery)}: train and evaluate models that read "
            "imagery on a site (trailblazer train-site --bands ..., eval-site)"
        )


def segment_in_window(
    path: np.ndarray, size: int, rng: np.random.Generator, *, tries: int = 8
) -> tuple[int, int]:
    """The longest of ``tries`` random contiguous segments whose bounding box fits ``size``.

    Parameters
    ----------
    path : ndarray (N, 2)
    size : int
        Window side in cells.
    rng : numpy Generator

    Returns
    -------
    (a, b) : indices of the first and last cell of the segment (inclusive).
    """
    n = len(path)
    if n <= 1:
        return 0, max(n - 1, 0)
    best = (0, 0)
    for _ in range(tries):
        a = int(rng.integers(0, n - 1))
        r, c = path[a:, 0], path[a:, 1]
        fits = (np.maximum.accumulate(r) - np.minimum.accumulate(r) < size) & (
            np.maximum.accumulate(c) - np.minimum.accumulate(c) < size
        )
        b = a + int(np.argmin(fits)) - 1 if not fits.all() else n - 1
        if b - a > best[1] - best[0]:
            best = (a, b)
        if b == n - 1 and a == 0:
            break
    return best


class PathDataset:
    """Normalised feature images, free masks and expert paths.

    Parameters
    ----------
    images : ndarray (M, C, H, W)
        Normalised network inputs (float16 or float32).
    free : ndarray bool (M, H, W)
        Free cells (planners may enter them).
    paths : sequence of ndarray (N_i, 2)
        Expert paths, start to goal, in cells of their image.
    image_of : ndarray int (len(paths),)
        Image each path lies on.
    cell_size_m : float
        Cell size in metres.
    true_cost : ndarray (M, H, W), optional
        True cost per metre (simulated data), for evaluation.
    expert_cost : ndarray (len(paths),), optional
        True cost of each expert path.
    meta : dict, optional
        Free-form description (source, normalisation, ...).
    visitation : ndarray float32 (M, H, W), optional
        Density of all the demonstrations that cross each image, in [0, 1]
        (:func:`~trailblazer.training.losses.visitation_cost_loss`); cropped and
        transformed with the inputs.
    """

    def __init__(
        self,
        images: np.ndarray,
        free: np.ndarray,
        paths: Sequence[np.ndarray],
        image_of: np.ndarray,
        *,
        cell_size_m: float,
        true_cost: np.ndarray | None = None,
        expert_cost: np.ndarray | None = None,
        meta: dict[str, Any] | None = None,
        visitation: np.ndarray | None = None,
    ) -> None:
        if images.ndim != 4:
            raise InputError(f"images must be (M, C, H, W), got {images.shape}")
        if free.shape != (images.shape[0], *images.shape[2:]):
            raise InputError(f"free mask shape {free.shape} does not match images {images.shape}")
        if visitation is not None and visitation.shape != free.shape:
            raise InputError(
                f"visitation shape {visitation.shape} does not match images {images.shape}"
            )
        if len(paths) != len(image_of):
            raise InputError(f"{len(paths)} paths but {len(image_of)} image indices")
        h, w = images.shape[2:]
        for k, p in enumerate(paths):
            p = np.asarray(p)
            if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
                raise InputError(f"path {k} must be (N >= 2, 2) cells, got shape {p.shape}")
            if (p < 0).any() or (p[:, 0] >= h).any() or (p[:, 1] >= w).any():
                raise InputError(f"path {k} leaves its {h} x {w} image")
        self.images = images
        self.free = free
        self.paths = [np.asarray(p, dtype=np.int64) for p in paths]
        self.image_of = np.asarray(image_of, dtype=np.int64)
        self.cell_size_m = float(cell_size_m)
        self.true_cost = true_cost
        self.expert_cost = expert_cost
        self.meta = dict(meta or {})
        self.visitation = visitation

    def __len__(self) -> int:
        return len(self.paths)

    @property
    def channels(self) -> int:
        """Number of input channels."""
        return int(self.images.shape[1])

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)`` of the images."""
        return (int(self.images.shape[2]), int(self.images.shape[3]))

    # ------------------------------------------------------------------ making
    @classmethod
    def from_shard(
        cls,
        shard: Any,
        *,
        cell_size_m: float,
        norm: FeatureNormalization | None = None,
        lethal: Sequence[int] = LETHAL_SEMANTIC,
        dtype: Any = np.float16,
        max_slope_deg: float | None = None,
        bands: Sequence[str] = NETWORK_BANDS,
    ) -> PathDataset:
        """From a simulated dataset shard (:class:`trailblazer.sim.files.SimShard`).

        ``max_slope_deg`` also blocks cells steeper than that (see :func:`free_mask`).
        ``bands`` are the input channels, any of the terrain bands
        :data:`~trailblazer.features.normalize.NETWORK_BANDS` (simulated worlds have no
        imagery).

        Raises
        ------
        InputError
            If ``bands`` names a band simulated worlds do not have.
        """
        norm = norm or FeatureNormalization()
        check_sim_bands(bands)
        layers = {
            "semantic": shard.semantic,
            "height": shard.height,
            "slope": shard.slope,
            "intensity": shard.intensity,
        }
        x = norm.apply_bands(layers, bands, cell_size_m=cell_size_m).astype(dtype)
        paths = [shard.path(i) for i in range(len(shard))]
        free = free_mask(shard.semantic, lethal, slope=shard.slope, max_slope_deg=max_slope_deg)
        return cls(
            x,
            free,
            paths,
            np.arange(len(shard)),
            cell_size_m=cell_size_m,
            true_cost=shard.true_cost,
            expert_cost=np.asarray(shard.expert_cost),
            meta={"source": "sim", "normalization": norm.to_dict(), "bands": list(bands)},
        )

    @classmethod
    def from_stack(
        cls,
        stack: Raster,
        paths: Sequence[np.ndarray],
        *,
        norm: FeatureNormalization | None = None,
        lethal: Sequence[int] = LETHAL_SEMANTIC,
        extra_bands: Sequence[str] = (),
        max_slope_deg: float | None = None,
        bands: Sequence[str] = NETWORK_BANDS,
    ) -> PathDataset:
        """From one feature-stack raster and expert paths given as cells ``(N, 2)`` on it.

        Parameters
        ----------
        stack : Raster
            With the semantic and slope bands and ``bands`` (normalised input channels,
            :func:`~trailblazer.features.normalize.normalize_stack`), plus
            ``extra_bands``, appended as extra channels, e.g. OSM masks already in 0–1.
        paths : sequence of ndarray (N, 2)
            Row/column cells of each trajectory (convert world coordinates with
            :meth:`GridSpec.rowcol` first).
        """

        norm = norm or FeatureNormalization()
        x = normalize_stack(stack, norm, bands)
        if extra_bands:
            extra = np.nan_to_num(np.stack([stack.band(b) for b in extra_bands]), nan=0.0)
            x = np.concatenate([x, extra.astype(np.float32)])
        dx, dy = stack.grid.cell_size_m
        free = free_mask(
            np.nan_to_num(stack.band("semantic"), nan=0).astype(np.int64),
            lethal,
            slope=stack.band("slope"),
            max_slope_deg=max_slope_deg,
        )
        return cls(
            x[np.newaxis],
            free[np.newaxis],
            paths,
            np.zeros(len(paths), np.int64),
            cell_size_m=(dx + dy) / 2.0,
            meta={
                "source": "stack",
                "normalization": norm.to_dict(),
                "bands": [*bands, *extra_bands],
            },
        )

    def split(self, val_fraction: float, seed: int = 0) -> tuple[PathDataset, PathDataset]:
        """Training and validation parts, split by image (seeded permutation)."""
        m = self.images.shape[0]
        n_val = max(1, int(round(val_fraction * m))) if val_fraction > 0 else 0
        if m > 1:
            n_val = min(n_val, m - 1)
        perm = np.random.default_rng([int(seed), 7]).permutation(m)
        val_img = np.zeros(m, dtype=bool)
        val_img[perm[:n_val]] = True
        if m == 1 and val_fraction > 0:  # a single image: split its paths instead
            k = np.random.default_rng([int(seed), 7]).permutation(len(self))
            nv = max(1, int(round(val_fraction * len(self))))
            held = set(k[:nv].tolist())
            rest = [i for i in range(len(self)) if i not in held]
            return self.subset(rest), self.subset(sorted(held))
        vi = [i for i in range(len(self)) if val_img[self.image_of[i]]]
        ti = [i for i in range(len(self)) if not val_img[self.image_of[i]]]
        return self.subset(ti), self.subset(vi)

    def subset(self, indices: Sequence[int]) -> PathDataset:
        """The dataset of the paths ``indices`` (images shared, not copied)."""
        idx = list(indices)
        return PathDataset(
            self.images,
            self.free,
            [self.paths[i] for i in idx],
            self.image_of[idx],
            cell_size_m=self.cell_size_m,
            true_cost=self.true_cost,
            expert_cost=None if self.expert_cost is None else self.expert_cost[idx],
            meta=self.meta,
            visitation=self.visitation,
        )

    # ---------------------------------------------------------------- batches
    def sample(
        self, i: int, *, crop: int, rng: np.random.Generator, augment: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One crop: inputs (C, S, S), free (S, S), path cells (N, 2), and the window origin.

        With ``crop <= 0`` or a crop not smaller than the image, the whole
        image is used (all images must then have the same size to batch). A dataset with
        :attr:`visitation` appends it to the inputs as their last channel (cropped and
        transformed alike; :meth:`batch` splits it off).
        """
        k = int(self.image_of[i])
        path = self.paths[i]
        h, w = self.image_shape
        image = self.images[k]
        if self.visitation is not None:
            image = np.concatenate([image, self.visitation[k][None].astype(image.dtype)])
        if crop <= 0 or (crop >= h and crop >= w):
            x, free, seg, r0, c0 = image, self.free[k], path, 0, 0
        else:
            if crop > h or crop > w:
                raise InputError(f"crop {crop} is larger than the {h} x {w} images")
            a, b = segment_in_window(path, crop, rng)
            seg = path[a : b + 1]
            rmin, cmin = seg.min(axis=0)
            rmax, cmax = seg.max(axis=0)
            r0 = int(rng.integers(max(0, rmax - crop + 1), min(rmin, h - crop) + 1))
            c0 = int(rng.integers(max(0, cmax - crop + 1), min(cmin, w - crop) + 1))
            x = image[:, r0 : r0 + crop, c0 : c0 + crop]
            free = self.free[k, r0 : r0 + crop, c0 : c0 + crop]
            seg = seg - np.array([r0, c0])
        x = np.asarray(x, dtype=np.float32)
        free = np.array(free, dtype=bool)
        free[seg[:, 0], seg[:, 1]] = True  # a demonstration never starts on a blocked cell
        if augment and x.shape[1] == x.shape[2]:
            # Data augmentation by the 8 symmetries of the square: terrain costs do not
            # depend on the direction of travel, and all four layers are isotropic.
            t = int(rng.integers(0, 8))
            x, free, seg = _dihedral(x, free, seg, t)
        return x, free, seg, np.array([r0, c0])

    def batch(
        self, indices: Sequence[int], *, crop: int, epoch: int, seed: int, augment: bool = False
    ) -> Batch:
        """A batch of crops; randomness from ``(seed, epoch, index)`` only."""
        xs, frees, segs = [], [], []
        for i in indices:
            rng = np.random.default_rng([int(seed), int(epoch), int(i)])
            x, f, s, _ = self.sample(int(i), crop=crop, rng=rng, augment=augment)
            xs.append(x)
            frees.append(f)
            segs.append(s)
        xt = torch.from_numpy(np.stack(xs))
        vis = None
        if self.visitation is not None:
            xt, vis = xt[:, :-1].contiguous(), xt[:, -1:].contiguous()
        bsz, _, h, w = xt.shape
        start = torch.zeros(bsz, 1, h, w)
        goal = torch.zeros(bsz, 1, h, w)
        pm = torch.zeros(bsz, 1, h, w)
        for j, s in enumerate(segs):
            st = torch.from_numpy(s)
            start[j, 0, s[0, 0], s[0, 1]] = 1.0
            goal[j, 0, s[-1, 0], s[-1, 1]] = 1.0
            pm[j, 0, st[:, 0], st[:, 1]] = 1.0
        return Batch(
            xt,
            start,
            goal,
            torch.from_numpy(np.stack(frees)).float().unsqueeze(1),
            pm,
            segments=segs,
            visitation=vis,
        )


def _dihedral(
    x: np.ndarray, free: np.ndarray, seg: np.ndarray, t: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply symmetry ``t`` (0–7: rotations by 90° × (t % 4), transposed when t ≥ 4)."""
    n = x.shape[-1]
    r, c = seg[:, 0].copy(), seg[:, 1].copy()
    if t >= 4:
        x = np.swapaxes(x, -1, -2)
        free = free.T
        r, c = c, r
    for _ in range(t % 4):  # rot90 counter-clockwise: (r, c) -> (n - 1 - c, r)
        x = np.rot90(x, axes=(-2, -1))
        free = np.rot90(free)
        r, c = n - 1 - c, r
    return (
        np.ascontiguousarray(x),
        np.ascontiguousarray(free),
        np.stack([r, c], axis=1).astype(np.int64),
    )
