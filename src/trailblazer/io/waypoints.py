"""Reading waypoint files (CSV or GeoJSON).

* CSV with a header: columns ``x,y`` (coordinates in the costmap's CRS, or in an explicitly
  given CRS) or ``lon,lat`` (WGS 84). An optional ``name`` column names the waypoints.
* GeoJSON (RFC 7946, WGS 84 longitude/latitude): Point features in order, or the vertices of a
  single LineString; a ``name`` property names a waypoint.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputFileError
from trailblazer.grid import parse_crs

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
        Missing/unreadable file, unknown columns, non-numeric or non-finite coordinates, no
        points.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileError(p, "waypoint file does not exist")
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


def _num(p: Path, value: str, row: int, col: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputFileError(p, f"row {row}: {col} = {value!r} is not a number") from None
    if not math.isfinite(v):
        raise InputFileError(p, f"row {row}: {col} = {value!r} is not finite")
    return v


def _read_csv(p: Path, crs: Any) -> Waypoints:
    try:
        with p.open(newline="", encoding="utf-8-sig") as f:
            rows = list(csv.DictReader(f))
            fields = [c.strip().lower() for c in (rows[0].keys() if rows else [])]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputFileError(p, f"cannot read as CSV ({exc})") from exc
    if not rows:
        raise InputFileError(p, "no waypoints in the file")
    keymap = {k.strip().lower(): k for k in rows[0]}
    if "x" in fields and "y" in fields:
        kx, ky, out_crs = (
            keymap["x"],
            keymap["y"],
            (parse_crs(crs, what="--waypoints-crs") if crs is not None else None),
        )
    elif "lon" in fields and "lat" in fields:
        kx, ky, out_crs = keymap["lon"], keymap["lat"], parse_crs("EPSG:4326")
    else:
        raise InputFileError(p, f"CSV needs columns x,y or lon,lat; it has {fields}")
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
    names = [
        (r.get(kn) or f"waypoint {i + 1}") if kn else f"waypoint {i + 1}"
        for i, r in enumerate(rows)
    ]
    return Waypoints(xy, out_crs, names)


def _read_geojson(p: Path, crs: Any) -> Waypoints:
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputFileError(p, f"cannot read as GeoJSON ({exc})") from exc
    if isinstance(doc, dict) and doc.get("type") == "FeatureCollection":
        feats = doc.get("features") or []
    elif isinstance(doc, dict) and doc.get("type") == "Feature":
        feats = [doc]
    else:
        raise InputFileError(p, "GeoJSON must be a FeatureCollection or a Feature")
    pts: list[list[float]] = []
    names: list[str] = []
    for i, f in enumerate(feats):
        geom = (f or {}).get("geometry") or {}
        props = (f or {}).get("properties") or {}
        kind = geom.get("type")
        coords: Any = geom.get("coordinates")
        try:
            if kind == "Point":
                pts.append([float(coords[0]), float(coords[1])])
                names.append(str(props.get("name") or f"waypoint {len(pts)}"))
            elif kind == "LineString":
                for c in coords:
                    pts.append([float(c[0]), float(c[1])])
                    names.append(f"waypoint {len(pts)}")
        except (TypeError, ValueError, IndexError):
            raise InputFileError(p, f"feature {i}: bad coordinates {coords!r}") from None
    xy = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise InputFileError(p, "non-finite coordinates")
    out_crs = parse_crs(crs if crs is not None else "EPSG:4326", what="--waypoints-crs")
    if (
        out_crs.is_geographic
        and len(xy)
        and (np.abs(xy[:, 0]).max() > 180 or np.abs(xy[:, 1]).max() > 90)
    ):
        raise InputFileError(
            p,
            "coordinates are not WGS 84 longitude/latitude (RFC 7946); "
            "give --waypoints-crs for a legacy file",
        )
    return Waypoints(xy, out_crs, names)
