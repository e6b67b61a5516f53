"""Reading the MP (motion planning) dataset of Neural A* (``*_032_moore_c8.npz``).

Each file holds, for the train / valid / test splits, ``arr_{k}`` .. ``arr_{k+3}`` with
k = 0, 4, 8: binary maps (N, H, W) (1 = free), one-hot goal maps (N, 1, H, W), optimal
policies (N, 8, 1, H, W) (one-hot over 8 moves) and optimal distances to the goal
(N, 1, H, W) as negative step counts, with the minimum (-1024 in the published files)
marking unreachable cells.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputFileError
from trailblazer.io.atomic import atomic_path

__all__ = [
    "MPSplit",
    "MP_SPLITS",
    "MOVES",
    "read_mp_split",
    "mp_map_types",
    "read_results_json",
    "write_results_json",
]

MP_SPLITS = {"train": 0, "valid": 4, "test": 8}

# (row, col) move of each of the 8 policy channels, in the dataset's order.
MOVES = np.array(
    [(-1, 0), (0, 1), (0, -1), (1, 0), (-1, 1), (-1, -1), (1, 1), (1, -1)], dtype=np.int64
)


@dataclass(frozen=True)
class MPSplit:
    """One split of one MP map type.

    Attributes
    ----------
    maps : np.ndarray
        (N, H, W) float32, 1 = free.
    goals : np.ndarray
        (N, H, W) float32 one-hot.
    policies : np.ndarray
        (N, H, W) int8, index into :data:`MOVES` of the optimal move at each cell.
    dists : np.ndarray
        (N, H, W) float32 optimal distance to the goal, negative steps; ``wall`` marks
        unreachable cells.
    wall : float
        The unreachable-distance value.
    name : str
        Map type (file stem without ``_032_moore_c8``).
    """

    maps: np.ndarray
    goals: np.ndarray
    policies: np.ndarray
    dists: np.ndarray
    wall: float
    name: str

    def __len__(self) -> int:
        return int(self.maps.shape[0])

    def subset(self, idx: np.ndarray | slice) -> MPSplit:
        """The instances ``idx`` as a new split."""
        return MPSplit(
            self.maps[idx],
            self.goals[idx],
            self.policies[idx],
            self.dists[idx],
            self.wall,
            self.name,
        )


def mp_map_types(folder: str | os.PathLike[str]) -> dict[str, Path]:
    """Map type name -> file for every ``*_moore_c8.npz`` in ``folder`` (sorted by name)."""
    d = Path(folder)
    if not d.is_dir():
        raise InputFileError(d, "MP data folder does not exist")
    files = sorted(d.glob("*_moore_c8.npz"))
    if not files:
        raise InputFileError(d, "no *_moore_c8.npz MP files in this folder")
    return {_map_type(f): f for f in files}


def _map_type(path: Path) -> str:
    """The map type of an MP file: its name before ``_032_`` (else its stem)."""
    return path.name.split("_032_")[0] if "_032_" in path.name else path.stem


def read_mp_split(path: str | os.PathLike[str], split: str) -> MPSplit:
    """Read one split (``"train"``, ``"valid"`` or ``"test"``) of an MP ``.npz`` file.

    Raises
    ------
    InputFileError
        If the file is missing, not an npz archive, or lacks the expected arrays.
    """
    p = Path(path)
    if split not in MP_SPLITS:
        raise InputFileError(p, f"unknown split {split!r} (train, valid, test)")
    if not p.is_file():
        raise InputFileError(p, "file does not exist")
    k = MP_SPLITS[split]
    try:
        with np.load(p) as f:
            keys = [f"arr_{k + i}" for i in range(4)]
            missing = [key for key in keys if key not in f.files]
            if missing:
                raise InputFileError(p, f"not an MP dataset file (missing {', '.join(missing)})")
            maps, goals, pol, dists = (f[key] for key in keys)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputFileError(p, f"cannot read as .npz ({exc})") from exc
    n = maps.shape[0]
    if (
        maps.ndim != 3
        or goals.shape != (n, 1, *maps.shape[1:])
        or pol.shape[:2] != (n, 8)
        or dists.shape != goals.shape
    ):
        raise InputFileError(p, f"unexpected array shapes in split {split!r}")
    goals2 = goals[:, 0].astype(np.float32)
    if not np.all(goals2.reshape(n, -1).sum(-1) == 1):
        raise InputFileError(p, f"goal maps of split {split!r} are not one-hot")
    policies = pol[:, :, 0].argmax(1).astype(np.int8)
    d = dists[:, 0].astype(np.float32)
    return MPSplit(maps.astype(np.float32), goals2, policies, d, float(d.min()), _map_type(p))


def read_results_json(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """A benchmark results file, or None when it does not exist."""
    p = Path(path)
    if not p.exists():
        return None
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise InputFileError(p, f"not a readable results JSON file ({exc})") from exc
    if not isinstance(data, dict) or "map_types" not in data:
        raise InputFileError(p, "not a Trailblazer MP results file (no 'map_types')")
    return data


def write_results_json(path: str | os.PathLike[str], data: dict[str, Any]) -> None:
    """Write a results file atomically (replacing the previous version)."""
    with atomic_path(path, overwrite=True) as tmp:
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
