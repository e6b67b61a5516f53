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
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pyproj import CRS

from trailblazer.errors import CRSError, InputError, InputFileError, NoOverlapError, ResourceError
from trailblazer.features.normalize import NOT_MEASURED_TAG
from trailblazer.features.reflectance import IMAGERY_BANDS, reflectance_rule, to_reflectance
from trailblazer.features.semantic_grid import compose_semantic, rasterize_osm
from trailblazer.features.terrain import slope_degrees
from trailblazer.grid import (
    Bounds,
    GridSpec,
    parse_crs,
    transform_bounds,
    transform_points,
    utm_crs_for_lonlat,
)
from trailblazer.io.dem import SURFACE_KINDS, read_dem, read_dems_on_grid
from trailblazer.io.imagery import image_info, read_image
from trailblazer.io.lidar import iter_lidar_points, lidar_info
from trailblazer.io.osm import osm_bounds, read_osm
from trailblazer.io.osm_classes import OsmClassTable, load_class_table
from trailblazer.raster import Raster
from trailblazer.resources import available_memory_bytes, format_bytes
from trailblazer.segmentation import segment_image_to_grid
from trailblazer.segmentation.files import load_segmenter

__all__ = ["FEATURE_BANDS", "LINEAR_BANDS", "FeatureInputs", "build_feature_stack", "site_grid"]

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
#: Share of the available memory a stack may plan to use.
_MEMORY_SHARE = 0.8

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
        self.lidar = [Path(p) for p in self.lidar]
        self.dem = [Path(p) for p in self.dem]
        if not (self.lidar or self.dem or self.osm or self.image):
            raise InputError("no inputs: give at least one of --lidar, --dem, --osm, --image")
        if self.segmenter is not None and self.image is None:
            raise InputError("a segmenter needs an image (--image)")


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
) -> GridSpec:
    """The grid of a site: ``bounds`` (default: the inputs' extent) at ``resolution`` metres.

    ``crs="auto"`` picks the WGS 84 UTM zone of the extent's centre. Without
    ``bounds``, the grid covers the LiDAR tiles' union, or else the largest
    grid-aligned rectangle inside every DEM/OSM extent (so no edge is left
    without data by the rotation between the sources' CRSs and the grid's).

    Raises
    ------
    InputError
        If the resolution is not a positive number, or ``bounds`` lack a CRS.
    CRSError
        If ``crs`` is unknown or geographic (its unit is degrees, not metres).
    NoOverlapError
        If the inputs' extents do not overlap.
    ResourceError
        If the stack of the grid would not fit in the memory available.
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
    _check_memory(grid, len(IMAGERY_BANDS) if inputs.image is not None else 0)
    return grid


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
        box = transform_bounds(b, c, gcrs, inner=True)
        inner = box if inner is None else _intersection(inner, box)
        if inner is None:
            raise NoOverlapError(f"{name}: does not overlap the other inputs")
    assert inner is not None
    # Only whole cells inside every source, on multiples of the resolution.
    return GridSpec.from_bounds(inner, resolution, gcrs, align="inward")


def _require_projected(gcrs: CRS, resolution: float, area: Bounds, area_crs: CRS) -> None:
    """Refuse a geographic grid CRS: ``--resolution`` is in metres, its unit is degrees.

    ``area`` (in ``area_crs``) gives the UTM zone to suggest.

    Raises
    ------
    CRSError
        If ``gcrs`` is geographic.
    """
    if not gcrs.is_geographic:
        return
    hint = ""
    try:
        lon, lat = transform_points(
            [(area[0] + area[2]) / 2], [(area[1] + area[3]) / 2], area_crs, _WGS84
        )
        utm = utm_crs_for_lonlat(float(lon[0]), float(lat[0]))
        hint = f" (here EPSG:{utm.to_epsg()}, {utm.name})"
    except (CRSError, InputError, ValueError):
        pass
    raise CRSError(
        f"--crs {_crs_label(gcrs)} is a geographic CRS: its unit is degrees, not metres, so "
        f"cells of {resolution:g} m cannot be laid on it; pass a projected CRS in metres, "
        f"such as the site's UTM zone{hint}, or leave --crs auto"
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
    peak = cells * (_PEAK_BYTES_PER_CELL + image_bands * _IMAGE_BYTES_PER_CELL_BAND)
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
    from trailblazer.features.lidar import grid_lidar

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
    elev.datums["lidar"] = lid.tags.get("vertical_datum", "unknown")
    ground = lid.tags.get("ground_source") == "class 2"
    kind, why = (
        ("DTM", "ground points, class 2") if ground else ("DSM", "all returns, no ground class")
    )
    names = ", ".join(Path(p).name for p in inputs.lidar)
    elev.surfaces["lidar"] = ([kind], f"{names}: LiDAR slope from a {SURFACE_KINDS[kind]} ({why})")
    tags.update({f"lidar_{k}": v for k, v in lid.tags.items()})


def _add_dem(elev: _Elevation, inputs: FeatureInputs, grid: GridSpec) -> None:
    """Fill the height and slope cells of ``elev`` still unknown from the DEMs (in place)."""
    dem = read_dems_on_grid(inputs.dem, grid)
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
    model = load_segmenter(segmenter)
    image = read_image(image_path)
    grid.require_overlap(image.grid.bounds, image.grid.crs, str(image_path))
    seg = segment_image_to_grid(model, image, grid)
    seg_arr: np.ndarray = seg.data[0] if isinstance(seg, Raster) else np.asarray(seg)
    return seg_arr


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
        ``red, green, blue`` (and ``nir``) in 0–1, area-averaged; NaN where the image has
        no data (outside it, its nodata or transparent pixels).

    Raises
    ------
    InputFileError
        If the image lacks a red, green or blue band, or its data type has no fixed scale.
    NoOverlapError
        If the image misses the grid.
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
    image = read_image(image_path, grid=grid, bands=names, resampling="average")
    refl = to_reflectance(image.data, info.dtype, source=image_path)
    tags.update(
        imagery_source=Path(image_path).name,
        imagery_bands=",".join(names),
        imagery_scale=f"{info.dtype}: {rule}, area-averaged",
    )
    return {b: refl[i] for i, b in enumerate(names)}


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

    if table is not None:
        linear = {b: masks[b] > 0 for b in LINEAR_BANDS}
        if fords is not None:
            linear["fords"] = fords
        semantic = compose_semantic(landcover.astype(np.uint8), linear, table)
    else:
        semantic = landcover.astype(np.uint8)
    return semantic, landcover, masks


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
        return InputError(
            f"{files}: the LiDAR points are too sparse for --resolution {res:g}: "
            f"{on_grid:,} points fell in {cells:,} of the {rows:,} × {cols:,} cells, none "
            f"beside another cell with points, so no slope can be computed (the points are "
            f"about {spacing:.3g} m apart); use a coarser --resolution, about {coarser:g} m"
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
