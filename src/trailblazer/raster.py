"""Grid-tagged arrays.

A :class:`Raster` is a ``(band, row, col)`` array on a :class:`~trailblazer.grid.GridSpec`,
with one name per band, an optional nodata value and free-form string tags
(e.g. the vertical datum of a height band). It is what ``features``,
``planning`` and ``models`` take and return; :mod:`trailblazer.io` reads and
writes it.

Examples
--------
>>> g = GridSpec.from_bounds((0, 0, 30, 20), 10, "EPSG:32632")
>>> r = Raster(np.zeros((2, 2, 3), np.float32), g, ("a", "b"))
>>> r.band("b").shape
(2, 3)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trailblazer.errors import BandError, InputError
from trailblazer.grid import GridSpec

__all__ = ["Raster", "holds_data"]


@dataclass(frozen=True, eq=False)
class Raster:
    """A ``(band, row, col)`` array on a grid.

    Parameters
    ----------
    data : ndarray, shape (bands, rows, cols)
        Cell values. A 2-D array is taken as one band.
    grid : GridSpec
        Where the cells are.
    band_names : sequence of str
        One unique name per band.
    nodata : float, optional
        Value marking missing cells (``nan`` for float bands is typical).
    tags : mapping of str to str
        Metadata stored with the raster (written as GeoTIFF tags).
    """

    data: np.ndarray
    grid: GridSpec
    band_names: tuple[str, ...]
    nodata: float | None = None
    tags: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        data = np.asarray(self.data)
        if data.ndim == 2:
            data = data[np.newaxis]
        if data.ndim != 3:
            raise InputError(f"raster data must be (band, row, col), got shape {data.shape}")
        object.__setattr__(self, "data", data)
        names = tuple(str(n) for n in self.band_names)
        if len(names) != data.shape[0]:
            raise InputError(f"{len(names)} band names for {data.shape[0]} bands")
        if len(set(names)) != len(names):
            raise InputError(f"band names are not unique: {names}")
        object.__setattr__(self, "band_names", names)
        if tuple(data.shape[1:]) != self.grid.shape:
            raise InputError(f"data shape {data.shape[1:]} does not match grid {self.grid.shape}")
        object.__setattr__(self, "tags", dict(self.tags))

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return self.grid.shape

    @property
    def count(self) -> int:
        """Number of bands."""
        return int(self.data.shape[0])

    def band(self, name: str) -> np.ndarray:
        """The 2-D array of band ``name`` (a view)."""
        try:
            out: np.ndarray = self.data[self.band_names.index(name)]
            return out
        except ValueError:
            raise BandError(f"no band {name!r}; bands are {self.band_names}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.band_names

    def valid_mask(self, name: str | None = None) -> np.ndarray:
        """True where a band (or every band) holds data, not nodata/NaN."""
        arr = self.band(name)[np.newaxis] if name is not None else self.data
        out: np.ndarray = np.asarray(holds_data(arr, self.nodata).all(axis=0))
        return out

    def select(self, names: Sequence[str]) -> Raster:
        """A raster with only the named bands, in that order."""
        idx = [self.band_names.index(n) if n in self.band_names else -1 for n in names]
        missing = [n for n, i in zip(names, idx, strict=True) if i < 0]
        if missing:
            raise BandError(f"no bands {missing}; bands are {self.band_names}")
        return Raster(self.data[idx], self.grid, tuple(names), self.nodata, self.tags)

    def with_band(self, name: str, values: np.ndarray) -> Raster:
        """A copy with band ``name`` replaced (or appended when new)."""
        values = np.asarray(values)
        if values.shape != self.shape:
            raise InputError(f"band {name!r} has shape {values.shape}, grid is {self.shape}")
        if name in self.band_names:
            data = self.data.copy()
            data[self.band_names.index(name)] = values
            return Raster(data, self.grid, self.band_names, self.nodata, self.tags)
        dtype = np.result_type(self.data.dtype, values.dtype)
        data = np.concatenate(
            [self.data.astype(dtype, copy=False), values[np.newaxis].astype(dtype)]
        )
        return Raster(data, self.grid, (*self.band_names, name), self.nodata, self.tags)

    def with_tags(self, **tags: Any) -> Raster:
        """A copy with extra tags."""
        return Raster(
            self.data,
            self.grid,
            self.band_names,
            self.nodata,
            {**self.tags, **{k: str(v) for k, v in tags.items()}},
        )

    def __repr__(self) -> str:
        return (
            f"Raster(bands={self.band_names}, dtype={self.data.dtype}, "
            f"grid={self.grid!r}, nodata={self.nodata})"
        )


def holds_data(values: np.ndarray, nodata: float | None) -> np.ndarray:
    """True where ``values`` hold data: not NaN, and not ``nodata`` in their own type.

    The one nodata rule (:meth:`Raster.valid_mask`; the Nav2 export applies it strip by
    strip).
    """
    ok = np.ones(values.shape, dtype=bool)
    if np.issubdtype(values.dtype, np.floating):
        ok &= ~np.isnan(values)
    if nodata is not None and not math.isnan(float(nodata)):
        value = _as_band_value(nodata, values.dtype)
        if value is not None:
            ok &= values != value
    return ok


def _as_band_value(nodata: float, dtype: np.dtype[Any]) -> Any:
    """``nodata`` as a value of ``dtype``, as a file of that type holds it; None when no
    value of the type is it (a float64 nodata of 0.1 never equals float32 cells of 0.1 but
    is stored as their 0.1; an integer band cannot hold -9999.5).
    """
    if np.issubdtype(dtype, np.floating):
        return dtype.type(nodata)
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        whole = float(nodata).is_integer()
        return dtype.type(int(nodata)) if whole and info.min <= nodata <= info.max else None
    return nodata
