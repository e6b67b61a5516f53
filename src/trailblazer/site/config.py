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
    # image = "photo.tif"
    # segmenter = "segformer_model/"
    # osm_classes = "my_classes.toml"

    [model]
    name = "default"           # a shipped model name or a path to a model file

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

import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trailblazer.errors import ConfigError, InputFileError

__all__ = ["SiteConfig", "load_site_config", "site_config_text"]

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
    },
    "model": {"name": str},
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
    lidar_crs: str | None = None
    image: Path | None = None
    osm: Path | None = None
    osm_classes: Path | None = None
    segmenter: Path | None = None
    model: str = "default"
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
        """
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise InputFileError(path, f"cannot read site config ({exc.strerror or exc})") from exc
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
        f = (self.path.parent / value).resolve() if not Path(value).is_absolute() else Path(value)
        if must_exist and not f.exists():
            raise self.err(section, key, f"file not found: {f}")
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


def _check_values(r: _Reader) -> float:
    """Check the bounds, waypoints, Nav2 mode and resolution; return the resolution.

    Raises
    ------
    ConfigError
        For the first value out of its range (the message names the key and line).
    """
    site = r.raw.get("site", {})
    if "resolution" not in site:
        raise r.err(None, "site", "needs resolution = <metres>")
    bounds = site.get("bounds")
    if bounds is not None and (
        len(bounds) != 4 or not all(isinstance(b, (int, float)) for b in bounds)
    ):
        raise r.err("site", "bounds", "must be [minx, miny, maxx, maxy]")
    wps = r.raw.get("route", {}).get("waypoints", [])
    if not all(
        isinstance(w, list) and len(w) == 2 and all(isinstance(c, (int, float)) for c in w)
        for w in wps
    ):
        raise r.err("route", "waypoints", "must be a list of [x, y] pairs")
    nav2_mode = r.raw.get("outputs", {}).get("nav2_mode", "raw")
    if nav2_mode not in ("raw", "scale", "trinary"):
        raise r.err("outputs", "nav2_mode", f"must be raw, scale or trinary, got {nav2_mode!r}")
    resolution = float(site["resolution"])
    if resolution <= 0:
        raise r.err("site", "resolution", f"must be a positive number of metres, got {resolution}")
    return resolution


def _model(r: _Reader) -> str:
    """The model: a shipped model's name, or the absolute path of a model file."""
    model: str = r.raw.get("model", {}).get("name", "default")
    model_path = r.path.parent / model
    if model_path.suffix in (".pt", ".pth") or model_path.exists():
        if not model_path.exists():
            raise r.err("model", "name", f"file not found: {model_path.resolve()}")
        model = str(model_path.resolve())
    return model


def load_site_config(path: str | os.PathLike[str]) -> SiteConfig:
    """Read and validate a site config.

    Raises
    ------
    InputFileError
        If the file is missing or is not valid TOML.
    ConfigError
        For an unknown section or key, a value of the wrong type, or a named
        input file that does not exist (the message names the key and line).
    """
    p = Path(path)
    r = _Reader.read(p)
    _check_schema(r)
    resolution = _check_values(r)
    model = _model(r)
    raw = r.raw
    site = raw.get("site", {})
    inputs = raw.get("inputs", {})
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
        lidar_crs=inputs.get("lidar_crs"),
        image=r.opt_file("inputs", "image"),
        osm=r.opt_file("inputs", "osm"),
        osm_classes=r.opt_file("inputs", "osm_classes"),
        segmenter=r.opt_file("inputs", "segmenter"),
        model=model,
        waypoints=tuple((float(a), float(b)) for a, b in route.get("waypoints", [])),
        waypoints_crs=str(route.get("waypoints_crs", "EPSG:4326")),
        waypoints_file=r.opt_file("route", "waypoints_file"),
        inflation_m=float(route.get("inflation_m", 0.0)),
        snap_m=float(route["snap_m"]) if "snap_m" in route else None,
        out_dir=r.file("outputs", "dir", outputs.get("dir", "out"), must_exist=False),
        nav2_mode=outputs.get("nav2_mode", "raw"),
        raw=raw,
    )


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, (str, Path)):
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {type(v).__name__} to a site config")


def site_config_text(raw: dict[str, Any], header: str = "") -> str:
    """TOML text of a site config's sections (the subset of TOML site configs use)."""
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    for section in _SCHEMA:
        body = raw.get(section)
        if not body:
            continue
        lines.append(f"\n[{section}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in body.items())
    return "\n".join(lines).lstrip("\n") + "\n"
