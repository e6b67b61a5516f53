"""Reading the Stanford Drone Dataset: hand-made copies with known tracks, and the real one.

The hand-made copies are written into ``tmp_path`` (a tiny JPEG from Pillow, a few annotation
lines, a small scale file): the real files are CC BY-NC-SA and never enter the repository.
The split into segments is checked against the published instance generator's own loop
(omron-sinicx/planning-datasets ``planning_datasets_utils/SDD.py``), restated below.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image
from scipy.ndimage import label as scipy_label

from trailblazer.errors import InputError, InputFileError
from trailblazer.io.sdd import (
    LABELS,
    SDDTrack,
    list_sdd_videos,
    read_sdd,
    read_sdd_annotations,
    read_sdd_scales,
    read_sdd_video,
)

W, H = 40, 30  # width (columns) and height (rows) of the hand-made reference images

#: gates/video1: track 3 (a biker) is lost on lines 4-5, so it has segments 1 and 2; track 1
#: (a pedestrian, occluded on line 6) is interleaved with it; track 5 is never visible.
GATES1 = [
    '3 10 10 15 12 0 0 0 0 "Biker"',
    '3 11 10 15 12 1 0 0 1 "Biker"',
    '1 20 5 22 9 0 0 0 0 "Pedestrian"',
    '3 12 10 16 12 2 1 0 1 "Biker"',
    '3 13 10 17 12 3 1 0 1 "Biker"',
    '1 20 6 22 10 1 0 1 0 "Pedestrian"',
    '3 14 11 18 13 4 0 0 0 "Biker"',
    '3 15 11 19 13 5 0 1 1 "Biker"',
    '1 21 6 23 10 2 0 0 0 "Pedestrian"',
    '5 1 1 3 3 0 1 0 0 "Skater"',
]
GATES10 = ['0 0 0 4 4 7 0 0 0 "Car"', '0 2 0 6 4 8 0 0 0 "Car"']
QUAD0 = ['9 30 20 40 30 100 0 0 0 "Cart"']

SCALES = """\
gates:
   video1:
      scale: 0.05
      certainty: 1.0
   video10:
      scale: 0.04
      certainty: 0.5
quad:
   video0:
      scale: 0.03
   other: {scale: 4e-2, certainty: 0}
bookstore:
   video0: {scale: 0.038, certainty: 1.0}
"""


def _image(seed: int) -> np.ndarray:
    """A blocky (H, W, 3) uint8 picture (JPEG keeps flat blocks close to their colour)."""
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 256, size=(3, 4, 3), dtype=np.uint8)
    return np.repeat(np.repeat(blocks, 10, axis=0), 10, axis=1)


def _video(root: Path, scene: str, video: str, lines: list[str], seed: int = 0) -> Path:
    folder = root / scene / video
    folder.mkdir(parents=True)
    Image.fromarray(_image(seed)).save(folder / "reference.jpg", quality=100, subsampling=0)
    (folder / "annotations.txt").write_text("\n".join(lines) + "\n")
    return folder


@pytest.fixture
def sdd_root(tmp_path: Path) -> Path:
    """A hand-made SDD copy: gates/video1, gates/video10, quad/video0 and the scales."""
    root = tmp_path / "sdd"
    _video(root, "gates", "video1", GATES1, seed=1)
    _video(root, "gates", "video10", GATES10, seed=2)
    _video(root, "quad", "video0", QUAD0, seed=3)
    (root / "estimated_scales.yaml").write_text(SCALES)
    return root


def _summary(tracks: list[SDDTrack]) -> list[tuple[int, int, str, list[int], list[list[float]]]]:
    return [(t.track_id, t.segment, t.label, t.frames.tolist(), t.xy_px.tolist()) for t in tracks]


# ------------------------------------------------------------------------------- annotations
def test_tracks_split_at_lost_frames(sdd_root: Path) -> None:
    tracks = read_sdd_annotations(sdd_root / "gates" / "video1" / "annotations.txt")
    assert _summary(tracks) == [
        (3, 1, "Biker", [0, 1], [[12.5, 11.0], [13.0, 11.0]]),
        (3, 2, "Biker", [4, 5], [[16.0, 12.0], [17.0, 12.0]]),
        (1, 1, "Pedestrian", [0, 1, 2], [[21.0, 7.0], [21.0, 8.0], [22.0, 8.0]]),
    ]
    t = tracks[0]
    assert t.frames.dtype == np.int64 and t.frames.shape == (2,)
    assert t.xy_px.dtype == np.float64 and t.xy_px.shape == (2, 2)
    assert len(t) == 2


def test_occluded_frames_stay_in(sdd_root: Path) -> None:
    tracks = read_sdd_annotations(sdd_root / "gates" / "video1" / "annotations.txt")
    pedestrian = next(t for t in tracks if t.track_id == 1)
    assert 1 in pedestrian.frames.tolist()  # line 6, occluded
    biker2 = next(t for t in tracks if t.track_id == 3 and t.segment == 2)
    assert biker2.frames.tolist() == [4, 5]  # frame 5 is occluded


def test_label_filter_keeps_segment_numbers(sdd_root: Path) -> None:
    path = sdd_root / "gates" / "video1" / "annotations.txt"
    bikers = read_sdd_annotations(path, labels=["Biker"])
    assert [(t.track_id, t.segment) for t in bikers] == [(3, 1), (3, 2)]
    walkers = read_sdd_annotations(path, labels="Pedestrian")  # one name is taken as one label
    assert [(t.track_id, t.label) for t in walkers] == [(1, "Pedestrian")]
    assert read_sdd_annotations(path, labels=["Skater", "Bus"]) == []  # track 5 is always lost


@pytest.mark.parametrize("labels", [["Dog"], ["biker"], ["Biker", "Car", "Truck"]])
def test_unknown_label_names_the_choices(sdd_root: Path, labels: list[str]) -> None:
    with pytest.raises(InputError, match="the labels are Pedestrian, Biker, Skater, Car"):
        read_sdd_annotations(sdd_root / "gates" / "video1" / "annotations.txt", labels)
    with pytest.raises(InputError, match="unknown SDD label"):
        read_sdd(sdd_root, labels=labels)


def test_empty_label_selection(sdd_root: Path) -> None:
    with pytest.raises(InputError, match="no SDD label selected"):
        read_sdd_annotations(sdd_root / "gates" / "video1" / "annotations.txt", [])


def test_unquoted_labels_blank_lines_and_crlf(tmp_path: Path) -> None:
    p = tmp_path / "annotations.txt"
    p.write_bytes(b'\r\n4 0 0 2 2 0 0 0 0 Bus\r\n\r\n4  1 0 3 2\t1 0 0 0 "Bus"  \r\n')
    assert _summary(read_sdd_annotations(p)) == [(4, 1, "Bus", [0, 1], [[1.0, 1.0], [2.0, 1.0]])]


def test_decimal_box_corners(tmp_path: Path) -> None:
    p = tmp_path / "annotations.txt"
    p.write_text('2 1.5 2.25 3.5 4.75 10 0 0 0 "Skater"\n')
    assert read_sdd_annotations(p)[0].xy_px.tolist() == [[2.5, 3.5]]


def _generator_segments(path: Path) -> list[tuple[int, int, list[int], list[list[float]]]]:
    """The segments as planning_datasets_utils/SDD.py cuts them (its loop, restated)."""
    names = ["id", "xmin", "ymin", "xmax", "ymax", "frame_id", "lost", "occluded", "generated"]
    data = pd.read_csv(path, sep=" ", names=[*names, "label"])
    out = []
    for track in data["id"].unique():
        sample = data[data["id"] == track][
            ["xmin", "ymin", "xmax", "ymax", "occluded", "lost", "frame_id"]
        ].to_numpy()
        visible_label = scipy_label(sample[:, 5] == 0)[0]
        for vl in range(1, visible_label.max() + 1):
            run = sample[visible_label == vl]
            traj = (run[:, :2] + run[:, 2:4]) / 2.0
            out.append((int(track), vl, run[:, 6].astype(int).tolist(), traj.tolist()))
    return out


_ROW = st.tuples(st.integers(0, 5), st.booleans(), st.booleans(), st.integers(0, W - 6))


@settings(max_examples=80, deadline=None)
@given(rows=st.lists(_ROW, min_size=1, max_size=80))
def test_segments_match_the_instance_generator(
    tmp_path_factory: pytest.TempPathFactory, rows: list[tuple[int, bool, bool, int]]
) -> None:
    next_frame: dict[int, int] = {}
    lines = []
    for track, lost, occluded, x in rows:
        frame = next_frame.get(track, 3 * track)
        next_frame[track] = frame + 1 + x % 2  # frames rise, with some gaps
        lines.append(
            f"{track * 7} {x} {x // 2} {x + 5} {x // 2 + 3} {frame} {int(lost)} "
            f'{int(occluded)} {x % 2} "{LABELS[track]}"'
        )
    p = tmp_path_factory.mktemp("gen") / "annotations.txt"
    p.write_text("\n".join(lines) + "\n")
    got = [
        (t.track_id, t.segment, t.frames.tolist(), t.xy_px.tolist())
        for t in read_sdd_annotations(p)
    ]
    assert got == _generator_segments(p)


def test_box_overhanging_the_border_is_fine(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    p = tmp_path / "annotations.txt"
    p.write_text(f'0 {W - 4} {H - 4} {W + 3} {H + 3} 0 0 0 0 "Car"\n')  # centre inside
    with caplog.at_level(logging.WARNING, logger="trailblazer.io.sdd"):
        assert len(read_sdd_annotations(p, image_size=(W, H))) == 1
    assert not caplog.records


def test_centre_just_outside_warns_and_is_kept(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    p = tmp_path / "annotations.txt"
    p.write_text(f'0 1 1 3 3 0 0 0 0 "Car"\n0 {W - 2} 2 {W + 6} 6 1 0 0 0 "Car"\n')
    with caplog.at_level(logging.WARNING, logger="trailblazer.io.sdd"):
        (track,) = read_sdd_annotations(p, image_size=(W, H))
    assert track.xy_px.tolist() == [[2.0, 2.0], [W + 2.0, 4.0]]
    assert "just outside" in caplog.text and "line 2" in caplog.text


def test_lost_boxes_are_not_checked(tmp_path: Path) -> None:
    p = tmp_path / "annotations.txt"
    p.write_text(f'0 1 1 3 3 0 0 0 0 "Car"\n0 {W * 9} 2 {W * 9 + 4} 6 1 1 0 0 "Car"\n')
    assert len(read_sdd_annotations(p, image_size=(W, H))) == 1


# ------------------------------------------------------------------------------ scales
def test_read_scales(sdd_root: Path) -> None:
    scales = read_sdd_scales(sdd_root / "estimated_scales.yaml")
    assert scales[("gates", "video1")] == (0.05, 1.0)
    assert scales[("gates", "video10")] == (0.04, 0.5)
    assert scales[("quad", "other")] == (0.04, 0.0)  # "4e-2": YAML 1.1 reads it as a string
    assert scales[("bookstore", "video0")] == (0.038, 1.0)
    m, c = scales[("quad", "video0")]
    assert m == 0.03 and math.isnan(c)  # no certainty given
    assert len(scales) == 5


# ------------------------------------------------------------------------------ videos
def test_list_videos_sorted(sdd_root: Path) -> None:
    assert list_sdd_videos(sdd_root) == [
        ("gates", "video1", sdd_root / "gates" / "video1"),
        ("gates", "video10", sdd_root / "gates" / "video10"),
        ("quad", "video0", sdd_root / "quad" / "video0"),
    ]


def test_read_video(sdd_root: Path) -> None:
    folder = sdd_root / "gates" / "video1"
    v = read_sdd_video(folder, sdd_root / "estimated_scales.yaml", labels=["Biker"])
    assert (v.scene, v.video, v.folder) == ("gates", "video1", folder)
    assert v.image.shape == (H, W, 3) and v.image.dtype == np.uint8
    assert np.median(np.abs(v.image.astype(int) - _image(1))) <= 3  # a JPEG of it
    assert (v.m_per_px, v.scale_certainty) == (0.05, 1.0)
    assert [(t.track_id, t.segment) for t in v.tracks] == [(3, 1), (3, 2)]
    same = read_sdd_video(folder, read_sdd_scales(sdd_root / "estimated_scales.yaml"))
    assert len(same.tracks) == 3


def test_raster_grid(sdd_root: Path) -> None:
    v = read_sdd_video(sdd_root / "gates" / "video10", sdd_root / "estimated_scales.yaml")
    r = v.raster()
    assert r.band_names == ("red", "green", "blue")
    assert r.data.shape == (3, H, W) and r.data.dtype == np.float32
    np.testing.assert_array_equal(r.data, np.moveaxis(v.image, -1, 0) / np.float32(255))
    g = r.grid
    assert g.shape == (H, W)
    assert g.res == pytest.approx((0.04, 0.04))
    assert g.cell_size_m == pytest.approx((0.04, 0.04))
    assert g.bounds == pytest.approx((0.0, -H * 0.04, W * 0.04, 0.0))
    assert g.is_north_up and not g.crs.is_geographic and g.crs.to_epsg() is None
    # pixel (row, col) corner -> (col * s, -row * s); track pixels -> metres likewise
    xy = v.tracks[0].xy_px
    x, y = g.xy(xy[:, 1], xy[:, 0], offset="ul")
    np.testing.assert_allclose(np.c_[x, y], np.c_[xy[:, 0] * 0.04, -xy[:, 1] * 0.04])
    assert [int(a) for a in g.rowcol(0.04 * 5.5, -0.04 * 2.5)] == [2, 5]
    assert "CC BY-NC-SA" in r.tags["licence"]


def test_read_sdd_all_and_by_scene(sdd_root: Path) -> None:
    videos = read_sdd(sdd_root)
    assert [(v.scene, v.video) for v in videos] == [
        ("gates", "video1"),
        ("gates", "video10"),
        ("quad", "video0"),
    ]
    assert [len(v.tracks) for v in videos] == [3, 1, 1]
    quad = read_sdd(sdd_root, scenes=["quad"], labels=["Cart"])
    assert [(v.scene, v.video, len(v.tracks)) for v in quad] == [("quad", "video0", 1)]
    assert quad[0].tracks[0].xy_px.tolist() == [[35.0, 25.0]]
    assert math.isnan(quad[0].scale_certainty)
    with pytest.raises(InputError, match="the scenes are gates, quad"):
        read_sdd(sdd_root, scenes=["gates", "coupa"])


# ----------------------------------------------------------------------------- real data
@pytest.mark.shared_data
def test_real_sdd(shared_data: Path) -> None:
    root = shared_data / "sdd"
    videos = read_sdd(root)
    assert len(videos) == 21
    assert sorted({v.scene for v in videos}) == ["gates", "hyang", "little", "nexus", "quad"]
    raw = yaml.safe_load((root / "estimated_scales.yaml").read_text())
    for v in videos:
        entry = raw[v.scene][v.video]
        assert (v.m_per_px, v.scale_certainty) == (entry["scale"], entry["certainty"])
        h, w = v.image.shape[:2]
        assert v.tracks, f"{v.scene}/{v.video} has no track"
        for t in v.tracks:
            assert t.label in LABELS and t.segment >= 1 and len(t) >= 1
            assert np.all(np.diff(t.frames) > 0)
            x, y = t.xy_px[:, 0], t.xy_px[:, 1]
            assert np.all((x >= 0) & (x <= w) & (y >= 0) & (y <= h)), (v.scene, v.video, t.track_id)
    assert sum(len(v.tracks) for v in videos) == 1060
    assert {v.video for v in videos if v.scale_certainty == 0.0} == {"video13", "video14"}
    # one whole video against the instance generator's own loop
    small = root / "quad" / "video3" / "annotations.txt"
    got = [
        (t.track_id, t.segment, t.frames.tolist(), t.xy_px.tolist())
        for t in read_sdd_annotations(small)
    ]
    assert got == _generator_segments(small)
    r = videos[-1].raster()
    assert r.grid.shape == videos[-1].image.shape[:2]
    assert r.grid.res == pytest.approx((videos[-1].m_per_px,) * 2)


def test_root_with_only_other_files_is_refused(tmp_path: Path) -> None:
    (tmp_path / "estimated_scales.yaml").write_text(SCALES)
    with pytest.raises(InputFileError, match="no SDD video here"):
        read_sdd(tmp_path)
