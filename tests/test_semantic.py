"""Semantic classes, OSM rasterization and the composed semantic layer."""

from __future__ import annotations

import hashlib
import math
import textwrap
from pathlib import Path

import geopandas as gpd
import numpy as np
import pytest
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import ndimage

from trailblazer.errors import CRSError, InputError
from trailblazer.features.semantic_grid import (
    OSM_BANDS,
    compose_semantic,
    rasterize_osm,
    semantic_from_raster,
)
from trailblazer.grid import GridSpec, transform_points
from trailblazer.io.osm import OsmData, read_osm
from trailblazer.io.osm_classes import load_class_table
from trailblazer.resources import package_data
from trailblazer.semantic import (
    SEMANTIC_COLORS,
    SemanticClass,
    free_mask,
    parse_semantic_class,
    semantic_cmap,
    semantic_norm,
)

UTM = "EPSG:32632"
X0, Y0 = 650_007.0, 5_540_007.0  # near lon 11.1, lat 50.0; cell edges avoid round numbers
EIGHT = np.ones((3, 3), dtype=bool)


@pytest.fixture(scope="module")
def table():  # type: ignore[no-untyped-def]
    return load_class_table()


def grid(res: float = 30.0, w: float = 1200.0, h: float = 900.0) -> GridSpec:
    return GridSpec.from_bounds((X0, Y0, X0 + w, Y0 + h), res, UTM)


def write_osm(
    path: Path,
    ways: list[tuple[list[tuple[float, float]], dict[str, str]]],
    nodes: list[tuple[float, float, dict[str, str]]] = (),  # type: ignore[assignment]
    multipolygons: list[tuple[list[tuple[float, float]], dict[str, str]]] = (),  # type: ignore[assignment]
    bounds: tuple[float, float, float, float] | None = None,
) -> Path:
    """Tiny OSM XML writer: coordinates in UTM metres relative to (X0, Y0).

    ``bounds`` (x0, y0, x1, y1), in the same metres, is written as the header box: the
    lon/lat box of those two corners.
    """
    out: list[str] = []
    ways_xml: list[str] = []
    next_id = [0]

    def new_id() -> int:
        next_id[0] += 1
        return next_id[0]

    def node(x: float, y: float, tags: dict[str, str]) -> int:
        lon, lat = transform_points([X0 + x], [Y0 + y], UTM, "EPSG:4326")
        i = new_id()
        t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        out.append(f'<node id="{i}" version="1" lat="{lat[0]:.9f}" lon="{lon[0]:.9f}">{t}</node>')
        return i

    def way(xy: list[tuple[float, float]], tags: dict[str, str]) -> int:
        closed = tags.pop("_closed", None) is not None
        ids = [node(x, y, {}) for x, y in xy]
        if closed:
            ids.append(ids[0])
        i = new_id()
        nds = "".join(f'<nd ref="{n}"/>' for n in ids)
        t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        ways_xml.append(f'<way id="{i}" version="1">{nds}{t}</way>')
        return i

    for xy, tags in ways:
        way(xy, dict(tags))
    for x, y, tags in nodes:
        node(x, y, tags)
    rels = []
    for xy, tags in multipolygons:
        w = way(xy, {"_closed": "1"})
        t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in {"type": "multipolygon", **tags}.items())
        rels.append(
            f'<relation id="{new_id()}" version="1">'
            f'<member type="way" ref="{w}" role="outer"/>{t}</relation>'
        )
    header = ""
    if bounds is not None:
        lon, lat = transform_points(
            [X0 + bounds[0], X0 + bounds[2]], [Y0 + bounds[1], Y0 + bounds[3]], UTM, "EPSG:4326"
        )
        header = (
            f'<bounds minlat="{lat[0]:.9f}" minlon="{lon[0]:.9f}" '
            f'maxlat="{lat[1]:.9f}" maxlon="{lon[1]:.9f}"/>\n'
        )
    path.write_text(
        "<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\">\n"
        + header
        + "\n".join(out + ways_xml + rels)
        + "\n</osm>\n"
    )
    return path


def rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def in_grid_crs(geom: shapely.Geometry, g: GridSpec) -> shapely.Geometry:
    return shapely.transform(
        geom, lambda x, y: transform_points(x, y, "EPSG:4326", g.crs), interleaved=False
    )


def centres(g: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    return g.cell_centers()


def check_line_burn(
    mask: np.ndarray, line: shapely.Geometry, width: float, g: GridSpec, connected: bool = True
) -> None:
    """The oracle: cells within width/2 set, nothing beyond width/2 + a diagonal, one chain."""
    cx, cy = centres(g)
    d = shapely.distance(shapely.points(cx, cy), line)
    diag = math.hypot(*g.cell_size_m)
    must = d <= width / 2 - 1e-6
    assert mask[must].all(), f"{int((must & ~mask.astype(bool)).sum())} cells within w/2 unset"
    far = d > width / 2 + diag + 1e-6
    assert not mask[far].any(), f"{int((far & mask.astype(bool)).sum())} cells too far set"
    if connected:
        _, n = ndimage.label(mask, structure=EIGHT)
        assert n == 1, f"track burned as {n} 8-connected pieces"


# ---------------------------------------------------------------- semantic classes
def test_semantic_classes() -> None:
    assert [int(c) for c in SemanticClass] == [0, 1, 2, 3, 4, 5]
    assert SemanticClass.WATER > SemanticClass.OBSTACLE > SemanticClass.VEGETATION
    assert set(SEMANTIC_COLORS) == set(SemanticClass)
    assert len(set(SEMANTIC_COLORS.values())) == len(SemanticClass)
    assert parse_semantic_class("Non-Traversable") is SemanticClass.NON_TRAVERSABLE
    assert parse_semantic_class(5) is SemanticClass.WATER
    for bad in (6, "lava", True, 2.0):
        with pytest.raises(ValueError):
            parse_semantic_class(bad)
    assert SemanticClass.NON_TRAVERSABLE.label == "non-traversable"


def test_colormap_maps_codes_to_colours() -> None:
    cmap, norm = semantic_cmap(), semantic_norm()
    assert cmap.N == len(SemanticClass)
    for c in SemanticClass:
        rgb = tuple(round(v * 255) for v in cmap(norm(int(c)))[:3])
        assert rgb == SEMANTIC_COLORS[c]


# ------------------------------------------------------------- rasterize (synthetic)
@pytest.fixture(scope="module")
def scene(tmp_path_factory, table):  # type: ignore[no-untyped-def]
    path = write_osm(
        tmp_path_factory.mktemp("osm") / "scene.osm",
        ways=[
            ([(100, 100), (500, 400), (1100, 250)], {"highway": "track", "tracktype": "grade3"}),
            (rect(0, 500, 700, 850), {"landuse": "meadow", "_closed": "1"}),
            (rect(600, 450, 1100, 850), {"landuse": "forest", "_closed": "1"}),
            (rect(100, 600, 160, 660), {"building": "yes", "_closed": "1"}),
        ],
        multipolygons=[(rect(900, 600, 1150, 880), {"natural": "water"})],
    )
    osm = read_osm(path)
    g = grid()
    return osm, g, rasterize_osm(osm, g, table)


def test_raster_layout(scene) -> None:  # type: ignore[no-untyped-def]
    _, g, r = scene
    assert r.band_names == OSM_BANDS and r.grid == g and r.data.dtype == np.uint8
    for name in OSM_BANDS[1:]:
        assert set(np.unique(r.band(name))) <= {0, 1}


def test_track_burn_oracle(scene, table) -> None:  # type: ignore[no-untyped-def]
    osm, g, r = scene
    row = osm.highways.iloc[0]
    width = table.line_class(row["tags"]).width_for(row["tags"])
    assert width == 3.0  # grade3 in the packaged table
    line = in_grid_crs(row.geometry, g)
    mask = r.band("tracks")
    check_line_burn(mask, line, width, g)
    # A 3 m track on a 30 m grid: a thin chain, not a wide band.
    assert mask.sum() < 3 * line.length / g.res[0]
    assert not r.band("roads").any() and not r.band("paths").any()


def test_overlapping_areas_take_highest_class(scene) -> None:  # type: ignore[no-untyped-def]
    _, g, r = scene
    cx, cy = centres(g)
    x, y = cx - X0, cy - Y0

    def inside(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        return (x > x0) & (x < x1) & (y > y0) & (y < y1)

    meadow, forest = inside(0, 500, 700, 850), inside(600, 450, 1100, 850)
    building, lake = inside(100, 600, 160, 660), inside(900, 600, 1150, 880)
    expected = np.zeros(g.shape, dtype=np.uint8)
    expected[meadow] = 1
    expected[forest] = 3  # forest over meadow
    expected[building] = 4  # building over meadow
    expected[lake] = 5  # lake over forest
    lc = r.band("landcover")
    np.testing.assert_array_equal(lc, expected)
    assert (meadow & forest).any() and (forest & lake).any() and building.any()
    np.testing.assert_array_equal(r.band("buildings"), building.astype(np.uint8))


def test_geographic_grid_is_refused(scene, table) -> None:  # type: ignore[no-untyped-def]
    osm, _, _ = scene
    geo = GridSpec.from_bounds((11.0, 49.9, 11.2, 50.1), 0.001, "EPSG:4326")
    with pytest.raises(CRSError, match="projected"):
        rasterize_osm(osm, geo, table)


def test_user_table_changes_raster(tmp_path: Path, scene) -> None:  # type: ignore[no-untyped-def]
    osm, g, r = scene
    user = tmp_path / "t.toml"
    user.write_text(
        textwrap.dedent("""
        [areas.landuse]
        forest = "non_traversable"
        [lines.highway.track]
        width_m = 200.0
        [lines.highway.track.tracktype]
        grade3 = 200.0
    """)
    )
    r2 = rasterize_osm(osm, g, load_class_table(user))
    lc, lc2 = r.band("landcover"), r2.band("landcover")
    assert ((lc == 3) == (lc2 == 2)).all() and (lc2 != 3).all()
    assert r2.band("tracks").sum() > 4 * r.band("tracks").sum()
    check_line_burn(r2.band("tracks"), in_grid_crs(osm.highways.iloc[0].geometry, g), 200.0, g)


# ---------------------------------------------------------------------- composition
@pytest.fixture(scope="module")
def crossings(tmp_path_factory, table):  # type: ignore[no-untyped-def]
    path = write_osm(
        tmp_path_factory.mktemp("osm") / "crossings.osm",
        ways=[
            ([(300, 0), (300, 900)], {"waterway": "river"}),
            ([(0, 700), (600, 700)], {"highway": "secondary", "bridge": "yes", "layer": "1"}),
            ([(900, 0), (900, 900)], {"waterway": "stream"}),
            ([(800, 310), (1000, 310)], {"highway": "track", "ford": "yes"}),
            ([(800, 610), (1000, 610)], {"highway": "track"}),
            ([(800, 790), (1000, 790)], {"highway": "path"}),
            ([(450, 0), (450, 900)], {"waterway": "stream", "tunnel": "culvert"}),
            (rect(0, 0, 1200, 900), {"landuse": "meadow", "_closed": "1"}),
        ],
        nodes=[(900, 790, {"ford": "yes"})],
    )
    osm = read_osm(path)
    g = grid()
    return g, rasterize_osm(osm, g, table)


def cell(g: GridSpec, x: float, y: float) -> tuple[int, int]:
    r, c = g.rowcol(X0 + x, Y0 + y)
    return int(r), int(c)


def test_bridge_wins_ford_stays_water(crossings, table) -> None:  # type: ignore[no-untyped-def]
    g, r = crossings
    sem = semantic_from_raster(r, table)
    assert sem.dtype == np.uint8
    assert sem[cell(g, 300, 700)] == SemanticClass.TRAVERSABLE  # bridge over the river
    assert sem[cell(g, 300, 300)] == SemanticClass.WATER  # river elsewhere
    assert r.band("tracks")[cell(g, 900, 310)] == 1
    assert sem[cell(g, 900, 310)] == SemanticClass.WATER  # ford way: stays water
    assert sem[cell(g, 850, 310)] == SemanticClass.TRAVERSABLE  # ford track off the stream
    assert sem[cell(g, 900, 610)] == SemanticClass.TRAVERSABLE  # plain crossing (culvert)
    assert r.band("fords")[cell(g, 900, 790)] == 1
    assert sem[cell(g, 900, 790)] == SemanticClass.WATER  # ford node on a path
    assert sem[cell(g, 850, 790)] == SemanticClass.TRAVERSABLE
    assert sem[cell(g, 450, 100)] == SemanticClass.TRAVERSABLE  # culverted stream is not burned
    assert not r.band("waterways")[:, cell(g, 450, 100)[1]].any()


def test_exclude_tracks(crossings, table) -> None:  # type: ignore[no-untyped-def]
    g, r = crossings
    full = semantic_from_raster(r, table)
    without = semantic_from_raster(r, table, exclude=("tracks",))
    tracks = r.band("tracks").astype(bool)
    assert (full[tracks] == 1).mean() > 0.5
    np.testing.assert_array_equal(full[~tracks], without[~tracks])
    rebuilt = compose_semantic(
        r.band("landcover"),
        {
            "waterways": r.band("waterways"),
            "roads": r.band("roads"),
            "paths": r.band("paths"),
            "fords": r.band("fords"),
        },
        table,
    )
    np.testing.assert_array_equal(without, rebuilt)
    assert without[cell(g, 900, 610)] == SemanticClass.WATER  # the stream shows again
    assert without[cell(g, 850, 610)] == SemanticClass.TRAVERSABLE  # meadow below


def test_compose_precedence_and_errors(table) -> None:  # type: ignore[no-untyped-def]
    lc = np.array([[0, 3, 4, 5, 2]], dtype=np.uint8)
    one = np.ones_like(lc)
    assert compose_semantic(lc, {}, table).tolist() == lc.tolist()
    assert compose_semantic(lc, {"waterways": one}, table).tolist() == [[5] * 5]
    assert compose_semantic(lc, {"waterways": one, "roads": one}, table).tolist() == [[1] * 5]
    fords = np.array([[0, 1, 1, 1, 0]], dtype=np.uint8)
    out = compose_semantic(lc, {"paths": one, "fords": fords}, table)
    assert out.tolist() == [[1, 1, 1, 5, 1]]  # a ford keeps only water
    assert compose_semantic(lc, {"paths": one}, table, exclude=("paths",)).tolist() == lc.tolist()
    with pytest.raises(InputError, match="rails"):
        compose_semantic(lc, {"rails": one}, table)
    with pytest.raises(InputError, match="rails"):
        compose_semantic(lc, {}, table, exclude=("rails",))
    with pytest.raises(InputError, match="shape"):
        compose_semantic(lc, {"roads": np.ones((2, 5))}, table)


# ------------------------------------------------------------ property: rasterizer
_G10 = grid(res=10.0, w=400.0, h=400.0)


@settings(max_examples=100, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(40, 360), st.floats(40, 360)), min_size=2, max_size=5),
    width=st.floats(0.3, 60.0),
)
# GEOS buffers this short self-overlapping way to less than one disc unless it is noded first.
@example(pts=[(41.0, 41.0), (42.0, 40.0), (40.0, 40.0), (41.0, 40.0), (41.0, 41.0)], width=22.0)
def test_rasterizer_property(pts: list[tuple[float, float]], width: float) -> None:
    line_utm = shapely.LineString([(X0 + x, Y0 + y) for x, y in pts])
    if line_utm.length < 1.0:
        return
    line_ll = shapely.transform(
        line_utm, lambda x, y: transform_points(x, y, UTM, "EPSG:4326"), interleaved=False
    )
    frame = gpd.GeoDataFrame(
        {
            "osm_type": ["way"],
            "osm_id": [1],
            "category": ["highway"],
            "kind": ["highway=track"],
            "tags": [{"highway": "track", "width": f"{width:.3f}"}],
        },
        geometry=[line_ll],
        crs="EPSG:4326",
    )
    table = load_class_table()
    r = rasterize_osm(OsmData(frame, Path("synthetic.osm")), _G10, table)
    w = float(f"{width:.3f}")
    check_line_burn(r.band("tracks"), in_grid_crs(line_ll, _G10), w, _G10)


# ------------------------------------------------------------------------ real data
@pytest.fixture(scope="module")
def bayreuth(shared_data: Path, table):  # type: ignore[no-untyped-def]
    osm = read_osm(shared_data / "osm" / "north-bayreuth.osm.gz")
    g = GridSpec.from_bounds((11.40, 49.88, 11.67, 50.10), 30, "EPSG:32632", bounds_crs="EPSG:4326")
    return osm, g, rasterize_osm(osm, g, table)


def test_north_bayreuth(bayreuth, table) -> None:  # type: ignore[no-untyped-def]
    osm, g, r = bayreuth
    assert g.crs.to_epsg() == 32632
    assert 700 <= osm.count("highway=track") <= 1100  # README: 900 tracks
    assert 150 <= osm.count("waterway=stream") <= 250  # README: 192 streams
    tracks = r.band("tracks").astype(bool)
    assert tracks.sum() > 3000
    lc = r.band("landcover")
    assert (lc == SemanticClass.VEGETATION).sum() > 10_000  # forests
    assert (lc == SemanticClass.TRAVERSABLE).sum() > 1000  # farmland, meadows
    assert r.band("waterways").sum() > 1000  # streams and rivers
    assert r.band("buildings").any() and r.band("roads").sum() > 2000
    # Tracks are burned as chains: far fewer 8-connected pieces than track ways.
    _, n = ndimage.label(tracks, structure=EIGHT)
    assert n < osm.count("highway=track")
    sem = semantic_from_raster(r, table)
    assert {1, 3, 5} <= set(np.unique(sem).tolist())
    without = semantic_from_raster(r, table, exclude=("tracks",))
    changed = sem != without
    assert changed.any() and not (changed & ~tracks).any()


# ------------------------------------------------------------------------ coastline
#: The coast across the grid, west to east, as two ways meeting at the head of a bay that
#: reaches north to y = 650: land on the left (north), the sea on the right (south).
COAST_W = [(-200.0, 450.0), (300.0, 500.0), (600.0, 650.0)]
COAST_E = [(600.0, 650.0), (900.0, 500.0), (1400.0, 450.0)]
#: An island in the bay, counter-clockwise: land inside.
ISLAND = [(150.0, 100.0), (450.0, 100.0), (450.0, 300.0), (150.0, 300.0)]


def _coast(xy: list[tuple[float, float]], reverse: bool, closed: bool = False) -> tuple:  # type: ignore[type-arg]
    tags = {"natural": "coastline", **({"_closed": "1"} if closed else {})}
    return (list(reversed(xy)) if reverse else list(xy), tags)


def _bay(path: Path, reverse: bool = False, island: bool = True) -> Path:
    ways = [_coast(COAST_W, reverse), _coast(COAST_E, reverse)]
    if island:
        ways.append(_coast(ISLAND, reverse, closed=True))
    ways += [
        (rect(700, 750, 1100, 880), {"landuse": "forest", "_closed": "1"}),
        (rect(0, 300, 250, 600), {"landuse": "residential", "_closed": "1"}),  # over the coast
    ]
    return write_osm(path, ways)


def _utm(xy: list[tuple[float, float]]) -> list[tuple[float, float]]:
    return [(X0 + x, Y0 + y) for x, y in xy]


def _sides(
    g: GridSpec, coast: list[tuple[float, float]], island: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Oracle: cell centres south of ``coast`` and off the island; and cells within 3 m of
    a coastline, too close to call."""
    line = shapely.LineString(_utm(coast))
    south = shapely.Polygon([*line.coords, (X0 + 5000, Y0 - 5000), (X0 - 5000, Y0 - 5000)])
    edges = [line]
    if island:
        isle = shapely.Polygon(_utm(ISLAND))
        south = south.difference(isle)
        edges.append(isle.exterior)
    pts = shapely.points(*centres(g))
    near = shapely.distance(pts, shapely.union_all(edges)) < 3.0
    return shapely.contains(south, pts), near


@pytest.mark.parametrize("reverse", [False, True])
def test_coastline_makes_the_sea_on_its_right(tmp_path: Path, table, reverse: bool) -> None:  # type: ignore[no-untyped-def]
    g = grid()
    osm = read_osm(_bay(tmp_path / "bay.osm", reverse=reverse))
    r = rasterize_osm(osm, g, table)
    lc = r.band("landcover")
    south, near = _sides(g, [*COAST_W, *COAST_E[1:]])
    sea = ~south if reverse else south  # reversed ways put the sea on the other side
    far = ~near
    assert sea[far].sum() > 300 and (~sea[far]).sum() > 300
    np.testing.assert_array_equal(lc[far] == SemanticClass.WATER, sea[far])
    if not reverse:
        isle = shapely.contains(shapely.Polygon(_utm(ISLAND)), shapely.points(*centres(g)))
        assert isle.sum() > 40 and (lc[isle & far] == 0).all()  # the island is land
        assert lc[cell(g, 900, 800)] == SemanticClass.VEGETATION  # the forest on land
        assert lc[cell(g, 100, 550)] == SemanticClass.NON_TRAVERSABLE  # residential on land...
        assert lc[cell(g, 100, 350)] == SemanticClass.WATER  # ...and the sea over its overhang
        sem = semantic_from_raster(r, table)
        assert not free_mask(sem)[sea & far].any()  # no route across the sea


def test_island_alone_makes_the_sea_around_it(tmp_path: Path, table) -> None:  # type: ignore[no-untyped-def]
    g = grid()
    path = write_osm(
        tmp_path / "isle.osm", [_coast(ISLAND, False, closed=True)], bounds=(-50, -50, 1250, 950)
    )
    lc = rasterize_osm(read_osm(path), g, table).band("landcover")
    pts = shapely.points(*centres(g))
    isle = shapely.Polygon(_utm(ISLAND))
    far = shapely.distance(pts, isle.exterior) > 3.0
    np.testing.assert_array_equal(
        (lc == SemanticClass.WATER)[far], ~shapely.contains(isle, pts)[far]
    )


def test_coastline_cut_by_the_extract_is_closed_along_its_box(tmp_path: Path, table) -> None:  # type: ignore[no-untyped-def]
    """An extract cut to a box ends its coastline at the last node inside the box: the sea
    is closed along the box, and stops there (the grid reaches beyond the data)."""
    g = grid()
    coast = [(60.0, 450.0), (500.0, 520.0), (940.0, 450.0)]
    path = write_osm(tmp_path / "cut.osm", [_coast(coast, False)], bounds=(0, 0, 1000, 900))
    osm = read_osm(path)
    assert osm.extent_lonlat is not None
    lc = rasterize_osm(osm, g, table).band("landcover")
    box = shapely.segmentize(shapely.box(*osm.extent_lonlat), 1e-4)
    quad = in_grid_crs(box, g)
    pts = shapely.points(*centres(g))
    extended = [(-100.0, 450.0), *coast, (1100.0, 450.0)]  # along the cut to the box edges
    south, near = _sides(g, extended, island=False)
    inside = shapely.contains(quad, pts)
    near |= shapely.distance(pts, quad.exterior) < 3.0
    far = ~near
    np.testing.assert_array_equal((lc == SemanticClass.WATER)[far], (south & inside)[far])
    assert (south & ~inside & far).sum() > 20  # the grid beyond the extract: unknown, not sea


def test_sea_rule_is_in_the_table(tmp_path: Path, table) -> None:  # type: ignore[no-untyped-def]
    assert table.sea_code == SemanticClass.WATER
    user = tmp_path / "nosea.toml"
    user.write_text("[areas.natural]\ncoastline = 0\n")
    nosea = load_class_table(user)
    assert nosea.sea_code == 0
    osm = read_osm(_bay(tmp_path / "bay.osm"))
    lc = rasterize_osm(osm, grid(), nosea).band("landcover")
    assert not (lc == SemanticClass.WATER).any()


#: sha256 of the rasterized demo OSM (grid below), recorded before coastlines were read.
DEMO_DIGEST = "03200914e43719f024135155caeeee54798f4d672fe4bea73bf305035a0db18f"


def test_no_coastline_leaves_the_demo_unchanged(tmp_path: Path, table) -> None:  # type: ignore[no-untyped-def]
    osm = read_osm(package_data("demo", "bayreuth.osm.gz"))
    assert len(osm.coastlines) == 0
    g = GridSpec.from_bounds((11.50, 49.98, 11.60, 50.03), 20, UTM, bounds_crs="EPSG:4326")
    r = rasterize_osm(osm, g, table)
    user = tmp_path / "nosea.toml"
    user.write_text("[areas.natural]\ncoastline = 0\n")
    np.testing.assert_array_equal(r.data, rasterize_osm(osm, g, load_class_table(user)).data)
    assert hashlib.sha256(r.data.tobytes()).hexdigest() == DEMO_DIGEST
