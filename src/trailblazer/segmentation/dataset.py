"""Patch datasets for training a segmenter: image + semantic mask, with augmentation.

A :class:`PatchDataset` yields ``(image, target)`` pairs: the image in its own
units as ``float32 (bands, H, W)`` and the target as ``int64 (H, W)`` holding
the network's class index (semantic code − 1) or :data:`IGNORE_INDEX` where the
semantic code is 0. Samples come from arrays (:meth:`PatchDataset.from_arrays`)
or from any ``load(i)`` callable (e.g. the FLAIR reader of
:mod:`trailblazer.segmentation.flair`), so patches need not all sit in memory.

Augmentation draws, per sample and epoch, one of the eight symmetries of the
square (``k`` quarter turns, then an optional left-right flip) and applies it to
image and mask together.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from trailblazer.errors import InputError
from trailblazer.segmentation.model import IGNORE_INDEX

__all__ = ["PatchDataset", "augment_pair", "semantic_to_target", "band_statistics"]

Loader = Callable[[int], tuple[np.ndarray, np.ndarray]]


def semantic_to_target(mask: np.ndarray) -> np.ndarray:
    """Semantic codes 0–5 to the network's targets (code − 1, 0 → :data:`IGNORE_INDEX`).

    >>> semantic_to_target(np.array([0, 1, 5], np.uint8)).tolist()
    [255, 0, 4]
    """
    m = np.asarray(mask)
    if m.size and int(m.max()) > 5:
        raise InputError(f"semantic codes must lie in 0–5, found {int(m.max())}")
    t = m.astype(np.int64) - 1
    t[m == 0] = IGNORE_INDEX
    return t


def augment_pair(
    image: np.ndarray, mask: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Apply one random symmetry of the square to an image and its mask together.

    Parameters
    ----------
    image : ndarray, shape (bands, H, W)
    mask : ndarray, shape (H, W)
    rng : numpy.random.Generator

    Returns
    -------
    image, mask : ndarray
        Transformed copies (square patches keep their shape; non-square ones only
        get even numbers of quarter turns).
    """
    square = image.shape[-1] == image.shape[-2]
    k = int(rng.integers(4)) if square else 2 * int(rng.integers(2))
    flip = bool(rng.integers(2))
    img = np.rot90(image, k, axes=(-2, -1))
    msk = np.rot90(mask, k, axes=(-2, -1))
    if flip:
        img = img[..., ::-1]
        msk = msk[..., ::-1]
    return np.ascontiguousarray(img), np.ascontiguousarray(msk)


class PatchDataset:
    """A map-style dataset of (image, semantic mask) patches (works with torch's DataLoader).

    Parameters
    ----------
    n : int
        Number of samples.
    load : callable
        ``load(i) -> (image (bands, H, W), semantic mask (H, W) with codes 0–5)``.
    augment : bool
        Apply random flips / quarter turns (image and mask together).
    seed : int
        Seed of the augmentation; each sample's draw depends on (seed, epoch, index)
        only, so runs are reproducible whatever the loading order.

    Examples
    --------
    >>> imgs = np.zeros((2, 3, 8, 8), np.uint8); msks = np.ones((2, 8, 8), np.uint8)
    >>> ds = PatchDataset.from_arrays(imgs, msks, augment=True)
    >>> x, y = ds[1]
    >>> tuple(x.shape), tuple(y.shape), int(y.max())
    ((3, 8, 8), (8, 8), 0)
    """

    def __init__(self, n: int, load: Loader, *, augment: bool = False, seed: int = 0) -> None:
        if n < 0:
            raise InputError(f"dataset size must be >= 0, got {n}")
        self._n = int(n)
        self._load = load
        self.augment = bool(augment)
        self.seed = int(seed)
        self.epoch = 0

    @classmethod
    def from_arrays(
        cls, images: np.ndarray, masks: np.ndarray, *, augment: bool = False, seed: int = 0
    ) -> PatchDataset:
        """A dataset over in-memory arrays.

        Parameters
        ----------
        images : ndarray, shape (N, bands, H, W)
        masks : ndarray, shape (N, H, W)
            Semantic codes 0–5.
        """
        images = np.asarray(images)
        masks = np.asarray(masks)
        if images.ndim != 4 or masks.ndim != 3:
            raise InputError(
                f"need images (N, bands, H, W) and masks (N, H, W); got "
                f"{images.shape} and {masks.shape}"
            )
        if images.shape[0] != masks.shape[0] or images.shape[2:] != masks.shape[1:]:
            raise InputError(f"images {images.shape} and masks {masks.shape} do not match")
        return cls(images.shape[0], lambda i: (images[i], masks[i]), augment=augment, seed=seed)

    def set_epoch(self, epoch: int) -> None:
        """Choose the epoch (changes the augmentation draws)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self._n

    def raw(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample ``i`` as loaded (no augmentation): image ``(bands, H, W)``, mask ``(H, W)``."""
        if not 0 <= i < self._n:
            raise IndexError(i)
        image, mask = self._load(i)
        image = np.asarray(image)
        mask = np.asarray(mask)
        if image.ndim != 3 or mask.shape != image.shape[1:]:
            raise InputError(f"sample {i}: image {image.shape} and mask {mask.shape} do not match")
        return image, mask

    def sample(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample ``i`` as numpy arrays: image ``float32 (bands, H, W)``, semantic ``uint8``."""
        image, mask = self.raw(i)
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            image, mask = augment_pair(image, mask, rng)
        return image.astype(np.float32), mask.astype(np.uint8)

    def __getitem__(self, i: int) -> tuple[object, object]:
        import torch

        image, mask = self.sample(int(i))
        return torch.from_numpy(image), torch.from_numpy(semantic_to_target(mask))


def band_statistics(
    dataset: PatchDataset, *, max_samples: int = 64, seed: int = 0
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-band mean and standard deviation over (a random subset of) a dataset's images.

    Parameters
    ----------
    dataset : PatchDataset
    max_samples : int
        Patches drawn (without replacement) to estimate the statistics.
    seed : int

    Returns
    -------
    mean, std : tuple of float
        One value per band, in the images' units (std floored at 1e-6).
    """
    n = len(dataset)
    if n == 0:
        raise InputError("cannot compute band statistics of an empty dataset")
    rng = np.random.default_rng(seed)
    idx = rng.choice(n, size=min(n, int(max_samples)), replace=False)
    s = s2 = None
    count = 0
    for i in np.sort(idx).tolist():
        img, _ = dataset.raw(i)
        x = img.reshape(img.shape[0], -1).astype(np.float64)
        s = x.sum(1) if s is None else s + x.sum(1)
        s2 = (x * x).sum(1) if s2 is None else s2 + (x * x).sum(1)
        count += x.shape[1]
    assert s is not None and s2 is not None
    mean = s / count
    std = np.sqrt(np.maximum(s2 / count - mean * mean, 0.0))
    return tuple(float(v) for v in mean), tuple(float(max(v, 1e-6)) for v in std)
