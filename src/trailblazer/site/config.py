"""Site configuration files (TOML): parsing and validation.

A site config names the inputs, the grid, the model, the waypoints and the
outputs of one site. Paths are relative to the config file. Unknown keys and
missing files are errors that name the key (or file) and its line.

Example::

    [site]
    name = "north-bayreuth"
    resolution = 30.0          # metres
    crs = "auto"               # or "EPSG:32632"
    # bounds = [11.50, 49.98, 11.60, 50.03]
    # bounds_crs = "EPSG:4326"

    [inputs]
    dem = ["bayreuth_dem.tif"]
    osm = "bayreuth.osm.gz"
    # lidar = ["tile1.laz", "tile2.laz"]
    # lidar_crs = "EPSG:2994"
    # image = "photo.tif"    # adds red, green, blue[, nir]; alone (no dem/lidar): imagery only
    # segmenter = "segformer_model/"
    # osm_classes = "my_classes.toml"
    # intensity_max = 65535    # LiDAR intensity scaled to 1 (default: the largest read)

    [model]
    name = "default"           # a shipped model name or a path to a model file
    # unknown_cost = 10.0      # cost of cells with no data (default: impassable)

    [route]
    waypoints = [[11.515, 50.025], [11.585, 49.99]]
    waypoints_crs = "EPSG:4326"
    # waypoints_file = "waypoints.csv"
    # inflation_m = 0.0
    # snap_m = 60.0

    [outputs]
    dir = "out"                # every export is written here (see trailblazer.export.bundle)
    # nav2_mode = "raw"        # or "scale" (PNG with alpha) or "trinary"
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pyproj import CRS

from trailblazer.errors import ConfigError, CRSError, InputFileError
from trailblazer.grid import parse_crs
from trailblazer.io.crs import CRS_FILE_SUFFIXES
from trailblazer.models.files import shipped_models

__all__ = ["SiteConfig", "load_site_config", "parse_site_config", "site_config_text"]

#: Keys that name a folder, not a file (a SegFormer model is a folder).
_FOLDER_KEYS = frozenset({"segmenter"})

_SCHEMA: dict[str, dict[str, type | tuple[type, ...]]] = {
    "site": {
        "name": str,
        "resolution": (int, float),
        "crs": str,
        "bounds": list,
        "bounds_crs": str,
    },
    "inputs": {
        "dem": (list, str),
        "lidar": (list, str),
        "lidar_crs": str,
        "image": str,
        "osm": str,
        "osm_classes": str,
        "segmenter": str,
        "intensity_max": (int, float),
    },
    "model": {"name": str, "unknown_cost": (int, float)},
    "route": {
        "waypoints": list,
        "waypoints_crs": str,
        "waypoints_file": str,
        "inflation_m": (int, float),
        "snap_m": (int, float),
    },
    "outputs": {"dir": str, "nav2_mode": str},
}


@dataclass(frozen=True)
class SiteConfig:
    """A validated site configuration (paths resolved against the config's folder)."""

    path: Path
    name: str
    resolution: float
    crs: str = "auto"
    bounds: tuple[float, float, float, float] | None = None
    bounds_crs: str | None = None
    dem: tuple[Path, ...] = ()
    lidar: tuple[Path, ...] = ()
    lidar_crs: str | None = None  # a CRS, or the absolute path of a .wkt/.prj/.txt file
    image: Path | None = None
    osm: Path | None = None
    osm_classes: Path | None = None
    segmenter: Path | None = None
    intensity_max: float | None = None
    model: str = "default"
    unknown_cost: float | None = None
    waypoints: tuple[tuple[float, float], ...] = ()
    waypoints_crs: str = "EPSG:4326"
    waypoints_file: Path | None = None
    inflation_m: float = 0.0
    snap_m: float | None = None
    out_dir: Path = Path("out")
    nav2_mode: str = "raw"
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)


def _line_of(text: str, key: str, section: str | None = None) -> int:
    """1-based line where ``key`` (optionally in ``[section]``) is set; 0 if not found."""
    lines = text.splitlines()
    in_section = section is None
    for i, line in enumerate(lines, start=1):
        s = line.strip()
        if s.startswith("["):
            in_section = section is None or s.strip("[] ") == section
            if section is None and s.strip("[] ") == key:
                return i
            continue
        if in_section and re.match(rf"^{re.escape(key)}\s*=", s):
            return i
    return 0


@dataclass(frozen=True)
class _Reader:
    """A site config's text and table, for errors naming the line and for input paths.

    Attributes
    ----------
    path : Path
        The config file (relative input paths are resolved against its folder).
    text : str
        Its text (to find the line of a key).
    raw : dict
        The parsed TOML.
    """

    path: Path
    text: str
    raw: dict[str, Any]

    @classmethod
    def read(cls, path: Path) -> _Reader:
        """Read and parse the config file.

        Raises
        ------
        InputFileError
            If the file cannot be read or is not valid TOML.
        ConfigError
            If it is not UTF-8 text (the message names the byte offset and line).
        """
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise InputFileError(path, f"cannot read site config ({exc.strerror or exc})") from exc
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = data[: exc.start].count(b"\n") + 1
            raise ConfigError(
                f"{path}:{line}: not UTF-8 text: byte {exc.start} is 0x{data[exc.start]:02x} "
                f"({exc.reason}); save the file as UTF-8"
            ) from exc
        return cls.parse(path, text)

    @classmethod
    def parse(cls, path: Path, text: str) -> _Reader:
        """Parse a config's text (``path`` names it and anchors relative paths).

        Raises
        ------
        InputFileError
            If the text is not valid TOML.
        """
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputFileError(path, f"not valid TOML ({exc})") from exc
        return cls(path, text, raw)

    def err(self, section: str | None, key: str, problem: str) -> ConfigError:
        """The error for ``key`` of ``[section]`` (or section ``key`` itself), with its line."""
        line = _line_of(self.text, key, section)
        where = f"[{section}] {key}" if section else f"[{key}]"
        return ConfigError(f"{self.path}:{line}: {where}: {problem}")

    def file(self, section: str, key: str, value: str, must_exist: bool = True) -> Path:
        """The absolute path of ``value`` (relative to the config's folder)."""
        if "\0" in value or not value.strip():
            raise self.err(section, key, f"{value!r} is not a file name")
        f = (self.path.parent / value).resolve() if not Path(value).is_absolute() else Path(value)
        if must_exist and not f.exists():
            raise self.err(section, key, f"file not found: {f}")
        if must_exist and f.is_dir() and key not in _FOLDER_KEYS:
            raise self.err(section, key, f"{f} is a folder: name a file")
        return f

    def files(self, section: str, key: str) -> tuple[Path, ...]:
        """The existing files a path or a list of paths names (none when the key is absent)."""
        v = self.raw.get(section, {}).get(key, [])
        vals = [v] if isinstance(v, str) else list(v)
        if not all(isinstance(x, str) for x in vals):
            raise self.err(section, key, "must be a path or a list of paths")
        return tuple(self.file(section, key, x) for x in vals)

    def opt_file(self, section: str, key: str) -> Path | None:
        """The existing file a key names, or None when the key is absent."""
        v = self.raw.get(section, {}).get(key)
        return None if v is None else self.file(section, key, v)


def _check_schema(r: _Reader) -> None:
    """Every section and key is known and of the type :data:`_SCHEMA` gives (bools never)."""
    for section, body in r.raw.items():
        if section not in _SCHEMA:
            raise r.err(None, section, f"unknown section (known: {', '.join(_SCHEMA)})")
        if not isinstance(body, dict):
            raise r.err(None, section, "must be a table")
        for key, value in body.items():
            if key not in _SCHEMA[section]:
                raise r.err(section, key, f"unknown key (known: {', '.join(_SCHEMA[section])})")
            want = _SCHEMA[section][key]
            if isinstance(value, bool) or not isinstance(value, want):
                raise r.err(section, key, f"wrong type {type(value).__name__}")


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_site_values(r: _Reader) -> float:
    """Check the resolution and the bounds; return the resolution (see :func:`_check_values`)."""
    site = r.raw.get("site", {})
    if "resolution" not in site:
        raise r.err(None, "site", "needs resolution = <metres>")
    bounds = site.get("bounds")
    if bounds is not None and (len(bounds) != 4 or not all(_finite(b) for b in bounds)):
        raise r.err("site", "bounds", "must be [minx, miny, maxx, maxy] (finite numbers)")
    if bounds is not None and not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
        raise r.err("site", "bounds", f"must have minx < maxx and miny < maxy, got {bounds}")
    resolution = float(site["resolution"])
    if not (math.isfinite(resolution) and resolution > 0):
        raise r.err("site", "resolution", f"must be a positive number of metres, got {resolution}")
    crs = str(site.get("crs", "auto"))
    if bounds is not None and "bounds_crs" not in site and crs.lower() == "auto":
        raise r.err(
            "site", "bounds", 'with crs = "auto" needs bounds_crs (e.g. "EPSG:4326" for lon/lat)'
        )
    for key in ("crs", "bounds_crs"):
        if key in site and not (key == "crs" and crs.lower() == "auto"):
            parsed = _crs_of_key(r, "site", key)
            if key == "crs" and parsed.is_geographic:
                raise r.err(
                    "site",
                    "crs",
                    f"{parsed.name!r} is geographic (degrees): give a projected "
                    'CRS in metres, or "auto" (the site\'s UTM zone)',
                )
    return resolution


def _check_route_values(r: _Reader) -> None:
    """Check the waypoints, the inflation and the snapping radius (see :func:`_check_values`)."""
    route = r.raw.get("route", {})
    wps = route.get("waypoints", [])
    if not all(isinstance(w, list) and len(w) == 2 and all(_finite(c) for c in w) for w in wps):
        raise r.err("route", "waypoints", "must be a list of [x, y] pairs (finite numbers)")
    if wps and "waypoints_file" in route:
        raise r.err(
            "route", "waypoints_file", "and waypoints both give the route: keep one of them"
        )
    if len(wps) == 1:
        raise r.err("route", "waypoints", "a route needs at least 2 waypoints, got 1")
    if "waypoints_crs" in route:
        _crs_of_key(r, "route", "waypoints_crs")
    hints = {
        "inflation_m": "the robot's radius in metres, 0 for none",
        "snap_m": "how far a waypoint on an impassable cell may move, in metres",
    }
    for key, hint in hints.items():
        if key in route and not (_finite(route[key]) and route[key] >= 0):
            raise r.err("route", key, f"must be a number >= 0 ({hint}), got {route[key]}")


def _check_values(r: _Reader) -> float:
    """Check every value's range (see the helpers); return the resolution.

    Raises
    ------
    ConfigError
        For the first value out of its range (the message names the key and line).
    """
    resolution = _check_site_values(r)
    _check_route_values(r)
    imax = r.raw.get("inputs", {}).get("intensity_max")
    if imax is not None and not (_finite(imax) and imax > 0):
        raise r.err(
            "inputs",
            "intensity_max",
            f"must be the LiDAR intensity that scales to 1 (> 0; e.g. 65535 or 255), got {imax}",
        )
    unknown = r.raw.get("model", {}).get("unknown_cost")
    if unknown is not None and not (_finite(unknown) and unknown > 0):
        raise r.err(
            "model",
            "unknown_cost",
            f"must be a positive cost for cells with no data (leave it out: impassable), "
            f"got {unknown}",
        )
    nav2_mode = r.raw.get("outputs", {}).get("nav2_mode", "raw")
    if nav2_mode not in ("raw", "scale", "trinary"):
        raise r.err("outputs", "nav2_mode", f"must be raw, scale or trinary, got {nav2_mode!r}")
    return resolution


def _out_dir(r: _Reader) -> Path:
    """The output folder: inside the site folder when relative, anywhere when absolute.

    Raises
    ------
    ConfigError
        If the folder is empty or a relative path that leads out of the site folder.
    """
    value: str = r.raw.get("outputs", {}).get("dir", "out")
    if not value.strip():
        raise r.err("outputs", "dir", 'must name a folder ("out", or "." for the site folder)')
    if Path(value).is_absolute():
        return Path(value)
    norm = os.path.normpath(value)
    if norm == os.pardir or norm.startswith(os.pardir + os.sep):
        site = r.path.parent.resolve()
        raise r.err(
            "outputs",
            "dir",
            f"{value!r} leads out of the site folder {site} (to {(site / norm).resolve()}); "
            "use a folder inside it, or an absolute path to write elsewhere on purpose",
        )
    return (r.path.parent / value).resolve()


def _model(r: _Reader) -> str:
    """The model: a shipped model's name, or the absolute path of a model file."""
    model: str = r.raw.get("model", {}).get("name", "default")
    model_path = r.path.parent / model
    if model_path.suffix in (".pt", ".pth") or model_path.exists():
        if not model_path.exists():
            raise r.err("model", "name", f"file not found: {model_path.resolve()}")
        return str(model_path.resolve())
    shipped = [m.name for m in shipped_models()]
    if model != "default" and model not in shipped:
        raise r.err(
            "model",
            "name",
            f"{model!r} is neither a model file (relative to the site folder) nor a shipped "
            f'model (shipped: {", ".join(shipped) or "none"}, or "default")',
        )
    return model


def load_site_config(path: str | os.PathLike[str]) -> SiteConfig:
    """Read and validate a site config.

    Raises
    ------
    InputFileError
        If the file is missing or is not valid TOML.
    ConfigError
        For text that is not UTF-8, an unknown section or key, a value of the wrong type or
        out of range, an output folder leading out of the site folder, or a named input file
        that does not exist (the message names the key and line).
    """
    p = Path(path)
    return _validated(_Reader.read(p))


def parse_site_config(text: str, path: str | os.PathLike[str]) -> SiteConfig:
    """Validate a site config's text as :func:`load_site_config` would read it from ``path``.

    Nothing is read from or written to ``path``: it names the config in messages and is
    where relative paths start. Raises what :func:`load_site_config` raises.
    """
    return _validated(_Reader.parse(Path(path), text))


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def _crs_of_key(r: _Reader, section: str, key: str) -> CRS:
    """The CRS a key names; a :class:`ConfigError` with its line when pyproj knows none."""
    try:
        return parse_crs(r.raw[section][key], what=key)
    except CRSError as exc:
        raise r.err(section, key, str(exc).removeprefix(f"{key}: ")) from None


def _lidar_crs(r: _Reader) -> str | None:
    """``[inputs] lidar_crs``: a CRS as written, or the absolute path of the file it names."""
    value = r.raw.get("inputs", {}).get("lidar_crs")
    if value is None or Path(value).suffix.lower() not in CRS_FILE_SUFFIXES:
        return value  # type: ignore[no-any-return]  # a str (checked by the schema)
    return str(r.opt_file("inputs", "lidar_crs"))


def _validated(r: _Reader) -> SiteConfig:
    """The :class:`SiteConfig` of a parsed config, every key and value checked."""
    _check_schema(r)
    resolution = _check_values(r)
    model = _model(r)
    p = r.path
    raw = r.raw
    site = raw.get("site", {})
    route = raw.get("route", {})
    outputs = raw.get("outputs", {})
    bounds = site.get("bounds")
    return SiteConfig(
        path=p.resolve(),
        name=str(site.get("name", p.parent.name)),
        resolution=resolution,
        crs=str(site.get("crs", "auto")),
        bounds=tuple(float(b) for b in bounds) if bounds else None,  # type: ignore[arg-type]
        bounds_crs=site.get("bounds_crs"),
        dem=r.files("inputs", "dem"),
        lidar=r.files("inputs", "lidar"),
        lidar_crs=_lidar_crs(r),
        image=r.opt_file("inputs", "image"),
        osm=r.opt_file("inputs", "osm"),
        osm_classes=r.opt_file("inputs", "osm_classes"),
        segmenter=r.opt_file("inputs", "segmenter"),
        intensity_max=_optional_float(raw.get("inputs", {}).get("intensity_max")),
        model=model,
        unknown_cost=_optional_float(raw.get("model", {}).get("unknown_cost")),
        waypoints=tuple((float(a), float(b)) for a, b in route.get("waypoints", [])),
        waypoints_crs=str(route.get("waypoints_crs", "EPSG:4326")),
        waypoints_file=r.opt_file("route", "waypoints_file"),
        inflation_m=float(route.get("inflation_m", 0.0)),
        snap_m=float(route["snap_m"]) if "snap_m" in route else None,
        out_dir=_out_dir(r),
        nav2_mode=outputs.get("nav2_mode", "raw"),
        raw=raw,
    )


#: TOML basic-string escapes; other control characters are written as \uXXXX.
_TOML_ESCAPES = {
    "\\": "\\\\",
    '"': '\\"',
    "\b": "\\b",
    "\t": "\\t",
    "\n": "\\n",
    "\f": "\\f",
    "\r": "\\r",
}


def _toml_string(s: str) -> str:
    """A TOML basic string holding ``s`` exactly (any character, control characters too)."""
    out = (
        _TOML_ESCAPES.get(ch, f"\\u{ord(ch):04x}" if ord(ch) < 0x20 or ord(ch) == 0x7F else ch)
        for ch in s
    )
    return '"' + "".join(out) + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, (str, Path)):
        return _toml_string(str(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {type(v).__name__} to a site config")


def _comment(line: str) -> str:
    """A TOML comment line (control characters, which TOML refuses there, become ``?``)."""
    return "# " + "".join(
        "?" if (ord(ch) < 0x20 and ch != "\t") or ord(ch) == 0x7F else ch for ch in line
    )


def site_config_text(raw: dict[str, Any], header: str = "") -> str:
    """TOML text of a site config's sections (the subset of TOML site configs use).

    Examples
    --------
    >>> print(site_config_text({"site": {"name": "two\\nlines", "resolution": 30.0}}, "a site"))
    # a site
    <BLANKLINE>
    [site]
    name = "two\\nlines"
    resolution = 30.0
    <BLANKLINE>
    """
    lines = [_comment(h) for h in header.splitlines()] if header else []
    for section in _SCHEMA:
        body = raw.get(section)
        if not body:
            continue
        lines.append(f"\n[{section}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in body.items())
    return "\n".join(lines).lstrip("\n") + "\n"
