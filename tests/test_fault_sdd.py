"""Fault suite of the Stanford Drone Dataset reader: every damaged input it names.

Each fault of :mod:`trailblazer.io.sdd` is written into a hand-made copy in ``tmp_path`` (a
tiny JPEG, a few annotation lines, a small scale file; the real files are CC BY-NC-SA and
never copied) and must raise an :class:`~trailblazer.errors.InputFileError` naming the file,
the line and the value, or an :class:`~trailblazer.errors.InputError` for a bad argument.
Hypothesis then flips, cuts and replaces bytes of good files: every case must read or raise
a :class:`~trailblazer.errors.TrailblazerError` naming the file, within the ``no_hang`` guard.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from trailblazer.errors import InputError, InputFileError, TrailblazerError
from trailblazer.io.sdd import (
    list_sdd_videos,
    read_sdd,
    read_sdd_annotations,
    read_sdd_scales,
    read_sdd_video,
)

pytestmark = pytest.mark.fault

_Guard = Callable[[], contextlib.AbstractContextManager[None]]

W, H = 40, 30
GOOD = [
    '0 10 10 14 14 0 0 0 0 "Pedestrian"',
    '0 11 10 15 14 1 0 0 1 "Pedestrian"',
    '1 20 5 24 9 0 0 0 0 "Biker"',
    '1 21 5 25 9 1 1 0 0 "Biker"',
    '0 12 10 16 14 2 0 1 0 "Pedestrian"',
]
SCALES = "gates:\n   video1:\n      scale: 0.05\n      certainty: 1.0\n"


def _settings(examples: int) -> settings:
    return settings(settings.get_profile("fault"), max_examples=examples)


def _copy(root: Path, lines: list[str] | None = None, scales: str = SCALES) -> Path:
    """A one-video copy ``root/gates/video1`` with ``lines`` (default GOOD); returns the folder."""
    folder = root / "gates" / "video1"
    folder.mkdir(parents=True)
    Image.fromarray(np.full((H, W, 3), 120, np.uint8)).save(folder / "reference.jpg")
    (folder / "annotations.txt").write_text("\n".join(GOOD if lines is None else lines) + "\n")
    (root / "estimated_scales.yaml").write_text(scales)
    return folder


def _raises(path: Path, call: Callable[[], object], *needles: str) -> InputFileError:
    with pytest.raises(InputFileError) as info:
        call()
    exc = info.value
    assert exc.path == str(path), f"names {exc.path}, not {path}"
    for needle in needles:
        assert needle in str(exc), f"{needle!r} not in: {exc}"
    return exc


def test_good_copy_reads(tmp_path: Path) -> None:
    folder = _copy(tmp_path)
    video = read_sdd_video(folder, tmp_path / "estimated_scales.yaml")
    assert [(t.track_id, t.segment, len(t)) for t in video.tracks] == [(0, 1, 3), (1, 1, 1)]


# ----------------------------------------------------------------- malformed annotation lines
#: (line number, replacement text, what the message must say)
BAD_LINES = [
    (3, '1 20 5 24 9 0 0 0 0 "Biker" 7', "11 fields"),
    (3, "1 20 5 24 9 0 0 0", "8 fields"),
    (1, '0 10 10 14 14 0 0 0 0 "Pedestrian" extra', "11 fields"),
    (3, '1 20 5 24 9 0 0 0 0 "Bik er"', "11 fields"),
    (3, 'x 20 5 24 9 0 0 0 0 "Biker"', "track_id is 'x', not an integer"),
    (3, '1.5 20 5 24 9 0 0 0 0 "Biker"', "track_id is '1.5', not an integer"),
    (3, '99999999999999999999 20 5 24 9 0 0 0 0 "Biker"', "not an integer"),
    (3, '1 20 5 24 9 0.5 0 0 0 "Biker"', "frame is '0.5', not an integer"),
    (3, '1 20 5 24 9 0 True 0 0 "Biker"', "lost is 'True', not an integer"),
    (3, '1 abc 5 24 9 0 0 0 0 "Biker"', "xmin is 'abc', not a finite number"),
    (3, '1 20 5 24 nan 0 0 0 0 "Biker"', "ymax is 'nan'"),
    (3, '1 20 5 inf 9 0 0 0 0 "Biker"', "xmax is 'inf'"),
    (3, '1 20 5 24 9 0 2 0 0 "Biker"', "lost is 2, not 0 or 1"),
    (3, '1 20 5 24 9 0 0 -1 0 "Biker"', "occluded is -1, not 0 or 1"),
    (3, '1 20 5 24 9 0 0 0 3 "Biker"', "generated is 3, not 0 or 1"),
    (3, '1 24 5 20 9 0 0 0 0 "Biker"', "xmax 20 is less than xmin 24"),
    (3, '1 20 9 24 5 0 0 0 0 "Biker"', "ymax 5 is less than ymin 9"),
    (3, '1 20 5 24 9 -1 0 0 0 "Biker"', "frame is -1: it must not be negative"),
    (3, '-1 20 5 24 9 0 0 0 0 "Biker"', "track_id is -1: it must not be negative"),
    (3, '1 20 5 24 9 0 0 0 0 "Dog"', "unknown label '\"Dog\"'"),
    (3, '1 20 5 24 9 0 0 0 0 "biker"', "the labels are Pedestrian, Biker"),
    (3, '1 20 5 24 9 0 0 0 0 ""', "unknown label"),
    (4, '1 21 5 25 9 1 1 0 0 "Skater"', "track 1 is a Skater here but a Biker on line 3"),
    (
        4,
        '1 21 5 25 9 0 1 0 0 "Biker"',
        "frame 0 of track 1 does not come after its frame 0 on line 3",
    ),
    (
        5,
        '0 12 10 16 14 0 0 1 0 "Pedestrian"',
        "frame 0 of track 0 does not come after its frame 1 on line 2",
    ),
    (3, '1 200 5 204 9 0 0 0 0 "Biker"', "box centre (202, 7) lies outside the 40 x 30"),
    (3, '1 -30 -30 -20 -20 0 0 0 0 "Biker"', "lies outside"),
    (3, '1 20 5 24 9 0 0 0 0 "Biker\x00"', "control byte 0x00"),
    (3, '1 20 5 24 9 0 0\r0 0 "Biker"', "control byte 0x0d"),
    (3, '1 20 5 24 9 0 0 0 0 "Biker"\x1b[2J', "control byte 0x1b"),
]


@pytest.mark.parametrize(("line", "text", "needle"), BAD_LINES)
def test_malformed_line(tmp_path: Path, line: int, text: str, needle: str) -> None:
    lines = list(GOOD)
    lines[line - 1] = text
    folder = _copy(tmp_path, lines)
    ann = folder / "annotations.txt"
    scales = tmp_path / "estimated_scales.yaml"
    _raises(ann, lambda: read_sdd_video(folder, scales), f"line {line}: ", needle)
    _raises(ann, lambda: read_sdd(tmp_path), f"line {line}: ")
    if "outside" not in needle:  # the image is needed to see a box off it
        _raises(ann, lambda: read_sdd_annotations(ann), f"line {line}: ", needle)


def test_line_numbers_count_blank_lines(tmp_path: Path) -> None:
    lines = ["", *GOOD[:2], "", "   ", '1 20 5 24 9 0 9 0 0 "Biker"']
    folder = _copy(tmp_path, lines)
    ann = folder / "annotations.txt"
    exc = _raises(ann, lambda: read_sdd_annotations(ann), "line 6: lost is 9, not 0 or 1")
    assert "'1 20 5 24 9 0 9 0 0 \"Biker\"'" in str(exc)  # the line itself


def test_a_byte_order_mark_is_read_past(tmp_path: Path) -> None:
    """An editor's UTF-8 byte order mark read as "track_id is '\u00ef\u00bb\u00bf0'"."""
    folder = _copy(tmp_path)
    ann = folder / "annotations.txt"
    plain = read_sdd_annotations(ann)
    ann.write_bytes(b"\xef\xbb\xbf" + ann.read_bytes())
    marked = read_sdd_annotations(ann)
    assert [len(t) for t in marked] == [len(t) for t in plain]
    assert all(np.array_equal(a.xy_px, b.xy_px) for a, b in zip(marked, plain, strict=True))
    ann.write_bytes(b"\xef\xbb\xbf" + b'x 20 5 24 9 0 0 0 0 "Biker"\n')
    _raises(ann, lambda: read_sdd_annotations(ann), "line 1: track_id is 'x', not an integer")


@pytest.mark.parametrize("content", [b"", b"\n\n", b"  \r\n\t\n"])
def test_empty_annotations(tmp_path: Path, content: bytes) -> None:
    folder = _copy(tmp_path)
    ann = folder / "annotations.txt"
    ann.write_bytes(content)
    _raises(ann, lambda: read_sdd_annotations(ann), "empty")
    _raises(ann, lambda: read_sdd(tmp_path), "empty")


def test_annotations_missing(tmp_path: Path) -> None:
    folder = _copy(tmp_path)
    ann = folder / "annotations.txt"
    ann.unlink()
    _raises(ann, lambda: read_sdd_video(folder, tmp_path / "estimated_scales.yaml"), "not found")
    _raises(ann, lambda: read_sdd_annotations(ann), "not found")
    ann.mkdir()
    _raises(ann, lambda: read_sdd_annotations(ann), "not a file")


# ---------------------------------------------------------------------------- the image
@pytest.mark.parametrize(
    ("damage", "needle"),
    [
        ("missing", "reference image not found"),
        ("folder", "not a file"),
        ("empty", "not a readable image"),
        ("text", "not a readable image"),
        ("truncated", "not a readable image"),
    ],
)
def test_bad_reference_image(tmp_path: Path, damage: str, needle: str) -> None:
    folder = _copy(tmp_path)
    jpg = folder / "reference.jpg"
    good = jpg.read_bytes()
    jpg.unlink()
    if damage == "folder":
        jpg.mkdir()
    elif damage == "empty":
        jpg.write_bytes(b"")
    elif damage == "text":
        jpg.write_text("not a picture\n")
    elif damage == "truncated":
        jpg.write_bytes(good[: len(good) // 2])
    _raises(jpg, lambda: read_sdd_video(folder, tmp_path / "estimated_scales.yaml"), needle)
    _raises(jpg, lambda: read_sdd(tmp_path), needle)


# ---------------------------------------------------------------------------- the scales
#: (scale file text, line named or None, what the message must say)
BAD_SCALES = [
    ("gates: [video1\n", "line 2", "not valid YAML"),
    ("gates:\n  video1: {scale: 0.05\n", "line 3", "not valid YAML"),
    ("- gates\n- quad\n", "line 1", "expected a mapping scene -> video"),
    ("gates: 3\n", "line 1", "scene 'gates' must map videos"),
    ("gates:\n   video1: 0.05\n", "line 2", "gates/video1 must be a mapping"),
    ("gates:\n   video1:\n      certainty: 1.0\n", "line 3", "gates/video1 has no 'scale'"),
    ("gates:\n   video1:\n      scale: 0\n", "line 3", "is '0': it must be a positive finite"),
    ("gates:\n   video1:\n      scale: -0.04\n", "line 3", "is '-0.04'"),
    ("gates:\n   video1:\n      scale: .nan\n", "line 3", "is '.nan'"),
    ("gates:\n   video1:\n      scale: .inf\n", "line 3", "is '.inf'"),
    ("gates:\n   video1:\n      scale: abc\n", "line 3", "is 'abc', not a number"),
    ("gates:\n   video1:\n      scale: true\n", "line 3", "is 'true', not a number"),
    ("gates:\n   video1:\n      scale:\n", "line 3", "has no value"),
    ("gates:\n   video1:\n      scale: [1, 2]\n", "line 3", "not a list or mapping"),
    ("gates:\n   video1: {scale: 0.05, certainty: 1.5}\n", "line 2", "within [0, 1]"),
    ("gates:\n   video1: {scale: 0.05, certainty: no}\n", "line 2", "not a number"),
    ("gates:\n   video1: {scale: 0.05}\n   video1: {scale: 0.04}\n", "line 3", "twice"),
    ("gates:\n   video1: {scale: 0.05}\ngates:\n   video2: {scale: 0.04}\n", "line 3", "twice"),
    ("[gates, quad]: {video1: {scale: 0.05}}\n", "line 1", "plain name"),
    ("", None, "the scale file is empty"),
    ("# nothing here\n", None, "the scale file is empty"),
    ("[" * 5000 + "]" * 5000, None, "nested too deeply"),
]


@pytest.mark.parametrize(("text", "line", "needle"), BAD_SCALES)
def test_bad_scale_file(tmp_path: Path, text: str, line: str | None, needle: str) -> None:
    _copy(tmp_path, scales=text)
    yml = tmp_path / "estimated_scales.yaml"
    needles = (needle,) if line is None else (f"{line}: ", needle)
    _raises(yml, lambda: read_sdd_scales(yml), *needles)
    _raises(yml, lambda: read_sdd(tmp_path), *needles)


def test_scale_file_not_utf8(tmp_path: Path) -> None:
    _copy(tmp_path)
    yml = tmp_path / "estimated_scales.yaml"
    yml.write_bytes(b"gates:\n   video1: {scale: 0.05}\n\xff\xfe\n")
    _raises(yml, lambda: read_sdd_scales(yml), "not UTF-8")


def test_scale_file_missing(tmp_path: Path) -> None:
    _copy(tmp_path)
    yml = tmp_path / "estimated_scales.yaml"
    yml.unlink()
    _raises(yml, lambda: read_sdd(tmp_path), "scale file not found")
    _raises(yml, lambda: read_sdd_video(tmp_path / "gates" / "video1", yml), "not found")
    yml.mkdir()
    _raises(yml, lambda: read_sdd_scales(yml), "not a file")


def test_scale_missing_for_a_video(tmp_path: Path) -> None:
    folder = _copy(tmp_path, scales="gates:\n   video2: {scale: 0.05, certainty: 1}\n")
    yml = tmp_path / "estimated_scales.yaml"
    _raises(yml, lambda: read_sdd(tmp_path), "no scale for gates/video1", str(yml))
    _raises(yml, lambda: read_sdd_video(folder, yml), "no scale for gates/video1")
    _raises(folder, lambda: read_sdd_video(folder, {}), "no scale for gates/video1 in the given")


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_scale_given_as_a_mapping(tmp_path: Path, scale: float) -> None:
    folder = _copy(tmp_path)
    with pytest.raises(InputError, match="positive finite"):
        read_sdd_video(folder, {("gates", "video1"): (scale, 1.0)})


# ------------------------------------------------------------------------ roots and options
def test_empty_root(tmp_path: Path) -> None:
    (tmp_path / "estimated_scales.yaml").write_text(SCALES)
    (tmp_path / "gates" / "video1").mkdir(parents=True)  # a video folder without annotations
    _raises(tmp_path, lambda: read_sdd(tmp_path), "no SDD video here")
    _raises(tmp_path, lambda: list_sdd_videos(tmp_path), "no SDD video here")


def test_root_missing_or_a_file(tmp_path: Path) -> None:
    _raises(tmp_path / "nope", lambda: read_sdd(tmp_path / "nope"), "SDD folder not found")
    (tmp_path / "file").write_text("x")
    _raises(tmp_path / "file", lambda: read_sdd(tmp_path / "file"), "not a folder")


def test_video_folder_missing(tmp_path: Path) -> None:
    _copy(tmp_path)
    gone = tmp_path / "gates" / "video9"
    scales = {("gates", "video9"): (0.05, 1.0)}
    _raises(gone, lambda: read_sdd_video(gone, scales), "SDD video folder not found")


def test_unknown_scene_and_label(tmp_path: Path) -> None:
    _copy(tmp_path)
    with pytest.raises(InputError, match=r"'coupa' not in .*: the scenes are gates"):
        read_sdd(tmp_path, scenes=["coupa"])
    with pytest.raises(InputError, match="the scenes are gates"):
        read_sdd(tmp_path, scenes=[])
    with pytest.raises(InputError, match="the labels are Pedestrian, Biker, Skater, Car"):
        read_sdd(tmp_path, labels=["Robot"])
    with pytest.raises(InputError, match="the labels are"):
        read_sdd_video(tmp_path / "gates" / "video1", {}, labels=["pedestrian"])


# -------------------------------------------------------------------------------- fuzzing
def _contract(no_hang: _Guard, path: Path, call: Callable[[], object]) -> None:
    """``call`` returns, or raises a TrailblazerError naming ``path``; nothing else."""
    with no_hang():
        try:
            call()
        except TrailblazerError as exc:
            assert path.name in str(exc), f"message does not name the file: {exc}"


def _good_bytes() -> bytes:
    return ("\n".join(GOOD) + "\n").encode()


#: Bytes to overwrite: (where, as a share of the length; the new byte value).
_Flips = list[tuple[float, int]]


def _flips(most: int) -> st.SearchStrategy[_Flips]:
    """Up to ``most`` byte overwrites."""
    return st.lists(
        st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), max_size=most
    )


def _flipped(raw: bytes, flips: _Flips) -> bytes:
    """``raw`` with the bytes of ``flips`` overwritten."""
    out = bytearray(raw)
    for at, value in flips:
        out[int(at * len(out))] = value
    return bytes(out)


@_settings(150)
@given(flips=_flips(6))
def test_flipped_annotation_bytes(
    no_hang: _Guard, tmp_path_factory: pytest.TempPathFactory, flips: _Flips
) -> None:
    folder = _copy(tmp_path_factory.mktemp("flip"))
    ann = folder / "annotations.txt"
    ann.write_bytes(_flipped(_good_bytes(), flips))
    _contract(no_hang, ann, lambda: read_sdd_video(folder, {("gates", "video1"): (0.05, 1.0)}))


@_settings(60)
@given(cut=st.floats(0, 1))
def test_truncated_annotations(
    no_hang: _Guard, tmp_path_factory: pytest.TempPathFactory, cut: float
) -> None:
    folder = _copy(tmp_path_factory.mktemp("cut"))
    ann = folder / "annotations.txt"
    raw = _good_bytes()
    ann.write_bytes(raw[: int(cut * len(raw))])
    _contract(no_hang, ann, lambda: read_sdd_annotations(ann, image_size=(W, H)))


_TOKENS = st.sampled_from(
    ["0", "1", "-1", "2", "7", "1e9", "0x10", "nan", "inf", '"Biker"', '"Car"', "Biker", '"',
     "", " ", "  ", "\t", "\n", "\r\n", "é", "\x00", "#", ",", "99999999999999999999"]
)  # fmt: skip


@_settings(150)
@given(tokens=st.lists(_TOKENS, max_size=60))
def test_random_annotation_tokens(
    no_hang: _Guard, tmp_path_factory: pytest.TempPathFactory, tokens: list[str]
) -> None:
    folder = _copy(tmp_path_factory.mktemp("tok"))
    ann = folder / "annotations.txt"
    ann.write_bytes(" ".join(tokens).encode())
    _contract(no_hang, ann, lambda: read_sdd_annotations(ann, image_size=(W, H)))


@_settings(100)
@given(flips=_flips(4))
def test_flipped_scale_bytes(
    no_hang: _Guard, tmp_path_factory: pytest.TempPathFactory, flips: _Flips
) -> None:
    root = tmp_path_factory.mktemp("yaml")
    _copy(root)
    yml = root / "estimated_scales.yaml"
    yml.write_bytes(_flipped(SCALES.encode(), flips))
    _contract(no_hang, yml, lambda: read_sdd_scales(yml))


@_settings(40)
@given(data=st.binary(max_size=400))
def test_random_image_bytes(
    no_hang: _Guard, tmp_path_factory: pytest.TempPathFactory, data: bytes
) -> None:
    folder = _copy(tmp_path_factory.mktemp("jpg"))
    jpg = folder / "reference.jpg"
    jpg.write_bytes(data)
    _contract(no_hang, jpg, lambda: read_sdd_video(folder, {("gates", "video1"): (0.05, 1.0)}))
