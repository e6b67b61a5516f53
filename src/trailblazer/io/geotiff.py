"""Reading and writing :class:`~trailblazer.raster.Raster` as GeoTIFF (rasterio)."""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from rasterio import shutil as rio_shutil
from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
from rasterio.io import MemoryFile

from trailblazer.errors import InputFileError
from trailblazer.grid import GridSpec, parse_crs
from trailblazer.io.atomic import atomic_path
from trailblazer.raster import Raster
from trailblazer.warp import to_rasterio_crs

__all__ = ["open_raster", "read_raster", "write_raster"]

#: Tag under which the tags of a Raster that are not plain strings are kept.
_TAG_PREFIX = "TRAILBLAZER_"


@contextlib.contextmanager
def open_raster(
    path: str | os.PathLike[str], *, gdal_name: str | None = None, kind: str = "a raster"
) -> Iterator[Any]:
    """Open a raster with rasterio; unreadable files become :class:`InputFileError`.

    Parameters
    ----------
    path : path-like
        The user's file (named in errors).
    gdal_name : str, optional
        What GDAL opens, when it differs from ``path`` (e.g. ``/vsizip/...``).
    kind : str
        What the file should be, for the message ("a raster", "an image").

    The dataset is closed on exit. rasterio's NotGeoreferencedWarning is silenced:
    callers check georeferencing themselves and raise a clear error.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            ds = rasterio.open(gdal_name if gdal_name is not None else path)
    except RasterioIOError as exc:
        raise InputFileError(path, f"cannot read as {kind} ({exc})") from exc
    with ds:
        yield ds


def write_raster(
    raster: Raster,
    path: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    compress: str = "deflate",
    cog: bool = False,
) -> Path:
    """Write a raster to a GeoTIFF atomically (temporary name, then rename).

    Band names become band descriptions; tags are stored as dataset tags.

    Parameters
    ----------
    raster : Raster
    path : path-like
        Output file.
    overwrite : bool
        Replace an existing file.
    compress : str
        GDAL compression (``"deflate"``, ``"lzw"``, ``"none"``).
    cog : bool
        Write a Cloud-Optimised GeoTIFF (GDAL's COG driver, with overviews).

    Returns
    -------
    Path
        The written file.
    """
    data = raster.data
    if data.dtype == np.bool_:
        data = data.astype(np.uint8)
    if data.dtype == np.float64:
        data = data.astype(np.float32)
    profile: dict[str, Any] = {
        "driver": "GTiff",
        "width": raster.shape[1],
        "height": raster.shape[0],
        "count": raster.count,
        "dtype": data.dtype.name,
        "crs": to_rasterio_crs(raster.grid.crs),
        "transform": raster.grid.transform,
        "nodata": raster.nodata,
        "compress": compress,
    }
    if raster.shape[0] >= 256 and raster.shape[1] >= 256:
        profile.update(tiled=True, blockxsize=256, blockysize=256)
    if np.issubdtype(data.dtype, np.floating):
        profile["predictor"] = 3 if compress != "none" else 1
    with atomic_path(path, overwrite) as tmp:
        if cog:
            # GDAL's COG driver lays out tiles and overviews; it copies from a dataset.
            mem_profile = {
                k: v
                for k, v in profile.items()
                if k not in ("tiled", "blockxsize", "blockysize", "predictor", "compress")
            }
            with MemoryFile() as mf, mf.open(**mem_profile) as mem:
                _fill(mem, raster, data)
                rio_shutil.copy(
                    mem,
                    tmp,
                    driver="COG",
                    compress=compress.upper(),
                    overview_resampling="average",
                    blocksize=256,
                )
        else:
            with rasterio.open(tmp, "w", **profile) as dst:
                _fill(dst, raster, data)
    return Path(path)


def _fill(dst: Any, raster: Raster, data: np.ndarray) -> None:
    dst.write(data)
    for i, name in enumerate(raster.band_names, start=1):
        dst.set_band_description(i, name)
    if raster.tags:
        dst.update_tags(**{_TAG_PREFIX + "TAGS": json.dumps(dict(raster.tags))})


def read_raster(
    path: str | os.PathLike[str], *, bands: list[str] | None = None, masked_to_nan: bool = False
) -> Raster:
    """Read a GeoTIFF (or any GDAL raster) as a :class:`Raster`.

    Parameters
    ----------
    path : path-like
    bands : list of str, optional
        Read only these bands (by description).
    masked_to_nan : bool
        Convert nodata cells to NaN (float32 output) and set ``nodata=nan``.

    Raises
    ------
    InputFileError
        If the file cannot be opened, has no CRS, or lacks a requested band.
    """
    with open_raster(path) as ds:
        if ds.crs is None:
            raise InputFileError(path, "raster has no CRS (georeferencing is missing)")
        names = [d if d else f"band{i + 1}" for i, d in enumerate(ds.descriptions)]
        idx = list(range(1, ds.count + 1))
        if bands is not None:
            missing = [b for b in bands if b not in names]
            if missing:
                raise InputFileError(path, f"no band(s) {missing}; bands are {names}")
            idx = [names.index(b) + 1 for b in bands]
            names = list(bands)
        try:
            data = ds.read(idx)
        except RasterioIOError as exc:
            raise InputFileError(path, f"cannot read pixels ({exc})") from exc
        grid = GridSpec(parse_crs(ds.crs, what=str(path)), ds.transform, (ds.height, ds.width))
        nodata = ds.nodata
        raw = ds.tags().get(_TAG_PREFIX + "TAGS")
        tags = json.loads(raw) if raw else {}
    if masked_to_nan and nodata is not None:
        data = data.astype(np.float32)
        if not np.isnan(nodata):
            data[data == np.float32(nodata)] = np.nan
        nodata = float("nan")
    return Raster(data, grid, tuple(names), nodata, tags)
