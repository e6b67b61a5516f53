"""Georeferenced grids: the one place where cells and world coordinates meet.

A :class:`GridSpec` is a coordinate reference system, an affine transform and a
shape ``(rows, cols)``. Cells are addressed by integer ``(row, col)``; world
coordinates are ``(x, y)`` in the grid's CRS (easting/northing, or
longitude/latitude for geographic CRSs — always x first, as pyproj's
``always_xy=True``). Orientation lives in the affine transform only: a
north-up grid has a negative ``transform.e``; nothing in Trailblazer flips or
rotates arrays to fix orientation.

Every cell <-> world conversion in the package goes through this module.

Examples
--------
>>> g = GridSpec.from_bounds((500000, 4000000, 500100, 4000050), 10, "EPSG:32611")
>>> g.shape
(5, 10)
>>> [float(v) for v in g.xy(0, 0)]
[500005.0, 4000045.0]
>>> [int(v) for v in g.rowcol(500015.0, 4000031.0)]
[1, 1]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from affine import Affine
from pyproj import CRS, Geod, Proj, Transformer
from pyproj.exceptions import CRSError as _PyprojCRSError
from pyproj.exceptions import ProjError

from trailblazer.errors import CRSError, InputError, NoOverlapError

__all__ = [
    "Bounds",
    "GridSpec",
    "Window",
    "checked_bounds",
    "metres_per_unit",
    "parse_crs",
    "row_strips",
    "scale_error",
    "transform_points",
    "transform_bounds",
    "utm_crs_for_lonlat",
]

#: ``(minx, miny, maxx, maxy)`` in some CRS.
Bounds = tuple[float, float, float, float]

_WGS84 = CRS.from_epsg(4326)
_GEOD = Geod(ellps="WGS84")


def parse_crs(crs: Any, *, what: str = "CRS") -> CRS:
    """Parse a user-supplied CRS into a :class:`pyproj.CRS`.

    Parameters
    ----------
    crs : str, int, pyproj.CRS or rasterio CRS
        ``"EPSG:32632"``, ``32632``, a WKT or PROJ string, or a CRS object.
    what : str
        Name used in the error message (e.g. ``"--lidar-crs"``).

    Raises
    ------
    CRSError
        If the CRS is unknown.
    """
    if isinstance(crs, CRS):
        return crs
    if crs is None or (isinstance(crs, str) and not crs.strip()):
        raise CRSError(f"{what}: no CRS given")
    try:
        if hasattr(crs, "to_wkt"):  # rasterio.crs.CRS and similar
            return CRS.from_wkt(crs.to_wkt())
        return CRS.from_user_input(crs)
    except (_PyprojCRSError, TypeError, ValueError) as exc:
        raise CRSError(f"{what}: unknown CRS {crs!r} ({exc})") from exc


@lru_cache(maxsize=64)
def _transformer(src_wkt: str, dst_wkt: str) -> Transformer:
    return Transformer.from_crs(CRS.from_wkt(src_wkt), CRS.from_wkt(dst_wkt), always_xy=True)


def transform_points(
    x: npt.ArrayLike, y: npt.ArrayLike, src_crs: Any, dst_crs: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Reproject point coordinates between CRSs (x first, ``always_xy=True``).

    Parameters
    ----------
    x, y : array_like
        Coordinates in ``src_crs`` (longitude, latitude for geographic CRSs).
    src_crs, dst_crs : CRS-like
        Source and destination CRSs (anything :func:`parse_crs` accepts).

    Returns
    -------
    x, y : ndarray of float64
        Coordinates in ``dst_crs``, same shape as the inputs.

    Raises
    ------
    CRSError
        If the transformation fails or gives non-finite coordinates for finite
        input.
    """
    src, dst = parse_crs(src_crs), parse_crs(dst_crs)
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    if src == dst:
        return xa.copy(), ya.copy()
    try:
        tr = _transformer(src.to_wkt(), dst.to_wkt())
        xo, yo = tr.transform(xa, ya, errcheck=False)
    except ProjError as exc:
        raise CRSError(
            f"cannot transform coordinates from {src.name!r} to {dst.name!r} ({exc})"
        ) from exc
    xo = np.asarray(xo, dtype=np.float64)
    yo = np.asarray(yo, dtype=np.float64)
    bad = np.isfinite(xa) & np.isfinite(ya) & ~(np.isfinite(xo) & np.isfinite(yo))
    if np.any(bad):
        raise CRSError(
            f"cannot transform {int(bad.sum())} point(s) from {src.name!r} to {dst.name!r}"
        )
    return xo, yo


def transform_bounds(
    bounds: Bounds, src_crs: Any, dst_crs: Any, densify: int = 21, *, inner: bool = False
) -> Bounds:
    """Reproject a bounding box, densifying its edges.

    Parameters
    ----------
    bounds : (minx, miny, maxx, maxy)
        Box in ``src_crs``.
    src_crs, dst_crs : CRS-like
    densify : int
        Points per edge.
    inner : bool
        False (default): the smallest box in ``dst_crs`` that encloses the
        reprojected (curved) box. True: a box inside it, for "where do I have
        data everywhere" questions (each side is the innermost point of its edge).
    """
    minx, miny, maxx, maxy = bounds
    t = np.linspace(0.0, 1.0, densify)
    bottom = transform_points(minx + (maxx - minx) * t, np.full_like(t, miny), src_crs, dst_crs)
    right = transform_points(np.full_like(t, maxx), miny + (maxy - miny) * t, src_crs, dst_crs)
    top = transform_points(minx + (maxx - minx) * t, np.full_like(t, maxy), src_crs, dst_crs)
    left = transform_points(np.full_like(t, minx), miny + (maxy - miny) * t, src_crs, dst_crs)
    if inner:
        out = (
            float(left[0].max()),
            float(bottom[1].max()),
            float(right[0].min()),
            float(top[1].min()),
        )
        if not (out[2] > out[0] and out[3] > out[1]):
            raise CRSError(f"box {bounds} has no interior in the target CRS")
        return out
    xs = np.concatenate([bottom[0], right[0], top[0], left[0]])
    ys = np.concatenate([bottom[1], right[1], top[1], left[1]])
    return (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))


def utm_crs_for_lonlat(lon: float, lat: float) -> CRS:
    """WGS 84 / UTM zone (EPSG:326xx north, 327xx south) containing ``(lon, lat)``.

    >>> utm_crs_for_lonlat(11.5, 50.0).to_epsg()
    32632
    >>> utm_crs_for_lonlat(-70.6, -33.4).to_epsg()
    32719
    """
    if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
        raise CRSError(f"longitude/latitude out of range: ({lon}, {lat})")
    zone = int(math.floor((lon + 180.0) / 6.0)) % 60 + 1
    return CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)


#: Largest departure from true scale a grid CRS may have at a site (2 %): cells are laid in
#: metres of the CRS, and slopes, lengths and costs take them as metres on the ground.
MAX_SCALE_ERROR = 0.02


def scale_error(crs: CRS, lon: float, lat: float) -> float:
    """How far a projected CRS is from true scale at ``(lon, lat)``: ``max |k - 1|``.

    ``k`` are the meridional and parallel scale factors of the projection there (pyproj's
    :meth:`~pyproj.Proj.get_factors`); 0 for a geographic CRS or one pyproj cannot tell.

    >>> round(scale_error(CRS.from_epsg(3857), 11.5, 50.0), 3)  # Web Mercator: 1 / cos(50°)
    0.556
    >>> scale_error(CRS.from_epsg(32632), 11.5, 50.0) < 1e-3
    True
    """
    if crs.is_geographic:
        return 0.0
    try:
        f = Proj(crs).get_factors(lon, lat)
    except (_PyprojCRSError, ProjError, ValueError):
        return 0.0
    k = np.array([f.meridional_scale, f.parallel_scale], dtype=np.float64)
    return float(np.abs(k - 1.0).max()) if np.isfinite(k).all() else 0.0


#: Fraction of a cell by which a point may lie beyond the grid's bounds and still be on its
#: edge cell (:meth:`GridSpec.rowcol_closed`): a waypoint typed as the bounds are printed.
_EDGE_TOLERANCE = 1e-6


def _snap(v: float, res: float, rounding: Any) -> float:
    """``v`` snapped to a multiple of ``res`` with ``rounding`` (floor/ceil).

    Values already within a relative 1e-9 of a multiple snap to it, whatever their
    magnitude (UTM northings at 0.1 m cells carry float noise well above 1e-9 cells).
    """
    k = v / res
    near = round(k)
    if abs(k - near) <= 1e-9 * max(1.0, abs(k)):
        return float(near * res)
    return float(rounding(k) * res)


def _count_cells(n: float) -> int:
    """Cells needed to span ``n`` cell widths (tolerant to float noise)."""
    near = round(n)
    if abs(n - near) <= 1e-9 * max(1.0, abs(n)):
        return int(near)
    return math.ceil(n)


def metres_per_unit(crs: CRS) -> float:
    """Metres per horizontal CRS unit (1 for metres, 0.3048 for feet, ...).

    Raises
    ------
    CRSError
        For a geographic CRS.
    """
    if crs.is_geographic:
        raise CRSError(f"{crs.name!r} is geographic: its units are degrees, not lengths")
    factor = crs.axis_info[0].unit_conversion_factor if crs.axis_info else 1.0
    return float(factor)


@dataclass(frozen=True)
class Window:
    """A rectangular block of cells: ``rows row_off:row_off+height``, same for cols."""

    row_off: int
    col_off: int
    height: int
    width: int

    @property
    def slices(self) -> tuple[slice, slice]:
        """``(row_slice, col_slice)`` to index a ``(row, col)`` array."""
        return (
            slice(self.row_off, self.row_off + self.height),
            slice(self.col_off, self.col_off + self.width),
        )

    def grown(self, cells: int, shape: tuple[int, int]) -> Window:
        """This block grown by ``cells`` on every side (a halo), clipped to a grid of ``shape``.

        >>> Window(2, 0, 3, 4).grown(2, (6, 5))
        Window(row_off=0, col_off=0, height=6, width=5)
        """
        r0, c0 = max(self.row_off - cells, 0), max(self.col_off - cells, 0)
        r1 = min(self.row_off + self.height + cells, shape[0])
        c1 = min(self.col_off + self.width + cells, shape[1])
        return Window(r0, c0, r1 - r0, c1 - c0)

    @staticmethod
    def covering(windows: Sequence[Window]) -> Window:
        """The smallest block holding every one of ``windows`` (at least one)."""
        r0 = min(w.row_off for w in windows)
        c0 = min(w.col_off for w in windows)
        r1 = max(w.row_off + w.height for w in windows)
        c1 = max(w.col_off + w.width for w in windows)
        return Window(r0, c0, r1 - r0, c1 - c0)

    def overlap(self, other: Window) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
        """The slices of the block common to both, in this block's and in ``other``'s cells.

        None where they do not meet.

        >>> Window(0, 0, 4, 4).overlap(Window(2, 3, 4, 4))
        ((slice(2, 4, None), slice(3, 4, None)), (slice(0, 2, None), slice(0, 1, None)))
        """
        r0, r1 = (
            max(self.row_off, other.row_off),
            min(self.row_off + self.height, other.row_off + other.height),
        )
        c0, c1 = (
            max(self.col_off, other.col_off),
            min(self.col_off + self.width, other.col_off + other.width),
        )
        if r1 <= r0 or c1 <= c0:
            return None
        mine = (
            slice(r0 - self.row_off, r1 - self.row_off),
            slice(c0 - self.col_off, c1 - self.col_off),
        )
        theirs = (
            slice(r0 - other.row_off, r1 - other.row_off),
            slice(c0 - other.col_off, c1 - other.col_off),
        )
        return mine, theirs

    def relative_to(self, outer: Window) -> Window:
        """This block in the cells of ``outer`` (``outer``'s first cell is row 0, col 0).

        >>> Window(3, 4, 2, 2).relative_to(Window(1, 1, 6, 6))
        Window(row_off=2, col_off=3, height=2, width=2)
        """
        return Window(
            self.row_off - outer.row_off, self.col_off - outer.col_off, self.height, self.width
        )


def checked_bounds(bounds: Any, *, allow_empty: bool = False) -> Bounds:
    """``bounds`` as four finite floats ``(minx, miny, maxx, maxy)`` with min below max.

    ``allow_empty`` lets min equal max (a point or a line: :meth:`GridSpec.window` gives its
    cell).

    Raises
    ------
    InputError
        If they are not four finite numbers, or are inverted (or empty, unless allowed).

    >>> checked_bounds([0, 0, 10, 5])
    (0.0, 0.0, 10.0, 5.0)
    """
    try:
        minx, miny, maxx, maxy = (float(v) for v in bounds)
    except (TypeError, ValueError):
        raise InputError(
            f"bounds must be four numbers (minx, miny, maxx, maxy), got {bounds!r}"
        ) from None
    if not all(math.isfinite(v) for v in (minx, miny, maxx, maxy)):
        raise InputError(f"bounds must be finite numbers, got {bounds!r}")
    ok = (maxx >= minx and maxy >= miny) if allow_empty else (maxx > minx and maxy > miny)
    if not ok:
        raise InputError(
            f"bounds are {'inverted' if allow_empty else 'empty or inverted'}: {bounds}; "
            "give them as (minx, miny, maxx, maxy)"
        )
    return minx, miny, maxx, maxy


def row_strips(shape: tuple[int, ...], max_cells: int, multiple: int = 1) -> list[slice]:
    """Row slices covering a grid of ``shape``, each of at most ``max_cells`` cells where it can.

    Strips are a whole number of ``multiple`` rows (a file's tile height), at least one
    ``multiple``; the last is cut at the grid's edge.

    >>> row_strips((5, 4), 8)
    [slice(0, 2, None), slice(2, 4, None), slice(4, 5, None)]
    >>> row_strips((600, 10), 3000, multiple=256)
    [slice(0, 256, None), slice(256, 512, None), slice(512, 600, None)]
    """
    rows, cols = int(shape[0]), int(shape[1])
    step = max(multiple, (max_cells // max(cols, 1)) // multiple * multiple)
    return [slice(r, min(r + step, rows)) for r in range(0, rows, step)]


@dataclass(frozen=True)
class GridSpec:
    """A georeferenced grid: CRS, affine transform (cell -> world) and shape.

    Parameters
    ----------
    crs : pyproj.CRS
        Coordinate reference system of the world coordinates.
    transform : affine.Affine
        Maps ``(col, row)`` of a cell's upper-left corner to ``(x, y)``.
    shape : tuple of int
        ``(rows, cols)``.
    """

    crs: CRS
    transform: Affine
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        object.__setattr__(self, "crs", parse_crs(self.crs))
        if not isinstance(self.transform, Affine):
            object.__setattr__(self, "transform", Affine(*tuple(self.transform)[:6]))
        rows, cols = (int(v) for v in self.shape)
        if rows <= 0 or cols <= 0:
            raise InputError(f"grid shape must be positive, got {self.shape}")
        object.__setattr__(self, "shape", (rows, cols))
        if self.transform.determinant == 0:
            raise InputError("grid transform is singular")

    # ------------------------------------------------------------------ making
    @classmethod
    def from_bounds(
        cls,
        bounds: Bounds,
        resolution: float,
        crs: Any = "auto",
        *,
        bounds_crs: Any = None,
        align: bool | Literal["inward"] = True,
    ) -> GridSpec:
        """A north-up grid covering ``bounds`` with square cells.

        Parameters
        ----------
        bounds : (minx, miny, maxx, maxy)
            Area to cover, in ``bounds_crs`` (defaults to ``crs``).
        resolution : float
            Cell size in metres (in CRS units for a geographic ``crs``, i.e. degrees).
        crs : CRS-like or ``"auto"``
            Grid CRS. ``"auto"`` picks the WGS 84 UTM zone of the bounds' centre
            (``bounds_crs`` is then required).
        bounds_crs : CRS-like, optional
            CRS of ``bounds`` when it differs from ``crs``; the bounds are
            reprojected (edges densified).
        align : bool or "inward"
            Snap the grid's edges outward (True) or inward (``"inward"``: only
            whole cells inside the bounds) to multiples of the resolution, so grids
            made from adjoining areas share cell edges.

        Raises
        ------
        InputError
            If the resolution is not positive or the bounds are empty.
        CRSError
            If a CRS is unknown or ``"auto"`` is given without ``bounds_crs``.
        """
        if not (
            isinstance(resolution, (int, float, np.integer, np.floating))
            and not isinstance(resolution, bool)
            and math.isfinite(resolution)
            and resolution > 0
        ):
            raise InputError(f"resolution must be a positive number of metres, got {resolution!r}")
        minx, miny, maxx, maxy = checked_bounds(bounds)
        if isinstance(crs, str) and crs.lower() == "auto":
            if bounds_crs is None:
                raise CRSError('crs="auto" needs the CRS of the bounds (bounds_crs)')
            bcrs = parse_crs(bounds_crs, what="bounds CRS")
            cx, cy = (minx + maxx) / 2.0, (miny + maxy) / 2.0
            lon, lat = transform_points([cx], [cy], bcrs, _WGS84)
            gcrs = utm_crs_for_lonlat(float(lon[0]), float(lat[0]))
        else:
            gcrs = parse_crs(crs, what="grid CRS")
            bcrs = parse_crs(bounds_crs, what="bounds CRS") if bounds_crs is not None else gcrs
        if bcrs != gcrs:
            minx, miny, maxx, maxy = transform_bounds((minx, miny, maxx, maxy), bcrs, gcrs)
        res = float(resolution)
        if not gcrs.is_geographic:
            res = res / metres_per_unit(gcrs)
        if align == "inward":
            minx, miny = _snap(minx, res, math.ceil), _snap(miny, res, math.ceil)
            maxx, maxy = _snap(maxx, res, math.floor), _snap(maxy, res, math.floor)
            if not (maxx > minx and maxy > miny):
                raise InputError(f"bounds {bounds} hold no whole cell of {resolution} m")
        elif align:
            minx, miny = _snap(minx, res, math.floor), _snap(miny, res, math.floor)
            maxx, maxy = _snap(maxx, res, math.ceil), _snap(maxy, res, math.ceil)
        cols = max(1, _count_cells((maxx - minx) / res))
        rows = max(1, _count_cells((maxy - miny) / res))
        return cls(gcrs, Affine(res, 0.0, minx, 0.0, -res, maxy), (rows, cols))

    # -------------------------------------------------------------- properties
    @property
    def height(self) -> int:
        """Number of rows."""
        return self.shape[0]

    @property
    def width(self) -> int:
        """Number of columns."""
        return self.shape[1]

    @property
    def res(self) -> tuple[float, float]:
        """Cell size ``(xres, yres)`` in CRS units (both positive)."""
        t = self.transform
        return (math.hypot(t.a, t.d), math.hypot(t.b, t.e))

    @property
    def is_north_up(self) -> bool:
        """True when the transform has no rotation."""
        return self.transform.b == 0 and self.transform.d == 0

    @property
    def bounds(self) -> Bounds:
        """``(minx, miny, maxx, maxy)`` of the grid's outer cell edges."""
        xs, ys = self._corner_xy()
        return (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))

    def _corner_xy(self) -> tuple[np.ndarray, np.ndarray]:
        rows, cols = self.shape
        c = np.array([0, cols, cols, 0], dtype=np.float64)
        r = np.array([0, 0, rows, rows], dtype=np.float64)
        t = self.transform
        return t.a * c + t.b * r + t.c, t.d * c + t.e * r + t.f

    @property
    def cell_size_m(self) -> tuple[float, float]:
        """Cell size ``(dx, dy)`` in metres for a projected CRS.

        Raises
        ------
        CRSError
            For a geographic CRS, where the size varies with latitude (use
            :meth:`cell_sizes_m`).
        """
        f = metres_per_unit(self.crs)
        rx, ry = self.res
        return (rx * f, ry * f)

    @property
    def cell_area_m2(self) -> float:
        """Area of one cell in square metres (projected CRSs)."""
        dx, dy = self.cell_size_m
        return dx * dy

    def cell_sizes_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell sizes in metres per row, valid for projected and geographic CRSs.

        Returns
        -------
        dx, dy : ndarray, shape (rows,)
            East-west and north-south extent of a cell of each row, in metres.
            For a projected CRS both are constant; for a geographic CRS they are
            geodesic lengths on the WGS 84 ellipsoid at the row's centre latitude.
        """
        rows = self.shape[0]
        if not self.crs.is_geographic:
            dx, dy = self.cell_size_m
            return np.full(rows, dx), np.full(rows, dy)
        if not self.is_north_up:
            raise CRSError("cell sizes of rotated geographic grids are not supported")
        rx, ry = self.res
        _, lat = self.xy(np.arange(rows), np.zeros(rows, dtype=np.int64))
        lon0 = np.zeros(rows)
        _, _, dx = _GEOD.inv(lon0 - rx / 2, lat, lon0 + rx / 2, lat)
        _, _, dy = _GEOD.inv(
            lon0, np.clip(lat - ry / 2, -90, 90), lon0, np.clip(lat + ry / 2, -90, 90)
        )
        return np.asarray(dx, dtype=np.float64), np.asarray(dy, dtype=np.float64)

    # ------------------------------------------------------------- conversions
    def xy(
        self,
        rows: npt.ArrayLike,
        cols: npt.ArrayLike,
        offset: Literal["center", "ul"] = "center",
    ) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of cells.

        Parameters
        ----------
        rows, cols : array_like
            Cell indices (may be fractional).
        offset : {"center", "ul"}
            The cell's centre or its upper-left corner.

        Returns
        -------
        x, y : ndarray of float64
        """
        r = np.asarray(rows, dtype=np.float64)
        c = np.asarray(cols, dtype=np.float64)
        if offset == "center":
            r = r + 0.5
            c = c + 0.5
        elif offset != "ul":
            raise InputError(f"offset must be 'center' or 'ul', got {offset!r}")
        t = self.transform
        return t.a * c + t.b * r + t.c, t.d * c + t.e * r + t.f

    def fractional_rowcol(
        self, x: npt.ArrayLike, y: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Continuous ``(row, col)`` of world points (cell ``(i, j)`` spans ``[i, i+1)``)."""
        inv = ~self.transform
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        c = inv.a * xa + inv.b * ya + inv.c
        r = inv.d * xa + inv.e * ya + inv.f
        return r, c

    def rowcol(self, x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Integer ``(row, col)`` of the cells containing world points.

        Points outside the grid give indices outside ``[0, rows) x [0, cols)``;
        use :meth:`contains` to test.
        """
        r, c = self.fractional_rowcol(x, y)
        return np.floor(r).astype(np.int64), np.floor(c).astype(np.int64)

    def rowcol_closed(
        self, x: npt.ArrayLike, y: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(row, col)`` of world points with the grid's bounds closed, and which are on it.

        Like :meth:`rowcol`, but a point on the far edge of the last row or column (on the
        grid's bounds) is on that edge cell: waypoints are placed on a site's bounds.
        Points off the grid have row and column -1.

        Returns
        -------
        rows, cols : ndarray of int64
        on_grid : ndarray of bool

        Examples
        --------
        >>> g = GridSpec.from_bounds((0, 0, 4, 2), 1.0, "EPSG:32632")
        >>> g.rowcol_closed([4.0, 4.5], [0.0, 1.0])
        (array([ 1, -1]), array([ 3, -1]), array([ True, False]))
        """
        fr, fc = self.fractional_rowcol(x, y)
        rows, cols = self.shape
        eps = _EDGE_TOLERANCE  # the inverse transform errs by ~1e-9 of a cell at UTM origins
        on = (fr >= -eps) & (fr <= rows + eps) & (fc >= -eps) & (fc <= cols + eps)
        r = np.clip(np.floor(np.where(on, fr, 0.0)), 0, rows - 1).astype(np.int64)
        c = np.clip(np.floor(np.where(on, fc, 0.0)), 0, cols - 1).astype(np.int64)
        return np.where(on, r, -1), np.where(on, c, -1), np.asarray(on)

    def cell_index(self, x: npt.ArrayLike, y: npt.ArrayLike) -> np.ndarray:
        """Flat cell indices ``row * cols + col`` of world points; -1 off the grid.

        The fast path for binning many points (one compiled pass, no temporaries).

        Parameters
        ----------
        x, y : array_like, shape (n,)
            Coordinates in the grid's CRS.

        Returns
        -------
        ndarray of int64, shape (n,)
        """
        from trailblazer._grid_kernels import flat_cell_index

        xa = np.ascontiguousarray(x, dtype=np.float64).ravel()
        ya = np.ascontiguousarray(y, dtype=np.float64).ravel()
        if xa.shape != ya.shape:
            raise InputError(f"x and y differ in length: {xa.shape} vs {ya.shape}")
        inv = ~self.transform
        out = np.empty(xa.shape[0], dtype=np.int64)
        coeffs = np.array([inv.a, inv.b, inv.c, inv.d, inv.e, inv.f], dtype=np.float64)
        flat_cell_index(xa, ya, coeffs, self.shape[0], self.shape[1], out)
        return out

    def contains(self, x: npt.ArrayLike, y: npt.ArrayLike) -> np.ndarray:
        """Boolean mask of world points that fall on a cell of the grid."""
        r, c = self.rowcol(x, y)
        return (r >= 0) & (r < self.shape[0]) & (c >= 0) & (c < self.shape[1])

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of all cell centres, each of shape ``(rows, cols)``."""
        rr, cc = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        return self.xy(rr, cc)

    def lonlat(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Longitude/latitude (WGS 84) of cell centres."""
        x, y = self.xy(rows, cols)
        return transform_points(x, y, self.crs, _WGS84)

    # ------------------------------------------------------------------ windows
    def window(self, bounds: Bounds, *, bounds_crs: Any = None, clip: bool = True) -> Window:
        """Cells covering ``bounds`` (outward-rounded).

        Raises
        ------
        InputError
            If the bounds are not four finite numbers or are inverted (a point is one cell).
        NoOverlapError
            If ``clip`` and the bounds do not overlap the grid.
        """
        bounds = checked_bounds(bounds, allow_empty=True)
        if bounds_crs is not None and parse_crs(bounds_crs) != self.crs:
            bounds = transform_bounds(bounds, bounds_crs, self.crs)
        minx, miny, maxx, maxy = bounds
        r, c = self.fractional_rowcol([minx, maxx, maxx, minx], [miny, miny, maxy, maxy])
        r0, r1 = int(math.floor(r.min() + 1e-9)), int(math.ceil(r.max() - 1e-9))
        c0, c1 = int(math.floor(c.min() + 1e-9)), int(math.ceil(c.max() - 1e-9))
        if clip:
            r0, c0 = max(r0, 0), max(c0, 0)
            r1, c1 = min(r1, self.shape[0]), min(c1, self.shape[1])
            if r1 <= r0 or c1 <= c0:
                raise NoOverlapError(f"bounds {bounds} do not overlap the grid {self.bounds}")
        return Window(r0, c0, max(r1 - r0, 1), max(c1 - c0, 1))

    def subgrid(self, window: Window) -> GridSpec:
        """The grid of the cells in ``window``."""
        t = self.transform @ Affine.translation(window.col_off, window.row_off)
        return GridSpec(self.crs, t, (window.height, window.width))

    def scaled(self, factor: float) -> GridSpec:
        """A grid over the same area with cells ``factor`` times smaller (factor > 1 = finer)."""
        if factor <= 0:
            raise InputError(f"scale factor must be positive, got {factor}")
        return self.resampled(
            (max(1, round(self.shape[0] * factor)), max(1, round(self.shape[1] * factor)))
        )

    def resampled(self, shape: tuple[int, int]) -> GridSpec:
        """A grid over the same area with ``shape`` (rows, cols) cells."""
        rows, cols = (int(v) for v in shape)
        if rows <= 0 or cols <= 0:
            raise InputError(f"grid shape must be positive, got {shape}")
        t = self.transform @ Affine.scale(self.shape[1] / cols, self.shape[0] / rows)
        return GridSpec(self.crs, t, (rows, cols))

    def at_most(self, max_cells: int) -> GridSpec:
        """This grid, or a coarser one over the same area with at most ``max_cells`` cells
        (pictures of large grids are drawn on it).

        >>> g = GridSpec("EPSG:32632", Affine(1, 0, 0, 0, -1, 6000), (6000, 4000))
        >>> g.at_most(1000).shape, g.at_most(10**8) == g
        ((38, 25), True)
        """
        rows, cols = self.shape
        if rows * cols <= max_cells:
            return self
        k = math.sqrt(rows * cols / max_cells)
        return self.resampled((max(1, int(rows // k)), max(1, int(cols // k))))

    def overlaps(self, bounds: Bounds, bounds_crs: Any = None) -> bool:
        """Whether ``bounds`` (in ``bounds_crs``, default the grid's CRS) overlap the grid."""
        if bounds_crs is not None and parse_crs(bounds_crs) != self.crs:
            bounds = transform_bounds(bounds, bounds_crs, self.crs)
        a = self.bounds
        return bounds[0] < a[2] and bounds[2] > a[0] and bounds[1] < a[3] and bounds[3] > a[1]

    def require_overlap(self, bounds: Bounds, bounds_crs: Any, what: str) -> None:
        """Raise :class:`NoOverlapError` naming ``what`` if it misses the grid."""
        if not self.overlaps(bounds, bounds_crs):
            raise NoOverlapError(
                f"{what}: does not overlap the requested area {self.bounds} ({self.crs.name})"
            )

    # ------------------------------------------------------------------- misc
    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable description (CRS as WKT)."""
        return {
            "crs": self.crs.to_wkt(),
            "transform": list(self.transform)[:6],
            "shape": list(self.shape),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GridSpec:
        """Inverse of :meth:`to_dict`."""
        return cls(parse_crs(d["crs"]), Affine(*d["transform"]), tuple(d["shape"]))  # type: ignore[arg-type]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GridSpec):
            return NotImplemented
        return (
            self.shape == other.shape
            and self.crs == other.crs
            and self.transform.almost_equals(other.transform, precision=1e-9)
        )

    def __hash__(self) -> int:
        return hash(
            (self.shape, tuple(round(v, 6) for v in tuple(self.transform)[:6]), self.crs.to_wkt())
        )

    def __repr__(self) -> str:
        code = self.crs.to_epsg()
        crs = f"EPSG:{code}" if code else self.crs.name
        return f"GridSpec(crs={crs}, shape={self.shape}, res={self.res}, bounds={self.bounds})"
