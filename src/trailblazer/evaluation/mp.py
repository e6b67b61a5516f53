"""The MP benchmark of Neural A*: training recipe, ICML 2021 evaluation protocol, metrics.

Training (the published repository's recipe): RMSprop, learning rate 1e-3, batch 100,
50 epochs, the planner in training mode with ``Tmax = 0.25`` and ``g_ratio = 0.5``, loss
= mean L1 between the search history and the expert path (start to goal, following the
dataset's optimal policy), gradient norm clipped at 40 (as in the ICML code); one random
start per training map and epoch, drawn from the three distance bands. The checkpoint kept
is the one with the best validation Hmean (validation: 2 starts per band per map).

Evaluation (the ICML protocol): for every test map, 15 starts, 5 drawn from each band of
optimal distance to the goal: 55-70 %, 70-85 % and 85-100 % of the map's largest finite
distance (bands ``thr_i <= d < thr_{i+1}`` on the dataset's negative distances with
``thr = int(d_min * (1, .85, .70, .55))``), with a fixed seed. A start succeeds when the
path reaches it without crossing an obstacle. Per map, over its successful starts:

* Opt: fraction of paths exactly as short as optimal (path steps == stored distance);
* Exp: mean of max(0, 1 - expansions / expansions of A*), A* = the same search on the map
  with unit costs;
* Hmean: 2 / (1/Opt + 1/Exp) (with 1e-10 guards).

The table reports the mean over maps with a percentile bootstrap 95 % interval, per map
type and over all maps together.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trailblazer.errors import ConfigError, InputError
from trailblazer.evaluation.metrics import bootstrap_interval
from trailblazer.io.mpd import (
    MOVES,
    MPSplit,
    mp_map_types,
    read_mp_split,
    read_results_json,
    write_results_json,
)

log = logging.getLogger(__name__)

__all__ = [
    "MPConfig",
    "PUBLISHED_NEURAL_ASTAR",
    "band_starts",
    "training_starts",
    "expert_paths",
    "evaluate_planner_outputs",
    "map_metrics",
    "bootstrap_mean",
    "train_neural_astar",
    "evaluate_icml",
    "run_map_type",
    "summarize",
    "format_table",
    "run_benchmark",
]

#: Neural A* on MP as published (ICML 2021, Table 1): Opt, Exp, Hmean in %.
PUBLISHED_NEURAL_ASTAR = {"opt": 87.7, "exp": 40.1, "hmean": 52.0}
EPS = 1e-10
BANDS = (1.0, 0.85, 0.70, 0.55)


#: The command-line option of each :class:`MPConfig` field ``bench mp`` sets, for messages.
_OPTIONS = {"epochs": "--epochs", "seed": "--seed", "n_bootstrap": "--bootstrap"}


@dataclass
class MPConfig:
    """Settings of one benchmark run (all of them are recorded in the results)."""

    encoder: str = "unet"
    epochs: int = 50
    batch_size: int = 100
    lr: float = 1e-3
    Tmax: float = 0.25
    g_ratio: float = 0.5
    clip_grad: float = 40.0
    val_starts_per_band: int = 2
    test_starts_per_band: int = 5
    seed: int = 1234
    test_seed: int = 2020
    n_bootstrap: int = 10000
    max_maps: int | None = None  # use only the first N maps of each split (tests, smoke runs)
    precision: str = "fp32"  # encoder precision, see NeuralAstar ("bf16": bfloat16 autocast)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from trailblazer.models.neural_astar import check_precision

        check_precision(self.precision)  # before any data is read or anything written
        for name, low in (
            ("epochs", 1),
            ("batch_size", 1),
            ("val_starts_per_band", 1),
            ("test_starts_per_band", 1),
            ("seed", 0),
            ("test_seed", 0),
            ("n_bootstrap", 100),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v < 2**32:
                raise ConfigError(
                    f"{_OPTIONS.get(name, name)} must be a whole number from {low} to "
                    f"2**32 - 1, got {v!r}"
                )
        m = self.max_maps
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise ConfigError(f"max_maps must be None (all maps) or at least 1, got {m!r}")

    def key(self) -> dict[str, Any]:
        """The settings that make two runs comparable (resume only matching results)."""
        d = asdict(self)
        d.pop("n_bootstrap")
        if d["precision"] == "fp32":  # the default; results files from before it existed match
            d.pop("precision")
        return d


def _bands(dists: np.ndarray, wall: float) -> np.ndarray:
    """(N, 3, H*W) bool candidate masks of the three bands (85-100 %, 70-85 %, 55-70 %)."""
    n = dists.shape[0]
    d = dists.reshape(n, -1)
    finite = d != wall
    dmin = np.where(finite, d, np.inf).min(-1)
    thr = (dmin[:, None] * np.array(BANDS)[None]).astype(np.int64)  # (N, 4), truncation
    masks = np.stack(
        [(thr[:, i, None] <= d) & (d < thr[:, i + 1, None]) & finite for i in range(3)], axis=1
    )
    return masks


def band_starts(split: MPSplit, per_band: int, seed: int) -> np.ndarray:
    """Start cells of the ICML protocol: (N, 3 * per_band) flat indices, ``per_band`` per
    band drawn uniformly (with replacement) with ``seed``; an empty band falls back to any
    reachable cell other than the goal.
    """
    rng = np.random.default_rng(seed)
    masks = _bands(split.dists, split.wall)
    n = masks.shape[0]
    out = np.empty((n, 3 * per_band), np.int64)
    d = split.dists.reshape(n, -1)
    for i in range(n):
        for b in range(3):
            cand = np.flatnonzero(masks[i, b])
            if cand.size == 0:
                cand = np.flatnonzero((d[i] != split.wall) & (d[i] != 0))
            if cand.size == 0:
                raise InputError(f"{split.name}: map {i} has no reachable start cell")
            out[i, b * per_band : (b + 1) * per_band] = rng.choice(cand, per_band)
    return out


def training_starts(split: MPSplit, rng: np.random.Generator) -> np.ndarray:
    """One start per map: a band drawn uniformly, then a cell of it uniformly. (N,)."""
    masks = _bands(split.dists, split.wall)
    n = masks.shape[0]
    out = np.empty(n, np.int64)
    for i in range(n):
        order = rng.permutation(3)
        for b in order:
            cand = np.flatnonzero(masks[i, b])
            if cand.size:
                out[i] = rng.choice(cand)
                break
        else:
            cand = np.flatnonzero(split.dists[i].ravel() != split.wall)
            out[i] = rng.choice(cand)
    return out


def expert_paths(split: MPSplit, starts: np.ndarray) -> np.ndarray:
    """(N, H, W) float32 maps of the optimal path from each start to its goal (both
    included), following the dataset's optimal policy."""
    n, H, W = split.maps.shape
    out = np.zeros((n, H, W), np.float32)
    goals = split.goals.reshape(n, -1).argmax(-1)
    for i in range(n):
        r, c = divmod(int(starts[i]), W)
        gr, gc = divmod(int(goals[i]), W)
        for _ in range(H * W):
            out[i, r, c] = 1
            if (r, c) == (gr, gc):
                break
            dr, dc = MOVES[split.policies[i, r, c]]
            r, c = r + int(dr), c + int(dc)
            if not (0 <= r < H and 0 <= c < W):
                raise InputError(f"{split.name}: optimal policy of map {i} leaves the map")
        else:
            raise InputError(f"{split.name}: optimal policy of map {i} does not reach the goal")
    return out


def _one_hot(idx: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    n = idx.shape[0]
    m = np.zeros((n, shape[0] * shape[1]), np.float32)
    m[np.arange(n), idx] = 1
    return m.reshape(n, 1, *shape)


def evaluate_planner_outputs(
    paths: np.ndarray,
    hist: np.ndarray,
    ref_hist: np.ndarray,
    maps: np.ndarray,
    starts: np.ndarray,
    opt_dists: np.ndarray,
) -> dict[str, np.ndarray]:
    """Per-problem outcome of one start per map.

    Parameters
    ----------
    paths, hist, ref_hist : (N, H, W)
        Model path and history maps, A* history maps.
    maps : (N, H, W)
        1 = free.
    starts : (N,)
        Flat start indices.
    opt_dists : (N,)
        Optimal distance (negative steps) of each start.

    Returns
    -------
    dict with ``success`` (bool), ``optimal`` (bool), ``rel_exp`` (float): (N,) each.
    """
    n = paths.shape[0]
    p = paths.reshape(n, -1) > 0.5
    arrived = p[np.arange(n), starts] & ~(p & (maps.reshape(n, -1) < 0.5)).any(-1)
    pred = -(p.sum(-1) - 1.0)
    optimal = arrived & (pred == opt_dists)
    rel = hist.reshape(n, -1).sum(-1) / np.maximum(ref_hist.reshape(n, -1).sum(-1), 1)
    return {"success": arrived, "optimal": optimal, "rel_exp": rel.astype(np.float64)}


def map_metrics(
    success: np.ndarray, optimal: np.ndarray, rel_exp: np.ndarray
) -> dict[str, np.ndarray]:
    """Per-map Opt, Exp, Hmean from (N_maps, N_starts) outcomes; maps with no successful
    start are dropped (as in the ICML code). Returns arrays over the kept maps and
    ``success`` over all maps."""
    keep = success.any(-1)
    s = success[keep]
    cnt = s.sum(-1)
    opt = (optimal[keep] & s).sum(-1) / cnt
    exp = (np.maximum(1.0 - rel_exp[keep], 0.0) * s).sum(-1) / cnt
    hmean = 2.0 / (1.0 / (opt + EPS) + 1.0 / (exp + EPS))
    return {"opt": opt, "exp": exp, "hmean": hmean, "success": success.mean(-1)}


def bootstrap_mean(
    values: np.ndarray, n_boot: int, seed: int, alpha: float = 0.05
) -> tuple[float, float, float]:
    """Mean and percentile-bootstrap (1 - alpha) interval of the mean."""
    return bootstrap_interval(values, "mean", n_boot, seed, alpha)


def _batches(n: int, size: int) -> list[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


def _run_starts(
    model: Any,
    split: MPSplit,
    starts: np.ndarray,
    batch: int,
    ref_cache: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Run the model (eval mode) and A* for each column of ``starts`` (N, K)."""
    import torch

    from trailblazer.models.neural_astar import vanilla_astar

    n, K = starts.shape
    H, W = split.maps.shape[1:]
    res = {
        k: np.zeros((n, K), dtype)
        for k, dtype in (
            ("success", bool),
            ("optimal", bool),
            ("rel_exp", np.float64),
            ("astar_optimal", bool),
        )
    }
    maps_t = torch.from_numpy(split.maps[:, None])
    goals_t = torch.from_numpy(split.goals[:, None])
    d = split.dists.reshape(n, -1)
    model.eval()
    with torch.no_grad():
        for k in range(K):
            s_t = torch.from_numpy(_one_hot(starts[:, k], (H, W)))
            od = d[np.arange(n), starts[:, k]]
            for sl in _batches(n, batch):
                out = model(maps_t[sl], s_t[sl], goals_t[sl])
                ref = vanilla_astar(maps_t[sl], s_t[sl], goals_t[sl])
                ref_hist = ref.histories[:, 0].numpy()
                problems = (split.maps[sl], starts[sl, k], od[sl])
                ev = evaluate_planner_outputs(
                    out.paths[:, 0].numpy(), out.histories[:, 0].numpy(), ref_hist, *problems
                )
                ev_ref = evaluate_planner_outputs(
                    ref.paths[:, 0].numpy(), ref_hist, ref_hist, *problems
                )
                for key in ("success", "optimal", "rel_exp"):
                    res[key][sl, k] = ev[key]
                res["astar_optimal"][sl, k] = ev_ref["optimal"]
    return res


def _validation_score(res: dict[str, np.ndarray]) -> float:
    """The ICML runner's model-selection Hmean: from the averages of Opt and relative
    expansions over all validation problems."""
    opt = float(res["optimal"].mean())
    rel = float(res["rel_exp"][res["success"]].mean()) if res["success"].any() else 1.0
    return 2.0 / (1.0 / (opt + EPS) + 1.0 / (1.0 - min(0.9999, rel) + EPS))


def train_neural_astar(
    train: MPSplit, valid: MPSplit, cfg: MPConfig, progress: Callable[[str], None] | None = None
) -> tuple[Any, list[dict[str, Any]]]:
    """Train Neural A* on one map type; return the best-validation model and the history."""
    import torch

    from trailblazer.models.neural_astar import NeuralAstar

    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = NeuralAstar(cfg.encoder, g_ratio=cfg.g_ratio, Tmax=cfg.Tmax, precision=cfg.precision)
    opt = torch.optim.RMSprop(model.parameters(), lr=cfg.lr)
    H, W = train.maps.shape[1:]
    maps_t = torch.from_numpy(train.maps[:, None])
    goals_t = torch.from_numpy(train.goals[:, None])
    val_starts = band_starts(valid, cfg.val_starts_per_band, cfg.test_seed)
    best_score, best_state = -math.inf, None
    history: list[dict[str, Any]] = []
    for epoch in range(cfg.epochs):
        t0 = time.perf_counter()
        starts = training_starts(train, rng)
        targets = torch.from_numpy(expert_paths(train, starts)[:, None])
        s_t = torch.from_numpy(_one_hot(starts, (H, W)))
        perm = rng.permutation(len(train))
        model.train()
        losses = []
        for sl in _batches(len(train), cfg.batch_size):
            idx = torch.from_numpy(perm[sl])
            out = model(maps_t[idx], s_t[idx], goals_t[idx])
            loss = torch.nn.functional.l1_loss(out.histories, targets[idx])
            opt.zero_grad()
            # Tensor.backward is unannotated in torch's stubs.
            loss.backward()  # type: ignore[no-untyped-call]
            if cfg.clip_grad:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip_grad)
            opt.step()
            losses.append(float(loss.detach()))
        res = _run_starts(model, valid, val_starts, cfg.batch_size)
        score = _validation_score(res)
        rec = {
            "epoch": epoch,
            "train_loss": float(np.mean(losses)),
            "val_hmean": score,
            "val_opt": float(res["optimal"].mean()),
            "seconds": time.perf_counter() - t0,
        }
        history.append(rec)
        if score >= best_score:
            best_score = score
            best_state = copy.deepcopy(model.state_dict())
            rec["best"] = True
        msg = (
            f"{train.name} epoch {epoch + 1}/{cfg.epochs}: loss {rec['train_loss']:.4f}, "
            f"val Hmean {score:.3f} ({rec['seconds']:.1f} s)"
        )
        log.info(msg)
        if progress is not None:
            progress(msg)
    if best_state is not None:
        model.load_state_dict(best_state)
    return model, history


def evaluate_icml(model: Any, test: MPSplit, cfg: MPConfig) -> dict[str, Any]:
    """ICML protocol on a test split: per-map metrics (lists) and the raw success rate."""
    starts = band_starts(test, cfg.test_starts_per_band, cfg.test_seed)
    res = _run_starts(model, test, starts, cfg.batch_size)
    mm = map_metrics(res["success"], res["optimal"], res["rel_exp"])
    return {
        "per_map": {k: [float(x) for x in mm[k]] for k in ("opt", "exp", "hmean")},
        "success_rate": float(res["success"].mean()),
        "astar_opt_rate": float(res["astar_optimal"].mean()),
        "n_maps": int(test.maps.shape[0]),
        "n_starts": int(starts.shape[1]),
    }


def run_map_type(
    path: Path, cfg: MPConfig, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Train and evaluate on one MP file; the result record of that map type."""

    splits = {}
    for s in ("train", "valid", "test"):
        sp = read_mp_split(path, s)
        if cfg.max_maps is not None:
            sp = sp.subset(slice(0, cfg.max_maps))
        splits[s] = sp
    t0 = time.perf_counter()
    model, history = train_neural_astar(splits["train"], splits["valid"], cfg, progress)
    t_train = time.perf_counter() - t0
    ev = evaluate_icml(model, splits["test"], cfg)
    ev["history"] = history
    ev["train_seconds"] = t_train
    ev["eval_seconds"] = time.perf_counter() - t0 - t_train
    ev["best_epoch"] = max(
        (h for h in history if h.get("best")), key=lambda h: h["epoch"], default={"epoch": -1}
    )["epoch"]
    return ev


def summarize(results: dict[str, Any], n_boot: int, seed: int = 0) -> dict[str, Any]:
    """Bootstrap means and 95 % intervals (in %) per map type and overall."""
    rows: dict[str, Any] = {}
    pooled: dict[str, list[float]] = {"opt": [], "exp": [], "hmean": []}
    for name, rec in sorted(results.items()):
        rows[name] = {}
        for k in ("opt", "exp", "hmean"):
            vals = np.asarray(rec["per_map"][k])
            pooled[k].extend(vals.tolist())
            rows[name][k] = [100 * x for x in bootstrap_mean(vals, n_boot, seed)]
    if results:
        rows["overall"] = {
            k: [100 * x for x in bootstrap_mean(np.asarray(v), n_boot, seed)]
            for k, v in pooled.items()
        }
    return rows


def format_table(summary: dict[str, Any], results: dict[str, Any]) -> str:
    """A plain-text table: Opt / Exp / Hmean (95 % CI) per map type, overall, published."""

    def cell(v: list[float]) -> str:
        return f"{v[0]:5.1f} ({v[1]:5.1f}, {v[2]:5.1f})"

    lines = [
        f"{'map type':<22} {'Opt %':<20} {'Exp %':<20} {'Hmean %':<20} {'train s':>8}",
        "-" * 94,
    ]
    for name, row in summary.items():
        t = results.get(name, {}).get("train_seconds")
        ts = f"{t:8.0f}" if t is not None else " " * 8
        lines.append(
            f"{name:<22} {cell(row['opt']):<20} {cell(row['exp']):<20} "
            f"{cell(row['hmean']):<20} {ts}"
        )
    p = PUBLISHED_NEURAL_ASTAR
    lines.append(
        f"{'published (ICML 2021)':<22} {p['opt']:5.1f}{'':<15} {p['exp']:5.1f}"
        f"{'':<15} {p['hmean']:5.1f}"
    )
    lines.append(f"{'A* (reference)':<22} {100.0:5.1f}{'':<15} {0.0:5.1f}{'':<15} {0.0:5.1f}")
    return "\n".join(lines)


def check_config(existing: dict[str, Any] | None, cfg: MPConfig) -> None:
    """Refuse to mix results of different settings in one results file."""
    if existing and existing.get("config") and existing["config"] != cfg.key():
        raise ConfigError(
            "results file was written with other settings "
            f"({existing['config']}); use another -o or --overwrite"
        )


def run_benchmark(
    data_dir: str | Path,
    map_types: list[str] | None,
    cfg: MPConfig,
    out_path: str | Path,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) the benchmark; the results file is rewritten after each map type.

    Parameters
    ----------
    data_dir : path
        Folder of ``*_032_moore_c8.npz`` files.
    map_types : list of str or None
        Map types to run (None: all in the folder).
    cfg : MPConfig
    out_path : path
        Results JSON. Map types already in it (with the same settings) are skipped.
    overwrite : bool
        Start afresh even if the file exists.

    Returns
    -------
    dict
        The results: ``config``, ``map_types`` (per type), ``summary``, ``table``.
    """

    files = mp_map_types(data_dir)
    names = sorted(files) if not map_types else list(map_types)
    unknown = [m for m in names if m not in files]
    if unknown:
        raise InputError(
            f"{data_dir}: unknown map type(s) {', '.join(unknown)}; available: "
            f"{', '.join(sorted(files))}"
        )
    data = None if overwrite else read_results_json(out_path)
    check_config(data, cfg)
    if data is None:
        data = {"config": cfg.key(), "map_types": {}}
    for name in names:
        if name in data["map_types"]:
            log.info("%s: already in %s, skipped", name, out_path)
            continue
        if progress is not None:
            progress(f"{name}: training")
        data["map_types"][name] = run_map_type(files[name], cfg, progress)
        _write_results(data, cfg, out_path)
    _write_results(data, cfg, out_path)
    return data


def _write_results(data: dict[str, Any], cfg: MPConfig, out_path: str | Path) -> None:
    """Refresh the summary and table of ``data`` from its map types, and write it."""
    data["summary"] = summarize(data["map_types"], cfg.n_bootstrap)
    data["table"] = format_table(data["summary"], data["map_types"])
    write_results_json(out_path, data)
