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
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputFileError(p, f"cannot read site config ({exc.strerror or exc})") from exc
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(p, f"not valid TOML ({exc})") from exc

    def err(section: str | None, key: str, problem: str) -> ConfigError:
        line = _line_of(text, key, section)
        where = f"[{section}] {key}" if section else f"[{key}]"
        return ConfigError(f"{p}:{line}: {where}: {problem}")

    for section, body in raw.items():
        if section not in _SCHEMA:
            raise err(None, section, f"unknown section (known: {', '.join(_SCHEMA)})")
        if not isinstance(body, dict):
            raise err(None, section, "must be a table")
        for key, value in body.items():
            if key not in _SCHEMA[section]:
                raise err(section, key, f"unknown key (known: {', '.join(_SCHEMA[section])})")
            want = _SCHEMA[section][key]
            if isinstance(value, bool) or not isinstance(value, want):
                raise err(section, key, f"wrong type {type(value).__name__}")
    site = raw.get("site", {})
    if "resolution" not in site:
        raise err(None, "site", "needs resolution = <metres>")
    base = p.parent

    def file(section: str, key: str, value: str, must_exist: bool = True) -> Path:
        f = (base / value).resolve() if not Path(value).is_absolute() else Path(value)
        if must_exist and not f.exists():
            raise err(section, key, f"file not found: {f}")
        return f

    def files(section: str, key: str) -> tuple[Path, ...]:
        v = raw.get(section, {}).get(key, [])
        vals = [v] if isinstance(v, str) else list(v)
        if not all(isinstance(x, str) for x in vals):
            raise err(section, key, "must be a path or a list of paths")
        return tuple(file(section, key, x) for x in vals)

    def opt_file(section: str, key: str) -> Path | None:
        v = raw.get(section, {}).get(key)
        return None if v is None else file(section, key, v)

    inputs = raw.get("inputs", {})
    route = raw.get("route", {})
    outputs = raw.get("outputs", {})
    bounds = site.get("bounds")
    if bounds is not None and (
        len(bounds) != 4 or not all(isinstance(b, (int, float)) for b in bounds)
    ):
        raise err("site", "bounds", "must be [minx, miny, maxx, maxy]")
    wps = route.get("waypoints", [])
    if not all(
        isinstance(w, list) and len(w) == 2 and all(isinstance(c, (int, float)) for c in w)
        for w in wps
    ):
        raise err("route", "waypoints", "must be a list of [x, y] pairs")
    nav2_mode = outputs.get("nav2_mode", "raw")
    if nav2_mode not in ("raw", "scale", "trinary"):
        raise err("outputs", "nav2_mode", f"must be raw, scale or trinary, got {nav2_mode!r}")
    resolution = float(site["resolution"])
    if resolution <= 0:
        raise err("site", "resolution", f"must be a positive number of metres, got {resolution}")
    model = raw.get("model", {}).get("name", "default")
    model_path = base / model
    if model_path.suffix in (".pt", ".pth") or model_path.exists():
        if not model_path.exists():
            raise err("model", "name", f"file not found: {model_path.resolve()}")
        model = str(model_path.resolve())
    return SiteConfig(
        path=p.resolve(),
        name=str(site.get("name", p.parent.name)),
        resolution=resolution,
        crs=str(site.get("crs", "auto")),
        bounds=tuple(float(b) for b in bounds) if bounds else None,  # type: ignore[arg-type]
        bounds_crs=site.get("bounds_crs"),
        dem=files("inputs", "dem"),
        lidar=files("inputs", "lidar"),
        lidar_crs=inputs.get("lidar_crs"),
        image=opt_file("inputs", "image"),
        osm=opt_file("inputs", "osm"),
        osm_classes=opt_file("inputs", "osm_classes"),
        segmenter=opt_file("inputs", "segmenter"),
        model=model,
        waypoints=tuple((float(a), float(b)) for a, b in wps),
        waypoints_crs=str(route.get("waypoints_crs", "EPSG:4326")),
        waypoints_file=opt_file("route", "waypoints_file"),
        inflation_m=float(route.get("inflation_m", 0.0)),
        snap_m=float(route["snap_m"]) if "snap_m" in route else None,
        out_dir=file("outputs", "dir", outputs.get("dir", "out"), must_exist=False),
        nav2_mode=nav2_mode,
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
