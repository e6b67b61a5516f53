"""Per-cell binning against a brute-force per-point reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trailblazer.errors import InputError
from trailblazer.features.binning import CellAccumulator, bin_points
from trailblazer.grid import GridSpec


def _reference(grid: GridSpec, x, y, v):
    """Per-point Python loop: the obvious definition of each statistic."""
    rows, cols = grid.shape
    cells: dict[tuple[int, int], list[float]] = {}
    for xi, yi, vi in zip(x, y, v, strict=True):
        r, c = (int(a) for a in grid.rowcol(xi, yi))
        if 0 <= r < rows and 0 <= c < cols:
            cells.setdefault((r, c), []).append(float(vi))
    count = np.zeros(grid.shape, np.int64)
    out = {k: np.full(grid.shape, np.nan) for k in ("sum", "mean", "min", "max")}
    for (r, c), vals in cells.items():
        count[r, c] = len(vals)
        out["sum"][r, c] = math.fsum(vals)
        out["mean"][r, c] = math.fsum(vals) / len(vals)
        out["min"][r, c] = min(vals)
        out["max"][r, c] = max(vals)
    return count, out


@pytest.mark.parametrize("crs,res", [("EPSG:32632", 10.0), ("EPSG:4326", 0.001)])
def test_matches_bruteforce(rng, crs, res):
    if crs == "EPSG:4326":
        g = GridSpec.from_bounds((11.0, 50.0, 11.013, 50.007), res, crs)
    else:
        g = GridSpec.from_bounds((500000, 4000000, 500130, 4000070), res, crs)
    x0, y0, x1, y1 = g.bounds
    n = 3000
    w, h = x1 - x0, y1 - y0
    x = rng.uniform(x0 - 0.1 * w, x1 + 0.1 * w, n)  # some outside
    y = rng.uniform(y0 - 0.1 * h, y1 + 0.1 * h, n)
    # points exactly on cell edges (and on the grid's outer edges)
    _, ey = g.xy(np.arange(0, g.shape[0] + 1), np.arange(0, g.shape[0] + 1), offset="ul")
    ex2, _ = g.xy(np.zeros(g.shape[1] + 1), np.arange(g.shape[1] + 1), offset="ul")
    x = np.concatenate([x, ex2, np.full(ey.shape, x0 + w / 3)])
    y = np.concatenate([y, np.full(ex2.shape, y0 + h / 2), ey])
    v = rng.normal(100, 20, x.shape[0])
    cnt, ref = _reference(g, x, y, v)
    got = bin_points(g, x, y, v, stats=("count", "sum", "mean", "min", "max"))
    np.testing.assert_array_equal(got["count"], cnt)
    assert got["count"].sum() == int(g.contains(x, y).sum())
    empty = cnt == 0
    assert np.all(got["sum"][empty] == 0)
    np.testing.assert_allclose(got["sum"][~empty], ref["sum"][~empty], rtol=1e-12)
    for k in ("mean", "min", "max"):
        np.testing.assert_allclose(got[k], ref[k], rtol=1e-12, equal_nan=True)


def test_streaming_equals_one_shot(rng):
    g = GridSpec.from_bounds((0, 0, 200, 100), 5.0, "EPSG:32633")
    x, y = rng.uniform(-5, 205, 20000), rng.uniform(-5, 105, 20000)
    v = rng.normal(size=20000)
    acc = CellAccumulator(g, ("v",))
    for part in np.array_split(np.arange(20000), 7):
        acc.add(x[part], y[part], v=v[part])
    one = bin_points(g, x, y, v, stats=("count", "mean", "min", "max"))
    np.testing.assert_array_equal(acc.count(), one["count"])
    for k in ("mean", "min", "max"):
        np.testing.assert_allclose(getattr(acc, k)("v"), one[k], rtol=1e-12, equal_nan=True)
    assert acc.points_added == 20000
    assert acc.points_inside == int(g.contains(x, y).sum())


def test_large_input_crosses_blocks(rng):
    # more points than one internal block: results must not depend on blocking
    g = GridSpec.from_bounds((0, 0, 40, 40), 1.0, "EPSG:32633")
    n = 600_000
    x, y = rng.uniform(0, 40, n), rng.uniform(0, 40, n)
    v = rng.integers(0, 1000, n)
    cnt = np.bincount(g.rowcol(x, y)[0] * 40 + g.rowcol(x, y)[1], minlength=1600)
    s = np.bincount(g.rowcol(x, y)[0] * 40 + g.rowcol(x, y)[1], weights=v, minlength=1600)
    got = bin_points(g, x, y, v, stats=("count", "sum"))
    np.testing.assert_array_equal(got["count"].ravel(), cnt)
    np.testing.assert_array_equal(got["sum"].ravel(), s)


def test_errors():
    g = GridSpec.from_bounds((0, 0, 10, 10), 1.0, "EPSG:32633")
    acc = CellAccumulator(g, ("v",))
    with pytest.raises(InputError):
        acc.add(np.zeros(3), np.zeros(3))
    with pytest.raises(InputError):
        acc.add(np.zeros(3), np.zeros(2), v=np.zeros(3))
    with pytest.raises(InputError):
        bin_points(g, np.zeros(2), np.zeros(2), stats=("mean",))
    with pytest.raises(KeyError):
        acc.mean("w")
    with pytest.raises(InputError):
        CellAccumulator(g, ("v",), minmax=False).min("v")
