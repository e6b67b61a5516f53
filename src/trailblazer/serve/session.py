"""A planning session over a built site: waypoints, observations, the route, undo.

:class:`PlanningSession` is what ``trailblazer serve`` holds in memory and its JSON API calls
(:mod:`trailblazer.serve.api`); it has no web code and is usable from Python alone.

* The costs are the site's model costmap with its observations applied
  (:mod:`trailblazer.planning.observations`, the rule ``trailblazer run`` applies too), then the
  site's inflation. An observation rewrites only the cells of its window (grown by the inflation
  radius) and repairs the planner's fields there.
* Each leg is planned by a :class:`~trailblazer.planning.incremental.GlobalCostmap` rooted at
  the leg's end (one per distinct goal, kept while a leg uses it): after an observation a leg
  is replanned exactly from the repaired field, without a search from scratch; a leg whose
  path saw no cost rise, when no cost fell, is kept as it is. Moving a waypoint computes the
  field of its new cell (one Dijkstra over the site).
* Cost increases leave a field a valid but low bound, so a search behind many of them widens
  (measured on a 4096² site: from 0.2 M to 3.7 M cells settled over 40 edits on the route).
  When a leg's search settles more than ``REBUILD_FACTOR`` times its path plus
  ``REBUILD_MIN_CELLS``, an exact field is made in a background thread from a snapshot of the
  costs (its Dijkstra releases the GIL and the lock, so requests go on) and adopted with the
  edits made meanwhile repaired in (:meth:`GlobalCostmap.adopt_field`). Routes are exact
  whether or not a rebuild has landed; only their search time depends on it.
* Observations are saved to the site's ``observations.geojson`` after every change
  (atomically); a new session reads them back.
* Every change is undoable (:meth:`PlanningSession.undo`), waypoint edits and observations
  alike. A waypoint edit that leaves no route is refused (the session is unchanged); an
  observation that cuts the route is kept (it reports the ground) and the route reports why it
  is gone.

Time estimates assume a move's time is proportional to its cost, at ``speed_mps`` on the
cheapest ground of the model's costmap (a cell of the minimum cost), and no faster than that:
``time = sum(max(move cost / min_cost, move length)) / speed`` (an observation may scale ground
below the model's cheapest; a factor of 0.001 made legs of 900 m/s). It is the planner's own
notion of effort turned into seconds, not a vehicle model.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import queue
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trailblazer.errors import InputError, InputFileError, NoPathError
from trailblazer.export.route import route_features, route_waypoint_names
from trailblazer.grid import Window, transform_points
from trailblazer.io.geotiff import read_raster
from trailblazer.io.observations import (
    Observation,
    observations_document,
    read_observations,
    write_observations,
)
from trailblazer.io.route_geojson import parse_route, read_route_geojson
from trailblazer.planning.incremental import GlobalCostmap
from trailblazer.planning.inflation import inflate_costs
from trailblazer.planning.observations import (
    AreaCells,
    apply_observations,
    area_cells,
    edited_costs,
)
from trailblazer.planning.route import Route
from trailblazer.planning.search import (
    PlannedPath,
    costmap_array,
    grid_cell_size,
    move_costs,
    step_lengths,
    world_to_cells,
)
from trailblazer.raster import Raster
from trailblazer.site.files import BuiltSite, built_site

__all__ = ["LegSummary", "PlanningSession"]

log = logging.getLogger(__name__)

_WGS84 = "EPSG:4326"
#: A waypoint name that is only its number, as the route file numbers unnamed waypoints.
_NUMBERED = re.compile(r"(waypoint )?\d+")
#: Waypoints a route may have in a session.
MAX_WAYPOINTS = 100
#: Observations a session may hold.
MAX_OBSERVATIONS = 1000
#: A leg whose search settled more than ``REBUILD_FACTOR × path cells + REBUILD_MIN_CELLS``
#: cells gets an exact field made in the background.
REBUILD_FACTOR = 8
REBUILD_MIN_CELLS = 50_000


@dataclass(frozen=True)
class LegSummary:
    """One leg of the route, for people.

    Attributes
    ----------
    index : int
        From 1.
    length_m, cost : float
    time_s : float
        Estimated time (see the module docstring).
    """

    index: int
    length_m: float
    cost: float
    time_s: float


@dataclass
class _Edit:
    """How to undo one change: a callable restoring the state before it, and what it was."""

    what: str
    restore: Callable[[], None]


@dataclass
class _Route:
    """The route of the current waypoints, or why there is none."""

    route: Route | None = None
    error: str | None = None
    seconds: float = 0.0
    legs: list[LegSummary] = field(default_factory=list)


class PlanningSession:
    """Waypoints and observations over a built site, with an exact, incrementally replanned route.

    Parameters
    ----------
    site : path-like or BuiltSite
        A site folder that ``trailblazer run`` has built (or the demo's ``demo_out``).
    speed_mps : float
        Speed on the cheapest ground, for time estimates (m/s, > 0).
    waypoints : sequence of (lon, lat), optional
        Start with these (default: the waypoints of the site's planned route, if any).

    Raises
    ------
    InputFileError
        The site is not built, or its observations file is damaged or holds an observation
        outside the site.
    InputError
        A bad speed.
    """

    def __init__(
        self,
        site: Any,
        *,
        speed_mps: float = 2.0,
        waypoints: Sequence[tuple[float, float]] | None = None,
    ) -> None:
        if not (math.isfinite(speed_mps) and speed_mps > 0):
            raise InputError(f"speed {speed_mps!r} m/s: must be a number > 0")
        self.site: BuiltSite = site if isinstance(site, BuiltSite) else built_site(site)
        self.speed_mps = float(speed_mps)
        self.lock = threading.RLock()
        model_raster = read_raster(self.site.costmap)
        self.grid = model_raster.grid
        self.model_costmap = model_raster
        self._model = costmap_array(model_raster)
        finite = self._model[np.isfinite(self._model)]
        self._min_cost = float(finite.min()) if finite.size else 1.0
        self._inflation_m = float(self.site.config.inflation_m)
        self.observations: list[Observation] = []
        self._cells: list[AreaCells] = []
        self._load_observations()
        self.costs = self._costs_of(Window(0, 0, *self._model.shape))
        self._fields: dict[tuple[int, int], GlobalCostmap] = {}
        self._legs: dict[tuple[tuple[int, int], tuple[int, int]], PlannedPath] = {}
        self._history: list[_Edit] = []
        places, self._site_names = self._site_route_waypoints()
        self.waypoints: list[tuple[float, float]] = (
            [tuple(w) for w in waypoints]  # type: ignore[misc]
            if waypoints is not None
            else places
        )
        self._rebuilds: queue.Queue[tuple[tuple[int, int], GlobalCostmap]] = queue.Queue()
        self._rebuilding: set[tuple[int, int]] = set()
        self._worker: threading.Thread | None = None
        self._route = self._plan()

    # ------------------------------------------------------------ exact fields again
    def _schedule_rebuilds(self, searched: list[tuple[tuple[int, int], tuple[int, int]]]) -> None:
        """Queue an exact field for each leg just searched whose search was wide (module doc)."""
        with self.lock:
            self._queue_wide_legs(searched)

    def _queue_wide_legs(self, searched: list[tuple[tuple[int, int], tuple[int, int]]]) -> None:
        for start, goal in searched:
            leg = self._legs[(start, goal)]
            gm = self._fields.get(goal)
            wide = leg.expanded > REBUILD_FACTOR * len(leg.cells) + REBUILD_MIN_CELLS
            if gm is None or not wide or goal in self._rebuilding:
                continue
            self._rebuilding.add(goal)
            self._rebuilds.put((goal, gm))
            if self._worker is None:  # the worker clears it, under the lock, when it stops
                self._worker = threading.Thread(
                    target=self._rebuild_worker, name="trailblazer-field", daemon=True
                )
                self._worker.start()
            log.debug(
                "leg %s -> %s expanded %d cells: exact field queued", start, goal, leg.expanded
            )

    def _rebuild_worker(self) -> None:
        """Make queued exact fields from snapshots, outside the lock; adopt each under it."""
        while True:
            try:
                goal, gm = self._rebuilds.get(timeout=1.0)
            except queue.Empty:
                with self.lock:  # nothing can be queued meanwhile: queuing takes the lock
                    if self._rebuilds.empty():
                        self._worker = None
                        return
                continue
            try:
                with self.lock:
                    costp, version = gm.snapshot()
                field = gm.exact_field(costp)  # the long part: no lock, no GIL
                del costp
                with self.lock:
                    if self._fields.get(goal) is gm:
                        gm.adopt_field(field, version)
            except Exception:  # a worker thread has no caller: log it; the valid (if low) field
                # stays, and the loop goes on (an escaping error would stop all rebuilds)
                log.exception("exact field of %s failed", goal)
            finally:
                with self.lock:
                    self._rebuilding.discard(goal)
                self._rebuilds.task_done()

    def settle(self) -> None:
        """Wait until every queued exact field is made and adopted (for tests and benchmarks)."""
        self._rebuilds.join()

    # ------------------------------------------------------------------ loading
    def _load_observations(self) -> None:
        p = self.site.observations
        if not p.exists():
            return
        obs = read_observations(p)
        for i, o in enumerate(obs):
            try:
                self._cells.append(area_cells(self.grid, o.polygon, what=f"observation {i + 1}"))
            except InputError as exc:
                raise InputFileError(p, str(exc)) from None
        self.observations = obs
        log.info("restored %d observation(s) from %s", len(obs), p)

    def _site_route_waypoints(
        self,
    ) -> tuple[list[tuple[float, float]], dict[tuple[float, float], str]]:
        """The waypoints of the site's planned route (where ``trailblazer run`` put them), and
        the names it gives them (a ``waypoints_file``'s ``name`` column) by place; numbered
        ones ("waypoint 2") are not names of a place."""
        if self.site.route is None:
            return [], {}
        doc = read_route_geojson(self.site.route)
        g = parse_route(doc)
        places = [(float(x), float(y)) for x, y in zip(g.waypoint_lon, g.waypoint_lat, strict=True)]
        named = zip(places, route_waypoint_names(doc, g), strict=True)
        return places, {p: n for p, n in named if not _NUMBERED.fullmatch(n)}

    def waypoint_names(self) -> list[str]:
        """The current waypoints' names: the site's name of a waypoint still at its place,
        else its number ("waypoint 3"), as ``trailblazer run`` names them."""
        return [
            self._site_names.get((float(lon), float(lat))) or f"waypoint {i + 1}"
            for i, (lon, lat) in enumerate(self.waypoints)
        ]

    # -------------------------------------------------------------------- costs
    def _radius_cells(self) -> int:
        """Cells the inflation reaches (0 without inflation)."""
        if self._inflation_m <= 0:
            return 0
        return int(math.ceil(self._inflation_m / min(grid_cell_size(self.grid)))) + 1

    def _costs_of(self, window: Window) -> np.ndarray:
        """Planner costs of ``window``: observations on the model's costs, then inflation."""
        edits = list(zip(self.observations, self._cells, strict=True))
        r = self._radius_cells()
        if r == 0:
            return edited_costs(self._model, edits, window)
        outer = window.grown(r, self._model.shape)
        inflated = inflate_costs(
            edited_costs(self._model, edits, outer),
            self._inflation_m,
            cell_size=grid_cell_size(self.grid),
        )
        out: np.ndarray = inflated[window.relative_to(outer).slices]
        return out

    def _refresh(self, window: Window) -> int:
        """Recompute the costs a change inside ``window`` may touch; repair every field.

        Legs stay planned (:attr:`_legs`) when no cost fell and none rose on their path: every
        other path only got costlier, so theirs is still a minimum.
        """
        win = window.grown(self._radius_cells(), self._model.shape)
        new = self._costs_of(win)
        old = self.costs[win.slices].copy()
        self.costs[win.slices] = new
        with np.errstate(invalid="ignore"):
            fell = bool(np.any(new < old))
            rose = new > old
        self._legs = (
            {}
            if fell
            else {k: leg for k, leg in self._legs.items() if not _rises_on(leg, win, rose)}
        )
        return sum(gm.update_cells(win.slices, new) for gm in self._fields.values())

    def observed_costmap(self) -> Raster:
        """The model's costmap with the observations applied (no inflation): what
        ``trailblazer run`` exports."""
        return apply_observations(self.model_costmap, self.observations, cells=self._cells)

    # ----------------------------------------------------------------- planning
    def _cell(self, lon: float, lat: float, name: str) -> tuple[int, int]:
        """The passable cell of a waypoint, else :class:`InputError` saying why not."""
        r, c = world_to_cells(self.grid, [(lon, lat)], _WGS84, names=[name])[0]
        if not math.isfinite(self.costs[r, c]):
            raise InputError(
                f"{name} at ({lon:.6f}, {lat:.6f}) lies on impassable ground (the model's "
                "costmap, or an observation, closes that cell): put it on passable ground"
            )
        return int(r), int(c)

    def _field(self, goal: tuple[int, int]) -> GlobalCostmap:
        gm = self._fields.get(goal)
        if gm is None:
            x, y = self.grid.xy(goal[0], goal[1])
            gm = GlobalCostmap(Raster(self.costs, self.grid, ("cost",)), (float(x), float(y)))
            self._fields[goal] = gm
        return gm

    def _plan(self) -> _Route:
        """Plan every leg of the current waypoints (exact); keep only the fields in use."""
        t0 = time.perf_counter()
        if len(self.waypoints) < 2:
            self._fields.clear()
            self._legs.clear()
            return _Route(error=None, seconds=0.0)
        names = self.waypoint_names()
        cells = [
            self._cell(lon, lat, n) for (lon, lat), n in zip(self.waypoints, names, strict=True)
        ]
        self._fields = {g: gm for g, gm in self._fields.items() if g in cells[1:]}
        pairs = list(itertools.pairwise(cells))
        self._legs = {k: leg for k, leg in self._legs.items() if k in pairs}
        legs, searched = [], []
        for i, pair in enumerate(pairs):
            try:
                if pair not in self._legs:
                    self._legs[pair] = self._field(pair[1]).plan_cell(pair[0])
                    searched.append(pair)
                legs.append(self._legs[pair])
            except NoPathError:
                raise NoPathError(
                    f"no route from {names[i]} to {names[i + 1]}: the ground between them is "
                    "closed (impassable cells, or observations, cut every way)"
                ) from None
        route = self._route_of(cells, legs)
        seconds = time.perf_counter() - t0
        self._schedule_rebuilds(searched)
        return _Route(route, None, seconds, self._summaries(route))

    def _route_of(self, cells: list[tuple[int, int]], legs: list[Any]) -> Route:
        wp = np.asarray(self.waypoints, dtype=np.float64)
        x, y = transform_points(wp[:, 0], wp[:, 1], _WGS84, self.grid.crs)
        rc = np.concatenate([legs[0].cells] + [leg.cells[1:] for leg in legs[1:]])
        return Route(
            self.grid,
            np.asarray(cells, dtype=np.int64),
            tuple(legs),
            self.costs[rc[:, 0], rc[:, 1]].copy(),
            [],
            np.column_stack([x, y]),
        )

    def _summaries(self, route: Route) -> list[LegSummary]:
        return [
            LegSummary(i + 1, float(leg.length_m), float(leg.cost), self._time_s(leg.cells))
            for i, leg in enumerate(route.legs)
        ]

    def _time_s(self, cells: np.ndarray) -> float:
        """Seconds along a chain of cells (the module docstring's rule)."""
        size = grid_cell_size(self.grid)
        costs = self.costs[cells[:, 0], cells[:, 1]]
        effort = np.maximum(
            move_costs(cells, costs, size), step_lengths(cells, size) * self._min_cost
        )
        return float(effort.sum()) / (self._min_cost * self.speed_mps)

    def _replan_after_observation(self) -> None:
        """Replan; a route the observations cut is reported, not refused."""
        try:
            self._route = self._plan()
        except (NoPathError, InputError) as exc:
            self._route = _Route(error=str(exc))

    # ------------------------------------------------------------ waypoint edits
    def _change_waypoints(self, new: list[tuple[float, float]], what: str) -> None:
        """Replace the waypoints; refused (nothing changed) when the route would fail."""
        if len(new) > MAX_WAYPOINTS:
            raise InputError(f"a route may have at most {MAX_WAYPOINTS} waypoints")
        old, old_route = list(self.waypoints), self._route
        self.waypoints = new
        try:
            self._route = self._plan()
        except Exception:  # not swallowed: whatever failed, put the waypoints back, re-raise
            self.waypoints, self._route = old, old_route
            raise

        def restore() -> None:
            self.waypoints = old
            self._route = self._plan_or_error()

        self._history.append(_Edit(what, restore))

    def _plan_or_error(self) -> _Route:
        try:
            return self._plan()
        except (NoPathError, InputError) as exc:
            return _Route(error=str(exc))

    def set_waypoints(self, waypoints: Sequence[tuple[float, float]]) -> None:
        """Replace every waypoint (``(lon, lat)`` each)."""
        with self.lock:
            self._change_waypoints([(float(a), float(b)) for a, b in waypoints], "set waypoints")

    def add_waypoint(self, lon: float, lat: float, index: int | None = None) -> None:
        """Insert a waypoint at ``index`` (0-based; default: at the end)."""
        with self.lock:
            new = list(self.waypoints)
            k = len(new) if index is None else index
            if not 0 <= k <= len(new):
                raise IndexError(f"waypoint index {k}: the route has {len(new)} waypoint(s)")
            new.insert(k, (float(lon), float(lat)))
            self._change_waypoints(new, f"add waypoint {k + 1}")

    def move_waypoint(self, index: int, lon: float, lat: float) -> None:
        """Move waypoint ``index`` (0-based)."""
        with self.lock:
            new = list(self.waypoints)
            self._check_index(index)
            new[index] = (float(lon), float(lat))
            self._change_waypoints(new, f"move waypoint {index + 1}")

    def delete_waypoint(self, index: int) -> None:
        """Remove waypoint ``index`` (0-based)."""
        with self.lock:
            self._check_index(index)
            new = list(self.waypoints)
            del new[index]
            self._change_waypoints(new, f"delete waypoint {index + 1}")

    def _check_index(self, index: int) -> None:
        if not 0 <= index < len(self.waypoints):
            raise IndexError(
                f"no waypoint {index + 1}: the route has {len(self.waypoints)} waypoint(s)"
            )

    # --------------------------------------------------------- observation edits
    def add_observation(self, observation: Observation) -> None:
        """Apply an observation, save the observations and replan.

        Raises
        ------
        InputError
            The area lies outside the site or covers no cell.
        OutputWriteError
            The observations file cannot be written (the session is unchanged).
        """
        with self.lock:
            if len(self.observations) >= MAX_OBSERVATIONS:
                raise InputError(f"a site may hold at most {MAX_OBSERVATIONS} observations")
            if any(o.id == observation.id for o in self.observations):
                raise InputError(f"an observation with id {observation.id!r} exists already")
            cells = area_cells(self.grid, observation.polygon, what="the observed area")
            undo = self._undo_obs()
            self._set_observations(
                [*self.observations, observation], [*self._cells, cells], cells.window
            )
            self._history.append(_Edit(f"add observation {observation.id}", undo))

    def delete_observation(self, obs_id: str) -> None:
        """Remove an observation (by id), save and replan."""
        with self.lock:
            k = next((i for i, o in enumerate(self.observations) if o.id == obs_id), None)
            if k is None:
                raise KeyError(f"no observation with id {obs_id!r}")
            window = self._cells[k].window
            undo = self._undo_obs()
            obs = self.observations[:k] + self.observations[k + 1 :]
            cells = self._cells[:k] + self._cells[k + 1 :]
            self._set_observations(obs, cells, window)
            self._history.append(_Edit(f"delete observation {obs_id}", undo))

    def _undo_obs(self) -> Callable[[], None]:
        """A callable putting the observations back as they are now."""
        obs, cells = list(self.observations), list(self._cells)

        def restore() -> None:
            changed = {o.id for o in obs} ^ {o.id for o in self.observations}
            wins = [c.window for o, c in zip(obs, cells, strict=True) if o.id in changed]
            wins += [
                c.window
                for o, c in zip(self.observations, self._cells, strict=True)
                if o.id in changed
            ]
            self._set_observations(obs, cells, Window.covering(wins) if wins else None)

        return restore

    def _set_observations(
        self, obs: list[Observation], cells: list[AreaCells], window: Window | None
    ) -> None:
        """Rewrite the costs of ``window``, replan, then save the observations: all or none
        (whatever fails, the session and the file are left as they were)."""
        before = (self.observations, self._cells, self._route)
        self.observations, self._cells = obs, cells
        try:
            if window is not None:
                self._refresh(window)
            self._replan_after_observation()
            write_observations(obs, self.site.observations)
        except BaseException:
            self.observations, self._cells, route = before
            if window is not None:
                self._refresh(window)  # the costs under the observations as they were
            self._route = route
            raise

    # --------------------------------------------------------------------- undo
    def undo(self) -> str:
        """Undo the last change; returns what it was.

        Raises
        ------
        LookupError
            When there is nothing to undo.
        """
        with self.lock:
            if not self._history:
                raise LookupError("nothing to undo")
            edit = self._history[-1]
            edit.restore()  # a failed restore keeps the entry, to be undone again
            self._history.pop()
            return edit.what

    # -------------------------------------------------------------------- views
    @property
    def undo_available(self) -> bool:
        """Whether :meth:`undo` has a change to revert."""
        return bool(self._history)

    @property
    def route(self) -> Route | None:
        """The current route (None with fewer than two waypoints or when there is none)."""
        return self._route.route

    @property
    def route_error(self) -> str | None:
        """Why there is no route, when observations cut it."""
        return self._route.error

    def route_geojson(self) -> dict[str, Any] | None:
        """The route FeatureCollection (WGS 84), as ``trailblazer plan`` writes it."""
        r = self._route.route
        return None if r is None else route_features(r, names=self.waypoint_names())

    def state(self) -> dict[str, Any]:
        """Everything the page shows, JSON-ready (see :mod:`trailblazer.serve.api`)."""
        with self.lock:
            rt = self._route
            total = None
            if rt.route is not None:
                total = {
                    "length_m": rt.route.length_m,
                    "cost": rt.route.cost,
                    "time_s": sum(leg.time_s for leg in rt.legs),
                }
            return {
                "waypoints": [[lon, lat] for lon, lat in self.waypoints],
                "route": self.route_geojson(),
                "legs": [dataclasses.asdict(leg) for leg in rt.legs],
                "total": total,
                "route_error": rt.error,
                "observations": observations_document(self.observations),
                "undo": self._history[-1].what if self._history else None,
                "replan_ms": round(rt.seconds * 1000.0, 3),
            }


def _rises_on(leg: PlannedPath, window: Window, rose: np.ndarray) -> bool:
    """Whether a cost rose (``rose``: the window's mask) on a cell of the leg's path."""
    r = leg.cells[:, 0] - window.row_off
    c = leg.cells[:, 1] - window.col_off
    inside = (r >= 0) & (r < window.height) & (c >= 0) & (c < window.width)
    return bool(rose[r[inside], c[inside]].any())
