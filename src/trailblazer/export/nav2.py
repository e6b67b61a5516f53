"""Costmaps for ROS: Nav2 ``map_server`` maps (YAML + image) and ``nav_msgs/OccupancyGrid``.

From costs to occupancy (0–100, −1)
-----------------------------------
A costmap cell holds a positive cost, ``+inf`` where it is impassable and NaN
where nothing is known. :func:`occupancy_from_costmap` maps it to the values a
``nav_msgs/OccupancyGrid`` holds (``int8``):

=================================  ==============================================
costmap cell                       occupancy
=================================  ==============================================
NaN (unknown)                      −1
``+inf`` (impassable), or a cost   100 (lethal)
``>= lethal_cost`` when given
finite cost ``c``                  ``rint(99 * (c - lo) / (hi - lo))`` clipped to
                                   0..99, where ``(lo, hi)`` is ``cost_range``
                                   (default: the costmap's finite minimum and
                                   maximum); 0 when ``hi == lo``
=================================  ==============================================

``lo`` and ``hi`` are recorded in the YAML's comments and in the JSON, so a
user can map occupancy back to cost: ``c ≈ lo + occ / 99 * (hi - lo)``.

The map_server files
--------------------
:func:`write_nav2_map` writes ``<name>.yaml`` and an image beside it, in one of
three of map_server's ``mode`` values; the image values are chosen so that
Nav2's loader (``nav2_map_server::loadMapFromFile``) reproduces the occupancy
above exactly:

``raw`` (default; ``<name>.pgm``)
    The pixel *is* the occupancy: 0..100, and 255 for unknown. Nav2 reads
    ``round(shade * 255)`` and gives −1 for anything above 100; ROS 1
    ``map_server`` copies the byte into the ``int8`` grid, where 255 is −1 too.
    Lossless for both. The image looks dark in an image viewer.
``scale`` (``<name>.png``, RGBA with R = G = B, as Nav2's map_saver writes it)
    ``negate: 0``, ``free_thresh: 0.0``, ``occupied_thresh: 1.0``; pixel
    ``p = rint(255 * (100 - occ) / 100)``, so the loader's
    ``rint((1 - p/255) * 100)`` returns ``occ`` (one grey step is 2.55
    occupancy units, so rounding is exact). Unknown cells are transparent
    (alpha 0), which Nav2's scale mode reads as −1 — PGM has no alpha channel,
    hence PNG. (ROS 1's scale mode multiplies by 99 and truncates instead: use
    ``raw`` there.)
``trinary`` (``<name>.pgm``)
    Only free (254), occupied (0) and unknown (205), with ``occupied_thresh:
    0.65``, ``free_thresh: 0.196``: occupancy 100 → occupied, −1 → unknown,
    everything else free. For consumers that understand nothing else (AMCL).

Orientation and map frame
-------------------------
The image's first row is the costmap's northern edge (grid row 0 of a north-up
grid); map_server puts the image's *bottom* row at ``origin`` y, so the
loaded grid is the costmap, unrotated. ``origin`` is the pose of the lower-left
(south-west) corner of the south-west cell. With ``frame="utm"`` (default) the
map frame *is* the site's UTM CRS: ``origin`` holds that corner's easting and
northing, so route CSV coordinates can be used as map-frame goals unchanged.
With ``frame="local"`` ``origin`` is ``[0, 0, 0]`` and the map frame is the UTM
CRS shifted by that corner (recorded as ``utm_offset`` in the YAML comments and
the JSON) — smaller numbers for tools with single-precision coordinates.
Cells must be square and the grid north-up (no rotation).

``nav_msgs/OccupancyGrid`` as JSON
----------------------------------
:func:`write_occupancy_json` writes the message's fields: ``header.frame_id``,
``info.resolution/width/height/origin`` (a pose: position and quaternion) and
``data``, row-major starting at the origin (the south-west cell), as ROS holds
it. A ``trailblazer`` member carries the CRS, offset and cost mapping.
:func:`publish_occupancy_grid` publishes the same message with ``rclpy`` when
ROS 2 is installed (an optional extra, imported only inside that function).

Examples
--------
>>> g = GridSpec.from_bounds((500000, 5500000, 500030, 5500020), 10, "EPSG:32632")
>>> cost = np.array([[1, 2, np.inf], [np.nan, 3, 5]], np.float32)
>>> occ = occupancy_from_costmap(Raster(cost, g, ("cost",)))
>>> occ.values.tolist(), occ.cost_range
([[0, 25, 100], [-1, 50, 99]], (1.0, 5.0))
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from trailblazer.errors import InputError, OptionalDependencyError
from trailblazer.grid import GridSpec, row_strips
from trailblazer.io.atomic import atomic_path, check_output
from trailblazer.planning.search import negative_cost_problem
from trailblazer.raster import Raster, holds_data

__all__ = [
    "NAV2_MODES",
    "OccupancyMap",
    "OptionalDependencyError",
    "nav2_pixels",
    "occupancy_from_costmap",
    "occupancy_message",
    "publish_occupancy_grid",
    "write_nav2_map",
    "write_occupancy_json",
]

log = logging.getLogger(__name__)

PathLike = str | os.PathLike[str]
Frame = Literal["utm", "local"]
Mode = Literal["raw", "scale", "trinary"]

#: map_server modes :func:`write_nav2_map` writes, with their image suffix and thresholds
#: ``(suffix, negate, occupied_thresh, free_thresh)``.
NAV2_MODES: dict[str, tuple[str, int, float, float]] = {
    "raw": (".pgm", 0, 0.65, 0.196),  # thresholds unused by raw, required by the YAML
    "scale": (".png", 0, 1.0, 0.0),
    "trinary": (".pgm", 0, 0.65, 0.196),
}

UNKNOWN, LETHAL = -1, 100


@dataclass(frozen=True)
class OccupancyMap:
    """Occupancy values (−1, 0..100) of a costmap, on the costmap's grid.

    Attributes
    ----------
    values : ndarray of int8, shape (rows, cols)
        In the grid's own row order (row 0 = north for a north-up grid).
    grid : GridSpec
        The costmap's grid (north-up, square cells, projected CRS).
    cost_range : (float, float)
        Costs mapped to occupancy 0 and 99.
    lethal_cost : float or None
        Finite costs at or above it were made lethal (100).
    """

    values: np.ndarray
    grid: GridSpec
    cost_range: tuple[float, float]
    lethal_cost: float | None = None

    @property
    def resolution(self) -> float:
        """Cell size in metres."""
        return float(self.grid.cell_size_m[0])

    @property
    def corner(self) -> tuple[float, float]:
        """``(x, y)`` of the grid's south-west corner in its CRS."""
        minx, miny, _, _ = self.grid.bounds
        return (float(minx), float(miny))

    def origin(self, frame: Frame = "utm") -> tuple[float, float, float]:
        """map_server ``origin`` ``[x, y, yaw]`` of the lower-left corner."""
        if frame == "utm":
            return (*self.corner, 0.0)
        if frame == "local":
            return (0.0, 0.0, 0.0)
        raise InputError(f"map frame must be 'utm' or 'local', got {frame!r}")

    def rows_from_origin(self) -> np.ndarray:
        """Grid rows in OccupancyGrid order: the row at the origin (south) first.

        Derived from the grid (cell centre northings), so the order follows the
        transform rather than an assumed flip.
        """
        rows = self.grid.shape[0]
        x0, y0 = self.corner
        dy = self.grid.res[1]
        r, _ = self.grid.rowcol(
            np.full(rows, x0 + self.grid.res[0] / 2), y0 + (np.arange(rows) + 0.5) * dy
        )
        return r

    def message_data(self) -> np.ndarray:
        """``data`` of the OccupancyGrid: int8, shape (rows * cols,), south row first."""
        out: np.ndarray = self.values[self.rows_from_origin()].reshape(-1)
        return out

    def metadata(self, frame: Frame = "utm") -> dict[str, Any]:
        """The map frame, CRS and cost mapping, JSON-serialisable."""
        code = self.grid.crs.to_epsg()
        lo, hi = self.cost_range
        return {
            "map_frame": (
                "the site's projected CRS itself"
                if frame == "utm"
                else "the site's projected CRS shifted by utm_offset"
            ),
            "crs": f"EPSG:{code}" if code else self.grid.crs.to_wkt(),
            "crs_name": self.grid.crs.name,
            "utm_offset": list(self.corner) if frame == "local" else [0.0, 0.0],
            "sw_corner": list(self.corner),
            "cost_range": [lo, hi],
            "lethal_cost": self.lethal_cost,
            "cost_to_occupancy": "occ = rint(99 * (cost - lo) / (hi - lo)) clipped to 0..99; "
            "impassable (inf) or cost >= lethal_cost: 100; unknown (NaN or nodata): -1",
        }


def _check_grid(grid: GridSpec) -> None:
    t = grid.transform
    if not (grid.is_north_up and t.a > 0 and t.e < 0):
        raise InputError("ROS maps need a north-up grid (no rotation, rows running south)")
    if grid.crs.is_geographic:
        raise InputError(f"ROS maps need a projected CRS in metres, got {grid.crs.name!r}")
    dx, dy = grid.cell_size_m
    if not math.isclose(dx, grid.res[0], rel_tol=1e-12):
        raise InputError(f"ROS maps need a CRS in metres, {grid.crs.name!r} is not")
    if not math.isclose(dx, dy, rel_tol=1e-9):
        raise InputError(f"ROS maps need square cells, got {dx} × {dy} m")


def occupancy_from_costmap(
    costmap: Raster,
    *,
    band: str = "cost",
    cost_range: tuple[float, float] | None = None,
    lethal_cost: float | None = None,
) -> OccupancyMap:
    """Map a costmap to OccupancyGrid values (see the module docstring).

    Parameters
    ----------
    costmap : Raster
        With band ``band`` (positive costs; inf impassable; NaN or its nodata unknown).
    band : str
        Cost band name.
    cost_range : (lo, hi), optional
        Costs mapped to 0 and 99 (give the same range for several sites to
        compare them). Default: the finite minimum and maximum.
    lethal_cost : float, optional
        Finite costs at or above it become 100.

    Returns
    -------
    OccupancyMap

    Raises
    ------
    InputError
        For a rotated/geographic/non-square grid, ``hi < lo``, a lethal cost that is not a
        positive number, or negative costs.
    """
    _check_grid(costmap.grid)
    if lethal_cost is not None and not (math.isfinite(lethal_cost) and lethal_cost > 0):
        raise InputError(
            f"the lethal cost (--lethal-cost) must be a positive finite cost, got {lethal_cost!r}"
        )
    cost = costmap.band(band)
    # Strip by strip (a few million cells each, in float64): a 10^8-cell costmap needs
    # tens of megabytes of temporaries, not gigabytes; the values are the whole-grid ones.
    strips = row_strips(cost.shape, _STRIP_CELLS)

    nodata = costmap.nodata
    numeric_nodata = nodata is not None and not math.isnan(float(nodata))

    def costs(rows: slice) -> np.ndarray:
        """A strip's costs in float64, its nodata cells NaN (unknown: -1, as NaN is)."""
        strip = np.asarray(cost[rows], dtype=np.float64)
        if not numeric_nodata:  # NaN cells are unknown as they are
            return strip
        return np.where(holds_data(cost[rows], nodata), strip, np.nan)

    if cost_range is None:
        lo, hi = _finite_range((costs(rows) for rows in strips), lethal_cost)
    else:
        lo, hi = (float(v) for v in cost_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi >= lo):
            raise InputError(f"cost range must be finite with hi >= lo, got {cost_range}")
    occ = np.empty(cost.shape, dtype=np.int8)
    for rows in strips:
        strip = costs(rows)
        problem = negative_cost_problem(strip, (rows.start, 0))
        if problem:
            raise InputError(f"costmap band {band!r} has {problem}")
        occ[rows] = _occupancy_values(strip, lo, hi, lethal_cost)
    return OccupancyMap(
        occ, costmap.grid, (lo, hi), None if lethal_cost is None else float(lethal_cost)
    )


#: Cells per strip of :func:`occupancy_from_costmap`.
_STRIP_CELLS = 1 << 22


def _usable(cost: np.ndarray, lethal_cost: float | None) -> np.ndarray:
    """Cells with a finite cost below ``lethal_cost`` (the ones mapped to 0–99)."""
    finite: np.ndarray = np.isfinite(cost)
    if lethal_cost is not None:
        finite &= cost < lethal_cost
    return finite


def _finite_range(strips: Iterable[np.ndarray], lethal_cost: float | None) -> tuple[float, float]:
    """Smallest and largest usable cost over the strips ((0, 1) if there is none, with a
    warning: such a map is all unknown or all occupied, which no planner can use)."""
    lo, hi = math.inf, -math.inf
    for strip in strips:
        c = np.asarray(strip, dtype=np.float64)
        ok = _usable(c, lethal_cost)
        if ok.any():
            lo, hi = min(lo, float(c[ok].min())), max(hi, float(c[ok].max()))
    if lo > hi:
        log.warning(
            "the costmap has no free cell (every cell unknown, impassable%s): its map is all "
            "unknown or occupied",
            "" if lethal_cost is None else f" or at least the lethal cost {lethal_cost:g}",
        )
        return 0.0, 1.0
    return lo, hi


def _occupancy_values(
    strip: np.ndarray, lo: float, hi: float, lethal_cost: float | None
) -> np.ndarray:
    """OccupancyGrid values (int8) of a strip of costs (module docstring)."""
    cost = np.asarray(strip, dtype=np.float64)
    ok = _usable(cost, lethal_cost)
    span = hi - lo
    scaled = np.zeros(cost.shape, dtype=np.float64)
    if span > 0:
        np.divide(cost - lo, span, out=scaled, where=ok)
    occ = np.clip(np.rint(99.0 * scaled), 0, 99).astype(np.int8)
    occ[~ok] = LETHAL
    occ[np.isnan(cost)] = UNKNOWN
    return occ


def nav2_pixels(values: np.ndarray, mode: Mode) -> tuple[np.ndarray, np.ndarray | None]:
    """Image pixels (uint8 grey, and alpha for ``scale``) for occupancy values.

    Parameters
    ----------
    values : ndarray of int8, shape (rows, cols)
        −1 or 0..100.
    mode : {"raw", "scale", "trinary"}

    Returns
    -------
    grey : ndarray of uint8, shape (rows, cols)
    alpha : ndarray of uint8 or None
        255 opaque / 0 transparent (unknown), ``scale`` mode only.
    """
    if mode == "raw":  # one byte a cell throughout: a 10^8-cell map makes no int16 copies
        values = np.asarray(values)
        grey = values.astype(np.uint8)
        grey[(values < 0) | (values > 100)] = 255
        return grey, None
    v = np.asarray(values, dtype=np.int16)
    unknown = (v < 0) | (v > 100)
    if mode == "scale":
        grey = np.rint(255.0 * (100 - np.clip(v, 0, 100)) / 100.0).astype(np.uint8)
        grey[unknown] = 128
        alpha = np.where(unknown, 0, 255).astype(np.uint8)
        return grey, alpha
    if mode == "trinary":
        grey = np.full(v.shape, 254, dtype=np.uint8)
        grey[v == LETHAL] = 0
        grey[unknown] = 205
        return grey, None
    raise InputError(f"map mode must be one of {sorted(NAV2_MODES)}, got {mode!r}")


def _write_pgm(path: Path, grey: np.ndarray, comment: str) -> None:
    # Binary greymap (P5), 8 bit. Written here: the format is a 3-line header and raw bytes
    # (streamed from the array, not joined into a second copy of it).
    rows, cols = grey.shape
    with open(path, "wb") as f:
        f.write(f"P5\n# {comment}\n{cols} {rows}\n255\n".encode("ascii"))
        f.write(np.ascontiguousarray(grey, dtype=np.uint8).data)


def _yaml_text(occ: OccupancyMap, image_name: str, mode: Mode, frame: Frame) -> str:
    _, negate, occ_th, free_th = NAV2_MODES[mode]
    ox, oy, yaw = occ.origin(frame)
    meta = occ.metadata(frame)
    lo, hi = occ.cost_range
    rows, cols = occ.grid.shape
    lines = [
        "# Trailblazer costmap for Nav2 / ROS map_server (see trailblazer.export.nav2).",
        f"# Map frame: {meta['map_frame']}: {meta['crs']} ({meta['crs_name']}).",
        f"# utm_offset (map frame origin in the CRS): {meta['utm_offset']}; "
        f"south-west corner in the CRS: {meta['sw_corner']}.",
        f"# Image: {cols} x {rows} cells; first row = northern edge; origin = lower-left corner.",
        f"# Occupancy from cost: rint(99 * (cost - {lo!r}) / ({hi!r} - {lo!r})) clipped to 0..99;",
        "#   impassable = 100"
        + (f", cost >= {occ.lethal_cost!r} = 100" if occ.lethal_cost is not None else "")
        + "; unknown = -1.",
        f"# Mode {mode}: "
        + {
            "raw": "pixel = occupancy 0..100, 255 = unknown (read back exactly).",
            "scale": "pixel = rint(255 * (100 - occupancy) / 100), transparent = unknown.",
            "trinary": "254 free, 0 occupied (occupancy 100), 205 unknown.",
        }[mode],
        # quoted: a plain YAML scalar ends at " #" and breaks at ": " (a file "site #2.pgm");
        # a JSON string is a YAML double-quoted one, which yaml-cpp (map_server) reads
        f"image: {json.dumps(image_name, ensure_ascii=False)}",
        f"mode: {mode}",
        f"resolution: {occ.resolution!r}",
        f"origin: [{ox!r}, {oy!r}, {yaw!r}]",
        f"negate: {negate}",
        f"occupied_thresh: {occ_th!r}",
        f"free_thresh: {free_th!r}",
    ]
    return "\n".join(lines) + "\n"


def _as_occupancy(costmap: Raster | OccupancyMap, **kw: Any) -> OccupancyMap:
    if isinstance(costmap, OccupancyMap):
        return costmap
    return occupancy_from_costmap(costmap, **kw)


def write_nav2_map(
    costmap: Raster | OccupancyMap,
    yaml_path: PathLike,
    *,
    mode: Mode = "raw",
    cost_range: tuple[float, float] | None = None,
    lethal_cost: float | None = None,
    frame: Frame = "utm",
    overwrite: bool = False,
) -> tuple[Path, Path]:
    """Write a Nav2/ROS ``map_server`` map: ``<name>.yaml`` and its image beside it.

    Parameters
    ----------
    costmap : Raster or OccupancyMap
        Costmap (band ``cost``) or its occupancy (then ``cost_range`` and
        ``lethal_cost`` are ignored).
    yaml_path : path-like
        The YAML file; the image gets the same stem (``.pgm``, or ``.png`` in
        ``scale`` mode).
    mode : {"raw", "scale", "trinary"}
        map_server mode (see the module docstring).
    cost_range, lethal_cost
        See :func:`occupancy_from_costmap`.
    frame : {"utm", "local"}
        Map frame: the UTM CRS itself, or shifted to the south-west corner.
    overwrite : bool

    Returns
    -------
    (Path, Path)
        YAML file, image file. Both appear, or neither.
    """
    from PIL import Image

    if mode not in NAV2_MODES:
        raise InputError(f"map mode must be one of {sorted(NAV2_MODES)}, got {mode!r}")
    occ = _as_occupancy(costmap, cost_range=cost_range, lethal_cost=lethal_cost)
    occ.origin(frame)  # validates the frame name
    yp = Path(yaml_path)
    if yp.suffix.lower() not in (".yaml", ".yml"):  # the image takes the name's stem
        raise InputError(
            f"{yp}: a Nav2 map's YAML would be written under a name ending in "
            f"{yp.suffix or '(nothing)'!r}; name it *.yaml (the image goes beside it)"
        )
    ip = yp.with_suffix(NAV2_MODES[mode][0])
    check_output(yp, overwrite)
    check_output(ip, overwrite)
    grey, alpha = nav2_pixels(occ.values, mode)
    text = _yaml_text(occ, ip.name, mode, frame)
    with contextlib.ExitStack() as stack:
        tmp_y = stack.enter_context(atomic_path(yp, overwrite))
        tmp_i = stack.enter_context(atomic_path(ip, overwrite))
        if alpha is None:
            _write_pgm(tmp_i, grey, f"Trailblazer costmap, {occ.resolution!r} m/cell")
        else:
            # RGBA like Nav2's own map_saver writes for scale mode (grey in R = G = B).
            rgba = np.stack([grey, grey, grey, alpha], axis=-1)
            Image.fromarray(rgba, mode="RGBA").save(tmp_i, format="PNG")
        tmp_y.write_text(text, encoding="utf-8")
    return yp, ip


def _quaternion_z(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def occupancy_message(
    occ: OccupancyMap, *, frame: Frame = "utm", frame_id: str = "map"
) -> dict[str, Any]:
    """The ``nav_msgs/OccupancyGrid`` fields as plain Python values.

    ``data`` is a list of ints (−1..100), row-major from the origin (south-west).
    """
    head = _message_fields(occ, frame, frame_id)
    return {
        "header": head["header"],
        "info": head["info"],
        "data": occ.message_data().astype(int).tolist(),
        "trailblazer": head["trailblazer"],
    }


def _message_fields(occ: OccupancyMap, frame: Frame, frame_id: str) -> dict[str, Any]:
    """The OccupancyGrid fields but ``data``: header, info and Trailblazer's metadata."""
    ox, oy, yaw = occ.origin(frame)
    rows, cols = occ.grid.shape
    return {
        "header": {"frame_id": frame_id},
        "info": {
            "resolution": occ.resolution,
            "width": cols,
            "height": rows,
            "origin": {"position": {"x": ox, "y": oy, "z": 0.0}, "orientation": _quaternion_z(yaw)},
        },
        "trailblazer": occ.metadata(frame),
    }


def write_occupancy_json(
    costmap: Raster | OccupancyMap,
    path: PathLike,
    *,
    cost_range: tuple[float, float] | None = None,
    lethal_cost: float | None = None,
    frame: Frame = "utm",
    frame_id: str = "map",
    overwrite: bool = False,
) -> Path:
    """Write the ``nav_msgs/OccupancyGrid`` fields as JSON (see :func:`occupancy_message`)."""
    occ = _as_occupancy(costmap, cost_range=cost_range, lethal_cost=lethal_cost)
    msg = _message_fields(occ, frame, frame_id)
    text = json.dumps(msg, indent=1, allow_nan=False)
    with atomic_path(path, overwrite) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        # The data list on one line: a large grid stays readable and compact. Written in
        # chunks: a list of 10^8 Python ints and its JSON text would need gigabytes.
        fh.write(text[:-2] + ',\n "data": [')
        _write_int_list(fh, occ.message_data().reshape(-1))
        fh.write("]\n}\n")
    return Path(path)


#: Occupancy values written per chunk by :func:`write_occupancy_json`.
_JSON_CHUNK = 1 << 20


def _write_int_list(fh: Any, values: np.ndarray) -> None:
    """Write ``values`` (ints in −1..100) as ``json.dumps(list, separators=(",", ":"))``
    writes them, without the brackets, chunk by chunk."""
    text = np.array([str(v) for v in range(-1, 101)], dtype=object)
    for k in range(0, len(values), _JSON_CHUNK):
        chunk = np.asarray(values[k : k + _JSON_CHUNK], dtype=np.int64)
        fh.write(("," if k else "") + ",".join(text[chunk + 1].tolist()))


def publish_occupancy_grid(
    occ: OccupancyMap,
    *,
    topic: str = "map",
    frame: Frame = "utm",
    frame_id: str = "map",
    node_name: str = "trailblazer_map",
    spin_s: float = 1.0,
) -> None:
    """Publish the occupancy as a latched ``nav_msgs/OccupancyGrid`` (ROS 2, optional).

    Uses a transient-local QoS like ``map_server``, so late subscribers get the map.
    ``rclpy`` and ``nav_msgs`` are imported here only.

    Raises
    ------
    OptionalDependencyError
        If ROS 2 (``rclpy``, ``nav_msgs``) is not importable (source your ROS 2 setup).
    """
    try:
        import rclpy
        from nav_msgs.msg import OccupancyGrid
        from rclpy.qos import DurabilityPolicy, QoSProfile
    except ImportError as exc:
        raise OptionalDependencyError(
            f"publishing to ROS needs ROS 2's rclpy and nav_msgs ({exc}); source your ROS 2 "
            "installation (e.g. /opt/ros/<distro>/setup.bash) or use write_nav2_map / "
            "write_occupancy_json instead"
        ) from exc
    import time

    fields = occupancy_message(occ, frame=frame, frame_id=frame_id)
    rclpy.init()
    try:
        node = rclpy.create_node(node_name)
        qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pub = node.create_publisher(OccupancyGrid, topic, qos)
        msg = OccupancyGrid()
        msg.header.frame_id = frame_id
        msg.header.stamp = node.get_clock().now().to_msg()
        info = fields["info"]
        msg.info.resolution = float(info["resolution"])
        msg.info.width, msg.info.height = int(info["width"]), int(info["height"])
        pos, ori = info["origin"]["position"], info["origin"]["orientation"]
        msg.info.origin.position.x, msg.info.origin.position.y = pos["x"], pos["y"]
        msg.info.origin.orientation.z, msg.info.origin.orientation.w = ori["z"], ori["w"]
        msg.data = fields["data"]
        pub.publish(msg)
        end = time.monotonic() + max(0.0, spin_s)
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        node.destroy_node()
    finally:
        rclpy.shutdown()
