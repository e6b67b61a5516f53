"""Read OpenStreetMap files (pyosmium) and the OSM class table (TOML).

:func:`read_osm` keeps what the semantic layer needs from an ``.osm``,
``.osm.gz``, ``.osm.bz2`` or ``.osm.pbf`` file: highways, waterways, areas
(closed ways and multipolygon relations, buildings among them) and ford nodes,
coastlines, as shapely geometries in EPSG:4326 with their tags.

Files edited in JOSM (negative ids for new objects) and files whose objects are
not sorted by type and id are read too: the reader renumbers and sorts a
temporary copy and reports the original ids. A node whose coordinate cannot be
read, or lies outside ±90°/±180°, is an :class:`~trailblazer.errors.InputFileError`
naming the node and the ways that use it.

:func:`load_class_table` reads ``trailblazer/data/osm_classes.toml`` and, if
given, a user file whose entries override or extend it.
"""

from __future__ import annotations

import bz2
import gzip
import logging
import os
import re
import tempfile
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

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
#: osmium's x and y of a location it does not know (a node missing from the file).
_UNDEFINED_COORDINATE = 2**31 - 1
#: Negative id ``-k`` becomes ``_RENUMBER_OFFSET + k`` in a renumbered copy (area ids,
#: twice the way or relation id, must still fit in 64 bits).
_RENUMBER_OFFSET = 2**61
#: Bad nodes and ways named in a message.
_EXAMPLES = 5
_CHUNK = 1 << 22
_XML_NODE = re.compile(rb"""<(node|bounds)\b((?:[^>"']|"[^"]*"|'[^']*')*)>""")
_XML_ATTR = re.compile(
    rb"""\b(id|lat|lon|minlat|minlon|maxlat|maxlon)\s*=\s*(?:"([^"]*)"|'([^']*)')"""
)
_XML_WAY = re.compile(rb"<way\b([^>]*)>(.*?)</way>", re.S)
_XML_ID = re.compile(rb"""\bid\s*=\s*["'](-?\d+)["']""")
_XML_REF = re.compile(rb"""<nd\s+ref\s*=\s*["'](-?\d+)["']""")
#: A coordinate as osmium reads it (no "+", no "nan" or "inf").
_COORDINATE = re.compile(r"-?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE]-?[0-9]+)?")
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
          ``"coastline"`` (LineStrings of ``natural=coastline`` ways, in the
          file's direction: land on the left, water on the right; closed rings
          are islands), ``"building"``, ``"water"`` or ``"area"``
          (MultiPolygons), ``"ford"`` (Points: nodes tagged ``ford=*``);
        * ``kind``: the main tag, e.g. ``"highway=track"``, ``"natural=water"``;
        * ``tags``: dict of the feature's tags among :data:`KEPT_TAGS` and the
          area keys (``tracktype``, ``surface``, ``bridge``, ``ford``,
          ``tunnel``, ``layer``, ``width``, ...);
        * ``geometry``.
    path : Path
        The file read.
    bbox_lonlat : tuple of float or None
        The ``(min lon, min lat, max lon, max lat)`` filter applied, if any.
    extent_lonlat : tuple of float or None
        ``(min lon, min lat, max lon, max lat)`` of the box in the file's
        header: the area an extract was cut to, inside which its data are
        complete; None without one. The sea is built only inside it, and
        coastlines that end inside it are closed along it
        (:func:`trailblazer.features.semantic_grid.rasterize_osm`).
    """

    features: gpd.GeoDataFrame
    path: Path
    bbox_lonlat: tuple[float, float, float, float] | None = None
    extent_lonlat: tuple[float, float, float, float] | None = None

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

    @property
    def coastlines(self) -> gpd.GeoDataFrame:
        """``natural=coastline`` ways (LineStrings, land on the left)."""
        return self.of_category("coastline")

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


def _line_category(tags: Any) -> str | None:
    """``"highway"``, ``"waterway"`` or ``"coastline"`` for a way kept as a line, else None."""
    if "highway" in tags:
        return "highway"
    if tags.get("waterway") in LINEAR_WATERWAYS:
        return "waterway"
    if tags.get("natural") == "coastline":
        return "coastline"
    return None


def _coordinates_text(loc: Any) -> str:
    """``lat 95.5, lon 11`` for a location osmium read but holds invalid."""
    lat, lon = (
        f"{v:.7f}".rstrip("0").rstrip(".")
        for v in (loc.lat_without_check(), loc.lon_without_check())
    )
    return f"lat {lat}, lon {lon}"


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


class _NeedsNormalising(Exception):
    """The file must be renumbered and sorted before osmium can read it whole.

    Raised while streaming when a way uses a node with a negative id (osmium
    keeps locations of positive ids only) or when osmium finds objects out of
    order; :func:`read_osm` then reads a renumbered, sorted copy.
    """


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
    bad_nodes : dict of int to str
        Nodes with a location outside ±90°/±180° that a way or ford uses, with
        their coordinates in words.
    bad_ways : list of int
        The first few ways using such nodes; ``n_bad_ways`` counts them all.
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
        self.bad_nodes: dict[int, str] = {}
        self.bad_ways: list[int] = []
        self.n_bad_ways = 0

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

    def way_lonlat(self, obj: Any) -> list[tuple[float, float]]:
        """The ``(lon, lat)`` of the way's nodes that have a valid location.

        Nodes missing from the file (an extract cut the way) are left out;
        nodes with a location outside ±90°/±180° are noted in ``bad_nodes``.

        Raises
        ------
        _NeedsNormalising
            If the way uses a node with a negative id.
        """
        xy: list[tuple[float, float]] = []
        bad = False
        for n in obj.nodes:
            loc = n.location
            if loc.valid():
                xy.append((loc.lon, loc.lat))
            elif n.ref < 0:
                raise _NeedsNormalising(f"way {obj.id} uses node {n.ref} (negative ids)")
            elif loc.x != _UNDEFINED_COORDINATE:
                self.bad_nodes.setdefault(n.ref, _coordinates_text(loc))
                bad = True
        if bad:
            self.n_bad_ways += 1
            if len(self.bad_ways) < _EXAMPLES:
                self.bad_ways.append(obj.id)
        return xy

    def add_way(self, obj: Any) -> None:
        """Keep a highway, linear waterway or coastline as a LineString.

        Other ways (areas' outlines, multipolygon members) are only checked:
        their nodes must have locations for the areas to be built.
        """
        import osmium
        import shapely

        cat = _line_category(obj.tags)
        try:
            wkb = self.fac.create_linestring(obj)
        except (osmium.InvalidLocationError, RuntimeError):
            # An extract cut through the way: keep the nodes it has.
            xy = self.way_lonlat(obj)
            if cat is None:
                return
            if len(xy) < 2:
                self.n_bad += 1
                return
            wkb = shapely.LineString(xy).wkb_hex
        if cat is None:
            return  # an area's outline: handled as an Area
        tags = self.tag_dict(obj.tags)
        kind = "natural=coastline" if cat == "coastline" else f"{cat}={tags[cat]}"
        self.add("way", obj.id, cat, kind, tags, wkb)

    def add_area(self, obj: Any) -> None:
        """Keep an area with one of the area keys as a MultiPolygon.

        ``natural=coastline`` does not make an area: a closed coastline is an
        island's outline, and the sea is built from the coastline lines.
        """
        import osmium

        tags = self.tag_dict(obj.tags)
        if tags.get("natural") == "coastline":
            del tags["natural"]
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
        if ford is None or ford == "no":
            return
        if not obj.location.valid():
            if obj.location.x != _UNDEFINED_COORDINATE:
                self.bad_nodes.setdefault(obj.id, _coordinates_text(obj.location))
            return
        self.add(
            "node",
            obj.id,
            "ford",
            f"ford={ford}",
            self.tag_dict(obj.tags),
            self.fac.create_point(obj),
        )


# ------------------------------------------------------------ unreadable coordinates
def _open_binary(p: Path) -> IO[bytes]:
    """``p`` opened for reading, decompressed by its suffix (``.gz``, ``.bz2``)."""
    suffix = p.suffix.lower()
    if suffix == ".gz":
        return gzip.GzipFile(p, "rb")  # type: ignore[return-value]
    if suffix == ".bz2":
        return bz2.BZ2File(p, "rb")
    return p.open("rb")


def _xml_pieces(p: Path, end: bytes) -> Iterator[bytes]:
    """The decompressed bytes of ``p`` in pieces that each end with ``end`` (but the last).

    Reading stops quietly at damaged compressed data: this only feeds messages.
    """
    carry = b""
    try:
        with _open_binary(p) as fh:
            while chunk := fh.read(_CHUNK):
                buf = carry + chunk
                cut = buf.rfind(end)
                if cut < 0:
                    carry = buf[-_CHUNK:]
                    continue
                cut += len(end)
                yield buf[:cut]
                carry = buf[cut:]
    except (OSError, EOFError, ValueError, zlib.error):
        pass
    yield carry


def _coordinate_ok(text: str, limit: float) -> bool:
    """Whether ``text`` is a number osmium reads, within ``±limit``."""
    return _COORDINATE.fullmatch(text) is not None and abs(float(text)) <= limit


def _scan_bad_coordinates(p: Path) -> tuple[list[str], int, set[int]]:
    """The nodes and ``<bounds>`` of an OSM XML file whose coordinates cannot be read.

    Returns
    -------
    examples : list of str
        The first few, e.g. ``node 3 (lat='nan')``.
    count : int
        How many there are.
    node_ids : set of int
        Their node ids (up to 100,000).
    """
    examples: list[str] = []
    count = 0
    node_ids: set[int] = set()
    for piece in _xml_pieces(p, b">"):
        for m in _XML_NODE.finditer(piece):
            attrs = {
                k.decode(): (a + b).decode("utf-8", "replace")  # one of the two quotes
                for k, a, b in _XML_ATTR.findall(m.group(2))
            }
            wrong = [
                f"{k}={v!r}"
                for k, v in attrs.items()
                if k != "id" and not _coordinate_ok(v, 90.0 if k.endswith("lat") else 180.0)
            ]
            if not wrong:
                continue
            count += 1
            is_node = m.group(1) == b"node"
            name = f"node {attrs.get('id', '?')}" if is_node else "the header's <bounds>"
            if len(examples) < _EXAMPLES:
                examples.append(f"{name} ({', '.join(wrong)})")
            if is_node and re.fullmatch(r"-?\d+", attrs.get("id", "")) and len(node_ids) < 100_000:
                node_ids.add(int(attrs["id"]))
    return examples, count, node_ids


def _ways_using(p: Path, node_ids: set[int]) -> tuple[list[int], int]:
    """The first few ways of an OSM XML file using any of ``node_ids``, and their count."""
    ways: list[int] = []
    n = 0
    if not node_ids:
        return ways, n
    for piece in _xml_pieces(p, b"</way>"):
        for m in _XML_WAY.finditer(piece):
            refs = {int(r) for r in _XML_REF.findall(m.group(2))}
            if refs.isdisjoint(node_ids):
                continue
            n += 1
            wid = _XML_ID.search(m.group(1))
            if wid is not None and len(ways) < _EXAMPLES:
                ways.append(int(wid.group(1)))
    return ways, n


def _bad_coordinates_problem(examples: list[str], count: int, ways: list[int], n_ways: int) -> str:
    """The message for nodes (or a header box) with unreadable or out-of-range coordinates."""
    more = f" and {count - len(examples)} more" if count > len(examples) else ""
    msg = (
        f"{count} unreadable or out-of-range coordinate(s) (lat must be a number within "
        f"±90, lon within ±180): {', '.join(examples)}{more}"
    )
    if n_ways:
        more = f" and {n_ways - len(ways)} more" if n_ways > len(ways) else ""
        msg += (
            f"; the way(s) using them cannot be built: {', '.join(f'way {w}' for w in ways)}{more}"
        )
    return msg + (
        ". Fix or delete these nodes (in JOSM: search for id:<node id>), or export the "
        "extract again"
    )


def _coordinate_error(p: Path, exc: Exception) -> InputFileError:
    """The error for osmium failing to parse a coordinate (``lat="nan"``), naming the nodes."""
    examples: list[str] = []
    count = 0
    node_ids: set[int] = set()
    if p.suffix.lower() != ".pbf":
        examples, count, node_ids = _scan_bad_coordinates(p)
    if not count:
        return InputFileError(
            p,
            f"holds a coordinate that cannot be read ({exc}): look for a node or <bounds> "
            "whose lat or lon is not a number within ±90/±180",
        )
    ways, n_ways = _ways_using(p, node_ids)
    return InputFileError(p, _bad_coordinates_problem(examples, count, ways, n_ways))


def _raise_for_bad_nodes(p: Path, col: _Collector, renumbered: bool) -> None:
    """Raise :class:`InputFileError` if ``col`` met nodes with out-of-range locations."""
    if not col.bad_nodes:
        return
    items = list(col.bad_nodes.items())[:_EXAMPLES]
    examples = [f"node {_original_id(i, renumbered)} ({text})" for i, text in items]
    ways = [_original_id(w, renumbered) for w in col.bad_ways]
    problem = _bad_coordinates_problem(examples, len(col.bad_nodes), ways, col.n_bad_ways)
    raise InputFileError(p, problem)


# ------------------------------------------------------------------------- reading
def _unreadable(p: Path, exc: Exception) -> InputFileError:
    """The error for a file osmium cannot read."""
    import osmium

    if isinstance(exc, osmium.InvalidLocationError):
        return _coordinate_error(p, exc)
    return InputFileError(p, f"not a readable OpenStreetMap file ({exc})")


def _header_box(osm_file: Any, p: Path) -> tuple[float, float, float, float] | None:
    """The bounding box in the file's header, or None without a valid one.

    Raises
    ------
    InputFileError
        If the header cannot be read.
    """
    import osmium

    try:
        reader = osmium.io.Reader(osm_file, osmium.osm.NOTHING)
        try:
            box = reader.header().box()
        finally:
            reader.close()
    except (osmium.InvalidLocationError, RuntimeError, ValueError, OSError) as exc:
        raise _unreadable(p, exc) from exc
    if not box.valid():
        return None
    bl, tr = box.bottom_left, box.top_right
    return (float(bl.lon), float(bl.lat), float(tr.lon), float(tr.lat))


def _stream(
    osm_file: Any, p: Path, col: _Collector, progress: Callable[[int], None] | None
) -> None:
    """Feed every useful object of ``osm_file`` to ``col``.

    Raises
    ------
    InputFileError
        If the file is not valid OSM data.
    _NeedsNormalising
        If it must be renumbered or sorted first.
    """
    import osmium
    from osmium.filter import EntityFilter, KeyFilter
    from osmium.osm import AREA, NODE, WAY

    akeys = col.area_keys
    # Filters run in C++: Python only sees nodes and areas with a useful key, and ways
    # (whose node locations are checked: areas are built from them).
    keys = KeyFilter("highway", "waterway", "ford", *akeys)
    keys.enable_for(NODE | AREA)
    try:
        proc = (
            osmium.FileProcessor(osm_file)
            .with_locations()
            .with_areas(KeyFilter(*akeys))
            .with_filter(EntityFilter(WAY | AREA | NODE))
            .with_filter(keys)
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
    except (osmium.InvalidLocationError, RuntimeError, ValueError, OSError) as exc:
        if "out of order" in str(exc):
            raise _NeedsNormalising(str(exc)) from exc
        raise _unreadable(p, exc) from exc
    if progress is not None:
        progress(col.n_seen)


def _new_id(i: int, p: Path) -> int:
    """The id of object ``i`` in a renumbered copy: negative ``-k`` -> offset + k."""
    if not -_RENUMBER_OFFSET < i < _RENUMBER_OFFSET:
        raise InputFileError(
            p,
            f"id {i} is too large to read in a file that needs renumbering (negative or "
            f"unsorted ids): ids must lie within ±{_RENUMBER_OFFSET}",
        )
    return i if i >= 0 else _RENUMBER_OFFSET - i


def _original_id(i: int, renumbered: bool) -> int:
    """The file's id of an object with id ``i`` in the copy read (see :func:`_new_id`)."""
    return _RENUMBER_OFFSET - i if renumbered and i >= _RENUMBER_OFFSET else i


def _renumbered(obj: Any, p: Path) -> Any:
    """A mutable copy of an OSM object with its id and references renumbered."""
    import osmium

    oid = _new_id(obj.id, p)
    if isinstance(obj, osmium.osm.Node):
        return obj.replace(id=oid)
    if isinstance(obj, osmium.osm.Way):
        return obj.replace(id=oid, nodes=[_new_id(n.ref, p) for n in obj.nodes])
    members = [(m.type, _new_id(m.ref, p), m.role) for m in obj.members]
    return obj.replace(id=oid, members=members)


def _normalised_copy(p: Path, folder: Path) -> Path:
    """A copy of ``p`` in ``folder`` with positive ids only, sorted by type and id (PBF).

    Raises
    ------
    InputFileError
        If ``p`` is not readable OSM data, or has ids beyond ±2**61.
    """
    import osmium

    unsorted, out = folder / "renumbered.osm.pbf", folder / "sorted.osm.pbf"
    try:
        with osmium.SimpleWriter(str(unsorted)) as writer:
            for obj in osmium.FileProcessor(_osmium_file(p)):
                if isinstance(obj, osmium.osm.Node):
                    writer.add_node(_renumbered(obj, p))
                elif isinstance(obj, osmium.osm.Way):
                    writer.add_way(_renumbered(obj, p))
                else:
                    writer.add_relation(_renumbered(obj, p))
        merge = osmium.MergeInputReader()
        merge.add_file(str(unsorted))
        with osmium.SimpleWriter(str(out)) as writer:
            merge.apply(writer, simplify=True)
    except InputFileError:
        raise
    except (osmium.InvalidLocationError, RuntimeError, ValueError, OSError) as exc:
        raise _unreadable(p, exc) from exc
    return out


def _collect(
    p: Path, akeys: tuple[str, ...], progress: Callable[[int], None] | None
) -> tuple[_Collector, bool]:
    """Stream ``p`` (through a renumbered, sorted copy when it needs one).

    Returns
    -------
    collector : _Collector
    renumbered : bool
        Whether a copy was read (its ids map back with :func:`_original_id`). The
        progress count then goes on from the objects examined in the first pass.
    """
    import osmium

    col = _Collector(akeys)
    try:
        _stream(_osmium_file(p), p, col, progress)
        return col, False
    except _NeedsNormalising as why:
        log.info("%s: %s: reading a renumbered, sorted copy", p, why)
    seen = col.n_seen
    again = None if progress is None else (lambda n: progress(seen + n))
    with tempfile.TemporaryDirectory(prefix="trailblazer-osm-") as tmp:
        fixed = _normalised_copy(p, Path(tmp))
        col = _Collector(akeys)
        try:
            _stream(osmium.io.File(str(fixed), "pbf"), p, col, again)
        except _NeedsNormalising as exc:
            raise InputFileError(p, f"cannot be read even once sorted ({exc})") from None
    return col, True


def _frame(col: _Collector, box: Any, renumbered: bool) -> gpd.GeoDataFrame:
    """The GeoDataFrame (EPSG:4326) of the collected features intersecting ``box`` (if any).

    Ids of a renumbered copy are mapped back to the file's (:func:`_original_id`).
    """
    import geopandas as gpd
    import shapely

    wkbs = col.wkbs
    geoms = shapely.from_wkb(np.asarray(wkbs, dtype=object)) if wkbs else np.empty(0, object)
    keep = np.ones(len(geoms), dtype=bool)
    if box is not None and len(geoms):
        keep = shapely.intersects(geoms, box)
    idx = np.flatnonzero(keep)
    ids = np.asarray(col.ids, dtype=np.int64)
    if renumbered:
        ids = np.where(ids >= _RENUMBER_OFFSET, _RENUMBER_OFFSET - ids, ids)
    return gpd.GeoDataFrame(
        {
            "osm_type": np.asarray(col.types, dtype=object)[idx],
            "osm_id": ids[idx],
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
    """Read highways, waterways, coastlines, areas and fords from an OSM file.

    Parameters
    ----------
    path : path-like
        ``.osm``, ``.osm.gz``, ``.osm.bz2`` or ``.osm.pbf``. Negative ids (files
        saved by JOSM) and objects out of order are read as they are.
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
        OSM data (truncated, corrupt, another format), or if a node it uses
        has a coordinate that is not a number within ±90°/±180° (the message
        names the nodes and the ways that cannot be built).
    InputError
        If ``bbox_lonlat`` is empty or inverted.
    """
    p = Path(path)
    _check_file(p)
    box = _bbox_polygon(bbox_lonlat)
    akeys = tuple(dict.fromkeys(area_keys if area_keys is not None else DEFAULT_AREA_KEYS))
    header = _header_box(_osmium_file(p), p)
    col, renumbered = _collect(p, akeys, progress)
    _raise_for_bad_nodes(p, col, renumbered)
    frame = _frame(col, box, renumbered)
    if col.n_bad:
        log.info("%s: skipped %d features with missing nodes or broken rings", p, col.n_bad)
    log.debug("%s: %d OSM objects examined, %d features kept", p, col.n_seen, len(frame))
    bbox = None if bbox_lonlat is None else tuple(float(v) for v in bbox_lonlat)
    return OsmData(frame, p, bbox, header)  # type: ignore[arg-type]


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
    p = Path(path)
    _check_file(p)
    if use_header:
        box = _header_box(_osmium_file(p), p)
        if box is not None:
            return box
    feats = read_osm(p).features
    if len(feats) == 0:
        raise InputFileError(p, "holds no highways, waterways or areas: its extent is unknown")
    x0, y0, x1, y1 = (float(v) for v in feats.total_bounds)
    return (x0, y0, x1, y1)


def _object_array(items: list[Any]) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    out[:] = items
    return out
