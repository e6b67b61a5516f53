"""MP benchmark: data reading, ICML protocol, metrics, runner and CLI (tiny subsets)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from trailblazer.cli.main import main
from trailblazer.errors import InputFileError
from trailblazer.evaluation.mp import (
    MPConfig,
    band_starts,
    bootstrap_mean,
    expert_paths,
    map_metrics,
    run_benchmark,
)
from trailblazer.io.mpd import mp_map_types, read_mp_split
from trailblazer.planning.differentiable import DifferentiableAstar

pytestmark = pytest.mark.shared_data


@pytest.fixture(scope="module")
def mpd(shared_data):
    return shared_data / "mpd"


def test_read_split(mpd):
    types = mp_map_types(mpd)
    assert len(types) == 8 and "mazes" in types
    sp = read_mp_split(types["mazes"], "test")
    assert sp.maps.shape == (100, 32, 32) and sp.goals.shape == (100, 32, 32)
    assert sp.wall == -1024.0
    g = sp.goals.reshape(100, -1).argmax(-1)
    assert np.all(sp.dists.reshape(100, -1)[np.arange(100), g] == 0)


def test_read_errors(tmp_path):
    with pytest.raises(InputFileError):
        read_mp_split(tmp_path / "missing.npz", "test")
    bad = tmp_path / "bad_032_moore_c8.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputFileError):
        read_mp_split(bad, "test")
    np.savez(tmp_path / "x.npz", np.zeros(3))
    with pytest.raises(InputFileError):
        read_mp_split(tmp_path / "x.npz", "test")


def test_icml_starts_lie_in_their_bands(mpd):
    sp = read_mp_split(mp_map_types(mpd)["forest"], "test")
    s1 = band_starts(sp, 5, 2020)
    assert s1.shape == (100, 15)
    assert np.array_equal(s1, band_starts(sp, 5, 2020))  # fixed seed
    d = sp.dists.reshape(100, -1)
    dmax = -np.where(d != sp.wall, d, np.inf).min(-1)
    frac = -d[np.arange(100)[:, None], s1] / dmax[:, None]
    for b, (lo, hi) in enumerate([(0.85, 1.0), (0.70, 0.85), (0.55, 0.70)]):
        f = frac[:, 5 * b : 5 * b + 5]
        assert (f > lo - 0.05).all() and (f <= hi + 1e-9).all()


@pytest.mark.parametrize("name", ["mazes", "bugtrap_forest", "gaps_and_forest"])
def test_unit_cost_astar_is_optimal_on_test_maps(mpd, name):
    """All costs 1 (as the published vanilla A*), g_ratio 0.5: path lengths equal the stored
    optimal distances (with costs below 1 the unit-step heuristic is not admissible)."""
    sp = read_mp_split(mp_map_types(mpd)[name], "test")
    starts = band_starts(sp, 5, 2020)
    planner = DifferentiableAstar(g_ratio=0.5).eval()
    maps = torch.from_numpy(sp.maps[:, None])
    goals = torch.from_numpy(sp.goals[:, None])
    d = sp.dists.reshape(100, -1)
    for k in range(0, 15, 4):
        s = torch.zeros(100, 32 * 32)
        s[torch.arange(100), torch.from_numpy(starts[:, k])] = 1
        out = planner(torch.ones_like(maps), s.view(100, 1, 32, 32), goals, maps)
        assert out.success.all()
        steps = out.paths.reshape(100, -1).sum(-1).numpy() - 1
        assert np.array_equal(-steps, d[np.arange(100), starts[:, k]])
        expert = expert_paths(sp, starts[:, k])
        assert np.array_equal(expert.reshape(100, -1).sum(-1) - 1, steps)


def test_metrics_and_bootstrap():
    success = np.array([[True, True], [False, False], [True, False]])
    optimal = np.array([[True, False], [False, False], [True, True]])
    rel = np.array([[0.5, 1.2], [1.0, 1.0], [0.25, 0.9]])
    mm = map_metrics(success, optimal, rel)
    np.testing.assert_allclose(mm["opt"], [0.5, 1.0])
    np.testing.assert_allclose(mm["exp"], [0.25, 0.75])
    np.testing.assert_allclose(mm["hmean"], [1 / 3, 6 / 7], rtol=1e-6)
    v = np.random.default_rng(0).normal(size=400)
    m, lo, hi = bootstrap_mean(v, 2000, 0)
    assert lo < m < hi and abs((hi - lo) - 2 * 1.96 / 20) < 0.05


@pytest.mark.slow
def test_runner_tiny_subset_resumes(mpd, tmp_path):
    out = tmp_path / "res.json"
    cfg = MPConfig(
        encoder="cnn",
        epochs=1,
        batch_size=10,
        max_maps=10,
        n_bootstrap=200,
        test_starts_per_band=1,
        val_starts_per_band=1,
    )
    res = run_benchmark(mpd, ["mazes"], cfg, out)
    rec = res["map_types"]["mazes"]
    assert len(rec["history"]) == 1 and rec["n_maps"] == 10
    assert 0 <= rec["astar_opt_rate"] <= 1 and rec["astar_opt_rate"] == 1.0
    assert set(res["summary"]) == {"mazes", "overall"}
    assert "published" in res["table"]
    on_disk = json.loads(out.read_text())
    assert on_disk["map_types"]["mazes"]["per_map"] == rec["per_map"]
    # resume: mazes is not retrained, forest is added
    res2 = run_benchmark(mpd, ["mazes", "forest"], cfg, out)
    assert res2["map_types"]["mazes"]["train_seconds"] == rec["train_seconds"]
    assert set(res2["map_types"]) == {"mazes", "forest"}


def bench_mp(out, *options: object) -> int:
    """``trailblazer bench mp OPTIONS -o OUT``: its exit code."""
    return main(["bench", "mp", *(str(o) for o in options), "-o", str(out)])


def test_cli_bench_mp_errors(mpd, tmp_path):
    out = tmp_path / "x.json"
    assert bench_mp(out, "--data", mpd, "--map-type", "nosuch", "--epochs", "1") == 2
    assert bench_mp(out, "--data", tmp_path) == 2
    assert bench_mp(tmp_path / "no" / "x.json", "--data", mpd) == 2
    assert bench_mp(out, "--data", mpd, "--precision", "fp16") == 2
    assert not out.exists()


@pytest.mark.slow
def test_cli_bench_mp(mpd, tmp_path, capsys):
    out = tmp_path / "cli.json"
    options = ("--data", mpd, "--map-type", "single_bugtrap", "--encoder", "cnn", "--max-maps", "5")
    assert bench_mp(out, *options, "--epochs", "1", "--bootstrap", "100") == 0
    assert "single_bugtrap" in capsys.readouterr().out
    assert json.loads(out.read_text())["config"]["epochs"] == 1
    assert bench_mp(out, *options, "--epochs", "2") == 2  # other settings than the file's


def test_bench_mp_refuses_options_out_of_range(tmp_path, capsys):
    # --seed -1 was a traceback from numpy's generator after the data was read
    from trailblazer.errors import ConfigError

    out = tmp_path / "mp.json"
    assert main(["bench", "mp", "--data", str(tmp_path), "--seed", "-1", "-o", str(out)]) == 2
    assert "--seed must be a whole number from 0 to 2**32 - 1, got -1" in capsys.readouterr().err
    assert not out.exists()
    for bad in ({"test_seed": -2}, {"batch_size": 0}, {"max_maps": 0}, {"seed": True}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            MPConfig(**bad)


def test_config_key_records_precision_only_when_not_default():
    assert "precision" not in MPConfig(encoder="cnn").key()  # older results files still match
    assert MPConfig(encoder="unet", precision="bf16").key()["precision"] == "bf16"
