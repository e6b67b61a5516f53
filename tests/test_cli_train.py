"""``trailblazer sim generate``, ``train``, ``eval``, ``models list`` and ``costmap`` end to end."""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from trailblazer.cli.main import main


def _sim_generate(out: Path, count: int, seed: int, *more: str) -> None:
    """``trailblazer sim generate`` of COUNT 24-cell worlds into OUT, one worker."""
    argv = ["sim", "generate", "--count", str(count), "--size", "24", "--seed", str(seed)]
    assert main([*argv, "-o", str(out), "--workers", "1", *more]) == 0


@pytest.fixture(scope="module")
def sim_dirs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("sim")
    train, test = root / "train", root / "test"
    _sim_generate(train, 12, 0, "--shard-size", "5")
    _sim_generate(test, 4, 1)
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


def test_sim_overwrite_replaces_only_a_dataset(tmp_path: Path) -> None:
    """--overwrite replaced any folder whole: a field test's folder of other files was gone."""
    mine = tmp_path / "mine"
    (mine / "sub").mkdir(parents=True)
    (mine / "keep.py").write_text("b")
    cmd = ["sim", "generate", "--count", "2", "--size", "16", "-j", "1", "-o", str(mine)]
    assert main([*cmd, "--overwrite"]) == 2
    assert sorted(p.name for p in mine.iterdir()) == ["keep.py", "sub"]
    data = tmp_path / "data"
    assert main([*cmd[:-1], str(data)]) == 0
    assert main([*cmd[:-1], str(data), "--overwrite"]) == 0  # a dataset: replaced


@pytest.mark.parametrize(
    "bad",
    [
        ["--seed", "-1"],
        ["--shard-size", "0"],
        ["--shard-size", "-1"],
        ["-j", "0"],
        ["--expert-noise", "nan"],
    ],
)
def test_sim_options_refused(tmp_path: Path, bad: list[str]) -> None:
    """A field test: --seed -1 and --shard-size 0 were tracebacks, --shard-size -1 wrote an
    empty dataset, -j 0 and a NaN noise ran (NaN then written into the manifest)."""
    out = tmp_path / "s"
    assert main(["sim", "generate", "--count", "2", "--size", "16", *bad, "-o", str(out)]) == 2
    assert not out.exists()


def _small_training(data: Path, model: Path, *more: str) -> list[str]:
    """``trailblazer train`` on the small simulated dataset, 16-cell crops, batches of 4."""
    return [
        "train",
        "--data",
        str(data),
        "-o",
        str(model),
        "--crop",
        "16",
        "--batch-size",
        "4",
        "--val-fraction",
        "0.25",
        *more,
    ]


@dataclass(frozen=True)
class _Run:
    """A two-epoch ``trailblazer train`` command line, the model file it writes, its folder."""

    args: list[str]
    model: Path
    folder: Path


@pytest.fixture
def two_epochs(sim_dirs: tuple[Path, Path], tmp_path: Path) -> _Run:
    """:func:`_small_training` of two epochs on the training set, into ``tmp_path/m.pt``."""
    train, _ = sim_dirs
    model = tmp_path / "m.pt"
    return _Run(_small_training(train, model, "--epochs", "2"), model, tmp_path)


def test_train_resume_eval_costmap(
    sim_dirs: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trailblazer.models.files import load_costmap_model

    train, test = sim_dirs
    model = tmp_path / "m.pt"
    args = _small_training(train, model)
    # an interrupted run: the time budget stops it after epoch 1 of 2, no model yet
    assert main([*args, "--epochs", "2", "--time-budget", "0.001"]) == 0
    work = tmp_path / "m.pt.train"
    assert (work / "checkpoint.pt").is_file() and not model.exists()
    assert main([*args, "--epochs", "2"]) == 2  # refuses to restart over a run
    ckpt = (work / "checkpoint.pt").read_bytes()
    # a resume with other options or other data is refused, naming what differs
    assert main([*args, "--epochs", "2", "--lr", "0.01", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "other training options" in err and "lr 0.001, now 0.01" in err, err
    assert main([*args, "--epochs", "2", "--limit", "5", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "other data" in err and "count" in err, err
    assert (work / "checkpoint.pt").read_bytes() == ckpt and not model.exists()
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
    evaluate = ["eval", "--model", str(model), "--data", str(test), "-o", str(report)]
    assert main([*evaluate, "--limit", "-1"]) == 2  # it scored all worlds but the last
    assert "--limit must be a whole number >= 0" in capsys.readouterr().err
    assert main(evaluate) == 0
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
    more = ["--epochs", "1", "--path-cost-weight", "1.5", "--path-cost-margin", "0.1"]
    assert main(_small_training(train, model, *more, "--max-slope", "0", "--max-cost", "20")) == 0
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
    # "default", as a site config names it, is the default model for --model too
    from trailblazer.models.files import resolve_model

    assert resolve_model("default") == resolve_model(None) == default.path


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


def test_train_without_validation_keeps_the_last_epoch(
    sim_dirs: tuple[Path, Path], tmp_path: Path
) -> None:
    train, _ = sim_dirs
    model = tmp_path / "m.pt"
    args = _small_training(train, model, "--epochs", "2", "--limit", "4")
    assert main([*args, "--val-fraction", "0"]) == 0  # no validation loss to pick an epoch by
    meta = torch.load(model, weights_only=True)["metadata"]
    assert meta["best_epoch"] == 2 and meta["data"]["count"] == 4


def _usage_error(argv: list[str]) -> str:
    """The message of a command line the CLI refuses as a usage error (exit status 2)."""
    from typer.testing import CliRunner

    from trailblazer.cli.main import app

    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 2, (argv, res.output, res.exception)
    return res.output


#: Base command lines (option: value; None for a flag), the simulated and the site forms.
_BASE: dict[str, dict[str, str | None]] = {
    "train": {"--output": "m.pt", "--data": "sim/"},
    "train-site": {"--output": "m.pt", "--site": "f.tif", "--demos": "d.osm"},
    "eval": {"--output": "r.json", "--data": "sim/"},
    "eval-site": {"--output": "r.json", "--site": "f.tif", "--demos": "d.osm"},
}
#: A value other than the default for every option of those commands.
_OTHER: dict[str, str | None] = {
    "--output": "other.pt",
    "--data": "other/",
    "--site": "other.tif",
    "--demos": "other.gpx",
    "--demo-tags": "highway=path",
    "--init": "other.pt",
    "--bands": "red,green,blue",
    "--model": "other.pt",
    "--epochs": "3",
    "--resume": None,
    "--batch-size": "5",
    "--lr": "0.01",
    "--optimizer": "sgd",
    "--schedule": "step",
    "--crop": "8",
    "--val-fraction": "0.3",
    "--seed": "7",
    "--path-cost-weight": "1.5",
    "--path-cost-margin": "0.1",
    "--max-slope": "20",
    "--max-cost": "5",
    "--limit": "2",
    "--no-history": None,
    "--split": "all",
    "--sim-model": "sim2.pt",
    "--released": "msfcn.pth",
    "--threads": "1",
    "--time-budget": "60",
    "--overwrite": None,
}
#: Options that switch a command to another workflow, or belong to it alone (tested on their
#: own: eval --labels selects SDD tracks, and is refused with --data).
_OTHER_WORKFLOW = {"eval": {"--sdd", "--labels"}}
_WORKFLOWS = {
    "train": ("trailblazer.training.run", "run_training"),
    "train-site": ("trailblazer.training.site", "train_on_site"),
    "eval": ("trailblazer.training.run", "run_evaluation"),
    "eval-site": ("trailblazer.training.site", "eval_on_site"),
}


def _argv(command: str, opts: dict[str, str | None]) -> list[str]:
    return [command, *(a for k, v in opts.items() for a in ((k,) if v is None else (k, v)))]


@pytest.mark.parametrize("command", sorted(_BASE))
def test_every_option_reaches_the_workflow(
    command: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import importlib

    import typer

    from trailblazer.cli.main import app

    calls: list[dict[str, object]] = []

    def workflow(**kwargs: object) -> dict[str, object]:
        calls.append(kwargs)
        return {"summary": {}}

    module, name = _WORKFLOWS[command]
    monkeypatch.setattr(importlib.import_module(module), name, workflow)
    monkeypatch.chdir(tmp_path)
    cmd = typer.main.get_command(app).commands[command]  # type: ignore[attr-defined]
    options = [max(p.opts, key=len) for p in cmd.params if "--help" not in p.opts]
    options = [o for o in options if o not in _OTHER_WORKFLOW.get(command, set())]
    assert set(options) <= set(_OTHER), "give new options a value in _OTHER"
    assert main(_argv(command, _BASE[command])) == 0
    base = calls[-1]
    for opt in options:
        assert main(_argv(command, {**_BASE[command], opt: _OTHER[opt]})) == 0, opt
        assert calls[-1] != base, f"{command} {opt} has no effect"


def test_options_apply_where_offered(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = _argv("eval", {**_BASE["eval"], "--labels": "Biker"})
    assert main(argv) == 2 and "--labels applies to --sdd" in capsys.readouterr().err
    # site training and evaluation offer none of the simulated-data options, and back
    sim_only = {
        "train-site": ["--data", "--optimizer", "--schedule", "--crop", "--val-fraction"],
        "eval-site": ["--data", "--limit", "--no-history"],
    }
    sim_only["train-site"] += ["--limit", "--max-slope", "--max-cost"]
    for command, opts in sim_only.items():
        for opt in opts:
            argv = _argv(command, {**_BASE[command], opt: _OTHER[opt]})
            assert f"No such option: {opt}" in _usage_error(argv), argv
    # the former --site forms of train and eval point to the site commands
    for command in ("train", "eval"):
        for opt in ("--site", "--demos", "--demo-tags", "--init", "--split", "--released"):
            argv = _argv(command, {**_BASE[command], opt: _OTHER[opt]})
            assert main(argv) == 2, argv
            assert f"trailblazer {command}-site" in capsys.readouterr().err
    for command, required in (("train", "--data"), ("train-site", "--demos")):
        argv = _argv(command, {k: v for k, v in _BASE[command].items() if k != required})
        assert f"Missing option '{required}'" in _usage_error(argv)
    assert "give one of --data" in _usage_error(["eval", "-o", "r.json"])
    assert "give one of --data" in _usage_error(
        ["eval", "-o", "r.json", "--data", "a", "--sdd", "b"]
    )
    # options of the simulated evaluation are refused with --sdd (--limit was ignored)
    for extra in (["--limit", "5"], ["--no-history"]):
        err = _usage_error(["eval", "-o", "r.json", "--sdd", "b", *extra])
        assert "apply to --data" in err, err
    assert not (tmp_path / "m.pt").exists()


def test_eval_sdd_reaches_its_workflow(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import trailblazer.training.sdd as sdd

    calls: list[dict[str, object]] = []

    def workflow(**kwargs: object) -> dict[str, object]:
        calls.append(kwargs)
        return {"all": {}, "bending": {}}

    monkeypatch.setattr(sdd, "run_sdd_evaluation", workflow)
    monkeypatch.chdir(tmp_path)
    argv = ["eval", "--model", "sdd", "--sdd", "d/", "-o", "r.json", "--threads", "1"]
    assert main(argv) == 0
    assert main([*argv, "--labels", "Biker,Cart"]) == 0
    want = {
        "model": "sdd",
        "root": Path("d/"),
        "output": Path("r.json"),
        "labels": None,
        "threads": 1,
        "overwrite": False,
    }
    assert calls == [want, {**want, "labels": ("Biker", "Cart")}]


def test_bad_dataset_leaves_no_run_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trailblazer.cli.main import main

    bad = tmp_path / "not_a_dataset"
    bad.mkdir()
    assert main(["train", "--data", str(bad), "-o", str(tmp_path / "m.pt")]) == 2
    assert str(bad) in capsys.readouterr().err
    assert not (tmp_path / "m.pt").exists() and not (tmp_path / "m.pt.train").exists()


#: Out-of-range values of the training options, and what the message must name.
_BAD_OPTIONS = [
    ("--crop", "1", "at least 3 cells"),
    ("--crop", "2", "at least 3 cells"),
    ("--crop", "-1", "--crop"),
    ("--crop", "25", "use --crop 24 or less"),  # the worlds are 24 x 24 cells
    ("--batch-size", "0", "--batch-size"),
    ("--epochs", "0", "--epochs"),
    ("--lr", "nan", "--lr"),
    ("--lr", "inf", "--lr"),
    ("--lr", "-0.1", "--lr"),
    ("--path-cost-weight", "nan", "--path-cost-weight"),
    ("--path-cost-weight", "inf", "--path-cost-weight"),
    ("--path-cost-weight", "-1", "--path-cost-weight"),
    ("--path-cost-margin", "nan", "--path-cost-margin"),
    ("--path-cost-margin", "1", "--path-cost-margin"),
    ("--time-budget", "-5", "--time-budget"),
    ("--time-budget", "nan", "--time-budget"),
    ("--threads", "-2", "--threads"),
    ("--threads", "100000", "--threads"),  # torch's thread pool crashes the process
    ("--seed", "-1", "--seed"),
    ("--limit", "-3", "--limit"),
    ("--val-fraction", "nan", "val_fraction"),
    ("--max-cost", "nan", "--max-cost"),
    ("--max-slope", "nan", "--max-slope"),
    ("--max-slope", "-5", "--max-slope"),  # was taken as -1, the vehicle's limit
    # the weights grow past float32 (--lr 1e6 did, in some runs): the planner said
    # "cost_maps contains NaN", no cause
    ("--lr", "1e+30", "the training diverged in epoch 1"),
    # its one world is held out for validation: the epoch trained nothing and ended with
    # exit 0 and the random network as the model
    ("--limit", "1", "no instance to train on (1 held out for validation)"),
]


@pytest.mark.parametrize(("option", "value", "named"), _BAD_OPTIONS)
def test_train_refuses_out_of_range_options(
    option: str,
    value: str,
    named: str,
    sim_dirs: tuple[Path, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    train, _ = sim_dirs
    model = tmp_path / "m.pt"
    args = _small_training(train, model, "--epochs", "1")
    if option == "--crop":
        args[args.index("--crop") + 1] = value
    else:
        args += [option, value]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert named in err and value in err and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []  # no model, no run folder


def test_train_smallest_crop_learns_something(sim_dirs: tuple[Path, Path], tmp_path: Path) -> None:
    from trailblazer.training.dataset import MIN_CROP

    train, _ = sim_dirs
    model = tmp_path / "m.pt"
    args = _small_training(train, model, "--epochs", "1")
    args[args.index("--crop") + 1] = str(MIN_CROP)
    assert main(args) == 0
    log = (tmp_path / "m.pt.train" / "log.csv").read_text().splitlines()
    train_loss = float(log[1].split(",")[1])
    assert train_loss > 0  # a 1-cell crop reported 0 here


def test_failed_first_epoch_leaves_no_run_folder(
    two_epochs: _Run, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from trailblazer.training.trainer import Trainer

    args, folder = two_epochs.args, two_epochs.folder

    def crash(self: Trainer, *args: object, **kwargs: object) -> float:
        raise ZeroDivisionError("a bug in epoch 1")

    monkeypatch.setattr(Trainer, "train_epoch", crash)
    assert main(args) == 1  # a bug: exit 1
    assert "ZeroDivisionError" in capsys.readouterr().err
    assert list(folder.iterdir()) == []

    def interrupted(self: Trainer, *args: object, **kwargs: object) -> float:
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "train_epoch", interrupted)
    assert main(args) == 130
    assert list(folder.iterdir()) == []
    # --resume has nothing to continue, and says what to do instead
    monkeypatch.undo()
    assert main([*args, "--resume"]) == 2
    assert "without --resume" in capsys.readouterr().err
    assert list(folder.iterdir()) == []


def test_train_refuses_a_folder_as_its_model_file(
    sim_dirs: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    train, _ = sim_dirs
    folder = tmp_path / "out"
    folder.mkdir()
    assert main(_small_training(train, folder, "--epochs", "1", "--overwrite")) == 2
    assert "is a folder, not a file to write" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [folder] and not any(folder.iterdir())


def test_interrupt_after_a_checkpoint_keeps_the_run(
    two_epochs: _Run, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from trailblazer.training.trainer import Trainer

    args, model = two_epochs.args, two_epochs.model
    real_epoch = Trainer.train_epoch

    def second_interrupted(self: Trainer, *a: object, **kw: object) -> float:
        if self.epoch == 1:
            raise KeyboardInterrupt
        return float(real_epoch(self, *a, **kw))  # type: ignore[arg-type]

    monkeypatch.setattr(Trainer, "train_epoch", second_interrupted)
    assert main(args) == 130
    err = capsys.readouterr().err
    assert "epoch 1 of 2" in err and "--resume" in err, err
    work = two_epochs.folder / "m.pt.train"
    assert (work / "checkpoint.pt").is_file() and not model.exists()
    monkeypatch.undo()
    assert main([*args, "--resume"]) == 0
    assert torch.load(model, weights_only=True)["metadata"]["epochs"] == 2
    # the run is done: a resume asking for fewer epochs than it has is refused
    assert main([*args[:-2], "--epochs", "1", "--resume", "--overwrite"]) == 2
    assert "already done 2 epochs" in capsys.readouterr().err
