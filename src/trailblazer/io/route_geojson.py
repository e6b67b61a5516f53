"""The route file: a GeoJSON FeatureCollection (RFC 7946, WGS 84 lon/lat), read back.

A route as the planner writes it (:func:`trailblazer.export.route.route_features`):

* one ``LineString`` Feature with properties ``{"kind": "route", "cost", "length_m"}``,
* one ``LineString`` per leg with ``{"kind": "leg", "index": i, "cost", "length_m"}``,
* one ``Point`` per waypoint with ``{"kind": "waypoint", "index": i}``.

The writer numbers legs and waypoints from 1; any integers in order read back.

:func:`parse_route` checks that structure and turns it into a :class:`RouteGeometry`
(arrays in WGS 84 degrees), the shape every exporter and picture reads.

Examples
--------
>>> route = {"type": "FeatureCollection", "features": [
...     {"type": "Feature", "properties": {"kind": "route", "cost": 3.0, "length_m": 150.0},
...      "geometry": {"type": "LineString", "coordinates": [[11.5, 50.0], [11.502, 50.0]]}},
...     {"type": "Feature", "properties": {"kind": "waypoint", "index": 1},
...      "geometry": {"type": "Point", "coordinates": [11.5, 50.0]}}]}
>>> r = parse_route(route)
>>> r.lon.tolist(), r.waypoint_index.tolist(), r.cost
([11.5, 11.502], [1], 3.0)
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import CRSError, InputError, InputFileError
from trailblazer.grid import (
    MAX_SCALE_ERROR,
    parse_crs,
    scale_error,
    transform_points,
    utm_crs_for_lonlat,
)
from trailblazer.io.vector import check_lonlat, load_geojson, positions, short_repr

__all__ = [
    "ROUTE_CRS",
    "Leg",
    "RouteGeometry",
    "format_length",
    "parse_route",
    "project_route",
    "read_route_geojson",
    "route_crs",
]

PathLike = str | os.PathLike[str]
#: CRS of every route file's coordinates (RFC 7946: WGS 84 longitude/latitude).
ROUTE_CRS = "EPSG:4326"


@dataclass(frozen=True)
class Leg:
    """One leg of a route (between two consecutive waypoints).

    Attributes
    ----------
    index : int
        Leg number as the file gives it (the writer's are 1-based: leg ``i`` joins
        waypoints ``i`` and ``i + 1``).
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
    costmap_crs : str or None
        The CRS of the costmap it was planned on (the route feature's ``crs_of_costmap``,
        which ``trailblazer plan`` records), if the file names one.
    vehicle_lon, vehicle_lat : ndarray of float64, shape (m,)
        The sparse vehicle waypoints of ``plan --simplify`` (``kind: vehicle_waypoint``) in
        index order; empty when the route has none.
    """

    lon: np.ndarray
    lat: np.ndarray
    cost: float
    length_m: float
    legs: tuple[Leg, ...]
    waypoint_lon: np.ndarray
    waypoint_lat: np.ndarray
    waypoint_index: np.ndarray
    costmap_crs: str | None = None
    vehicle_lon: np.ndarray = field(default_factory=lambda: np.empty(0))
    vehicle_lat: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def centroid(self) -> tuple[float, float]:
        """Mean longitude and latitude of the route's vertices and waypoints."""
        lon = np.concatenate([self.lon, self.waypoint_lon])
        lat = np.concatenate([self.lat, self.waypoint_lat])
        return float(lon.mean()), float(lat.mean())


# --------------------------------------------------------------------------- parsing
def _coords(geom: Any, kind: str, what: str) -> np.ndarray:
    if not isinstance(geom, Mapping) or geom.get("type") != kind:
        got = geom.get("type") if isinstance(geom, Mapping) else geom
        raise InputError(f"{what}: expected a {kind} geometry, got {short_repr(got)}")
    xy = positions(geom.get("coordinates"), what, point=kind == "Point")
    if kind == "LineString" and xy.shape[0] < 2:
        raise InputError(f"{what}: a LineString needs at least two positions")
    check_lonlat(xy, what)
    return xy


def _number(props: Mapping[str, Any], key: str, what: str) -> float:
    v = props.get(key)
    if v is None:
        return math.nan
    try:
        if isinstance(v, bool):
            raise TypeError
        return float(v)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{what}: property {key!r} is not a number: {short_repr(v)}") from None


def _index(props: Mapping[str, Any], what: str) -> int:
    v = props.get("index")
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**31:
        raise InputError(f"{what}: property 'index' must be an integer from 0, got {short_repr(v)}")
    return v


def _feature_props(f: Any, n: int) -> tuple[Mapping[str, Any], Any, str]:
    """A route feature's properties, its ``kind`` and how messages name it."""
    if not isinstance(f, Mapping) or f.get("type") != "Feature":
        raise InputError(f"route: feature {n} is not a GeoJSON Feature")
    props = f.get("properties") or {}
    if not isinstance(props, Mapping):
        raise InputError(f"route: feature {n}: 'properties' is not an object")
    kind = props.get("kind")
    name = kind[:40] if isinstance(kind, str) else short_repr(kind)
    return props, kind, f"route feature {n} ({name})"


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
    if not isinstance(feats, Sequence) or isinstance(feats, str):
        raise InputError("route: 'features' is missing or not a list")
    line: np.ndarray | None = None
    cost = length = math.nan
    costmap_crs: str | None = None
    legs: list[Leg] = []
    wps: list[tuple[int, float, float]] = []
    vehicle: list[tuple[int, float, float]] = []
    for n, f in enumerate(feats):
        props, kind, what = _feature_props(f, n)
        if kind == "route":
            if line is not None:
                raise InputError("route: more than one feature of kind 'route'")
            line = _coords(f.get("geometry"), "LineString", what)
            cost, length = _number(props, "cost", what), _number(props, "length_m", what)
            named = props.get("crs_of_costmap")
            costmap_crs = named if isinstance(named, str) and named.strip() else None
        elif kind == "leg":
            xy = _coords(f.get("geometry"), "LineString", what)
            legs.append(
                Leg(
                    _index(props, what),
                    xy[:, 0].copy(),
                    xy[:, 1].copy(),
                    _number(props, "cost", what),
                    _number(props, "length_m", what),
                )
            )
        elif kind in ("waypoint", "vehicle_waypoint"):
            xy = _coords(f.get("geometry"), "Point", what)
            point = (_index(props, what), float(xy[0, 0]), float(xy[0, 1]))
            (wps if kind == "waypoint" else vehicle).append(point)
        # Features of other kinds (annotations) are carried through but not parsed.
    legs.sort(key=lambda leg: leg.index)
    wps.sort()
    vehicle.sort()
    for name, idx in (
        ("leg", [g.index for g in legs]),
        ("waypoint", [w[0] for w in wps]),
        ("vehicle waypoint", [v[0] for v in vehicle]),
    ):
        if len(set(idx)) != len(idx):
            raise InputError(f"route: {name} indices repeat: {short_repr(idx)}")
    if line is None:
        if not legs:
            raise InputError("route: no feature of kind 'route' or 'leg'")
        lon = np.concatenate([legs[0].lon] + [g.lon[1:] for g in legs[1:]])
        lat = np.concatenate([legs[0].lat] + [g.lat[1:] for g in legs[1:]])
        line = np.stack([lon, lat], axis=1)
        cost = float(sum(g.cost for g in legs))
        length = float(sum(g.length_m for g in legs))
    return RouteGeometry(
        lon=line[:, 0].copy(),
        lat=line[:, 1].copy(),
        cost=cost,
        length_m=length,
        legs=tuple(legs),
        waypoint_lon=np.array([w[1] for w in wps], dtype=np.float64),
        waypoint_lat=np.array([w[2] for w in wps], dtype=np.float64),
        waypoint_index=np.array([w[0] for w in wps], dtype=np.int64),
        costmap_crs=costmap_crs,
        vehicle_lon=np.array([v[1] for v in vehicle], dtype=np.float64),
        vehicle_lat=np.array([v[2] for v in vehicle], dtype=np.float64),
    )


def route_crs(route: Mapping[str, Any] | RouteGeometry, crs: Any = None) -> Any:
    """The CRS for projected exports: ``crs`` when given, else the route's costmap's.

    Without ``crs``, the CRS the route file names as its costmap's (``crs_of_costmap``) is
    taken when it is projected and true to scale at the route, so that the CSV's and
    GeoPackage's coordinates are those of the site's other files (the Nav2 map frame among
    them: ``export all`` uses the costmap's CRS); else the UTM zone of the route's centre.

    Raises
    ------
    CRSError
        If ``crs`` is unknown, or projected but more than
        :data:`~trailblazer.grid.MAX_SCALE_ERROR` off true scale at the route (Web Mercator:
        the exports' lengths and distances would not be metres on the ground).
    """
    geom = route if isinstance(route, RouteGeometry) else parse_route(route)
    utm = utm_crs_for_lonlat(*geom.centroid)
    if crs is None:
        return _costmap_crs(geom) or utm
    out = parse_crs(crs, what="route export CRS")
    off = scale_error(out, *geom.centroid)
    if off > MAX_SCALE_ERROR:
        raise CRSError(
            f"route export CRS {out.name!r} is {100 * off:.1f} % off true scale at the route, so "
            "its lengths and distances would not be metres on the ground; use a CRS true to "
            f"scale there, such as the route's UTM zone (EPSG:{utm.to_epsg()}, the default)"
        )
    return out


def _costmap_crs(geom: RouteGeometry) -> Any:
    """The route's costmap CRS if the file names one that is projected and true to scale at
    the route (an unknown or geographic one is passed over: the route's UTM zone serves)."""
    if geom.costmap_crs is None:
        return None
    try:
        named = parse_crs(geom.costmap_crs, what="the route's crs_of_costmap")
    except CRSError:
        return None
    if named.is_geographic or scale_error(named, *geom.centroid) > MAX_SCALE_ERROR:
        return None
    return named


def project_route(geom: RouteGeometry, crs: Any) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The route's vertices in a projected CRS.

    Parameters
    ----------
    geom : RouteGeometry
        Parsed route (WGS 84 degrees).
    crs : CRS-like
        Target CRS.

    Returns
    -------
    dict of str to (ndarray, ndarray)
        ``x, y`` of the whole route (``"route"``), of the waypoints
        (``"waypoints"``), of the vehicle waypoints (``"vehicle"``) and of each leg
        (``"leg<index>"``).
    """
    out = {
        "route": transform_points(geom.lon, geom.lat, ROUTE_CRS, crs),
        "waypoints": transform_points(geom.waypoint_lon, geom.waypoint_lat, ROUTE_CRS, crs),
        "vehicle": transform_points(geom.vehicle_lon, geom.vehicle_lat, ROUTE_CRS, crs),
    }
    for leg in geom.legs:
        out[f"leg{leg.index}"] = transform_points(leg.lon, leg.lat, ROUTE_CRS, crs)
    return out


def format_length(metres: float) -> str:
    """A length for people: metres below 1 km, else kilometres to 10 m; ``?`` if not finite.

    Examples
    --------
    >>> format_length(850.4), format_length(1234.5), format_length(float("nan"))
    ('850 m', '1.23 km', '?')
    """
    if not math.isfinite(metres):
        return "?"
    return f"{metres / 1000:.2f} km" if metres >= 1000 else f"{metres:.0f} m"


def read_route_geojson(path: PathLike) -> dict[str, Any]:
    """Read a route GeoJSON file and check its structure (see :func:`parse_route`).

    Raises
    ------
    InputFileError
        If the file is missing, too big, not UTF-8, not JSON (or nested too deeply), or not
        a route FeatureCollection (:func:`~trailblazer.io.vector.load_geojson`).
    ResourceError
        When parsing it would need more memory than is available.
    """
    p = Path(path)
    data = load_geojson(p)
    try:
        parse_route(data)
    except InputError as exc:
        raise InputFileError(p, str(exc)) from exc
    return data
