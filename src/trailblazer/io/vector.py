"""GeoJSON documents out and GeoJSON polygons in (RFC 7946, WGS 84).

Files are written atomically (temporary name, then rename): a failure leaves no partial file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputFileError
from trailblazer.grid import parse_crs, transform_points
from trailblazer.io.atomic import atomic_path

__all__ = ["write_geojson", "read_polygons"]


def write_geojson(
    doc: dict[str, Any], path: str | os.PathLike[str], *, overwrite: bool = False
) -> Path:
    """Write a GeoJSON document atomically."""
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(json.dumps(doc, allow_nan=False), encoding="utf-8")
    return Path(path)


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
