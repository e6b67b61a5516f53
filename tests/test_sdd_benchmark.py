"""SDD planning instances (the published generator), metrics and the benchmark runner.

Fixtures are hand-made: synthetic images and tracks whose crops, cells and metrics are
computed by hand below. The real data is used only through the ``shared_data`` fixture.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from trailblazer.evaluation.metrics import bootstrap_interval
from trailblazer.evaluation.sdd import (
    BENDING_CELLS,
    chamfer_distance,
    evaluate_methods,
    hand_tuned_imagery_costmap,
    path_records,
    straight_line_offsets,
    summarize_records,
)
from trailblazer.evaluation.sdd_crops import (
    CropSpec,
    SDDCrops,
    crop_box,
    sdd_crops,
    trajectory_image,
    video_crops,
)
from trailblazer.io.sdd import SDDTrack, SDDVideo


def _track(xy: list[tuple[float, float]], tid: int = 1, label: str = "Pedestrian") -> SDDTrack:
    a = np.asarray(xy, np.float64)
    return SDDTrack(tid, 1, label, np.arange(len(a), dtype=np.int64), a)


def _line(x0: float, y0: float, x1: float, y1: float, n: int = 41) -> list[tuple[float, float]]:
    t = np.linspace(0.0, 1.0, n)
    return list(zip(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, strict=True))


def _video(tracks: list[SDDTrack], scene: str = "s", w: int = 1000, h: int = 800) -> SDDVideo:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (200, 200, 200)  # grey pavement on the left, green lawn on the right
    img[:, w // 2 :] = (40, 160, 40)
    return SDDVideo(scene, "video0", Path("."), img, 0.04, 1.0, tuple(tracks))


# ---------------------------------------------------------------- crops
def test_crop_box_centred_by_hand() -> None:
    # extent 200 px -> side 300, centre (400, 300) -> corner (250, 150)
    corner, side = crop_box(np.array([[300.0, 300.0], [500.0, 300.0]]), (1000, 800), 50)
    assert corner.tolist() == [250.0, 150.0] and side == 300.0


def test_crop_box_near_the_edge_follows_the_published_rule() -> None:
    # centre.y - 150 - 50 < 0: anchored at the far side + margin, clamped, may start before 0
    corner, side = crop_box(np.array([[300.0, 10.0], [500.0, 60.0]]), (1000, 800), 50)
    # far = min(centre + 100 + 50, size) = (550, 185); corner = far - 300
    assert side == 300.0 and corner.tolist() == [250.0, -115.0]


def test_straight_track_instance_by_hand() -> None:
    crops = video_crops(_video([_track(_line(300, 300, 500, 300))]), CropSpec(), _rng())
    assert len(crops) == 1
    # x: (300 - 250) / 300 * 64 = 10.67 -> col 10; (500 - 250) / 300 * 64 = 53.3 -> col 53;
    # y: (300 - 150) / 300 * 64 = 32 -> row 32
    assert crops.starts[0].tolist() == [32, 10] and crops.goals[0].tolist() == [32, 53]
    assert crops.m_per_cell[0] == pytest.approx(300 * 0.04 / 64)
    assert crops.length_ratio[0] == pytest.approx(1.0)
    assert np.argwhere(crops.traj_images[0]).tolist() == [[32, c] for c in range(10, 54)]
    assert crops.paths[0].tolist() == [[32, c] for c in range(10, 54)]
    assert crops.images.shape == (1, 3, 64, 64) and crops.images.dtype == np.float32
    # the crop spans x 250..550: pavement (200/255) on its left, lawn on its right
    assert crops.images[0, 0, 32, 5] == pytest.approx(200 / 255, abs=1e-6)
    assert crops.images[0, 1, 32, 60] == pytest.approx(160 / 255, abs=1e-6)


def test_filters_drop_what_the_published_generator_drops() -> None:
    small = _track(_line(300, 300, 400, 300), tid=2)  # extent 100 <= 128
    loop = _track([*_line(300, 300, 500, 300), *_line(500, 300, 300, 310)], tid=3)  # ratio < 0.5
    still = _track([(300.0, 300.0)] * 5 + [(300.0, 450.0)] + [(300.0, 300.0)], tid=4)  # sg 0
    kept = _track(_line(300, 300, 300, 500), tid=5)
    crops = video_crops(_video([small, loop, still, kept]), CropSpec(), _rng())
    assert crops.track_id.tolist() == [5]


def test_long_runs_are_cut_to_a_seeded_window() -> None:
    long = _track(_line(100, 400, 900, 400, n=1000))
    a = video_crops(_video([long]), CropSpec(max_steps=300), _rng())
    b = video_crops(_video([long]), CropSpec(max_steps=300), _rng())
    assert len(a) == 1 and np.array_equal(a.starts, b.starts)
    # a 300-row window of an 800 px line spans 240 px: side 340 px
    assert a.m_per_cell[0] == pytest.approx((0.8 * 299 + 100) * 0.04 / 64, rel=1e-3)


def test_trajectory_image_densifies_five_times() -> None:
    im = trajectory_image(np.array([[0.0, 0.0], [3.0, 3.0]]), 4)
    assert np.argwhere(im).tolist() == [[0, 0], [1, 1], [2, 2], [3, 3]]


def test_subset_and_concatenate_round_trip() -> None:
    v = _video([_track(_line(300, 300, 500, 300), 1), _track(_line(300, 300, 300, 500), 2)])
    crops = video_crops(v, CropSpec(), _rng())
    both = SDDCrops.concatenate([crops.subset([1]), crops.subset([0])])
    assert both.track_id.tolist() == [2, 1]
    assert np.array_equal(both.images[1], crops.images[0])
    assert len(SDDCrops.concatenate([])) == 0


def _rng() -> np.random.RandomState:
    return np.random.RandomState(0)


# ---------------------------------------------------------------- metrics
def test_chamfer_by_hand() -> None:
    # a->b: 0 and 1 (squared 0, 1) -> 0.5; b->a: 0 and 2 (squared 0, 4) -> 2
    assert chamfer_distance(np.array([[0, 0], [0, 1]]), np.array([[0, 0], [0, 3]])) == 2.5
    assert chamfer_distance(np.zeros((0, 2)), np.array([[0, 0]])) == np.inf


def test_chamfer_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.integers(0, 64, (30, 2)), rng.integers(0, 64, (20, 2))
    d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    ref = d2.min(1).mean() + d2.min(0).mean()
    assert chamfer_distance(a, b) == pytest.approx(ref)


def test_path_records_by_hand() -> None:
    crops = video_crops(_video([_track(_line(300, 300, 500, 300))]), CropSpec(), _rng())
    shifted = crops.paths[0] + np.array([2, 0])  # two rows off the track everywhere
    rec = path_records([shifted], crops)[0]
    assert rec["mhd_cells"] == pytest.approx(2.0)
    assert rec["mhd_m"] == pytest.approx(2.0 * crops.m_per_cell[0], abs=1e-3)
    assert rec["chamfer"] == pytest.approx(8.0)  # 2² each way
    assert rec["within_1"] == 0.0 and rec["within_3"] == 1.0
    assert rec["length_ratio"] == pytest.approx(1.0)


def test_bending_offsets() -> None:
    bend = [*_line(300, 300, 400, 350, 21), *_line(400, 350, 500, 300, 21)[1:]]
    v = _video([_track(_line(300, 300, 500, 300), 1), _track(bend, 2)])
    off = straight_line_offsets(video_crops(v, CropSpec(), _rng()))
    assert off[0] == 0.0 and off[1] >= BENDING_CELLS


def test_hand_tuned_costmap_rules() -> None:
    px = np.array([[0.5, 0.5, 0.5], [0.3, 0.6, 0.3], [0.05, 0.05, 0.05]]).T[:, None, :]
    assert hand_tuned_imagery_costmap(px).round(6).tolist() == [[1.0, 5.0, 3.0]]


def test_bootstrap_interval_brackets_the_statistic() -> None:
    v = np.random.default_rng(0).normal(size=200)
    for stat in ("mean", "median"):
        est, lo, hi = bootstrap_interval(v, stat, 1000, seed=1)
        assert lo <= est <= hi and hi - lo < 0.5
    assert np.isnan(bootstrap_interval(np.array([np.nan]), "mean", 100, 0)[0])


def test_lawn_costmap_plans_round_the_lawn() -> None:
    # a track along the pavement/lawn border bends; a costmap charging the lawn keeps the plan
    # on pavement, where uniform costs may cut across
    v = _video([_track(_line(300, 300, 480, 300), 1)])
    crops = video_crops(v, CropSpec(), _rng())
    costs = hand_tuned_imagery_costmap(crops.images)
    res = evaluate_methods(crops, {"straight_line": None, "hand_tuned": costs})
    assert set(res) == {"straight_line", "hand_tuned"}
    assert res["straight_line"][0]["mhd_cells"] == pytest.approx(0.0)
    summary = summarize_records(res, np.array([False]), n_boot=100)
    assert summary["all"]["hand_tuned"]["n"] == 1 and summary["bending"]["hand_tuned"]["n"] == 0


# ------------------------------------------------------- the benchmark runner
def _write_dataset(root: Path) -> Path:
    """Two scenes, one video each, four tracks each: the reader's layout."""
    scales = []
    for k, scene in enumerate(("alpha", "beta")):
        folder = root / scene / "video0"
        folder.mkdir(parents=True)
        img = np.zeros((400, 400, 3), np.uint8)
        img[:, :200] = (200, 200, 200)
        img[:, 200:] = (40, 160, 40)
        Image.fromarray(img).save(folder / "reference.jpg")
        lines = []
        for tid, (x0, y0, x1, y1) in enumerate(
            [(40, 60, 190, 300), (60, 350, 180, 80), (20, 200, 190, 210), (100, 30, 150, 380)]
        ):
            for f, t in enumerate(np.linspace(0, 1, 30)):
                cx, cy = x0 + (x1 - x0) * t, y0 + (y1 - y0) * t + 3 * k
                box = (int(cx) - 5, int(cy) - 5, int(cx) + 5, int(cy) + 5)
                lines.append(f'{tid} {box[0]} {box[1]} {box[2]} {box[3]} {f} 0 0 0 "Biker"')
        (folder / "annotations.txt").write_text("\n".join(lines) + "\n")
        scales.append(f"{scene}:\n   video0:\n      scale: 0.05\n      certainty: 1.0\n")
    (root / "estimated_scales.yaml").write_text("\n".join(scales))
    return root


def test_benchmark_runs_every_fold_and_resumes(tmp_path: Path) -> None:
    from trailblazer.training.sdd import SDDBenchConfig, load_sdd_crops, run_sdd_benchmark

    root = _write_dataset(tmp_path / "sdd")
    cfg = SDDBenchConfig(
        epochs=1, neural_astar_epochs=1, batch_size=4, n_boot=100, val_fraction=0.25
    )
    assert len(load_sdd_crops(root, cfg)) == 8
    out = tmp_path / "res.json"
    cheap = SDDBenchConfig(**{**cfg.__dict__, "methods": ("straight_line", "ours")})
    first = run_sdd_benchmark(root, cheap, out)
    assert sorted(first["folds"]) == ["alpha", "beta"]
    assert first["summary"]["pooled"]["all"]["ours"]["n"] == 8
    assert "| ours |" in first["table"]
    seen: list[str] = []
    full = run_sdd_benchmark(root, cfg, out, progress=seen.append)
    # straight_line and ours were resumed, not run again
    assert not any("ours" in m for m in seen) and any("neural_astar" in m for m in seen)
    pooled = full["summary"]["pooled"]
    assert set(pooled["all"]) == {"straight_line", "uniform", "hand_tuned", "neural_astar", "ours"}
    assert json.loads(out.read_text())["folds"]["alpha"]["training"]["neural_astar"]["epoch_s"]


def test_benchmark_refuses_other_settings(tmp_path: Path) -> None:
    from trailblazer.errors import InputError
    from trailblazer.training.sdd import SDDBenchConfig, run_sdd_benchmark

    root = _write_dataset(tmp_path / "sdd")
    out = tmp_path / "res.json"
    cfg = SDDBenchConfig(methods=("straight_line",), n_boot=100)
    run_sdd_benchmark(root, cfg, out)
    other = SDDBenchConfig(methods=("straight_line",), n_boot=100, seed=5)
    with pytest.raises(InputError, match="other settings"):
        run_sdd_benchmark(root, other, out)
    # resumed on another --data of the same scenes: a zip() traceback before
    less = _write_dataset(tmp_path / "less")
    ann = less / "alpha" / "video0" / "annotations.txt"
    ann.write_text("\n".join(ann.read_text().splitlines()[:90]) + "\n")  # 3 tracks of 4
    before = out.read_bytes()
    with pytest.raises(InputError, match="fold alpha was run on other crops .* test crops; now"):
        run_sdd_benchmark(less, cfg, out)
    assert out.read_bytes() == before


# ---------------------------------------------------------------- real data
def test_published_crops_of_the_real_data(shared_data: Path) -> None:
    from trailblazer.io.sdd import read_sdd

    crops = sdd_crops(read_sdd(shared_data / "sdd", scenes=["quad"]))
    assert len(crops) > 20
    assert set(crops.scene.tolist()) == {"quad"}
    assert (crops.length_ratio > 0.5).all()
    assert all(len(p) >= 2 and (p >= 0).all() and (p < 64).all() for p in crops.paths)
    assert (crops.traj_images[np.arange(len(crops)), crops.starts[:, 0], crops.starts[:, 1]]).all()


# ---------------------------------------------------------------- the CLI
def test_cli_bench_sdd_writes_json_and_table(tmp_path: Path) -> None:
    from trailblazer.cli.main import main

    root = _write_dataset(tmp_path / "sdd")
    out = tmp_path / "bench.json"
    argv = ["bench", "sdd", "--data", str(root), "-o", str(out)]
    assert main([*argv, "--methods", "straight_line,uniform", "--bootstrap", "100"]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "trailblazer-sdd-benchmark" and doc["n_crops"] == 8
    assert "| uniform |" in out.with_suffix(".md").read_text()
    assert main([*argv, "--methods", "teleport"]) == 2
    # a contrast the network's cost range cannot hold fails before any fold, output kept
    before = out.read_bytes()
    assert main([*argv, "--methods", "ours", "--visitation-contrast", "16"]) == 2
    assert out.read_bytes() == before


def test_train_sdd_model_file_and_eval_sdd_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trailblazer.cli.main import main
    from trailblazer.models.files import load_model_file

    root = _write_dataset(tmp_path / "sdd")
    model = tmp_path / "sdd.pt"
    argv = ["train-sdd", "--data", str(root), "-o", str(model), "--epochs", "1"]
    assert main([*argv[:-1], "0"]) == 2  # named a --bootstrap train-sdd does not have
    err = capsys.readouterr().err
    assert "--epochs must be a whole number >= 1, got 0" in err and "bootstrap" not in err, err
    assert main(argv) == 0
    doc = load_model_file(model)
    assert doc["bands"] == ["red", "green", "blue"] and doc["config"]["in_channels"] == 3
    assert doc["cell_size_m"] == pytest.approx(doc["metadata"]["crop_m_per_cell"]["median"])
    assert "CC BY-NC-SA" in doc["metadata"]["licence"]
    assert main(argv) == 2  # exists: refused, the file kept
    assert load_model_file(model)["metadata"] == doc["metadata"]
    report = tmp_path / "r.json"
    assert main(["eval", "--model", str(model), "--sdd", str(root), "-o", str(report)]) == 0
    rep = json.loads(report.read_text())
    for section in ("all", "bending"):
        assert set(rep[section]) == {"model", "straight_line", "uniform", "hand_tuned"}
        for fig in rep[section].values():
            assert {"n", "mhd_median_m", "mhd_median_cells", "chamfer_mean"} <= set(fig)
    assert rep["all"]["model"]["n"] == 8 == rep["n_crops"]
    # --labels, which the README promised for eval --sdd too (the dataset is all bikers)
    sel = ["eval", "--model", str(model), "--sdd", str(root), "--overwrite", "-o", str(report)]
    assert main([*sel, "--labels", "Pedestrian"]) == 2  # no crop
    assert main([*sel, "--labels", "Biker"]) == 0
    assert json.loads(report.read_text())["n_crops"] == 8
    capsys.readouterr()
    assert main([*sel, "--labels", ","]) == 2  # it meant every label, silently
    assert "names no label" in capsys.readouterr().err
    # a model that reads terrain bands is refused, naming them
    assert main(["eval", "--model", "sim", "--sdd", str(root), "-o", str(tmp_path / "s.json")]) == 2
    err = capsys.readouterr().err
    assert "semantic" in err and "red, green, blue" in err
    assert not (tmp_path / "s.json").exists()


def test_eval_sdd_bad_folder_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trailblazer.cli.main import main

    assert main(["eval", "--model", "sim", "--sdd", str(tmp_path), "-o", "r.json"]) == 2
    assert "Traceback" not in capsys.readouterr().err


# ------------------------------------------------------------ visitation targets
def test_track_points_steps_are_at_most_one_pixel() -> None:
    from trailblazer.evaluation.sdd_crops import track_points

    v = _video(
        [_track([(0.0, 0.0), (10.0, 4.0), (10.0, 4.0), (3.0, 30.0)], 7), _track([(5.0, 5.0)], 9)]
    )
    pts, ids = track_points(v)
    mine = pts[ids == 7]
    assert mine[0].tolist() == [0.0, 0.0] and mine[-1].tolist() == [3.0, 30.0]
    assert np.abs(np.diff(mine, axis=0)).max() <= 1.0 + 1e-12
    assert pts[ids == 9].tolist() == [[5.0, 5.0]]


def test_visitation_image_counts_each_track_once_per_cell() -> None:
    from scipy import ndimage

    from trailblazer.evaluation.sdd_crops import (
        VISITATION_QUANTILE,
        VISITATION_SIGMA_CELLS,
        visitation_image,
    )

    rng = np.random.default_rng(3)
    pts = np.vstack([rng.uniform(-20, 120, (300, 2)), np.full((50, 2), 40.0)])
    ids = np.r_[rng.integers(0, 5, 300), np.zeros(50, np.int64)]  # track 0 lingers at (40, 40)
    corner, side, size = np.array([0.0, 10.0]), 100.0, 16
    counts = np.zeros((size, size))  # the oracle: a set of cells per track, counted by hand
    for t in np.unique(ids):
        cells = {
            (
                int(np.floor((y - corner[1]) / side * size)),
                int(np.floor((x - corner[0]) / side * size)),
            )
            for x, y in pts[ids == t]
        }
        for r, c in cells:
            if 0 <= r < size and 0 <= c < size:
                counts[r, c] += 1
    dens = ndimage.gaussian_filter(counts, VISITATION_SIGMA_CELLS)
    want = np.clip(dens / np.quantile(dens, VISITATION_QUANTILE), 0, 1)
    got = visitation_image(pts, ids, corner, side, size)
    assert got.dtype == np.float32 and got.shape == (size, size)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    empty = visitation_image(pts[:0], ids[:0], corner, side, size)
    assert not empty.any()


def test_crops_carry_the_visitation_of_every_track_of_the_video() -> None:
    # track 1 runs along row y = 300; track 2 crosses its crop down the column x = 400
    v = _video([_track(_line(300, 300, 500, 300), 1), _track(_line(400, 200, 400, 400), 2)])
    crops = video_crops(v, CropSpec(), _rng())
    vis = crops.visitation[0]  # crop of track 1: corner (250, 150), side 300 -> col 32
    assert crops.corner[0].tolist() == [250.0, 150.0] and crops.side[0] == 300.0
    assert vis.shape == (64, 64) and vis.max() == 1.0
    assert vis[20, 32] > 0.5 and vis[32, 20] > 0.5 and vis[5, 5] < 1e-3
    assert SDDCrops.concatenate([crops.subset([1])]).visitation.shape == (1, 64, 64)


def test_benchmark_reruns_only_the_method_whose_settings_changed(tmp_path: Path) -> None:
    from trailblazer.training.sdd import SDDBenchConfig, run_sdd_benchmark

    root = _write_dataset(tmp_path / "sdd")
    out = tmp_path / "res.json"
    base = dict(epochs=1, n_boot=100, val_fraction=0.25, methods=("straight_line", "ours"))
    run_sdd_benchmark(root, SDDBenchConfig(**base), out)  # type: ignore[arg-type]
    seen: list[str] = []
    again = SDDBenchConfig(**base, visitation_weight=5.0)  # type: ignore[arg-type]
    res = run_sdd_benchmark(root, again, out, progress=seen.append)
    assert any("ours" in m for m in seen) and not any("straight_line" in m for m in seen)
    assert res["method_config"]["ours"]["visitation_weight"] == 5.0
    # a results file of the older flat layout resumes its methods whose settings still hold
    doc = json.loads(out.read_text())
    doc["config"] = {**doc["config"], **doc.pop("method_config")["ours"]}
    out.write_text(json.dumps(doc))
    seen.clear()
    run_sdd_benchmark(root, again, out, progress=seen.append)
    assert seen == []
    # a file written before ours_max_cost was a setting had the value 10: kept at 10 ...
    doc = json.loads(out.read_text())
    del doc["method_config"]["ours"]["ours_max_cost"]
    out.write_text(json.dumps(doc))
    run_sdd_benchmark(root, again, out, progress=seen.append)
    assert seen == []
    # ... and run again at another
    wider = SDDBenchConfig(**base, visitation_weight=5.0, ours_max_cost=12.0)  # type: ignore[arg-type]
    res = run_sdd_benchmark(root, wider, out, progress=seen.append)
    assert any("ours" in m for m in seen) and not any("straight_line" in m for m in seen)
    assert res["method_config"]["ours"]["ours_max_cost"] == 12.0


def test_bench_sdd_outputs_crops_and_folds_are_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Field test: `-o r.md` wrote the table over the results; a fresh run replaced a
    Markdown file it had not written; `--labels Bus` (no crop) exited 0 with empty tables;
    `--scenes video0,alpha` counted alpha/video0's crops twice in the pooled figures; a
    resumed file's other folds were pooled too; a resume with other labels printed the
    stored settings without saying which differs."""
    from trailblazer.cli.main import main

    root = _write_dataset(tmp_path / "sdd")
    base = ["bench", "sdd", "--data", str(root), "--methods", "straight_line", "--bootstrap", "100"]
    assert main([*base, "-o", str(tmp_path / "r.md")]) == 2
    assert "give a name ending in .json" in capsys.readouterr().err
    notes = tmp_path / "res.md"
    notes.write_text("my notes\n")
    assert main([*base, "-o", str(tmp_path / "res.json")]) == 2
    assert "res.md exists and is not a table of the results" in capsys.readouterr().err
    assert notes.read_text() == "my notes\n" and not (tmp_path / "res.json").exists()
    assert main([*base, "-o", str(tmp_path / "bus.json"), "--labels", "Bus"]) == 2
    assert "no track passes the published crop rules" in capsys.readouterr().err
    out = tmp_path / "b.json"
    assert main([*base, "-o", str(out), "--scenes", "video0,alpha"]) == 2
    assert "folds video0 and alpha share 4 test crop(s)" in capsys.readouterr().err
    assert main([*base, "-o", str(out)]) == 0  # folds alpha and beta
    assert main([*base, "-o", str(out), "--scenes", "beta"]) == 0
    doc = json.loads(out.read_text())
    assert sorted(doc["folds"]) == ["alpha", "beta"] and doc["summary"]["folds"] == ["beta"]
    assert doc["summary"]["pooled"]["all"]["straight_line"]["n"] == doc["folds"]["beta"]["n_test"]
    capsys.readouterr()
    assert main([*base, "-o", str(out), "--labels", "Pedestrian"]) == 2
    assert "labels: stored None, now ['Pedestrian']" in capsys.readouterr().err


def test_bad_bootstrap_counts_and_scales_are_input_errors(tmp_path: Path) -> None:
    from trailblazer.errors import InputError
    from trailblazer.io.sdd import read_sdd_video

    for bad in (0, -5, 2.5, True):
        with pytest.raises(InputError, match="whole number >= 1 of resamples"):
            bootstrap_interval(np.arange(5.0), "mean", bad, 0)  # type: ignore[arg-type]
    root = _write_dataset(tmp_path / "sdd")
    with pytest.raises(InputError, match=r"scale of alpha/video0 is \('abc', 1.0\)"):
        read_sdd_video(root / "alpha" / "video0", {("alpha", "video0"): ("abc", 1.0)})  # type: ignore[dict-item]


def test_a_video_folder_without_annotations_is_named(tmp_path: Path) -> None:
    """It was left out of every evaluation without a word (one video fewer)."""
    from trailblazer.errors import InputFileError
    from trailblazer.io.sdd import list_sdd_videos

    root = _write_dataset(tmp_path / "sdd")
    (root / "beta" / "video0" / "annotations.txt").unlink()
    with pytest.raises(InputFileError, match=r"beta/video0/annotations.txt: not found"):
        list_sdd_videos(root)
