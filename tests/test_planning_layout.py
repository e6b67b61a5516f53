"""The planner's tiled layout: the index rule, row moves, views, and searches equal to row-major."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trailblazer.errors import NoPathError
from trailblazer.planning import _kernels as K
from trailblazer.planning.layout import TILE_SHIFT, Layout
from trailblazer.planning.search import _pad, _padded_path, _run, _trace_path, shortest_path

shapes = st.tuples(st.integers(1, 40), st.integers(1, 40))
shifts = st.sampled_from([0, 1, 2, 3, TILE_SHIFT])


@settings(max_examples=80, deadline=None)
@given(shapes, shifts)
def test_index_is_a_bijection_onto_the_grid_and_cells_inverts_it(
    shape: tuple[int, int], shift: int
) -> None:
    lay = Layout(shape, shift)
    cells = np.argwhere(np.ones(shape, dtype=bool))
    idx = lay.index(cells)
    assert len(np.unique(idx)) == len(cells)
    assert idx.min() >= 0 and idx.max() < lay.size
    assert np.array_equal(lay.cells(idx), cells)
    # the compiled inverse agrees with the array one (padded coordinates)
    for (r, c), u in zip(
        cells[:: max(1, len(cells) // 7)], idx[:: max(1, len(cells) // 7)], strict=True
    ):
        assert lay.padded_cell(int(u)) == (r + 1, c + 1)
        assert K.node_of(r + 1, c + 1, lay.stride, lay.shift) == u


def test_row_major_is_the_plain_padded_array() -> None:
    lay = Layout.row_major((3, 5))
    assert lay.size == 5 * 7 and lay.stride == 7
    assert lay.index([[0, 0], [2, 4]]).tolist() == [8, 3 * 7 + 5]


@settings(max_examples=80, deadline=None)
@given(shapes, shifts, st.integers(1, 9), st.integers(0, 2**31))
def test_rows_written_in_strips_read_back_and_leave_the_rest_inf(
    shape: tuple[int, int], shift: int, strip: int, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    grid = rng.random(shape).astype(np.float32)
    lay = Layout(shape, shift)
    flat = lay.full(np.inf, np.float32)
    for r0 in range(0, shape[0], strip):
        lay.put_rows(flat, r0, grid[r0 : r0 + strip])
    assert np.array_equal(lay.to_grid(flat), grid)
    assert np.array_equal(flat[lay.index(np.argwhere(np.ones(shape, dtype=bool)))], grid.ravel())
    assert np.isinf(flat).sum() == lay.size - grid.size


def test_put_rows_refuses_rows_that_do_not_fit() -> None:
    lay = Layout((4, 5), 2)
    flat = lay.full(np.inf)
    with pytest.raises(ValueError, match="do not fit"):
        lay.put_rows(flat, 3, np.zeros((2, 5)))
    with pytest.raises(ValueError, match="do not fit"):
        lay.put_rows(flat, 0, np.zeros((2, 4)))


@settings(max_examples=60, deadline=None)
@given(shapes, st.sampled_from([1, 2, 3]), st.integers(0, 2**31))
def test_view_indexes_like_the_grid(shape: tuple[int, int], shift: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    grid = rng.random(shape)
    lay = Layout(shape, shift)
    flat, _ = _pad(grid, lay)
    v = lay.view(flat)
    h, w = shape
    rows, cols = rng.integers(0, h, 6), rng.integers(0, w, 6)
    assert v.shape == shape
    assert np.array_equal(v[rows, cols], grid[rows, cols])
    assert v[h - 1, 0] == grid[h - 1, 0] and v[-1, -1] == grid[-1, -1]
    r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
    assert np.array_equal(v[r0:, c0 : c0 + 3], grid[r0:, c0 : c0 + 3])
    assert np.array_equal(v[r0, :], grid[r0, :]) and v[r0, :].shape == (w,)
    assert np.array_equal(v[rows, c0:], grid[rows, c0:])
    assert np.array_equal(v[:, c0], grid[:, c0])
    with pytest.raises(IndexError):
        v[h, 0]


@st.composite
def costmaps(draw: st.DrawFn) -> np.ndarray:
    h, w = draw(st.integers(2, 24)), draw(st.integers(2, 24))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    cost = rng.choice([1.0, 1.5, 2.0, 4.0], size=(h, w))
    cost[rng.random((h, w)) < draw(st.floats(0, 0.35))] = np.inf
    cost[0, 0] = cost[-1, -1] = 1.0
    return cost


def _search(cost: np.ndarray, lay: Layout, hscale: float, nmoves: int) -> tuple[float, np.ndarray]:
    costp, _ = _pad(cost, lay)
    goal = (cost.shape[0] - 1, cost.shape[1] - 1)
    p = _padded_path(costp, lay, (0, 0), goal, 1.0, 1.5, nmoves, hscale)
    return p.cost, p.cells


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    costmaps(), st.sampled_from([1, 2, 3]), st.sampled_from([0.0, 0.999]), st.sampled_from([4, 8])
)
def test_searches_in_tiles_equal_row_major_bitwise(
    cost: np.ndarray, shift: int, hscale: float, nmoves: int
) -> None:
    """Dijkstra (bucket queue) and A* (heap) settle in the same order in any layout, so the
    paths and their costs are identical, bit for bit; small tiles put most cells on a tile edge.
    """
    try:
        want = _search(cost, Layout.row_major(cost.shape), hscale, nmoves)
    except NoPathError:
        with pytest.raises(NoPathError):
            _search(cost, Layout(cost.shape, shift), hscale, nmoves)
        return
    got = _search(cost, Layout(cost.shape, shift), hscale, nmoves)
    assert got[0] == want[0]
    assert np.array_equal(got[1], want[1])


def test_a_field_in_tiles_equals_row_major_across_many_tiles() -> None:
    rng = np.random.default_rng(3)
    cost = rng.uniform(1, 5, (150, 130))
    cost[rng.random(cost.shape) < 0.2] = np.inf
    cost[75, 60] = 1.0
    fields, trails = [], []
    for lay in (Layout.row_major(cost.shape), Layout(cost.shape, 3), Layout(cost.shape)):
        costp, _ = _pad(cost, lay)
        src = lay.index([[75, 60]])
        dist, par, _ = _run(costp, lay, src, np.zeros(0, np.int64), 0, 1.0, 1.0, 8, 0.0)
        fields.append(lay.to_grid(dist))
        far = np.unravel_index(
            np.argmax(np.where(np.isfinite(fields[-1]), fields[-1], -1)), cost.shape
        )
        trails.append(_trace_path(par, lay, int(lay.index(np.array(far)))))
    assert np.array_equal(fields[0], fields[1]) and np.array_equal(fields[0], fields[2])
    assert all(np.array_equal(trails[0], t) for t in trails[1:])


def test_shortest_path_on_float32_uses_tiles_and_keeps_float32() -> None:
    cost = np.ones((70, 70), dtype=np.float32)
    costp, lay = _pad(cost)
    assert costp.dtype == np.float32 and lay.shift == TILE_SHIFT
    p = shortest_path(cost, (0, 0), (69, 69), method="dijkstra")
    assert p.cost == pytest.approx(69 * np.sqrt(2))


@pytest.mark.parametrize("n", [0, 1, 7, 1000, 4099])
@pytest.mark.parametrize(
    ("value", "dtype"), [(np.inf, np.float64), (np.inf, np.float32), (255, np.uint8)]
)
def test_filled_is_np_full_on_threads(
    monkeypatch: pytest.MonkeyPatch, n: int, value: float, dtype: type
) -> None:
    """The threaded fill (every part on its own thread) gives np.full's array."""
    import trailblazer.planning.layout as lay

    monkeypatch.setattr(lay, "PARALLEL_FILL_BYTES", 1)
    monkeypatch.setattr(lay.os, "cpu_count", lambda: 4)
    got = lay.filled(n, value, dtype)
    want = np.full(n, value, dtype=dtype)
    assert got.dtype == want.dtype and np.array_equal(got, want)
