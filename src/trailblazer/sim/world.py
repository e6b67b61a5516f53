"""A whole simulated world: terrain, water, land cover, roads → feature layers + true cost.

:func:`generate_world` builds one world from a seed; :func:`generate_instance`
adds an expert demonstration; :func:`generate_instances` makes many,
optionally in parallel, each world's randomness depending only on
``(seed, index)`` so the result does not depend on the number of workers.

The four feature layers have the meanings of the real feature stack
(:mod:`trailblazer.features`): ``semantic`` codes 0 unknown, 1 traversable,
2 non-traversable, 3 vegetation, 4 obstacle, 5 water; ``height`` in metres;
``slope`` in degrees (computed from ``height`` on the world's grid);
``intensity`` scaled 0–1.

Examples
--------
>>> w = generate_world(3, size=32)
>>> w.semantic.shape, w.semantic.dtype.name, w.features().band_names
((32, 32), 'uint8', ('semantic', 'height', 'slope', 'intensity'))
>>> bool(np.array_equal(generate_world(3, size=32).true_cost, w.true_cost))
True
"""

from __future__ import annotations

import logging
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from scipy import ndimage

from trailblazer.errors import InputError, NoPathError
from trailblazer.features.normalize import NETWORK_BANDS
from trailblazer.features.terrain import slope_degrees
from trailblazer.grid import GridSpec, parse_crs
from trailblazer.raster import Raster
from trailblazer.semantic import SemanticClass
from trailblazer.sim.cost import true_cost
from trailblazer.sim.experts import Demonstration, expert_path, sample_start_goal
from trailblazer.sim.hydrology import water_bodies
from trailblazer.sim.intensity import lidar_intensity
from trailblazer.sim.landcover import land_cover
from trailblazer.sim.roads import add_roads_and_buildings
from trailblazer.sim.terrain import fractal_noise, slope_deg, terrain_height
from trailblazer.sim.vehicle import SURFACE_SEMANTIC, Surface, VehicleProfile

__all__ = [
    "SimConfig",
    "World",
    "SimInstance",
    "generate_world",
    "generate_instance",
    "generate_instances",
    "sim_grid",
]

log = logging.getLogger(__name__)

#: CRS and origin of simulated grids (any projected CRS in metres would do).
_SIM_CRS = "EPSG:32632"
_SIM_ORIGIN = (500000.0, 5500000.0)


@dataclass(frozen=True)
class SimConfig:
    """Parameters of the simulator.

    Parameters
    ----------
    size : int or (rows, cols)
        World size in cells.
    cell_size_m : float
        Cell size in metres.
    vehicle : VehicleProfile
    relief_m : (low, high)
        Range of the hills' standard deviation in metres (drawn per world).
    expert_noise : float
        0: optimal experts; > 0: noisy experts (see :func:`~trailblazer.sim.experts.expert_path`).
    min_dist_frac : float
        Start and goal are at least this fraction of the world's side apart.
    unknown_frac : (low, high)
        Range of the share of cells whose semantic label is missing (code 0).
    """

    size: int | tuple[int, int] = 64
    cell_size_m: float = 4.0
    vehicle: VehicleProfile = field(default_factory=VehicleProfile)
    relief_m: tuple[float, float] = (1.0, 4.0)
    expert_noise: float = 0.0
    min_dist_frac: float = 0.6
    unknown_frac: tuple[float, float] = (0.0, 0.08)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        if isinstance(self.size, (int, np.integer)):
            return (int(self.size), int(self.size))
        r, c = self.size
        return (int(r), int(c))

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {
            "shape": list(self.shape),
            "cell_size_m": self.cell_size_m,
            "vehicle": self.vehicle.to_dict(),
            "relief_m": list(self.relief_m),
            "expert_noise": self.expert_noise,
            "min_dist_frac": self.min_dist_frac,
            "unknown_frac": list(self.unknown_frac),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimConfig:
        """Inverse of :meth:`to_dict`."""
        return cls(
            size=tuple(d["shape"]),
            cell_size_m=float(d["cell_size_m"]),  # type: ignore[arg-type]
            vehicle=VehicleProfile.from_dict(d["vehicle"]),
            relief_m=tuple(d["relief_m"]),  # type: ignore[arg-type]
            expert_noise=float(d["expert_noise"]),
            min_dist_frac=float(d["min_dist_frac"]),
            unknown_frac=tuple(d["unknown_frac"]),
        )  # type: ignore[arg-type]


@lru_cache(maxsize=16)
def sim_grid(shape: tuple[int, int], cell_size_m: float) -> GridSpec:
    """The grid of a simulated world (north-up, metres, fixed origin)."""
    from affine import Affine

    x0, y0 = _SIM_ORIGIN
    return GridSpec(parse_crs(_SIM_CRS), Affine(cell_size_m, 0.0, x0, 0.0, -cell_size_m, y0), shape)


@dataclass(frozen=True, eq=False)
class World:
    """One simulated world: feature layers (what a robot sees) and hidden truth.

    Attributes
    ----------
    semantic : uint8 (H, W)
    height : float32 (H, W), metres (ground plus buildings, with sensor noise)
    slope : float32 (H, W), degrees, from ``height``
    intensity : float32 (H, W), 0–1
    surface : uint8 (H, W), hidden :class:`~trailblazer.sim.vehicle.Surface`
    ground_slope : float32 (H, W), true ground slope in degrees (hidden)
    true_cost : float32 (H, W), true cost per metre, ``inf`` impassable (hidden)
    grid : GridSpec
    seed : int
    index : int
    """

    semantic: np.ndarray
    height: np.ndarray
    slope: np.ndarray
    intensity: np.ndarray
    surface: np.ndarray
    ground_slope: np.ndarray
    true_cost: np.ndarray
    grid: GridSpec
    seed: int
    index: int

    @property
    def cell_size_m(self) -> float:
        """Cell size in metres."""
        return float(self.grid.cell_size_m[0])

    def features(self) -> Raster:
        """The four layers as a feature-stack :class:`~trailblazer.raster.Raster`."""
        data = np.stack([self.semantic.astype(np.float32), self.height, self.slope, self.intensity])
        return Raster(data, self.grid, NETWORK_BANDS, nodata=float("nan"))


@dataclass(frozen=True, eq=False)
class SimInstance:
    """A world with one expert demonstration."""

    world: World
    demo: Demonstration


def _world(rng: np.random.Generator, cfg: SimConfig, seed: int, index: int) -> World:
    shape = cfg.shape
    cs = float(cfg.cell_size_m)
    veh = cfg.vehicle
    relief = rng.uniform(*cfg.relief_m)
    ground = terrain_height(shape, cs, rng, relief_m=relief, ridge_weight=rng.uniform(0.2, 0.7))
    lakes, rivers, acc = water_bodies(ground, cs, river_area_frac=rng.uniform(0.03, 0.1), rng=rng)
    if rivers.any() and rng.uniform() < 0.7:
        if rng.uniform() < 0.5:
            rivers = ndimage.binary_dilation(rivers)
        valley = ndimage.gaussian_filter(rivers.astype(np.float64), 1.5)
        ground = ground - rng.uniform(0.5, 2.5) * valley / max(valley.max(), 1e-9)
        water = lakes | rivers
    else:
        water = lakes
    gslope = slope_deg(ground, cs)
    surface = land_cover(ground, gslope, water, acc, rng, max_slope_deg=veh.max_slope_deg)
    surface = add_roads_and_buildings(surface, gslope, rng, cell_size_m=cs)
    cost = true_cost(surface, gslope, veh)

    grid = sim_grid(shape, cs)
    height = ground + 0.03 * rng.standard_normal(shape)
    height = height + np.where(surface == Surface.BUILDING, rng.uniform(4.0, 9.0), 0.0)
    try:
        slope = slope_degrees(height, grid)
    except ImportError:  # pragma: no cover - the feature module is part of the package
        slope = slope_deg(height, cs)
    semantic = SURFACE_SEMANTIC[surface].copy()
    lo, hi = cfg.unknown_frac
    frac = rng.uniform(lo, hi)
    if frac > 0:
        blobs = fractal_noise(shape, rng, beta=2.5)
        semantic[blobs > np.quantile(blobs, 1.0 - frac)] = SemanticClass.UNKNOWN
    intensity = lidar_intensity(surface, rng)
    return World(
        semantic=semantic,
        height=height.astype(np.float32),
        slope=np.asarray(slope, dtype=np.float32),
        intensity=intensity,
        surface=surface,
        ground_slope=gslope.astype(np.float32),
        true_cost=cost.astype(np.float32),
        grid=grid,
        seed=int(seed),
        index=int(index),
    )


def _rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(index)])


def generate_world(
    seed: int, *, index: int = 0, size: int | tuple[int, int] = 64, config: SimConfig | None = None
) -> World:
    """One world, a deterministic function of ``(seed, index)`` and the configuration.

    Parameters
    ----------
    seed : int
    index : int
        World number within a dataset of this seed.
    size : int or (rows, cols)
        Used when ``config`` is not given.
    config : SimConfig, optional
    """
    cfg = config or SimConfig(size=size)
    if min(cfg.shape) < 8:
        raise InputError(f"worlds must be at least 8 x 8 cells, got {cfg.shape}")
    return _world(_rng(seed, index), cfg, seed, index)


def generate_instance(
    seed: int,
    *,
    index: int = 0,
    size: int | tuple[int, int] = 64,
    config: SimConfig | None = None,
    max_tries: int = 20,
) -> SimInstance:
    """A world and an expert demonstration between a far-apart start and goal.

    Worlds where no suitable pair exists (e.g. cut in two by a river) are
    redrawn from the same random stream, so the result stays deterministic.

    Raises
    ------
    NoPathError
        If ``max_tries`` worlds in a row had no suitable start/goal pair.
    """
    cfg = config or SimConfig(size=size)
    if min(cfg.shape) < 8:
        raise InputError(f"worlds must be at least 8 x 8 cells, got {cfg.shape}")
    rng = _rng(seed, index)
    for _ in range(max_tries):
        world = _world(rng, cfg, seed, index)
        try:
            start, goal = sample_start_goal(
                world.true_cost,
                rng,
                cell_size_m=cfg.cell_size_m,
                min_dist_frac=cfg.min_dist_frac,
                tries=5,
            )
        except NoPathError:
            continue
        demo = expert_path(
            world.true_cost,
            start,
            goal,
            cell_size_m=cfg.cell_size_m,
            noise=cfg.expert_noise,
            rng=rng,
        )
        return SimInstance(world, demo)
    raise NoPathError(f"world {index} of seed {seed}: no start/goal pair in {max_tries} worlds")


#: In a worker process: the parent's stop flag (a ``multiprocessing.Event``), else None.
_STOP: Any = None


def _chunk(args: tuple[int, Sequence[int], SimConfig]) -> list[SimInstance]:
    """Generate a chunk of instances; in a worker, stop early once the parent says so."""
    seed, indices, cfg = args
    out = []
    for i in indices:
        if _STOP is not None and _STOP.is_set():
            break
        out.append(generate_instance(seed, index=i, config=cfg))
    return out


def _worker_init(stop: Any) -> None:
    """Workers leave Ctrl-C and SIGTERM to the parent, and watch its stop flag.

    On an interrupt the parent sets the flag and closes the pool: each worker finishes
    the world it is on, skips the rest, and exits through the pool's normal shutdown.
    Killing workers instead could leave the pool's task-queue lock held by a dead process,
    and ``Pool.terminate`` would then wait for it forever.
    """
    global _STOP
    _STOP = stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def generate_instances(
    count: int,
    *,
    seed: int = 0,
    config: SimConfig | None = None,
    start_index: int = 0,
    workers: int = 1,
    chunk: int = 100,
    progress: Callable[[int], None] | None = None,
) -> list[SimInstance]:
    """Many instances (world + expert), in index order.

    Parameters
    ----------
    count : int
    seed : int
    config : SimConfig, optional
    start_index : int
        Index of the first instance (to generate a dataset in parts).
    workers : int
        Worker processes (1: in this process).
    chunk : int
        Instances per task sent to a worker.
    progress : callable, optional
        Called with the number of instances finished after each chunk.
    """
    cfg = config or SimConfig()
    if count < 0:
        raise InputError(f"count must be >= 0, got {count}")
    idx = list(range(start_index, start_index + count))
    tasks = [(seed, idx[i : i + chunk], cfg) for i in range(0, count, chunk)]
    out: list[SimInstance] = []
    if workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            out.extend(_chunk(t))
            if progress:
                progress(len(t[1]))
        return out
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    stop = ctx.Event()
    pool = ctx.Pool(workers, initializer=_worker_init, initargs=(stop,))
    try:
        for part in pool.imap(_chunk, tasks):
            out.extend(part)
            if progress:
                progress(len(part))
    except BaseException:
        stop.set()
        raise
    finally:
        pool.close()
        pool.join()
    return out
