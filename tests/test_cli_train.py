"""``trailblazer sim generate``, ``train``, ``eval``, ``models list`` and ``costmap`` end to end."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from trailblazer.cli.main import main


@pytest.fixture(scope="module")
def sim_dirs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("sim")
    train, test = root / "train", root / "test"
    assert (
        main(
            [
                "sim",
                "generate",
                "--count",
                "12",
                "--size",
                "24",
                "--seed",
                "0",
                "-o",
                str(train),
                "--workers",
                "1",
                "--shard-size",
                "5",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "sim",
                "generate",
                "--count",
                "4",
                "--size",
                "24",
                "--seed",
                "1",
                "-o",
                str(test),
                "--workers",
                "1",
            ]
        )
        == 0
    )
    return train, test


def test_sim_dataset_roundtrip(sim_dirs: tuple[Path, Path]) -> None:
    from trailblazer.sim import SimConfig, generate_instance
    from trailblazer.sim.files import read_sim_dataset

    train, _ = sim_dirs
    doc, shard = read_sim_dataset(train)
    assert doc["count"] == 12 and len(doc["shards"]) == 3 and len(shard) == 12
    inst = generate_instance(0, index=7, config=SimConfig(size=24))
    assert np.array_equal(shard.semantic[7], inst.world.semantic)
    assert np.array_equal(shard.true_cost[7], inst.world.true_cost)
    assert np.array_equal(shard.path(7), inst.demo.cells)
    # a second run into the same folder needs --overwrite
    assert main(["sim", "generate", "--count", "2", "--size", "24", "-o", str(train)]) == 2


def test_train_resume_eval_costmap(sim_dirs: tuple[Path, Path], tmp_path: Path) -> None:
    from trailblazer.models.files import load_costmap_model

    train, test = sim_dirs
    model = tmp_path / "m.pt"
    args = [
        "train",
        "--data",
        str(train),
        "-o",
        str(model),
        "--crop",
        "16",
        "--batch-size",
        "4",
        "--val-fraction",
        "0.25",
    ]
    # an interrupted run: the time budget stops it after epoch 1 of 2, no model yet
    assert main([*args, "--epochs", "2", "--time-budget", "0.001"]) == 0
    work = tmp_path / "m.pt.train"
    assert (work / "checkpoint.pt").is_file() and not model.exists()
    assert main([*args, "--epochs", "2"]) == 2  # refuses to restart over a run
    assert main([*args, "--epochs", "2", "--resume"]) == 0
    assert model.is_file() and (work / "loss.png").stat().st_size > 0
    log = (work / "log.csv").read_text().splitlines()
    assert log[0].startswith("epoch,train_loss,val_loss") and len(log) == 3
    doc = torch.load(model, weights_only=True)
    assert doc["format"] == "trailblazer-costmap-model" and doc["metadata"]["epochs"] == 2
    assert doc["normalization"]["kind"] == "FeatureNormalization"
    assert doc["max_slope_deg"] == 25.0  # the simulated vehicle's limit, from the manifest
    net, _, _ = load_costmap_model(model)
    assert net(torch.zeros(1, 4, 9, 7)).shape == (1, 1, 9, 7)

    report = tmp_path / "report.json"
    assert main(["eval", "--model", str(model), "--data", str(test), "-o", str(report)]) == 0
    rep = json.loads(report.read_text())
    assert set(rep["summary"]) == {"model", "hand_tuned", "true_cost"}
    for s in rep["summary"].values():
        assert {"path_cost_ratio_median", "mhd_median_m", "history_l1", "success_rate"} <= set(s)
    assert rep["summary"]["true_cost"]["path_cost_ratio_median"] == pytest.approx(1.0)
    assert len(rep["instances"]) == 4

    # costmap GeoTIFF on the features' grid
    from trailblazer.io.geotiff import read_raster, write_raster
    from trailblazer.sim import generate_world

    w = generate_world(3, size=40)
    feats = tmp_path / "features.tif"
    write_raster(w.features(), feats)
    out = tmp_path / "cost.tif"
    assert (
        main(
            [
                "costmap",
                "--model",
                str(model),
                "--features",
                str(feats),
                "-o",
                str(out),
                "--tile",
                "16",
                "--overlap",
                "16",
            ]
        )
        == 0
    )
    cm = read_raster(out)
    assert cm.grid == w.grid and cm.band_names == ("cost",)
    c = cm.band("cost")
    lethal = np.isin(w.semantic, [2, 4, 5]) | (w.slope > 25.0)
    assert np.isinf(c[lethal]).all() and (c[~lethal] > 0).all() and np.isfinite(c[~lethal]).all()


def test_train_options_reach_the_model_file(sim_dirs: tuple[Path, Path], tmp_path: Path) -> None:
    train, _ = sim_dirs
    model = tmp_path / "m.pt"
    assert (
        main(
            [
                "train",
                "--data",
                str(train),
                "-o",
                str(model),
                "--crop",
                "16",
                "--batch-size",
                "4",
                "--val-fraction",
                "0.25",
                "--epochs",
                "1",
                "--path-cost-weight",
                "1.5",
                "--path-cost-margin",
                "0.1",
                "--max-slope",
                "0",
                "--max-cost",
                "20",
            ]
        )
        == 0
    )
    doc = torch.load(model, weights_only=True)
    cfg = doc["metadata"]["train_config"]
    assert (cfg["path_cost_weight"], cfg["path_cost_margin"]) == (1.5, 0.1)
    assert doc["max_slope_deg"] is None and cfg["max_slope_deg"] is None
    assert doc["config"]["max_cost"] == 20.0


def test_models_list_and_default(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from trailblazer.models.files import DEFAULT_MODEL, load_costmap_model, shipped_models

    assert main(["models", "list"]) == 0
    out = capsys.readouterr().out
    names = [m.name for m in shipped_models()]
    assert DEFAULT_MODEL in names and f"* {DEFAULT_MODEL}" in out
    default = next(m for m in shipped_models() if m.default)
    assert default.card is not None and "seed" in default.card.read_text().lower()
    _, _, doc = load_costmap_model(None)
    assert doc["metadata"]["data"]["count"] >= 1000


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_bad_model_files(tmp_path: Path, sim_dirs: tuple[Path, Path]) -> None:
    _, test = sim_dirs
    report = tmp_path / "r.json"
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    assert main(["eval", "--model", str(junk), "--data", str(test), "-o", str(report)]) == 2
    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as fh:  # a pickle weights_only must refuse
        pickle.dump({"format": "trailblazer-costmap-model", "x": pickle.PickleError}, fh)
    torch.save({"obj": Path("x")}, tmp_path / "obj.pt")
    for bad in (evil, tmp_path / "obj.pt", tmp_path / "missing.pt", Path("no-such-name")):
        assert main(["eval", "--model", str(bad), "--data", str(test), "-o", str(report)]) == 2, bad
    assert not report.exists()
    from trailblazer.errors import ModelFileError
    from trailblazer.models.files import load_model_file

    with pytest.raises(ModelFileError, match="refused|not a"):
        load_model_file(tmp_path / "obj.pt")


def test_train_and_eval_need_one_data_source(tmp_path, capsys):
    from trailblazer.cli.main import main

    for cmd in (
        ["train", "-o", str(tmp_path / "m.pt")],
        ["eval", "-o", str(tmp_path / "r.json")],
        [
            "train",
            "--data",
            str(tmp_path),
            "--site",
            str(tmp_path / "f.tif"),
            "-o",
            str(tmp_path / "m.pt"),
        ],
        ["train", "--site", str(tmp_path / "f.tif"), "-o", str(tmp_path / "m.pt")],
    ):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert "--data" in err or "--demos" in err
    assert not (tmp_path / "m.pt").exists()


def test_bad_dataset_leaves_no_run_folder(tmp_path, capsys):
    from trailblazer.cli.main import main

    bad = tmp_path / "not_a_dataset"
    bad.mkdir()
    assert main(["train", "--data", str(bad), "-o", str(tmp_path / "m.pt")]) == 2
    assert str(bad) in capsys.readouterr().err
    assert not (tmp_path / "m.pt").exists() and not (tmp_path / "m.pt.train").exists()
