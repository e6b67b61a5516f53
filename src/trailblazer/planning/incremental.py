"""A live global costmap with incremental replanning.

:class:`GlobalCostmap` keeps the costmap of a site and a goal. Observations (a local costmap
raster, or impassable polygons in world coordinates) update the affected cells with a fusion
rule, and :meth:`GlobalCostmap.plan` returns the exact minimum-cost path from any start.

How replanning stays exact and cheap (a bounded repair)
------------------------------------------------------
The map keeps a field ``F`` with two invariants: ``F(goal) = 0`` and ``F`` is *consistent* —
``F(u) <= c(u, v) + F(v)`` for every move ``(u, v)``. Summing the inequality along any path to the
goal shows ``F`` is a lower bound on the true cost-to-go, so A* with heuristic ``F`` returns an
exactly optimal path (the same cost as a full replan).

* At start ``F`` is the exact cost-to-go (one Dijkstra from the goal): A* then walks straight
  down the optimal path, settling little more than its cells.
* A cost *increase* keeps ``F`` consistent (edge costs only grew) — nothing to do; A* explores
  around the changed area only as far as the detour requires.
* A cost *decrease* may break consistency on edges touching the changed cells. Those cells and
  their neighbours are relaxed, and lowered values propagate in Dijkstra order
  (:func:`trailblazer.planning._kernels.relax_field`); values are only ever lowered, so the work
  is bounded by the cells whose cost-to-go actually improves.

Because the field is rooted at the goal, the start may move freely between plans (the vehicle
drives); work arrays are stamped with a generation counter, so a plan costs nothing of size
``O(cells)``.

Two things keep many edits cheap on large maps:

* Increases leave ``F`` a lower bound that grows looser behind each one, so searches widen.
  :meth:`GlobalCostmap.snapshot`, :meth:`~GlobalCostmap.exact_field` (one Dijkstra whose
  kernel releases the GIL: it may run in another thread while edits go on) and
  :meth:`~GlobalCostmap.adopt_field` (the edits made meanwhile repaired into it) make ``F``
  exact again.
* A search that settles more than a budget (an eighth of the cells, at least 10⁶) first checks
  that the goal is reachable at all (8-connected components of the passable cells,
  :func:`scipy.ndimage.label`): a route cut by an observation is then reported without
  settling every cell the start can reach.

Examples
--------
>>> g = GridSpec.from_bounds((0, 0, 50, 30), 10, "EPSG:32632")
>>> gm = GlobalCostmap(Raster(np.ones((3, 5)), g, ("cost",)), goal=(45, 15))
>>> round(gm.plan((5, 15)).cost, 6)
40.0
>>> gm.observe_polygons([{"type": "Polygon", "coordinates": [[(30, 10), (40, 10), (40, 20),
...                        (30, 20), (30, 10)]]}])
1
>>> round(gm.plan((5, 15)).cost, 6)
48.284271
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from trailblazer.errors import InputError, InputFileError, NoPathError
from trailblazer.grid import GridSpec, parse_crs, transform_points
from trailblazer.io.geotiff import read_raster
from trailblazer.io.observations import holds_observations, read_observations
from trailblazer.io.vector import read_polygons
from trailblazer.planning import _kernels as K
from trailblazer.planning.layout import Layout
from trailblazer.planning.observations import apply_observations, area_cells
from trailblazer.planning.search import (
    PlannedPath,
    _nmoves,
    _pad,
    _run,
    _trace_path,
    bucket_params,
    bucket_queue,
    bucket_run,
    cost_band,
    costmap_array,
    doubled,
    grid_cell_size,
    negative_cost_problem,
    planned_from_cells,
    resume,
    target,
    world_to_cells,
)
from trailblazer.raster import Raster

__all__ = [
    "GlobalCostmap",
    "fuse",
    "observation_cells",
    "polygon_cells",
    "update_costmap",
    "update_costmap_file",
]

log = logging.getLogger(__name__)

_RULES = ("replace", "max", "blend")


def fuse(
    old: np.ndarray, new: np.ndarray, rule: str, confidence: npt.ArrayLike = 1.0
) -> np.ndarray:
    """Combine current costs with observed ones.

    Parameters
    ----------
    old, new : ndarray
        Current and observed costs (same shape; ``inf`` = impassable).
    rule : {"replace", "max", "blend"}
        ``replace``: the observation wins; ``max``: the costlier of the two (an observation can
        only make things worse); ``blend``: ``(1 - w) old + w new`` with ``w = confidence``
        (where ``w == 1`` this is ``new``, where ``w == 0`` it is ``old``; ``inf`` on either side
        with a non-zero weight stays ``inf``).
    confidence : float or ndarray in [0, 1]

    Examples
    --------
    >>> fuse(np.array([1.0, 4.0]), np.array([3.0, 2.0]), "max").tolist()
    [3.0, 4.0]
    >>> fuse(np.array([1.0]), np.array([3.0]), "blend", 0.25).tolist()
    [1.5]
    """
    if rule == "replace":
        return np.array(new, dtype=np.float64)
    if rule == "max":
        out_max: np.ndarray = np.fmax(old, new)
        return out_max
    if rule == "blend":
        w = np.broadcast_to(np.asarray(confidence, dtype=np.float64), np.shape(old))
        if np.any((w < 0) | (w > 1)) or np.any(np.isnan(w)):
            raise InputError("blend confidence must lie in [0, 1]")
        with np.errstate(invalid="ignore"):
            out = (1.0 - w) * old + w * new
        out = np.where(w == 1.0, new, np.where(w == 0.0, old, out))
        return np.asarray(out, dtype=np.float64)
    raise InputError(f"unknown fusion rule {rule!r}; use one of {_RULES}")


class GlobalCostmap:
    """A site costmap that accepts observations and replans incrementally to a fixed goal.

    Parameters
    ----------
    costmap : Raster
        Projected costmap (nodata/NaN/inf = impassable).
    goal : (x, y)
        Goal in ``crs`` (default: the costmap's CRS).
    crs : CRS-like, optional
    band : str, optional
        Cost band of a multi-band raster.
    connectivity : {8, 4}
    """

    def __init__(
        self,
        costmap: Raster,
        goal: tuple[float, float],
        *,
        crs: Any = None,
        band: str | None = None,
        connectivity: int = 8,
    ) -> None:
        arr = costmap_array(costmap, band)
        self.grid = costmap.grid
        self._dy, self._dx = grid_cell_size(self.grid)
        self._nmoves = _nmoves(connectivity)
        h, w = arr.shape
        self._shape = (h, w)
        # row-major: the field kernels and the observation updates read it (see .layout)
        self._layout = Layout.row_major((h, w))
        self._wp = self._layout.stride  # the padded width
        self._costp, _ = _pad(arr, self._layout)
        finite = arr[np.isfinite(arr)]
        # bounds on the passable costs (kept valid, not tight, as observations arrive)
        self._cmin = float(finite.min()) if finite.size else 0.0
        self._cmax = float(finite.max()) if finite.size else 0.0
        g = world_to_cells(self.grid, [goal], crs, names=["goal"])[0]
        if not np.isfinite(arr[g[0], g[1]]):
            raise InputError(f"goal at {goal} (cell row {g[0]}, col {g[1]}) is impassable")
        self.goal_cell = (int(g[0]), int(g[1]))
        self._goal_p = int(self._layout.index(g))
        self._field = self.exact_field(self._costp)
        npad = self._costp.shape[0]
        self._dist = np.empty(npad)
        self._par = np.empty(npad, dtype=np.uint8)
        self._stamp = np.zeros(npad, dtype=np.int32)
        self._gen = 0
        self._hk = np.empty(4096)
        self._hv = np.empty(4096, dtype=np.int64)
        self.last_expanded = 0
        self.last_relaxed = 0
        # cells a search settles before it checks that the goal can be reached at all
        self._budget = max(1_000_000, h * w // 8)
        self._version = 0  # edits so far
        self._pending: int | None = None  # version of the snapshot an exact field is made from
        self._edits: list[tuple[int, tuple[slice, slice]]] = []  # windows edited since then

    # ----------------------------------------------------------------- state
    @property
    def costs(self) -> np.ndarray:
        """Current ``(H, W)`` float64 costs (a read-only view; ``inf`` = impassable)."""
        v = self._costp.reshape(self._shape[0] + 2, self._wp)[1:-1, 1:-1]
        v = v.view()
        v.flags.writeable = False
        return v

    def raster(self) -> Raster:
        """The current costmap as a one-band ``cost`` raster."""
        return Raster(np.array(self.costs), self.grid, ("cost",))

    # ---------------------------------------------------------------- updates
    def update_cells(
        self, window: tuple[slice, slice], new_costs: np.ndarray, mask: np.ndarray | None = None
    ) -> int:
        """Set the costs of the cells ``costs[window][mask]`` and repair the heuristic field.

        Returns the number of cells whose cost changed.

        Raises
        ------
        InputError
            If the window's slices step (only blocks of cells are windows), or
            ``new_costs`` holds negative costs.
        """
        rs, cs = window
        r0, _, r_step = rs.indices(self._shape[0])  # negative or open bounds as numpy has them
        c0, _, c_step = cs.indices(self._shape[1])
        if r_step != 1 or c_step != 1:
            raise InputError(f"a window is a block of cells: its slices cannot step, got {window}")
        inner = self._costp.reshape(self._shape[0] + 2, self._wp)[1:-1, 1:-1]
        old = inner[window]
        try:  # as numpy assigns: the window clipped to the grid, the costs broadcast to it
            new = np.array(np.broadcast_to(new_costs, old.shape), dtype=np.float64)
            if mask is not None:
                mask = np.broadcast_to(np.asarray(mask, dtype=bool), old.shape)
        except ValueError:
            raise InputError(
                f"new costs of shape {np.shape(new_costs)} (mask "
                f"{None if mask is None else np.shape(mask)}) do not fit the window {window}, "
                f"{old.shape[0]} × {old.shape[1]} cells of the {self._shape[0]} × "
                f"{self._shape[1]} grid"
            ) from None
        new[np.isnan(new)] = np.inf
        problem = negative_cost_problem(new, (r0, c0))
        if problem:
            raise InputError(f"observation has {problem}")
        changed = old != new
        if mask is not None:
            changed &= mask
        if not changed.any():
            return 0
        old[changed] = new[changed]
        fin = new[changed]
        fin = fin[np.isfinite(fin)]
        if fin.size:
            self._cmin = min(self._cmin, float(fin.min()))
            self._cmax = max(self._cmax, float(fin.max()))
        self._version += 1
        if self._pending is not None:
            self._edits.append((self._version, window))
        # Seeds: changed cells and their neighbours (every edge whose cost changed).
        grown = ndimage.binary_dilation(np.pad(changed, 1), np.ones((3, 3), dtype=bool))
        rr, cc = np.nonzero(grown)
        # local cell (i - 1, j - 1) of the window is padded-global (r0 + i, c0 + j)
        seeds = (rr + r0) * self._wp + (cc + c0)
        seeds = seeds[self._costp[seeds] < np.inf]
        self._repair(seeds)
        return int(changed.sum())

    def _repair(self, seeds: np.ndarray) -> None:
        """Lower the field at ``seeds`` and propagate (bucket queue when it applies, else heap)."""
        if len(seeds) + 16 > self._hk.shape[0]:
            self._hk = np.empty(2 * len(seeds) + 4096)
            self._hv = np.empty(2 * len(seeds) + 4096, dtype=np.int64)
        geom = (self._dy, self._dx, self._nmoves)
        n = K.relax_seeds(self._costp, self._wp, self._field, seeds, *geom, self._hk, self._hv)
        self.last_relaxed = 0
        if n == 0:
            return
        plan = bucket_params(self._cmin, self._cmax, *geom, 0.0)
        if plan is not None and self._bucket_repair(n, plan):
            return
        state = np.zeros(2, dtype=np.int64)

        def kernel(hk: np.ndarray, hv: np.ndarray, m: int) -> tuple[int, int]:
            return K.relax_field(self._costp, self._wp, self._field, *geom, hk, hv, m, state)

        self._hk, self._hv, _ = resume(kernel, self._hk, self._hv, n)
        self.last_relaxed = int(state[0])

    def _bucket_repair(self, n: int, plan: tuple[float, int, float]) -> bool:
        """Propagate the lowered seeds with the bucket queue (exact, like Dijkstra).

        Returns False (nothing done) when the seeds' keys span too many buckets.
        """
        inv, nb_jump, h = plan
        kb = (self._hk[:n] * inv).astype(np.int64)  # the same truncation the kernel applies
        nb = nb_jump + int(kb.max()) - int(kb.min()) + 1
        if nb > 1 << 22:
            return False
        queue = bucket_queue(kb, self._hv[:n].copy(), nb)
        closed = K.settled_bits(self._costp.shape[0])
        tgt = target(np.zeros(0, dtype=np.int64), 0, self._layout)
        geom = (self._dy, self._dx, self._nmoves)
        self.last_relaxed = bucket_run(
            self._costp,
            self._layout,
            tgt,
            geom,
            (inv, nb, h),
            self._field,
            self._par,
            closed,
            queue,
        )
        return True

    def _connected(self, start: tuple[int, int]) -> bool:
        """Whether ``start`` and the goal are in one 8-connected component of passable cells."""
        passable = np.isfinite(self._costp.reshape(self._shape[0] + 2, self._wp)[1:-1, 1:-1])
        labels, _ = ndimage.label(passable, structure=np.ones((3, 3), dtype=bool))
        return bool(labels[start] == labels[self.goal_cell])

    # ------------------------------------------------------- an exact field again
    def snapshot(self) -> tuple[np.ndarray, int]:
        """A copy of the costs (padded, flat) and the edit count, for :meth:`exact_field`.

        Cost increases leave the field a valid but lower bound, so searches behind many of them
        widen; an exact field made from a snapshot (in another thread if need be, while edits go
        on) and adopted with :meth:`adopt_field` makes them narrow again.
        """
        self._pending = self._version
        self._edits = []
        return self._costp.copy(), self._version

    def exact_field(self, costp: np.ndarray) -> np.ndarray:
        """The exact cost-to-go to the goal on padded costs ``costp`` (one Dijkstra).

        Reads only its arguments and immutable geometry, and its kernels release the GIL: it
        may run in another thread while this map takes edits.
        """
        field, _, _ = _run(
            costp,
            self._layout,
            np.array([self._goal_p]),
            np.zeros(0, dtype=np.int64),
            0,
            self._dy,
            self._dx,
            self._nmoves,
            0.0,
        )
        return field

    def adopt_field(self, field: np.ndarray, version: int) -> None:
        """Use ``field``, exact for the costs at edit ``version``; repair what was edited since.

        Edits after the snapshot are re-applied to it as :meth:`update_cells` applies them (the
        cells of their windows and their neighbours relaxed), so it is consistent for the
        current costs, and exact where no cost rose since.
        """
        if self._pending != version:
            raise InputError(f"field of edit {version} does not match the snapshot taken")
        self._field = field
        for _, (rs, cs) in self._edits:
            r0, r1, _ = rs.indices(self._shape[0])
            c0, c1, _ = cs.indices(self._shape[1])
            # the window's cells and their neighbours, in padded indices (see update_cells)
            rr, cc = np.mgrid[r0 : r1 + 2, c0 : c1 + 2]
            seeds = (rr * self._wp + cc).ravel()
            self._repair(seeds[self._costp[seeds] < np.inf])
        self._pending = None
        self._edits = []

    def observe(
        self,
        observation: Raster,
        *,
        rule: str = "replace",
        band: str | None = None,
        confidence: float | str = 1.0,
    ) -> int:
        """Fuse a local costmap raster into the map (see :func:`observation_cells`).

        Returns
        -------
        int
            Cells whose cost changed.
        """
        upd = observation_cells(
            self.grid, self.costs, observation, rule=rule, band=band, confidence=confidence
        )
        return 0 if upd is None else self.update_cells(*upd)

    def observe_polygons(self, polygons: list[Any], *, crs: Any = None) -> int:
        """Make the cells whose centre lies in any polygon impassable.

        Returns
        -------
        int
            Cells whose cost changed.
        """
        upd = polygon_cells(self.grid, self.costs, polygons, crs=crs)
        return 0 if upd is None else self.update_cells(*upd)

    # --------------------------------------------------------------- planning
    def plan(self, start: tuple[float, float], *, crs: Any = None) -> PlannedPath:
        """Exact minimum-cost path from ``start`` (world coordinates) to the goal.

        Raises
        ------
        InputError
            Start outside the map or on an impassable cell.
        NoPathError
            If the goal cannot be reached.
        """
        s = world_to_cells(self.grid, [start], crs, names=["start"])[0]
        return self.plan_cell((int(s[0]), int(s[1])))

    def plan_cell(self, start: tuple[int, int]) -> PlannedPath:
        """:meth:`plan` from a ``(row, col)`` cell."""
        r, c = (int(v) for v in start)
        if not (0 <= r < self._shape[0] and 0 <= c < self._shape[1]):  # index() would wrap
            raise InputError(
                f"start cell (row {r}, col {c}) is outside the {self._shape[0]} × "
                f"{self._shape[1]} grid"
            )
        sp = int(self._layout.index((r, c)))
        if not self._costp[sp] < np.inf:
            raise InputError(f"start cell (row {r}, col {c}) is impassable")
        if not self._field[sp] < np.inf:
            raise NoPathError(f"no path from cell {start} to the goal {self.goal_cell}")
        self._gen += 1
        if self._gen >= 2**30 - 1:  # int32 stamps: start the generations over
            self._stamp[:] = 0
            self._gen = 1
        gen = self._gen
        self._dist[sp] = 0.0
        self._par[sp] = K.NO_PARENT
        self._stamp[sp] = 2 * gen
        self._hk[0] = self._field[sp]
        self._hv[0] = sp
        # [expanded, reached, budget]: past the budget, check that the goal can be reached at all
        # (a cut route would otherwise settle every cell the start can reach)
        state = np.array([0, 0, self._budget], dtype=np.int64)

        def kernel(hk: np.ndarray, hv: np.ndarray, m: int) -> tuple[int, int]:
            return K.astar_field(
                self._costp,
                self._wp,
                self._goal_p,
                self._field,
                self._dy,
                self._dx,
                self._nmoves,
                self._dist,
                self._par,
                self._stamp,
                gen,
                hk,
                hv,
                m,
                state,
            )

        n = 1
        while True:
            status, n = kernel(self._hk, self._hv, n)
            if status == K.HEAP_FULL:
                self._hk, self._hv = doubled(self._hk, self._hv)
            elif status == K.PAUSED:
                if not self._connected(start):
                    self.last_expanded = int(state[0])
                    raise NoPathError(f"no path from cell {start} to the goal {self.goal_cell}")
                state[2] = np.iinfo(np.int64).max
            else:
                break
        self.last_expanded = int(state[0])
        if not state[1]:
            raise NoPathError(f"no path from cell {start} to the goal {self.goal_cell}")
        cells = _trace_path(self._par, self._layout, self._goal_p)
        return planned_from_cells(
            self.grid, cells, float(self._dist[self._goal_p]), self.last_expanded
        )


Update = tuple[tuple[slice, slice], np.ndarray, np.ndarray]


def observation_cells(
    grid: GridSpec,
    costs: np.ndarray,
    observation: Raster,
    *,
    rule: str = "replace",
    band: str | None = None,
    confidence: float | str = 1.0,
) -> Update | None:
    """New costs of the map cells an observation raster covers.

    The observation (any grid, any CRS) is sampled at the centres of the map's cells (nearest
    cell); cells outside it or on its nodata keep their cost.

    Parameters
    ----------
    grid : GridSpec
        The map's grid.
    costs : ndarray, shape (H, W)
        Current map costs.
    observation : Raster
        Local costs.
    rule : {"replace", "max", "blend"}
        See :func:`fuse`.
    band : str, optional
        Cost band of the observation (default ``cost`` or its first band).
    confidence : float or str
        Blend weight, or the name of an observation band of per-cell weights.

    Returns
    -------
    (window slices, new costs, mask) or None
        None when the observation misses the map.
    """
    if rule not in _RULES:
        raise InputError(f"unknown fusion rule {rule!r}; use one of {_RULES}")
    if band is None:
        names = [b for b in observation.band_names if b != confidence]
        band = "cost" if "cost" in names else names[0]
    obs_cost = np.array(observation.band(band), dtype=np.float64)
    valid = observation.valid_mask(band)
    ogrid = observation.grid
    try:
        win = grid.window(ogrid.bounds, bounds_crs=ogrid.crs)
    except InputError:
        log.warning("observation does not overlap the costmap; ignored")
        return None
    sub = grid.subgrid(win)
    x, y = sub.cell_centers()
    if parse_crs(ogrid.crs) != grid.crs:
        x, y = transform_points(x, y, grid.crs, ogrid.crs)
    orow, ocol = ogrid.rowcol(x, y)
    inside = (orow >= 0) & (orow < ogrid.shape[0]) & (ocol >= 0) & (ocol < ogrid.shape[1])
    orow = np.clip(orow, 0, ogrid.shape[0] - 1)
    ocol = np.clip(ocol, 0, ogrid.shape[1] - 1)
    mask = inside & valid[orow, ocol]
    sampled = obs_cost[orow, ocol]
    sampled[~mask] = 0.0
    if isinstance(confidence, str):
        w: Any = np.array(observation.band(confidence), dtype=np.float64)[orow, ocol]
        w[~mask] = 0.0
    else:
        w = float(confidence)
    old = np.array(costs[win.slices], dtype=np.float64)
    problem = negative_cost_problem(np.where(mask, sampled, np.nan), (win.row_off, win.col_off))
    if problem:
        raise InputError(f"observation band {band!r} has {problem}")
    new = fuse(old, sampled, rule, w)
    return win.slices, new, mask


def polygon_cells(
    grid: GridSpec, costs: np.ndarray, polygons: list[Any], *, crs: Any = None
) -> Update | None:
    """Cells whose centre lies in any polygon, set impassable.

    Parameters
    ----------
    polygons : list of shapely geometries or GeoJSON-like mappings
        In ``crs`` (default: the map's CRS; ``"EPSG:4326"`` for GeoJSON files).

    Returns
    -------
    (window slices, new costs, mask) or None
        None when the polygons miss the map.
    """
    import shapely
    from rasterio.features import geometry_mask
    from shapely.geometry import mapping, shape

    geoms = [shape(p) if isinstance(p, dict) else p for p in polygons]
    geoms = [g for g in geoms if not g.is_empty]
    if not geoms:
        return None
    if crs is not None and parse_crs(crs) != grid.crs:
        src = parse_crs(crs)

        def _tr(xy: np.ndarray) -> np.ndarray:
            return np.stack(transform_points(xy[:, 0], xy[:, 1], src, grid.crs), axis=1)

        geoms = [shapely.transform(g, _tr) for g in geoms]
    minx = min(g.bounds[0] for g in geoms)
    miny = min(g.bounds[1] for g in geoms)
    maxx = max(g.bounds[2] for g in geoms)
    maxy = max(g.bounds[3] for g in geoms)
    try:
        win = grid.window((minx, miny, maxx, maxy))
    except InputError:
        log.warning("observation polygons do not overlap the costmap; ignored")
        return None
    sub = grid.subgrid(win)
    inside = geometry_mask(
        [mapping(g) for g in geoms], out_shape=sub.shape, transform=sub.transform, invert=True
    )
    new = np.array(costs[win.slices], dtype=np.float64)
    new[inside] = np.inf
    return win.slices, new, inside


def update_costmap(
    costmap: Raster,
    observation: Raster | Sequence[Any],
    *,
    rule: str = "replace",
    band: str | None = None,
    obs_band: str | None = None,
    confidence: float | str = 1.0,
    crs: Any = None,
) -> tuple[Raster, int]:
    """Fuse an observation into a costmap raster.

    Parameters
    ----------
    costmap : Raster
        The costmap (``inf`` = impassable; NaN/nodata = unknown).
    observation : Raster, sequence of polygons, or sequence of observations
        Local costs (fused by ``rule``); polygons (shapely or GeoJSON-like, set impassable);
        or a site's observations (:class:`~trailblazer.io.observations.Observation`: each
        impassable, scaled or cleared, by
        :func:`~trailblazer.planning.observations.apply_observations`, the one rule).
    rule, obs_band, confidence
        See :func:`observation_cells` (local costs only).
    band : str, optional
        Cost band of a multi-band costmap.
    crs : optional
        CRS of the polygons or observations (default: the costmap's).

    Returns
    -------
    (Raster, int)
        The updated costmap and the number of cells changed. A one-band costmap comes back
        as one float64 ``cost`` band; a multi-band one keeps every band (as float64), only
        ``band`` updated. Unknown cells the observation does not cover stay unknown (nodata,
        NaN if the costmap has none); those it covers take its value (local costs: whatever
        the rule, there being nothing to fuse with).
    """
    name = cost_band(costmap, band)
    costs = costmap_array(costmap, name)
    unknown = ~costmap.valid_mask(name)
    before = costs.copy()
    covered = np.zeros(costs.shape, bool)
    if isinstance(observation, Raster):
        _fuse_local(costs, unknown, covered, costmap.grid, observation, rule, obs_band, confidence)
    elif len(observation) and all(hasattr(o, "action") for o in observation):
        _apply_reports(costs, covered, costmap, name, observation, crs)
    else:
        upd = polygon_cells(costmap.grid, costs, list(observation), crs=crs)
        if upd is not None:
            win, new, mask = upd
            costs[win][mask] = new[mask]
            covered[win] = mask
    n = int((covered & (costs != before)).sum())
    return _with_costs(costmap, name, costs, unknown & ~covered), n


def update_costmap_file(
    costmap: str | os.PathLike[str],
    observation: str | os.PathLike[str],
    *,
    rule: str = "replace",
    band: str | None = None,
    confidence: float = 1.0,
) -> tuple[Raster, int]:
    """:func:`update_costmap` of two files: a costmap GeoTIFF and an observation.

    The observation is a GeoTIFF of local costs, a GeoJSON of polygons (WGS 84, set
    impassable) or a site's observations file (:func:`~trailblazer.io.observations.
    holds_observations`: applied by their actions).

    Raises
    ------
    InputFileError
        Unreadable files, and bad values of either (negative costs, an observation outside
        the costmap), naming the file.
    InputError
        Bad options (``rule``, ``band``, ``confidence``).
    """
    raster = read_raster(costmap)
    polygons = Path(observation).suffix.lower() in (".geojson", ".json")
    if not polygons:
        obs: Any = read_raster(observation)
    elif holds_observations(observation):
        obs = read_observations(observation)
    else:
        obs = read_polygons(observation)
    crs = "EPSG:4326" if polygons else None  # GeoJSON is WGS 84; a raster has its own CRS
    try:
        updated, n = update_costmap(
            raster, obs, rule=rule, band=band, confidence=confidence, crs=crs
        )
    except InputError as exc:  # bad values of one file ("observation ...", "costmap ..."): name it
        msg = str(exc)
        if isinstance(exc, InputFileError) or not msg.startswith(("observation", "costmap")):
            raise
        raise InputFileError(
            observation if msg.startswith("observation") else costmap, msg
        ) from None
    _refuse_new_zero_costs(raster, updated, observation)
    return updated, n


def _refuse_new_zero_costs(
    before: Raster, after: Raster, observation: str | os.PathLike[str]
) -> None:
    """A costmap file's passable cells cost > 0 (:mod:`.costmap_file`: plan refuses 0), so
    an observation that brings costs of 0 into one is refused (the file was written, and
    plan then refused it). In memory, :class:`GlobalCostmap` plans zero costs."""
    with np.errstate(invalid="ignore"):
        new = (after.data == 0) & (before.data != 0)
    if new.any():
        raise InputFileError(
            observation,
            f"it brings costs of 0 into {int(new.sum())} cell(s) of the costmap; a costmap "
            "file's passable cells cost > 0 (plan refuses 0): give the observation's free "
            "ground a small positive cost",
        )


def _fuse_local(
    costs: np.ndarray,
    unknown: np.ndarray,
    covered: np.ndarray,
    grid: GridSpec,
    observation: Raster,
    rule: str,
    obs_band: str | None,
    confidence: float | str,
) -> None:
    """:func:`observation_cells` into ``costs`` in place; unknown cells take the observation's."""
    upd = observation_cells(
        grid, costs, observation, rule=rule, band=obs_band, confidence=confidence
    )
    if upd is None:
        return
    win, new, mask = upd
    if rule != "replace" and unknown[win].any():
        own = observation_cells(  # (the same band: confidence names the weights, if a band)
            grid, costs, observation, rule="replace", band=obs_band, confidence=confidence
        )
        assert own is not None  # the same window as upd's
        new = np.where(unknown[win], own[1], new)
    costs[win][mask] = new[mask]
    covered[win] = mask


def _apply_reports(
    costs: np.ndarray,
    covered: np.ndarray,
    costmap: Raster,
    name: str,
    observations: Sequence[Any],
    crs: Any,
) -> None:
    """Observations (impassable / scale / clear) into ``costs`` in place."""
    crs = costmap.grid.crs if crs is None else crs
    cells = [
        area_cells(costmap.grid, o.polygon, crs=crs, what=f"observation {i + 1}")
        for i, o in enumerate(observations)
    ]
    out = apply_observations(costmap, observations, band=name, crs=crs, cells=cells)
    for c in cells:
        covered[c.window.slices] |= c.mask
    costs[covered] = out.band("cost")[covered]


def _with_costs(costmap: Raster, name: str, costs: np.ndarray, unknown: np.ndarray) -> Raster:
    """The costmap with band ``name`` set to ``costs``, the ``unknown`` cells nodata."""
    nodata = float("nan") if costmap.nodata is None else float(costmap.nodata)
    costs[unknown] = nodata
    if costmap.count == 1:
        return Raster(costs, costmap.grid, ("cost",), nodata=nodata, tags=costmap.tags)
    data = costmap.data.astype(np.float64)
    data[costmap.band_names.index(name)] = costs
    return Raster(data, costmap.grid, costmap.band_names, nodata=nodata, tags=costmap.tags)
