"""Route exports: GeoJSON (RFC 7946), GeoPackage, CSV, KML and GPX.

A planned :class:`~trailblazer.planning.route.Route` becomes the route
FeatureCollection (:func:`route_features`, the layout
:mod:`trailblazer.io.route_geojson` documents and reads back); every other writer
takes that FeatureCollection, and those writing projected coordinates (GeoPackage,
CSV) take the site's CRS (a UTM zone). Every writer is atomic (temporary name,
then rename) and returns the written path(s).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputError
from trailblazer.grid import metres_per_unit
from trailblazer.io.atomic import atomic_path, check_output
from trailblazer.io.route_geojson import (
    RouteGeometry,
    format_length,
    parse_route,
    project_route,
    route_crs,
)
from trailblazer.planning.route import Route

__all__ = [
    "route_features",
    "route_waypoint_names",
    "write_route_csv",
    "write_route_geojson",
    "write_route_gpkg",
    "write_route_gpx",
    "write_route_kml",
]

PathLike = str | os.PathLike[str]

#: Decimal places of longitude/latitude (1e-7 degree is about 1 cm).
_DECIMALS = 7
#: Most points of the GPX ``<rte>`` by default: many GPS units (Garmin's) take 250 per route.
GPX_ROUTE_POINTS = 250


def _line(lonlat: np.ndarray) -> dict[str, Any]:
    coords = np.round(np.asarray(lonlat, dtype=np.float64), _DECIMALS).tolist()
    if len(coords) == 1:  # a LineString needs two positions
        coords = coords * 2
    return {"type": "LineString", "coordinates": coords}


def _point(lon: float, lat: float) -> dict[str, Any]:
    return {
        "type": "Point",
        "coordinates": [round(float(lon), _DECIMALS), round(float(lat), _DECIMALS)],
    }


def route_features(
    route: Route, *, names: list[str] | None = None, vehicle_waypoints: np.ndarray | None = None
) -> dict[str, Any]:
    """A GeoJSON FeatureCollection of a route.

    One LineString for the whole route (``kind: "route"``, ``cost``, ``length_m``), one per leg
    (``kind: "leg"``, ``index`` = ``leg`` (from 1), ``from``, ``to``, ``cost``, ``length_m``),
    the waypoints as Points where they were given (``kind: "waypoint"``, ``index``, ``name``,
    ``snapped``; a snapped waypoint at its new cell's centre) and, optionally, the simplified
    vehicle waypoints (``kind: "vehicle_waypoint"``).
    """
    k = len(route.waypoint_cells)
    names = names or [f"waypoint {i + 1}" for i in range(k)]
    feats: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "geometry": _line(route.lonlat),
            "properties": {
                "kind": "route",
                "cost": route.cost,
                "length_m": route.length_m,
                "legs": len(route.legs),
                "crs_of_costmap": route.grid.crs.to_string(),
            },
        }
    ]
    for i, leg in enumerate(route.legs):
        feats.append(
            {
                "type": "Feature",
                "geometry": _line(leg.lonlat),
                "properties": {
                    "kind": "leg",
                    "index": i + 1,
                    "leg": i + 1,
                    "from": names[i],
                    "to": names[i + 1],
                    "cost": leg.cost,
                    "length_m": leg.length_m,
                },
            }
        )
    lon, lat = route.waypoint_lonlat[:, 0], route.waypoint_lonlat[:, 1]
    snapped = {s.waypoint: s for s in route.snaps}
    for i in range(k):
        props: dict[str, Any] = {
            "kind": "waypoint",
            "index": i + 1,
            "name": names[i],
            "snapped": i in snapped,
        }
        if i in snapped:
            props["snap_distance_m"] = snapped[i].distance_m
        feats.append({"type": "Feature", "geometry": _point(lon[i], lat[i]), "properties": props})
    if vehicle_waypoints is not None:
        ll = route.lonlat[vehicle_waypoints]
        for j, (a, b) in enumerate(ll):
            feats.append(
                {
                    "type": "Feature",
                    "geometry": _point(a, b),
                    "properties": {"kind": "vehicle_waypoint", "index": j + 1},
                }
            )
    return {"type": "FeatureCollection", "features": feats}


# --------------------------------------------------------------------------- writers
def write_route_geojson(
    route: Route | Mapping[str, Any],
    path: PathLike,
    *,
    overwrite: bool = False,
    names: list[str] | None = None,
    vehicle_waypoints: np.ndarray | None = None,
) -> Path:
    """Write a route as RFC 7946 GeoJSON (WGS 84 lon/lat, no ``crs`` member), atomically.

    Parameters
    ----------
    route : Route or mapping
        A planned :class:`~trailblazer.planning.route.Route` (written as
        :func:`route_features`, with ``names`` and ``vehicle_waypoints``), or a route
        FeatureCollection read back (:func:`~trailblazer.io.route_geojson.read_route_geojson`).

    Raises
    ------
    InputError
        If the route is malformed or holds non-finite numbers (JSON has no NaN).
    """
    if isinstance(route, Route):
        route = route_features(route, names=names, vehicle_waypoints=vehicle_waypoints)
    parse_route(route)
    doc = {k: v for k, v in route.items() if k != "crs"}  # RFC 7946 removed "crs"
    try:
        text = json.dumps(doc, allow_nan=False, ensure_ascii=False, indent=1)
    except ValueError as exc:
        raise InputError(f"route: cannot be written as JSON ({exc})") from exc
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(text + "\n", encoding="utf-8")
    return Path(path)


def _projected(geom: RouteGeometry, crs: Any, what: str) -> Any:
    """:func:`~trailblazer.io.route_geojson.route_crs`, refused when geographic."""
    out_crs = route_crs(geom, crs)
    if out_crs.is_geographic:
        raise InputError(f"{what} need a projected CRS, got {out_crs.name!r}")
    return out_crs


def write_route_gpkg(
    route: Mapping[str, Any], path: PathLike, *, crs: Any = None, overwrite: bool = False
) -> Path:
    """Write the route as a GeoPackage in a projected CRS (the site's).

    Layers: ``route`` (one LineString: cost, length_m), ``legs`` (one LineString
    per leg: index, cost, length_m), ``waypoints`` (Points: index, name, lon, lat) and, for a
    route planned with ``--simplify``, ``vehicle_waypoints`` (Points: index, lon, lat).

    Parameters
    ----------
    route : dict
        Route FeatureCollection (WGS 84).
    path : path-like
        Output ``.gpkg``.
    crs : CRS-like, optional
        Output CRS; default the route's costmap's, else the UTM zone of the route's centre
        (:func:`~trailblazer.io.route_geojson.route_crs`).
    overwrite : bool
    """
    import geopandas as gpd
    from shapely import linestrings, points

    geom = parse_route(route)
    out_crs = _projected(geom, crs, "GeoPackage coordinates")
    xy = project_route(geom, out_crs)
    crs_wkt = out_crs.to_wkt()
    layers = {
        "route": gpd.GeoDataFrame(
            {"cost": [geom.cost], "length_m": [geom.length_m]},
            geometry=[linestrings(np.stack(xy["route"], axis=1))],
            crs=crs_wkt,
        ),
        "waypoints": gpd.GeoDataFrame(
            {
                "index": geom.waypoint_index,
                "name": route_waypoint_names(route, geom),
                "lon": geom.waypoint_lon,
                "lat": geom.waypoint_lat,
            },
            geometry=points(np.stack(xy["waypoints"], axis=1)) if geom.waypoint_index.size else [],
            crs=crs_wkt,
        ),
    }
    if geom.vehicle_lon.size:
        layers["vehicle_waypoints"] = gpd.GeoDataFrame(
            {
                "index": np.arange(1, geom.vehicle_lon.size + 1),
                "lon": geom.vehicle_lon,
                "lat": geom.vehicle_lat,
            },
            geometry=points(np.stack(xy["vehicle"], axis=1)),
            crs=crs_wkt,
        )
    if geom.legs:
        layers["legs"] = gpd.GeoDataFrame(
            {
                "index": [g.index for g in geom.legs],
                "cost": [g.cost for g in geom.legs],
                "length_m": [g.length_m for g in geom.legs],
            },
            geometry=[linestrings(np.stack(xy[f"leg{g.index}"], axis=1)) for g in geom.legs],
            crs=crs_wkt,
        )
    with atomic_path(path, overwrite) as tmp:
        tmp.unlink()  # GDAL must create the GeoPackage itself, not open an empty file
        for name, gdf in layers.items():
            gtype = "Point" if "waypoints" in name else "LineString"  # typed even when empty
            gdf.to_file(tmp, layer=name, driver="GPKG", engine="pyogrio", geometry_type=gtype)
    return Path(path)


def _csv_text(columns: Mapping[str, np.ndarray], fmt: Mapping[str, str]) -> str:
    import pandas as pd

    df = pd.DataFrame({k: np.asarray(v) for k, v in columns.items()})
    for k, f in fmt.items():
        df[k] = df[k].map(f.format)
    out: str = df.to_csv(index=False, lineterminator="\n")
    return out


#: CSV number formats: easting/northing/distance in metres to 1 mm, lon/lat in degrees to 1e-8.
_CSV_FORMATS = {
    "easting": "{:.3f}",
    "northing": "{:.3f}",
    "lon": "{:.8f}",
    "lat": "{:.8f}",
    "distance_m": "{:.3f}",
}


def _route_csv_text(geom: RouteGeometry, x: np.ndarray, y: np.ndarray, metres: float) -> str:
    """The route table: one row per vertex, with the distance along the route.

    Parameters
    ----------
    geom : RouteGeometry
        The parsed route (its lon/lat columns).
    x, y : ndarray
        The route's vertices in the output CRS (easting, northing).
    metres : float
        Metres per unit of that CRS (:func:`trailblazer.grid.metres_per_unit`): the
        distances are metres whatever the CRS's unit (a US-feet CRS gave feet).

    Returns
    -------
    str
        CSV text, columns ``vertex, easting, northing, lon, lat, distance_m``.
    """
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))]) * metres
    return _csv_text(
        {
            "vertex": np.arange(x.size),
            "easting": x,
            "northing": y,
            "lon": geom.lon,
            "lat": geom.lat,
            "distance_m": dist,
        },
        _CSV_FORMATS,
    )


def _waypoints_csv_text(geom: RouteGeometry, x: np.ndarray, y: np.ndarray, names: list[str]) -> str:
    """The waypoint table: one row per waypoint.

    Parameters
    ----------
    geom : RouteGeometry
        The parsed route (its waypoint indices and lon/lat).
    x, y : ndarray
        The waypoints in the output CRS (easting, northing).
    names : list of str
        The waypoints' names (:func:`route_waypoint_names`).

    Returns
    -------
    str
        CSV text, columns ``index, name, easting, northing, lon, lat``.
    """
    columns = {
        "index": geom.waypoint_index,
        "name": np.array(names, dtype=object),
        "easting": x,
        "northing": y,
        "lon": geom.waypoint_lon,
        "lat": geom.waypoint_lat,
    }
    return _csv_text(columns, {k: v for k, v in _CSV_FORMATS.items() if k in columns})


def write_route_csv(
    route: Mapping[str, Any],
    path: PathLike,
    *,
    crs: Any = None,
    waypoints_path: PathLike | None = None,
    overwrite: bool = False,
) -> tuple[Path, Path]:
    """Write the route's vertices and its waypoints as two CSV tables.

    Route table columns: ``vertex, easting, northing, lon, lat, distance_m``
    (easting/northing in ``crs``, in its unit to 0.001; lon/lat in WGS 84 degrees to
    1e-8; ``distance_m`` the length along the route from its start in ``crs``, in metres).
    Waypoint table columns: ``index, name, easting, northing, lon, lat``.

    Parameters
    ----------
    route : dict
        Route FeatureCollection.
    path : path-like
        Route table (``.csv``).
    crs : CRS-like, optional
        Projected CRS of easting/northing; default the route's costmap's, else its UTM zone
        (:func:`~trailblazer.io.route_geojson.route_crs`).
    waypoints_path : path-like, optional
        Waypoint table; default ``<stem>_waypoints.csv`` beside ``path``.
    overwrite : bool

    Returns
    -------
    (Path, Path)
        Route table, waypoint table.
    """
    geom = parse_route(route)
    out_crs = _projected(geom, crs, "CSV easting/northing")
    p = Path(path)
    wp_path = (
        Path(waypoints_path)
        if waypoints_path is not None
        else p.with_name(f"{p.stem}_waypoints.csv")
    )
    check_output(p, overwrite)
    check_output(wp_path, overwrite)
    xy = project_route(geom, out_crs)
    route_text = _route_csv_text(geom, *xy["route"], metres_per_unit(out_crs))
    wp_text = _waypoints_csv_text(geom, *xy["waypoints"], route_waypoint_names(route, geom))
    with contextlib.ExitStack() as stack:  # both files appear, or neither
        tmp_r = stack.enter_context(atomic_path(p, overwrite))
        tmp_w = stack.enter_context(atomic_path(wp_path, overwrite))
        tmp_r.write_text(route_text, encoding="utf-8")
        tmp_w.write_text(wp_text, encoding="utf-8")
    return p, wp_path


#: Characters XML 1.0 cannot hold at all (its ``Char`` production, section 2.2): C0 controls
#: but tab, newline and carriage return; lone surrogates; U+FFFE and U+FFFF.
_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def xml_text(text: str) -> str:
    """``text`` with each character XML 1.0 cannot hold replaced by U+FFFD (the Unicode
    replacement character), for the KML and GPX writers: a waypoint named ``"A\x0bB"``
    made files no XML reader opens. Escaping ``<&>`` is the XML library's.

    >>> xml_text("A\x0bB & C")
    'A\ufffdB & C'
    """
    return _NOT_XML.sub("\ufffd", text)


def _kml_coords(lon: np.ndarray, lat: np.ndarray) -> str:
    return " ".join(f"{x:.8f},{y:.8f},0" for x, y in zip(lon.tolist(), lat.tolist(), strict=True))


def write_route_kml(
    route: Mapping[str, Any],
    path: PathLike,
    *,
    name: str = "Trailblazer route",
    overwrite: bool = False,
) -> Path:
    """Write the route, its legs and its waypoints (named, else numbered from 1) as KML 2.2
    (for Google Earth), and a folder of its vehicle waypoints (``plan --simplify``) if any.

    Coordinates are WGS 84 lon/lat, clamped to the ground.
    """
    geom = parse_route(route)
    ns = "http://www.opengis.net/kml/2.2"
    ET.register_namespace("", ns)

    def sub(parent: ET.Element, tag: str, text: str | None = None) -> ET.Element:
        el = ET.SubElement(parent, f"{{{ns}}}{tag}")
        if text is not None:
            el.text = xml_text(text)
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
    sub(pm, "description", f"length {format_length(geom.length_m)}, cost {geom.cost:.6g}")
    sub(pm, "styleUrl", "#route")
    sub(sub(pm, "LineString"), "coordinates", _kml_coords(geom.lon, geom.lat))
    if geom.legs:
        folder = sub(doc, "Folder")
        sub(folder, "name", "legs")
        for leg in geom.legs:
            pm = sub(folder, "Placemark")
            sub(pm, "name", f"leg {leg.index}")
            sub(pm, "description", f"length {format_length(leg.length_m)}, cost {leg.cost:.6g}")
            sub(pm, "styleUrl", "#leg")
            sub(sub(pm, "LineString"), "coordinates", _kml_coords(leg.lon, leg.lat))

    def points(title: str, labels: list[str], lon: np.ndarray, lat: np.ndarray) -> None:
        folder = sub(doc, "Folder")
        sub(folder, "name", title)
        for label, x, y in zip(labels, lon, lat, strict=True):
            pm = sub(folder, "Placemark")
            sub(pm, "name", label)
            sub(sub(pm, "Point"), "coordinates", _kml_coords(np.array([x]), np.array([y])))

    points("waypoints", route_waypoint_names(route, geom), geom.waypoint_lon, geom.waypoint_lat)
    if geom.vehicle_lon.size:
        points("vehicle waypoints", _vehicle_labels(geom), geom.vehicle_lon, geom.vehicle_lat)
    tree = ET.ElementTree(root)
    ET.indent(tree, space=" ")
    with atomic_path(path, overwrite) as tmp:
        tree.write(tmp, encoding="utf-8", xml_declaration=True)
    return Path(path)


# --------------------------------------------------------------------------- GPX
#: Metres per radian on the sphere of the thinning's local projection (mean Earth radius).
_EARTH_RADIUS_M = 6_371_008.8


def route_waypoint_names(route: Mapping[str, Any], geom: RouteGeometry) -> list[str]:
    """Each waypoint's ``name`` property (in index order), else its number from 1."""
    names: dict[int, str] = {}
    for f in route["features"]:
        props = f.get("properties") or {}
        name = props.get("name")
        if props.get("kind") == "waypoint" and isinstance(name, str) and name.strip():
            names[int(props["index"])] = name.strip()  # parse_route checked the index
    return [names.get(i, str(n + 1)) for n, i in enumerate(geom.waypoint_index.tolist())]


#: A point of the GPX route: longitude, latitude and, for a waypoint, its name.
_RoutePoint = tuple[float, float, str | None]


def _local_xy(
    lon: np.ndarray, lat: np.ndarray, centre: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Degrees to metres, equirectangular about ``centre`` (across the antimeridian too)."""
    lon0, lat0 = centre
    ky = math.radians(1.0) * _EARTH_RADIUS_M
    kx = ky * math.cos(math.radians(lat0))
    return np.asarray((lon - lon0 + 180.0) % 360.0 - 180.0) * kx, np.asarray(lat) * ky


def _route_vertices(geom: RouteGeometry, names: list[str]) -> list[_RoutePoint]:
    """The line with the waypoints in it, each in its place along the line.

    With one leg between each pair of waypoints (as the planner writes a route), the legs
    joined, each leg's end vertices replaced by its waypoints; else the whole line with each
    waypoint in place of its nearest vertex at or after the previous waypoint's.
    """
    k = geom.waypoint_lon.size
    wps: list[_RoutePoint] = [
        (float(a), float(b), n)
        for a, b, n in zip(geom.waypoint_lon, geom.waypoint_lat, names, strict=True)
    ]
    if k >= 2 and len(geom.legs) == k - 1:  # leg i joins waypoints i and i + 1
        out = wps[:1]
        for leg, end in zip(geom.legs, wps[1:], strict=True):
            inner = zip(leg.lon[1:-1].tolist(), leg.lat[1:-1].tolist(), strict=True)
            out += [(a, b, None) for a, b in inner]
            out.append(end)
        return out
    x, y = _local_xy(geom.lon, geom.lat, geom.centroid)
    wx, wy = _local_xy(geom.waypoint_lon, geom.waypoint_lat, geom.centroid)
    at_vertex: dict[int, list[_RoutePoint]] = {}
    start = 0
    for j in range(k):
        start += int(np.argmin(np.hypot(x[start:] - wx[j], y[start:] - wy[j])))
        at_vertex.setdefault(start, []).append(wps[j])
    out = []
    for v, (a, b) in enumerate(zip(geom.lon.tolist(), geom.lat.tolist(), strict=True)):
        out += at_vertex.get(v, [(a, b, None)])
    return out


def _thinned(x: np.ndarray, y: np.ndarray, breaks: np.ndarray, tolerance: float) -> np.ndarray:
    """Vertices kept by Douglas–Peucker (shapely) on each piece between ``breaks``.

    Returns
    -------
    ndarray of int64
        Sorted vertex indices; every break is kept.
    """
    import shapely

    if tolerance <= 0.0:
        return np.arange(x.size)
    keep = [breaks[:1]]
    for a, b in zip(breaks[:-1].tolist(), breaks[1:].tolist(), strict=True):
        if b - a < 2:
            keep.append(np.array([b]))
            continue
        # The vertex number rides along as z: simplify keeps the coordinates it keeps.
        piece = shapely.linestrings(x[a : b + 1], y[a : b + 1], np.arange(a, b + 1.0))
        kept = shapely.get_coordinates(
            shapely.simplify(piece, tolerance, preserve_topology=False), include_z=True
        )[:, 2]
        keep.append(np.append(kept.astype(np.int64), b))
    return np.unique(np.concatenate(keep))


def _route_points(geom: RouteGeometry, names: list[str], max_points: int) -> list[_RoutePoint]:
    """The ``<rtept>``s: the line thinned to at most ``max_points``, through every waypoint.

    The line (:func:`_route_vertices`) is cut at the waypoints and each piece thinned by
    Douglas–Peucker, with a tolerance (metres) doubled until the count fits and then
    narrowed by bisection, so the route keeps as much of the line's shape as fits.
    """
    pts = _route_vertices(geom, names)
    x, y = _local_xy(np.array([p[0] for p in pts]), np.array([p[1] for p in pts]), geom.centroid)
    fixed = [i for i, p in enumerate(pts) if p[2] is not None]
    breaks = np.unique(np.array([0, len(pts) - 1, *fixed], dtype=np.int64))
    if breaks.size > max_points:
        raise InputError(
            f"route: its {geom.waypoint_lon.size} waypoints do not fit a GPX route of at most "
            f"{max_points} points (max_route_points)"
        )
    lo, hi = 0.0, 0.0
    kept = _thinned(x, y, breaks, hi)
    while kept.size > max_points:
        lo, hi = hi, max(2.0 * hi, 0.1)
        kept = _thinned(x, y, breaks, hi)
    for _ in range(12 if hi > 0.0 else 0):  # near the smallest tolerance that fits
        mid = 0.5 * (lo + hi)
        trial = _thinned(x, y, breaks, mid)
        if trial.size <= max_points:
            hi, kept = mid, trial
        else:
            lo = mid
    return [pts[i] for i in kept.tolist()]


def _vehicle_labels(geom: RouteGeometry) -> list[str]:
    """The names of a route's vehicle waypoints in the KML and GPX: ``v1``, ``v2``, ..."""
    return [f"v{j + 1}" for j in range(geom.vehicle_lon.size)]


def _vehicle_route(gx: Any, geom: RouteGeometry, name: str, deg: Callable[[float], float]) -> Any:
    """The GPX ``<rte>`` of a route's vehicle waypoints (``plan --simplify``), in order."""
    rte = gx.GPXRoute(name=f"{name} (vehicle waypoints)")
    for a, b, label in zip(geom.vehicle_lon, geom.vehicle_lat, _vehicle_labels(geom), strict=True):
        rte.points.append(gx.GPXRoutePoint(latitude=deg(b), longitude=deg(a), name=label))
    return rte


def _check_route_points(max_route_points: int) -> None:
    """Refuse a GPX route limit below 2 (a route's first and last point)."""
    if max_route_points < 2:
        raise InputError(
            f"max_route_points must be at least 2 (a route's first and last point), "
            f"got {max_route_points}"
        )


def write_route_gpx(
    route: Mapping[str, Any],
    path: PathLike,
    *,
    name: str = "Trailblazer route",
    max_route_points: int = GPX_ROUTE_POINTS,
    overwrite: bool = False,
) -> Path:
    """Write the route as GPX 1.1 (WGS 84) for handheld GPS units and phone apps, atomically.

    The file holds:

    * one ``<wpt>`` per waypoint, named by its ``name`` property or its number (``"1"``, ...),
    * one ``<rte>`` (``name``; its description gives length and cost) of at most
      ``max_route_points`` ``<rtept>``: the route's line thinned by Douglas–Peucker
      (shapely), each leg on its own so that the route runs through every waypoint (which
      takes its vertex's place, with its name) and starts and ends at the first and last,
    * one ``<trk>`` with one ``<trkseg>`` holding every vertex of the line: the exact path,
    * for a route planned with ``--simplify``, a second ``<rte>`` of its vehicle waypoints.

    A device that follows routes gets the sparse ``<rte>``, one that shows tracks the exact
    line. The limit defaults to 250 because many GPS units (Garmin's) take at most 250
    points per route and cut or refuse a longer one. Coordinates are rounded to 7 decimals
    (about 1 cm), like the GeoJSON's; the file has no timestamps, so the same route gives
    the same bytes.

    Parameters
    ----------
    route : dict
        Route FeatureCollection (WGS 84).
    path : path-like
        Output ``.gpx``.
    name : str
        Name of the file (metadata), the route and the track.
    max_route_points : int
        Most ``<rtept>`` of the route (at least 2).
    overwrite : bool

    Raises
    ------
    InputError
        If ``max_route_points`` is below 2 or below the number of waypoints, or the route
        is malformed.
    OutputExistsError
        If ``path`` exists and ``overwrite`` is false.
    """
    import gpxpy.gpx as gx

    _check_route_points(max_route_points)
    geom = parse_route(route)
    names = [xml_text(n) for n in route_waypoint_names(route, geom)]
    name = xml_text(name)

    def deg(v: float) -> float:
        return round(float(v), _DECIMALS)

    desc = f"length {format_length(geom.length_m)}, cost {geom.cost:.6g}"
    gpx = gx.GPX()
    gpx.creator = "Trailblazer"
    gpx.name, gpx.description = name, desc
    for wlon, wlat, wname in zip(geom.waypoint_lon, geom.waypoint_lat, names, strict=True):
        gpx.waypoints.append(gx.GPXWaypoint(latitude=deg(wlat), longitude=deg(wlon), name=wname))
    rte = gx.GPXRoute(name=name, description=desc)
    for rlon, rlat, rname in _route_points(geom, names, max_route_points):
        rte.points.append(gx.GPXRoutePoint(latitude=deg(rlat), longitude=deg(rlon), name=rname))
    gpx.routes.append(rte)
    if geom.vehicle_lon.size:  # plan --simplify's points, as a route of their own
        gpx.routes.append(_vehicle_route(gx, geom, name, deg))
    seg = gx.GPXTrackSegment()
    seg.points = [
        gx.GPXTrackPoint(latitude=deg(b), longitude=deg(a))
        for a, b in zip(geom.lon, geom.lat, strict=True)
    ]
    trk = gx.GPXTrack(name=name, description=desc)
    trk.segments.append(seg)
    gpx.tracks.append(trk)
    text = gpx.to_xml(version="1.1")
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(text + "\n", encoding="utf-8")
    return Path(path)
