"""Training instances from a real site: feature-stack crops around real trajectories.

A real site is a feature stack (:mod:`trailblazer.stack`) plus demonstrations:
cell paths of GPS tracks or OSM ways (:mod:`trailblazer.features.trajectories`).
This module turns them into instances for the trainer and the evaluation,
without leaking the answer:

* **No demonstrated way in the inputs.** When OSM ways are the demonstrations,
  :func:`remove_demonstrated_bands` rebuilds the ``semantic`` band from
  ``landcover`` and the *remaining* linear-feature bands
  (:func:`~trailblazer.features.semantic_grid.compose_semantic` with ``exclude``) and
  zeroes the demonstrated bands (e.g. ``tracks``), for every method compared.
* **Train and test apart in space.** :func:`block_split_map` cuts the site into
  square blocks assigned to train / val / test by a seeded permutation.
  :func:`site_instances` keeps the parts of each trajectory inside blocks of the
  requested split, cuts them into segments, and places each segment's crop so
  that the *whole crop* lies in blocks of that split: no test cell is ever in a
  training crop (and no training cell in a test crop).

An instance is a square crop of the raw input layers (semantic, height, slope,
intensity, and the imagery bands red, green, blue, nir the stack has), the segment
in crop coordinates (start = first cell, goal = last), and the crop's origin on the
site grid. :meth:`RealInstances.to_dataset` gives
the :class:`~trailblazer.training.dataset.PathDataset` the trainer takes; crops
are normalised one by one (the relief filter sees only the crop).

Examples
--------
>>> m = block_split_map((6, 8), SplitSpec(block_cells=4, fractions=(0.5, 0.0, 0.5), seed=1))
>>> m.shape, sorted(np.unique(m).tolist())
((6, 8), [0, 2])
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from trailblazer.errors import InputError
from trailblazer.features.normalize import INPUT_BANDS, NETWORK_BANDS, FeatureNormalization
from trailblazer.features.semantic_grid import compose_semantic
from trailblazer.features.trajectories import Trajectory, cut_segments
from trailblazer.raster import Raster
from trailblazer.semantic import free_mask
from trailblazer.stack import LINEAR_BANDS

if TYPE_CHECKING:
    from trailblazer.io.osm_classes import OsmClassTable
    from trailblazer.training.dataset import PathDataset

__all__ = [
    "SPLITS",
    "RealInstances",
    "SplitSpec",
    "block_split_map",
    "demonstrated_bands",
    "remove_demonstrated_bands",
    "site_instances",
    "valid_crop_origins",
]

log = logging.getLogger(__name__)

#: Split names, in the order of their codes in :func:`block_split_map`.
SPLITS: tuple[str, ...] = ("train", "val", "test")


@dataclass(frozen=True)
class SplitSpec:
    """How a site is cut into train / val / test blocks.

    Parameters
    ----------
    block_cells : int
        Side of a square block in cells.
    fractions : (float, float, float)
        Shares of the blocks for train, val and test (normalised to sum 1).
    seed : int
        Seed of the block permutation.
    """

    block_cells: int = 128
    fractions: tuple[float, float, float] = (0.65, 0.1, 0.25)
    seed: int = 0

    def __post_init__(self) -> None:
        if int(self.block_cells) < 1:
            raise InputError(f"block size must be >= 1 cell, got {self.block_cells}")
        f = tuple(float(v) for v in self.fractions)
        if len(f) != 3 or min(f) < 0 or sum(f) <= 0:
            raise InputError(f"split fractions must be three shares >= 0, got {self.fractions}")
        object.__setattr__(self, "fractions", f)
        object.__setattr__(self, "block_cells", int(self.block_cells))

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (stored in model files, so evaluation finds the same blocks)."""
        d = asdict(self)
        d["fractions"] = list(self.fractions)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SplitSpec:
        """Inverse of :meth:`to_dict`."""
        return cls(int(d["block_cells"]), tuple(d["fractions"]), int(d["seed"]))  # type: ignore[arg-type]


def block_split_map(shape: tuple[int, int], spec: SplitSpec) -> np.ndarray:
    """Split code per cell: 0 train, 1 val, 2 test (``int8``, shape ``(rows, cols)``).

    Blocks of ``spec.block_cells`` square (partial at the far edges) are
    assigned by a permutation seeded with ``spec.seed``: the first
    ``round(test share × blocks)`` are test, the next val, the rest train; with
    three blocks or more, every split with a positive share gets at least one.
    """
    rows, cols = (int(v) for v in shape)
    b = spec.block_cells
    nr, nc = math.ceil(rows / b), math.ceil(cols / b)
    n = nr * nc
    f = np.asarray(spec.fractions) / sum(spec.fractions)
    n_test = int(round(f[2] * n))
    n_val = int(round(f[1] * n))
    if n >= 3:
        n_test = max(n_test, 1 if f[2] > 0 else 0)
        n_val = max(n_val, 1 if f[1] > 0 else 0)
        n_test = min(n_test, n - n_val - (1 if f[0] > 0 else 0))
    perm = np.random.default_rng([int(spec.seed), 4242]).permutation(n)
    code = np.zeros(n, dtype=np.int8)
    code[perm[:n_test]] = 2
    code[perm[n_test : n_test + n_val]] = 1
    blocks = code.reshape(nr, nc)
    out: np.ndarray = np.repeat(np.repeat(blocks, b, axis=0), b, axis=1)[:rows, :cols]
    return np.ascontiguousarray(out)


def valid_crop_origins(split_map: np.ndarray, code: int, crop: int) -> np.ndarray:
    """True at ``(r0, c0)`` when the ``crop`` × ``crop`` window there lies wholly in split ``code``.

    Returns
    -------
    ndarray of bool, shape ``(rows - crop + 1, cols - crop + 1)``
    """
    other = (np.asarray(split_map) != code).astype(np.int64)
    sat = np.zeros((other.shape[0] + 1, other.shape[1] + 1), dtype=np.int64)
    sat[1:, 1:] = other.cumsum(axis=0).cumsum(axis=1)  # summed-area table
    s = int(crop)
    win = sat[s:, s:] - sat[:-s, s:] - sat[s:, :-s] + sat[:-s, :-s]
    out: np.ndarray = win == 0
    return out


# ------------------------------------------------------------------ no leaks
def demonstrated_bands(tags: Iterable[tuple[str, str]], table: OsmClassTable) -> tuple[str, ...]:
    """The linear-feature bands the OSM ways with ``tags`` are burned into.

    >>> from trailblazer.io.osm_classes import load_class_table
    >>> demonstrated_bands([("highway", "track"), ("highway", "path")], load_class_table())
    ('tracks', 'paths')
    """
    out: list[str] = []
    for k, v in tags:
        lc = table.line_class({k: v})
        if lc is not None and lc.band not in out:
            out.append(lc.band)
    return tuple(out)


def remove_demonstrated_bands(stack: Raster, bands: Sequence[str], table: OsmClassTable) -> Raster:
    """The stack with demonstrated linear features taken out of every input.

    ``semantic`` is recomposed from ``landcover`` and the linear-feature bands
    other than ``bands``; the ``bands`` themselves are set to 0.

    Raises
    ------
    InputError
        If the stack lacks ``landcover`` or a linear band, or a band is unknown.
    """

    bands = tuple(bands)
    if not bands:
        return stack
    bad = [b for b in bands if b not in LINEAR_BANDS]
    if bad:
        raise InputError(f"cannot remove {bad}: not linear-feature bands {LINEAR_BANDS}")
    missing = [b for b in ("landcover", *LINEAR_BANDS) if b not in stack]
    if missing:
        raise InputError(
            f"the feature stack lacks band(s) {missing}: rebuild it with "
            f"'trailblazer features' (OSM input) to use OSM ways as demonstrations"
        )
    lc = np.nan_to_num(stack.band("landcover"), nan=0.0).astype(np.uint8)
    masks = {b: np.nan_to_num(stack.band(b), nan=0.0) > 0 for b in LINEAR_BANDS}
    sem = compose_semantic(lc, masks, table, exclude=bands).astype(stack.data.dtype)
    out = stack.with_band("semantic", sem)
    for b in bands:
        out = out.with_band(b, np.zeros(stack.shape, dtype=stack.data.dtype))
    return out.with_tags(demonstrations_removed=",".join(bands))


# ----------------------------------------------------------------- instances
@dataclass
class RealInstances:
    """Crops of a site around demonstration segments.

    Attributes
    ----------
    layers : ndarray of float32, shape (M, B, S, S)
        Raw layers ``bands`` of each crop.
    paths : list of ndarray (N_i, 2)
        Segments in crop coordinates, start to goal.
    origins : ndarray of int64, shape (M, 2)
        ``(row, col)`` of each crop's upper-left cell on the site grid.
    crop : int
        Crop side S in cells.
    cell_size_m : float
    split : str
        ``"train"``, ``"val"``, ``"test"`` or ``"all"``.
    sources : list of str
        Trajectory each segment came from.
    meta : dict
    bands : tuple of str
        The stack bands in ``layers``, in order.
    """

    layers: np.ndarray
    paths: list[np.ndarray]
    origins: np.ndarray
    crop: int
    cell_size_m: float
    split: str
    sources: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    bands: tuple[str, ...] = NETWORK_BANDS

    def __len__(self) -> int:
        return len(self.paths)

    def windows(self) -> list[tuple[slice, slice]]:
        """Site-grid ``(row slice, col slice)`` of each crop."""
        s = self.crop
        return [(slice(int(r), int(r) + s), slice(int(c), int(c) + s)) for r, c in self.origins]

    def site_paths(self) -> list[np.ndarray]:
        """Segments in site-grid cells."""
        return [p + o for p, o in zip(self.paths, self.origins, strict=True)]

    def band(self, name: str) -> np.ndarray:
        """The raw layer ``name`` of every crop, shape (M, S, S).

        Raises
        ------
        InputError
            If the instances hold no such band.
        """
        if name not in self.bands:
            raise InputError(f"the instances hold no band {name!r}; they hold {self.bands}")
        out: np.ndarray = self.layers[:, self.bands.index(name)]
        return out

    def normalized(
        self, norm: FeatureNormalization | None = None, bands: Sequence[str] = NETWORK_BANDS
    ) -> np.ndarray:
        """Network inputs (M, len(bands), S, S) float32, each crop normalised on its own."""
        norm = norm or FeatureNormalization()
        if len(self) == 0:
            return np.zeros((0, len(bands), self.crop, self.crop), np.float32)
        layers = {b: self.band(b) for b in bands}
        return norm.apply_bands(layers, bands, cell_size_m=self.cell_size_m)

    def to_dataset(
        self,
        norm: FeatureNormalization | None = None,
        *,
        bands: Sequence[str] = NETWORK_BANDS,
        lethal: Sequence[int] = (),
        dtype: Any = np.float16,
    ) -> PathDataset:
        """A :class:`PathDataset` of whole crops (train it with ``crop=0``).

        Parameters
        ----------
        norm : FeatureNormalization, optional
        bands : sequence of str
            The input channels (stack bands, in order).
        lethal : sequence of int
            Semantic codes the planner may not enter (default none: on a real
            site the recorded paths cross streams and villages, so costs alone
            must keep the search off bad ground).
        """
        from trailblazer.training.dataset import PathDataset

        norm = norm or FeatureNormalization()
        sem = np.nan_to_num(self.band("semantic"), nan=0.0).astype(np.int64)
        free = free_mask(sem, lethal) if lethal else np.ones(sem.shape, dtype=bool)
        return PathDataset(
            self.normalized(norm, bands).astype(dtype),
            free,
            self.paths,
            np.arange(len(self)),
            cell_size_m=self.cell_size_m,
            meta={
                "source": "real",
                "split": self.split,
                "normalization": norm.to_dict(),
                "bands": list(bands),
                **self.meta,
            },
        )


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of the runs of True in a 1-D mask."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.view(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def site_instances(
    stack: Raster,
    trajectories: Sequence[Trajectory | np.ndarray],
    *,
    split: str = "all",
    spec: SplitSpec | None = None,
    crop: int = 64,
    segment_length_m: float | None = None,
    min_length_m: float | None = None,
    restrict_crops: bool = True,
) -> RealInstances:
    """Instances of one split of a site: crops around segments of the trajectories.

    Parameters
    ----------
    stack : Raster
        The feature stack (demonstrated bands already removed, see
        :func:`remove_demonstrated_bands`).
    trajectories : sequence of Trajectory or ndarray (N, 2)
        Cell paths on the stack's grid.
    split : {"train", "val", "test", "all"}
        ``"all"`` uses every trajectory (a site the model never trained on).
    spec : SplitSpec, optional
        The blocks (default :class:`SplitSpec()`); ignored for ``"all"``.
    crop : int
        Crop side in cells (clipped to the grid's smaller side).
    segment_length_m : float, optional
        Target segment length (default: 0.75 × crop side in metres).
    min_length_m : float, optional
        Shorter segments are dropped (default: a third of the target).
    restrict_crops : bool
        Place every crop wholly inside blocks of ``split`` (always do this for
        training; evaluation may relax it for more instances).

    Returns
    -------
    RealInstances
        Holding the layers of every input band the stack has (:data:`INPUT_BANDS`).
    """
    if split not in (*SPLITS, "all"):
        raise InputError(f"split must be one of {(*SPLITS, 'all')}, got {split!r}")
    for b in NETWORK_BANDS:
        if b not in stack:
            raise InputError(f"the feature stack lacks band {b!r}")
    spec = spec or SplitSpec()
    rows, cols = stack.shape
    s = int(min(crop, rows, cols))
    if s < 2:
        raise InputError(f"crop of {crop} cells does not fit the {rows} x {cols} site")
    dx, dy = stack.grid.cell_size_m
    cell = (dx + dy) / 2.0
    target = float(segment_length_m) if segment_length_m else 0.75 * s * cell
    minimum = float(min_length_m) if min_length_m is not None else target / 3.0

    smap, code = _split_codes((rows, cols), split, spec)
    origins_ok = (
        valid_crop_origins(smap, code, s)
        if restrict_crops or split == "all"
        else np.ones((rows - s + 1, cols - s + 1), dtype=bool)
    )
    bands = tuple(b for b in INPUT_BANDS if b in stack)
    layers = np.stack([stack.band(b) for b in bands]).astype(np.float32)
    placer = _CropPlacer(layers, s, origins_ok, bands)
    for i_traj, t in enumerate(trajectories):
        cells = np.asarray(t.cells if isinstance(t, Trajectory) else t, dtype=np.int64)
        src = t.source if isinstance(t, Trajectory) else f"path {i_traj}"
        inside = smap[cells[:, 0], cells[:, 1]] == code
        for run_a, run_b in _runs(inside):
            for seg in cut_segments(cells[run_a:run_b], target, cell, min_length_m=minimum):
                placer.place(seg, src)
    placer.log_counts(split)
    meta = {
        "split_spec": spec.to_dict(),
        "segment_length_m": target,
        "min_length_m": minimum,
        "crop": s,
        "restrict_crops": bool(restrict_crops),
    }
    return placer.instances(cell, split, meta)


def _split_codes(shape: tuple[int, int], split: str, spec: SplitSpec) -> tuple[np.ndarray, int]:
    """The split code per cell and the code of ``split`` (everything is 0 for ``all``)."""
    if split == "all":
        return np.zeros(shape, dtype=np.int8), 0
    return block_split_map(shape, spec), SPLITS.index(split)


@dataclass
class _CropPlacer:
    """Places one crop around each segment, wholly on allowed origins; counts the misses."""

    layers: np.ndarray  # (B, rows, cols)
    size: int
    origins_ok: np.ndarray  # (rows - size + 1, cols - size + 1)
    bands: tuple[str, ...]  # the B band names
    crops: list[np.ndarray] = field(default_factory=list)
    paths: list[np.ndarray] = field(default_factory=list)
    origins: list[tuple[int, int]] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)
    n_seg: int = 0
    n_big: int = 0
    n_nofit: int = 0

    def place(self, seg: np.ndarray, src: str) -> None:
        """Add the crop that centres ``seg`` best, if the segment fits one."""
        s = self.size
        self.n_seg += 1
        lo, hi = seg.min(axis=0), seg.max(axis=0)
        if (hi - lo).max() >= s:
            self.n_big += 1
            return
        # Origins keeping the segment inside the crop and the crop on the grid.
        r_lo, r_hi = max(0, hi[0] - s + 1), min(lo[0], self.origins_ok.shape[0] - 1)
        c_lo, c_hi = max(0, hi[1] - s + 1), min(lo[1], self.origins_ok.shape[1] - 1)
        cand = self.origins_ok[r_lo : r_hi + 1, c_lo : c_hi + 1]
        if not cand.any():
            self.n_nofit += 1
            return
        rr, cc = np.nonzero(cand)
        rr, cc = rr + r_lo, cc + c_lo
        # The candidate that centres the segment best (deterministic).
        centre = (lo + hi) / 2.0 - (s - 1) / 2.0
        j = int(np.argmin((rr - centre[0]) ** 2 + (cc - centre[1]) ** 2))
        r0, c0 = int(rr[j]), int(cc[j])
        self.crops.append(self.layers[:, r0 : r0 + s, c0 : c0 + s])
        self.paths.append(seg - np.array([r0, c0]))
        self.origins.append((r0, c0))
        self.sources.append(src)

    def log_counts(self, split: str) -> None:
        log.info(
            "split %s: %d segments, %d kept, %d too long for a %d-cell crop, %d without a "
            "crop inside the split's blocks",
            split,
            self.n_seg,
            len(self.paths),
            self.n_big,
            self.size,
            self.n_nofit,
        )

    def instances(self, cell: float, split: str, meta: dict[str, Any]) -> RealInstances:
        s = self.size
        empty = np.zeros((0, len(self.bands), s, s), np.float32)
        lay = np.stack(self.crops) if self.crops else empty
        origins = np.asarray(self.origins, dtype=np.int64).reshape(-1, 2)
        return RealInstances(
            lay, self.paths, origins, s, cell, split, self.sources, meta=meta, bands=self.bands
        )
