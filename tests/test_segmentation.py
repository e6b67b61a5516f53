"""SegFormer segmentation: superclass table, FLAIR reader, training, I/O, tiled inference, CLI."""

from __future__ import annotations

import json
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from hypothesis import given, settings
from hypothesis import strategies as st
from rasterio.errors import NotGeoreferencedWarning

from trailblazer.errors import InputError, InputFileError, ModelFileError, OutputExistsError
from trailblazer.grid import GridSpec
from trailblazer.raster import Raster

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from trailblazer.cli.main import main  # noqa: E402
from trailblazer.segmentation import (  # noqa: E402
    FLAIR_CLASSES,
    PatchDataset,
    TrainConfig,
    augment_pair,
    evaluate,
    flair_to_semantic,
    make_segmenter,
    project_max_class,
    segment_array,
    segment_image_to_grid,
    segment_raster,
    train,
)
from trailblazer.segmentation.files import load_segmenter, save_segmenter  # noqa: E402
from trailblazer.segmentation.flair import (  # noqa: E402
    FLAIR_BANDS,
    flair_dataset,
    load_flair_sample,
    read_flair_image,
    read_flair_mask,
    scan_flair,
)
from trailblazer.segmentation.superclasses import PAPER_IOU, PAPER_MIOU  # noqa: E402

CRS = "EPSG:2154"  # FLAIR's Lambert-93
TINY = {"preset": "mit-tiny"}
# Mean colour (red, green, blue, nir, elevation) of each superclass in the synthetic patches.
COLOURS = np.array(
    [
        [128, 128, 128, 128, 128],  # 0: snow (ignored), any colour
        [200, 180, 60, 150, 40],  # 1 traversable
        [120, 120, 120, 60, 60],  # 2 non-traversable
        [30, 120, 30, 220, 120],  # 3 vegetation
        [220, 40, 40, 80, 200],  # 4 obstacle
        [30, 60, 200, 10, 20],  # 5 water
    ],
    dtype=np.float64,
)


# --------------------------------------------------------------------------- fixture data
def _patch(rng: np.random.Generator, size: int) -> tuple[np.ndarray, np.ndarray]:
    """A FLAIR mask of 4 random quadrant classes and an image coloured by superclass."""
    codes = rng.choice(np.arange(1, 20), size=(2, 2))
    h = size // 2
    mask = np.kron(codes, np.ones((h, h), dtype=np.int64)).astype(np.uint8)
    sem = flair_to_semantic(mask)
    img = COLOURS[sem].transpose(2, 0, 1) + rng.normal(0, 8, (5, size, size))
    return np.clip(img, 0, 255).astype(np.uint8), mask


def _write_tif(
    path: Path,
    data: np.ndarray,
    *,
    georef: bool = True,
    x0: float = 650000.0,
    y0: float = 6860000.0,
    res: float = 0.2,
    descriptions=None,
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = data if data.ndim == 3 else data[None]
    profile = {
        "driver": "GTiff",
        "width": data.shape[2],
        "height": data.shape[1],
        "count": data.shape[0],
        "dtype": data.dtype.name,
    }
    if georef:
        profile.update(crs=CRS, transform=Affine(res, 0, x0, 0, -res, y0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        dst = rasterio.open(path, "w", **profile)
    with dst:
        dst.write(data)
        for i, d in enumerate(descriptions or [], start=1):
            dst.set_band_description(i, d)


def write_flair(
    root: Path, n_train: int = 8, n_test: int = 2, size: int = 64, seed: int = 0
) -> Path:
    """FLAIR-one layout: separate image and label trees per split, per domain and zone."""
    rng = np.random.default_rng(seed)
    k = 0
    for split, n in (("train", n_train), ("test", n_test)):
        for j in range(n):
            k += 1
            dom, zone = f"D00{1 + j % 2}_2020", f"Z{1 + j % 3}_UN"
            img, msk = _patch(rng, size)
            x0 = 650000.0 + 100 * k
            _write_tif(
                root / f"flair_aerial_{split}" / dom / zone / "img" / f"IMG_{k:06d}.tif", img, x0=x0
            )
            _write_tif(
                root / f"flair_labels_{split}" / dom / zone / "msk" / f"MSK_{k:06d}.tif", msk, x0=x0
            )
    return root


@pytest.fixture(scope="module")
def flair_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_flair(tmp_path_factory.mktemp("flair"))


@pytest.fixture(scope="module")
def trained(flair_root: Path):
    """A tiny RGB segmenter trained on the fixture, with its training history."""
    torch.set_num_threads(1)
    samples = [s for s in scan_flair(flair_root) if s.split == "train"]
    ds = flair_dataset(samples, ("red", "green", "blue"), augment=True, seed=1)
    seg = make_segmenter(
        bands=("red", "green", "blue"), mean=(120,) * 3, std=(70,) * 3, seed=0, **TINY
    )
    hist = train(seg, ds, config=TrainConfig(epochs=12, batch_size=4, lr=3e-3, seed=0))
    return seg, hist


class PixelModel:
    """Scores a pixel from its own first band only (band value k -> code k + 1)."""

    bands = ("red", "green", "blue")
    mean = (0.0, 0.0, 0.0)

    def __init__(self) -> None:
        self.max_window = (0, 0)

    def scores(self, images: np.ndarray) -> np.ndarray:
        self.max_window = max(self.max_window, images.shape[2:])
        k = images[:, 0].astype(np.int64)
        s = np.full((images.shape[0], 5, *images.shape[2:]), 0.01, np.float32)
        np.put_along_axis(s, k[:, None], 0.96, axis=1)
        return s


class ConstantModel:
    bands = ("red", "green", "blue")
    mean = (0.0, 0.0, 0.0)

    def scores(self, images: np.ndarray) -> np.ndarray:
        s = np.array([0.19, 0.2, 0.21, 0.2, 0.2], np.float32)
        return np.broadcast_to(
            s[None, :, None, None], (images.shape[0], 5, *images.shape[2:])
        ).copy()


def _grid(shape, res=1.0, x0=500000.0, y0=4000000.0, crs="EPSG:32610") -> GridSpec:
    return GridSpec(crs, Affine(res, 0, x0, 0, -res, y0), shape)


# --------------------------------------------------------------------------- table
def test_superclass_table_maps_every_flair_code():
    codes = [c.code for c in FLAIR_CLASSES]
    assert codes == list(range(1, 20))
    assert len({c.name for c in FLAIR_CLASSES}) == 19
    groups: dict[int, set[str]] = {}
    for c in FLAIR_CLASSES:
        groups.setdefault(c.semantic, set()).add(c.name)
    # The paper's grouping (issue text), snow absent from it -> 0 (ignored).
    assert groups == {
        1: {"herbaceous vegetation", "agricultural land", "plowed land", "bare soil"},
        2: {"pervious surface", "impervious surface", "ligneous", "mixed"},
        3: {"coniferous", "deciduous", "brushwood", "vineyard", "clear cut"},
        4: {"building", "greenhouse", "other"},
        5: {"water", "swimming pool"},
        0: {"snow"},
    }
    lut = flair_to_semantic(np.arange(1, 20))
    assert lut.tolist() == [c.semantic for c in FLAIR_CLASSES]
    for bad in (0, 20, 255):
        with pytest.raises(InputError, match="1–19"):
            flair_to_semantic(np.array([1, bad]))
    assert PAPER_MIOU == pytest.approx(np.mean(list(PAPER_IOU.values())), abs=0.01)


# --------------------------------------------------------------------------- FLAIR reader
def test_scan_pairs_separate_trees_and_splits(flair_root: Path, tmp_path: Path):
    samples = scan_flair(flair_root)
    assert len(samples) == 10
    assert [s.split for s in samples].count("train") == 8
    assert [s.split for s in samples].count("test") == 2
    for s in samples:
        assert s.mask is not None and s.mask.name == "MSK_" + s.image.name[4:]
        assert "aerial" in str(s.image) and "labels" in str(s.mask)
    # An official-style split list (image path, mask path) overrides the folder names.
    root = write_flair(tmp_path / "f", n_train=4, n_test=1)
    listed = scan_flair(root)[:2]
    rows = [f"../x/flair_aerial_train/img/{s.image.name},../y/msk/{s.mask.name}" for s in listed]
    (root / "flair-1-paths-val.csv").write_text("\n".join(rows) + "\n")
    again = {s.id: s.split for s in scan_flair(root)}
    assert [again[s.id] for s in listed] == ["val", "val"]
    assert sorted(again.values()).count("train") == 2


def test_flair_reader_band_selection_and_semantic(flair_root: Path):
    s = scan_flair(flair_root)[0]
    full = read_flair_image(s.image)
    assert full.band_names == FLAIR_BANDS and full.data.shape == (5, 64, 64)
    sel = read_flair_image(s.image, ["nir", "red"])
    np.testing.assert_array_equal(sel.data, full.data[[3, 0]])
    assert full.grid.crs.to_epsg() == 2154
    img, sem = load_flair_sample(s, ("red", "green", "blue"))
    np.testing.assert_array_equal(sem, flair_to_semantic(read_flair_mask(s.mask)))
    assert img.shape == (3, 64, 64) and sem.max() <= 5
    with pytest.raises(InputError, match="unknown FLAIR band"):
        read_flair_image(s.image, ["swir"])


def test_bad_inputs_get_clear_errors(tmp_path: Path):
    bad = tmp_path / "MSK_000001.tif"
    _write_tif(bad, np.array([[1, 2], [20, 0]], np.uint8))
    with pytest.raises(InputFileError, match=r"MSK_000001.tif.*\[0, 20\].*1–19"):
        read_flair_mask(bad)
    nogeo = tmp_path / "IMG_000001.tif"
    _write_tif(nogeo, np.zeros((5, 8, 8), np.uint8), georef=False)
    with pytest.raises(InputFileError, match="IMG_000001.tif.*georeferencing"):
        read_flair_image(nogeo)
    four = tmp_path / "IMG_000002.tif"
    _write_tif(four, np.zeros((4, 8, 8), np.uint8))
    with pytest.raises(InputFileError, match="5 bands"):
        read_flair_image(four)
    with pytest.raises(InputFileError, match="no FLAIR images"):
        scan_flair(_empty(tmp_path))
    with pytest.raises(InputFileError, match="does not exist"):
        scan_flair(tmp_path / "missing")


def _empty(tmp_path: Path) -> Path:
    d = tmp_path / "empty"
    d.mkdir()
    return d


# --------------------------------------------------------------------------- augmentation
def test_augmentation_moves_image_and_mask_together():
    rng = np.random.default_rng(3)
    mask = rng.integers(0, 6, (6, 6)).astype(np.uint8)
    image = np.stack([mask * 10, mask * 10 + 1]).astype(np.uint8)
    seen = set()
    for _ in range(64):
        im, m = augment_pair(image, mask, rng)
        np.testing.assert_array_equal(im[0], m * 10)
        np.testing.assert_array_equal(im[1], m * 10 + 1)
        seen.add(m.tobytes())
    assert len(seen) == 8  # all symmetries of the square occur
    ds = PatchDataset.from_arrays(image[None], mask[None], augment=True, seed=5)
    a = [ds.sample(0)[1].tobytes() for _ in range(2)]
    assert a[0] == a[1]  # deterministic per (seed, epoch, index)


# --------------------------------------------------------------------------- training
def test_training_loss_falls_and_scores(trained, flair_root: Path):
    seg, hist = trained
    losses = [h.train_loss for h in hist]
    assert np.mean(losses[-3:]) < 0.6 * np.mean(losses[:2]), losses
    test = [s for s in scan_flair(flair_root) if s.split == "test"]
    res = evaluate(seg, flair_dataset(test, seg.bands), batch_size=2)
    assert res.confusion.sum() > 0
    assert res.accuracy > 0.5, res.table()
    table = res.table()
    assert "71.88" in table and "71.69" in table and "water" in table


def test_checkpoint_resume_matches_uninterrupted(tmp_path: Path):
    rng = np.random.default_rng(0)
    pats = [_patch(rng, 32) for _ in range(4)]
    imgs = np.stack([p[0][:3] for p in pats])
    msks = np.stack([flair_to_semantic(p[1]) for p in pats])
    cfg3 = TrainConfig(epochs=3, batch_size=2, lr=2e-3, seed=4)

    def fresh():
        return make_segmenter(mean=(120,) * 3, std=(70,) * 3, seed=2, **TINY)

    def data():
        return PatchDataset.from_arrays(imgs, msks, augment=True, seed=9)

    straight = fresh()
    h_straight = train(straight, data(), config=cfg3)
    ck = tmp_path / "run" / "checkpoint.pt"
    part = fresh()
    train(
        part,
        data(),
        config=TrainConfig(epochs=2, batch_size=2, lr=2e-3, seed=4),
        checkpoint_path=ck,
    )
    assert ck.exists() and not list(ck.parent.glob(".*tmp*"))
    resumed = fresh()
    h_res = train(resumed, data(), config=cfg3, checkpoint_path=ck, resume=True)
    assert [h.epoch for h in h_res] == [1, 2, 3]
    assert h_res[-1].steps == h_straight[-1].steps
    for a, b in zip(
        straight.model.state_dict().values(), resumed.model.state_dict().values(), strict=True
    ):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------- model files
def test_save_load_gives_identical_predictions(trained, tmp_path: Path):
    seg, _ = trained
    d = save_segmenter(seg, tmp_path / "model")
    meta = json.loads((d / "trailblazer.json").read_text())
    assert meta["kind"] == "trailblazer-segformer"
    assert meta["bands"] == ["red", "green", "blue"]
    assert meta["superclass_table"] == "flair19-superclass5-v1"
    assert (d / "model.safetensors").is_file() and (d / "config.json").is_file()
    back = load_segmenter(d)
    x = np.random.default_rng(1).uniform(0, 255, (2, 3, 64, 96)).astype(np.float32)
    np.testing.assert_array_equal(seg.scores(x), back.scores(x))
    assert (back.bands, back.mean, back.std) == (seg.bands, seg.mean, seg.std)
    with pytest.raises(OutputExistsError):
        save_segmenter(seg, d)
    # Weights written by transformers' own save_pretrained load too (offline).
    hf = tmp_path / "hf"
    seg.model.save_pretrained(hf)
    (hf / "trailblazer.json").write_text((d / "trailblazer.json").read_text())
    np.testing.assert_array_equal(load_segmenter(hf).scores(x), back.scores(x))


def test_wrong_model_directories_are_refused(trained, tmp_path: Path):
    seg, _ = trained
    empty = _empty(tmp_path)
    with pytest.raises(ModelFileError, match="no trailblazer.json"):
        load_segmenter(empty)
    hf_only = tmp_path / "hf"
    seg.model.save_pretrained(hf_only)
    with pytest.raises(ModelFileError, match="not a Trailblazer segmentation model"):
        load_segmenter(hf_only)
    other = tmp_path / "costmap"
    other.mkdir()
    (other / "trailblazer.json").write_text(json.dumps({"kind": "trailblazer-costmap"}))
    with pytest.raises(ModelFileError, match="'trailblazer-costmap'"):
        load_segmenter(other)
    broken = save_segmenter(seg, tmp_path / "broken")
    (broken / "model.safetensors").write_bytes(b"not weights")
    with pytest.raises(ModelFileError, match="weights"):
        load_segmenter(broken)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small untrained RGB segmenter saved by save_segmenter."""
    seg = make_segmenter("mit-tiny", ("red", "green", "blue"), decoder_hidden_size=16)
    return save_segmenter(seg, tmp_path_factory.mktemp("tiny") / "model")


def _copy_model(src: Path, dst: Path) -> Path:
    import shutil

    return Path(shutil.copytree(src, dst))


def _rewrite_weights(d: Path, change) -> None:  # type: ignore[no-untyped-def]
    from safetensors.torch import load_file, save_file

    state = load_file(str(d / "model.safetensors"))
    save_file(change(state), str(d / "model.safetensors"), metadata={"format": "pt"})


def test_segmenter_weights_must_all_be_there(
    tiny_model: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
):
    first = sorted(load_segmenter(tiny_model).model.state_dict())[0]
    cases = {
        "none": (lambda st: {}, "holds no weights"),
        "some": (lambda st: dict(list(st.items())[::2]), r"missing .*\w+\.\w+"),
        "extra": (lambda st: {**st, "decode_head.extra.weight": torch.zeros(2)}, "unexpected"),
        "renamed": (
            lambda st: {("x." + k if k == first else k): v for k, v in st.items()},
            f"missing {first}",
        ),
    }
    for name, (change, match) in cases.items():
        d = _copy_model(tiny_model, tmp_path / name)
        _rewrite_weights(d, change)
        with pytest.raises(ModelFileError, match=match) as err:
            load_segmenter(d)
        assert str(err.value).startswith(str(d)), err.value
    # Weights in transformers' save_pretrained layout, half of them missing: refused as well.
    seg = load_segmenter(tiny_model)
    hf = tmp_path / "hf"
    seg.model.save_pretrained(hf)
    (hf / "trailblazer.json").write_text((tiny_model / "trailblazer.json").read_text())
    _rewrite_weights(hf, lambda st: dict(list(st.items())[::2]))
    with pytest.raises(ModelFileError, match="do not fit the SegFormer"):
        load_segmenter(hf)
    capfd.readouterr()
    # Transformers' own report (a table on stderr) is silenced when it maps the keys.
    hf_full = tmp_path / "hf_full"
    seg.model.save_pretrained(hf_full)
    (hf_full / "trailblazer.json").write_text((tiny_model / "trailblazer.json").read_text())
    capfd.readouterr()
    load_segmenter(hf_full)
    hf_half = tmp_path / "hf_half"
    _copy_model(hf_full, hf_half)
    _rewrite_weights(hf_half, lambda st: {k: v for k, v in st.items() if "decode_head" not in k})
    with pytest.raises(ModelFileError, match="do not fit"):
        load_segmenter(hf_half)
    # As many values as the network, one key renamed: only transformers' mapping finds out.
    hf_renamed = tmp_path / "hf_renamed"
    _copy_model(hf_full, hf_renamed)
    _rewrite_weights(
        hf_renamed,
        lambda st: {k.replace("classifier", "classifyer"): v for k, v in st.items()},
    )
    with pytest.raises(ModelFileError, match=r"missing decode_head\.classifier\.bias"):
        load_segmenter(hf_renamed)
    err_text = capfd.readouterr().err
    assert "LOAD REPORT" not in err_text and "MISSING" not in err_text, err_text


def test_segmenter_weights_must_be_finite_and_fit(tiny_model: Path, tmp_path: Path):
    key = sorted(load_segmenter(tiny_model).model.state_dict())[5]

    def nan(st):  # type: ignore[no-untyped-def]
        st[key].view(-1)[0] = float("nan")
        return st

    def wrong_shape(st):  # type: ignore[no-untyped-def]
        st[key] = torch.zeros(7, 3)
        return st

    def ints(st):  # type: ignore[no-untyped-def]
        st[key] = st[key].to(torch.int32)
        return st

    for name, change, match in (
        ("nan", nan, f"weight '{key}' holds 1 non-finite"),
        ("shape", wrong_shape, f"{key} has shape \\(7, 3\\)"),
        ("ints", ints, f"{key} is not floating point"),
    ):
        d = _copy_model(tiny_model, tmp_path / name)
        _rewrite_weights(d, change)
        with pytest.raises(ModelFileError, match=match):
            load_segmenter(d)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("bands", ["red", "green", "x"], "'bands' must be a list of distinct band names"),
        ("bands", ["red", "red", "blue"], "'bands'"),
        ("bands", "red,green,blue", "'bands'"),
        ("mean", [1, 2, "3"], "'mean' must be a list of 3 finite numbers"),
        ("std", [1, 2, -3], "'std' must be a list of 3 positive numbers"),
        ("mean", [1, 2], "'mean'"),
        ("preset", "mit-b9", "unknown preset 'mit-b9'"),
        ("preset", 7, "'preset' must be a str"),
        ("superclass_table", "other-v9", "superclass table 'other-v9'"),
        ("num_labels", 7, "num_labels must be 5"),
        ("format_version", 2, "format_version 2"),
        ("info", ["x"], "'info' must be a dict"),
        ("weights", "x", r"unknown field\(s\) \['weights'\]"),
    ],
)
def test_segmenter_description_fields_are_checked(
    tiny_model: Path, tmp_path: Path, field: str, value: object, match: str
):
    d = _copy_model(tiny_model, tmp_path / "m")
    meta = json.loads((d / "trailblazer.json").read_text())
    meta[field] = value
    (d / "trailblazer.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match=match) as err:
        load_segmenter(d)
    assert str(d) in str(err.value)


def test_segmenter_config_is_checked_before_building(tiny_model: Path, tmp_path: Path):
    import time

    for name, change, match in (
        ("deep", {"depths": [10**4] * 4}, "too many"),
        ("stages", {"num_encoder_blocks": 100}, "too many"),
        ("type", {"depths": "x"}, "unreadable SegFormer config"),
        ("bands", {"num_channels": 4}, "config reads 4 bands"),
        ("wide", {"hidden_sizes": [10**6] * 4}, "do not fit"),
    ):
        d = _copy_model(tiny_model, tmp_path / name)
        cfg = json.loads((d / "config.json").read_text())
        (d / "config.json").write_text(json.dumps({**cfg, **change}))
        t0 = time.perf_counter()
        with pytest.raises(ModelFileError, match=match):
            load_segmenter(d)
        assert time.perf_counter() - t0 < 20, name  # nothing huge was built


# --------------------------------------------------------------------------- inference
@pytest.mark.parametrize(
    ("shape", "window", "overlap", "batch"),
    [((150, 330), 64, 16, 3), ((97, 61), 32, 31, 1), ((20, 300), 64, 0, 8)],
)
def test_tiled_inference_has_no_seams(shape, window, overlap, batch):
    rng = np.random.default_rng(7)
    codes = rng.integers(1, 6, shape)
    img = np.stack([codes - 1] * 3).astype(np.uint8)
    m = PixelModel()
    out = segment_array(m, img, window=window, overlap=overlap, batch_size=batch)
    np.testing.assert_array_equal(out, codes)  # every pixel, every window position
    assert m.max_window == (min(window, shape[0]), min(window, shape[1]))
    const = segment_array(ConstantModel(), img, window=window, overlap=overlap)
    assert np.all(const == 3)


def test_nodata_pixels_get_code_zero():
    img = np.full((3, 40, 50), 2, np.uint8)
    img[:, :5, :] = 0
    img[0, 10, 10] = 0  # one band missing: still segmented
    out = segment_array(PixelModel(), img, window=32, overlap=8, nodata=0)
    assert np.all(out[:5] == 0) and out[10, 10] == 1 and np.all(out[5:, 11:] == 3)


def test_memory_is_bounded_by_the_window():
    img = np.ones((3, 2400, 500), np.uint8)
    tracemalloc.start()
    segment_array(PixelModel(), img, window=64, overlap=16, batch_size=2)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    full_scores = 5 * 2400 * 500 * 4  # what an image-sized score array would take
    assert peak < full_scores / 4, peak


def test_real_model_tiled_matches_untiled_away_from_border(trained):
    seg, _ = trained
    rng = np.random.default_rng(11)
    sem = np.kron(rng.integers(1, 6, (6, 8)), np.ones((32, 32), np.int64))  # 192 x 256
    img = np.clip(
        COLOURS[sem][..., :3].transpose(2, 0, 1) + rng.normal(0, 8, (3, *sem.shape)), 0, 255
    ).astype(np.uint8)
    untiled = segment_array(seg, img, window=256, overlap=0)
    tiled = segment_array(seg, img, window=64, overlap=32, batch_size=8)
    inner = (slice(8, -8), slice(8, -8))
    agree = float(np.mean(tiled[inner] == untiled[inner]))
    assert agree > 0.95, agree
    assert float(np.mean(tiled == sem)) > 0.7  # it did learn the colours


def test_output_is_georeferenced_like_input_and_bands_are_checked(trained):
    seg, _ = trained
    g = _grid((70, 90), res=0.3, crs="EPSG:2154", x0=651000.0, y0=6861000.0)
    rgbn = Raster(np.full((4, 70, 90), 100, np.uint8), g, ("red", "green", "blue", "nir"))
    out = segment_raster(seg, rgbn.select(["nir", "blue", "green", "red"]), window=64, overlap=16)
    assert out.grid == g and out.band_names == ("semantic",) and out.data.dtype == np.uint8
    seg4 = make_segmenter(bands=("red", "green", "blue", "nir"), **TINY)
    with pytest.raises(InputError, match=r"lacks band\(s\) \['nir'\]"):
        segment_raster(seg4, rgbn.select(["red", "green", "blue"]))


def test_project_max_class_matches_block_reduce():
    rng = np.random.default_rng(2)
    codes = rng.integers(0, 6, (40, 60)).astype(np.uint8)
    src = Raster(codes, _grid((40, 60)), ("semantic",))
    coarse = _grid((10, 15), res=4.0)
    got = project_max_class(src, coarse)
    np.testing.assert_array_equal(got, codes.reshape(10, 4, 15, 4).max(axis=(1, 3)))
    fine = _grid((80, 120), res=0.5)
    np.testing.assert_array_equal(
        project_max_class(src, fine), np.repeat(np.repeat(codes, 2, 0), 2, 1)
    )
    off = _grid((5, 5), res=4.0, x0=500000.0 + 40 * 4)  # beside the image
    assert not project_max_class(src, off).any()
    utm = src.grid.crs
    assert utm.to_epsg() == 32610
    other = GridSpec.from_bounds(src.grid.bounds, 4.0, "EPSG:26910", bounds_crs=utm)
    p = project_max_class(src, other)
    assert set(np.unique(p)) <= set(np.unique(codes))


def test_segment_image_to_grid_uses_the_max_class():
    rng = np.random.default_rng(5)
    codes = rng.integers(1, 6, (120, 160))
    img = Raster(
        np.stack([codes - 1] * 3).astype(np.uint8), _grid((120, 160)), ("red", "green", "blue")
    )
    grid = _grid((10, 12), res=8.0, x0=500000.0 + 16, y0=4000000.0 - 8)
    out = segment_image_to_grid(PixelModel(), img, grid, window=64, overlap=16)
    assert out.grid == grid and out.band_names == ("semantic",)
    block = codes[8:88, 16:112].reshape(10, 8, 12, 8).max(axis=(1, 3))
    np.testing.assert_array_equal(out.data[0], block)


class ContextModel:
    """Scores that depend on a pixel's neighbours in its window, its place in the window and
    the other windows of its batch, and a large signed term of each window on the first two
    classes (float32 sums of them round differently in another order): a block that scored
    other windows, other batches or added them in another order would get other codes."""

    bands = ("red", "green", "blue")
    mean = (90.0, 110.0, 70.0)

    def scores(self, images: np.ndarray) -> np.ndarray:
        from scipy import ndimage

        x = ndimage.uniform_filter(images.astype(np.float32), size=(1, 1, 5, 5), mode="nearest")
        w = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [0, 0.5, 0.5]], np.float32)
        z = np.einsum("kb,nbhw->nkhw", w / 40, x)
        rows = np.linspace(0, 1, images.shape[2], dtype=np.float32)
        z[:, 3] += rows[:, None] + 0.01 * float(images.mean())  # place, and the whole batch
        e = np.exp(z - z.max(axis=1, keepdims=True))
        p = (e / e.sum(axis=1, keepdims=True)).astype(np.float32)
        big = 3e5 * np.sin(images.astype(np.float64).mean(axis=(1, 2, 3)))
        p[:, :2] += big.astype(np.float32)[:, None, None, None]
        return p


def _smooth_image(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    from scipy import ndimage

    coarse = rng.integers(0, 255, (3, shape[0] // 8 + 2, shape[1] // 8 + 2)).astype(float)
    fine = ndimage.zoom(coarse, (1, 8, 8), order=1)[:, : shape[0], : shape[1]]
    return fine.astype(np.uint8)


@settings(max_examples=25, deadline=None)
@given(
    shape=st.tuples(st.integers(30, 160), st.integers(30, 160)),
    cell=st.sampled_from([0.45, 0.7, 1.0, 1.9, 3.1]),
    crs=st.sampled_from(["EPSG:32610", "EPSG:26910", "EPSG:3857"]),
    window=st.integers(8, 48),
    overlap_share=st.floats(0, 0.9),
    batch=st.integers(1, 4),
    margin=st.integers(0, 9),
    block=st.integers(3, 50),
    seed=st.integers(0, 2**16),
)
def test_blocks_segmented_alone_get_the_whole_grids_codes(
    shape, cell, crs, window, overlap_share, batch, margin, block, seed
):
    """SegmentationPlan.block_codes on every block equals segment_image_to_grid bit for bit:
    grids in the image's CRS, another datum's UTM and Web Mercator, cells finer and coarser
    than the pixels, grids reaching past the image, pixels without data."""
    from trailblazer.blocks import block_windows
    from trailblazer.grid import transform_bounds
    from trailblazer.segmentation.inference import SegmentationPlan

    rng = np.random.default_rng(seed)
    img = _smooth_image(rng, shape)
    img[:, : shape[0] // 5, : shape[1] // 4] = 0  # no data in a corner
    image = Raster(img, _grid(shape, res=0.7), ("red", "green", "blue"), 0.0)
    x0, y0, x1, y1 = image.grid.bounds
    box = (x0 - 3, y0 + 0.3 * (y1 - y0), x0 + 0.8 * (x1 - x0), y1 + 2)  # past two edges
    grid = GridSpec.from_bounds(transform_bounds(box, image.grid.crs, crs), cell, crs)
    kw = {"window": window, "overlap": int(overlap_share * (window - 1)), "batch_size": batch}
    whole = segment_image_to_grid(ContextModel(), image, grid, margin=margin, **kw).data[0]
    plan = SegmentationPlan.of(image.grid, grid, margin=margin, **kw)

    def read(w):
        return Raster(img[(slice(None), *w.slices)], image.grid.subgrid(w), image.band_names, 0.0)

    got = np.full(grid.shape, 255, np.uint8)
    for w in block_windows(grid.shape, block):
        got[w.slices] = plan.block_codes(ContextModel(), read, w)
    np.testing.assert_array_equal(got, whole)


def test_a_block_beside_the_image_reads_nothing():
    from trailblazer.grid import Window
    from trailblazer.segmentation.inference import SegmentationPlan

    image = _grid((40, 40), res=1.0)
    grid = _grid((30, 90), res=1.0, x0=500000.0 - 10)
    plan = SegmentationPlan.of(image, grid, window=16, overlap=4)

    def read(w):
        raise AssertionError(f"read {w}")

    beside = Window(0, 70, 30, 20)  # x from 500060: past the image and its margin
    assert plan.footprint(beside) is None
    assert not plan.block_codes(ContextModel(), read, beside).any()


def test_the_segmenter_memory_estimate_is_the_largest_blocks_read(monkeypatch):
    """A photo inside a larger grid: the stack's estimate counts the pixels the largest block
    reads (block_codes' own read), not the top-left block's, which misses the photo."""
    import types

    import trailblazer.stack as stack_mod
    from trailblazer.blocks import block_windows
    from trailblazer.grid import Window
    from trailblazer.segmentation.inference import SegmentationPlan

    img = _smooth_image(np.random.default_rng(3), (120, 120))
    image = Raster(img, _grid((120, 120), 0.5, 500150.0, 3999850.0), ("red", "green", "blue"), 0.0)
    grid = _grid((260, 260), res=1.0)
    plan = SegmentationPlan.of(image.grid, grid, window=32, overlap=8)
    monkeypatch.setattr(stack_mod, "_segmentation", lambda job: (None, plan))
    reads: list[int] = []

    def read(w):
        reads.append(w.height * w.width)
        return Raster(img[(slice(None), *w.slices)], image.grid.subgrid(w), image.band_names, 0.0)

    for w in block_windows(grid.shape, 64):
        plan.block_codes(ContextModel(), read, w)
    estimate = stack_mod._segmenter_bytes(64, types.SimpleNamespace(grid=grid))
    assert plan.footprint(Window(0, 0, 64, 64)) is None and len(reads) >= 4
    per_pixel = stack_mod._SEGMENTED_BYTES_PER_PIXEL
    assert estimate == stack_mod._SEGMENTER_BYTES + max(reads) * per_pixel


# --------------------------------------------------------------------------- CLI
def segment(command: str, *options: object) -> int:
    """``trailblazer segment COMMAND OPTIONS``: its exit code."""
    return main(["segment", command, *(str(o) for o in options)])


def test_cli_train_predict_eval(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    root = write_flair(tmp_path / "flair", n_train=6, n_test=2, size=64, seed=3)
    model = tmp_path / "model"
    options = ("--epochs", "2", "--preset", "mit-tiny", "--batch-size", "4", "--lr", "3e-3")
    # --epochs 0 is refused before the data is read (it left an empty model folder)
    assert segment("train", "--flair", root, "-o", model, "--epochs", "0") == 2
    assert "epochs and batch size must be >= 1" in capsys.readouterr().err
    assert not model.exists()
    rc = segment("train", "--flair", root, "-o", model, *options, "--threads", "1")
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "epoch   2" in out and "mIoU" in out
    assert (model / "trailblazer.json").is_file() and (model / "checkpoint.pt").is_file()
    # A resume with other options is refused (the optimizer's state kept the old lr).
    rc = segment("train", "--flair", root, "-o", model, *options[:-2], "--lr", "1e-3", "--resume")
    assert rc == 2 and "lr 0.003, now 0.001" in capsys.readouterr().err
    # Resume to 3 epochs continues after epoch 2 (the same options, but --epochs).
    rc = segment("train", "--flair", root, "-o", model, *options[2:], "--epochs", "3", "--resume")
    out = capsys.readouterr().out
    assert rc == 0 and "resuming" in out and "epoch   3" in out and "epoch   1" not in out

    photo = tmp_path / "photo.tif"
    rng = np.random.default_rng(0)
    _write_tif(
        photo,
        rng.integers(0, 255, (3, 100, 140)).astype(np.uint8),
        res=0.5,
        descriptions=["red", "green", "blue"],
    )
    sem_path = tmp_path / "semantic.tif"
    tiles = ("--window", "64", "--overlap", "16")
    rc = segment("predict", "--model", model, "--image", photo, "-o", sem_path, *tiles)
    assert rc == 0, capsys.readouterr().err
    with rasterio.open(photo) as a, rasterio.open(sem_path) as b:
        assert (a.crs, a.transform, a.shape) == (b.crs, b.transform, b.shape)
        assert b.count == 1 and b.descriptions == ("semantic",)
        assert set(np.unique(b.read(1))) <= {1, 2, 3, 4, 5}
    capsys.readouterr()
    rc = segment("eval", "--model", model, "--flair", root, "--json", tmp_path / "scores.json")
    out = capsys.readouterr().out
    assert rc == 0 and "test patches" in out and "paper" in out and "82.50" in out
    assert json.loads((tmp_path / "scores.json").read_text())["patches"] == 2


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    photo = tmp_path / "photo.tif"
    _write_tif(photo, np.zeros((3, 10, 10), np.uint8))
    rc = segment("predict", "--model", tmp_path, "--image", photo, "-o", tmp_path / "o.tif")
    err = capsys.readouterr().err
    assert rc == 2 and "not a Trailblazer segmentation model" in err
    root = write_flair(tmp_path / "flair", n_train=2, n_test=0, size=32)
    msk = next(root.rglob("MSK_*.tif"))
    _write_tif(msk, np.full((32, 32), 25, np.uint8))
    rc = segment(
        "train", "--flair", root, "-o", tmp_path / "m", "--epochs", "1", "--preset", "mit-tiny"
    )
    err = capsys.readouterr().err
    assert rc == 2 and msk.name in err and "outside FLAIR's 1–19" in err


def test_cli_options_checked_first(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    """A field test: --threads -1 was a traceback (exit 1), -o sem.png wrote a GeoTIFF."""
    photo = tmp_path / "photo.tif"
    _write_tif(photo, np.zeros((3, 10, 10), np.uint8))
    rc = segment(
        "predict",
        "--model",
        tmp_path,
        "--image",
        photo,
        "-o",
        tmp_path / "o.tif",
        "--threads",
        "-1",
    )
    assert rc == 2 and "--threads" in capsys.readouterr().err
    rc = segment("predict", "--model", tmp_path, "--image", photo, "-o", tmp_path / "sem.png")
    assert rc == 2 and "name it *.tif" in capsys.readouterr().err
    assert not (tmp_path / "sem.png").exists()


class BrightnessModel:
    """Scores a pixel by its first band's brightness on the 8-bit scale: 0-50 → code 1,
    51-101 → 2, ... (rounded, so float rounding of the scale does not move a class)."""

    bands = ("red", "green", "blue")
    mean = (127.5, 127.5, 127.5)

    def scores(self, images: np.ndarray) -> np.ndarray:
        k = np.clip(np.rint(images[:, 0]).astype(np.int64) // 51, 0, 4)
        s = np.full((images.shape[0], 5, *images.shape[2:]), 0.01, np.float32)
        np.put_along_axis(s, k[:, None], 0.96, axis=1)
        return s


def test_images_of_any_data_type_are_segmented_on_one_scale():
    """The segmenter read raw values: a 16-bit copy of a photo came out all one class (257
    times brighter) and a float one (0-1 reflectance) another, while the feature stack
    scaled the same images right. uint16 / 65535 and float reflectance are brought to the
    8-bit scale the model was trained on; int16 has no fixed scale and is refused."""
    rng = np.random.default_rng(3)
    img8 = rng.integers(0, 256, (3, 60, 70)).astype(np.uint8)
    want = segment_array(BrightnessModel(), img8, window=32, overlap=8)
    assert len(np.unique(want)) == 5
    for img in (img8.astype(np.uint16) * 257, img8.astype(np.float32) / 255):
        got = segment_array(BrightnessModel(), img, window=32, overlap=8)
        np.testing.assert_array_equal(got, want)
    with pytest.raises(InputFileError, match="int16 has no fixed reflectance scale"):
        segment_array(BrightnessModel(), img8.astype(np.int16), window=32, overlap=8)
