"""Reading waypoint files (CSV or GeoJSON).

* CSV with a header: columns ``x,y`` (coordinates in the costmap's CRS, or in an explicitly
  given CRS) or ``lon,lat`` (WGS 84). An optional ``name`` column names the waypoints.
* GeoJSON (RFC 7946, WGS 84 longitude/latitude): Point features in order, or the vertices of a
  single LineString; a ``name`` property names a waypoint. A route written by
  ``trailblazer plan`` (features of ``kind`` route, leg and waypoint) gives its waypoints.
  Several LineStrings, a LineString beside Points, or a feature of another geometry, is an
  error.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputError, InputFileError
from trailblazer.grid import parse_crs
from trailblazer.io.vector import check_lonlat, load_geojson, positions, short_repr

__all__ = ["Waypoints", "read_waypoints"]


@dataclass(frozen=True)
class Waypoints:
    """Waypoints read from a file.

    Attributes
    ----------
    xy : ndarray of float64, shape (K, 2)
        ``(x, y)`` or ``(lon, lat)``.
    crs : pyproj.CRS or None
        Their CRS; None means "the costmap's CRS" (CSV ``x,y`` without an explicit CRS).
    names : list of str
    """

    xy: np.ndarray
    crs: Any
    names: list[str]


def read_waypoints(path: str | os.PathLike[str], crs: Any = None) -> Waypoints:
    """Read waypoints from a ``.csv`` or ``.geojson``/``.json`` file.

    Parameters
    ----------
    path : path-like
    crs : CRS-like, optional
        CRS of CSV ``x,y`` columns (default: the costmap's) or of a legacy non-WGS 84 GeoJSON.

    Raises
    ------
    InputFileError
        Missing/unreadable file, unknown columns, non-numeric or non-finite coordinates,
        longitude/latitude out of range, no points; for GeoJSON also a file too big, not
        UTF-8, not JSON or nested too deeply (:func:`~trailblazer.io.vector.load_geojson`).
    ResourceError
        When parsing a GeoJSON file would need more memory than is available.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileError(p, "waypoint file does not exist" if not p.exists() else "not a file")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        wp = _read_csv(p, crs)
    elif suffix in (".geojson", ".json"):
        wp = _read_geojson(p, crs)
    else:
        raise InputFileError(p, "waypoints must be a .csv or .geojson file")
    if len(wp.xy) == 0:
        raise InputFileError(p, "no waypoints in the file")
    return wp


def _num(p: Path, value: str | None, row: int, col: str) -> float:
    try:
        v = float(value if value is not None else "missing")
    except ValueError:
        raise InputFileError(p, f"row {row}: {col} = {short_repr(value)} is not a number") from None
    if not math.isfinite(v):
        raise InputFileError(p, f"row {row}: {col} = {short_repr(value)} is not finite")
    return v


def _read_csv(p: Path, crs: Any) -> Waypoints:
    try:
        with p.open(newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            header = [c for c in (reader.fieldnames or []) if c is not None]
            fields = [c.strip().lower() for c in header]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputFileError(p, f"cannot read as CSV ({exc})") from exc
    if not rows:
        raise InputFileError(p, "no waypoints in the file")
    keymap = {k.strip().lower(): k for k in header}
    if "x" in fields and "y" in fields:
        kx, ky, out_crs = (
            keymap["x"],
            keymap["y"],
            (parse_crs(crs, what="--waypoints-crs") if crs is not None else None),
        )
    elif "lon" in fields and "lat" in fields:
        kx, ky, out_crs = keymap["lon"], keymap["lat"], parse_crs("EPSG:4326")
    else:
        raise InputFileError(p, f"CSV needs columns x,y or lon,lat; it has {short_repr(fields)}")
    xy = np.array(
        [[_num(p, r[kx], i + 2, "x"), _num(p, r[ky], i + 2, "y")] for i, r in enumerate(rows)],
        dtype=np.float64,
    )
    if out_crs is not None and out_crs.is_geographic:
        bad = (np.abs(xy[:, 0]) > 180) | (np.abs(xy[:, 1]) > 90)
        if bad.any():
            raise InputFileError(
                p, f"row {int(np.argmax(bad)) + 2}: longitude/latitude out of range"
            )
    kn = keymap.get("name")
    names = [_name(r.get(kn) if kn else None, i) for i, r in enumerate(rows)]
    return Waypoints(xy, out_crs, names)


def _name(given: str | None, i: int) -> str:
    """Waypoint ``i``'s name: ``given`` without its outer white space, else ``waypoint i+1``
    (a blank name stayed blank in the route file and its legs, a number in the exports)."""
    name = (given or "").strip()
    return name or f"waypoint {i + 1}"


def _feature_points(f: Any, what: str, lonlat: bool) -> tuple[np.ndarray, list[str]]:
    """The waypoints of one GeoJSON Feature: its Point, or its LineString's vertices."""
    if not isinstance(f, dict):
        raise InputError(f"{what}: not a GeoJSON Feature object: {short_repr(f)}")
    geom = f.get("geometry") or {}
    props = f.get("properties") or {}
    if not isinstance(geom, dict) or not isinstance(props, dict):
        raise InputError(f"{what}: 'geometry' and 'properties' must be objects (or null)")
    kind = geom.get("type")
    if kind not in ("Point", "LineString"):
        raise InputError(
            f"{what}: a {kind or 'feature without geometry'} is not a waypoint; give Point "
            "features or one LineString"
        )
    xy = positions(geom.get("coordinates"), what, point=kind == "Point")
    if lonlat:
        check_lonlat(xy, what, "; give --waypoints-crs for a legacy file in another CRS")
    if kind == "LineString":
        return xy, [""] * len(xy)
    name = props.get("name")
    return xy, [name if isinstance(name, str) else "" if name is None else short_repr(name)]


def _read_geojson(p: Path, crs: Any) -> Waypoints:
    doc = load_geojson(p)
    if doc.get("type") == "FeatureCollection":
        feats = doc.get("features") or []
    elif doc.get("type") == "Feature":
        feats = [doc]
    else:
        raise InputFileError(p, "GeoJSON must be a FeatureCollection or a Feature")
    if not isinstance(feats, list):
        raise InputFileError(p, f"'features' is not a list: {short_repr(feats)}")
    out_crs = parse_crs(crs if crs is not None else "EPSG:4326", what="--waypoints-crs")
    if _is_route(feats):  # a route file: its waypoints, not the vertices of its legs
        feats = [f for f in feats if _kind(f) == "waypoint"]
    parts: list[tuple[np.ndarray, list[str]]] = []
    try:
        for i, f in enumerate(feats):
            parts.append(_feature_points(f, f"feature {i}", out_crs.is_geographic))
    except InputError as exc:
        raise InputFileError(p, str(exc)) from None
    lines = sum(1 for f in feats if (f.get("geometry") or {}).get("type") == "LineString")
    if lines > 1 or (lines and len(feats) > 1):
        # a Point beside a LineString was read as their points in file order: rarely meant
        n = len(feats) - 1
        what = f"{lines} LineStrings" if lines > 1 else f"a LineString beside {n} Point(s)"
        raise InputFileError(p, f"{what}: give Point features, or the waypoints as one LineString")
    xy = np.concatenate([c[0] for c in parts]) if parts else np.empty((0, 2))
    names = [_name(n, k) for k, n in enumerate(m for c in parts for m in c[1])]
    return Waypoints(xy, out_crs, names)


#: The ``kind`` of the features of a route file (:mod:`trailblazer.export.route`);
#: ``vehicle_waypoint``: the sparse points of ``plan --simplify``.
ROUTE_KINDS = frozenset({"route", "leg", "waypoint", "vehicle_waypoint"})


def _is_route(features: list[Any]) -> bool:
    """Whether GeoJSON features are a route written by ``trailblazer plan`` (see
    :mod:`trailblazer.export.route`): its features carry a ``kind`` of :data:`ROUTE_KINDS`,
    waypoints among them."""
    kinds = {_kind(f) for f in features} - {None}
    return "waypoint" in kinds and kinds <= ROUTE_KINDS


def _kind(feature: Any) -> str | None:
    """A Feature's ``kind`` property if it is a string (else None, as for a non-Feature)."""
    props = feature.get("properties") if isinstance(feature, dict) else None
    kind = props.get("kind") if isinstance(props, dict) else None
    return kind if isinstance(kind, str) else None
