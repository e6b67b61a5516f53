"""Observations: the file (round trip and every fault naming the file and the feature) and the
one cost rule (whole grid vs any window; rasterio's own rasterizer as the oracle of the cells)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rasterio.features import rasterize
from shapely.geometry import box, mapping

from trailblazer.errors import InputError, InputFileError
from trailblazer.grid import GridSpec, Window
from trailblazer.io.observations import (
    make_observation,
    observations_document,
    read_observations,
    write_observations,
)
from trailblazer.planning.observations import (
    apply_observations,
    area_cells,
    edited_costs,
)
from trailblazer.raster import Raster

RING = [[11.50, 50.00], [11.51, 50.00], [11.51, 50.01], [11.50, 50.01], [11.50, 50.00]]
POLY = {"type": "Polygon", "coordinates": [RING]}


def _feature(**props):
    base = {"id": "a1", "action": "impassable", "note": "", "created": "2026-12-17T00:00:00Z"}
    return {"type": "Feature", "geometry": POLY, "properties": {**base, **props}}


def test_round_trip(tmp_path):
    obs = [
        make_observation(POLY, "impassable", note="fallen tree"),
        make_observation(POLY, "scale", factor=2.5),
        make_observation(POLY, "clear"),
    ]
    p = write_observations(obs, tmp_path / "observations.geojson")
    back = read_observations(p)
    assert [(o.id, o.action, o.factor, o.note) for o in back] == [
        (o.id, o.action, o.factor, o.note) for o in obs
    ]
    assert all(a.polygon.equals(b.polygon) for a, b in zip(obs, back, strict=True))
    doc = json.loads(p.read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    assert observations_document(back) == doc


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        ({"type": "Feature"}, "FeatureCollection"),
        ({"type": "FeatureCollection", "features": [1]}, "feature 0: not a Feature"),
        ({"type": "FeatureCollection", "features": [_feature(action="flood")]}, "action"),
        ({"type": "FeatureCollection", "features": [_feature(action="scale")]}, "factor"),
        (
            {"type": "FeatureCollection", "features": [_feature(action="scale", factor="2")]},
            "factor",
        ),
        (
            {"type": "FeatureCollection", "features": [_feature(action="scale", factor=True)]},
            "factor",
        ),
        (
            {"type": "FeatureCollection", "features": [_feature(action="scale", factor=0)]},
            "from 0.001 to 1000",
        ),
        ({"type": "FeatureCollection", "features": [_feature(factor=2)]}, "factor"),
        ({"type": "FeatureCollection", "features": [_feature(id="")]}, "id"),
        ({"type": "FeatureCollection", "features": [_feature(), _feature()]}, "repeats"),
        ({"type": "FeatureCollection", "features": [_feature(note=7)]}, "note"),
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {**_feature(), "geometry": {"type": "MultiPolygon", "coordinates": []}}
                ],
            },
            "Polygon",
        ),
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        **_feature(),
                        "geometry": {
                            "type": "Polygon",
                            "coordinates": [
                                [
                                    [11.5, 50.0],
                                    [11.51, 50.01],
                                    [11.51, 50.0],
                                    [11.5, 50.01],
                                    [11.5, 50.0],
                                ]
                            ],
                        },
                    }
                ],
            },
            "Self-intersection",
        ),
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        **_feature(),
                        "geometry": {
                            "type": "Polygon",
                            "coordinates": [
                                [
                                    [681000.0, 5540000.0],
                                    [681100.0, 5540000.0],
                                    [681100.0, 5540100.0],
                                    [681000.0, 5540000.0],
                                ]
                            ],
                        },
                    }
                ],
            },
            "longitude",
        ),
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        **_feature(),
                        "geometry": {
                            "type": "Polygon",
                            "coordinates": [
                                [["a", 50.0], [11.51, 50.0], [11.51, 50.01], [11.5, 50.0]]
                            ],
                        },
                    }
                ],
            },
            "numbers",
        ),
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        **_feature(),
                        "geometry": {
                            "type": "Polygon",
                            "coordinates": [[[11.5, 50.0], [11.51, 50.0], [11.5, 50.0]]],
                        },
                    }
                ],
            },
            "3 distinct corners",
        ),
    ],
)
def test_faults_name_the_file_and_feature(tmp_path, doc, words):
    p = tmp_path / "observations.geojson"
    p.write_text(json.dumps(doc))
    with pytest.raises(InputFileError) as exc:
        read_observations(p)
    assert str(p) in str(exc.value) and words.lower() in str(exc.value).lower(), str(exc.value)


@pytest.mark.parametrize("text", ["", "{", '["FeatureCollection"]', "\xff\xfe"])
def test_unreadable_files(tmp_path, text):
    p = tmp_path / "observations.geojson"
    p.write_bytes(text.encode("latin-1"))
    with pytest.raises(InputFileError, match="observations.geojson"):
        read_observations(p)
    with pytest.raises(InputFileError, match="not found"):
        read_observations(tmp_path / "missing.geojson")


def test_a_failed_write_keeps_the_previous_file(tmp_path, monkeypatch):
    p = write_observations([make_observation(POLY, "clear")], tmp_path / "o.geojson")
    before = p.read_bytes()
    import trailblazer.io.vector as vector

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(vector.json, "dumps", broken)
    with pytest.raises(OSError):
        write_observations([], p)
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["o.geojson"]


# ---------------------------------------------------------------------------------- the rule
GRID = GridSpec.from_bounds((0, 0, 200, 150), 10.0, "EPSG:32632")


def test_area_cells_match_rasterio(rng):
    for _ in range(20):
        x0, y0 = rng.uniform(-30, 180), rng.uniform(-30, 130)
        poly = box(x0, y0, x0 + rng.uniform(12, 90), y0 + rng.uniform(12, 90))
        oracle = rasterize([mapping(poly)], out_shape=GRID.shape, transform=GRID.transform) == 1
        try:
            cells = area_cells(GRID, poly, crs=GRID.crs)
        except InputError:
            assert not oracle.any()
            continue
        full = np.zeros(GRID.shape, bool)
        full[cells.window.slices] = cells.mask
        np.testing.assert_array_equal(full, oracle)


def test_area_outside_or_too_small():
    with pytest.raises(InputError, match="outside the site"):
        area_cells(GRID, box(500, 500, 600, 600), crs=GRID.crs)
    with pytest.raises(InputError, match="no cell centre"):
        area_cells(GRID, box(11, 11, 14, 14), crs=GRID.crs)


class _Obs:
    def __init__(self, action, factor, polygon):
        self.action, self.factor, self.polygon = action, factor, polygon


_boxes = st.tuples(
    st.integers(-20, 190), st.integers(-20, 140), st.integers(12, 120), st.integers(12, 120)
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    obs=st.lists(
        st.tuples(st.sampled_from(["impassable", "scale", "clear"]), st.floats(0.1, 9), _boxes),
        min_size=1,
        max_size=6,
    ),
    win=st.tuples(st.integers(0, 14), st.integers(0, 19), st.integers(1, 15), st.integers(1, 20)),
)
def test_window_equals_whole_grid(obs, win):
    """edited_costs on any window is the whole-grid rule cut to it; the rule itself is checked
    against a cell-by-cell reading of the module docstring."""
    rng = np.random.default_rng(0)
    model = 0.5 + rng.random(GRID.shape)
    model[3, 4] = np.inf
    reports, edits = [], []
    for action, factor, (x, y, w, h) in obs:
        o = _Obs(action, factor if action == "scale" else None, box(x, y, x + w, y + h))
        try:
            edits.append((o, area_cells(GRID, o.polygon, crs=GRID.crs)))
            reports.append(o)
        except InputError:
            continue
    full = apply_observations(Raster(model, GRID, ("cost",)), reports, crs=GRID.crs).band("cost")
    expect = model.copy()
    for o, cells in edits:  # the rule, cell by cell
        m = np.zeros(GRID.shape, bool)
        m[cells.window.slices] = cells.mask
        expect[m] = {"impassable": np.inf, "clear": 1.0, "scale": o.factor or 1.0}[o.action] * (
            model[m] if o.action != "impassable" else 1.0
        )
    np.testing.assert_array_equal(full, expect)
    r0, c0, h, w = win
    window = Window(r0, c0, min(h, GRID.shape[0] - r0), min(w, GRID.shape[1] - c0))
    np.testing.assert_array_equal(edited_costs(model, edits, window), full[window.slices])
