"""The feature stack: every layer of a site on one georeferenced grid.

This module orchestrates the readers of :mod:`trailblazer.io` and the array
functions of :mod:`trailblazer.features`; it holds no cell arithmetic of its own
beyond combining layers.

Bands, in this order (``FEATURE_BANDS``):

============ =====================================================================
semantic     semantic code: 0 unknown, 1 traversable, 2 non-traversable,
             3 vegetation, 4 obstacle, 5 water (land cover, then linear features)
height       mean surface elevation, metres (LiDAR where present, else the DEM)
slope        degrees (from the LiDAR ground surface, else from the DEM surface)
intensity    mean LiDAR intensity scaled to 0–1 by the sensor's range; NaN without LiDAR
landcover    semantic codes before linear features (OSM areas, or the segmenter)
roads        0/1 mask of OSM roads
tracks       0/1 mask of OSM tracks
paths        0/1 mask of OSM paths
waterways    0/1 mask of OSM waterways
buildings    0/1 mask of OSM buildings
density      LiDAR points per m² (0 without LiDAR)
valid        1 where height and slope are known
============ =====================================================================

With an image (``FeatureInputs.image``) the reflectance bands follow:
``red, green, blue`` and ``nir`` when the image has a fourth band
(:data:`~trailblazer.features.reflectance.IMAGERY_BANDS`), area-averaged onto the
grid and scaled to 0–1 by the fixed rule of the image's data type
(:mod:`trailblazer.features.reflectance`: uint8 / 255, uint16 / 65535, float as
reflectance). A stack without an image has exactly the twelve bands above.

Without DEM or LiDAR (imagery or OSM alone) height, slope and intensity are NaN:
nothing is invented for them, and the tag ``not_measured`` lists them
(:data:`~trailblazer.features.normalize.NOT_MEASURED_TAG`), so a model that reads
them is refused and one that does not runs.

The stack is float32 with NaN as nodata, so it round-trips through GeoTIFF
without loss. Tags record each source's vertical datum and surface kind, the
semantic source and the grid; combining sources with different vertical datums
logs a warning, and so does mixing bare-earth terrain (a DTM, LiDAR ground
points) with surface models (a DSM, SRTM, LiDAR without a ground class).

:func:`site_grid` refuses, before any work, a grid whose stack would not fit
in the memory available (:class:`~trailblazer.errors.ResourceError`).

Block by block
--------------
:func:`write_feature_stack` writes the stack to a GeoTIFF, on the whole grid
(:func:`build_feature_stack`) or, with a block size or when the whole grid would not
fit in memory, block by block into a tiled Cloud-Optimised GeoTIFF
(:func:`~trailblazer.io.geotiff.write_blocks`, atomic), serially or on Dask workers
(:mod:`trailblazer.blocks`). A block computes every band on its window; its DEM read
covers a halo (:data:`STACK_HALO` for the slope stencil, plus the DEMs' resampling
reach, :func:`~trailblazer.io.dem.dem_reach_cells`), and what is not local is decided
once for the whole grid: the tags, the OSM features near the grid, its sea and the
ways' buffers (:func:`~trailblazer.features.semantic_grid.prepare_osm`, once per
process). DEMs and images are reprojected with an exact coordinate transformation
(:data:`WARP_TOLERANCE`) on both paths, so the blocks give the whole grid's cells:
measured bitwise for every band on the demo and North Bayreuth sites at 10–45 m,
within one float32 ulp of height (and the slope those ulps make, < 5e-4°) at 2 m, and
within one ulp of reflectance for imagery. Block by block reads ``--dem`` onto cells
finer than its pixels, ``--osm``, an ``--image``, its ``--segmenter`` and ``--lidar``;
DEMs as fine as the cells or finer are built on the whole grid (:func:`windowed_problem`).
Imagery, on both paths, is read natively from the coarsest of the file's overviews that
keeps two pixels a cell (:func:`~trailblazer.io.imagery.overview_for`; a JPEG's are its
reduced-resolution decodings), each cell the average of the pixels under it; the whole
grid reads it in strips of cells, so memory stays bounded by the grid.

A segmenter by blocks: each block scores the whole grid's sliding windows that meet the
image pixels under its cells, in the whole grid's batches and order
(:class:`~trailblazer.segmentation.inference.SegmentationPlan`), so its land cover is the
whole grid's bit for bit; a window meeting several blocks is scored once for each.

LiDAR by blocks: what a block cannot see is taken once per process from one pass over
all the points (:func:`~trailblazer.features.lidar.survey_lidar`: the intensity range,
whether the grid has ground points, the data footprint as a bit a cell, the tags); each
block then reads the points of the tiles meeting it and a halo, grown until its filled
ground cells are certified (:func:`~trailblazer.features.lidar.grid_lidar_window`).
Bitwise the whole grid's bands on the BCTS tiles, with and without a DEM, serially and on
Dask workers. Every block decodes the tiles it meets, so LAZ is decoded several times.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import shutil
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pyproj import CRS

from trailblazer.blocks import Engine, Progress, block_windows, run_blocks
from trailblazer.errors import CRSError, InputError, InputFileError, NoOverlapError, ResourceError
from trailblazer.features.lidar import (
    LIDAR_HALO,
    LidarSurvey,
    grid_lidar,
    grid_lidar_window,
    intensity_bounds,
    survey_lidar,
)
from trailblazer.features.normalize import NOT_MEASURED_TAG
from trailblazer.features.reflectance import IMAGERY_BANDS, reflectance_rule, to_reflectance
from trailblazer.features.semantic_grid import (
    OsmBurn,
    burn_osm,
    compose_semantic,
    prepare_osm,
    rasterize_osm,
)
from trailblazer.features.terrain import slope_degrees
from trailblazer.grid import (
    MAX_SCALE_ERROR,
    Bounds,
    GridSpec,
    Window,
    parse_crs,
    row_strips,
    scale_error,
    transform_bounds,
    transform_points,
    utm_crs_for_lonlat,
)
from trailblazer.io.dem import (
    SURFACE_KINDS,
    dem_reach_cells,
    dem_tags_on_grid,
    dem_upsampling,
    read_dem,
    read_dems_on_grid,
)
from trailblazer.io.geotiff import write_blocks, write_raster
from trailblazer.io.imagery import ImageInfo, image_info, overview_for, read_image
from trailblazer.io.lidar import PointChunk, iter_lidar_points, lidar_info
from trailblazer.io.osm import osm_bounds, read_osm
from trailblazer.io.osm_classes import OsmClassTable, load_class_table
from trailblazer.raster import Raster
from trailblazer.resources import available_memory_bytes, check_memory, format_bytes
from trailblazer.segmentation.files import load_segmenter
from trailblazer.segmentation.inference import SegmentationPlan

__all__ = [
    "DEFAULT_BLOCK",
    "FEATURE_BANDS",
    "LINEAR_BANDS",
    "STACK_HALO",
    "FeatureInputs",
    "StackOutput",
    "build_feature_stack",
    "site_grid",
    "stack_fits_memory",
    "windowed_problem",
    "write_feature_stack",
]

log = logging.getLogger(__name__)

#: OSM linear-feature bands, in the order they are composed onto the land cover.
LINEAR_BANDS: tuple[str, ...] = ("roads", "tracks", "paths", "waterways", "buildings")
FEATURE_BANDS: tuple[str, ...] = (
    "semantic",
    "height",
    "slope",
    "intensity",
    "landcover",
    *LINEAR_BANDS,
    "density",
    "valid",
)

_WGS84 = "EPSG:4326"

#: Peak bytes per grid cell while the stack is built: the float32 bands of the stack
#: and their working copies (elevation and OSM layers, the stacked array and its
#: float32 copy, LiDAR accumulators, slope in float64). tracemalloc measured 145
#: (SRTM + OSM, 2.3 M cells) and 184 (four LiDAR tiles + a DEM, 4.3 M cells).
_PEAK_BYTES_PER_CELL = 200
#: Extra peak bytes per cell and imagery band: the warped float32 band, its reflectance
#: copy and its float32 copy in the stacked array.
_IMAGE_BYTES_PER_CELL_BAND = 12
#: Peak bytes per cell of the whole grid while a process surveys the LiDAR for blocks
#: (:func:`~trailblazer.features.lidar.survey_lidar`: a byte a cell of points, and
#: :func:`scipy.ndimage.binary_fill_holes`'s working copies of it).
_SURVEY_BYTES_PER_CELL = 5
#: Bytes a process holds to segment blocks beside the pixels: torch, the model and a batch
#: (peak RSS 790 MB measured with SegFormer mit-b0 scoring two windows of 512²).
_SEGMENTER_BYTES = 800 * 2**20
#: Bytes per image pixel a block segments: its bands in the file's dtype and as float32,
#: its blended scores (5 float32) and their arg-max.
_SEGMENTED_BYTES_PER_PIXEL = 48
#: Image pixels read at a time for the whole grid's reflectance bands (a strip of cells).
_IMAGE_STRIP_PIXELS = 1 << 24
#: Bytes of one chunk of LiDAR points as a block reads it (10^6 points).
_POINT_CHUNK_BYTES = 64 * 2**20
#: Share of the available memory a stack may plan to use.
_MEMORY_SHARE = 0.8
#: Error of the DEM and imagery reprojections' coordinate transformation, source cells:
#: 0 is exact, so a cell's value does not depend on the grid's extent and a stack built
#: block by block (:func:`write_feature_stack`) equals the whole grid's. GDAL's
#: approximate default (0.125) moved heights by up to 0.61 m on the demo site at 10 m.
WARP_TOLERANCE = 0.0

PathLike = str | os.PathLike[str]


@dataclass
class FeatureInputs:
    """The input files of a site.

    Parameters
    ----------
    lidar : sequence of path
        LAS/LAZ tiles (any number; adjoining tiles merge seamlessly).
    lidar_crs : CRS-like, optional
        CRS of LiDAR files whose header has none.
    dem : sequence of path
        DEMs (GeoTIFF, SRTM ``.hgt``/``.hgt.zip``); fill height and slope where
        there is no LiDAR.
    image : path, optional
        Georeferenced RGB(+NIR) image: its reflectance bands are added to the stack
        (and it is segmented into the land cover with ``segmenter``).
    osm : path, optional
        OpenStreetMap extract (``.osm``, ``.osm.gz``, ``.osm.bz2``, ``.osm.pbf``).
    osm_classes : path, optional
        TOML table overriding the packaged OSM → class table.
    segmenter : path, optional
        SegFormer model directory; its classes become the land cover.
    intensity_range : (float, float), optional
        Raw LiDAR intensity range mapped to 0–1 (default: the survey's observed range).
    """

    lidar: Sequence[PathLike] = ()
    lidar_crs: Any = None
    dem: Sequence[PathLike] = ()
    image: PathLike | None = None
    osm: PathLike | None = None
    osm_classes: PathLike | None = None
    segmenter: PathLike | None = None
    intensity_range: tuple[float, float] | None = None
    extra_tags: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # one path given alone is one file (a str is a sequence: it became its characters)
        self.lidar = [Path(p) for p in _paths(self.lidar)]
        self.dem = [Path(p) for p in _paths(self.dem)]
        if not (self.lidar or self.dem or self.osm or self.image):
            raise InputError("no inputs: give at least one of --lidar, --dem, --osm, --image")
        if self.segmenter is not None and self.image is None:
            raise InputError("a segmenter needs an image (--image)")
        if self.intensity_range is not None:
            intensity_bounds(self.intensity_range, 0.0)  # before any file is read


def _paths(value: Any) -> list[Any]:
    """``value`` as a list of paths: one path (str or path-like) is a list of one."""
    return [value] if isinstance(value, str | os.PathLike) else list(value)


def _source_boxes(inputs: FeatureInputs) -> tuple[list[tuple[Bounds, Any, str]], bool]:
    """Each extent-defining input's box in its own CRS, and whether to take their union.

    LiDAR tiles define the site as their union; otherwise the DEMs' union is
    intersected with the OSM extract's box (DEM tiles are usually larger than the
    site). Imagery defines the extent only when nothing else does.
    """
    if inputs.lidar:
        infos = [lidar_info(p, crs=inputs.lidar_crs) for p in inputs.lidar]
        names = ", ".join(str(p) for p in inputs.lidar)
        if all(i.crs == infos[0].crs for i in infos):
            return [(_union([i.bounds for i in infos]), infos[0].crs, names)], True
        lonlat = []
        for i in infos:
            try:
                lonlat.append(transform_bounds(i.bounds, i.crs, _WGS84))
            except CRSError as exc:
                raise CRSError(
                    f"{i.path}: its extent cannot be transformed to longitude/latitude from "
                    f"{i.crs.name!r} ({exc}); pass the right CRS with --lidar-crs"
                ) from exc
        return [(_union(lonlat), _WGS84, names)], True
    boxes: list[tuple[Bounds, Any, str]] = []
    if inputs.dem:
        dems = [read_dem(p).grid for p in inputs.dem]
        names = ", ".join(str(p) for p in inputs.dem)
        if all(g.crs == dems[0].crs for g in dems):
            boxes.append((_union([g.bounds for g in dems]), dems[0].crs, names))
        else:
            try:
                ll = [transform_bounds(g.bounds, g.crs, _WGS84) for g in dems]
            except CRSError as exc:
                raise CRSError(f"{names}: a DEM's CRS cannot be transformed ({exc})") from exc
            boxes.append((_union(ll), _WGS84, names))
    if inputs.osm is not None:
        boxes.append((osm_bounds(inputs.osm), _WGS84, str(inputs.osm)))
    if not boxes and inputs.image is not None:
        info = image_info(inputs.image)
        boxes.append((info.bounds, info.crs, str(inputs.image)))
    if not boxes:
        raise InputError("cannot tell the site's extent: give --bounds")
    return boxes, False


def _datum_key(name: str) -> str:
    """Datum names compared loosely ("EGM96" == "EGM96 geoid")."""
    key = name.lower().replace("geoid", "").replace("height", "")
    return "".join(ch for ch in key if ch.isalnum())


def _union(boxes: Sequence[Bounds]) -> Bounds:
    return (
        min(b[0] for b in boxes),
        min(b[1] for b in boxes),
        max(b[2] for b in boxes),
        max(b[3] for b in boxes),
    )


def _intersection(a: Bounds, b: Bounds) -> Bounds | None:
    out = (max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3]))
    return out if out[2] > out[0] and out[3] > out[1] else None


def site_grid(
    inputs: FeatureInputs,
    resolution: float,
    crs: Any = "auto",
    bounds: Bounds | None = None,
    bounds_crs: Any = None,
    *,
    check_memory: bool = True,
) -> GridSpec:
    """The grid of a site: ``bounds`` (default: the inputs' extent) at ``resolution`` metres.

    ``crs="auto"`` picks the WGS 84 UTM zone of the extent's centre. Without
    ``bounds``, the grid covers the LiDAR tiles' union, or else the largest
    grid-aligned rectangle inside every DEM/OSM extent (so no edge is left
    without data by the rotation between the sources' CRSs and the grid's).
    ``check_memory=False`` leaves the memory check to the caller (a stack built
    block by block, :func:`write_feature_stack`, needs no room for the whole grid).

    Raises
    ------
    InputError
        If the resolution is not a positive number, or ``bounds`` lack a CRS.
    CRSError
        If ``crs`` is unknown or geographic (its unit is degrees, not metres).
    NoOverlapError
        If the inputs' extents do not overlap.
    ResourceError
        If the stack of the grid would not fit in the memory available (and
        ``check_memory``).
    """
    if not (isinstance(resolution, (int, float)) and math.isfinite(resolution) and resolution > 0):
        raise InputError(f"--resolution must be a positive number of metres, got {resolution!r}")
    if bounds is not None:
        if bounds_crs is None:
            if _is_auto(crs):
                raise InputError("--bounds with --crs auto needs --bounds-crs")
            bounds_crs = crs
        bcrs = parse_crs(bounds_crs, what="--bounds-crs")
        if not _is_auto(crs):
            _require_projected(parse_crs(crs, what="--crs"), resolution, bounds, bcrs)
        grid = GridSpec.from_bounds(bounds, resolution, crs, bounds_crs=bcrs)
    else:
        grid = _grid_of_inputs(inputs, resolution, crs)
    if check_memory:
        _check_memory(grid, _image_bands(inputs))
    return grid


def _image_bands(inputs: FeatureInputs) -> int:
    """The most imagery bands the stack of ``inputs`` can have (for memory estimates)."""
    return len(IMAGERY_BANDS) if inputs.image is not None else 0


def _is_auto(crs: Any) -> bool:
    """Whether ``crs`` is the ``"auto"`` choice (the UTM zone of the site)."""
    return isinstance(crs, str) and crs.lower() == "auto"


def _grid_of_inputs(inputs: FeatureInputs, resolution: float, crs: Any) -> GridSpec:
    """The grid over the inputs' extent (see :func:`site_grid`)."""
    boxes, union = _source_boxes(inputs)
    lonlat = []
    for b, c, name in boxes:
        try:
            lonlat.append(transform_bounds(b, c, _WGS84))
        except CRSError as exc:
            raise CRSError(
                f"{name}: its CRS cannot be transformed to longitude/latitude ({exc})"
            ) from exc
    ext = _union(lonlat)
    if _is_auto(crs):
        gcrs = utm_crs_for_lonlat((ext[0] + ext[2]) / 2, (ext[1] + ext[3]) / 2)
    else:
        gcrs = parse_crs(crs, what="--crs")
        _require_projected(gcrs, resolution, ext, parse_crs(_WGS84))
    if union:
        b, c, _ = boxes[0]
        return GridSpec.from_bounds(b, resolution, gcrs, bounds_crs=c)
    inner: Bounds | None = None
    for b, c, name in boxes:
        try:
            box = transform_bounds(b, c, gcrs, inner=True)
        except CRSError:  # far from the others' zone: no box of it survives the projection
            raise NoOverlapError(
                f"{name}: the inputs lie too far apart to share a grid (together they span "
                f"longitude {ext[0]:.4f} to {ext[2]:.4f}, latitude {ext[1]:.4f} to "
                f"{ext[3]:.4f}; the grid's CRS would be {gcrs.name}); give inputs that cover "
                "the same area"
            ) from None
        inner = box if inner is None else _intersection(inner, box)
        if inner is None:
            raise NoOverlapError(f"{name}: does not overlap the other inputs")
    assert inner is not None
    # Only whole cells inside every source, on multiples of the resolution.
    return GridSpec.from_bounds(inner, resolution, gcrs, align="inward")


def _require_projected(gcrs: CRS, resolution: float, area: Bounds, area_crs: CRS) -> None:
    """Refuse a grid CRS whose metres are not the ground's: a geographic one (``--resolution``
    is in metres, its unit is degrees), or one more than
    :data:`~trailblazer.grid.MAX_SCALE_ERROR` off true scale at the site (Web Mercator is
    1 / cos(latitude): slopes, lengths and costs would be wrong).

    ``area`` (in ``area_crs``) gives the site's centre, and the UTM zone to suggest.

    Raises
    ------
    CRSError
        If ``gcrs`` is geographic or not true to scale at the site.
    """
    try:
        lon, lat = transform_points(
            [(area[0] + area[2]) / 2], [(area[1] + area[3]) / 2], area_crs, _WGS84
        )
        centre: tuple[float, float] | None = (float(lon[0]), float(lat[0]))
        utm = utm_crs_for_lonlat(float(lon[0]), float(lat[0]))
        hint = f" (here EPSG:{utm.to_epsg()}, {utm.name})"
    except (CRSError, InputError, ValueError):
        centre, hint = None, ""
    if gcrs.is_geographic:
        raise CRSError(
            f"--crs {_crs_label(gcrs)} is a geographic CRS: its unit is degrees, not metres, "
            f"so cells of {resolution:g} m cannot be laid on it; pass a projected CRS in "
            f"metres, such as the site's UTM zone{hint}, or leave --crs auto"
        )
    off = 0.0 if centre is None else scale_error(gcrs, centre[0], centre[1])
    if off > MAX_SCALE_ERROR:
        raise CRSError(
            f"--crs {_crs_label(gcrs)} is {100 * off:.1f} % off true scale at this site: a cell "
            f"of {resolution:g} m in it is not {resolution:g} m on the ground, so slopes, "
            "lengths and costs would be wrong; pass a CRS true to scale here, such as the "
            f"site's UTM zone{hint}, or leave --crs auto"
        )


def _crs_label(crs: CRS) -> str:
    """``EPSG:N (name)``, or the quoted name of a CRS without a code, for messages."""
    code = crs.to_epsg()
    return f"EPSG:{code} ({crs.name})" if code is not None else repr(crs.name)


def _check_memory(grid: GridSpec, image_bands: int = 0) -> None:
    """Refuse a grid whose stack (with up to ``image_bands`` imagery bands) would not fit.

    Raises
    ------
    ResourceError
        Naming the grid's size, the bytes needed and available, and what to change.
    """
    rows, cols = grid.shape
    cells = rows * cols
    peak = _stack_peak_bytes(grid, image_bands)
    avail = available_memory_bytes()
    if avail is None or peak <= avail * _MEMORY_SHARE:
        return
    nbands = len(FEATURE_BANDS) + image_bands
    stack = cells * nbands * np.dtype(np.float32).itemsize
    res = grid.cell_size_m[0]
    fits = _round_up(res * math.sqrt(peak / (avail * _MEMORY_SHARE)))
    raise ResourceError(
        f"the grid of {rows:,} × {cols:,} cells at {res:g} m is too large: its "
        f"{nbands} float32 stack bands need {format_bytes(stack)} (about "
        f"{format_bytes(peak)} while they are built), but {format_bytes(avail)} of memory is "
        f"available; use a coarser --resolution (about {fits:g} m fits) or a smaller area "
        f"(--bounds)"
    )


def _stack_peak_bytes(grid: GridSpec, image_bands: int = 0) -> int:
    """Peak bytes of building the whole stack of ``grid`` in memory (measured rates)."""
    rows, cols = grid.shape
    return rows * cols * (_PEAK_BYTES_PER_CELL + image_bands * _IMAGE_BYTES_PER_CELL_BAND)


def stack_fits_memory(grid: GridSpec, image_bands: int = 0) -> bool:
    """Whether the whole stack of ``grid`` can be built in the memory available.

    Parameters
    ----------
    grid : GridSpec
        Shape ``(rows, cols)``.
    image_bands : int
        Imagery bands the stack gets (0 to 4).
    """
    avail = available_memory_bytes()
    return avail is None or _stack_peak_bytes(grid, image_bands) <= avail * _MEMORY_SHARE


def _round_up(x: float) -> float:
    """``x`` rounded up to two significant digits (2.61 -> 2.7), for suggested resolutions."""
    step = 10.0 ** (math.floor(math.log10(x)) - 1)
    return float(f"{math.ceil(x / step - 1e-9) * step:.12g}")


@dataclass
class _Elevation:
    """The elevation layers of the stack, float32, shape (rows, cols).

    Attributes
    ----------
    height, slope, intensity : ndarray of float32
        Metres, degrees and 0–1; NaN where unknown.
    density : ndarray of float32
        LiDAR points per m², 0 without LiDAR.
    datums : dict of str to str
        Vertical datum of each source (``"lidar"``, ``"dem"``).
    surfaces : dict of str to (list of str, str)
        Surface kinds of each source (``"DTM"``, ``"DSM"``, ``"unknown"``) and its
        files with their kinds, in words.
    """

    height: np.ndarray
    slope: np.ndarray
    intensity: np.ndarray
    density: np.ndarray
    datums: dict[str, str] = field(default_factory=dict)
    surfaces: dict[str, tuple[list[str], str]] = field(default_factory=dict)

    @classmethod
    def empty(cls, shape: tuple[int, int]) -> _Elevation:
        """No data yet: NaN layers, zero density."""
        return cls(
            np.full(shape, np.nan, np.float32),
            np.full(shape, np.nan, np.float32),
            np.full(shape, np.nan, np.float32),
            np.zeros(shape, np.float32),
        )


def _add_lidar(
    elev: _Elevation,
    inputs: FeatureInputs,
    grid: GridSpec,
    tags: dict[str, str],
    progress: Callable[[str, int], None] | None,
) -> None:
    """Grid the LiDAR tiles into ``elev`` (in place) and record their tags in ``tags``.

    Raises
    ------
    NoOverlapError
        If no LiDAR point falls on the grid.
    """

    def lidar_progress(n: int) -> None:
        if progress is not None:
            progress("lidar", n)

    chunks = iter_lidar_points(
        inputs.lidar,
        grid.crs,
        crs=inputs.lidar_crs,
        bounds=grid.bounds,
        progress=lidar_progress,
    )
    try:
        lid = grid_lidar(chunks, grid, intensity_range=inputs.intensity_range)
    except NoOverlapError as exc:
        raise NoOverlapError(
            f"{', '.join(map(str, inputs.lidar))}: no LiDAR point falls on "
            f"the requested area {grid.bounds} ({exc})"
        ) from exc
    elev.height[:] = lid.band("height")
    elev.slope[:] = lid.band("slope")
    elev.intensity[:] = lid.band("intensity")
    elev.density[:] = np.nan_to_num(lid.band("density"), nan=0.0)
    _record_lidar_source(elev.datums, elev.surfaces, lid.tags, inputs.lidar, tags)


def _record_lidar_source(
    datums: dict[str, str],
    surfaces: dict[str, tuple[list[str], str]],
    lidar_tags: Mapping[str, str],
    lidar: Sequence[PathLike],
    tags: dict[str, str],
) -> None:
    """The LiDAR's datum and surface kind (into ``datums``, ``surfaces``) and its tags
    (``lidar_*``, into ``tags``), from the tags of
    :func:`~trailblazer.features.lidar.grid_lidar`."""
    datums["lidar"] = lidar_tags.get("vertical_datum", "unknown")
    ground = lidar_tags.get("ground_source") == "class 2"
    kind, why = (
        ("DTM", "ground points, class 2") if ground else ("DSM", "all returns, no ground class")
    )
    names = ", ".join(Path(p).name for p in lidar)
    surfaces["lidar"] = ([kind], f"{names}: LiDAR slope from a {SURFACE_KINDS[kind]} ({why})")
    tags.update({f"lidar_{k}": v for k, v in lidar_tags.items()})


def _add_dem(elev: _Elevation, inputs: FeatureInputs, grid: GridSpec) -> None:
    """Fill the height and slope cells of ``elev`` still unknown from the DEMs (in place)."""
    dem = read_dems_on_grid(inputs.dem, grid, tolerance=WARP_TOLERANCE)
    dz = dem.band("height").astype(np.float32)
    dslope = slope_degrees(dz, grid).astype(np.float32)
    fill = ~np.isfinite(elev.height)
    elev.height[fill] = dz[fill]
    fill = ~np.isfinite(elev.slope)
    elev.slope[fill] = dslope[fill]
    elev.datums["dem"] = dem.tags.get("vertical_datum", "unknown")
    kinds = dem.tags.get("surface_kind", "unknown").split(";")
    elev.surfaces["dem"] = (kinds, dem.tags.get("surface_kinds", ""))


def _record_surfaces(surfaces: dict[str, tuple[list[str], str]], tags: dict[str, str]) -> None:
    """Tag each source's surface kind; warn once when bare earth and surface models mix.

    A DTM (or LiDAR ground points) beside a DSM (or SRTM, or LiDAR without a
    ground class) gives heights and slopes that jump where one meets the other:
    tree tops and roofs on one side, the ground on the other.
    """
    kinds = {k for ks, _ in surfaces.values() for k in ks}
    if {"DTM", "DSM"} <= kinds:
        log.warning(
            "mixing bare-earth terrain (DTM) with surface models (DSM: tree tops and roofs): "
            "%s. Heights and slopes jump where they meet; give sources of one kind "
            "(LiDAR ground points go with a DTM)",
            "; ".join(text for _, text in surfaces.values()),
        )
    for k, (ks, _) in surfaces.items():
        tags[f"surface_kind_{k}"] = ";".join(ks)


def _record_datums(datums: dict[str, str], tags: dict[str, str]) -> None:
    """Tag each source's vertical datum; warn when known datums differ."""
    known = {k: v for k, v in datums.items() if v and v.lower() != "unknown"}
    if len({_datum_key(v) for v in known.values()}) > 1:
        log.warning(
            "combining sources with different vertical datums: %s; heights are not "
            "corrected between them",
            ", ".join(f"{k}={v}" for k, v in known.items()),
        )
    for k, v in datums.items():
        tags[f"vertical_datum_{k}"] = v


def _osm_layers(
    osm_path: PathLike,
    osm_classes: PathLike | None,
    grid: GridSpec,
    landcover: np.ndarray,
    masks: dict[str, np.ndarray],
) -> tuple[OsmClassTable, np.ndarray | None]:
    """Burn an OSM extract into ``landcover`` and ``masks`` (float32, in place).

    Parameters
    ----------
    osm_path : path
        The OpenStreetMap extract.
    osm_classes : path or None
        TOML table overriding the packaged OSM → class table.
    grid : GridSpec
        The stack's grid, shape ``(rows, cols)``.
    landcover : ndarray of float32, shape (rows, cols)
        Gets the area codes.
    masks : dict of str to ndarray of float32, shape (rows, cols)
        Get the 0/1 masks :data:`LINEAR_BANDS`.

    Returns
    -------
    table : OsmClassTable
        The class table used.
    fords : ndarray of bool, shape (rows, cols), or None
        Ford cells (they only decide the composition: a ford stays water).

    Raises
    ------
    NoOverlapError
        If the extract has no feature on the grid.
    """
    table = load_class_table(osm_classes)
    bbox = transform_bounds(grid.bounds, grid.crs, _WGS84)
    osm = read_osm(osm_path, bbox_lonlat=bbox, area_keys=table.area_keys)
    if len(osm.features) == 0:
        raise NoOverlapError(
            f"{osm_path}: no OpenStreetMap feature on the requested area {grid.bounds}"
        )
    burned = rasterize_osm(osm, grid, table)
    landcover[:] = burned.band("landcover")
    for b in LINEAR_BANDS:
        masks[b][:] = burned.band(b)
    # Fords only decide the composition (a ford stays water); they get no band of their own.
    fords = burned.band("fords") > 0 if "fords" in burned else None
    return table, fords


def _segmented_landcover(segmenter: PathLike, image_path: PathLike, grid: GridSpec) -> np.ndarray:
    """Land cover codes on ``grid`` from a segmenter run on an image.

    Parameters
    ----------
    segmenter : path
        SegFormer model directory.
    image_path : path
        Georeferenced RGB(+NIR) image.
    grid : GridSpec
        The stack's grid, shape ``(rows, cols)``.

    Returns
    -------
    ndarray, shape (rows, cols)
        The segmenter's class codes.

    Raises
    ------
    NoOverlapError
        If the image misses the grid.
    """
    model, plan = _segmentation_plan(segmenter, image_path, grid)
    codes: np.ndarray = plan.segment(model, read_image(image_path, window=plan.crop)).data[0]
    return codes


def _segmentation_plan(
    segmenter: PathLike, image_path: PathLike, grid: GridSpec
) -> tuple[Any, SegmentationPlan]:
    """The segmenter loaded, and where its windows fall on the image for ``grid``.

    Raises
    ------
    ModelFileError
        If the segmenter cannot be loaded.
    NoOverlapError
        If the image misses the grid.
    """
    model = load_segmenter(segmenter)
    image = image_info(image_path).grid
    grid.require_overlap(image.bounds, image.crs, str(image_path))
    return model, SegmentationPlan.of(image, grid)


def _imagery_layers(
    image_path: PathLike, grid: GridSpec, tags: dict[str, str]
) -> dict[str, np.ndarray]:
    """The reflectance bands of an image on ``grid``, and tag their source and scale.

    Parameters
    ----------
    image_path : path
        Georeferenced RGB(+NIR) image.
    grid : GridSpec
        The stack's grid, shape ``(rows, cols)``.
    tags : dict of str to str
        Gets ``imagery_source``, ``imagery_bands`` and ``imagery_scale``.

    Returns
    -------
    dict of str to ndarray of float32, shape (rows, cols)
        ``red, green, blue`` (and ``nir``) in 0–1, each cell the average of the pixels
        under it, read natively from the coarsest overview with two pixels a cell
        (:func:`~trailblazer.io.imagery.overview_for`), in strips of cells; NaN where the
        image has no data (outside it, its nodata or transparent pixels).

    Raises
    ------
    InputFileError
        If the image lacks a red, green or blue band, or its data type has no fixed scale.
    NoOverlapError
        If the image misses the grid.
    """
    names, info = _imagery_plan(image_path, tags)
    dtype = info.dtype
    level, px_per_cell = overview_for(info, grid, image_path)
    bands = np.full((len(names), *grid.shape), np.nan, np.float32)
    max_cells = max(1, int(_IMAGE_STRIP_PIXELS / max(px_per_cell, 1.0) ** 2))
    for rows in row_strips(grid.shape, max_cells):
        strip = Window(rows.start, 0, rows.stop - rows.start, grid.shape[1])
        bands[:, rows] = _window_reflectance(image_path, grid, strip, names, dtype, level)
    return {b: bands[i] for i, b in enumerate(names)}


def _window_reflectance(
    image_path: PathLike,
    grid: GridSpec,
    window: Window,
    names: Sequence[str],
    dtype: str,
    level: int | None,
) -> np.ndarray:
    """The reflectance bands of ``window``'s cells, read natively from overview ``level``.

    Each cell averages the pixels under it, whatever the window (the exact coordinate
    transformation, :data:`WARP_TOLERANCE`), so strips of the whole grid and blocks agree.

    Returns
    -------
    ndarray of float32, shape (len(names), window.height, window.width)
        0–1; NaN without data (beside the image too).
    """
    sub = grid.subgrid(window)
    try:
        image = read_image(
            image_path,
            grid=sub,
            bands=names,
            resampling="average",
            tolerance=WARP_TOLERANCE,
            decimate=False,
            overview=level,
        )
    except NoOverlapError:  # a part beside the image: no data
        return np.full((len(names), *sub.shape), np.nan, np.float32)
    return to_reflectance(image.data, dtype, source=image_path)


def _imagery_plan(image_path: PathLike, tags: dict[str, str]) -> tuple[list[str], ImageInfo]:
    """The reflectance bands an image gives and what it is; tags their source and scale.

    Raises
    ------
    InputFileError
        If the image lacks a red, green or blue band, or its data type has no fixed scale.
    """
    info = image_info(image_path)
    rule = reflectance_rule(info.dtype, image_path)  # refuse a data type before reading
    names = [b for b in IMAGERY_BANDS if b in info.band_names]
    if not {"red", "green", "blue"} <= set(names):
        raise InputFileError(
            image_path,
            f"needs red, green and blue bands for the stack's reflectance bands, but its "
            f"bands are {', '.join(info.band_names)}; give an RGB or RGB + NIR image",
        )
    tags.update(
        imagery_source=Path(image_path).name,
        imagery_bands=",".join(names),
        imagery_scale=f"{info.dtype}: {rule}, area-averaged",
    )
    return names, info


def _semantic_layers(
    inputs: FeatureInputs, grid: GridSpec, tags: dict[str, str]
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The semantic, land cover and linear-mask layers, and tag ``semantic_source``.

    Returns
    -------
    semantic : ndarray of uint8, shape (rows, cols)
        Land cover with the OSM linear features composed onto it.
    landcover : ndarray of float32, shape (rows, cols)
        Semantic codes before linear features (OSM areas, or the segmenter).
    masks : dict of str to ndarray of float32, shape (rows, cols)
        0/1 masks :data:`LINEAR_BANDS`.
    """
    shape = grid.shape
    landcover = np.zeros(shape, np.float32)
    masks = {b: np.zeros(shape, np.float32) for b in LINEAR_BANDS}
    semantic_source = "none"
    table = None
    fords: np.ndarray | None = None
    if inputs.osm is not None:
        table, fords = _osm_layers(inputs.osm, inputs.osm_classes, grid, landcover, masks)
        semantic_source = "osm"
    if inputs.segmenter is not None and inputs.image is not None:
        landcover[:] = _segmented_landcover(inputs.segmenter, inputs.image, grid)
        semantic_source = "segmenter" + ("+osm" if inputs.osm is not None else "")
    log.info("semantic layer from: %s", semantic_source)
    tags["semantic_source"] = semantic_source

    return _compose(landcover, masks, fords, table), landcover, masks


def _compose(
    landcover: np.ndarray,
    masks: dict[str, np.ndarray],
    fords: np.ndarray | None,
    table: OsmClassTable | None,
) -> np.ndarray:
    """The semantic layer (uint8, shape (rows, cols)): the linear masks over the land cover.

    Parameters
    ----------
    landcover : ndarray of float32, shape (rows, cols)
        Semantic codes.
    masks : dict of str to ndarray of float32, shape (rows, cols)
        0/1 masks :data:`LINEAR_BANDS`.
    fords : ndarray of bool, shape (rows, cols), or None
    table : OsmClassTable or None
        The OSM class table; None (no OSM): the land cover alone.
    """
    if table is None:
        return landcover.astype(np.uint8)
    linear = {b: masks[b] > 0 for b in LINEAR_BANDS}
    if fords is not None:
        linear["fords"] = fords
    return compose_semantic(landcover.astype(np.uint8), linear, table)


def _no_valid_cells(
    inputs: FeatureInputs, grid: GridSpec, elev: _Elevation, tags: dict[str, str]
) -> InputError:
    """The error for a grid on which no cell has both a height and a slope.

    Slope needs a neighbouring cell with a height: LiDAR points too sparse for
    the resolution leave every cell with points alone among empty ones.
    """
    rows, cols = grid.shape
    res = grid.cell_size_m[0]
    on_grid = int(tags.get("lidar_point_count", "0"))
    cells = int(np.count_nonzero(elev.density))
    if inputs.lidar and on_grid > 0:
        area = rows * cols * grid.cell_area_m2
        spacing = math.sqrt(area / on_grid)
        coarser = _round_up(max(2.0 * spacing, 2.0 * res))
        files = ", ".join(str(p) for p in inputs.lidar)
        # cells of ``coarser`` would leave fewer than 2 across the area, so none would have
        # a neighbour: no resolution helps (the advice doubled at every try: 750 m, 1,500 m ...)
        small = coarser * 2 > min(rows, cols) * res
        todo = (
            f"the area ({cols * res:,.0f} × {rows * res:,.0f} m) is too small for cells that "
            "coarse: use denser LiDAR over it, or a --dem for the terrain"
            if small
            else f"use a coarser --resolution, about {coarser:g} m"
        )
        return InputError(
            f"{files}: the LiDAR points are too sparse for --resolution {res:g}: "
            f"{on_grid:,} points fell in {cells:,} of the {rows:,} × {cols:,} cells, none "
            f"beside another cell with points, so no slope can be computed (the points are "
            f"about {spacing:.3g} m apart); {todo}"
        )
    if np.isfinite(elev.height).any():
        return InputError(
            f"the {rows} × {cols} grid at {res:g} m has heights but no cell with a "
            f"neighbouring height, so no slope can be computed; use a finer --resolution "
            f"or a larger area"
        )
    return NoOverlapError(f"no elevation data on the requested area {grid.bounds}")


def build_feature_stack(
    inputs: FeatureInputs,
    grid: GridSpec,
    *,
    progress: Callable[[str, int], None] | None = None,
) -> Raster:
    """Read every input onto ``grid`` and assemble the feature stack.

    Parameters
    ----------
    inputs : FeatureInputs
    grid : GridSpec
        A projected grid (metres), e.g. from :func:`site_grid`.
    progress : callable, optional
        ``progress(stage, n)``: called with the stage name and a count of
        LiDAR points read (for progress bars in the CLI).

    Returns
    -------
    Raster
        ``FEATURE_BANDS`` (then the imagery bands, with an image) as float32, nodata NaN.

    Raises
    ------
    NoOverlapError
        If an input misses the grid.
    InputFileError
        For unreadable or invalid inputs (the message names the file).
    """
    if grid.crs.is_geographic:
        raise InputError("the feature grid must be in a projected CRS (metres); use --crs auto")
    tags: dict[str, str] = {"resolution_m": f"{grid.cell_size_m[0]:g}"}
    elev = _Elevation.empty(grid.shape)
    if inputs.lidar:
        _add_lidar(elev, inputs, grid, tags, progress)
    if inputs.dem:
        _add_dem(elev, inputs, grid)
    _record_datums(elev.datums, tags)
    _record_surfaces(elev.surfaces, tags)
    valid = (np.isfinite(elev.height) & np.isfinite(elev.slope)).astype(np.float32)
    if not valid.any() and (inputs.lidar or inputs.dem):
        raise _no_valid_cells(inputs, grid, elev, tags)
    if not (inputs.lidar or inputs.dem):
        tags[NOT_MEASURED_TAG] = "height,slope,intensity"
    imagery = _imagery_layers(inputs.image, grid, tags) if inputs.image is not None else {}
    semantic, landcover, masks = _semantic_layers(inputs, grid, tags)
    layers = {
        "semantic": semantic.astype(np.float32),
        "height": elev.height,
        "slope": elev.slope,
        "intensity": elev.intensity,
        "landcover": landcover,
        **masks,
        "density": elev.density,
        "valid": valid,
        **imagery,
    }
    names = (*FEATURE_BANDS, *imagery)
    data = np.stack([layers[b] for b in names]).astype(np.float32)
    tags.update(inputs.extra_tags)
    return Raster(data, grid, names, float("nan"), tags)


# ------------------------------------------------------------------ block by block
#: Halo of a block for the slope, cells: the slope stencil (central differences,
#: :func:`~trailblazer.features.terrain.slope_degrees`) reads one cell each side. The
#: heights it reads need more: the DEMs' resampling kernel reaches
#: :func:`~trailblazer.io.dem.dem_reach_cells` cells (two source pixels: 8 cells for
#: SRTM at 30 m), and every cell is transformed exactly (:data:`WARP_TOLERANCE`), so a
#: block reads its DEMs on its window grown by both. OSM burning decides each cell by
#: its centre or by the cell itself (no halo); what is not local there (the features
#: kept near the grid, the sea closed along the grid's edges, the ways' buffers) is
#: vector work done once for the whole grid
#: (:func:`~trailblazer.features.semantic_grid.prepare_osm`). No hole filling,
#: smoothing or global statistic runs on DEM + OSM inputs.
STACK_HALO = 1
#: Fewest grid cells per DEM pixel (along each axis) for blocks: GDAL's bilinear kernel
#: is fixed only when upsampling; 2 % of margin for the projection's scale changes
#: and GDAL's estimate of the scale on a region.
_MIN_DEM_UPSAMPLING = 1.02
#: Fewest cells a side of the region a block's DEMs are warped onto (see
#: :func:`_block_elevation`): GDAL's estimate of the scale errs by about a pixel over it.
_MIN_WARP_CELLS = 512
#: Side of the blocks, cells, when the whole stack does not fit in memory and no block
#: size is given.
DEFAULT_BLOCK = 1024


@dataclass(frozen=True)
class StackOutput:
    """What :func:`write_feature_stack` wrote.

    Attributes
    ----------
    path : Path
        The stack GeoTIFF.
    shape : (int, int)
        Rows and columns of its grid.
    semantic_source : str
        Where the semantic layer came from (``"osm"``, ``"none"``, ...).
    blocks : int
        Blocks it was built in; 0 when built on the whole grid at once.
    stack : Raster or None
        The stack itself when built on the whole grid; None when built block by block.
    """

    path: Path
    shape: tuple[int, int]
    semantic_source: str
    blocks: int = 0
    stack: Raster | None = None


def windowed_problem(inputs: FeatureInputs, grid: GridSpec | None = None) -> str | None:
    """Why the stack of ``inputs`` cannot be built block by block, or None when it can.

    The windowed stack reads DEMs onto a grid finer than their pixels
    (:func:`~trailblazer.io.dem.dem_upsampling` at least :data:`_MIN_DEM_UPSAMPLING`),
    OSM, LiDAR tiles, an image and a segmenter on it; DEMs as fine as the grid's cells or
    finer are read on the whole grid only. Without ``grid`` the DEMs are not checked.
    """
    if inputs.dem and grid is not None:
        scale = dem_upsampling(inputs.dem, grid)
        if scale < _MIN_DEM_UPSAMPLING:
            return (
                f"--resolution {grid.cell_size_m[0]:g} m is not finer than the DEM pixels "
                f"({scale:.3g} cells per DEM pixel): GDAL then widens its resampling kernel "
                "by a factor it computes per block, so blocks would differ from the whole "
                "grid; use cells finer than the DEM's, or a coarser DEM"
            )
    return None


def write_feature_stack(
    inputs: FeatureInputs,
    grid: GridSpec,
    path: PathLike,
    *,
    block: int | None = None,
    engine: Engine | None = None,
    overwrite: bool = False,
    progress: Callable[[str, int], None] | None = None,
    block_progress: Progress | None = None,
) -> StackOutput:
    """Build the feature stack of ``grid`` and write it to a GeoTIFF, atomically.

    Block by block (bounded memory, each block on its window plus a halo of
    :data:`STACK_HALO` cells; the file is a tiled Cloud-Optimised GeoTIFF) when
    ``block`` is given, or when the whole stack would not fit in memory
    (blocks of :data:`DEFAULT_BLOCK`); otherwise on the whole grid
    (:func:`build_feature_stack`). Both give the same cells: bitwise for every band on
    the DEM + OSM + LiDAR inputs tested. Inputs the blocks do not read
    (:func:`windowed_problem`: a DEM as fine as the cells or finer) are built on the
    whole grid, with a warning when ``block`` was given, or refused (ResourceError) when
    the whole grid does not fit.

    Parameters
    ----------
    inputs : FeatureInputs
    grid : GridSpec
        A projected grid, shape ``(rows, cols)`` (from :func:`site_grid`, whose memory
        check may be left out for a windowed stack: ``check_memory=False``).
    path : path-like
        The stack GeoTIFF; a failure leaves no partial file and an older one intact.
    block : int, optional
        Side of the blocks, cells.
    engine : Engine, optional
        Where blocks run (:class:`trailblazer.blocks.Engine`: serial, a local Dask
        cluster, a scheduler); unused on the whole grid.
    overwrite : bool
        Replace an existing file.
    progress : callable, optional
        ``progress(stage, n)`` of the whole-grid build (LiDAR points read).
    block_progress : callable, optional
        ``block_progress(done, total)`` after each block.

    Returns
    -------
    StackOutput

    Raises
    ------
    ResourceError
        If the whole stack would not fit and the inputs cannot be built by blocks, or
        the blocks themselves would not fit.
    NoOverlapError, InputFileError, InputError
        As :func:`build_feature_stack`.
    """
    problem = windowed_problem(inputs, grid)
    if block is not None and problem is not None:
        log.warning("building the stack on the whole grid, not in blocks of %d: %s", block, problem)
    auto = problem is None and not stack_fits_memory(grid, _image_bands(inputs))
    if auto and block is None and (disk := _disk_problem(grid, path)) is not None:
        raise ResourceError(disk)  # blocks would fit in memory, the file not on the disk
    if problem is not None or (block is None and not auto):
        # The whole grid: it fits, or the blocks cannot help (then the memory check says so).
        if engine is not None and not engine.serial:
            log.warning("the whole-grid stack runs in this process: Dask workers are not used")
        _check_memory(grid, _image_bands(inputs))
        stack = build_feature_stack(inputs, grid, progress=progress)
        write_raster(stack, path, overwrite=overwrite)
        source = stack.tags.get("semantic_source", "none")
        return StackOutput(Path(path), grid.shape, source, 0, stack)
    if block is None:
        block = DEFAULT_BLOCK
        log.info("the whole stack would not fit in memory: building it in blocks of %d", block)
    return _write_stack_blocks(
        inputs, grid, Path(path), block, engine or Engine(), overwrite, block_progress
    )


@dataclass(frozen=True)
class _StackJob:
    """What every block of a windowed stack needs (small and picklable: workers get it).

    Attributes
    ----------
    grid : GridSpec
        The whole grid.
    dem : tuple of str
        DEM files.
    osm, osm_classes : str or None
        The OSM extract and the class table overriding the packaged one.
    osm_stamp : tuple of int
        Modification times and sizes of the OSM files: the key of each process's
        prepared-OSM cache, so a changed file is read again.
    halo : int
        Cells a block's DEM read grows by: :data:`STACK_HALO` plus the DEMs' reach.
    image : str or None
        The image, read natively onto each block (no halo: a cell's area average reads
        the pixels under it, and the reader pads its window by source pixels).
    image_bands : tuple of str
        Its reflectance bands (:data:`~trailblazer.features.reflectance.IMAGERY_BANDS`).
    image_dtype : str
        Its data type, which picks the reflectance scale.
    image_overview : int or None
        The overview level it is read from (:func:`~trailblazer.io.imagery.overview_for`).
    lidar : tuple of str
        LAS/LAZ tiles; each block reads those meeting it (:func:`_block_lidar`).
    lidar_crs : str or None
        WKT of the CRS of tiles whose header has none.
    lidar_stamp : tuple of int
        Modification times and sizes of the tiles: the key of each process's survey.
    intensity_range : (float, float) or None
        The raw intensity mapped to 0–1 (None: the survey's largest intensity).
    segmenter : str or None
        The segmentation model directory: each block segments the image pixels its
        cells take their land cover from (:func:`_block_landcover`).
    segmenter_stamp : tuple of int
        Modification times and sizes of its files: the key of each process's model.
    """

    grid: GridSpec
    dem: tuple[str, ...]
    osm: str | None
    osm_classes: str | None
    osm_stamp: tuple[int, ...] = ()
    halo: int = STACK_HALO
    image: str | None = None
    image_bands: tuple[str, ...] = ()
    image_dtype: str = ""
    image_overview: int | None = None
    lidar: tuple[str, ...] = ()
    lidar_crs: str | None = None
    lidar_stamp: tuple[int, ...] = ()
    intensity_range: tuple[float, float] | None = None
    segmenter: str | None = None
    segmenter_stamp: tuple[int, ...] = ()

    @property
    def band_names(self) -> tuple[str, ...]:
        """The stack's bands: :data:`FEATURE_BANDS`, then the imagery bands."""
        return (*FEATURE_BANDS, *self.image_bands)

    @classmethod
    def of(cls, inputs: FeatureInputs, grid: GridSpec, tags: dict[str, str]) -> _StackJob:
        """The job of ``inputs`` on ``grid``; ``tags`` gets the imagery tags.

        Raises
        ------
        InputFileError
            If the image lacks a red, green or blue band, or its data type has no
            fixed scale.
        """
        osm = None if inputs.osm is None else str(inputs.osm)
        classes = None if inputs.osm_classes is None else str(inputs.osm_classes)
        stamp: list[int] = []
        for p in (osm, classes):
            if p is not None and Path(p).exists():
                st = Path(p).stat()
                stamp += [st.st_mtime_ns, st.st_size]
        dem = tuple(str(p) for p in inputs.dem)
        halo = STACK_HALO + (dem_reach_cells(dem, grid) if dem else 0)
        lidar = tuple(str(p) for p in inputs.lidar)
        fields: dict[str, Any] = {
            "lidar": lidar,
            "lidar_crs": None if inputs.lidar_crs is None else parse_crs(inputs.lidar_crs).to_wkt(),
            "lidar_stamp": _file_stamp(lidar),
            "intensity_range": inputs.intensity_range,
        }
        if inputs.image is None:
            return cls(grid, dem, osm, classes, tuple(stamp), halo, **fields)
        names, info = _imagery_plan(inputs.image, tags)
        image, dtype = str(inputs.image), info.dtype
        fields["image_overview"] = overview_for(info, grid, image)[0]
        if inputs.segmenter is not None:
            seg = Path(inputs.segmenter)
            files = sorted(str(f) for f in seg.iterdir()) if seg.is_dir() else [str(seg)]
            fields |= {"segmenter": str(seg), "segmenter_stamp": _file_stamp(files)}
        return cls(
            grid, dem, osm, classes, tuple(stamp), halo, image, tuple(names), dtype, **fields
        )


def _file_stamp(paths: Sequence[str]) -> tuple[int, ...]:
    """Modification times and sizes of the files that exist: a per-process cache key."""
    out: list[int] = []
    for p in paths:
        if Path(p).exists():
            st = Path(p).stat()
            out += [st.st_mtime_ns, st.st_size]
    return tuple(out)


def _lidar_reader(job: _StackJob) -> Callable[[Bounds], Iterator[PointChunk]]:
    """``read(bounds)``: the point chunks of the job's LiDAR files meeting ``bounds``."""

    def read(bounds: Bounds) -> Iterator[PointChunk]:
        return iter_lidar_points(list(job.lidar), job.grid.crs, crs=job.lidar_crs, bounds=bounds)

    return read


@functools.lru_cache(maxsize=1)
def _lidar_survey(job: _StackJob) -> LidarSurvey:
    """The LiDAR survey of the job's whole grid (:func:`~trailblazer.features.lidar.survey_lidar`),
    once per process.

    Raises
    ------
    NoOverlapError
        If no LiDAR point falls on the grid.
    """
    read = _lidar_reader(job)
    try:
        return survey_lidar(read(job.grid.bounds), job.grid, intensity_range=job.intensity_range)
    except NoOverlapError as exc:
        raise NoOverlapError(
            f"{', '.join(job.lidar)}: no LiDAR point falls on the requested area "
            f"{job.grid.bounds} ({exc})"
        ) from exc


@functools.lru_cache(maxsize=1)
def _prepared_osm(
    osm_path: str, osm_classes: str | None, stamp: tuple[int, ...], grid: GridSpec
) -> tuple[OsmClassTable, OsmBurn, int]:
    """The OSM extract read and prepared for ``grid``, once per process.

    Returns
    -------
    table : OsmClassTable
    prepared : OsmBurn
        For :func:`~trailblazer.features.semantic_grid.burn_osm` on any block.
    n_features : int
        Features read on the grid's box (0: the extract misses the grid).
    """
    table = load_class_table(osm_classes)
    bbox = transform_bounds(grid.bounds, grid.crs, _WGS84)
    osm = read_osm(osm_path, bbox_lonlat=bbox, area_keys=table.area_keys)
    return table, prepare_osm(osm, grid, table), len(osm.features)


def _block_lidar(job: _StackJob, window: Window) -> dict[str, np.ndarray]:
    """The LiDAR layers of ``window``'s cells (float32): height, slope, intensity, density.

    :func:`~trailblazer.features.lidar.grid_lidar_window` reads the points of the tiles
    meeting the window and a halo (every block decodes the tiles it meets), with the
    process's survey of the whole grid (:func:`_lidar_survey`).
    """
    lid = grid_lidar_window(_lidar_reader(job), _lidar_survey(job), window)
    return {
        "height": lid.band("height"),
        "slope": lid.band("slope"),
        "intensity": lid.band("intensity"),
        "density": np.nan_to_num(lid.band("density"), nan=0.0),
    }


def _block_terrain(job: _StackJob, window: Window) -> dict[str, np.ndarray]:
    """Height, slope, intensity and density of ``window``'s cells (float32): the LiDAR's,
    the DEMs' height and slope where the LiDAR has none (as on the whole grid)."""
    shape = (window.height, window.width)
    if job.lidar:
        layers = _block_lidar(job, window)
    else:
        nan = np.full(shape, np.nan, np.float32)
        layers = {"height": nan, "slope": nan.copy(), "intensity": nan.copy()}
        layers["density"] = np.zeros(shape, np.float32)
    if job.dem:
        dz, dslope = _block_elevation(job, window)
        for name, dem in (("height", dz), ("slope", dslope)):
            fill = ~np.isfinite(layers[name])
            layers[name][fill] = dem[fill]
    return layers


def _block_elevation(job: _StackJob, window: Window) -> tuple[np.ndarray, np.ndarray]:
    """Height (m) and slope (degrees) of ``window``'s cells from the DEMs, float32, NaN
    where unknown.

    The DEMs are read on the window grown by ``job.halo`` (cut at the grid's edges,
    where the slope stencil is one-sided as on the whole grid), and to at least
    :data:`_MIN_WARP_CELLS` cells a side: GDAL sets its kernel's scale from the extent
    of the region it warps, and a narrow region (a block cut at the grid's edge) can
    make an upsampling look like a downsampling.
    """
    if not job.dem:
        nan = np.full((window.height, window.width), np.nan, np.float32)
        return nan, nan.copy()
    short = min(window.height, window.width)
    halo = window.grown(max(job.halo, math.ceil((_MIN_WARP_CELLS - short) / 2)), job.grid.shape)
    sub = job.grid.subgrid(halo)
    dem = read_dems_on_grid(job.dem, sub, tolerance=WARP_TOLERANCE, skip_missing=True)
    dz = dem.band("height").astype(np.float32)
    dslope = slope_degrees(dz, sub).astype(np.float32)
    core = window.relative_to(halo).slices
    return dz[core], dslope[core]


@functools.lru_cache(maxsize=1)
def _segmentation(job: _StackJob) -> tuple[Any, SegmentationPlan]:
    """:func:`_segmentation_plan` of the job (its errors too), once per process."""
    assert job.segmenter is not None and job.image is not None
    return _segmentation_plan(job.segmenter, job.image, job.grid)


def _block_landcover(job: _StackJob, window: Window) -> np.ndarray:
    """The segmenter's land cover of ``window``'s cells (float32): the whole grid's, bitwise.

    :meth:`~trailblazer.segmentation.inference.SegmentationPlan.block_codes` reads the
    image pixels of the whole grid's windows meeting the cells, natively.
    """
    model, plan = _segmentation(job)
    image = job.image
    assert image is not None
    codes = plan.block_codes(model, lambda pixels: read_image(image, window=pixels), window)
    return codes.astype(np.float32)


def _block_imagery(job: _StackJob, window: Window) -> dict[str, np.ndarray]:
    """The reflectance bands of ``window``'s cells (float32, 0–1, NaN without data)."""
    if job.image is None:
        return {}
    refl = _window_reflectance(
        job.image, job.grid, window, job.image_bands, job.image_dtype, job.image_overview
    )
    return {b: refl[i] for i, b in enumerate(job.image_bands)}


def _stack_block(job: _StackJob, window: Window) -> tuple[np.ndarray, int, int]:
    """Every band of the stack on ``window`` (one block of :func:`write_feature_stack`).

    Returns
    -------
    data : ndarray of float32, shape (len(job.band_names), window.height, window.width)
    valid : int
        Cells with a height and a slope.
    heights : int
        Cells with a height.
    """
    shape = (window.height, window.width)
    terrain = _block_terrain(job, window)
    height, slope = terrain["height"], terrain["slope"]
    table: OsmClassTable | None = None
    fords: np.ndarray | None = None
    if job.osm is not None:
        table, prepared, _ = _prepared_osm(job.osm, job.osm_classes, job.osm_stamp, job.grid)
        burned = burn_osm(prepared, job.grid.subgrid(window))
        landcover = burned.band("landcover").astype(np.float32)
        masks = {b: burned.band(b).astype(np.float32) for b in LINEAR_BANDS}
        fords = burned.band("fords") > 0
    else:
        landcover = np.zeros(shape, np.float32)
        masks = {b: np.zeros(shape, np.float32) for b in LINEAR_BANDS}
    if job.segmenter is not None:  # it replaces the OSM areas, as on the whole grid
        landcover = _block_landcover(job, window)
    valid = (np.isfinite(height) & np.isfinite(slope)).astype(np.float32)
    layers = {
        "semantic": _compose(landcover, masks, fords, table).astype(np.float32),
        "height": height,
        "slope": slope,
        "intensity": terrain["intensity"],
        "landcover": landcover,
        **masks,
        "density": terrain["density"],
        "valid": valid,
        **_block_imagery(job, window),
    }
    data = np.stack([layers[b] for b in job.band_names]).astype(np.float32)
    return data, int(np.count_nonzero(valid)), int(np.count_nonzero(np.isfinite(height)))


def _windowed_tags(inputs: FeatureInputs, job: _StackJob, tags: dict[str, str]) -> None:
    """The tags of the windowed stack into ``tags``, before any block: the whole grid's.

    Raises
    ------
    NoOverlapError
        If no DEM overlaps the grid, or the OSM extract has no feature on it.
    """
    grid = job.grid
    datums: dict[str, str] = {}
    surfaces: dict[str, tuple[list[str], str]] = {}
    if job.lidar:
        _record_lidar_source(datums, surfaces, _lidar_survey(job).tags, job.lidar, tags)
    if job.dem:
        dem = dem_tags_on_grid(job.dem, grid)
        datums["dem"] = dem.get("vertical_datum", "unknown")
        surfaces["dem"] = (
            dem.get("surface_kind", "unknown").split(";"),
            dem.get("surface_kinds", ""),
        )
    _record_datums(datums, tags)
    _record_surfaces(surfaces, tags)
    if not (job.lidar or job.dem):
        tags[NOT_MEASURED_TAG] = "height,slope,intensity"
    source = "none"
    if job.osm is not None:
        _, _, n_features = _prepared_osm(job.osm, job.osm_classes, job.osm_stamp, grid)
        if n_features == 0:
            raise NoOverlapError(
                f"{job.osm}: no OpenStreetMap feature on the requested area {grid.bounds}"
            )
        source = "osm"
    if job.segmenter is not None:
        _segmentation(job)  # the model loads and the image meets the grid, before any block
        source = "segmenter" + ("+osm" if job.osm is not None else "")
    log.info("semantic layer from: %s", source)
    tags["semantic_source"] = source
    tags.update(inputs.extra_tags)


def _disk_problem(grid: GridSpec, path: PathLike) -> str | None:
    """Why the stack of ``grid`` would not fit on the disk of ``path`` (None: it fits).

    The estimate is the uncompressed float32 stack, an upper bound of the compressed file
    (the staged tiles and the Cloud-Optimised copy each take about that at most).
    """
    rows, cols = grid.shape
    need = rows * cols * len(FEATURE_BANDS) * np.dtype(np.float32).itemsize
    folder = Path(path).resolve().parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:  # a folder that does not exist yet is refused by the writer
        return None
    if need <= free:
        return None
    return (
        f"the feature stack of {rows:,} × {cols:,} cells takes up to {format_bytes(need)} "
        f"uncompressed, but {folder} has {format_bytes(free)} free; use a coarser "
        f"--resolution, a smaller area (--bounds) or another output folder"
    )


def _check_block_memory(block: int, job: _StackJob, engine: Engine) -> None:
    """Refuse blocks whose work (in this process and its local workers) would not fit.

    Raises
    ------
    ResourceError
        Naming the block size and what to change.
    """
    side = block + 2 * max(job.halo, LIDAR_HALO if job.lidar else 0)
    running = 0 if engine.scheduler is not None else (engine.workers or 1)
    held = engine.max_in_flight or 2 * (engine.workers or 1)
    per_cell = _PEAK_BYTES_PER_CELL + len(job.image_bands) * _IMAGE_BYTES_PER_CELL_BAND
    need = running * side * side * per_cell
    if job.lidar:  # each process surveys the whole grid once, and holds a chunk of points
        rows, cols = job.grid.shape
        need += (running + 1) * (rows * cols * _SURVEY_BYTES_PER_CELL + _POINT_CHUNK_BYTES)
    need += held * block * block * len(job.band_names) * np.dtype(np.float32).itemsize
    if job.segmenter is not None:
        need += (running + 1) * _segmenter_bytes(block, job)
    check_memory(
        need,
        f"feature stack blocks of {block} × {block} cells ({running or 'no'} local worker(s))",
        "use a smaller --block or fewer --workers",
    )


def _segmenter_bytes(block: int, job: _StackJob) -> int:
    """What a process holds to segment a block of ``block`` cells: the model, and the pixels
    of the largest block's windows (a block on the image's edge reads fewer)."""
    _, plan = _segmentation(job)
    pixels = 0
    for window in block_windows(job.grid.shape, block):
        footprint = plan.footprint(window)
        if footprint is not None and (batches := plan.batches(footprint)):
            src = plan.source(batches)
            pixels = max(pixels, src.height * src.width)
    return _SEGMENTER_BYTES + pixels * _SEGMENTED_BYTES_PER_PIXEL


def _write_stack_blocks(
    inputs: FeatureInputs,
    grid: GridSpec,
    path: Path,
    block: int,
    engine: Engine,
    overwrite: bool,
    progress: Progress | None,
) -> StackOutput:
    """:func:`write_feature_stack` block by block (DEM, OSM, imagery and LiDAR inputs)."""
    if grid.crs.is_geographic:
        raise InputError("the feature grid must be in a projected CRS (metres); use --crs auto")
    if block < 1:
        raise InputError(f"--block must be at least 1 cell, got {block}")
    disk = _disk_problem(grid, path)
    if disk is not None:
        raise ResourceError(disk)
    tags: dict[str, str] = {"resolution_m": f"{grid.cell_size_m[0]:g}"}
    job = _StackJob.of(inputs, grid, tags)
    _check_block_memory(block, job, engine)
    _windowed_tags(inputs, job, tags)
    windows = block_windows(grid.shape, block)
    log.info("feature stack of %d × %d cells in %d blocks of %d", *grid.shape, len(windows), block)
    valid = heights = 0
    with (
        write_blocks(
            path, grid, job.band_names, nodata=float("nan"), tags=tags, overwrite=overwrite
        ) as write,
        contextlib.closing(
            run_blocks(functools.partial(_stack_block, job), windows, engine, progress=progress)
        ) as results,
    ):
        for window, (data, n_valid, n_heights) in results:
            write(window, data)
            valid += n_valid
            heights += n_heights
        if (job.dem or job.lidar) and valid == 0:
            # Raised inside the writer: the staged file is removed, ``path`` left as it was.
            raise _no_valid_blocks(grid, heights)
    return StackOutput(path, grid.shape, tags["semantic_source"], len(windows), None)


def _no_valid_blocks(grid: GridSpec, heights: int) -> InputError:
    """The error for a windowed stack on which no cell has both a height and a slope."""
    rows, cols = grid.shape
    if heights:
        return InputError(
            f"the {rows} × {cols} grid at {grid.cell_size_m[0]:g} m has heights but no cell "
            f"with a neighbouring height, so no slope can be computed; use a finer "
            f"--resolution or a larger area"
        )
    return NoOverlapError(f"no elevation data on the requested area {grid.bounds}")
