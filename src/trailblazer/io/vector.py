"""GeoJSON documents out and GeoJSON polygons in (RFC 7946, WGS 84).

Files are written atomically (temporary name, then rename): a failure leaves no partial file.

Every GeoJSON reader of the package (polygons here, route files in
:mod:`trailblazer.io.route_geojson`, waypoints in :mod:`trailblazer.io.waypoints`)
parses through :func:`load_geojson` and checks coordinates with :func:`positions` and
:func:`check_lonlat`, so a damaged file gives an :class:`~trailblazer.errors.InputFileError`
naming it, never a traceback:

* a file over :data:`MAX_GEOJSON_BYTES` (2 GiB), or one whose parsing would need more memory
  than is available (about :data:`PARSE_BYTES_PER_BYTE` times its size), is refused before it
  is read;
* the text must be UTF-8 (RFC 7946; a byte order mark is tolerated), the JSON well formed, not
  nested deeper than Python's parser can follow (a legitimate GeoJSON is a dozen levels deep),
  and a JSON object;
* coordinates must be numbers (not strings, booleans or ``null``), finite, and longitude and
  latitude within ±180° and ±90° (:func:`check_lonlat`; waypoints in another CRS may skip it).

Examples
--------
>>> import tempfile, pathlib
>>> with tempfile.TemporaryDirectory() as d:
...     p = pathlib.Path(d) / "deep.geojson"
...     _ = p.write_text("[" * 100_000 + "]" * 100_000)
...     try:
...         load_geojson(p)
...     except InputFileError as exc:
...         print(exc.problem[:31])
nested too deeply to be GeoJSON
>>> positions([[11.5, 50.0], [11.6, 50.1, 400.0]], "line").tolist()
[[11.5, 50.0], [11.6, 50.1]]
"""

from __future__ import annotations

import json
import os
import re
import reprlib
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputError, InputFileError, ResourceError
from trailblazer.grid import parse_crs, transform_points
from trailblazer.io.atomic import atomic_path
from trailblazer.io.reading import read_input_bytes

__all__ = [
    "MAX_GEOJSON_BYTES",
    "PARSE_BYTES_PER_BYTE",
    "check_lonlat",
    "check_valid_polygon",
    "load_geojson",
    "positions",
    "read_polygons",
    "short_repr",
    "write_geojson",
]

#: Largest GeoJSON file read, in bytes (2 GiB): no route, waypoint list or set of obstacle
#: polygons needs more, and parsing one takes several times its size in memory.
MAX_GEOJSON_BYTES = 2 * 2**30
#: Memory parsing a GeoJSON file takes per byte of the file (measured: 4.5 for long coordinate
#: lists, 13 for many short ones; the text is held twice meanwhile).
PARSE_BYTES_PER_BYTE = 12

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict = 3, 4, 4
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 40, 40, 40


def short_repr(value: Any) -> str:
    """A repr short enough for an error message, whatever the size or depth of ``value``.

    >>> short_repr([[1.0, 2.0]] * 1000)
    '[[1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [1.0, 2.0], ...]'
    """
    return _REPR.repr(value)


def write_geojson(
    doc: dict[str, Any], path: str | os.PathLike[str], *, overwrite: bool = False
) -> Path:
    """Write a GeoJSON document atomically."""
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(json.dumps(doc, allow_nan=False), encoding="utf-8")
    return Path(path)


def _read_text(p: Path) -> str:
    """The UTF-8 text of a GeoJSON file, refused up front when too big to parse."""
    try:
        if not p.is_file():
            raise InputFileError(p, "file not found" if not p.exists() else "not a file")
    except OSError as exc:  # e.g. a folder on the way that may not be searched
        raise InputFileError.unreadable(p, exc) from exc
    raw = read_input_bytes(
        p,
        "GeoJSON file",
        PARSE_BYTES_PER_BYTE,
        "simplify or split the file, or free memory",
        (MAX_GEOJSON_BYTES, "(2 GiB) a GeoJSON file may have: simplify or split the file"),
    )
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputFileError(
            p,
            f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}): GeoJSON "
            "must be UTF-8 (RFC 7946); save the file as UTF-8",
        ) from None


def load_geojson(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a GeoJSON file into its top-level JSON object, checking only that much.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    dict

    Raises
    ------
    InputFileError
        Missing or unreadable file, over :data:`MAX_GEOJSON_BYTES`, not UTF-8, not JSON,
        nested too deeply, or not a JSON object.
    ResourceError
        When parsing it would need more memory than is available.
    """
    p = Path(path)
    text = _read_text(p)
    try:
        doc = json.loads(text)
    except RecursionError:
        raise InputFileError(
            p,
            "nested too deeply to be GeoJSON (arrays or objects within one another more than "
            "about a thousand levels deep): the file is damaged or not GeoJSON",
        ) from None
    except json.JSONDecodeError as exc:
        raise InputFileError(
            p,
            f"not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}): the file is "
            "truncated, damaged or not GeoJSON",
        ) from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise InputFileError(p, f"not valid JSON ({short_repr(str(exc))})") from None
    except MemoryError:
        raise ResourceError(
            f"{p}: ran out of memory parsing this GeoJSON file of {len(text):,} characters: "
            "simplify or split the file, or free memory"
        ) from None
    if not isinstance(doc, dict):
        raise InputFileError(
            p,
            f'a GeoJSON file holds a JSON object ({{"type": ...}}); this one holds a '
            f"{type(doc).__name__} ({short_repr(doc)})",
        )
    _check_unicode(p, text, doc)
    return doc


#: A JSON escape of a UTF-16 surrogate (``\ud800``): the only way JSON text that is valid
#: UTF-8 gives a string that is not valid Unicode (a lone surrogate, unless paired).
_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F][0-9a-fA-F]{2}")


def _check_unicode(p: Path, text: str, doc: Any) -> None:
    """Refuse strings holding a lone surrogate: every writer of them (UTF-8) fails later.

    A waypoint named ``"x\\ud800"`` passed the reader and made ``plan`` fail writing its
    route with an internal error. Only a file holding such an escape is checked whole.
    """
    if not _SURROGATE_ESCAPE.search(text):
        return
    try:
        json.dumps(doc, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError as exc:
        bad = exc.object[exc.start : exc.end]
        raise InputFileError(
            p,
            f"holds a lone UTF-16 surrogate (\\u{ord(bad[0]):04x}) in a string: not valid "
            "Unicode text, so no file can be written with it; the file is damaged",
        ) from None


def positions(coords: Any, what: str, *, point: bool = False) -> np.ndarray:
    """GeoJSON positions as a float64 ``(k, 2)`` array of ``(x, y)``.

    Parameters
    ----------
    coords : list
        ``[[x, y, ...], ...]`` (a LineString's or a ring's), or with ``point`` one position
        ``[x, y, ...]``; values after the second (elevation) are dropped.
    what : str
        What they belong to, for messages (``"feature 3"``).
    point : bool
        ``coords`` is one position (a Point's).

    Returns
    -------
    ndarray of float64, shape (k, 2)

    Raises
    ------
    InputError
        If they are not numbers in that shape, or not finite.
    """
    try:
        arr = np.asarray(coords)
    except (ValueError, TypeError, OverflowError, RecursionError):
        arr = _ragged(coords) if not point else np.empty(0, dtype=object)
    if point and arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if (
        arr.dtype.kind not in "iuf"
        or arr.ndim != 2
        or arr.shape[1] < 2
        or arr.shape[0] < 1
        or _has_bool(coords, point)
    ):
        shape = "[x, y]" if point else "[[x, y], ...]"
        raise InputError(f"{what}: coordinates must be numbers, {shape}; got {short_repr(coords)}")
    xy = arr[:, :2].astype(np.float64)
    bad = ~np.isfinite(xy).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"{what}: position {k} is not finite: {xy[k].tolist()}")
    return xy


def _has_bool(coords: Any, point: bool) -> bool:
    """Whether a list of positions holds a JSON ``true``/``false`` (numpy would take it as 1/0)."""
    if not isinstance(coords, list):
        return False
    rows = [coords] if point else coords
    return any(type(v) is bool for row in rows if isinstance(row, list) for v in row)


def _ragged(coords: Any) -> np.ndarray:
    """Positions of unequal lengths (some with an elevation) cut to ``[x, y]``, else empty."""
    if isinstance(coords, list) and all(isinstance(c, list) and len(c) >= 2 for c in coords):
        try:
            return np.asarray([c[:2] for c in coords])
        except (ValueError, TypeError, OverflowError, RecursionError):
            pass
    return np.empty(0, dtype=object)  # reported by the caller


def check_lonlat(xy: np.ndarray, what: str, advice: str = "") -> None:
    """Raise unless every ``(lon, lat)`` row lies within ±180° and ±90°.

    Parameters
    ----------
    xy : ndarray, shape (k, 2)
    what : str
        What they belong to, for the message.
    advice : str
        Appended to the message (e.g. which option gives another CRS).

    Raises
    ------
    InputError
        Naming the first position out of range.

    Examples
    --------
    >>> check_lonlat(np.array([[11.5, 50.0]]), "waypoint")
    >>> try:
    ...     check_lonlat(np.array([[11.5, 50.0], [681000.0, 5540000.0]]), "waypoint")
    ... except InputError as exc:
    ...     print(str(exc)[:69])
    waypoint: position 1, [681000.0, 5540000.0], is not WGS 84 longitude/
    """
    a = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    bad = ~((np.abs(a[:, 0]) <= 180.0) & (np.abs(a[:, 1]) <= 90.0))
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(
            f"{what}: position {k}, {a[k].tolist()}, is not WGS 84 longitude/latitude "
            f"(RFC 7946: longitude within ±180, latitude within ±90){advice}"
        )


def _geometries(p: Path, doc: dict[str, Any]) -> list[Any]:
    """The geometry objects of a FeatureCollection, a Feature or a bare geometry."""
    if doc.get("type") == "FeatureCollection":
        feats = doc.get("features") or []
        if not isinstance(feats, list):
            raise InputFileError(p, f"'features' is not a list: {short_repr(feats)}")
        return [f.get("geometry") if isinstance(f, dict) else None for f in feats]
    if doc.get("type") == "Feature":
        return [doc.get("geometry")]
    return [doc]


def _polygon_positions(g: dict[str, Any], what: str) -> np.ndarray:
    """All positions of a Polygon/MultiPolygon, checked to be numbers and lon/lat."""
    coords = g.get("coordinates")
    polys = [coords] if g.get("type") == "Polygon" else coords
    if not (isinstance(polys, list) and all(isinstance(c, list) for c in polys)):
        raise InputError(
            f"{what}: {g.get('type')} coordinates must be lists of rings of positions; got "
            f"{short_repr(coords)}"
        )
    rings = [ring for poly in polys for ring in poly]
    xy = [positions(r, f"{what}, ring {k}") for k, r in enumerate(rings)]
    out = np.concatenate(xy) if xy else np.empty((0, 2))
    check_lonlat(out, what)
    return out


def check_valid_polygon(poly: Any, what: str) -> None:
    """Refuse a polygon whose edges cross: the one rule of every area read (``update``'s
    polygons, ``serve``'s and a site's observations).

    Raises
    ------
    InputError
        Naming ``what`` and shapely's reason (``Self-intersection[x y]``, ...).
    """
    import shapely

    if not poly.is_valid:
        raise InputError(
            f"{what}: the polygon is not valid ({shapely.is_valid_reason(poly)}): its edges "
            "must not cross; redraw it"
        )


def read_polygons(path: str | os.PathLike[str], crs: Any = None) -> list[Any]:
    """Polygons of a GeoJSON file as shapely geometries in ``crs`` (default WGS 84 lon/lat).

    Raises
    ------
    InputFileError
        Unreadable file (see :func:`load_geojson`), bad coordinates (not numbers, not
        finite, not longitude/latitude), a polygon shapely cannot build or that is not valid
        (edges that cross), or no non-empty Polygon/MultiPolygon features.
    """
    import shapely
    from shapely.geometry import shape

    p = Path(path)
    geoms = _geometries(p, load_geojson(p))
    out = []
    for i, g in enumerate(geoms):
        if not isinstance(g, dict) or g.get("type") not in ("Polygon", "MultiPolygon"):
            continue
        try:
            _polygon_positions(g, f"feature {i}")
            poly = shape(g)
        except InputError as exc:
            raise InputFileError(p, str(exc)) from None
        except Exception as exc:  # shapely raises several types on malformed input
            raise InputFileError(p, f"feature {i}: bad polygon ({short_repr(str(exc))})") from exc
        try:
            check_valid_polygon(poly, f"feature {i}")
        except InputError as exc:
            raise InputFileError(p, str(exc)) from None
        if not poly.is_empty:
            out.append(poly)
    if not out:
        raise InputFileError(p, "no (non-empty) Polygon or MultiPolygon features in the file")
    if crs is not None and parse_crs(crs) != parse_crs("EPSG:4326"):

        def _tr(xy: np.ndarray) -> np.ndarray:
            return np.stack(transform_points(xy[:, 0], xy[:, 1], "EPSG:4326", crs), axis=1)

        out = [shapely.transform(g, _tr) for g in out]
    return out
