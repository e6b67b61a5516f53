"""Observations of a site: areas reported impassable, costlier, or cleared (a GeoJSON file).

A field team learns things the costmap cannot know: the ford is flooded, the track through the
wood is blocked by a fallen tree, the "wetland" is dry this summer. Each such report is an
:class:`Observation`: a polygon (WGS 84 longitude/latitude) and what it says about the ground
inside it:

* ``impassable``: no route may cross it;
* ``scale``: the model's cost times ``factor`` (:data:`FACTOR_RANGE`, 0.001 to 1000; above 1
  costlier, below 1 cheaper);
* ``clear``: back to the model's cost (undoes earlier observations where they overlap).

``SITE_DIR/observations.geojson`` holds a site's observations in order (later ones win where
they overlap); ``trailblazer serve`` writes it and ``trailblazer run`` applies it
(:func:`trailblazer.planning.observations.apply_observations` is the rule). The file is an
RFC 7946 FeatureCollection, one Polygon feature per observation with the properties ``id``,
``action``, ``factor`` (``scale`` only), ``note`` and ``created`` (ISO 8601, UTC); it is written
atomically, and a damaged one is an error naming the file and the feature.

Examples
--------
>>> ring = [[11.50, 50.00], [11.51, 50.00], [11.51, 50.01], [11.50, 50.00]]
>>> o = make_observation({"type": "Polygon", "coordinates": [ring]}, "scale", factor=3)
>>> o.action, o.factor, parse_observations(observations_document([o]), "x")[0].factor
('scale', 3.0, 3.0)
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import InputError, InputFileError
from trailblazer.io.vector import (
    check_lonlat,
    check_valid_polygon,
    load_geojson,
    positions,
    short_repr,
    write_geojson,
)

__all__ = [
    "ACTIONS",
    "FACTOR_RANGE",
    "OBSERVATIONS_FILE",
    "Observation",
    "make_observation",
    "observations_document",
    "holds_observations",
    "parse_observations",
    "read_observations",
    "write_observations",
]

#: What an observation may say about its area (see the module docstring).
ACTIONS = ("impassable", "scale", "clear")
#: Smallest and largest ``scale`` factor. Beyond them a route's costs lose their precision
#: (a factor of 1e16 moved a route by 650 m, 1e300 overflowed the planner): an area a
#: thousand times costlier is one to avoid (mark it impassable to close it).
FACTOR_RANGE = (1e-3, 1e3)
#: The file name of a site's observations, in the site folder (beside ``site.toml``).
OBSERVATIONS_FILE = "observations.geojson"
#: Longest note kept with an observation, in characters.
MAX_NOTE = 1000
#: Most vertices of one observation polygon, its holes' included (a hand-drawn area has tens).
MAX_VERTICES = 10_000


@dataclass(frozen=True)
class Observation:
    """One report about an area of a site.

    Attributes
    ----------
    id : str
        Unique within a site (a random hex string when made here).
    action : {"impassable", "scale", "clear"}
    polygon : shapely Polygon
        The area, WGS 84 longitude/latitude, valid (no self-intersection).
    factor : float or None
        Cost multiplier of a ``scale`` observation (finite, > 0); None otherwise.
    note : str
        Free text (e.g. who reported it).
    created : str
        When it was made, ISO 8601 UTC.
    """

    id: str
    action: str
    polygon: Any
    factor: float | None = None
    note: str = ""
    created: str = ""

    def feature(self) -> dict[str, Any]:
        """The observation as a GeoJSON Feature (coordinates rounded to 1e-7 degree)."""
        from shapely.geometry import mapping

        geom = mapping(self.polygon)
        rings = [[[float(x), float(y)] for x, y, *_ in ring] for ring in geom["coordinates"]]
        props: dict[str, Any] = {"id": self.id, "action": self.action}
        if self.factor is not None:
            props["factor"] = self.factor
        props["note"] = self.note
        props["created"] = self.created
        return {
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": rings},
            "properties": props,
        }


def _check_action(action: Any, factor: Any, what: str) -> float | None:
    """The observation's factor, checked against its action."""
    if action not in ACTIONS:
        raise InputError(f"{what}: action {short_repr(action)}; use one of {', '.join(ACTIONS)}")
    if action != "scale":
        if factor is not None:
            raise InputError(f"{what}: a factor belongs to 'scale' observations, not {action!r}")
        return None
    if isinstance(factor, bool) or not isinstance(factor, int | float):
        raise InputError(f"{what}: a 'scale' observation needs a number factor (cost × factor)")
    value = float(factor)
    lo, hi = FACTOR_RANGE
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(
            f"{what}: factor {short_repr(factor)} must be a number from {lo:g} to {hi:g} "
            "(cost × factor; mark the area 'impassable' to close it)"
        )
    return value


def _polygon(geometry: Any, what: str) -> Any:
    """A valid shapely Polygon from a GeoJSON Polygon geometry in longitude/latitude."""
    from shapely.geometry import Polygon

    if not isinstance(geometry, Mapping) or geometry.get("type") != "Polygon":
        kind = geometry.get("type") if isinstance(geometry, Mapping) else type(geometry).__name__
        raise InputError(f"{what}: the area must be a GeoJSON Polygon, got {short_repr(kind)}")
    rings = geometry.get("coordinates")
    if not isinstance(rings, list) or not rings or not all(isinstance(r, list) for r in rings):
        raise InputError(f"{what}: Polygon coordinates must be a list of rings of positions")
    if sum(len(r) for r in rings) > MAX_VERTICES:  # holes included
        raise InputError(f"{what}: more than {MAX_VERTICES} vertices in all its rings")
    # rounded as the file keeps them (1e-7 degree, about 1 cm), so that an observation made in
    # memory covers the same cells as the one read back from the file
    xy = [np.round(positions(r, f"{what}, ring {k}"), 7) for k, r in enumerate(rings)]
    for k, ring in enumerate(xy):
        if len(ring) < 4 or len({tuple(p) for p in ring.tolist()}) < 3:
            raise InputError(
                f"{what}: ring {k} has {len(ring)} positions: a polygon's area needs at least 3 "
                "distinct corners (a closed ring of 4 positions, the last equal to the first)"
            )
        check_lonlat(ring, f"{what}, ring {k}")
    try:
        poly = Polygon(xy[0], xy[1:])
    except (ValueError, TypeError) as exc:
        raise InputError(f"{what}: not a polygon ({short_repr(str(exc))})") from None
    check_valid_polygon(poly, what)
    if poly.is_empty or poly.area == 0:
        raise InputError(f"{what}: the polygon encloses no area (needs 3 distinct corners)")
    return poly


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def make_observation(
    geometry: Mapping[str, Any],
    action: str,
    *,
    factor: float | None = None,
    note: str = "",
    id: str | None = None,
    created: str | None = None,
    what: str = "observation",
) -> Observation:
    """An :class:`Observation` from a GeoJSON Polygon geometry, every field checked.

    Parameters
    ----------
    geometry : mapping
        GeoJSON Polygon, WGS 84 longitude/latitude.
    action : {"impassable", "scale", "clear"}
    factor : float, optional
        Required for (and only for) ``scale``.
    note : str
    id, created : str, optional
        Default: a new random id; now.
    what : str
        What it is, for messages (``"feature 3"``).

    Raises
    ------
    InputError
        An unknown action, a missing or bad factor, coordinates that are not longitude/latitude,
        a polygon with no area or whose edges cross, a note too long.
    """
    fac = _check_action(action, factor, what)
    poly = _polygon(geometry, what)
    if not isinstance(note, str) or len(note) > MAX_NOTE:
        raise InputError(f"{what}: the note must be text of at most {MAX_NOTE} characters")
    for name, value in (("id", id), ("created", created)):
        if value is not None and (not isinstance(value, str) or not value or len(value) > 100):
            raise InputError(f"{what}: {name} must be a non-empty string, got {short_repr(value)}")
    return Observation(
        id=id or uuid.uuid4().hex[:12],
        action=action,
        polygon=poly,
        factor=fac,
        note=note,
        created=created or _now(),
    )


def observations_document(observations: Sequence[Observation]) -> dict[str, Any]:
    """The observations as a GeoJSON FeatureCollection, in order."""
    return {"type": "FeatureCollection", "features": [o.feature() for o in observations]}


def parse_observations(doc: Mapping[str, Any], source: str) -> list[Observation]:
    """Observations of a FeatureCollection (see the module docstring).

    Raises
    ------
    InputError
        Naming ``source`` and the feature: not a FeatureCollection, a feature that is not an
        observation, a repeated id.
    """
    if doc.get("type") != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise InputError(f"{source}: observations are a GeoJSON FeatureCollection")
    out: list[Observation] = []
    seen: set[str] = set()
    for i, feat in enumerate(doc["features"]):
        what = f"{source}: feature {i}"
        if not isinstance(feat, Mapping) or not isinstance(feat.get("properties"), Mapping):
            raise InputError(f"{what}: not a Feature with properties")
        props = feat["properties"]
        if not props.get("id"):
            raise InputError(f"{what}: no 'id' property")
        obs = make_observation(
            feat.get("geometry"),  # type: ignore[arg-type]  # checked by make_observation
            props.get("action"),
            factor=props.get("factor"),
            note=props.get("note", ""),
            id=props.get("id"),
            created=props.get("created"),
            what=what,
        )
        if obs.id in seen:
            raise InputError(f"{what}: id {obs.id!r} repeats an earlier observation's")
        seen.add(obs.id)
        out.append(obs)
    return out


def holds_observations(path: str | os.PathLike[str]) -> bool:
    """Whether a GeoJSON file is an observations file: a feature has an ``action`` property.

    Plain polygons (no ``action``) are areas reported impassable
    (:func:`~trailblazer.io.vector.read_polygons`).

    Raises
    ------
    InputFileError
        Unreadable, or not GeoJSON (:func:`~trailblazer.io.vector.load_geojson`).
    """
    doc = load_geojson(Path(path))
    features = doc.get("features") if doc.get("type") == "FeatureCollection" else None
    return isinstance(features, list) and any(
        isinstance(f, Mapping)
        and isinstance(f.get("properties"), Mapping)
        and "action" in f["properties"]
        for f in features
    )


def read_observations(path: str | os.PathLike[str]) -> list[Observation]:
    """Read an observations file (see the module docstring).

    Raises
    ------
    InputFileError
        Unreadable, not GeoJSON (:func:`~trailblazer.io.vector.load_geojson`), or any feature
        that is not a valid observation (the message names it).
    """
    p = Path(path)
    doc = load_geojson(p)
    try:
        return parse_observations(doc, "observations")
    except InputFileError:
        raise
    except InputError as exc:
        raise InputFileError(p, str(exc).removeprefix("observations: ")) from None


def write_observations(
    observations: Sequence[Observation], path: str | os.PathLike[str], *, overwrite: bool = True
) -> Path:
    """Write observations as a GeoJSON FeatureCollection, atomically (old file kept on failure)."""
    return write_geojson(observations_document(observations), path, overwrite=overwrite)
