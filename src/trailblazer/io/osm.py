"""Read OpenStreetMap files (pyosmium) and the OSM class table (TOML).

:func:`read_osm` keeps what the semantic layer needs from an ``.osm``,
``.osm.gz``, ``.osm.bz2`` or ``.osm.pbf`` file: highways, waterways, areas
(closed ways and multipolygon relations, buildings among them) and ford nodes,
as shapely geometries in EPSG:4326 with their tags.

:func:`load_class_table` reads ``trailblazer/data/osm_classes.toml`` and, if
given, a user file whose entries override or extend it.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trailblazer.errors import InputError, InputFileError

if TYPE_CHECKING:
    import geopandas as gpd

__all__ = [
    "DEFAULT_AREA_KEYS",
    "KEPT_TAGS",
    "LINEAR_WATERWAYS",
    "OsmData",
    "read_osm",
    "osm_bounds",
]

log = logging.getLogger(__name__)

#: OSM keys whose closed ways / multipolygons are kept as areas by default.
DEFAULT_AREA_KEYS: tuple[str, ...] = (
    "building",
    "natural",
    "landuse",
    "leisure",
    "amenity",
    "water",
    "waterway",
    "wetland",
)
#: ``waterway`` values kept as lines (others, such as riverbank, are areas).
LINEAR_WATERWAYS: frozenset[str] = frozenset(
    {"river", "stream", "canal", "ditch", "drain", "brook", "tidal_channel"}
)
_WATER_AREAS = {
    ("natural", "water"),
    ("waterway", "riverbank"),
    ("waterway", "dock"),
    ("landuse", "reservoir"),
    ("landuse", "basin"),
}
_FORMATS = {".osm": "osm", ".pbf": "pbf", ".xml": "osm"}
_PROGRESS_EVERY = 5000
#: Tags kept on every feature besides the area keys (others, e.g. addresses, are dropped).
KEPT_TAGS: tuple[str, ...] = (
    "highway",
    "waterway",
    "tracktype",
    "surface",
    "smoothness",
    "bridge",
    "ford",
    "tunnel",
    "layer",
    "width",
    "area",
    "intermittent",
    "access",
    "service",
    "name",
    "type",
)


@dataclass(frozen=True)
class OsmData:
    """Features of an OSM file.

    Attributes
    ----------
    features : geopandas.GeoDataFrame
        One row per feature, CRS EPSG:4326, columns:

        * ``osm_type``: ``"node"``, ``"way"`` or ``"relation"``;
        * ``osm_id``: the OSM id (of the way or relation an area came from);
        * ``category``: ``"highway"`` or ``"waterway"`` (LineStrings),
          ``"building"``, ``"water"`` or ``"area"`` (MultiPolygons), ``"ford"``
          (Points: nodes tagged ``ford=*``);
        * ``kind``: the main tag, e.g. ``"highway=track"``, ``"natural=water"``;
        * ``tags``: dict of the feature's tags among :data:`KEPT_TAGS` and the
          area keys (``tracktype``, ``surface``, ``bridge``, ``ford``,
          ``tunnel``, ``layer``, ``width``, ...);
        * ``geometry``.
    path : Path
        The file read.
    bbox_lonlat : tuple of float or None
        The ``(min lon, min lat, max lon, max lat)`` filter applied, if any.
    """

    features: gpd.GeoDataFrame
    path: Path
    bbox_lonlat: tuple[float, float, float, float] | None = None

    def of_category(self, *categories: str) -> gpd.GeoDataFrame:
        """The rows of the given categories."""
        return self.features[self.features["category"].isin(categories)]

    @property
    def highways(self) -> gpd.GeoDataFrame:
        """Highway ways (LineStrings)."""
        return self.of_category("highway")

    @property
    def waterways(self) -> gpd.GeoDataFrame:
        """Linear waterways (LineStrings)."""
        return self.of_category("waterway")

    @property
    def areas(self) -> gpd.GeoDataFrame:
        """All areas: land use/cover, water and buildings (MultiPolygons)."""
        return self.of_category("area", "water", "building")

    @property
    def buildings(self) -> gpd.GeoDataFrame:
        """Buildings (MultiPolygons)."""
        return self.of_category("building")

    def count(self, kind: str) -> int:
        """Number of features of a kind, e.g. ``count("highway=track")``."""
        return int((self.features["kind"] == kind).sum())

    def __len__(self) -> int:
        return len(self.features)


# ------------------------------------------------------------------------- reading
def _osmium_file(path: Path) -> Any:
    """An ``osmium.io.File`` with its format chosen from the file name."""
    import osmium

    suffixes = [s.lower() for s in path.suffixes]
    last = suffixes[-1] if suffixes else ""
    inner = suffixes[-2] if len(suffixes) >= 2 else ".osm"
    if last in (".gz", ".bz2"):
        if inner == ".pbf":
            raise InputFileError(
                path,
                "compressed PBF is not an OSM format (PBF compresses "
                "itself); use the .osm.pbf as is",
            )
        fmt = "osm" + last
    elif last in _FORMATS:
        fmt = _FORMATS[last]
    else:
        raise InputFileError(
            path, "not an OpenStreetMap file: expected .osm, .osm.gz, .osm.bz2 or .osm.pbf"
        )
    return osmium.io.File(str(path), fmt)


def _area_kind(tags: dict[str, str], area_keys: Iterable[str]) -> tuple[str, str] | None:
    if tags.get("building", "no") != "no":
        return "building", f"building={tags['building']}"
    for k in area_keys:
        v = tags.get(k)
        if v is not None and v != "no":
            cat = "water" if (k, v) in _WATER_AREAS or k == "water" else "area"
            return cat, f"{k}={v}"
    return None


def _check_file(p: Path) -> None:
    """Raise :class:`InputFileError` unless ``p`` is an existing file."""
    if not p.is_file():
        raise InputFileError(p, "OSM file not found" if not p.exists() else "not a file")


def _bbox_polygon(bbox_lonlat: tuple[float, float, float, float] | None) -> Any:
    """The shapely box of ``(min lon, min lat, max lon, max lat)``, or None without one.

    Raises
    ------
    InputError
        If the box is empty or inverted.
    """
    import shapely

    if bbox_lonlat is None:
        return None
    x0, y0, x1, y1 = (float(v) for v in bbox_lonlat)
    if not (x1 > x0 and y1 > y0):
        raise InputError(f"bbox_lonlat is empty or inverted: {bbox_lonlat}")
    return shapely.box(x0, y0, x1, y1)


class _Collector:
    """Columns of the features kept while streaming an OSM file.

    Parameters
    ----------
    area_keys : tuple of str
        OSM keys that make a closed way or multipolygon an area.

    Attributes
    ----------
    types, ids, cats, kinds, tag_list, wkbs : list
        One entry per kept feature: ``osm_type``, ``osm_id``, ``category``,
        ``kind``, kept tags and geometry as hex WKB (EPSG:4326).
    n_seen : int
        OSM objects examined.
    n_bad : int
        Features skipped for missing nodes or broken rings.
    """

    def __init__(self, area_keys: tuple[str, ...]) -> None:
        import osmium

        self.area_keys = area_keys
        self.kept = tuple(dict.fromkeys((*KEPT_TAGS, *area_keys)))
        self.fac = osmium.geom.WKBFactory()
        self.types: list[str] = []
        self.ids: list[int] = []
        self.cats: list[str] = []
        self.kinds: list[str] = []
        self.tag_list: list[dict[str, str]] = []
        self.wkbs: list[str] = []
        self.n_seen = 0
        self.n_bad = 0

    def tag_dict(self, taglist: Any) -> dict[str, str]:
        """Only the tags the semantic layer uses (buildings carry many address tags)."""
        out: dict[str, str] = {}
        for k in self.kept:
            v = taglist.get(k)
            if v is not None:
                out[k] = v
        return out

    def add(self, t: str, i: int, c: str, k: str, tags: dict[str, str], wkb: str) -> None:
        """Append one feature (type, id, category, kind, tags, hex WKB)."""
        self.types.append(t)
        self.ids.append(i)
        self.cats.append(c)
        self.kinds.append(k)
        self.tag_list.append(tags)
        self.wkbs.append(wkb)

    def add_way(self, obj: Any) -> None:
        """Keep a highway or linear waterway as a LineString (areas' outlines are skipped)."""
        import osmium
        import shapely

        if "highway" in obj.tags:
            cat = "highway"
        elif obj.tags.get("waterway") in LINEAR_WATERWAYS:
            cat = "waterway"
        else:
            return  # an area's outline: handled as an Area
        tags = self.tag_dict(obj.tags)
        try:
            wkb = self.fac.create_linestring(obj)
        except (osmium.InvalidLocationError, RuntimeError):
            # An extract cut through the way: keep the nodes it has.
            xy = [(n.lon, n.lat) for n in obj.nodes if n.location.valid()]
            if len(xy) < 2:
                self.n_bad += 1
                return
            wkb = shapely.LineString(xy).wkb_hex
        self.add("way", obj.id, cat, f"{cat}={tags[cat]}", tags, wkb)

    def add_area(self, obj: Any) -> None:
        """Keep an area with one of the area keys as a MultiPolygon."""
        import osmium

        tags = self.tag_dict(obj.tags)
        ck = _area_kind(tags, self.area_keys)
        if ck is None:
            return
        try:
            wkb = self.fac.create_multipolygon(obj)
        except (osmium.InvalidLocationError, RuntimeError):
            self.n_bad += 1
            return
        self.add("way" if obj.from_way() else "relation", obj.orig_id(), ck[0], ck[1], tags, wkb)

    def add_node(self, obj: Any) -> None:
        """Keep a node tagged ``ford=*`` (not ``no``) as a Point."""
        ford = obj.tags.get("ford")
        if ford is None or ford == "no" or not obj.location.valid():
            return
        self.add(
            "node",
            obj.id,
            "ford",
            f"ford={ford}",
            self.tag_dict(obj.tags),
            self.fac.create_point(obj),
        )


def _stream(
    osm_file: Any, p: Path, col: _Collector, progress: Callable[[int], None] | None
) -> None:
    """Feed every useful object of ``osm_file`` to ``col``.

    Raises
    ------
    InputFileError
        If the file is not valid OSM data.
    """
    import osmium
    from osmium.filter import EntityFilter, KeyFilter
    from osmium.osm import AREA, NODE, WAY

    akeys = col.area_keys
    try:
        # Filters run in C++: Python only sees ways, areas and nodes with a useful key.
        proc = (
            osmium.FileProcessor(osm_file)
            .with_locations()
            .with_areas(KeyFilter(*akeys))
            .with_filter(EntityFilter(WAY | AREA | NODE))
            .with_filter(KeyFilter("highway", "waterway", "ford", *akeys))
        )
        for obj in proc:
            col.n_seen += 1
            if progress is not None and col.n_seen % _PROGRESS_EVERY == 0:
                progress(col.n_seen)
            if isinstance(obj, osmium.osm.Way):
                col.add_way(obj)
            elif isinstance(obj, osmium.osm.Area):
                col.add_area(obj)
            elif isinstance(obj, osmium.osm.Node):
                col.add_node(obj)
    except InputFileError:
        raise
    except (RuntimeError, ValueError, OSError) as exc:
        raise InputFileError(p, f"not a readable OpenStreetMap file ({exc})") from exc
    if progress is not None:
        progress(col.n_seen)


def _frame(col: _Collector, box: Any) -> gpd.GeoDataFrame:
    """The GeoDataFrame (EPSG:4326) of the collected features intersecting ``box`` (if any)."""
    import geopandas as gpd
    import shapely

    wkbs = col.wkbs
    geoms = shapely.from_wkb(np.asarray(wkbs, dtype=object)) if wkbs else np.empty(0, object)
    keep = np.ones(len(geoms), dtype=bool)
    if box is not None and len(geoms):
        keep = shapely.intersects(geoms, box)
    idx = np.flatnonzero(keep)
    return gpd.GeoDataFrame(
        {
            "osm_type": np.asarray(col.types, dtype=object)[idx],
            "osm_id": np.asarray(col.ids, dtype=np.int64)[idx],
            "category": np.asarray(col.cats, dtype=object)[idx],
            "kind": np.asarray(col.kinds, dtype=object)[idx],
            "tags": _object_array(col.tag_list)[idx],
        },
        geometry=np.asarray(geoms, dtype=object)[idx],
        crs="EPSG:4326",
    )


def read_osm(
    path: str | os.PathLike[str],
    *,
    bbox_lonlat: tuple[float, float, float, float] | None = None,
    area_keys: Iterable[str] | None = None,
    progress: Callable[[int], None] | None = None,
) -> OsmData:
    """Read highways, waterways, areas and fords from an OSM file.

    Parameters
    ----------
    path : path-like
        ``.osm``, ``.osm.gz``, ``.osm.bz2`` or ``.osm.pbf``.
    bbox_lonlat : (min lon, min lat, max lon, max lat), optional
        Keep only features intersecting this box (dropped before any table
        is built).
    area_keys : iterable of str, optional
        OSM keys that make a closed way or multipolygon an area; default
        :data:`DEFAULT_AREA_KEYS`. Pass ``table.area_keys`` when a user class
        table maps other keys.
    progress : callable, optional
        Called with the number of OSM objects examined so far, every few
        thousand objects.

    Returns
    -------
    OsmData

    Raises
    ------
    InputFileError
        If the file is missing, has an unknown extension, or is not valid
        OSM data (truncated, corrupt, another format).
    InputError
        If ``bbox_lonlat`` is empty or inverted.
    """
    p = Path(path)
    _check_file(p)
    box = _bbox_polygon(bbox_lonlat)
    akeys = tuple(dict.fromkeys(area_keys if area_keys is not None else DEFAULT_AREA_KEYS))
    osm_file = _osmium_file(p)
    col = _Collector(akeys)
    _stream(osm_file, p, col, progress)
    frame = _frame(col, box)
    if col.n_bad:
        log.info("%s: skipped %d features with missing nodes or broken rings", p, col.n_bad)
    log.debug("%s: %d OSM objects examined, %d features kept", p, col.n_seen, len(frame))
    return OsmData(frame, p, None if bbox_lonlat is None else tuple(float(v) for v in bbox_lonlat))  # type: ignore[arg-type]


def osm_bounds(
    path: str | os.PathLike[str], *, use_header: bool = True
) -> tuple[float, float, float, float]:
    """Extent ``(min lon, min lat, max lon, max lat)`` of an OSM file.

    Parameters
    ----------
    path : path-like
        An OSM file (as for :func:`read_osm`).
    use_header : bool
        Return the bounding box in the file's header when it has one: the
        area an extract was cut to, inside which its data are complete (ways
        crossing the edge may reach beyond). Otherwise, or without a header
        box, the extent of the features :func:`read_osm` keeps (a full read).

    Raises
    ------
    InputFileError
        If the file is missing or not OSM, or (without a header box) holds
        no features.
    """
    import osmium

    p = Path(path)
    _check_file(p)
    try:
        if use_header:
            reader = osmium.io.Reader(_osmium_file(p), osmium.osm.NOTHING)
            try:
                box = reader.header().box()
            finally:
                reader.close()
            if box.valid():
                bl, tr = box.bottom_left, box.top_right
                return (float(bl.lon), float(bl.lat), float(tr.lon), float(tr.lat))
    except (RuntimeError, ValueError, OSError) as exc:
        raise InputFileError(p, f"not a readable OpenStreetMap file ({exc})") from exc
    feats = read_osm(p).features
    if len(feats) == 0:
        raise InputFileError(p, "holds no highways, waterways or areas: its extent is unknown")
    x0, y0, x1, y1 = (float(v) for v in feats.total_bounds)
    return (x0, y0, x1, y1)


def _object_array(items: list[Any]) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    out[:] = items
    return out
