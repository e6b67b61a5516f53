"""GeoJSON output of routes and points, and GeoJSON polygon input (RFC 7946, WGS 84).

Files are written atomically (temporary name, then rename): a failure leaves no partial file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trailblazer.errors import InputFileError
from trailblazer.grid import parse_crs, transform_points
from trailblazer.io.atomic import atomic_path

if TYPE_CHECKING:
    from trailblazer.planning.route import Route

__all__ = ["route_features", "write_geojson", "write_route_geojson", "read_polygons"]

#: Decimal places of longitude/latitude (1e-7 degree is about 1 cm).
_DECIMALS = 7


def _line(lonlat: np.ndarray) -> dict[str, Any]:
    coords = np.round(np.asarray(lonlat, dtype=np.float64), _DECIMALS).tolist()
    if len(coords) == 1:  # a LineString needs two positions
        coords = coords * 2
    return {"type": "LineString", "coordinates": coords}


def _point(lon: float, lat: float) -> dict[str, Any]:
    return {"type": "Point", "coordinates": [round(float(lon), _DECIMALS),
                                             round(float(lat), _DECIMALS)]}


def route_features(route: Route, *, names: list[str] | None = None,
                   vehicle_waypoints: np.ndarray | None = None) -> dict[str, Any]:
    """A GeoJSON FeatureCollection of a route.

    One LineString for the whole route (``kind: "route"``, ``cost``, ``length_m``), one per leg
    (``kind: "leg"``, ``index`` = ``leg`` (from 1), ``from``, ``to``, ``cost``, ``length_m``),
    the waypoints as Points where they were given (``kind: "waypoint"``, ``index``, ``name``,
    ``snapped``; a snapped waypoint at its new cell's centre) and, optionally, the simplified
    vehicle waypoints (``kind: "vehicle_waypoint"``).
    """
    k = len(route.waypoint_cells)
    names = names or [f"waypoint {i + 1}" for i in range(k)]
    feats: list[dict[str, Any]] = [{
        "type": "Feature", "geometry": _line(route.lonlat),
        "properties": {"kind": "route", "cost": route.cost, "length_m": route.length_m,
                       "legs": len(route.legs), "crs_of_costmap": route.grid.crs.to_string()},
    }]
    for i, leg in enumerate(route.legs):
        feats.append({"type": "Feature", "geometry": _line(leg.lonlat),
                      "properties": {"kind": "leg", "index": i + 1, "leg": i + 1,
                                     "from": names[i],
                                     "to": names[i + 1], "cost": leg.cost,
                                     "length_m": leg.length_m}})
    lon, lat = route.waypoint_lonlat[:, 0], route.waypoint_lonlat[:, 1]
    snapped = {s.waypoint: s for s in route.snaps}
    for i in range(k):
        props: dict[str, Any] = {"kind": "waypoint", "index": i + 1, "name": names[i],
                                 "snapped": i in snapped}
        if i in snapped:
            props["snap_distance_m"] = snapped[i].distance_m
        feats.append({"type": "Feature", "geometry": _point(lon[i], lat[i]), "properties": props})
    if vehicle_waypoints is not None:
        ll = route.lonlat[vehicle_waypoints]
        for j, (a, b) in enumerate(ll):
            feats.append({"type": "Feature", "geometry": _point(a, b),
                          "properties": {"kind": "vehicle_waypoint", "index": j + 1}})
    return {"type": "FeatureCollection", "features": feats}


def write_geojson(doc: dict[str, Any], path: str | os.PathLike[str], *, overwrite: bool = False
                  ) -> Path:
    """Write a GeoJSON document atomically."""
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(json.dumps(doc, allow_nan=False), encoding="utf-8")
    return Path(path)


def write_route_geojson(route: Route, path: str | os.PathLike[str], *, overwrite: bool = False,
                        names: list[str] | None = None,
                        vehicle_waypoints: np.ndarray | None = None) -> Path:
    """Write a route as GeoJSON (see :func:`route_features`) atomically."""
    return write_geojson(route_features(route, names=names, vehicle_waypoints=vehicle_waypoints),
                         path, overwrite=overwrite)


def read_polygons(path: str | os.PathLike[str], crs: Any = None) -> list[Any]:
    """Polygons of a GeoJSON file as shapely geometries in ``crs`` (default WGS 84 lon/lat).

    Raises
    ------
    InputFileError
        Unreadable file or no Polygon/MultiPolygon features.
    """
    import shapely
    from shapely.geometry import shape

    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(p, f"cannot read as GeoJSON ({exc})") from exc
    if doc.get("type") == "FeatureCollection":
        geoms = [f.get("geometry") for f in doc.get("features") or []]
    elif doc.get("type") == "Feature":
        geoms = [doc.get("geometry")]
    else:
        geoms = [doc]
    out = []
    for i, g in enumerate(geoms):
        if not g or g.get("type") not in ("Polygon", "MultiPolygon"):
            continue
        try:
            out.append(shape(g))
        except Exception as exc:  # shapely raises several types on malformed input
            raise InputFileError(p, f"feature {i}: bad polygon ({exc})") from exc
    if not out:
        raise InputFileError(p, "no Polygon features in the file")
    if crs is not None and parse_crs(crs) != parse_crs("EPSG:4326"):
        def _tr(xy: np.ndarray) -> np.ndarray:
            return np.stack(transform_points(xy[:, 0], xy[:, 1], "EPSG:4326", crs), axis=1)

        out = [shapely.transform(g, _tr) for g in out]
    return out
