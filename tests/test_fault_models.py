"""Fault suite: hostile and damaged model files on every load path.

Costmap model files (``models.files`` and ``trailblazer costmap -m FILE`` through the
real CLI entry point), training checkpoints, segmenter folders and segmentation
checkpoints, each fed pickles whose ``__reduce__`` would create a marker file,
truncated and zero-length files, zips that are no torch files, bit flips, tensors of
the wrong shape or dtype, NaN weights, another architecture's weights and fields of
the wrong type. Every case must end in a :class:`~trailblazer.errors.TrailblazerError`
(exit status 2 through the CLI, one line, no traceback), never another exception, and
the marker must never appear: code in a pickle never runs.
"""

from __future__ import annotations

import builtins
import io
import json
import os
import pickle
import random
import shutil
import zipfile
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from trailblazer.errors import ModelFileError, TrailblazerError

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from trailblazer.cli.main import main  # noqa: E402
from trailblazer.features.normalize import FeatureNormalization  # noqa: E402
from trailblazer.grid import GridSpec  # noqa: E402
from trailblazer.io.geotiff import write_raster  # noqa: E402
from trailblazer.models import files as mf  # noqa: E402
from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig  # noqa: E402
from trailblazer.models.predict import predict_costmap  # noqa: E402
from trailblazer.raster import Raster  # noqa: E402
from trailblazer.segmentation import files as sf  # noqa: E402
from trailblazer.segmentation.model import make_segmenter  # noqa: E402

pytestmark = pytest.mark.fault

#: Cases run, refusals, code executed (the marker appeared), tracebacks (CLI stderr).
TALLY: Counter[str] = Counter()
MARKER_NAME = "PWNED-by-a-pickle"
FLIPS = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


# --------------------------------------------------------------------------- hostile bytes
class _System:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (os.system, (f"touch '{self.marker}'",))


class _Exec(_System):
    def __reduce__(self) -> tuple[Any, ...]:
        return (builtins.exec, (f"open({str(self.marker)!r}, 'w').close()",))


class _Touch(_System):
    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.marker,))


def _zip(entries: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _torch_bytes(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def hostile(marker: Path, fmt: str) -> dict[str, bytes]:
    """Pickles that would create ``marker`` if loading ran their code."""
    out: dict[str, bytes] = {}
    for cls in (_System, _Exec, _Touch):
        evil = cls(marker)
        for proto in (0, 2, pickle.HIGHEST_PROTOCOL):
            out[f"{cls.__name__}-pickle{proto}"] = pickle.dumps({"format": fmt, "x": evil}, proto)
        out[f"{cls.__name__}-torch"] = _torch_bytes({"format": fmt, "state_dict": evil})
        out[f"{cls.__name__}-zip"] = _zip(
            {"archive/data.pkl": pickle.dumps(evil, 2), "archive/version": b"3\n"}
        )
    out["path-object"] = _torch_bytes({"format": fmt, "x": Path("x")})
    return out


def damaged(good: bytes) -> dict[str, bytes]:
    """Zero-length, truncated, foreign and random versions of a good file."""
    n = len(good)
    out = {
        "empty": b"",
        "zeros": bytes(1000),
        "random": random.Random(0).randbytes(4096),
        "text": b"root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/bin/false\n",
        "zip-not-torch": _zip({"hello.txt": b"hi"}),
        "zip-bad-pickle": _zip({"archive/data.pkl": b"\x80\x02garbage", "archive/version": b"3"}),
    }
    for k in sorted({1, 4, 30, 64, n // 3, n // 2, n - 23, n - 1}):
        out[f"truncated-{k}"] = good[:k]
    return out


#: Bit flips: where (the first or last 4 KiB, where torch keeps its pickle and the zip
#: directory and safetensors its header, or anywhere), which byte there, which bit.
FLIP = st.tuples(st.sampled_from(["head", "tail", "any"]), st.integers(0, 2**32), st.integers(0, 7))


def flipped(data: bytes, flips: list[tuple[str, int, int]]) -> bytes:
    out = bytearray(data)
    n = len(out)
    for region, offset, bit in flips:
        span = min(n, 4096) if region != "any" else n
        i = offset % span if region != "tail" else n - 1 - offset % span
        out[i] ^= 1 << bit
    return bytes(out)


def marker_of(tmp: Path) -> Path:
    return tmp / MARKER_NAME


def expect_refusal(load: Callable[[], Any], marker: Path, name: str = "") -> TrailblazerError:
    """Run ``load``; it must raise a TrailblazerError (any other exception fails the test)."""
    TALLY["cases"] += 1
    try:
        load()
    except TrailblazerError as exc:
        TALLY["refused"] += 1
        assert "\n" not in str(exc), (name, str(exc))
        return exc
    finally:
        if marker.exists():
            TALLY["code executed"] += 1
            pytest.fail(f"{name}: code in a pickle ran (created {marker})")
    pytest.fail(f"{name}: accepted")


def refusals(
    cases: dict[str, bytes], folder: Path, load: Callable[[Path], Any], marker: Path
) -> Iterator[tuple[str, Path, TrailblazerError]]:
    """Write each case to ``folder/NAME.pt``; ``load`` must refuse it: ``(name, path, error)``."""
    for name, blob in cases.items():
        path = folder / f"{name}.pt"
        path.write_bytes(blob)
        yield name, path, expect_refusal(lambda p=path: load(p), marker, name)


def load_flipped(
    good: Path, flips: list[tuple[str, int, int]], path: Path, load: Callable[[Path], Any]
) -> Any:
    """``load`` a copy of ``good`` with ``flips`` written to ``path``; None if refused (counted)."""
    path.write_bytes(flipped(good.read_bytes(), flips))
    TALLY["cases"] += 1
    try:
        return load(path)
    except TrailblazerError:
        TALLY["refused"] += 1
        return None


def expect_cli_refusal(argv: list[str], capfd: pytest.CaptureFixture[str], name: str) -> str:
    """``trailblazer ARGV`` must exit 2 with one ``trailblazer: error:`` line, no traceback."""
    TALLY["cli cases"] += 1
    rc = main(argv)
    err = capfd.readouterr().err
    if "Traceback" in err:
        TALLY["tracebacks"] += 1
    assert rc == 2, (name, rc, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("trailblazer: error: "), (name, err)
    return lines[0]


# --------------------------------------------------------------------------- fixtures
def _stack(rows: int = 12, cols: int = 14) -> Raster:
    g = GridSpec.from_bounds(
        (600000, 5540000, 600000 + 30 * cols, 5540000 + 30 * rows), 30, "EPSG:32632", align=False
    )
    bands = ("semantic", "height", "slope", "intensity")
    rng = np.random.default_rng(0)
    layers = [
        rng.choice([1, 3], size=(rows, cols)).astype(np.float32),
        np.full((rows, cols), 400, np.float32),
        rng.uniform(0, 10, (rows, cols)).astype(np.float32),
        np.full((rows, cols), 0.4, np.float32),
    ]
    return Raster(np.stack(layers), g, bands, float("nan"))


def _model_doc(**fields: Any) -> dict[str, Any]:
    torch.manual_seed(0)
    cfg = CostmapNetConfig()
    doc = {
        "format": mf.MODEL_FORMAT,
        "version": 1,
        "state_dict": CostmapNet(cfg).state_dict(),
        "config": cfg.to_dict(),
        "normalization": FeatureNormalization().to_dict(),
        "lethal_semantic": [2, 4, 5],
        "max_slope_deg": 25.0,
        "metadata": {"seed": 0},
    }
    doc.update(fields)
    return doc


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Good files of every kind, and the feature stack the CLI reads."""
    from trailblazer.segmentation.train import TrainConfig as SegTrainConfig
    from trailblazer.segmentation.train import _checkpoint_state
    from trailblazer.training.trainer import TrainConfig, Trainer

    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("fault-base")
    doc = _model_doc()
    model = mf.save_model_file(
        d / "model.pt",
        doc["state_dict"],
        config=doc["config"],
        normalization=doc["normalization"],
        lethal_semantic=doc["lethal_semantic"],
        max_slope_deg=25.0,
    )
    features = d / "features.tif"
    write_raster(_stack(), features)
    trainer = Trainer(TrainConfig(epochs=2, batch_size=2))
    ckpt = mf.save_checkpoint(trainer.checkpoint(), d / "checkpoint.pt")
    seg = make_segmenter("mit-tiny", ("red", "green", "blue"), decoder_hidden_size=16)
    seg_dir = sf.save_segmenter(seg, d / "segmenter")
    opt = torch.optim.AdamW(seg.model.parameters())
    seg_ckpt = sf.save_checkpoint(
        _checkpoint_state(seg, opt, 1, [], SegTrainConfig()), d / "seg-checkpoint.pt"
    )
    photo = d / "photo.tif"
    img = Raster(
        np.random.default_rng(1).uniform(0, 255, (3, 32, 32)).astype(np.float32),
        GridSpec.from_bounds((650000, 6860000, 650032, 6860032), 1.0, "EPSG:2154"),
        ("red", "green", "blue"),
    )
    write_raster(img, photo)
    return {
        "dir": d,
        "model": model,
        "features": features,
        "checkpoint": ckpt,
        "segmenter": seg_dir,
        "seg_checkpoint": seg_ckpt,
        "photo": photo,
    }


def _costmap_argv(base: dict[str, Path], model: Path | str, out: Path) -> list[str]:
    return ["costmap", "-f", str(base["features"]), "-o", str(out), "-m", str(model)]


def test_good_files_load(base: dict[str, Path], tmp_path: Path) -> None:
    """The controls: every good file loads and the CLI succeeds with the good model."""
    from trailblazer.training.trainer import Trainer

    mf.load_costmap_model(base["model"])
    Trainer.from_checkpoint(mf.load_checkpoint(base["checkpoint"]))
    sf.load_segmenter(base["segmenter"])
    sf.segmenter_from_checkpoint(sf.load_checkpoint(base["seg_checkpoint"]))
    assert main(_costmap_argv(base, base["model"], tmp_path / "c.tif")) == 0
    assert (tmp_path / "c.tif").is_file()
    argv = ["segment", "predict", "--model", str(base["segmenter"]), "--image", str(base["photo"])]
    assert main([*argv, "-o", str(tmp_path / "s.tif")]) == 0


# --------------------------------------------------------------------------- costmap model files
def _net_state(attention: bool = True) -> dict[str, Any]:
    """State dict of a CostmapNet with the spatial attention on or off."""
    return CostmapNet(CostmapNetConfig(attention=attention)).state_dict()


def _bad_state(change: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    state = _model_doc()["state_dict"]
    change(state)
    return state


def _set(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda s: s.__setitem__(key, value)


def _nan(s: dict[str, Any]) -> None:
    s["conv2.weight"][3, 1, 0, 0] = float("nan")


def _huge(s: dict[str, Any]) -> None:  # finite, but the network's sums overflow
    s["conv1.weight"][:] = 3e38
    s["conv1.weight"][::2] = -3e38


BAD_STATES: dict[str, Callable[[dict[str, Any]], None]] = {
    "shape": _set("conv1.weight", torch.zeros(64, 5, 5, 5)),
    "int64": _set("conv6.bias", torch.zeros(1, dtype=torch.int64)),
    "bool": _set("conv5.bias", torch.zeros(16, dtype=torch.bool)),
    "complex": _set("conv5.bias", torch.zeros(16, dtype=torch.complex64)),
    "not-a-tensor": _set("conv4.bias", 3),
    "sparse": _set("conv4.bias", torch.zeros(32).to_sparse()),
    "nan": _nan,
    "inf": lambda s: s["conv3.bias"].__setitem__(0, float("inf")),
    "extra-key": _set("ll.weight", torch.zeros(1, 1120)),
    "missing-key": lambda s: s.pop("attention.conv.weight"),
    "other-architecture": lambda s: (s.clear(), s.update(_net_state(attention=False))),
    "released-msfcn": lambda s: (
        s.pop("attention.conv.weight"),
        s.pop("attention.conv.bias"),
        s.update({"ll.weight": torch.zeros(1, 1120), "ll.bias": torch.zeros(1)}),
    ),
}


BAD_FIELDS: dict[str, dict[str, Any]] = {
    "lethal-str": {"lethal_semantic": ["x"]},
    "lethal-range": {"lethal_semantic": [2, 40]},
    "lethal-bool": {"lethal_semantic": [True]},
    "lethal-text": {"lethal_semantic": "2,4,5"},
    "config-str": {"config": "CostmapNet"},
    "config-list": {"config": [4, 0.01]},
    "config-kind": {"config": {"kind": "UNet"}},
    "config-channels-str": {"config": {"in_channels": "4"}},
    "config-channels-huge": {"config": {"in_channels": 10**9}},
    "config-kernel-even": {"config": {"attention_kernel": 6}},
    "config-kernel-huge": {"config": {"attention_kernel": 100001}},
    "config-output": {"config": {"output": "relu"}},
    "config-costs": {"config": {"min_cost": 2.0, "max_cost": 1.0}},
    "config-attention-str": {"config": {"attention": "yes"}},
    "config-unknown": {"config": {"layers": 3}},
    "norm-str": {"normalization": "fixed"},
    "norm-value-str": {"normalization": {"slope_scale_deg": "x"}},
    "norm-zero": {"normalization": {"relief_scale_m": 0.0}},
    "norm-nan": {"normalization": {"semantic_scale": float("nan")}},
    "norm-unknown": {"normalization": {"scale": 2.0}},
    "slope-str": {"max_slope_deg": "25"},
    "slope-range": {"max_slope_deg": 400.0},
    "slope-nan": {"max_slope_deg": float("nan")},
    "metadata-list": {"metadata": ["x"]},
    "bands-text": {"bands": "semantic,height,slope,intensity"},
    "bands-unknown": {"bands": ["semantic", "height", "slope", "elevation"]},
    "bands-count": {"bands": ["red", "green", "blue"]},
    "bands-twice": {"bands": ["red", "red", "green", "blue"]},
    "bands-empty": {"bands": []},
    "bands-ints": {"bands": [0, 1, 2, 3]},
    "bands-none": {"bands": None},
    "bands-path": {"bands": ["../../etc/passwd", "height", "slope", "intensity"]},
    "cell-str": {"cell_size_m": "2"},
    "cell-zero": {"cell_size_m": 0.0},
    "cell-negative": {"cell_size_m": -0.5},
    "cell-nan": {"cell_size_m": float("nan")},
    "cell-inf": {"cell_size_m": float("inf")},
    "cell-bool": {"cell_size_m": True},
    "cell-list": {"cell_size_m": [2.0]},
    "version-str": {"version": "1"},
    "version-new": {"version": mf.MODEL_VERSION + 1},
    "unknown-field": {"code": "print(1)"},
    "format": {"format": "trailblazer-costmap-model-v9"},
    "no-config": {"config": None},
}


def _model_cases(marker: Path) -> dict[str, bytes]:
    good = _torch_bytes(_model_doc())
    cases = {**hostile(marker, mf.MODEL_FORMAT), **damaged(good)}
    for name, change in BAD_STATES.items():
        cases[f"state-{name}"] = _torch_bytes(_model_doc(state_dict=_bad_state(change)))
    for name, fields in BAD_FIELDS.items():
        doc = _model_doc(**fields)
        if fields.get("config", 0) is None:
            del doc["config"]
        cases[f"field-{name}"] = _torch_bytes(doc)
    cases["not-a-dict"] = _torch_bytes(torch.zeros(3))
    cases["no-format"] = _torch_bytes({"state_dict": {}})
    cases["checkpoint"] = _torch_bytes({"format": mf.CHECKPOINT_FORMAT})
    cases["released"] = _torch_bytes({"model_state_dict": {}})
    return cases


def test_model_files(base: dict[str, Path], tmp_path: Path, capfd: pytest.CaptureFixture[str]):
    """Every hostile or damaged model file: refused by the loader and by the CLI."""
    marker = marker_of(tmp_path)
    out = tmp_path / "costmap.tif"
    for name, path, exc in refusals(_model_cases(marker), tmp_path, mf.load_costmap_model, marker):
        assert isinstance(exc, ModelFileError) and str(exc).startswith(f"{path}: "), (name, exc)
        line = expect_cli_refusal(_costmap_argv(base, path, out), capfd, name)
        assert str(path) in line, (name, line)
        assert not out.exists() and not marker.exists()


def test_model_reading_bands_the_stack_lacks(
    base: dict[str, Path], tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A good model file whose bands the stack has not: refused, naming them and the fix."""
    torch.manual_seed(0)
    cfg = CostmapNetConfig(in_channels=4)
    bands = ["red", "green", "blue", "nir"]
    path = mf.save_model_file(
        tmp_path / "rgbn.pt",
        CostmapNet(cfg).state_dict(),
        config=cfg.to_dict(),
        normalization=FeatureNormalization().to_dict(),
        lethal_semantic=[2, 4, 5],
        bands=bands,
        cell_size_m=0.6,
    )
    out = tmp_path / "c.tif"
    line = expect_cli_refusal(_costmap_argv(base, path, out), capfd, "rgbn")
    assert f"{base['features']}: the model {path} reads the bands red, green, blue, nir" in line
    assert "lacks red, green, blue, nir" in line and "--image PHOTO" in line
    assert "RGB + NIR" in line and not out.exists()


def test_model_file_refusal_is_one_plain_sentence(tmp_path: Path) -> None:
    marker = marker_of(tmp_path)
    cases = hostile(marker, mf.MODEL_FORMAT)
    for name, _, exc in refusals(cases, tmp_path, mf.load_model_file, marker):
        text = str(exc)
        assert "weights_only" not in text and "add_safe_globals" not in text, text
        if name.endswith(("-torch", "-zip", "pickle2", "pickle0", "path-object")):
            assert "holds Python objects beyond tensors and plain data" in text, (name, text)


def test_model_finite_weights_with_overflowing_output(
    base: dict[str, Path], tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Finite weights so large the costs overflow: the load passes, the prediction refuses."""
    path = tmp_path / "huge.pt"
    torch.save(_model_doc(state_dict=_bad_state(_huge)), path)
    mf.load_model_file(path)
    marker = marker_of(tmp_path)
    expect_refusal(lambda: predict_costmap(_stack(), model=path), marker, "huge")
    line = expect_cli_refusal(_costmap_argv(base, path, tmp_path / "c.tif"), capfd, "huge")
    assert "not a finite positive number" in line


def test_model_paths_that_are_no_model_files(
    base: dict[str, Path], tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    paths = [tmp_path, tmp_path / "missing.pt", Path("/dev/null"), "no-such-shipped-name"]
    if Path("/etc/passwd").is_file():
        paths.append(Path("/etc/passwd"))
    for p in paths:
        expect_refusal(lambda p=p: mf.load_costmap_model(p), marker_of(tmp_path), str(p))
        expect_cli_refusal(_costmap_argv(base, p, tmp_path / "c.tif"), capfd, str(p))


@FLIPS
@given(st.lists(FLIP, min_size=1, max_size=4))
def test_model_file_bit_flips(base: dict[str, Path], flips: list[tuple[str, int, int]]) -> None:
    """A model file with 1-4 flipped bits loads and predicts finite costs, or is refused."""
    path = base["dir"] / "flipped.pt"
    raster = load_flipped(base["model"], flips, path, lambda p: predict_costmap(_stack(), model=p))
    if raster is not None:
        cost = raster.band("cost")
        assert np.all(cost[np.isfinite(cost)] > 0)


# --------------------------------------------------------------------------- training checkpoints
def _checkpoint(base: dict[str, Path]) -> dict[str, Any]:
    return torch.load(base["checkpoint"], weights_only=True)


def _ck_cases(base: dict[str, Path], marker: Path) -> dict[str, bytes]:
    good = base["checkpoint"].read_bytes()
    cases = {**hostile(marker, mf.CHECKPOINT_FORMAT), **damaged(good)}
    ck = _checkpoint(base)
    n_params = len(ck["optimizer"]["param_groups"][0]["params"])

    def variant(**fields: Any) -> bytes:
        doc = {**_checkpoint(base), **fields}
        return _torch_bytes({k: v for k, v in doc.items() if v is not _DROP})

    other = _net_state(attention=False)
    nan_state = _checkpoint(base)["model"]
    nan_state["conv1.bias"][0] = float("nan")
    cases.update(
        {
            "epoch-str": variant(epoch="3"),
            "epoch-negative": variant(epoch=-1),
            "model-other-architecture": variant(model=other),
            "model-nan": variant(model=nan_state),
            "model-not-dict": variant(model=[1, 2]),
            "best-state-wrong": variant(best_state={"conv1.weight": torch.zeros(1)}),
            "optimizer-params": variant(
                optimizer={"state": {}, "param_groups": [{"params": list(range(n_params - 1))}]}
            ),
            "optimizer-shape": variant(
                optimizer={
                    "state": {0: {"step": torch.tensor(1.0), "exp_avg": torch.zeros(3)}},
                    "param_groups": ck["optimizer"]["param_groups"],
                }
            ),
            "optimizer-str": variant(optimizer="adam"),
            "rng-wrong": variant(torch_rng=torch.zeros(3, dtype=torch.uint8)),
            "net-config-str": variant(net_config="CostmapNet"),
            "net-config-channels": variant(net_config={"in_channels": "4"}),
            "config-net-differs": variant(
                config={**ck["config"], "net": {**ck["config"]["net"], "attention": False}}
            ),
            "config-list": variant(config=[1]),
            "config-tensor-value": variant(config={**ck["config"], "lr": torch.ones(1)}),
            "history-str": variant(history="[]"),
            "best-val-str": variant(best_val="inf"),
            "missing-field": variant(torch_rng=_DROP),
            "format": variant(format="trailblazer-costmap-model"),
            "version-new": variant(version=5),
        }
    )
    return cases


_DROP = object()


def test_training_checkpoints(base: dict[str, Path], tmp_path: Path) -> None:
    """Every hostile or damaged checkpoint: refused by load_checkpoint (resume's loader)."""
    marker = marker_of(tmp_path)
    for name, path, exc in refusals(_ck_cases(base, marker), tmp_path, mf.load_checkpoint, marker):
        assert isinstance(exc, ModelFileError) and str(exc).startswith(f"{path}: "), (name, exc)


def test_init_weights_of_another_architecture(tmp_path: Path) -> None:
    """``--init`` reads with load_model_file: another network's weights are a ModelFileError."""
    path = tmp_path / "init.pt"
    torch.save(_model_doc(state_dict=_net_state(attention=False)), path)
    exc = expect_refusal(lambda: mf.load_model_file(path), marker_of(tmp_path), "init")
    assert "missing attention.conv.weight" in str(exc)


@settings(FLIPS, max_examples=100)
@given(st.lists(FLIP, min_size=1, max_size=4))
def test_checkpoint_bit_flips(base: dict[str, Path], flips: list[tuple[str, int, int]]) -> None:
    """A checkpoint with flipped bits restores a trainer, or is refused (TrailblazerError)."""
    from trailblazer.training.trainer import Trainer

    path = base["dir"] / "flipped-ck.pt"
    load_flipped(
        base["checkpoint"], flips, path, lambda p: Trainer.from_checkpoint(mf.load_checkpoint(p))
    )


# --------------------------------------------------------------------------- segmenter folders
def _seg_copy(base: dict[str, Path], dst: Path) -> Path:
    return Path(shutil.copytree(base["segmenter"], dst))


def _weights(d: Path, change: Callable[[dict[str, Any]], dict[str, Any]]) -> None:
    from safetensors.torch import load_file, save_file

    state = load_file(str(d / "model.safetensors"))
    save_file(change(state), str(d / "model.safetensors"), metadata={"format": "pt"})


def _json_edit(d: Path, name: str, change: dict[str, Any]) -> None:
    doc = json.loads((d / name).read_text())
    (d / name).write_text(json.dumps({**doc, **change}))


def _seg_nan(s: dict[str, Any]) -> dict[str, Any]:
    k = sorted(s)[7]
    s[k].view(-1)[0] = float("nan")
    return s


def _seg_other(s: dict[str, Any]) -> dict[str, Any]:
    seg = make_segmenter("mit-tiny", ("red", "green", "blue", "nir"), decoder_hidden_size=16)
    return {k: v.contiguous() for k, v in seg.model.state_dict().items()}


SEG_WEIGHTS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
    "none": lambda s: {},
    "some": lambda s: dict(list(s.items())[: len(s) // 3]),
    "extra": lambda s: {**s, "decode_head.x.weight": torch.zeros(4)},
    "nan": _seg_nan,
    "shape": lambda s: {**s, sorted(s)[3]: torch.zeros(2, 2)},
    "int": lambda s: {**s, sorted(s)[3]: s[sorted(s)[3]].to(torch.int16)},
    "other-architecture": _seg_other,
}
SEG_META: dict[str, dict[str, Any]] = {
    "bands-unknown": {"bands": ["red", "green", "ultraviolet"]},
    "bands-str": {"bands": "rgb"},
    "mean-str": {"mean": ["a", "b", "c"]},
    "std-zero": {"std": [1.0, 0.0, 1.0]},
    "std-short": {"std": [1.0]},
    "preset-int": {"preset": 3},
    "table": {"superclass_table": "flair19-superclass7-v3"},
    "labels": {"num_labels": 19},
    "version": {"format_version": "1"},
    "info-list": {"info": [1]},
    "kind": {"kind": "trailblazer-costmap"},
    "unknown": {"script": "rm -rf /"},
}
SEG_CONFIG: dict[str, dict[str, Any]] = {
    "depths-huge": {"depths": [10**5] * 4},
    "stages": {"num_encoder_blocks": 1000},
    "depths-str": {"depths": "deep"},
    "channels": {"num_channels": 5},
    "labels": {"num_labels": 2},
    "hidden-huge": {"hidden_sizes": [10**7] * 4},
    "type": {"model_type": "bert"},
}


def _seg_cases(base: dict[str, Path], tmp: Path, marker: Path) -> dict[str, Path]:
    """Damaged segmenter folders, by name."""
    cases: dict[str, Path] = {}
    good = (base["segmenter"] / "model.safetensors").read_bytes()
    blobs = {**damaged(good), **hostile(marker, "safetensors")}
    for name, blob in blobs.items():
        d = cases[f"weights-{name}"] = _seg_copy(base, tmp / f"w-{name}")
        (d / "model.safetensors").write_bytes(blob)
    for name, change in SEG_WEIGHTS.items():
        _weights(d := _seg_copy(base, tmp / f"s-{name}"), change)
        cases[f"state-{name}"] = d
    for name, fields in SEG_META.items():
        _json_edit(d := _seg_copy(base, tmp / f"m-{name}"), "trailblazer.json", fields)
        cases[f"meta-{name}"] = d
    for name, fields in SEG_CONFIG.items():
        _json_edit(d := _seg_copy(base, tmp / f"c-{name}"), "config.json", fields)
        cases[f"config-{name}"] = d
    for fname in ("trailblazer.json", "config.json"):
        for name, blob in {"empty": b"", "truncated": b'{"kind": "trail', "list": b"[1]"}.items():
            (d := _seg_copy(base, tmp / f"j-{fname}-{name}")).joinpath(fname).write_bytes(blob)
            cases[f"{fname}-{name}"] = d
    # A folder whose weights are a pickle (as transformers' pytorch_model.bin): never read.
    d = cases["pytorch-bin"] = _seg_copy(base, tmp / "bin")
    (d / "model.safetensors").unlink()
    (d / "pytorch_model.bin").write_bytes(hostile(marker, "x")["_System-torch"])
    return cases


def test_segmenter_folders(
    base: dict[str, Path], tmp_path: Path, capfd: pytest.CaptureFixture[str]
):
    """Every damaged segmenter folder: refused by load_segmenter and by the CLI."""
    import time

    marker = marker_of(tmp_path)
    out = tmp_path / "semantic.tif"
    for name, d in _seg_cases(base, tmp_path, marker).items():
        t0 = time.perf_counter()
        exc = expect_refusal(lambda d=d: sf.load_segmenter(d), marker, name)
        assert isinstance(exc, ModelFileError) and str(d) in str(exc), (name, exc)
        assert time.perf_counter() - t0 < 10, name  # nothing huge was built
        argv = ["segment", "predict", "--model", str(d), "--image", str(base["photo"])]
        expect_cli_refusal([*argv, "-o", str(out)], capfd, name)
        assert not out.exists()


@settings(FLIPS, max_examples=40)
@given(st.lists(FLIP, min_size=1, max_size=3))
def test_segmenter_bit_flips(base: dict[str, Path], flips: list[tuple[str, int, int]]) -> None:
    """A safetensors file with flipped bits loads (finite weights) or is refused."""
    d = base["dir"] / "flipped-seg"
    if not d.exists():
        _seg_copy(base, d)
    weights = "model.safetensors"
    seg = load_flipped(
        base["segmenter"] / weights, flips, d / weights, lambda _: sf.load_segmenter(d)
    )
    if seg is not None:
        assert all(bool(torch.isfinite(v).all()) for v in seg.model.state_dict().values())


# ------------------------------------------------------------------- segmentation checkpoints
def _seg_ck_cases(base: dict[str, Path], marker: Path) -> dict[str, bytes]:
    good = base["seg_checkpoint"].read_bytes()
    cases = {**hostile(marker, sf.CHECKPOINT_FORMAT), **damaged(good)}

    def variant(**fields: Any) -> bytes:
        return _torch_bytes({**torch.load(base["seg_checkpoint"], weights_only=True), **fields})

    state = torch.load(base["seg_checkpoint"], weights_only=True)
    meta = json.loads(state["meta"])
    cfg = json.loads(state["model_config"])
    nan_state = dict(state["model_state"])
    k = sorted(nan_state)[2]
    nan_state[k] = torch.full_like(nan_state[k], float("nan"))
    cases.update(
        {
            "epoch-str": variant(epoch="1"),
            "meta-not-json": variant(meta="{bands"),
            "meta-bands": variant(meta=json.dumps({**meta, "bands": ["x", "y", "z"]})),
            "meta-std": variant(meta=json.dumps({**meta, "std": [0, 0, 0]})),
            "config-huge": variant(model_config=json.dumps({**cfg, "depths": [10**5] * 4})),
            "config-channels": variant(model_config=json.dumps({**cfg, "num_channels": 7})),
            "history-dict": variant(history=json.dumps({"a": 1})),
            "history-bytes": variant(history=b"[]"),
            "model-nan": variant(model_state=nan_state),
            "model-list": variant(model_state=[1]),
            "optimizer": variant(optimizer_state=None),
        }
    )
    return cases


def test_segmentation_checkpoints(base: dict[str, Path], tmp_path: Path) -> None:
    marker = marker_of(tmp_path)
    cases = _seg_ck_cases(base, marker)
    for name, path, exc in refusals(cases, tmp_path, sf.load_checkpoint, marker):
        assert isinstance(exc, ModelFileError) and str(exc).startswith(f"{path}: "), (name, exc)
    # Weights of another architecture: refused when the segmenter is rebuilt.
    state = torch.load(base["seg_checkpoint"], weights_only=True)
    other = make_segmenter("mit-tiny", ("red", "green", "blue"), decoder_hidden_size=32)
    path = tmp_path / "other.pt"
    torch.save({**state, "model_state": other.model.state_dict()}, path)
    loaded = sf.load_checkpoint(path)
    exc = expect_refusal(lambda: sf.segmenter_from_checkpoint(loaded, source=path), marker, "other")
    assert str(exc).startswith(f"{path}: ") and "do not fit" in str(exc)


@settings(FLIPS, max_examples=30)
@given(st.lists(FLIP, min_size=1, max_size=3))
def test_segmentation_checkpoint_bit_flips(
    base: dict[str, Path], flips: list[tuple[str, int, int]]
) -> None:
    def rebuild(p: Path) -> Any:
        return sf.segmenter_from_checkpoint(sf.load_checkpoint(p), source=p)

    load_flipped(base["seg_checkpoint"], flips, base["dir"] / "flipped-seg-ck.pt", rebuild)


def test_every_loader_is_weights_only() -> None:
    """No module of the package unpickles except through ``torch.load(weights_only=True)``."""
    import ast

    import trailblazer

    offenders = []
    for py in sorted(Path(trailblazer.__file__).parent.rglob("*.py")):
        for node in ast.walk(ast.parse(py.read_text(), str(py))):
            if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
                continue
            owner = node.func.value.id if isinstance(node.func.value, ast.Name) else ""
            call = f"{owner}.{node.func.attr}"
            if call == "torch.load":
                kw = {k.arg: k.value for k in node.keywords}
                ok = isinstance(kw.get("weights_only"), ast.Constant) and (
                    kw["weights_only"].value is True
                )
            else:
                ok = call not in ("pickle.load", "pickle.loads", "pickle.Unpickler")
            if not ok:
                offenders.append(f"{py.name}:{node.lineno} {call}")
    assert offenders == []


def test_no_code_ran_and_no_traceback(tmp_path: Path) -> None:
    """The tally of this module (per worker): no pickle's code ran, no CLI traceback."""
    assert TALLY["code executed"] == 0 and TALLY["tracebacks"] == 0, TALLY
    if os.environ.get("TRAILBLAZER_FAULT_TALLY"):
        print(f"\nfault tally: {dict(TALLY)}")
