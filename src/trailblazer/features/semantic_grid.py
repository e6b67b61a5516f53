"""The semantic layer from OpenStreetMap: burn OSM features onto a grid, then compose.

Two steps, kept apart so later stages can rebuild the layer without one band
(for instance without the tracks when the tracks are the demonstrations):

1. :func:`rasterize_osm` burns the features of an
   :class:`~trailblazer.io.osm.OsmData` onto a :class:`~trailblazer.grid.GridSpec`:
   a ``landcover`` band of semantic codes from areas (the sea among them, built
   from ``natural=coastline`` ways), and 0/1 masks for the linear bands
   (``roads``, ``tracks``, ``paths``, ``waterways``), for ``buildings`` and for
   ``fords``.
2. :func:`compose_semantic` merges them into one ``uint8`` semantic layer with
   fixed precedence rules (see its docstring).

What each OSM tag means is data, not code: an :class:`OsmClassTable`, loaded
from ``trailblazer/data/osm_classes.toml`` (and user overrides) by
:func:`trailblazer.io.osm_classes.load_class_table`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely

from trailblazer.errors import CRSError, InputError
from trailblazer.grid import GridSpec, transform_bounds, transform_points
from trailblazer.io.osm_classes import LINE_BANDS, OsmClassTable
from trailblazer.raster import Raster
from trailblazer.semantic import SemanticClass

if TYPE_CHECKING:
    from trailblazer.io.osm import OsmData

__all__ = [
    "OSM_BANDS",
    "OsmBurn",
    "burn_osm",
    "prepare_osm",
    "rasterize_osm",
    "compose_semantic",
    "semantic_from_raster",
]

log = logging.getLogger(__name__)

#: Bands of the raster made by :func:`rasterize_osm`, in order.
OSM_BANDS: tuple[str, ...] = (
    "landcover",
    "roads",
    "tracks",
    "paths",
    "waterways",
    "buildings",
    "fords",
)
_WAY_BANDS = ("roads", "tracks", "paths")
_QUAD_SEGS = 8
#: Precision of the sea's noding, and the side probes' offset cap, in cells.
_SEA_PRECISION = 1e-4
_SEA_PROBE_MAX = 0.25
#: A coastline end this far inside the area (a fraction of its diagonal) is warned about.
_SEA_LONG_LINK = 0.05


def _burn(shapes: Iterable[Any], grid: GridSpec, all_touched: bool) -> np.ndarray:
    """0/1 uint8 mask of the cells covered by ``shapes`` (grid-CRS geometries)."""
    from rasterio.features import rasterize

    geoms = [g for g in shapes if g is not None and not g.is_empty]
    if not geoms:
        return np.zeros(grid.shape, dtype=np.uint8)
    out: np.ndarray = rasterize(
        ((g, 1) for g in geoms),
        out_shape=grid.shape,
        transform=grid.transform,
        fill=0,
        all_touched=all_touched,
        dtype=np.uint8,
    )
    return out


def _to_grid_crs(geoms: np.ndarray, grid: GridSpec) -> np.ndarray:
    def fn(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return transform_points(x, y, "EPSG:4326", grid.crs)

    out: np.ndarray = shapely.transform(geoms, fn, interleaved=False)
    return out


def _flag(tags: Mapping[str, str], key: str) -> bool:
    v = tags.get(key)
    return v is not None and v != "no"


def _underground(tags: Mapping[str, str]) -> bool:
    v = tags.get("tunnel")
    return v is not None and v not in ("no", "building_passage")


def _check_projected(grid: GridSpec) -> None:
    """Raise :class:`CRSError` unless ``grid`` is in a projected CRS (widths are metres)."""
    if grid.crs.is_geographic:
        raise CRSError(
            f"rasterize_osm needs a projected grid (widths are in metres); got "
            f"{grid.crs.name!r}: make the grid with a UTM CRS, e.g. "
            f"GridSpec.from_bounds(..., crs='auto', bounds_crs='EPSG:4326')"
        )


def _features_near_grid(osm: OsmData, grid: GridSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The features near ``grid``, reprojected to its CRS.

    Features are kept when they intersect the grid's lon/lat box grown by
    0.01° (a margin for the widest buffer), before any reprojection.

    Returns
    -------
    categories : ndarray of object, shape (n,)
        The ``category`` column.
    tags : ndarray of object, shape (n,)
        The ``tags`` dicts.
    geoms : ndarray of object, shape (n,)
        Shapely geometries in the grid CRS.
    """
    feats = osm.features
    lon0, lat0, lon1, lat1 = transform_bounds(grid.bounds, grid.crs, "EPSG:4326")
    pad = 0.01
    near = shapely.box(lon0 - pad, lat0 - pad, lon1 + pad, lat1 + pad)
    geoms_all = np.asarray(feats.geometry.array, dtype=object)
    keep = np.flatnonzero(shapely.intersects(geoms_all, near))
    categories = feats["category"].to_numpy()[keep]
    tags_col = feats["tags"].to_numpy()[keep]
    return categories, tags_col, _to_grid_crs(geoms_all[keep], grid)


@dataclass
class _Classified:
    """Features sorted by what they burn (one table lookup per feature).

    Attributes
    ----------
    line_band, line_geom, line_width, line_ford : list
        Per linear way: its band name, grid-CRS geometry, width (metres) and
        whether it is a highway tagged ``ford=*``.
    area_code, area_geom : list
        Per area with a class: its semantic code and geometry.
    building_geom : list
        Building geometries.
    ford_points : list
        Ford node geometries.
    coast_geom : list
        ``natural=coastline`` lines (land on the left).
    """

    line_band: list[str] = field(default_factory=list)
    line_geom: list[Any] = field(default_factory=list)
    line_width: list[float] = field(default_factory=list)
    line_ford: list[bool] = field(default_factory=list)
    area_code: list[int] = field(default_factory=list)
    area_geom: list[Any] = field(default_factory=list)
    building_geom: list[Any] = field(default_factory=list)
    ford_points: list[Any] = field(default_factory=list)
    coast_geom: list[Any] = field(default_factory=list)


def _classify(
    categories: np.ndarray, tags_col: np.ndarray, geoms: np.ndarray, table: OsmClassTable
) -> _Classified:
    """Sort features into lines, areas, buildings and ford nodes.

    Parameters
    ----------
    categories, tags_col, geoms : ndarray of object, shape (n,)
        As from :func:`_features_near_grid`.
    table : OsmClassTable
        Tag -> class/band/width table.

    Returns
    -------
    _Classified
        Tunnels, culverts and ``area=yes`` highways are left out.
    """
    out = _Classified()
    for cat, tags, geom in zip(categories, tags_col, geoms, strict=True):
        if cat in ("highway", "waterway"):
            if _underground(tags) or (cat == "highway" and tags.get("area") == "yes"):
                continue
            lc = table.line_class(tags)
            if lc is None:
                continue
            out.line_band.append(lc.band)
            out.line_geom.append(geom)
            out.line_width.append(lc.width_for(tags))
            out.line_ford.append(cat == "highway" and _flag(tags, "ford"))
        elif cat == "ford":
            out.ford_points.append(geom)
        elif cat == "coastline":
            out.coast_geom.append(geom)
        else:
            code = table.area_code(tags)
            if code > 0:
                out.area_code.append(code)
                out.area_geom.append(geom)
            if cat == "building":
                out.building_geom.append(geom)
    return out


# ------------------------------------------------------------------------------ sea
def _sea_region(grid: GridSpec, extent_lonlat: tuple[float, float, float, float] | None) -> Any:
    """Where the sea is built (grid CRS): the grid's extent, within the file's box if any.

    The lon/lat box is densified before reprojection, so that its edges follow
    the meridians and parallels it is made of.
    """
    region = shapely.box(*grid.bounds)
    if extent_lonlat is None:
        return region
    lon0, lat0, lon1, lat1 = transform_bounds(grid.bounds, grid.crs, "EPSG:4326")
    pad = 0.01
    near = shapely.box(lon0 - pad, lat0 - pad, lon1 + pad, lat1 + pad)
    ext = shapely.intersection(shapely.box(*extent_lonlat), near)
    if ext.is_empty or ext.area <= 0:
        return shapely.Polygon()
    ext = shapely.segmentize(shapely.envelope(ext), 1e-3)
    return shapely.intersection(region, _to_grid_crs(np.asarray([ext], dtype=object), grid)[0])


def _coast_links(chains: np.ndarray, region: Any) -> np.ndarray:
    """Lines from each coastline end inside ``region`` to the nearest point of its edge.

    A coastline that ends inside the area (an extract cut it at its last node
    inside the box) is closed that way; ends outside need nothing.
    """
    open_ = chains[~shapely.is_closed(chains)]
    ends = np.concatenate([shapely.get_point(open_, 0), shapely.get_point(open_, -1)])
    inside = ends[shapely.contains_properly(region, ends)]
    links: np.ndarray = shapely.shortest_line(inside, region.boundary)
    if links.size:
        far = float(shapely.length(links).max()) / math.dist(region.bounds[:2], region.bounds[2:])
        if far > _SEA_LONG_LINK:
            log.warning(
                "%d coastline end(s) lie inside the area, up to %.0f%% of its diagonal from "
                "its edge: the sea is closed along the nearest edge there and may be wrong; "
                "use an extract with complete coastline ways, or a larger one",
                len(links),
                100 * far,
            )
    return links


def _sea_votes(chains: np.ndarray, faces: np.ndarray, precision: float, cap: float) -> np.ndarray:
    """Per face: water probes minus land probes that fall in it.

    Each coastline segment casts a probe a little to its right (water) and one
    to its left (land), from its midpoint.
    """
    xy, idx = shapely.get_coordinates(chains, return_index=True)
    same = idx[1:] == idx[:-1]
    a, d = xy[:-1][same], (xy[1:] - xy[:-1])[same]
    length = np.hypot(d[:, 0], d[:, 1])
    ok = length > 0
    a, d, length = a[ok], d[ok], length[ok]
    right = np.column_stack([d[:, 1], -d[:, 0]]) / length[:, None]
    step = np.clip(0.01 * length, 4 * precision, cap)[:, None] * right
    mid = a + d / 2
    probes = shapely.points(np.concatenate([mid + step, mid - step]))
    weight = np.concatenate([np.ones(len(mid)), -np.ones(len(mid))])
    probe_i, face_i = shapely.STRtree(faces).query(probes, predicate="within")
    votes: np.ndarray = np.bincount(face_i, weights=weight[probe_i], minlength=len(faces))
    return votes


def _sea_polygons(coast: np.ndarray, region: Any, cell: float) -> np.ndarray:
    """The sea within ``region``: the faces on the water side of the coastlines.

    Parameters
    ----------
    coast : ndarray of object, shape (n,)
        Coastline LineStrings in the grid CRS, land on the left.
    region : shapely.Polygon
        The area to fill (see :func:`_sea_region`).
    cell : float
        Cell size in grid CRS units (sets the noding precision).

    Returns
    -------
    ndarray of object
        Polygons. The coastlines are joined end to start, ends inside the area
        are linked to its edge, and the whole is noded with the area's edge
        (snap-rounded to ``cell * 1e-4``) and polygonized. A face is sea when
        more side probes call it water than land; a face no coastline bounds
        (no coastline inside the area) is left alone.
    """
    parts = shapely.get_parts(coast)
    parts = parts[shapely.get_type_id(parts) == shapely.GeometryType.LINESTRING]
    merged = shapely.line_merge(shapely.multilinestrings(parts), directed=True)
    chains = shapely.get_parts(merged)
    precision = cell * _SEA_PRECISION
    links = _coast_links(chains, region)
    edges = np.concatenate([chains, links, np.asarray([region.boundary], dtype=object)])
    noded = shapely.union_all(edges, grid_size=precision)
    faces: np.ndarray = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
    if faces.size:
        inside = shapely.within(shapely.point_on_surface(faces), shapely.buffer(region, precision))
        faces = faces[inside]
    if not faces.size:
        return faces
    votes = _sea_votes(chains, faces, precision, cell * _SEA_PROBE_MAX)
    sea: np.ndarray = faces[votes > 0]
    log.debug(
        "sea: %d coastline chain(s), %d link(s), %d of %d faces",
        len(chains),
        len(links),
        len(sea),
        len(faces),
    )
    return sea


def _add_sea(feats: _Classified, osm: OsmData, grid: GridSpec, table: OsmClassTable) -> None:
    """Append the sea, as areas of ``table.sea_code``, to ``feats`` (in place)."""
    code = table.sea_code
    if code <= 0 or not feats.coast_geom:
        return
    region = _sea_region(grid, osm.extent_lonlat)
    if region.is_empty or region.area <= 0:
        return
    cell = float(min(abs(grid.res[0]), abs(grid.res[1])))
    try:
        sea = _sea_polygons(np.asarray(feats.coast_geom, dtype=object), region, cell)
    except shapely.errors.GEOSException as exc:
        raise InputError(
            f"{osm.path}: the natural=coastline ways near the grid do not make a sea ({exc}); "
            "check them in an editor, or set 'areas.natural.coastline = 0' in a class table "
            "to build no sea"
        ) from exc
    feats.area_code.extend([code] * len(sea))
    feats.area_geom.extend(sea)


def _line_buffers(lgeoms: np.ndarray, widths: np.ndarray, units_per_m: float) -> np.ndarray:
    """Buffers of ways by width / 2, grown to contain the exact buffer.

    Parameters
    ----------
    lgeoms : ndarray of object, shape (n,)
        Line geometries in the grid CRS.
    widths : ndarray of float64, shape (n,)
        Way widths, metres.
    units_per_m : float
        Grid CRS units per metre.

    Returns
    -------
    ndarray of object, shape (n,)
        Polygons.
    """
    if not lgeoms.size:
        return np.empty(0, dtype=object)
    # Buffer polygons approximate round caps and joins with chords, and GEOS simplifies
    # offset curves by up to 1 % of the distance; enlarging the radius by
    # 1 / cos(half the chord angle) + 1 % makes the polygon contain the exact buffer.
    grow = 1.0 / math.cos(math.pi / (4 * _QUAD_SEGS)) + 0.01
    radius = widths * (units_per_m / 2.0) * grow
    # Noded first: GEOS buffers a short self-overlapping way to less than one disc.
    out: np.ndarray = shapely.buffer(shapely.node(lgeoms), radius, quad_segs=_QUAD_SEGS)
    return out


@dataclass(frozen=True)
class OsmBurn:
    """OSM features ready to burn onto any window of one grid (:func:`prepare_osm`).

    Everything here is vector data in the grid's CRS, decided once for the whole
    grid: the classified features, the sea (closed along the whole grid's edges)
    and the ways' buffers. Burning it onto the whole grid or onto a window's
    subgrid gives the same cells (:func:`burn_osm`).

    Attributes
    ----------
    area_code : ndarray of int64, shape (n_areas,)
    area_geom : ndarray of object, shape (n_areas,)
        Area polygons (the sea among them).
    building_geom : ndarray of object, shape (n_buildings,)
    line_band : ndarray of object, shape (n_lines,)
        Band name of each way.
    line_geom, line_buffer : ndarray of object, shape (n_lines,)
        Each way's centre line and its buffer (width / 2).
    line_ford : ndarray of bool, shape (n_lines,)
    ford_points : ndarray of object, shape (n_fords,)
    counts : str
        What was burned, for the log.
    """

    area_code: np.ndarray
    area_geom: np.ndarray
    building_geom: np.ndarray
    line_band: np.ndarray
    line_geom: np.ndarray
    line_buffer: np.ndarray
    line_ford: np.ndarray
    ford_points: np.ndarray
    counts: str = ""


def _objects(items: Iterable[Any]) -> np.ndarray:
    """A 1-D object array of ``items`` (shapely geometries stay whole)."""
    seq = list(items)
    out = np.empty(len(seq), dtype=object)
    out[:] = seq
    return out


def prepare_osm(osm: OsmData, grid: GridSpec, table: OsmClassTable) -> OsmBurn:
    """Classify, reproject and buffer the OSM features near ``grid``, once for the grid.

    Parameters
    ----------
    osm : OsmData
        Features read by :func:`trailblazer.io.osm.read_osm` (EPSG:4326).
    grid : GridSpec
        The whole target grid; its CRS must be projected (widths are metres).
    table : OsmClassTable

    Returns
    -------
    OsmBurn
        For :func:`burn_osm` on ``grid`` or any subgrid of it.

    Raises
    ------
    CRSError
        If the grid CRS is geographic.
    InputError
        If the coastlines near the grid cannot be assembled (GEOS fails).
    """
    _check_projected(grid)
    empty = _objects([])
    if len(osm.features) == 0:
        none = np.empty(0, dtype=np.int64)
        return OsmBurn(none, empty, empty, empty, empty, empty, np.zeros(0, bool), empty)
    feats = _classify(*_features_near_grid(osm, grid), table)
    _add_sea(feats, osm, grid, table)
    units_per_m = grid.res[0] / grid.cell_size_m[0]
    lgeoms = _objects(feats.line_geom)
    buffers = _line_buffers(lgeoms, np.asarray(feats.line_width, dtype=np.float64), units_per_m)
    counts = (
        f"{len(feats.area_geom)} areas, {len(feats.line_geom)} lines, "
        f"{len(feats.building_geom)} buildings, {len(feats.ford_points)} ford nodes"
    )
    return OsmBurn(
        np.asarray(feats.area_code, dtype=np.int64),
        _objects(feats.area_geom),
        _objects(feats.building_geom),
        _objects(feats.line_band),
        lgeoms,
        _objects(buffers),
        np.asarray(feats.line_ford, dtype=bool),
        _objects(feats.ford_points),
        counts,
    )


def _near(geoms: np.ndarray, grid: GridSpec) -> np.ndarray:
    """Which of ``geoms`` come within one cell of ``grid``'s extent (bool, shape (n,)).

    A geometry farther away cannot set a cell of the grid, so leaving it out of a
    window's burn changes nothing; it only spares GDAL the clipping.
    """
    if not geoms.size:
        return np.zeros(0, dtype=bool)
    x0, y0, x1, y1 = grid.bounds
    pad = max(abs(grid.res[0]), abs(grid.res[1]))
    box = shapely.box(x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    near: np.ndarray = shapely.intersects(geoms, box)
    return near


def burn_osm(prepared: OsmBurn, grid: GridSpec) -> Raster:
    """Burn prepared OSM features onto ``grid`` (the prepared grid or a subgrid of it).

    Parameters
    ----------
    prepared : OsmBurn
        From :func:`prepare_osm` on the whole grid.
    grid : GridSpec
        The whole grid or a window's subgrid (``whole.subgrid(window)``): each cell
        gets the same value either way, since every cell is decided by its own centre
        (areas, buffers) or the cell itself (centre lines, ford nodes).

    Returns
    -------
    Raster
        ``uint8`` bands :data:`OSM_BANDS`, shape ``(7, rows, cols)`` (see
        :func:`rasterize_osm`).
    """
    bands = {name: np.zeros(grid.shape, dtype=np.uint8) for name in OSM_BANDS}
    near = _near(prepared.area_geom, grid)
    codes, ageoms = prepared.area_code[near], prepared.area_geom[near]
    # Class by class, ascending, so where areas overlap the highest code wins.
    for code in np.unique(codes):
        mask = _burn(ageoms[codes == code], grid, all_touched=False)
        bands["landcover"][mask.astype(bool)] = code
    bgeoms = prepared.building_geom[_near(prepared.building_geom, grid)]
    bands["buildings"] = _burn(bgeoms, grid, all_touched=False)
    near = _near(prepared.line_buffer, grid)
    lbands, lgeoms = prepared.line_band[near], prepared.line_geom[near]
    buffers, fords = prepared.line_buffer[near], prepared.line_ford[near]
    for band in LINE_BANDS:
        sel = lbands == band
        if sel.any():
            bands[band] = _burn(buffers[sel], grid, all_touched=False) | _burn(
                lgeoms[sel], grid, all_touched=True
            )
    if fords.any():
        bands["fords"] |= _burn(buffers[fords], grid, all_touched=False) | _burn(
            lgeoms[fords], grid, all_touched=True
        )
    points = prepared.ford_points[_near(prepared.ford_points, grid)]
    if points.size:
        bands["fords"] |= _burn(points, grid, all_touched=True)
    return _as_raster(bands, grid)


def rasterize_osm(osm: OsmData, grid: GridSpec, table: OsmClassTable) -> Raster:
    """Burn OSM features onto a projected grid.

    :func:`prepare_osm` then :func:`burn_osm` on the same grid.

    Parameters
    ----------
    osm : OsmData
        Features read by :func:`trailblazer.io.osm.read_osm` (EPSG:4326).
    grid : GridSpec
        Target grid; its CRS must be projected (widths are metres).
    table : OsmClassTable
        Tag -> class/band/width table.

    Returns
    -------
    Raster
        ``uint8`` bands :data:`OSM_BANDS`, shape ``(7, rows, cols)``:

        * ``landcover``: semantic code of the areas covering each cell centre;
          where areas overlap, the highest code wins (buildings are areas
          too: obstacle). 0 where no area is mapped. The sea is an area too
          (``table.sea_code``, water): the side of the ``natural=coastline``
          ways on their right, closed along the grid's edges and, where the
          file has a header box, built only inside it (a coastline ending
          inside that box is linked to its nearest edge). A grid with no
          coastline on it gets no sea.
        * ``roads``, ``tracks``, ``paths``, ``waterways``: 1 where a way of
          that band lies. A way is buffered by its width / 2; a cell is set
          when its centre lies in the buffer or the way's centre line crosses
          it, so a way narrower than a cell still gives an unbroken
          8-connected chain of cells. Tunnels and culverts are left out.
        * ``buildings``: 1 where a building covers the cell centre.
        * ``fords``: 1 where a highway tagged ``ford=*`` lies, or a ford node.

    Raises
    ------
    CRSError
        If the grid CRS is geographic.
    InputError
        If the coastlines near the grid cannot be assembled (GEOS fails).
    """
    prepared = prepare_osm(osm, grid, table)
    out = burn_osm(prepared, grid)
    log.debug("rasterized %s onto %s", prepared.counts or "no features", grid)
    return out


def _as_raster(bands: Mapping[str, np.ndarray], grid: GridSpec) -> Raster:
    data = np.stack([bands[name] for name in OSM_BANDS]).astype(np.uint8, copy=False)
    return Raster(data, grid, OSM_BANDS, None, {"semantic_source": "openstreetmap"})


# ------------------------------------------------------------------------ compose
def _masks_in_use(
    masks: Mapping[str, np.ndarray], exclude: Iterable[str], shape: tuple[int, ...]
) -> dict[str, np.ndarray]:
    """The masks not excluded, as bool arrays, after checking names and shapes.

    Parameters
    ----------
    masks : mapping of str to ndarray, shape (rows, cols)
        0/1 masks by band name.
    exclude : iterable of str
        Band names to leave out.
    shape : tuple of int
        The land cover's shape ``(rows, cols)``, which every mask must have.

    Returns
    -------
    dict of str to ndarray of bool, shape (rows, cols)

    Raises
    ------
    InputError
        For an unknown mask or excluded band name, or a mask of another shape.
    """
    known = {*LINE_BANDS, "fords", "buildings"}
    excluded = set(exclude)
    bad = (set(masks) | excluded) - known
    if bad:
        raise InputError(f"unknown semantic band(s) {sorted(bad)}; known: {sorted(known)}")
    use: dict[str, np.ndarray] = {}
    for name, m in masks.items():
        arr = np.asarray(m)
        if arr.shape != shape:
            raise InputError(f"mask {name!r} has shape {arr.shape}, landcover {shape}")
        if name not in excluded:
            use[name] = arr.astype(bool)
    return use


def compose_semantic(
    landcover: np.ndarray,
    masks: Mapping[str, np.ndarray],
    table: OsmClassTable,
    exclude: Iterable[str] = (),
) -> np.ndarray:
    """Merge land cover and linear masks into one semantic layer.

    Precedence, lowest first (a later rule overwrites an earlier one):

    1. ``landcover``: the highest area class of each cell (buildings are
       obstacles, water areas water).
    2. ``waterways`` -> the ``waterways`` band code (water): a stream or river
       is water whatever the land around it.
    3. ``roads``, ``tracks``, ``paths`` -> their band codes (traversable), over
       everything, water included: a highway crossing water is taken as a
       bridge or culvert (``bridge=yes`` wins over water) ...
    4. ... except a ford: cells in the ``fords`` mask that are water after
       step 2 stay water (a highway with ``ford=yes`` does not override water).

    Parameters
    ----------
    landcover : ndarray of int, shape (rows, cols)
        Semantic codes from areas.
    masks : mapping of str to ndarray, shape (rows, cols)
        0/1 masks named ``roads``, ``tracks``, ``paths``, ``waterways``,
        ``fords`` (any subset; ``buildings`` is accepted and ignored, since
        buildings are already land cover).
    table : OsmClassTable
        Gives each band's semantic code.
    exclude : iterable of str
        Bands to leave out, e.g. ``("tracks",)`` to rebuild the layer without
        the tracks (their cells then show the land cover or water below).

    Returns
    -------
    ndarray of uint8, shape (rows, cols)

    Raises
    ------
    InputError
        For an unknown mask or excluded band name, or mismatched shapes.

    Examples
    --------
    >>> import numpy as np
    >>> t = OsmClassTable.from_mapping({"bands": {"tracks": 1, "waterways": 5}})
    >>> lc = np.array([[3, 3, 3]])
    >>> m = {"waterways": np.array([[0, 1, 1]]), "tracks": np.array([[1, 1, 1]]),
    ...      "fords": np.array([[0, 0, 1]])}
    >>> compose_semantic(lc, m, t).tolist()
    [[1, 1, 5]]
    >>> compose_semantic(lc, m, t, exclude=("tracks",)).tolist()
    [[3, 5, 5]]
    """
    lc = np.asarray(landcover)
    if lc.ndim != 2:
        raise InputError(f"landcover must be 2-D, got shape {lc.shape}")
    use = _masks_in_use(masks, exclude, lc.shape)
    out = lc.astype(np.uint8, copy=True)
    if "waterways" in use:
        out[use["waterways"]] = table.band_code("waterways")
    fords = use.get("fords")
    keep_water = (fords & (out == SemanticClass.WATER)) if fords is not None else None
    for band in _WAY_BANDS:
        if band in use:
            m = use[band] if keep_water is None else use[band] & ~keep_water
            out[m] = table.band_code(band)
    return out


def semantic_from_raster(
    raster: Raster, table: OsmClassTable, exclude: Iterable[str] = ()
) -> np.ndarray:
    """:func:`compose_semantic` on the bands of a :func:`rasterize_osm` raster."""
    masks = {
        name: raster.band(name) for name in (*LINE_BANDS, "fords") if name in raster.band_names
    }
    return compose_semantic(raster.band("landcover"), masks, table, exclude)
