"""Damaged GPX, waypoint and GeoJSON files give a TrailblazerError, never another one (fault suite).

Every reader of a user's vector file is fed damaged copies of a good file: truncations, bit
flips, random bytes, the wrong format under the right extension, empty files, entity bombs,
deep nesting, wrong JSON types, coordinates that are strings, NaN, infinite or out of range,
times out of range. Each case must either succeed with a sane result or raise a
:class:`~trailblazer.errors.TrailblazerError` subclass; any other exception fails the test, and
so does a case running longer than :data:`CASE_LIMIT_S` (a hang).
"""

from __future__ import annotations

import contextlib
import copy
import datetime
import json
import math
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from trailblazer import resources
from trailblazer.errors import InputFileError, ResourceError, TrailblazerError
from trailblazer.features import trajectories as tj
from trailblazer.grid import GridSpec
from trailblazer.io.gpx import read_gpx
from trailblazer.io.route_geojson import parse_route, read_route_geojson
from trailblazer.io.vector import MAX_GEOJSON_BYTES, read_polygons
from trailblazer.io.waypoints import read_waypoints

pytestmark = pytest.mark.fault

#: Longest a single case may run before it counts as a hang, seconds.
CASE_LIMIT_S = 10.0
FUZZ = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


class _Hang(BaseException):  # not an Exception: no reader's handler may swallow it
    pass


@contextlib.contextmanager
def _time_limit(seconds: float = CASE_LIMIT_S) -> Iterator[None]:
    def _raise(signum: int, frame: Any) -> None:
        raise _Hang(f"case ran over {seconds} s")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _outcome(read: Callable[[Path], Any], path: Path) -> Any:
    """What ``read(path)`` returns, or the TrailblazerError it raises; anything else fails."""
    with _time_limit():
        try:
            out = read(path)
        except TrailblazerError as exc:
            assert str(exc), "an error without a message"
            out = exc
    if currently_in_test_context():  # --hypothesis-show-statistics counts the outcomes
        event("raised " + type(out).__name__ if isinstance(out, Exception) else "read")
    return out


# ------------------------------------------------------------------- readers + checks
def _gpx_pipeline(path: Path) -> Any:
    """Read a GPX file and turn it into demonstrations on a grid around its fixes."""
    tracks = read_gpx(path)
    for t in tracks:
        assert len(t) > 0 and t.lon.shape == t.lat.shape == t.time.shape
        assert (np.abs(t.lon) <= 180).all() and (np.abs(t.lat) <= 90).all()
        sec = t.seconds()
        assert sec.shape == t.lon.shape
    lon = np.concatenate([t.lon for t in tracks])
    lat = np.concatenate([t.lat for t in tracks])
    # a box around the fixes, away from the poles and the antimeridian (the grid's own limits)
    c = (float(np.clip(np.median(lon), -179, 179)), float(np.clip(np.median(lat), -80, 80)))
    grid = GridSpec.from_bounds(
        (c[0] - 0.02, c[1] - 0.02, c[0] + 0.02, c[1] + 0.02),
        30.0,
        "auto",
        bounds_crs="EPSG:4326",
    )
    trajs = tj.gpx_trajectories(tracks, grid)
    for tr in trajs:
        assert tj.is_connected_path(tr.cells)
    return trajs


def _polygons(path: Path) -> Any:
    polys = read_polygons(path)
    assert polys and all(not p.is_empty for p in polys)
    import shapely

    xy = shapely.get_coordinates(polys)
    assert np.isfinite(xy).all() and (np.abs(xy[:, 0]) <= 180).all()
    assert (np.abs(xy[:, 1]) <= 90).all()
    return polys


def _route(path: Path) -> Any:
    doc = read_route_geojson(path)
    g = parse_route(doc)
    for a, lim in ((g.lon, 180), (g.lat, 90), (g.waypoint_lon, 180), (g.waypoint_lat, 90)):
        assert np.isfinite(a).all() and (np.abs(a) <= lim).all()
    assert len(g.lon) >= 2
    return g


def _waypoints(path: Path) -> Any:
    wp = read_waypoints(path)
    assert wp.xy.ndim == 2 and wp.xy.shape[1] == 2 and len(wp.xy) >= 1
    assert np.isfinite(wp.xy).all() and len(wp.names) == len(wp.xy)
    assert all(isinstance(n, str) for n in wp.names)
    return wp


READERS: dict[str, tuple[Callable[[Path], Any], str]] = {
    "polygons": (_polygons, ".geojson"),
    "route": (_route, ".geojson"),
    "waypoints": (_waypoints, ".geojson"),
}

# --------------------------------------------------------------------- good files
POLYGONS: dict[str, Any] = {
    "type": "FeatureCollection",
    "features": [
        {
            "type": "Feature",
            "properties": {"name": "pond"},
            "geometry": {
                "type": "Polygon",
                "coordinates": [
                    [[11.50, 50.00], [11.51, 50.00], [11.51, 50.01], [11.50, 50.01], [11.5, 50.0]]
                ],
            },
        },
        {
            "type": "Feature",
            "properties": {},
            "geometry": {
                "type": "MultiPolygon",
                "coordinates": [[[[11.52, 50.0], [11.53, 50.0], [11.53, 50.01], [11.52, 50.0]]]],
            },
        },
    ],
}
ROUTE: dict[str, Any] = {
    "type": "FeatureCollection",
    "features": [
        {
            "type": "Feature",
            "properties": {"kind": "route", "cost": 3.0, "length_m": 150.0},
            "geometry": {"type": "LineString", "coordinates": [[11.5, 50.0], [11.502, 50.001]]},
        },
        {
            "type": "Feature",
            "properties": {"kind": "leg", "index": 0, "cost": 3.0, "length_m": 150.0},
            "geometry": {"type": "LineString", "coordinates": [[11.5, 50.0], [11.502, 50.001]]},
        },
        {
            "type": "Feature",
            "properties": {"kind": "waypoint", "index": 0},
            "geometry": {"type": "Point", "coordinates": [11.5, 50.0]},
        },
        {
            "type": "Feature",
            "properties": {"kind": "waypoint", "index": 1},
            "geometry": {"type": "Point", "coordinates": [11.502, 50.001]},
        },
    ],
}
WAYPOINTS: dict[str, Any] = {
    "type": "FeatureCollection",
    "features": [
        {
            "type": "Feature",
            "properties": {"name": "start"},
            "geometry": {"type": "Point", "coordinates": [11.5, 50.0]},
        },
        {
            "type": "Feature",
            "properties": {},
            "geometry": {"type": "Point", "coordinates": [11.51, 50.0]},
        },
        {
            "type": "Feature",
            "properties": {"name": "goal"},
            "geometry": {"type": "Point", "coordinates": [11.52, 50.01, 3]},
        },
    ],
}
#: The same waypoints as one LineString (the other form a waypoint GeoJSON takes).
WAYPOINT_LINE: dict[str, Any] = {
    "type": "Feature",
    "properties": {},
    "geometry": {
        "type": "LineString",
        "coordinates": [[11.5, 50.0], [11.51, 50.0], [11.52, 50.01, 3]],
    },
}
GOOD: dict[str, dict[str, Any]] = {"polygons": POLYGONS, "route": ROUTE, "waypoints": WAYPOINTS}
CSV = b"name,lon,lat\nstart,11.5,50.0\nmiddle,11.51,50.005\ngoal,11.52,50.01\n"
KORITA = "korita-zbevnica.gpx"


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fault_vector")


def _write(work: Path, name: str, data: bytes | str) -> Path:
    p = work / name
    p.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return p


def test_the_good_files_read(work: Path, shared_data: Path) -> None:
    for kind, (read, ext) in READERS.items():
        out = _outcome(read, _write(work, f"good_{kind}{ext}", json.dumps(GOOD[kind])))
        assert not isinstance(out, TrailblazerError), out
    assert len(_waypoints(_write(work, "good.csv", CSV)).xy) == 3
    assert len(_waypoints(_write(work, "good_wp.geojson", json.dumps(WAYPOINTS))).xy) == 3
    assert len(_waypoints(_write(work, "good_line.geojson", json.dumps(WAYPOINT_LINE))).xy) == 3
    # a lone surrogate passed the reader, then made `plan` fail writing its route (exit 1)
    lone = json.dumps(WAYPOINTS).replace('"start"', '"x\\ud800"')
    with pytest.raises(InputFileError, match=r"lone UTF-16 surrogate \(\\ud800\)"):
        _waypoints(_write(work, "lone.geojson", lone))
    paired = json.dumps(WAYPOINTS).replace('"start"', '"x\\ud83d\\ude00"')  # an emoji: fine
    assert _waypoints(_write(work, "paired.geojson", paired)).names[0] == "x\U0001f600"
    # a Point beside a LineString was read as their points in file order
    mixed = {"type": "FeatureCollection", "features": [WAYPOINTS["features"][0], WAYPOINT_LINE]}
    with pytest.raises(InputFileError, match="a LineString beside 1 Point"):
        _waypoints(_write(work, "mixed.geojson", json.dumps(mixed)))
    assert _gpx_pipeline(shared_data / "gpx" / KORITA)


# ------------------------------------------------------------------ byte damage
def _flip(data: bytes, flips: list[tuple[int, int]]) -> bytes:
    b = bytearray(data)
    for pos, bit in flips:
        if b:
            b[pos % len(b)] ^= 1 << bit
    return bytes(b)


FLIPS = st.lists(st.tuples(st.integers(0, 2**20), st.integers(0, 7)), min_size=1, max_size=8)
SPLICE = st.tuples(st.integers(0, 2**20), st.binary(min_size=1, max_size=16))


@FUZZ
@given(cut=st.floats(0.0, 1.0))
def test_truncated_real_gpx(work: Path, shared_data: Path, cut: float) -> None:
    data = (shared_data / "gpx" / KORITA).read_bytes()
    _outcome(_gpx_pipeline, _write(work, "cut.gpx", data[: int(cut * len(data))]))


@FUZZ
@given(flips=FLIPS, name=st.sampled_from([KORITA, "around-visnjan-with-car.gpx"]))
def test_bit_flipped_real_gpx(work: Path, shared_data: Path, flips: Any, name: str) -> None:
    data = (shared_data / "gpx" / name).read_bytes()
    _outcome(_gpx_pipeline, _write(work, "flip.gpx", _flip(data, flips)))


@FUZZ
@given(splice=SPLICE)
def test_real_gpx_with_random_bytes(work: Path, shared_data: Path, splice: Any) -> None:
    data = (shared_data / "gpx" / KORITA).read_bytes()
    pos = splice[0] % (len(data) + 1)
    _outcome(_gpx_pipeline, _write(work, "splice.gpx", data[:pos] + splice[1] + data[pos:]))


@FUZZ
@given(kind=st.sampled_from(sorted(READERS)), cut=st.floats(0.0, 1.0), flips=FLIPS)
def test_truncated_and_bit_flipped_geojson(work: Path, kind: str, cut: float, flips: Any) -> None:
    read, ext = READERS[kind]
    data = json.dumps(GOOD[kind], indent=1).encode()
    _outcome(read, _write(work, f"cut_{kind}{ext}", data[: int(cut * len(data))]))
    _outcome(read, _write(work, f"flip_{kind}{ext}", _flip(data, flips)))


@FUZZ
@given(cut=st.integers(0, len(CSV)), flips=FLIPS, splice=SPLICE)
def test_damaged_csv_waypoints(work: Path, cut: int, flips: Any, splice: Any) -> None:
    _outcome(_waypoints, _write(work, "cut.csv", CSV[:cut]))
    _outcome(_waypoints, _write(work, "flip.csv", _flip(CSV, flips)))
    pos = splice[0] % (len(CSV) + 1)
    _outcome(_waypoints, _write(work, "splice.csv", CSV[:pos] + splice[1] + CSV[pos:]))


# ------------------------------------------------------------------ JSON damage
JSON_LEAVES = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=6)
    | st.sampled_from(["Feature", "FeatureCollection", "Point", "LineString", "Polygon", "11.5"])
)
KEYS = st.sampled_from(
    ["type", "features", "geometry", "coordinates", "properties", "kind", "index", "name"]
) | st.text(max_size=3)
JSON_VALUES = st.recursive(
    JSON_LEAVES,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(KEYS, inner, max_size=4),
    max_leaves=16,
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield prefix
    items = (
        node.items()
        if isinstance(node, dict)
        else enumerate(node)
        if isinstance(node, list)
        else ()
    )
    for k, v in items:
        yield from _paths(v, (*prefix, k))


def _replace(doc: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    out = copy.deepcopy(doc)
    node = out
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return out


@FUZZ
@given(kind=st.sampled_from(sorted(READERS)), data=st.data())
def test_geojson_with_a_node_of_the_wrong_type(work: Path, kind: str, data: st.DataObject) -> None:
    read, ext = READERS[kind]
    doc = GOOD[kind]
    path = data.draw(st.sampled_from(list(_paths(doc))), label="path")
    bad = _replace(doc, path, data.draw(JSON_VALUES, label="value"))
    _outcome(read, _write(work, f"typed_{kind}{ext}", json.dumps(bad)))


@FUZZ
@given(
    kind=st.sampled_from(sorted(READERS)),
    data=st.data(),
    depth=st.integers(1, 4000) | st.integers(850, 1000),
    brackets=st.sampled_from(["[]", '{"a":}']),
)
def test_geojson_with_a_deeply_nested_node(
    work: Path, kind: str, data: st.DataObject, depth: int, brackets: str
) -> None:
    """Depths around Python's recursion limit: the parser may succeed, the reader must cope."""
    read, ext = READERS[kind]
    doc = GOOD[kind]
    path = data.draw(st.sampled_from(list(_paths(doc))), label="path")
    text = json.dumps(_replace(doc, path, "@DEEP@"))
    opener, closer = (brackets[0], "]") if brackets == "[]" else ('{"a":', "}")
    deep = opener * depth + ("0" if opener != "[" else "") + closer * depth
    _outcome(read, _write(work, f"deepnode_{kind}{ext}", text.replace('"@DEEP@"', deep, 1)))


COORD = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.floats(-200, 200)
    | st.integers(-(10**30), 10**30)
    | st.sampled_from(["11.5", None, True, [], [11.5]])
)


@FUZZ
@given(kind=st.sampled_from(sorted(READERS)), data=st.data())
def test_geojson_coordinates_nan_extreme_or_not_numbers(
    work: Path, kind: str, data: st.DataObject
) -> None:
    read, ext = READERS[kind]
    doc = GOOD[kind]
    numbers = [p for p in _paths(doc) if "coordinates" in p and isinstance(_get(doc, p), float)]
    path = data.draw(st.sampled_from(numbers), label="path")
    bad = _replace(doc, path, data.draw(COORD, label="value"))
    out = _outcome(read, _write(work, f"coord_{kind}{ext}", json.dumps(bad)))
    value = _get(bad, path)
    in_range = (
        isinstance(value, float | int)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and abs(value) <= (180 if path[-1] == 0 else 90)
    )
    if not in_range and path[-1] in (0, 1):  # a bad longitude/latitude is never accepted
        assert isinstance(out, InputFileError), f"{value!r} at {path} was accepted"


def _get(doc: Any, path: tuple[Any, ...]) -> Any:
    for k in path:
        doc = doc[k]
    return doc


# --------------------------------------------------------------- GPX values
GPX_NUMBER = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-1000, 1000).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e400", "", " ", "abc", "1" * 5000, "0x10", "٣"]),
)
GPX_TIME = st.one_of(
    st.datetimes(min_value=datetime.datetime(1, 1, 1)).map(
        lambda d: d.strftime("%Y-%m-%dT%H:%M:%S") + "Z"
    ),
    st.builds(
        lambda y, h, m: f"{y:04d}-06-01T12:00:00{'+' if h >= 0 else '-'}{abs(h):02d}:{m:02d}",
        st.integers(1, 9999),
        st.integers(-99, 99),
        st.integers(0, 99),
    ),
    st.sampled_from(["", "yesterday", "2020-13-45T99:99:99Z", "9999-12-31T23:59:59.999999Z"]),
)


def _gpx_text(points: list[tuple[str, str, str, str]]) -> str:
    pts = "".join(
        f'<trkpt lat="{la}" lon="{lo}"><ele>{e}</ele><time>{t}</time></trkpt>'
        for la, lo, e, t in points
    )
    return (
        '<?xml version="1.0"?><gpx version="1.1" creator="t" '
        'xmlns="http://www.topografix.com/GPX/1/1">'
        f"<trk><name>t</name><trkseg>{pts}</trkseg></trk></gpx>"
    )


@FUZZ
@given(
    points=st.lists(
        st.tuples(GPX_NUMBER, GPX_NUMBER, GPX_NUMBER, GPX_TIME), min_size=1, max_size=6
    ),
    good=st.integers(0, 40),
)
def test_gpx_nan_extreme_coordinates_and_times(
    work: Path, points: list[tuple[str, str, str, str]], good: int
) -> None:
    walk = [
        (f"{50 + k * 1e-4:.6f}", "11.5", "400", f"2021-05-01T10:{k // 60:02d}:{k % 60:02d}Z")
        for k in range(good)
    ]
    p = _write(work, "values.gpx", _gpx_text(walk + points))
    out = _outcome(_gpx_pipeline, p)
    if not isinstance(out, TrailblazerError):
        assert not any(s in ("nan", "inf", "1e400") for pt in points for s in pt[:2])


# ------------------------------------------------------------- fixed cases
BOMB = (
    '<?xml version="1.0"?><!DOCTYPE gpx [<!ENTITY a "aaaaaaaaaa">'
    + "".join(f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">' for i in range(9))
    + ']><gpx version="1.1" creator="t"><trk><name>&j;</name><trkseg>'
    '<trkpt lat="50" lon="11"/></trkseg></trk></gpx>'
)
QUADRATIC = (
    '<?xml version="1.0"?><!DOCTYPE gpx [<!ENTITY a "' + "a" * 100_000 + '">]>'
    '<gpx version="1.1" creator="t"><trk><name>' + "&a;" * 2000 + "</name><trkseg>"
    '<trkpt lat="50" lon="11"/></trkseg></trk></gpx>'
)
EXTERNAL = (
    '<?xml version="1.0"?><!DOCTYPE gpx [<!ENTITY e SYSTEM "file:///etc/passwd">]>'
    '<gpx version="1.1" creator="t"><trk><name>&e;</name><trkseg>'
    '<trkpt lat="50" lon="11"/></trkseg></trk></gpx>'
)
GPX_CASES = {
    "empty": b"",
    "blank": b"  \n\t",
    "geojson": json.dumps(POLYGONS).encode(),
    "csv": CSV,
    "binary": bytes(range(256)) * 4,
    "latin1": '<gpx version="1.1"><trk><name>Zürich</name><trkseg><trkpt lat="47" lon="8"/>'
    "</trkseg></trk></gpx>".encode("latin-1"),
    "billion_laughs": BOMB.encode(),
    "quadratic_blowup": QUADRATIC.encode(),
    "external_entity": EXTERNAL.encode(),
    "no_points": b'<gpx version="1.1"><trk><trkseg></trkseg></trk></gpx>',
    "deep_xml": ("<gpx>" + "<a>" * 100_000 + "</a>" * 100_000 + "</gpx>").encode(),
    "lat_nan": b'<gpx version="1.1"><trk><trkseg><trkpt lat="nan" lon="8"/></trkseg></trk></gpx>',
    "lon_1e400": b'<gpx version="1.1"><trk><trkseg><trkpt lat="1" lon="1e400"/></trkseg></trk>'
    b"</gpx>",
    "rte_only": b'<gpx version="1.1"><rte><rtept lat="50" lon="11"/><rtept lat="50.01" lon="11"/>'
    b"</rte></gpx>",
}


@pytest.mark.parametrize("case", sorted(GPX_CASES))
def test_gpx_fixed_damage(work: Path, case: str) -> None:
    out = _outcome(_gpx_pipeline, _write(work, f"{case}.gpx", GPX_CASES[case]))
    if case in ("rte_only",):
        return
    assert isinstance(out, InputFileError), f"{case}: accepted"
    assert f"{case}.gpx" in str(out)
    if case == "external_entity":
        assert "root:" not in str(out)


def test_gpx_times_out_of_range_become_unknown(work: Path) -> None:
    pts = [
        ("50.0", "11.5", "1", "2021-05-01T10:00:00Z"),
        ("50.0001", "11.5", "1", "1600-05-01T10:00:10Z"),  # before datetime64[ns]
        ("50.0002", "11.5", "1", "2021-05-01T10:00:20+99:99"),  # no such offset
        ("50.0003", "11.5", "1", "0001-01-01T00:00:00+05:00"),
        ("50.0004", "11.5", "1", "9999-12-31T23:59:59-05:00"),
    ]
    (trk,) = read_gpx(_write(work, "times.gpx", _gpx_text(pts)))
    assert trk.time[0] == np.datetime64("2021-05-01T10:00:00")
    assert np.isnat(trk.time[1:]).all()


NOT_OBJECTS = ["[1, 2]", '"FeatureCollection"', "5", "null", "true"]


@pytest.mark.parametrize("kind", sorted(READERS))
@pytest.mark.parametrize("opener", ["[", '{"a":'])
def test_deep_nesting_names_the_file(work: Path, kind: str, opener: str) -> None:
    read, ext = READERS[kind]
    closer = "]" if opener == "[" else "}"
    text = opener * 100_000 + ("1" if opener != "[" else "") + closer * 100_000
    p = _write(work, f"deep_{kind}{ext}", text)
    with _time_limit(), pytest.raises(InputFileError, match="nested too deeply") as exc:
        read(p)
    assert str(p) in str(exc.value)


@pytest.mark.parametrize("kind", sorted(READERS))
@pytest.mark.parametrize("text", NOT_OBJECTS)
def test_json_that_is_not_an_object(work: Path, kind: str, text: str) -> None:
    read, ext = READERS[kind]
    with pytest.raises(InputFileError, match="JSON object") as exc:
        read(_write(work, f"notobj_{kind}{ext}", text))
    assert f"notobj_{kind}" in str(exc.value)


@pytest.mark.parametrize("kind", sorted(READERS))
@pytest.mark.parametrize(
    "data,problem",
    [
        (b"\xff\xfe{\x00}\x00", "not UTF-8"),
        ('{"type": "Feature", "properties": {"name": "Zürich"}}'.encode("latin-1"), "not UTF-8"),
        (b"", "not valid JSON"),
        (b'{"type": "FeatureCollection", "features": [' + b"1" * 5000 + b"]}", "JSON"),
    ],
)
def test_bytes_that_are_not_utf8_json(work: Path, kind: str, data: bytes, problem: str) -> None:
    read, ext = READERS[kind]
    p = _write(work, f"bytes_{kind}{ext}", data)
    with pytest.raises(InputFileError, match=problem) as exc:
        read(p)
    assert str(p) in str(exc.value)


def _set_first_coordinate(kind: str, value: Any) -> dict[str, Any]:
    doc = copy.deepcopy(GOOD[kind])
    geom = doc["features"][0]["geometry"]
    c = geom["coordinates"]
    while isinstance(c[0], list):
        c = c[0]
    c[0] = value
    return doc


@pytest.mark.parametrize("kind", sorted(READERS))
@pytest.mark.parametrize("value", ["11.5", float("nan"), float("inf"), 200.0, -181.0, True, None])
def test_bad_longitudes_are_refused(work: Path, kind: str, value: Any) -> None:
    read, ext = READERS[kind]
    p = _write(work, f"lon_{kind}{ext}", json.dumps(_set_first_coordinate(kind, value)))
    with pytest.raises(InputFileError) as exc:
        read(p)
    assert str(p) in str(exc.value) and "feature 0" in str(exc.value)


def test_latitude_out_of_range_is_refused(work: Path) -> None:
    for kind, (read, ext) in READERS.items():
        doc = copy.deepcopy(GOOD[kind])
        c = doc["features"][0]["geometry"]["coordinates"]
        while isinstance(c[0], list):
            c = c[0]
        c[1] = 95.0
        with pytest.raises(InputFileError, match="longitude/latitude"):
            read(_write(work, f"lat_{kind}{ext}", json.dumps(doc)))


def test_geojson_over_the_size_limit_is_refused_unread(work: Path) -> None:
    p = work / "huge.geojson"
    with p.open("wb") as f:  # sparse: takes no disk
        f.truncate(MAX_GEOJSON_BYTES + 1)
    try:
        for read, _ in READERS.values():
            with _time_limit(5.0), pytest.raises(InputFileError, match="2 GiB") as exc:
                read(p)
            assert str(p) in str(exc.value)
    finally:
        p.unlink()


def test_geojson_needing_more_memory_than_available(
    work: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = _write(work, "big.geojson", json.dumps(POLYGONS) + " " * 200_000)
    monkeypatch.setattr(resources, "available_memory_bytes", lambda: 1_000_000)
    for read, _ in READERS.values():
        with pytest.raises(ResourceError, match="big.geojson"):
            read(p)


def test_wrong_extension_and_folders(work: Path, shared_data: Path) -> None:
    gpx = (shared_data / "gpx" / KORITA).read_bytes()
    for kind, (read, ext) in READERS.items():
        with pytest.raises(InputFileError, match="not valid JSON"):
            read(_write(work, f"gpx_as_{kind}{ext}", gpx))
        with pytest.raises(InputFileError, match="not a file"):
            read(work)
    with pytest.raises(InputFileError, match=r"\.csv or \.geojson"):
        read_waypoints(_write(work, "wp.gpx", gpx))
    with pytest.raises(InputFileError, match="cannot read as CSV|x,y or lon,lat"):
        read_waypoints(_write(work, "gpx_as.csv", gpx))
    with pytest.raises(InputFileError, match="not a file"):
        read_gpx(work)


def test_csv_row_with_more_fields_than_the_header(work: Path) -> None:
    p = _write(work, "extra.csv", b"lon,lat\n11.5,50.0,7\n11.6,50.1\n")
    wp = read_waypoints(p)
    assert wp.xy.tolist() == [[11.5, 50.0], [11.6, 50.1]]


def test_blank_waypoint_names_are_numbered(work: Path) -> None:
    """A blank name stayed blank in the route file and its legs, but became a number in the
    KML, GPX, CSV and GeoPackage; names lose their outer white space."""
    csv = _write(work, "blank.csv", b"name,lon,lat\n  ,11.5,50.0\n ford ,11.51,50.005\n")
    assert _waypoints(csv).names == ["waypoint 1", "ford"]
    doc = json.loads(json.dumps(WAYPOINTS))
    doc["features"][0]["properties"]["name"] = "   "
    doc["features"][2]["properties"]["name"] = "\tgoal "
    assert _waypoints(_write(work, "blank.geojson", json.dumps(doc))).names == [
        "waypoint 1",
        "waypoint 2",
        "goal",
    ]
