"""The OSM class table: what each OpenStreetMap tag means for the semantic layer.

The table is data, not code: ``trailblazer/data/osm_classes.toml`` maps area tags
to semantic classes and linear ways to a band and a width; a user TOML file laid
out the same way replaces or extends entries (:func:`load_class_table`).
:func:`trailblazer.io.osm.read_osm` uses it to keep only the tags that matter, and
:mod:`trailblazer.features.semantic_grid` to burn features onto a grid.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from trailblazer.errors import ConfigError
from trailblazer.resources import package_data
from trailblazer.semantic import SemanticClass, parse_semantic_class

__all__ = ["LINE_BANDS", "NO_BAND", "LineClass", "OsmClassTable", "load_class_table"]

#: Linear bands, in the order they are composed (waterways first, then the ways).
LINE_BANDS: tuple[str, ...] = ("waterways", "roads", "tracks", "paths")
#: The band name of ways the table ignores.
NO_BAND = "none"
_LINE_FIELDS = frozenset({"band", "width_m", "tracktype"})
_MAX_WIDTH_M = 1000.0
_WIDTH_TAG = re.compile(r"^\s*(\d+(?:[.,]\d+)?)\s*(?:m|meter|meters|metre|metres)?\s*$")


# --------------------------------------------------------------------------- table
@dataclass(frozen=True)
class LineClass:
    """How a linear OSM way is burned.

    Parameters
    ----------
    band : str
        One of :data:`LINE_BANDS`, or ``"none"`` to ignore such ways.
    width_m : float
        Width in metres (the way is buffered by ``width_m / 2``).
    tracktype_width_m : mapping of str to float
        Width per value of the ``tracktype`` tag (``grade1`` ... ``grade5``),
        used instead of ``width_m`` when the way carries that tag.
    """

    band: str
    width_m: float
    tracktype_width_m: Mapping[str, float] = field(default_factory=dict)

    def width_for(self, tags: Mapping[str, str]) -> float:
        """Width in metres of a way with these tags.

        A numeric ``width`` tag (``"4"``, ``"3.5 m"``) wins, then the
        ``tracktype`` entry, then :attr:`width_m`.

        >>> LineClass("tracks", 3.0, {"grade1": 4.0}).width_for({"tracktype": "grade1"})
        4.0
        >>> LineClass("tracks", 3.0).width_for({"width": "2,5 m"})
        2.5
        """
        w = _parse_width_tag(tags.get("width"))
        if w is not None:
            return w
        tt = tags.get("tracktype")
        if tt is not None and tt in self.tracktype_width_m:
            return self.tracktype_width_m[tt]
        return self.width_m


def _parse_width_tag(value: str | None) -> float | None:
    if value is None:
        return None
    m = _WIDTH_TAG.match(value)
    if m is None:
        return None
    w = float(m.group(1).replace(",", "."))
    return w if 0.0 < w <= _MAX_WIDTH_M else None


@dataclass(frozen=True)
class OsmClassTable:
    """OSM tag -> semantic class table (areas), tag -> band/width table (lines).

    Build it with :meth:`from_mapping` (a parsed TOML document) or, usually,
    :func:`trailblazer.io.osm_classes.load_class_table`.

    Parameters
    ----------
    areas : mapping
        ``areas[key][value]`` -> :class:`SemanticClass`; value ``"*"`` matches
        any value except ``"no"``.
    lines : mapping
        ``lines[key][value]`` -> :class:`LineClass`.
    band_codes : mapping
        Semantic code each linear band writes in :func:`compose_semantic`.
    sources : tuple of str
        Where the entries came from (files), for messages.
    """

    areas: Mapping[str, Mapping[str, SemanticClass]]
    lines: Mapping[str, Mapping[str, LineClass]]
    band_codes: Mapping[str, SemanticClass]
    sources: tuple[str, ...] = ()

    # ------------------------------------------------------------- building
    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<table>") -> OsmClassTable:
        """Validate a parsed TOML document into a table.

        Raises
        ------
        ConfigError
            Naming ``source`` and the dotted key, for an unknown section or
            key, a bad semantic class, band or width, or a line entry without
            a band or width.

        Examples
        --------
        >>> t = OsmClassTable.from_mapping({
        ...     "bands": {"tracks": 1},
        ...     "areas": {"landuse": {"forest": "vegetation"}},
        ...     "lines": {"highway": {"track": {"band": "tracks", "width_m": 3}}}})
        >>> t.area_code({"landuse": "forest"})
        3
        >>> t.line_class({"highway": "track"}).band
        'tracks'
        """
        empty = cls({}, {}, {}, ())
        return empty.merged(data, source)

    def merged(self, data: Mapping[str, Any], source: str) -> OsmClassTable:
        """A copy with the entries of ``data`` replacing or extending this table's.

        A line entry may give only some fields (e.g. just ``width_m``); the
        others are kept from this table.
        """
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: the class table must be a TOML table")
        unknown = set(data) - {"areas", "lines", "bands"}
        if unknown:
            raise ConfigError(
                f"{source}: unknown section(s) {sorted(unknown)} "
                f"(expected 'areas', 'lines', 'bands')"
            )
        areas = {k: dict(v) for k, v in self.areas.items()}
        lines = {k: dict(v) for k, v in self.lines.items()}
        bands = dict(self.band_codes)

        for name, value in _table(data.get("bands", {}), source, "bands").items():
            if name not in LINE_BANDS:
                raise ConfigError(
                    f"{source}: unknown key 'bands.{name}' (bands are {list(LINE_BANDS)})"
                )
            bands[name] = _semantic(value, source, f"bands.{name}")

        for key, entries in _table(data.get("areas", {}), source, "areas").items():
            tbl = _table(entries, source, f"areas.{key}")
            dst = areas.setdefault(str(key), {})
            for value, code in tbl.items():
                dst[str(value)] = _semantic(code, source, f"areas.{key}.{value}")

        for key, entries in _table(data.get("lines", {}), source, "lines").items():
            tbl = _table(entries, source, f"lines.{key}")
            dst_lines = lines.setdefault(str(key), {})
            for value, spec in tbl.items():
                where = f"lines.{key}.{value}"
                dst_lines[str(value)] = _line_class(spec, dst_lines.get(str(value)), source, where)

        return OsmClassTable(
            areas=MappingProxyType({k: MappingProxyType(v) for k, v in areas.items()}),
            lines=MappingProxyType({k: MappingProxyType(v) for k, v in lines.items()}),
            band_codes=MappingProxyType(bands),
            sources=(*self.sources, source),
        )

    # -------------------------------------------------------------- queries
    @property
    def area_keys(self) -> tuple[str, ...]:
        """OSM keys that classify areas (pass them to ``read_osm(area_keys=...)``)."""
        return tuple(self.areas)

    def area_code(self, tags: Mapping[str, str]) -> int:
        """Semantic code of an area with these tags: the highest matching entry, else 0."""
        best = 0
        for key, entries in self.areas.items():
            value = tags.get(key)
            if value is None:
                continue
            code = entries.get(value)
            if code is None and value != "no":
                code = entries.get("*")
            if code is not None and code > best:
                best = int(code)
        return best

    @property
    def sea_code(self) -> int:
        """Semantic code of the sea: the water side of ``natural=coastline`` ways.

        The entry ``areas.natural.coastline`` (``"*"`` does not match it); 0 when
        unmapped, and then no sea is built.

        >>> OsmClassTable.from_mapping({"areas": {"natural": {"coastline": "water"}}}).sea_code
        5
        """
        return int(self.areas.get("natural", {}).get("coastline", 0))

    def line_class(self, tags: Mapping[str, str]) -> LineClass | None:
        """The :class:`LineClass` of a linear way, or None when it is not mapped."""
        for key, entries in self.lines.items():
            value = tags.get(key)
            if value is None:
                continue
            lc = entries.get(value)
            if lc is not None and lc.band != NO_BAND:
                return lc
        return None

    def band_code(self, band: str) -> SemanticClass:
        """Semantic code of a linear band (defaults: water for waterways, else traversable)."""
        default = SemanticClass.WATER if band == "waterways" else SemanticClass.TRAVERSABLE
        return self.band_codes.get(band, default)


def _table(value: Any, source: str, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{source}: '{where}' must be a table, got {value!r}")
    return value


def _semantic(value: Any, source: str, where: str) -> SemanticClass:
    try:
        return parse_semantic_class(value)
    except ValueError as exc:
        raise ConfigError(f"{source}: bad value for '{where}': {exc}") from None


def _positive_width(value: Any, source: str, where: str) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or not 0.0 < value <= _MAX_WIDTH_M:
        raise ConfigError(
            f"{source}: bad value for '{where}': width must be a number of "
            f"metres in (0, {_MAX_WIDTH_M:g}], got {value!r}"
        )
    return float(value)


def _line_class(spec: Any, base: LineClass | None, source: str, where: str) -> LineClass:
    spec = _table(spec, source, where)
    unknown = set(spec) - _LINE_FIELDS
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) {sorted(f'{where}.{u}' for u in unknown)} "
            f"(allowed: {sorted(_LINE_FIELDS)})"
        )
    band = spec.get("band", base.band if base else None)
    if band is None:
        raise ConfigError(f"{source}: '{where}' has no 'band'")
    if band not in (*LINE_BANDS, NO_BAND):
        raise ConfigError(
            f"{source}: bad value for '{where}.band': {band!r} (bands are {[*LINE_BANDS, NO_BAND]})"
        )
    if "width_m" in spec:
        width = _positive_width(spec["width_m"], source, f"{where}.width_m")
    elif base is not None:
        width = base.width_m
    else:
        raise ConfigError(f"{source}: '{where}' has no 'width_m'")
    tracktype = dict(base.tracktype_width_m) if base else {}
    for grade, w in _table(spec.get("tracktype", {}), source, f"{where}.tracktype").items():
        tracktype[str(grade)] = _positive_width(w, source, f"{where}.tracktype.{grade}")
    return LineClass(str(band), width, MappingProxyType(tracktype))


# ---------------------------------------------------------------------- rasterize


# --------------------------------------------------------------------- class table
def _read_toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"{path}: class table not found")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the class table ({exc})") from exc


def load_class_table(path: str | os.PathLike[str] | None = None) -> OsmClassTable:
    """The OSM class table: the packaged one, with a user file's entries on top.

    Parameters
    ----------
    path : path-like, optional
        A TOML file laid out like ``trailblazer/data/osm_classes.toml``; its
        entries replace or extend the packaged ones (a line entry may give
        only the fields it changes).

    Raises
    ------
    ConfigError
        If a file is missing or not TOML, or has an unknown section or key or a
        bad value; the message names the file and the dotted key.

    Examples
    --------
    >>> t = load_class_table()
    >>> int(t.area_code({"landuse": "forest"})), t.line_class({"highway": "track"}).band
    (3, 'tracks')
    """
    default = package_data("osm_classes.toml")
    table = OsmClassTable.from_mapping(_read_toml(default), str(default))
    if path is not None:
        p = Path(path)
        table = table.merged(_read_toml(p), str(p))
    return table
