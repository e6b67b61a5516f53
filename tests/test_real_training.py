"""Real-site instances: no leaks, a spatial split, fine-tuning and evaluation end to end."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from trailblazer.errors import InputError, InputFileError
from trailblazer.features import trajectories as tj
from trailblazer.features.semantic_grid import compose_semantic
from trailblazer.grid import GridSpec, transform_points
from trailblazer.io.osm_classes import load_class_table
from trailblazer.raster import Raster
from trailblazer.stack import FEATURE_BANDS, LINEAR_BANDS
from trailblazer.training.real import (
    SPLITS,
    SplitSpec,
    block_split_map,
    demonstrated_bands,
    remove_demonstrated_bands,
    site_instances,
    valid_crop_origins,
)

UTM = "EPSG:32632"
X0, Y0 = 680_010.0, 5_540_010.0


# ------------------------------------------------------------------ a site
def _synthetic_site(n: int = 96, seed: int = 3) -> tuple[Raster, Raster, list[np.ndarray]]:
    """(stack with tracks burned in, the same site never having had tracks, track paths)."""
    rng = np.random.default_rng(seed)
    grid = GridSpec.from_bounds((X0, Y0, X0 + 30 * n, Y0 + 30 * n), 30.0, UTM)
    h, w = grid.shape
    landcover = np.where(rng.random((h // 8 + 1, w // 8 + 1)) < 0.5, 1, 3)
    landcover = np.kron(landcover, np.ones((8, 8), int))[:h, :w].astype(np.uint8)
    landcover[40:44, :] = 2  # a village strip
    masks = {b: np.zeros((h, w), bool) for b in LINEAR_BANDS}
    masks["waterways"][:, 60] = True
    masks["roads"][20, :] = True
    paths = []
    for _ in range(14):
        pts = rng.uniform(2, min(h, w) - 2, size=(4, 2))
        for p in tj.polyline_cells(pts, (h, w)):
            paths.append(p)
            masks["tracks"][p[:, 0], p[:, 1]] = True
    table = load_class_table()
    y, x = np.mgrid[0:h, 0:w]
    height = (300 + 20 * np.sin(x / 9.0) + 15 * np.cos(y / 7.0)).astype(np.float32)
    slope = np.abs(np.gradient(height, axis=1)).astype(np.float32)

    def stack(with_tracks: bool) -> Raster:
        m = dict(masks)
        if not with_tracks:
            m["tracks"] = np.zeros((h, w), bool)
        sem = compose_semantic(landcover, m, table)
        layers = {
            "semantic": sem,
            "height": height,
            "slope": slope,
            "intensity": np.full((h, w), np.nan),
            "landcover": landcover,
            **{b: m[b] for b in LINEAR_BANDS},
            "density": np.zeros((h, w)),
            "valid": np.ones((h, w)),
        }
        data = np.stack([np.asarray(layers[b], np.float32) for b in FEATURE_BANDS])
        return Raster(data, grid, FEATURE_BANDS, float("nan"))

    return stack(True), stack(False), paths


# ------------------------------------------------------------------ no leaks
def test_demonstrated_tracks_are_absent_from_the_inputs() -> None:
    with_tracks, never, paths = _synthetic_site()
    table = load_class_table()
    bands = demonstrated_bands([("highway", "track")], table)
    assert bands == ("tracks",)
    cleaned = remove_demonstrated_bands(with_tracks, bands, table)
    # the cleaned stack is exactly the site as if the tracks had never been mapped
    np.testing.assert_array_equal(
        np.nan_to_num(cleaned.data, nan=-9), np.nan_to_num(never.data, nan=-9)
    )
    assert not cleaned.band("tracks").any()
    cells = np.concatenate(paths)
    # before: the tracks show as traversable cells in the semantic layer
    assert (with_tracks.band("semantic")[cells[:, 0], cells[:, 1]] == 1).all()
    assert (cleaned.band("semantic")[cells[:, 0], cells[:, 1]] != 1).any()
    spec = SplitSpec(block_cells=32, fractions=(0.6, 0.1, 0.3), seed=0)
    a = site_instances(cleaned, paths, split="train", spec=spec, crop=24)
    b = site_instances(never, paths, split="train", spec=spec, crop=24)
    assert len(a) > 0
    np.testing.assert_array_equal(a.normalized(), b.normalized())
    leaky = site_instances(with_tracks, paths, split="train", spec=spec, crop=24)
    assert not np.array_equal(leaky.normalized(), a.normalized())
    with pytest.raises(InputError):
        remove_demonstrated_bands(with_tracks, ("semantic",), table)


# ----------------------------------------------------------- spatial split
def test_block_split_map_is_seeded_and_balanced() -> None:
    spec = SplitSpec(block_cells=10, fractions=(0.6, 0.2, 0.2), seed=5)
    m = block_split_map((100, 120), spec)
    assert m.shape == (100, 120) and m.dtype == np.int8
    np.testing.assert_array_equal(m, block_split_map((100, 120), spec))
    assert not np.array_equal(m, block_split_map((100, 120), SplitSpec(10, (0.6, 0.2, 0.2), 6)))
    blocks = m[::10, ::10]
    assert (m == np.kron(blocks, np.ones((10, 10), np.int8))).all()  # constant per block
    share = np.bincount(blocks.ravel(), minlength=3) / blocks.size
    np.testing.assert_allclose(share, [0.6, 0.2, 0.2], atol=0.01)
    tiny = block_split_map((30, 10), SplitSpec(10, (0.8, 0.1, 0.1), 0))
    assert sorted(np.unique(tiny).tolist()) == [0, 1, 2]  # every split gets a block


def test_valid_crop_origins_matches_brute_force() -> None:
    m = block_split_map((37, 41), SplitSpec(7, (0.5, 0.2, 0.3), 2))
    ok = valid_crop_origins(m, 0, 9)
    brute = np.array(
        [[(m[r : r + 9, c : c + 9] == 0).all() for c in range(41 - 8)] for r in range(37 - 8)]
    )
    np.testing.assert_array_equal(ok, brute)


def test_spatial_split_leaves_no_test_cell_in_a_training_crop() -> None:
    stack, _, paths = _synthetic_site(128, seed=11)
    spec = SplitSpec(block_cells=32, fractions=(0.5, 0.2, 0.3), seed=1)
    smap = block_split_map(stack.shape, spec)
    inst = {s: site_instances(stack, paths, split=s, spec=spec, crop=20) for s in SPLITS}
    assert all(len(inst[s]) > 0 for s in ("train", "test"))
    covered = {s: np.zeros(stack.shape, bool) for s in SPLITS}
    for s in SPLITS:
        code = SPLITS.index(s)
        for (rs, cs), p, sp in zip(
            inst[s].windows(), inst[s].paths, inst[s].site_paths(), strict=True
        ):
            covered[s][rs, cs] = True
            assert (smap[rs, cs] == code).all()  # the whole crop lies in its split's blocks
            assert tj.is_connected_path(p) and (p >= 0).all() and (p < 20).all()
            assert (smap[sp[:, 0], sp[:, 1]] == code).all()
    assert not (covered["train"] & (smap == 2)).any()
    assert not (covered["train"] & covered["test"]).any()
    assert not (covered["val"] & covered["test"]).any()
    # the same segments with unrestricted crops do reach into test blocks: the check bites
    loose = site_instances(stack, paths, split="train", spec=spec, crop=20, restrict_crops=False)
    reach = np.zeros(stack.shape, bool)
    for rs, cs in loose.windows():
        reach[rs, cs] = True
    assert (reach & (smap == 2)).any()
    everything = site_instances(stack, paths, split="all", crop=20)
    assert len(everything) > len(inst["train"])


def test_instances_become_a_training_dataset() -> None:
    stack, _, paths = _synthetic_site()
    inst = site_instances(stack, paths, split="all", crop=24)
    ds = inst.to_dataset()
    assert len(ds) == len(inst) and ds.images.shape == (len(inst), 4, 24, 24)
    assert ds.free.all()
    b = ds.batch(list(range(min(4, len(ds)))), crop=0, epoch=0, seed=0)
    for j in range(len(b.inputs)):
        p = inst.paths[j]
        assert int(b.path_maps[j].sum()) == len(p)
        assert (
            b.start_maps[j, 0, p[0, 0], p[0, 1]] == 1 and b.goal_maps[j, 0, p[-1, 0], p[-1, 1]] == 1
        )
    blocked = inst.to_dataset(lethal=(2, 5))
    assert not blocked.free.all()


# ----------------------------------------------------------------- metrics
def test_evaluate_site_prefers_the_recorded_path() -> None:
    from trailblazer.evaluation.real import evaluate_site, path_metrics

    stack, _, paths = _synthetic_site()
    inst = site_instances(stack, paths, split="all", crop=24)
    n = len(inst)
    oracle = np.full((n, 24, 24), 50.0)
    for i, p in enumerate(inst.paths):
        oracle[i, p[:, 0], p[:, 1]] = 1.0
    res = evaluate_site(
        {"oracle": oracle, "flat": np.ones((n, 24, 24))}, inst.paths, inst.cell_size_m
    )
    s = res["summary"]
    assert set(s) == {"oracle", "flat", "straight_line"}
    # (a few recorded segments fold back on themselves: the plan cuts across the fold)
    assert s["oracle"]["mhd_median_m"] == 0.0 and s["oracle"]["within_1_cell"] > 0.95
    assert s["oracle"]["length_ratio_median"] == pytest.approx(1.0)
    assert s["flat"]["length_ratio_median"] <= 1.0 + 1e-9
    assert s["straight_line"]["mhd_median_m"] > 0
    m = path_metrics(np.array([[0, 0], [0, 5]]), np.array([[3, 0], [3, 5]]), 10.0)
    assert m["within_3_cells"] == 1.0 and m["within_1_cell"] == 0.0 and m["mhd_m"] == 30.0


# -------------------------------------------------------------- end to end
def _osm_site(tmp_path: Path) -> Path:
    """A small OSM file: a forest, a stream, a road and a network of tracks and paths."""
    rng = np.random.default_rng(0)
    nodes, ways, nid = [], [], 1

    def way(xy: np.ndarray, tags: dict[str, str], wid: int) -> None:
        nonlocal nid
        lon, lat = transform_points(xy[:, 0] + X0, xy[:, 1] + Y0, UTM, "EPSG:4326")
        refs = []
        for a, b in zip(lon, lat, strict=True):
            nodes.append(f'<node id="{nid}" lat="{b:.8f}" lon="{a:.8f}" version="1"/>')
            refs.append(f'<nd ref="{nid}"/>')
            nid += 1
        if tags.get("_closed"):
            refs.append(refs[0])
        t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items() if k != "_closed")
        ways.append(f'<way id="{wid}" version="1">{"".join(refs)}{t}</way>')

    way(
        np.array([[0, 0], [1200, 0], [1200, 1400], [0, 1400]], float),
        {"landuse": "forest", "_closed": "1"},
        1,
    )
    way(np.array([[1700, 0], [1750, 1000], [1650, 2400]], float), {"waterway": "stream"}, 2)
    way(np.array([[0, 2000], [2400, 2050]], float), {"highway": "secondary"}, 3)
    for k in range(10):
        pts = rng.uniform(60, 2340, size=(5, 2))
        way(pts, {"highway": "track" if k % 3 else "path"}, 10 + k)
    p = tmp_path / "site.osm"
    p.write_text(
        '<?xml version="1.0"?><osm version="0.6">' + "".join(nodes) + "".join(ways) + "</osm>"
    )
    return p


def _save_net(path: Path, net: Any, config: dict[str, Any] | None = None, **extra: Any) -> Path:
    """Save `net` as a model file of the site tests (its own config unless `config` is given)."""
    from trailblazer.models.files import save_model_file

    return save_model_file(
        path,
        net.state_dict(),
        config=net.config.to_dict() if config is None else config,
        normalization={"kind": "FeatureNormalization"},
        lethal_semantic=[2, 4, 5],
        **extra,
    )


@pytest.fixture(scope="module")
def site_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import torch

    from trailblazer.io.geotiff import write_raster
    from trailblazer.models.costmap_net import CostmapNet, ReleasedMSFCN
    from trailblazer.stack import FeatureInputs, build_feature_stack

    d = tmp_path_factory.mktemp("site")
    osm = _osm_site(d)
    grid = GridSpec.from_bounds((X0, Y0, X0 + 2400, Y0 + 2400), 30.0, UTM)
    stack = build_feature_stack(FeatureInputs(osm=osm), grid)
    y, x = np.mgrid[0 : grid.shape[0], 0 : grid.shape[1]]
    stack = stack.with_band("height", (400 + 10 * np.sin(x / 5.0)).astype(np.float32))
    stack = stack.with_band("slope", (3 + 2 * np.cos(y / 4.0)).astype(np.float32))
    site = write_raster(stack, d / "site.tif")
    torch.manual_seed(0)
    net = CostmapNet()
    init = _save_net(d / "init.pt", net, metadata={"commit": "test"})
    rel = ReleasedMSFCN()
    released = d / "released.pth"
    torch.save({"epoch": 1, "model_state_dict": rel.state_dict()}, released)
    return {"dir": d, "osm": osm, "site": site, "init": init, "released": released}


def test_gpx_demonstrations_leave_the_inputs_alone(site_files: dict[str, Path]) -> None:
    from trailblazer.io.geotiff import read_raster
    from trailblazer.training.site import load_site_data

    xy = np.column_stack([np.linspace(100, 2200, 60), np.linspace(300, 1900, 60)])
    lon, lat = transform_points(xy[:, 0] + X0, xy[:, 1] + Y0, UTM, "EPSG:4326")
    gpx = site_files["dir"] / "walk.gpx"
    pts = "".join(f'<trkpt lat="{b:.8f}" lon="{a:.8f}"/>' for a, b in zip(lon, lat, strict=True))
    gpx.write_text(
        '<gpx version="1.1" creator="t" xmlns="http://www.topografix.com/GPX/1/1">'
        f"<trk><trkseg>{pts}</trkseg></trk></gpx>"
    )
    data = load_site_data(site_files["site"], gpx)
    assert data.demo_kind == "gpx" and data.removed_bands == ()
    assert len(data.trajectories) == 1 and tj.is_connected_path(data.trajectories[0].cells)
    orig = read_raster(site_files["site"])
    np.testing.assert_array_equal(np.nan_to_num(data.stack.data), np.nan_to_num(orig.data))
    with pytest.raises(InputError):
        load_site_data(site_files["site"], gpx, demo_tags="highway=track")


def test_eval_takes_the_models_demo_tags_for_osm_demonstrations_only() -> None:
    # GPX demos with a model fine-tuned on OSM tracks: "--demo-tags applies to OSM
    # demonstrations", for tags the user never gave
    from trailblazer.training.site import SiteEvalOptions, SiteSource, _as_fine_tuned

    meta = {
        "site_training": {"crop": 16, "fractions": [0.8, 0, 0.2], "demo_tags": ["highway=track"]}
    }
    opts = SiteEvalOptions(split="all")
    _, osm = _as_fine_tuned(meta, opts, SiteSource(Path("s.tif"), Path("d.osm.pbf")))
    _, gpx = _as_fine_tuned(meta, opts, SiteSource(Path("s.tif"), Path("walk.GPX")))
    assert osm.demo_tags == ["highway=track"] and gpx.demo_tags is None


@pytest.mark.slow
def test_finetune_and_evaluate_on_a_site(site_files: dict[str, Path]) -> None:
    from dataclasses import replace

    from trailblazer.models.files import load_model_file
    from trailblazer.training.site import (
        SiteBlocks,
        SiteEvalOptions,
        SiteSource,
        SiteTrainOptions,
        eval_on_site,
        load_site_data,
        train_on_site,
    )

    data = load_site_data(site_files["site"], site_files["osm"])
    assert data.removed_bands == ("tracks", "paths")
    assert not data.stack.band("tracks").any() and not data.stack.band("paths").any()

    out = site_files["dir"] / "tuned.pt"
    source = SiteSource(site_files["site"], site_files["osm"], "highway=track,path")
    options = SiteTrainOptions(
        epochs=1, batch_size=16, lr=1e-3, seed=0, blocks=SiteBlocks(crop=16, block_cells=16)
    )
    run: dict[str, Any] = {"source": source, "output": out, "init": site_files["init"]}
    first = train_on_site(options=options, time_budget_s=0.0, **run)  # stops after epoch 1
    assert first["finished"] and first["epoch"] == 1
    # a resume with other options or on other blocks is refused, naming what differs
    with pytest.raises(InputFileError, match=r"other training options \(lr 0.001, now 0.01\)"):
        train_on_site(options=replace(options, epochs=2, lr=1e-2), resume=True, **run)
    other_blocks = replace(options, epochs=2, blocks=SiteBlocks(crop=16, block_cells=32))
    with pytest.raises(InputFileError, match="other data .*block_cells 16, now 32"):
        train_on_site(options=other_blocks, resume=True, **run)
    res = train_on_site(options=replace(options, epochs=2), resume=True, **run)  # --resume
    assert res["finished"] and res["epoch"] == 2 and len(res["history"]) == 2
    assert res["history"][0] == first["history"][0]
    assert res["instances"]["train"] > 0
    work = out.with_name(out.name + ".train")
    assert (work / "checkpoint.pt").is_file() and (work / "log.csv").is_file()
    assert (work / "loss.png").is_file()
    doc = load_model_file(out)
    st = doc["metadata"]["site_training"]
    assert st["crop"] == 16 and st["block_cells"] == 16
    assert doc["metadata"]["data"]["removed_bands"] == ["tracks", "paths"]

    report_path = site_files["dir"] / "report.json"
    rep = eval_on_site(
        model=out,
        source=SiteSource(site_files["site"], site_files["osm"]),  # tags: the model's
        output=report_path,
        options=SiteEvalOptions(
            split="test", sim_model=site_files["init"], released=site_files["released"]
        ),
    )
    on_disk = json.loads(report_path.read_text())
    assert on_disk["split"] == "test" and on_disk["instances_count"] == rep["instances_count"] > 0
    assert list(on_disk["summary"]) == [
        "model",
        "sim_only",
        "hand_tuned",
        "straight_line",
        "released",
    ]
    for s in on_disk["summary"].values():
        for key in ("mhd_median_m", "within_1_cell", "within_3_cells", "length_ratio_median"):
            assert s[key] is not None and s[key] >= 0
    assert on_disk["removed_bands"] == ["tracks", "paths"]
    # the evaluated segments lie in the test blocks recorded in the model file
    spec = SplitSpec.from_dict(
        st["split_spec"]
        if "split_spec" in st
        else {
            "block_cells": st["block_cells"],
            "fractions": st["fractions"],
            "seed": st["split_seed"],
        }
    )
    smap = block_split_map(data.stack.shape, spec)
    for rec in on_disk["instances"]:
        assert rec["methods"]["straight_line"]["reached"]
    test_inst = site_instances(data.stack, data.trajectories, split="test", spec=spec, crop=16)
    assert len(test_inst) == rep["instances_count"]
    assert all((smap[p[:, 0], p[:, 1]] == 2).all() for p in test_inst.site_paths())

    rep_all = eval_on_site(
        model=site_files["init"],
        source=SiteSource(site_files["site"], site_files["osm"]),
        output=None,
        options=SiteEvalOptions(split="all", crop=16, sim_model=site_files["init"]),
    )
    assert rep_all["instances_count"] > rep["instances_count"]
    assert "released" not in rep_all["summary"]
    # the same site at 15 m cells: its "test" blocks (laid in cells) would cover training
    # ground of the 30 m fine-tuning (a field test found 41 %): refused, --split all runs
    from trailblazer.io.geotiff import read_raster, write_raster
    from trailblazer.warp import reproject_raster

    st30 = read_raster(site_files["site"])
    fine = GridSpec.from_bounds(st30.grid.bounds, 15.0, st30.grid.crs)
    site15 = write_raster(reproject_raster(st30, fine, "nearest"), site_files["dir"] / "s15.tif")
    with pytest.raises(InputError, match="fine-tuned on 30 m cells.*--split all"):
        eval_on_site(
            model=out,
            source=SiteSource(site15, site_files["osm"]),
            output=None,
            options=SiteEvalOptions(split="test", sim_model=site_files["init"]),
        )


def test_train_site_command_reads_the_site(
    site_files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    from trailblazer.cli.main import main

    out = site_files["dir"] / "cli.pt"
    argv = ["train-site", "--init", str(site_files["init"]), "--site", str(site_files["site"])]
    argv += ["--demos", str(site_files["osm"]), "-o", str(out)]
    # the default 32-cell crops inside 64-cell blocks do not fit this 80 x 80 site
    assert main(argv) == 2
    assert "no training instance" in capsys.readouterr().err
    assert not out.exists() and not out.with_name("cli.pt.train").exists()


def _foreign_init(d: Path) -> tuple[Path, Path]:
    """Two --init files refused: weights of another architecture, and other input layers."""
    import torch

    from trailblazer.models.costmap_net import CostmapNet, CostmapNetConfig

    torch.manual_seed(0)
    other = CostmapNet(CostmapNetConfig(attention_kernel=3))
    # the config says kernel 7: the weights do not fit
    foreign = _save_net(
        d / "foreign.pt", other, config=CostmapNetConfig().to_dict(), overwrite=True
    )
    # a version-1 file (no bands: it reads the four terrain bands) of a 6-layer network;
    # save_model_file refuses to write one
    six = CostmapNet(CostmapNetConfig(in_channels=6))
    six_layers = d / "six_layers.pt"
    doc = {"format": "trailblazer-costmap-model", "version": 1, "state_dict": six.state_dict()}
    doc |= {"config": six.config.to_dict(), "normalization": {"kind": "FeatureNormalization"}}
    torch.save(doc, six_layers)
    return foreign, six_layers


def test_train_site_refuses_a_foreign_init_before_the_run_folder(
    site_files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trailblazer.cli.main import main

    foreign, six_layers = _foreign_init(tmp_path)
    out = tmp_path / "tuned.pt"
    for init, problem in ((foreign, "architecture"), (six_layers, "input layers")):
        argv = ["train-site", "--init", str(init), "--site", str(site_files["site"])]
        argv += ["--demos", str(site_files["osm"]), "-o", str(out), "--epochs", "1"]
        assert main(argv) == 2, init
        err = capsys.readouterr().err
        assert str(init) in err and problem in err and "Traceback" not in err, err
        assert not out.exists() and not (tmp_path / "tuned.pt.train").exists()
    # with crops that fit the site (the data is read before the weights go in)
    from trailblazer.errors import ModelFileError
    from trailblazer.training.site import SiteBlocks, SiteSource, SiteTrainOptions, train_on_site

    source = SiteSource(site_files["site"], site_files["osm"], "highway=track,path")
    options = SiteTrainOptions(epochs=1, blocks=SiteBlocks(crop=16, block_cells=16))
    for init in (foreign, six_layers):
        with pytest.raises(ModelFileError, match="architecture|input layers"):
            train_on_site(source=source, output=out, init=init, options=options)
        assert not out.exists() and not (tmp_path / "tuned.pt.train").exists()


def test_train_site_refuses_crops_the_site_cannot_hold(
    site_files: dict[str, Path], tmp_path: Path
) -> None:
    from trailblazer.training.site import SiteBlocks, SiteSource, SiteTrainOptions, train_on_site

    with pytest.raises(InputError, match="at least 3 cells"):
        SiteBlocks(crop=2)
    out = tmp_path / "tuned.pt"
    source = SiteSource(site_files["site"], site_files["osm"], "highway=track,path")
    options = SiteTrainOptions(epochs=1, blocks=SiteBlocks(crop=100, block_cells=100))
    with pytest.raises(InputError, match=r"larger than the site .* \(80 x 80 cells\)"):
        train_on_site(source=source, output=out, init=site_files["init"], options=options)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="--time-budget"):
        train_on_site(
            source=source, output=out, init=site_files["init"], time_budget_s=float("nan")
        )


def test_train_site_failure_in_epoch_one_leaves_no_run_folder(
    site_files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trailblazer.training.site import SiteBlocks, SiteSource, SiteTrainOptions, train_on_site
    from trailblazer.training.trainer import Trainer

    def crash(self: Trainer, *args: object, **kwargs: object) -> float:
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "train_epoch", crash)
    out = tmp_path / "tuned.pt"
    source = SiteSource(site_files["site"], site_files["osm"], "highway=track,path")
    options = SiteTrainOptions(epochs=1, blocks=SiteBlocks(crop=16, block_cells=16))
    with pytest.raises(KeyboardInterrupt):
        train_on_site(source=source, output=out, init=site_files["init"], options=options)
    assert list(tmp_path.iterdir()) == []
