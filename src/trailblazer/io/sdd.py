"""Read the Stanford Drone Dataset (SDD): reference images, agent tracks and scales.

The dataset (Robicquet et al., ECCV 2016, as republished by OpenTraj) lays out one folder
per video::

    <root>/estimated_scales.yaml           scene -> video -> {scale: m/px, certainty: 0-1}
    <root>/<scene>/<video>/reference.jpg   one RGB frame of the fixed camera
    <root>/<scene>/<video>/annotations.txt one line per agent per frame (30 fps)

An annotation line is ``track_id xmin ymin xmax ymax frame lost occluded generated "Label"``,
separated by spaces, in pixels of ``reference.jpg`` (x = column, y = row); ``lost = 1`` means
the agent is out of view in that frame.

Tracks and segments
-------------------
A track id is split into *segments* exactly as the published instance generator does
(omron-sinicx/planning-datasets, ``planning_datasets_utils/SDD.py``): for each track id in
order of first appearance, its rows in file order are cut into the runs of consecutive rows
with ``lost == 0`` (``scipy.ndimage.label(lost == 0)``); each run is one :class:`SDDTrack`
numbered 1, 2, ... within its track. Occluded and interpolated (``generated``) rows stay in.
The runs are found for all tracks at once (a stable sort by track, then the run starts and
ends as array positions), not by one ``label`` call per track; the tests check both agree. A label
selection drops tracks after the split, so segment numbers stay those of the whole file.

Parsing
-------
The whole file is read as bytes; numpy counts the whitespace-separated fields of every line
(so a malformed line is named by its 1-based number, blank lines included), then pandas'
C parser reads the columns (``sep=r"\\s+"``, quotes kept, no NaN guessing) and every check is
a vectorised comparison; Python loops run only over distinct labels and over the
segments made. Reading all 21 videos of the shared copy (745,391 lines; 987 track ids,
1,060 segments, 435,213 visible rows; 21 JPEGs of about 1400 x 1900 pixels) with
:func:`read_sdd` takes 0.8-1.0 s on the 2-core development machine (about 0.6 s parsing
annotations, 0.25 s decoding images), plus about 0.4 s importing pandas on first use.
Peak memory while parsing is about 14 bytes per byte of ``annotations.txt``. In that copy
98 % of the visible rows are interpolated (``generated = 1``) and 6.5 % occluded; lost frames
cut 85 track ids into 2-4 segments, 15 ids are never visible, and no segment skips a frame.

Rules the reader enforces (each breach is an :class:`~trailblazer.errors.InputFileError`
naming the file, the line and the value):

* exactly 10 fields per non-blank line; track id, frame, lost, occluded and generated are
  integers (``3.0`` counts as 3); track id and frame are non-negative; the box corners are
  finite numbers (decimals are accepted, as some exports write them); lost, occluded and
  generated are 0 or 1; ``xmin <= xmax`` and ``ymin <= ymax``; the label is one of
  :data:`LABELS`, quoted or not; a track keeps one label; its frames rise in file order;
* a box may touch or overhang the image border (nexus/video10 has 347 boxes reaching past
  the right edge). A visible box whose centre lies outside the image is logged as a warning
  when it is within the box's own width (height) of the edge, and is an error when it lies
  further out: such a box belongs to another image or a damaged line. Lost rows are not
  checked (they are never returned).

Scales: ``estimated_scales.yaml`` gives metres per pixel (a positive finite number) and a
certainty in [0, 1] (0 for hyang/video13 and video14, whose scale is a guess; NaN here where
an entry gives none).

The files are licensed CC BY-NC-SA 3.0: read them where they lie; never copy them, or crops
of them, into a project that does not carry that licence.

Examples
--------
>>> import tempfile, pathlib
>>> lines = ['7 10 20 14 24 0 0 0 0 "Biker"', '7 12 20 16 24 1 1 0 1 "Biker"',
...          '7 14 20 18 24 2 0 1 0 "Biker"']
>>> with tempfile.TemporaryDirectory() as d:
...     p = pathlib.Path(d) / "annotations.txt"
...     _ = p.write_text("\\n".join(lines) + "\\n")
...     tracks = read_sdd_annotations(p)
>>> [(t.track_id, t.segment, t.label, t.frames.tolist()) for t in tracks]
[(7, 1, 'Biker', [0]), (7, 2, 'Biker', [2])]
>>> tracks[1].xy_px.tolist()
[[16.0, 22.0]]
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from affine import Affine

from trailblazer.errors import InputError, InputFileError
from trailblazer.grid import GridSpec, parse_crs
from trailblazer.io.reading import read_input_bytes
from trailblazer.raster import Raster
from trailblazer.resources import check_memory

__all__ = [
    "LABELS",
    "SDD_CRS_WKT",
    "SDD_PARSE_BYTES_PER_BYTE",
    "SDDTrack",
    "SDDVideo",
    "list_sdd_videos",
    "read_sdd",
    "read_sdd_annotations",
    "read_sdd_scales",
    "read_sdd_video",
]

log = logging.getLogger(__name__)

#: The agent classes of the dataset, in the instance generator's order (its label codes 0-5).
LABELS = ("Pedestrian", "Biker", "Skater", "Car", "Cart", "Bus")

#: The local engineering CRS of an SDD image raster: x east, y north, in metres, origin at
#: the image's top-left corner. It is not tied to the Earth: transforming it to any other CRS
#: (``GridSpec.lonlat``, reprojection) raises a CRSError, as it should.
SDD_CRS_WKT = (
    'ENGCRS["SDD reference image",'
    'EDATUM["Stanford Drone Dataset reference image, top-left corner"],'
    "CS[Cartesian,2],"
    'AXIS["easting (X)",east,ORDER[1],LENGTHUNIT["metre",1]],'
    'AXIS["northing (Y)",north,ORDER[2],LENGTHUNIT["metre",1]]]'
)

#: Peak memory parsing an annotation file takes per byte of the file (measured about 14 on the
#: shared copy; a file that would need more than is available is refused before it is read).
SDD_PARSE_BYTES_PER_BYTE = 16

#: Largest scale file read, bytes (the real one is 2 kB; anything this large is not one).
MAX_SCALES_BYTES = 16 * 2**20

_SCALES_NAME = "estimated_scales.yaml"
_IMAGE_NAME = "reference.jpg"
_ANNOTATIONS_NAME = "annotations.txt"
#: The UTF-8 byte order mark some editors put first (it read as "track_id is 'ï»¿0'").
_BOM = b"\xef\xbb\xbf"
_COLUMNS = tuple("track_id xmin ymin xmax ymax frame lost occluded generated label".split())
_INT_COLUMNS = ("track_id", "frame", "lost", "occluded", "generated")
_BOX_COLUMNS = ("xmin", "ymin", "xmax", "ymax")
_FIX = "fix or remove the line, or restore the file from the dataset"
#: Integers beyond this are not exact in float64; no SDD id or frame comes near it.
_MAX_INT = 2**53


@dataclass(frozen=True, eq=False)
class SDDTrack:
    """One visible run of one agent (a segment of a track).

    Attributes
    ----------
    track_id : int
        The agent's id in ``annotations.txt``.
    segment : int
        1-based number of this visible run within the track (a lost frame ends a run).
    label : str
        One of :data:`LABELS`.
    frames : ndarray of int64, shape (N,)
        Video frame numbers (30 fps) of the run, ascending.
    xy_px : ndarray of float64, shape (N, 2)
        Box centres ``((xmin + xmax) / 2, (ymin + ymax) / 2)`` in pixels of the reference
        image: x = column, y = row (down). ``SDDVideo.raster().grid.xy(y, x, offset="ul")``
        turns them into the raster's metres.
    """

    track_id: int
    segment: int
    label: str
    frames: np.ndarray
    xy_px: np.ndarray

    def __len__(self) -> int:
        return int(self.frames.shape[0])


@dataclass(frozen=True, eq=False)
class SDDVideo:
    """The reference image, scale and tracks of one SDD video.

    Attributes
    ----------
    scene, video : str
        E.g. ``"gates"``, ``"video2"``.
    folder : Path
        The folder holding ``reference.jpg`` and ``annotations.txt``.
    image : ndarray of uint8, shape (H, W, 3)
        RGB of ``reference.jpg`` (converted to RGB whatever its mode).
    m_per_px : float
        Metres per pixel, from ``estimated_scales.yaml``.
    scale_certainty : float
        The scale's certainty in [0, 1] (NaN where the scale file gives none).
    tracks : tuple of SDDTrack
        Every segment, by track in order of first appearance, then by segment number.
    """

    scene: str
    video: str
    folder: Path
    image: np.ndarray
    m_per_px: float
    scale_certainty: float
    tracks: tuple[SDDTrack, ...]

    def raster(self) -> Raster:
        """The reference image as a raster of cell size :attr:`m_per_px`.

        Returns
        -------
        Raster
            Bands ``red``, ``green``, ``blue``: float32 in [0, 1] (value / 255), shape
            (3, H, W), on a north-up grid in the local engineering CRS :data:`SDD_CRS_WKT`
            (metres, not georeferenced): pixel ``(row, col)`` has its upper-left corner at
            ``x = col * m_per_px``, ``y = -row * m_per_px``, so the image's top edge is
            ``y = 0`` and the grid's bounds are ``(0, -H * m_per_px, W * m_per_px, 0)``.
            Tags name the scene, the video, the scale and the data's licence.

        Raises
        ------
        ResourceError
            If the float32 copy would not fit in the available memory.
        """
        h, w = self.image.shape[:2]
        check_memory(
            4.0 * 3 * h * w,
            f"the {w} x {h} raster of SDD {self.scene}/{self.video}",
            "free memory",
        )
        s = float(self.m_per_px)
        grid = GridSpec(parse_crs(SDD_CRS_WKT), Affine(s, 0.0, 0.0, 0.0, -s, 0.0), (h, w))
        data = np.moveaxis(self.image, -1, 0).astype(np.float32)
        data /= np.float32(255.0)
        tags = {
            "source": f"Stanford Drone Dataset {self.scene}/{self.video} reference.jpg",
            "m_per_px": repr(s),
            "scale_certainty": repr(float(self.scale_certainty)),
            "licence": "CC BY-NC-SA 3.0 (Stanford Drone Dataset): non-commercial, share alike",
        }
        return Raster(data, grid, ("red", "green", "blue"), tags=tags)


# ---------------------------------------------------------------------------- labels
def _label_selection(labels: Sequence[str] | None) -> frozenset[str] | None:
    """The selected label names, None for all; InputError for unknown ones."""
    if labels is None:
        return None
    chosen = [labels] if isinstance(labels, str) else list(labels)
    if not chosen:
        raise InputError(f"no SDD label selected: choose one or more of {', '.join(LABELS)}")
    unknown = [v for v in chosen if v not in LABELS]
    if unknown:
        raise InputError(
            f"unknown SDD label(s) {', '.join(repr(v) for v in unknown)}: the labels are "
            f"{', '.join(LABELS)} (case matters)"
        )
    return frozenset(chosen)


# ---------------------------------------------------------------------------- scales
def _node_line(node: Any) -> int:
    return int(node.start_mark.line) + 1


def _scalar_text(node: Any, p: Path, what: str) -> str:
    import yaml

    if not isinstance(node, yaml.ScalarNode):
        raise InputFileError(
            p, f"line {_node_line(node)}: {what} must be a plain name, not a list or mapping"
        )
    return str(node.value)


def _number(node: Any, p: Path, what: str) -> float:
    """The float of a YAML scalar node (int, float or a numeric string); error otherwise."""
    import yaml

    line = _node_line(node)
    if not isinstance(node, yaml.ScalarNode):
        raise InputFileError(p, f"line {line}: {what} must be a number, not a list or mapping")
    value: Any = yaml.SafeLoader("").construct_object(node)
    if value is None:
        raise InputFileError(p, f"line {line}: {what} has no value: give a number")
    if isinstance(value, bool):
        raise InputFileError(p, f"line {line}: {what} is {node.value!r}, not a number")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InputFileError(p, f"line {line}: {what} is {node.value!r}, not a number") from None


def read_sdd_scales(path: str | os.PathLike[str]) -> dict[tuple[str, str], tuple[float, float]]:
    """Metres per pixel of every video in an ``estimated_scales.yaml``.

    Parameters
    ----------
    path : path-like
        A YAML mapping ``scene -> video -> {scale: m/px, certainty: 0-1}``.

    Returns
    -------
    dict
        ``(scene, video) -> (m_per_px, certainty)``; certainty is NaN where an entry has none.

    Raises
    ------
    InputFileError
        If the file is missing, not UTF-8 YAML, not a scene -> video -> entry mapping, names a
        scene or video twice, or an entry's scale is missing or not a positive finite number,
        or its certainty is not a number in [0, 1]. The message names the line.
    """
    import yaml

    p = Path(path)
    root = _compose_scales(_read_scales_text(p), p)
    shape = "a mapping scene -> video -> {scale: metres per pixel, certainty: 0-1}"
    if root is None:
        raise InputFileError(p, f"the scale file is empty: expected {shape}")
    if not isinstance(root, yaml.MappingNode):
        raise InputFileError(p, f"line {_node_line(root)}: expected {shape}")
    out: dict[tuple[str, str], tuple[float, float]] = {}
    scenes_seen: set[str] = set()
    for scene_node, videos in root.value:
        scene = _scalar_text(scene_node, p, "a scene")
        if scene in scenes_seen:
            raise InputFileError(p, f"line {_node_line(scene_node)}: scene {scene!r} appears twice")
        scenes_seen.add(scene)
        _add_scene_scales(out, scene, videos, p)
    return out


def _read_scales_text(p: Path) -> str:
    """The text of a scale file; InputFileError if missing, too large, unreadable or not UTF-8."""
    if not p.is_file():
        raise InputFileError(
            p,
            "SDD scale file not found: it is the dataset's estimated_scales.yaml, beside the "
            "scene folders"
            if not p.exists()
            else "not a file (expected the dataset's estimated_scales.yaml)",
        )
    try:
        size = p.stat().st_size
        if size > MAX_SCALES_BYTES:
            raise InputFileError(
                p, f"{size:,} bytes is far too large for an SDD scale file: it is not one"
            )
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError.not_utf8(p, "YAML scale file", exc) from None
    except OSError as exc:
        raise InputFileError.unreadable(p, exc) from exc


def _compose_scales(text: str, p: Path) -> Any:
    """The YAML node tree of a scale file's text (None if empty); InputFileError if not YAML."""
    import yaml

    try:
        return yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}: " if mark is not None else ""
        raise InputFileError(
            p, f"{where}not valid YAML ({exc.problem or exc.context}): repair the file"
        ) from None
    except RecursionError:
        raise InputFileError(p, "not valid YAML for a scale file (nested too deeply)") from None
    except yaml.YAMLError as exc:
        raise InputFileError(p, f"not valid YAML ({exc}): repair the file") from None


def _add_scene_scales(
    out: dict[tuple[str, str], tuple[float, float]], scene: str, videos: Any, p: Path
) -> None:
    """Add the ``(scene, video) -> (m_per_px, certainty)`` of one scene's node to ``out``."""
    import yaml

    if not isinstance(videos, yaml.MappingNode):
        raise InputFileError(
            p, f"line {_node_line(videos)}: scene {scene!r} must map videos to entries"
        )
    for video_node, entry in videos.value:
        video = _scalar_text(video_node, p, f"a video of scene {scene!r}")
        key = (scene, video)
        name = f"{scene}/{video}"
        if key in out:
            raise InputFileError(
                p, f"line {_node_line(video_node)}: {name} appears twice in scene {scene!r}"
            )
        out[key] = _scale_entry(entry, name, p)


def _scale_entry(entry: Any, name: str, p: Path) -> tuple[float, float]:
    """``(m_per_px, certainty)`` of one video's entry node (certainty NaN where none)."""
    import yaml

    if not isinstance(entry, yaml.MappingNode):
        raise InputFileError(
            p,
            f"line {_node_line(entry)}: {name} must be a mapping "
            "{scale: metres per pixel, certainty: 0-1}",
        )
    fields = {_scalar_text(k, p, f"a field of {name}"): v for k, v in entry.value}
    if "scale" not in fields:
        raise InputFileError(
            p, f"line {_node_line(entry)}: {name} has no 'scale' (metres per pixel)"
        )
    scale = _number(fields["scale"], p, f"the scale of {name}")
    if not (math.isfinite(scale) and scale > 0):
        raise InputFileError(
            p,
            f"line {_node_line(fields['scale'])}: the scale of {name} is "
            f"{fields['scale'].value!r}: it must be a positive finite number of metres "
            "per pixel",
        )
    certainty = math.nan
    if "certainty" in fields:
        certainty = _number(fields["certainty"], p, f"the certainty of {name}")
        if not 0.0 <= certainty <= 1.0:
            raise InputFileError(
                p,
                f"line {_node_line(fields['certainty'])}: the certainty of {name} is "
                f"{fields['certainty'].value!r}: it must lie within [0, 1]",
            )
    return scale, certainty


# ----------------------------------------------------------------------- annotations
@dataclass(frozen=True, eq=False)
class _Table:
    """The checked columns of an annotation file, one entry per non-blank line."""

    line: np.ndarray  # (R,) int64, 1-based line numbers
    track_id: np.ndarray  # (R,) int64
    box: np.ndarray  # (R, 4) float64 xmin, ymin, xmax, ymax
    frame: np.ndarray  # (R,) int64
    lost: np.ndarray  # (R,) bool
    label: np.ndarray  # (R,) int64 index into LABELS


def _line_text(raw: bytes, ends: np.ndarray, k: int) -> str:
    """Line ``k`` (0-based) of ``raw`` as text, shortened for a message."""
    start = int(ends[k - 1]) + 1 if k > 0 else 0
    text = raw[start : int(ends[k])].decode("latin-1").rstrip("\r\n")
    return repr(text if len(text) <= 100 else text[:100] + "...")


def _field_counts(raw: bytes, p: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per line: the end offset and the number of whitespace-separated fields."""
    b = np.frombuffer(raw, dtype=np.uint8)
    nl = np.flatnonzero(b == 10)
    ends = nl if b[-1] == 10 else np.append(nl, b.size)
    # Control bytes other than tab, LF and CR (NUL among them) mean a damaged file, and would
    # make pandas' tokenizer and this count disagree; so would a CR that ends no line.
    cr = b == 13
    cr[:-1] &= b[1:] != 10
    cr[-1] = False
    bad = ((b < 32) & (b != 9) & (b != 10) & (b != 13)) | (b == 127) | cr
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        k = int(np.searchsorted(ends, i))
        raise InputFileError(
            p,
            f"line {k + 1}: control byte 0x{b[i]:02x} in {_line_text(raw, ends, k)}: the file "
            f"is damaged or not an SDD annotation file; {_FIX}",
        )
    ws = (b == 32) | (b == 9) | (b == 10) | (b == 13)
    start = ~ws  # the first byte of each field
    start[1:] &= ws[:-1]
    line_starts = np.concatenate([np.zeros(1, dtype=np.int64), ends[:-1] + 1])
    return ends, np.add.reduceat(start, line_starts, dtype=np.int64)  # no line is 0 bytes


def _int_column(col: Any, name: str, p: Path, lines: np.ndarray) -> np.ndarray:
    import pandas as pd

    if col.dtype == np.int64:
        return np.asarray(col.to_numpy(), dtype=np.int64)
    num = pd.to_numeric(col if col.dtype.kind in "iuf" else col.astype(str), errors="coerce")
    v = np.asarray(num.to_numpy(dtype=np.float64, na_value=np.nan), dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad = ~(np.isfinite(v) & (np.abs(v) <= _MAX_INT)) | (v != np.round(v))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputFileError(
            p, f"line {lines[i]}: {name} is {str(col.iloc[i])!r}, not an integer; {_FIX}"
        )
    return v.astype(np.int64)


def _float_column(col: Any, name: str, p: Path, lines: np.ndarray) -> np.ndarray:
    import pandas as pd

    if col.dtype.kind in "iuf":
        v = np.asarray(col.to_numpy(), dtype=np.float64)
    else:
        num = pd.to_numeric(col.astype(str), errors="coerce")
        v = np.asarray(num.to_numpy(dtype=np.float64, na_value=np.nan), dtype=np.float64)
    bad = ~np.isfinite(v)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputFileError(
            p,
            f"line {lines[i]}: {name} is {str(col.iloc[i])!r}, not a finite number of pixels; "
            f"{_FIX}",
        )
    return v


def _label_column(col: Any, p: Path, lines: np.ndarray) -> np.ndarray:
    """Index into LABELS of each row's label (quoted or not)."""
    import pandas as pd

    codes, uniques = pd.factorize(col.astype(str))
    lookup = np.empty(len(uniques), dtype=np.int64)
    for j, text in enumerate(uniques):  # one per distinct label: a handful
        s = str(text)
        name = s[1:-1] if len(s) >= 2 and s[0] == s[-1] == '"' else s
        if name not in LABELS:
            i = int(np.flatnonzero(codes == j)[0])
            raise InputFileError(
                p,
                f"line {lines[i]}: unknown label {s!r}: the labels are {', '.join(LABELS)} "
                f"(in double quotes); {_FIX}",
            )
        lookup[j] = LABELS.index(name)
    return lookup[np.asarray(codes, dtype=np.int64)]


def _parse_annotations(path: str | os.PathLike[str]) -> _Table:
    """Read and check an annotations.txt (see the module docstring for the rules)."""
    p = Path(path)
    raw = _read_annotation_bytes(p)
    ends, lines = _nonblank_lines(raw, p)
    df = _read_columns(raw, lines, p)
    ints = {c: _int_column(df[c], c, p, lines) for c in _INT_COLUMNS}
    box = np.stack([_float_column(df[c], c, p, lines) for c in _BOX_COLUMNS], axis=1)
    label = _label_column(df["label"], p, lines)

    def fail(i: int, problem: str) -> NoReturn:
        k = int(lines[i]) - 1
        raise InputFileError(p, f"line {k + 1}: {problem} in {_line_text(raw, ends, k)}; {_FIX}")

    _check_values(ints, box, fail)
    _check_track_order(ints["track_id"], ints["frame"], label, lines, fail)
    return _Table(lines, ints["track_id"], box, ints["frame"], ints["lost"] == 1, label)


def _read_annotation_bytes(p: Path) -> bytes:
    """The bytes of an annotation file; InputFileError if missing, unreadable or empty.

    Raises
    ------
    ResourceError
        If parsing the file would need more memory than is available.
    """
    _require_file(p, "SDD annotation file", "an annotations.txt")
    raw = read_input_bytes(p, "SDD annotation file", SDD_PARSE_BYTES_PER_BYTE, "free memory")
    if raw.startswith(_BOM):  # an editor's UTF-8 mark: blanks of its length keep the offsets
        raw = b" " * len(_BOM) + raw[len(_BOM) :]
    if not raw.strip():
        raise InputFileError(
            p, "the annotation file is empty: restore it from the dataset, or remove the video"
        )
    return raw


def _nonblank_lines(raw: bytes, p: Path) -> tuple[np.ndarray, np.ndarray]:
    """Each line's end offset, and the 1-based numbers of the non-blank lines.

    Raises
    ------
    InputFileError
        If a line has a control byte, or a number of fields other than 0 or 10.
    """
    ends, nfields = _field_counts(raw, p)
    wrong = (nfields != 0) & (nfields != len(_COLUMNS))
    if wrong.any():
        k = int(np.flatnonzero(wrong)[0])
        raise InputFileError(
            p,
            f"line {k + 1}: {int(nfields[k])} fields in {_line_text(raw, ends, k)}, expected "
            f"{len(_COLUMNS)} ({' '.join(_COLUMNS)}, separated by spaces); {_FIX}",
        )
    return ends, np.flatnonzero(nfields).astype(np.int64) + 1


def _read_columns(raw: bytes, lines: np.ndarray, p: Path) -> Any:
    """The pandas DataFrame of the file's :data:`_COLUMNS`, one row per non-blank line."""
    import pandas as pd

    try:
        df = pd.read_csv(
            io.BytesIO(raw),
            sep=r"\s+",
            header=None,
            names=list(_COLUMNS),
            index_col=False,
            quoting=csv.QUOTE_NONE,
            na_filter=False,
            encoding="latin-1",
            engine="c",
        )
    except (ValueError, pd.errors.ParserError) as exc:  # the field count above should prevent it
        raise InputFileError(p, f"not a readable SDD annotation file ({exc}); {_FIX}") from None
    if len(df) != lines.size:
        raise InputFileError(
            p,
            f"{len(df)} rows parsed from {lines.size} non-blank lines: the file is damaged; {_FIX}",
        )
    return df


def _first(mask: np.ndarray) -> int | None:
    """Index of the first True of ``mask``, None if none."""
    return int(np.flatnonzero(mask)[0]) if mask.any() else None


def _check_values(
    ints: Mapping[str, np.ndarray], box: np.ndarray, fail: Callable[[int, str], NoReturn]
) -> None:
    """``fail`` on the first negative id or frame, flag not 0 or 1, or box with max < min."""
    for c in ("track_id", "frame"):
        v = ints[c]
        if (i := _first(v < 0)) is not None:
            fail(i, f"{c} is {v[i]}: it must not be negative")
    for c in ("lost", "occluded", "generated"):
        v = ints[c]
        if (i := _first((v != 0) & (v != 1))) is not None:
            fail(i, f"{c} is {v[i]}, not 0 or 1")
    for lo, hi in ((0, 2), (1, 3)):
        if (i := _first(box[:, hi] < box[:, lo])) is not None:
            fail(
                i,
                f"{_BOX_COLUMNS[hi]} {box[i, hi]:g} is less than {_BOX_COLUMNS[lo]} {box[i, lo]:g}",
            )


def _check_track_order(
    tid: np.ndarray,
    frame: np.ndarray,
    label: np.ndarray,
    lines: np.ndarray,
    fail: Callable[[int, str], NoReturn],
) -> None:
    """``fail`` on the first row whose track changes label or does not move forward in time."""
    # The rows of each track in file order (a stable sort by id), each with the one before.
    order = np.argsort(tid, kind="stable")
    prev = np.full(order.size, -1, dtype=np.int64)  # the track's previous row, -1 for none
    follows = tid[order[1:]] == tid[order[:-1]]
    prev[order[1:][follows]] = order[:-1][follows]
    has = prev >= 0
    before = np.where(has, prev, 0)
    if (i := _first(has & (label != label[before]))) is not None:
        fail(
            i,
            f"track {tid[i]} is a {LABELS[int(label[i])]} here but a "
            f"{LABELS[int(label[prev[i]])]} on line {lines[prev[i]]}: a track keeps one label",
        )
    if (i := _first(has & (frame <= frame[before]))) is not None:
        fail(
            i,
            f"frame {frame[i]} of track {tid[i]} does not come after its frame "
            f"{frame[prev[i]]} on line {lines[prev[i]]}: a track's lines run forward in time",
        )


def _check_boxes(t: _Table, width: int, height: int, p: Path) -> None:
    """Error on visible boxes whose centre is off the image by more than the box's size."""
    x0, y0, x1, y1 = t.box.T
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    w, h = x1 - x0, y1 - y0
    over_x = np.maximum(-cx, cx - width)
    over_y = np.maximum(-cy, cy - height)
    vis = ~t.lost
    outside = vis & ((over_x > 0) | (over_y > 0))
    if not outside.any():
        return
    far = outside & ((over_x > w) | (over_y > h))
    if far.any():
        i = int(np.flatnonzero(far)[0])
        raise InputFileError(
            p,
            f"line {t.line[i]}: box centre ({cx[i]:g}, {cy[i]:g}) lies outside the "
            f"{width} x {height} reference image by more than the box's size: the line belongs "
            f"to another video or is damaged; {_FIX}",
        )
    i = int(np.flatnonzero(outside)[0])
    log.warning(
        "%s: %d visible box centre(s) lie just outside the %d x %d reference image (first on "
        "line %d); they are kept",
        p,
        int(outside.sum()),
        width,
        height,
        int(t.line[i]),
    )


def _tracks(t: _Table, selected: frozenset[str] | None) -> list[SDDTrack]:
    """Split the rows into visible runs per track (see the module docstring)."""
    import pandas as pd

    codes, uniq = pd.factorize(t.track_id)  # codes in order of first appearance
    order = np.argsort(np.asarray(codes), kind="stable")
    code = np.asarray(codes)[order]
    vis = ~t.lost[order]
    n = order.size
    first = np.ones(n, dtype=bool)  # first row of its track
    first[1:] = code[1:] != code[:-1]
    prev_vis = np.zeros(n, dtype=bool)
    prev_vis[1:] = vis[:-1]
    run_start = vis & (first | ~prev_vis)
    starts = np.flatnonzero(run_start)
    if starts.size == 0:
        return []
    # A run ends before the next invisible row or the next track, whichever comes first.
    stop_mark = np.flatnonzero(~vis | first)
    stop_mark = np.append(stop_mark, n)
    stops = stop_mark[np.searchsorted(stop_mark, starts, side="right")]
    run_code = code[starts]
    segment = np.arange(starts.size) - np.searchsorted(run_code, run_code, side="left") + 1
    frames = t.frame[order]
    box = t.box[order]
    xy = np.empty((n, 2), dtype=np.float64)
    xy[:, 0] = (box[:, 0] + box[:, 2]) / 2.0
    xy[:, 1] = (box[:, 1] + box[:, 3]) / 2.0
    labels = t.label[order]
    ids = np.asarray(uniq, dtype=np.int64)
    out: list[SDDTrack] = []
    for a, b, c, s in zip(
        starts.tolist(), stops.tolist(), run_code.tolist(), segment.tolist(), strict=True
    ):
        name = LABELS[int(labels[a])]
        if selected is not None and name not in selected:
            continue
        out.append(SDDTrack(int(ids[c]), int(s), name, frames[a:b].copy(), xy[a:b].copy()))
    return out


def read_sdd_annotations(
    path: str | os.PathLike[str],
    labels: Sequence[str] | None = None,
    *,
    image_size: tuple[int, int] | None = None,
) -> list[SDDTrack]:
    """The track segments of an SDD ``annotations.txt``.

    Parameters
    ----------
    path : path-like
        The annotation file.
    labels : sequence of str, optional
        Keep only tracks with these labels (names from :data:`LABELS`); default all.
    image_size : (width, height), optional
        Pixels of the video's reference image: when given, visible boxes are checked against
        it (see the module docstring).

    Returns
    -------
    list of SDDTrack
        One per visible run, by track in order of first appearance, then by segment.

    Raises
    ------
    InputError
        If ``labels`` names an unknown label or is empty.
    InputFileError
        If the file is missing, empty or has a malformed line (the message names the line
        and the value).
    ResourceError
        If parsing it would need more memory than is available.
    """
    selected = _label_selection(labels)
    p = Path(path)
    table = _parse_annotations(p)
    if image_size is not None:
        _check_boxes(table, int(image_size[0]), int(image_size[1]), p)
    return _tracks(table, selected)


# --------------------------------------------------------------------------- videos
def _require_file(p: Path, what: str, name: str) -> None:
    """Refuse a missing path or one that is not a file, naming what a video folder holds."""
    if not p.is_file():
        raise InputFileError(
            p,
            f"{what} not found: every video folder holds {name}"
            if not p.exists()
            else f"not a file (expected {name})",
        )


def _read_image(p: Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of a JPEG; every failure as an InputFileError."""
    from PIL import Image

    _require_file(p, "SDD reference image", "a reference.jpg")
    try:
        with Image.open(p) as im:
            w, h = im.size
            check_memory(4.0 * w * h, f"the {w} x {h} reference image {p}", "free memory")
            rgb = np.array(im.convert("RGB"), dtype=np.uint8)
    except Image.DecompressionBombError as exc:
        raise InputFileError(p, f"not a usable reference image ({exc})") from None
    except (OSError, ValueError, SyntaxError, EOFError) as exc:  # PIL's damaged-file errors
        raise InputFileError(
            p,
            f"not a readable image ({exc}): the file is truncated, damaged or not a JPEG; "
            "restore it from the dataset",
        ) from None
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise InputFileError(p, f"image of shape {rgb.shape} is not an RGB picture")
    return rgb


def _read_video(
    folder: Path,
    scales: Mapping[tuple[str, str], tuple[float, float]],
    selected: frozenset[str] | None,
    scales_file: Path | None,
) -> SDDVideo:
    here = folder.absolute()  # names also for "." and "video1"
    scene, video = here.parent.name, here.name
    if not folder.is_dir():
        raise InputFileError(
            folder,
            "SDD video folder not found" if not folder.exists() else "not a folder",
        )
    if (scene, video) not in scales:
        where = scales_file if scales_file is not None else folder
        raise InputFileError(
            where,
            f"no scale for {scene}/{video}"
            + (" in the given scales" if scales_file is None else "")
            + f": add the entry '{video}: {{scale: <metres per pixel>, certainty: <0-1>}}' "
            f"under '{scene}:' in {scales_file or 'the scale file'}",
        )
    try:
        m_per_px, certainty = (float(v) for v in scales[(scene, video)])
    except (TypeError, ValueError):
        raise InputError(
            f"the scale of {scene}/{video} is {scales[(scene, video)]!r}: it must be "
            "(metres per pixel, certainty), two numbers"
        ) from None
    if not (math.isfinite(m_per_px) and m_per_px > 0):
        raise InputError(
            f"the scale of {scene}/{video} is {m_per_px!r}: it must be a positive finite "
            "number of metres per pixel"
        )
    ann = folder / _ANNOTATIONS_NAME
    if not ann.exists():  # before decoding the image: the cheaper fault first
        raise InputFileError(
            ann, "SDD annotation file not found: every video folder holds an annotations.txt"
        )
    image = _read_image(folder / _IMAGE_NAME)
    table = _parse_annotations(ann)
    _check_boxes(table, image.shape[1], image.shape[0], ann)
    tracks = _tracks(table, selected)
    log.debug("%s/%s: %d lines, %d segment(s)", scene, video, table.line.size, len(tracks))
    return SDDVideo(scene, video, folder, image, m_per_px, certainty, tuple(tracks))


def _scales_arg(
    scales: Mapping[tuple[str, str], tuple[float, float]] | str | os.PathLike[str],
) -> tuple[Mapping[tuple[str, str], tuple[float, float]], Path | None]:
    if isinstance(scales, (str, os.PathLike)):
        p = Path(scales)
        return read_sdd_scales(p), p
    return scales, None


def read_sdd_video(
    folder: str | os.PathLike[str],
    scales: Mapping[tuple[str, str], tuple[float, float]] | str | os.PathLike[str],
    labels: Sequence[str] | None = None,
) -> SDDVideo:
    """One SDD video: its reference image, scale and track segments.

    Parameters
    ----------
    folder : path-like
        ``<root>/<scene>/<video>``: its two last names are the scene and the video.
    scales : mapping or path-like
        :func:`read_sdd_scales` output, or the path of an ``estimated_scales.yaml``.
    labels : sequence of str, optional
        Keep only tracks with these labels; default all.

    Returns
    -------
    SDDVideo

    Raises
    ------
    InputError
        If ``labels`` names an unknown label, or a given scale is not positive.
    InputFileError
        If the folder, its ``reference.jpg`` or its ``annotations.txt`` is missing or
        unreadable, an annotation line is malformed or lies off the image, or the scales
        lack this video (the message names the scale file when given as a path).
    ResourceError
        If the image or the annotations would not fit in the available memory.
    """
    selected = _label_selection(labels)
    table, source = _scales_arg(scales)
    return _read_video(Path(folder), table, selected, source)


def _natural(name: str) -> tuple[tuple[int, str], ...]:
    return tuple((int(s), "") if s.isdigit() else (-1, s) for s in re.split(r"(\d+)", name))


def list_sdd_videos(root: str | os.PathLike[str]) -> list[tuple[str, str, Path]]:
    """The videos of an SDD copy: every ``<root>/<scene>/<video>`` holding an annotations.txt.

    Parameters
    ----------
    root : path-like
        The dataset folder (the one holding ``estimated_scales.yaml``).

    Returns
    -------
    list of (scene, video, folder)
        Sorted by scene, then video (plain string order: ``video10`` before ``video3``).

    Raises
    ------
    InputFileError
        If ``root`` is not a folder or holds no video, or a video folder (one holding a
        reference image) has no annotations (it was left out without a word).
    """
    r = Path(root)
    if not r.is_dir():
        raise InputFileError(
            r, "SDD folder not found" if not r.exists() else "not a folder (expected the SDD root)"
        )
    lacking = sorted(
        f.parent / _ANNOTATIONS_NAME
        for f in r.glob(f"*/*/{_IMAGE_NAME}")
        if not (f.parent / _ANNOTATIONS_NAME).is_file()
    )
    if lacking:
        more = f" (and {len(lacking) - 1} other video folder(s))" if len(lacking) > 1 else ""
        raise InputFileError(
            lacking[0],
            f"not found: the video folder holds {_IMAGE_NAME} but no annotations{more}; "
            "restore the file, or remove the folder from the copy",
        )
    out = sorted(
        (f.parent.parent.name, f.parent.name, f.parent)
        for f in r.glob(f"*/*/{_ANNOTATIONS_NAME}")
        if f.is_file()
    )
    if not out:
        raise InputFileError(
            r,
            f"no SDD video here: expected <scene>/<video>/{_ANNOTATIONS_NAME} folders; point "
            f"at the folder holding {_SCALES_NAME} and the scene folders",
        )
    return out


def read_sdd(
    root: str | os.PathLike[str],
    *,
    scenes: Sequence[str] | None = None,
    labels: Sequence[str] | None = None,
) -> list[SDDVideo]:
    """Every video of an SDD copy (or of some of its scenes).

    Parameters
    ----------
    root : path-like
        The dataset folder: ``estimated_scales.yaml`` and ``<scene>/<video>/`` folders.
    scenes : sequence of str, optional
        Read only these scenes (e.g. ``["gates", "quad"]``); default all.
    labels : sequence of str, optional
        Keep only tracks with these labels; default all.

    Returns
    -------
    list of SDDVideo
        In :func:`list_sdd_videos` order.

    Raises
    ------
    InputError
        If ``scenes`` names a scene the copy lacks, or ``labels`` an unknown label.
    InputFileError
        If the root holds no video or no scale file, or any file is missing or malformed
        (see :func:`read_sdd_scales` and :func:`read_sdd_video`).
    ResourceError
        If a video would not fit in the available memory.
    """
    selected = _label_selection(labels)
    r = Path(root)
    videos = list_sdd_videos(r)
    if scenes is not None:
        wanted = [scenes] if isinstance(scenes, str) else list(scenes)
        have = sorted({s for s, _, _ in videos}, key=_natural)
        missing = [s for s in wanted if s not in have]
        if missing or not wanted:
            raise InputError(
                f"SDD scene(s) {', '.join(repr(s) for s in missing) or '(none)'} not in {r}: "
                f"the scenes are {', '.join(have)}"
            )
        videos = [v for v in videos if v[0] in wanted]
    scales_file = r / _SCALES_NAME
    scales = read_sdd_scales(scales_file)
    out = [_read_video(folder, scales, selected, scales_file) for _, _, folder in videos]
    log.debug("%s: %d video(s), %d segment(s)", r, len(out), sum(len(v.tracks) for v in out))
    return out
