"""Route exports: GeoJSON (RFC 7946), GeoPackage, CSV and KML.

A route is the GeoJSON FeatureCollection the planner writes, in WGS 84
longitude/latitude (RFC 7946 allows no other CRS):

* one ``LineString`` Feature with properties ``{"kind": "route", "cost", "length_m"}``,
* one ``LineString`` per leg with ``{"kind": "leg", "index": i, "cost", "length_m"}``,
* one ``Point`` per waypoint with ``{"kind": "waypoint", "index": i}``.

:func:`parse_route` checks that structure and turns it into arrays; the writers
take the route dict, and those writing projected coordinates (GeoPackage, CSV)
take the site's CRS (a UTM zone). Every writer is atomic (temporary name, then
rename) and returns the written path(s).

Examples
--------
>>> route = {"type": "FeatureCollection", "features": [
...     {"type": "Feature", "properties": {"kind": "route", "cost": 3.0, "length_m": 150.0},
...      "geometry": {"type": "LineString", "coordinates": [[11.5, 50.0], [11.502, 50.0]]}},
...     {"type": "Feature", "properties": {"kind": "waypoint", "index": 0},
...      "geometry": {"type": "Point", "coordinates": [11.5, 50.0]}}]}
>>> r = parse_route(route)
>>> r.lon.tolist(), r.waypoint_index.tolist(), r.cost
([11.5, 11.502], [0], 3.0)
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputError, InputFileError
from trailblazer.grid import parse_crs, transform_points, utm_crs_for_lonlat
from trailblazer.io.atomic import atomic_path, check_output

__all__ = [
    "Leg",
    "RouteGeometry",
    "parse_route",
    "read_route_geojson",
    "route_crs",
    "write_route_csv",
    "write_route_geojson",
    "write_route_gpkg",
    "write_route_kml",
]

PathLike = str | os.PathLike[str]
_WGS84 = "EPSG:4326"


@dataclass(frozen=True)
class Leg:
    """One leg of a route (between two consecutive waypoints).

    Attributes
    ----------
    index : int
        Leg number, 0-based (leg ``i`` joins waypoints ``i`` and ``i + 1``).
    lon, lat : ndarray of float64, shape (n,)
        Vertices in WGS 84 degrees.
    cost : float
        Accumulated cost along the leg (costmap units × metres, as the planner reports it).
    length_m : float
        Length in metres.
    """

    index: int
    lon: np.ndarray
    lat: np.ndarray
    cost: float
    length_m: float


@dataclass(frozen=True)
class RouteGeometry:
    """The parts of a route FeatureCollection as arrays (WGS 84 degrees).

    Attributes
    ----------
    lon, lat : ndarray of float64, shape (n,)
        Vertices of the whole route (the ``kind: route`` line, or the legs joined).
    cost, length_m : float
        Total cost and length (NaN when the route feature gives none).
    legs : tuple of Leg
        Legs ordered by index.
    waypoint_lon, waypoint_lat : ndarray of float64, shape (k,)
    waypoint_index : ndarray of int64, shape (k,)
        Waypoints ordered by index.
    """

    lon: np.ndarray
    lat: np.ndarray
    cost: float
    length_m: float
    legs: tuple[Leg, ...]
    waypoint_lon: np.ndarray
    waypoint_lat: np.ndarray
    waypoint_index: np.ndarray

    @property
    def centroid(self) -> tuple[float, float]:
        """Mean longitude and latitude of the route's vertices and waypoints."""
        lon = np.concatenate([self.lon, self.waypoint_lon])
        lat = np.concatenate([self.lat, self.waypoint_lat])
        return float(lon.mean()), float(lat.mean())


# --------------------------------------------------------------------------- parsing
def _coords(geom: Any, kind: str, what: str) -> np.ndarray:
    if not isinstance(geom, Mapping) or geom.get("type") != kind:
        raise InputError(f"{what}: expected a {kind} geometry, got "
                         f"{geom.get('type') if isinstance(geom, Mapping) else geom!r}")
    try:
        arr = np.asarray(geom["coordinates"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{what}: malformed coordinates ({exc})") from exc
    if kind == "Point":
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.shape[1] < 2 or arr.shape[0] < 1:
        raise InputError(f"{what}: coordinates must be [[lon, lat], ...], got shape {arr.shape}")
    if kind == "LineString" and arr.shape[0] < 2:
        raise InputError(f"{what}: a LineString needs at least two positions")
    lon, lat = arr[:, 0], arr[:, 1]
    if not (np.all(np.isfinite(arr[:, :2])) and np.all(np.abs(lon) <= 180)
            and np.all(np.abs(lat) <= 90)):
        raise InputError(f"{what}: coordinates are not WGS 84 longitude/latitude "
                         f"(RFC 7946); first is {arr[0, :2].tolist()}")
    return arr[:, :2]


def _number(props: Mapping[str, Any], key: str, what: str) -> float:
    v = props.get(key)
    if v is None:
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        raise InputError(f"{what}: property {key!r} is not a number: {v!r}") from None


def _index(props: Mapping[str, Any], what: str) -> int:
    v = props.get("index")
    if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
            or float(v) != int(v)):
        raise InputError(f"{what}: property 'index' must be an integer, got {v!r}")
    return int(v)


def parse_route(route: Mapping[str, Any]) -> RouteGeometry:
    """Check a route FeatureCollection and return its parts as arrays.

    Parameters
    ----------
    route : dict
        RFC 7946 FeatureCollection (see the module docstring).

    Returns
    -------
    RouteGeometry

    Raises
    ------
    InputError
        If it is not a FeatureCollection, a feature has the wrong geometry for
        its ``kind``, coordinates are not longitude/latitude, indices repeat, or
        there is neither a route line nor a leg.
    """
    if not isinstance(route, Mapping) or route.get("type") != "FeatureCollection":
        raise InputError("route: expected a GeoJSON FeatureCollection")
    feats = route.get("features")
    if not isinstance(feats, Sequence):
        raise InputError("route: 'features' is missing or not a list")
    line: np.ndarray | None = None
    cost = length = math.nan
    legs: list[Leg] = []
    wps: list[tuple[int, float, float]] = []
    for n, f in enumerate(feats):
        if not isinstance(f, Mapping) or f.get("type") != "Feature":
            raise InputError(f"route: feature {n} is not a GeoJSON Feature")
        props = f.get("properties") or {}
        kind = props.get("kind")
        what = f"route feature {n} ({kind})"
        if kind == "route":
            if line is not None:
                raise InputError("route: more than one feature of kind 'route'")
            line = _coords(f.get("geometry"), "LineString", what)
            cost, length = _number(props, "cost", what), _number(props, "length_m", what)
        elif kind == "leg":
            xy = _coords(f.get("geometry"), "LineString", what)
            legs.append(Leg(_index(props, what), xy[:, 0].copy(), xy[:, 1].copy(),
                            _number(props, "cost", what), _number(props, "length_m", what)))
        elif kind == "waypoint":
            xy = _coords(f.get("geometry"), "Point", what)
            wps.append((_index(props, what), float(xy[0, 0]), float(xy[0, 1])))
        # Features of other kinds (annotations) are carried through but not parsed.
    legs.sort(key=lambda leg: leg.index)
    wps.sort()
    for name, idx in (("leg", [g.index for g in legs]), ("waypoint", [w[0] for w in wps])):
        if len(set(idx)) != len(idx):
            raise InputError(f"route: {name} indices repeat: {idx}")
    if line is None:
        if not legs:
            raise InputError("route: no feature of kind 'route' or 'leg'")
        lon = np.concatenate([legs[0].lon] + [g.lon[1:] for g in legs[1:]])
        lat = np.concatenate([legs[0].lat] + [g.lat[1:] for g in legs[1:]])
        line = np.stack([lon, lat], axis=1)
        cost = float(sum(g.cost for g in legs))
        length = float(sum(g.length_m for g in legs))
    return RouteGeometry(
        lon=line[:, 0].copy(), lat=line[:, 1].copy(), cost=cost, length_m=length,
        legs=tuple(legs),
        waypoint_lon=np.array([w[1] for w in wps], dtype=np.float64),
        waypoint_lat=np.array([w[2] for w in wps], dtype=np.float64),
        waypoint_index=np.array([w[0] for w in wps], dtype=np.int64),
    )


def route_crs(route: Mapping[str, Any] | RouteGeometry, crs: Any = None) -> Any:
    """The CRS for projected exports: ``crs`` when given, else the UTM zone of the route."""
    if crs is not None:
        return parse_crs(crs, what="route export CRS")
    geom = route if isinstance(route, RouteGeometry) else parse_route(route)
    return utm_crs_for_lonlat(*geom.centroid)


def read_route_geojson(path: PathLike) -> dict[str, Any]:
    """Read a route GeoJSON file and check its structure (see :func:`parse_route`).

    Raises
    ------
    InputFileError
        If the file is missing, not JSON, or not a route FeatureCollection.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(p, "file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(p, f"cannot read as GeoJSON ({exc})") from exc
    try:
        parse_route(data)
    except InputError as exc:
        raise InputFileError(p, str(exc)) from exc
    out: dict[str, Any] = data
    return out


# --------------------------------------------------------------------------- writers
def write_route_geojson(route: Mapping[str, Any], path: PathLike, *,
                        overwrite: bool = False) -> Path:
    """Write the route as RFC 7946 GeoJSON (WGS 84 lon/lat, no ``crs`` member).

    Raises
    ------
    InputError
        If the route is malformed or holds non-finite numbers (JSON has no NaN).
    """
    parse_route(route)
    doc = {k: v for k, v in route.items() if k != "crs"}  # RFC 7946 removed "crs"
    try:
        text = json.dumps(doc, allow_nan=False, ensure_ascii=False, indent=1)
    except ValueError as exc:
        raise InputError(f"route: cannot be written as JSON ({exc})") from exc
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(text + "\n", encoding="utf-8")
    return Path(path)


def _projected(geom: RouteGeometry, crs: Any) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {"route": transform_points(geom.lon, geom.lat, _WGS84, crs),
           "waypoints": transform_points(geom.waypoint_lon, geom.waypoint_lat, _WGS84, crs)}
    for leg in geom.legs:
        out[f"leg{leg.index}"] = transform_points(leg.lon, leg.lat, _WGS84, crs)
    return out


def write_route_gpkg(route: Mapping[str, Any], path: PathLike, *, crs: Any = None,
                     overwrite: bool = False) -> Path:
    """Write the route as a GeoPackage in a projected CRS (the site's UTM zone).

    Layers: ``route`` (one LineString: cost, length_m), ``legs`` (one LineString
    per leg: index, cost, length_m) and ``waypoints`` (Points: index, lon, lat).

    Parameters
    ----------
    route : dict
        Route FeatureCollection (WGS 84).
    path : path-like
        Output ``.gpkg``.
    crs : CRS-like, optional
        Output CRS; default the UTM zone of the route's centre.
    overwrite : bool
    """
    import geopandas as gpd
    from shapely import linestrings, points

    geom = parse_route(route)
    out_crs = route_crs(geom, crs)
    xy = _projected(geom, out_crs)
    crs_wkt = out_crs.to_wkt()
    layers = {
        "route": gpd.GeoDataFrame(
            {"cost": [geom.cost], "length_m": [geom.length_m]},
            geometry=[linestrings(np.stack(xy["route"], axis=1))], crs=crs_wkt),
        "waypoints": gpd.GeoDataFrame(
            {"index": geom.waypoint_index, "lon": geom.waypoint_lon, "lat": geom.waypoint_lat},
            geometry=points(np.stack(xy["waypoints"], axis=1)) if geom.waypoint_index.size
            else [], crs=crs_wkt),
    }
    if geom.legs:
        layers["legs"] = gpd.GeoDataFrame(
            {"index": [g.index for g in geom.legs], "cost": [g.cost for g in geom.legs],
             "length_m": [g.length_m for g in geom.legs]},
            geometry=[linestrings(np.stack(xy[f"leg{g.index}"], axis=1)) for g in geom.legs],
            crs=crs_wkt)
    with atomic_path(path, overwrite) as tmp:
        tmp.unlink()  # GDAL must create the GeoPackage itself, not open an empty file
        for name, gdf in layers.items():
            gtype = "Point" if name == "waypoints" else "LineString"  # typed even when empty
            gdf.to_file(tmp, layer=name, driver="GPKG", engine="pyogrio", geometry_type=gtype)
    return Path(path)


def _csv_text(columns: Mapping[str, np.ndarray], fmt: Mapping[str, str]) -> str:
    import pandas as pd

    df = pd.DataFrame({k: np.asarray(v) for k, v in columns.items()})
    for k, f in fmt.items():
        df[k] = df[k].map(f.format)
    out: str = df.to_csv(index=False, lineterminator="\n")
    return out


def write_route_csv(route: Mapping[str, Any], path: PathLike, *, crs: Any = None,
                    waypoints_path: PathLike | None = None,
                    overwrite: bool = False) -> tuple[Path, Path]:
    """Write the route's vertices and its waypoints as two CSV tables.

    Route table columns: ``vertex, easting, northing, lon, lat, distance_m``
    (easting/northing in ``crs``, metres to 0.001; lon/lat in WGS 84 degrees to
    1e-8; ``distance_m`` the length along the route from its start, in ``crs``).
    Waypoint table columns: ``index, easting, northing, lon, lat``.

    Parameters
    ----------
    route : dict
        Route FeatureCollection.
    path : path-like
        Route table (``.csv``).
    crs : CRS-like, optional
        Projected CRS of easting/northing; default the route's UTM zone.
    waypoints_path : path-like, optional
        Waypoint table; default ``<stem>_waypoints.csv`` beside ``path``.
    overwrite : bool

    Returns
    -------
    (Path, Path)
        Route table, waypoint table.
    """
    geom = parse_route(route)
    out_crs = route_crs(geom, crs)
    if out_crs.is_geographic:
        raise InputError(f"CSV easting/northing need a projected CRS, got {out_crs.name!r}")
    p = Path(path)
    wp_path = Path(waypoints_path) if waypoints_path is not None else \
        p.with_name(f"{p.stem}_waypoints.csv")
    check_output(p, overwrite)
    check_output(wp_path, overwrite)
    xy = _projected(geom, out_crs)
    e, n = xy["route"]
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(e), np.diff(n)))])
    metres, degrees = "{:.3f}", "{:.8f}"
    route_text = _csv_text(
        {"vertex": np.arange(e.size), "easting": e, "northing": n, "lon": geom.lon,
         "lat": geom.lat, "distance_m": dist},
        {"easting": metres, "northing": metres, "lon": degrees, "lat": degrees,
         "distance_m": metres})
    we, wn = xy["waypoints"]
    wp_text = _csv_text(
        {"index": geom.waypoint_index, "easting": we, "northing": wn,
         "lon": geom.waypoint_lon, "lat": geom.waypoint_lat},
        {"easting": metres, "northing": metres, "lon": degrees, "lat": degrees})
    with contextlib.ExitStack() as stack:  # both files appear, or neither
        tmp_r = stack.enter_context(atomic_path(p, overwrite))
        tmp_w = stack.enter_context(atomic_path(wp_path, overwrite))
        tmp_r.write_text(route_text, encoding="utf-8")
        tmp_w.write_text(wp_text, encoding="utf-8")
    return p, wp_path


def _kml_coords(lon: np.ndarray, lat: np.ndarray) -> str:
    return " ".join(f"{x:.8f},{y:.8f},0" for x, y in zip(lon.tolist(), lat.tolist(),
                                                          strict=True))


def _fmt_len(m: float) -> str:
    if not math.isfinite(m):
        return "?"
    return f"{m / 1000:.2f} km" if m >= 1000 else f"{m:.0f} m"


def write_route_kml(route: Mapping[str, Any], path: PathLike, *, name: str = "Trailblazer route",
                    overwrite: bool = False) -> Path:
    """Write the route, its legs and numbered waypoints as KML 2.2 (for Google Earth).

    Coordinates are WGS 84 lon/lat, clamped to the ground.
    """
    geom = parse_route(route)
    ns = "http://www.opengis.net/kml/2.2"
    ET.register_namespace("", ns)

    def sub(parent: ET.Element, tag: str, text: str | None = None) -> ET.Element:
        el = ET.SubElement(parent, f"{{{ns}}}{tag}")
        if text is not None:
            el.text = text
        return el

    root = ET.Element(f"{{{ns}}}kml")
    doc = sub(root, "Document")
    sub(doc, "name", name)
    for sid, colour, width in (("route", "ff0000ff", "4"), ("leg", "ff00a5ff", "3")):
        style = sub(doc, "Style")
        style.set("id", sid)
        ls = sub(style, "LineStyle")
        sub(ls, "color", colour)  # KML colours are aabbggrr
        sub(ls, "width", width)
    pm = sub(doc, "Placemark")
    sub(pm, "name", "route")
    sub(pm, "description", f"length {_fmt_len(geom.length_m)}, cost {geom.cost:.6g}")
    sub(pm, "styleUrl", "#route")
    sub(sub(pm, "LineString"), "coordinates", _kml_coords(geom.lon, geom.lat))
    if geom.legs:
        folder = sub(doc, "Folder")
        sub(folder, "name", "legs")
        for leg in geom.legs:
            pm = sub(folder, "Placemark")
            sub(pm, "name", f"leg {leg.index}")
            sub(pm, "description", f"length {_fmt_len(leg.length_m)}, cost {leg.cost:.6g}")
            sub(pm, "styleUrl", "#leg")
            sub(sub(pm, "LineString"), "coordinates", _kml_coords(leg.lon, leg.lat))
    folder = sub(doc, "Folder")
    sub(folder, "name", "waypoints")
    for i, x, y in zip(geom.waypoint_index.tolist(), geom.waypoint_lon, geom.waypoint_lat,
                       strict=True):
        pm = sub(folder, "Placemark")
        sub(pm, "name", str(i))
        sub(sub(pm, "Point"), "coordinates", _kml_coords(np.array([x]), np.array([y])))
    tree = ET.ElementTree(root)
    ET.indent(tree, space=" ")
    with atomic_path(path, overwrite) as tmp:
        tree.write(tmp, encoding="utf-8", xml_declaration=True)
    return Path(path)
