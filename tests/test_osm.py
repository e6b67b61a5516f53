"""Reading OpenStreetMap files and the OSM class table."""

from __future__ import annotations

import bz2
import gzip
import textwrap
from pathlib import Path

import numpy as np
import pytest
import shapely

from trailblazer.errors import ConfigError, InputFileError
from trailblazer.grid import transform_points
from trailblazer.io.osm import osm_bounds, read_osm
from trailblazer.io.osm_classes import load_class_table
from trailblazer.semantic import SemanticClass

UTM = "EPSG:32632"
X0, Y0 = 650_000.0, 5_540_000.0  # near lon 11.1, lat 50.0


class OsmXml:
    """Builds a small OSM XML document from features drawn in UTM metres (relative to X0, Y0)."""

    def __init__(self) -> None:
        self.nodes: list[str] = []
        self.ways: list[str] = []
        self.relations: list[str] = []
        self._next = 1

    def _id(self) -> int:
        self._next += 1
        return self._next

    @staticmethod
    def _tags(tags: dict[str, str]) -> str:
        return "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())

    def node(self, x: float, y: float, tags: dict[str, str] | None = None) -> int:
        lon, lat = transform_points([X0 + x], [Y0 + y], UTM, "EPSG:4326")
        i = self._id()
        self.nodes.append(
            f'<node id="{i}" version="1" lat="{lat[0]:.8f}" lon="{lon[0]:.8f}">'
            f"{self._tags(tags or {})}</node>"
        )
        return i

    def way(
        self,
        xy: list[tuple[float, float]],
        tags: dict[str, str],
        closed: bool = False,
        node_ids: list[int] | None = None,
    ) -> int:
        ids = node_ids if node_ids is not None else [self.node(x, y) for x, y in xy]
        if closed:
            ids = [*ids, ids[0]]
        i = self._id()
        nds = "".join(f'<nd ref="{n}"/>' for n in ids)
        self.ways.append(f'<way id="{i}" version="1">{nds}{self._tags(tags)}</way>')
        return i

    def rect(self, x0: float, y0: float, x1: float, y1: float, tags: dict[str, str]) -> int:
        return self.way([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], tags, closed=True)

    def multipolygon(self, outer: int, tags: dict[str, str]) -> int:
        i = self._id()
        self.relations.append(
            f'<relation id="{i}" version="1"><member type="way" ref="{outer}" role="outer"/>'
            f"{self._tags({'type': 'multipolygon', **tags})}</relation>"
        )
        return i

    def text(self) -> str:
        body = "\n".join(self.nodes + self.ways + self.relations)
        return f"<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\">\n{body}\n</osm>\n"

    def write(self, path: Path) -> Path:
        data = self.text().encode()
        if path.suffix == ".gz":
            data = gzip.compress(data)
        elif path.suffix == ".bz2":
            data = bz2.compress(data)
        path.write_bytes(data)
        return path


def small_scene() -> OsmXml:
    doc = OsmXml()
    doc.way(
        [(100, 100), (500, 400), (1100, 250)],
        {"highway": "track", "tracktype": "grade3", "surface": "gravel"},
    )
    doc.way([(0, 700), (600, 700)], {"highway": "secondary", "bridge": "yes", "layer": "1"})
    doc.way([(300, 450), (300, 900)], {"waterway": "river"})
    doc.way([(50, 50), (60, 80)], {"highway": "footway", "tunnel": "yes"})
    doc.rect(600, 450, 1100, 850, {"landuse": "forest"})
    doc.rect(100, 600, 160, 660, {"building": "yes", "addr:street": "Hauptstrasse"})
    lake = doc.way([(900, 600), (1150, 600), (1150, 880), (900, 880)], {}, closed=True)
    doc.multipolygon(lake, {"natural": "water"})
    doc.node(700, 100, {"ford": "yes"})
    doc.node(710, 100, {"amenity": "bench"})
    return doc


# -------------------------------------------------------------------------- reading
@pytest.mark.parametrize("name", ["scene.osm", "scene.osm.gz", "scene.osm.bz2"])
def test_read_synthetic_xml(tmp_path: Path, name: str) -> None:
    osm = read_osm(small_scene().write(tmp_path / name))
    f = osm.features
    assert f.crs.to_epsg() == 4326
    assert set(f["category"]) == {"highway", "waterway", "area", "building", "water", "ford"}
    assert osm.count("highway=track") == 1
    assert osm.count("highway=footway") == 1  # read; the rasterizer drops tunnels
    assert len(osm.highways) == 3 and len(osm.waterways) == 1 and len(osm.buildings) == 1
    track = osm.highways[osm.highways["kind"] == "highway=track"].iloc[0]
    assert track["tags"]["tracktype"] == "grade3" and track["tags"]["surface"] == "gravel"
    assert track.geometry.geom_type == "LineString" and len(track.geometry.coords) == 3
    water = f[f["category"] == "water"]
    assert list(water["osm_type"]) == ["relation"]
    assert water.iloc[0].geometry.geom_type == "MultiPolygon"
    assert "addr:street" not in osm.buildings.iloc[0]["tags"]  # irrelevant tags dropped
    lon, lat = transform_points([X0 + 1025], [Y0 + 740], UTM, "EPSG:4326")
    assert water.iloc[0].geometry.contains(shapely.Point(lon[0], lat[0]))


def test_read_pbf_and_bbox(tmp_path: Path) -> None:
    import osmium

    xml = small_scene().write(tmp_path / "scene.osm")
    pbf = tmp_path / "scene.osm.pbf"
    with osmium.SimpleWriter(str(pbf)) as writer:
        for obj in osmium.FileProcessor(str(xml)):
            writer.add(obj)
    a, b = read_osm(xml), read_osm(pbf)
    assert len(a) == len(b) and sorted(a.features["kind"]) == sorted(b.features["kind"])

    # A box over the lake (y >= 560) keeps the lake and the forest; the track, river,
    # road, building and ford all lie outside it.
    lon, lat = transform_points([X0 + 950, X0 + 1200], [Y0 + 560, Y0 + 900], UTM, "EPSG:4326")
    cut = read_osm(pbf, bbox_lonlat=(lon[0], lat[0], lon[1], lat[1]))
    assert set(cut.features["kind"]) == {"natural=water", "landuse=forest"}
    assert cut.bbox_lonlat is not None

    # Truncated PBF: an InputFileError naming the file.
    data = pbf.read_bytes()
    bad = tmp_path / "cut.osm.pbf"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputFileError, match="cut.osm.pbf"):
        read_osm(bad)


@pytest.mark.parametrize(
    "name,content",
    [
        ("notes.osm", "this is not OpenStreetMap\n"),
        ("page.osm", "<html><body>hello</body></html>\n"),
        ("notes.txt", "<osm version='0.6'></osm>\n"),
        ("fake.osm.gz", "plain text, not gzip\n"),
    ],
)
def test_not_osm_is_input_file_error(tmp_path: Path, name: str, content: str) -> None:
    p = tmp_path / name
    p.write_text(content)
    with pytest.raises(InputFileError, match=name.replace(".", r"\.")):
        read_osm(p)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="not found"):
        read_osm(tmp_path / "nothing.osm.pbf")
    with pytest.raises(InputFileError, match="not a file"):
        read_osm(tmp_path)


def test_way_with_missing_nodes_keeps_the_rest(tmp_path: Path) -> None:
    doc = OsmXml()
    ids = [doc.node(0, 0), doc.node(100, 0), 999_999, doc.node(200, 50)]
    doc.way([], {"highway": "path"}, node_ids=ids)  # an extract cut off node 999999
    doc.way([], {"highway": "path"}, node_ids=[doc.node(0, 10), 999_998])
    osm = read_osm(doc.write(tmp_path / "cut.osm"))
    assert len(osm.highways) == 1
    assert len(osm.highways.iloc[0].geometry.coords) == 3


def test_osm_bounds(tmp_path: Path) -> None:
    doc = small_scene()
    plain = doc.write(tmp_path / "s.osm")
    expected = tuple(read_osm(plain).features.total_bounds)
    assert osm_bounds(plain) == pytest.approx(expected)
    text = doc.text().replace(
        '<osm version="0.6">',
        '<osm version="0.6">\n<bounds minlat="49.9" minlon="11.0" maxlat="50.1" maxlon="11.3"/>',
    )
    with_box = tmp_path / "b.osm"
    with_box.write_text(text)
    assert osm_bounds(with_box) == pytest.approx((11.0, 49.9, 11.3, 50.1))
    assert osm_bounds(with_box, use_header=False) == pytest.approx(expected)
    empty = tmp_path / "e.osm"
    empty.write_text("<?xml version='1.0'?>\n<osm version=\"0.6\"></osm>\n")
    with pytest.raises(InputFileError, match="e.osm"):
        osm_bounds(empty)
    with pytest.raises(InputFileError, match="not found"):
        osm_bounds(tmp_path / "none.osm")


def test_progress_callback(tmp_path: Path) -> None:
    seen: list[int] = []
    read_osm(small_scene().write(tmp_path / "s.osm"), progress=seen.append)
    assert seen and seen[-1] > 0 and seen == sorted(seen)


# ---------------------------------------------------------------------- class table
def test_packaged_table() -> None:
    t = load_class_table()
    assert t.area_code({"building": "house"}) == SemanticClass.OBSTACLE
    assert t.area_code({"building": "no", "landuse": "meadow"}) == SemanticClass.TRAVERSABLE
    assert t.area_code({"natural": "water"}) == SemanticClass.WATER
    assert t.area_code({"natural": "wood"}) == SemanticClass.VEGETATION
    assert t.area_code({"natural": "scrub"}) == SemanticClass.VEGETATION
    for v in ("grass", "meadow", "farmland"):
        assert t.area_code({"landuse": v}) == SemanticClass.TRAVERSABLE
    assert t.area_code({"natural": "heath"}) == SemanticClass.TRAVERSABLE
    for tags in (
        {"landuse": "residential"},
        {"landuse": "industrial"},
        {"amenity": "parking"},
        {"natural": "bare_rock"},
    ):
        assert t.area_code(tags) == SemanticClass.NON_TRAVERSABLE
    assert t.area_code({"landuse": "forest", "natural": "water"}) == SemanticClass.WATER
    assert t.area_code({"shop": "bakery"}) == 0
    track = t.line_class({"highway": "track"})
    assert track is not None and track.band == "tracks"
    widths = [track.width_for({"tracktype": f"grade{i}"}) for i in range(1, 6)]
    assert all(w > 0 for w in widths) and widths == sorted(widths, reverse=True)
    assert t.line_class({"highway": "primary"}).band == "roads"  # type: ignore[union-attr]
    assert t.line_class({"highway": "path"}).band == "paths"  # type: ignore[union-attr]
    for v in ("river", "stream", "canal", "ditch", "drain"):
        assert t.line_class({"waterway": v}).band == "waterways"  # type: ignore[union-attr]
    assert t.line_class({"highway": "proposed"}) is None
    assert t.band_code("waterways") == SemanticClass.WATER
    assert t.band_code("tracks") == SemanticClass.TRAVERSABLE


def test_user_table_overrides_and_extends(tmp_path: Path) -> None:
    user = tmp_path / "mine.toml"
    user.write_text(
        textwrap.dedent("""
        [areas.landuse]
        forest = "traversable"
        [areas.tourism]
        camp_site = 2
        [lines.highway.track]
        width_m = 9.0
        [lines.highway]
        path = { band = "none" }
        busway = { band = "roads", width_m = 4 }
    """)
    )
    t = load_class_table(user)
    assert t.area_code({"landuse": "forest"}) == SemanticClass.TRAVERSABLE
    assert t.area_code({"tourism": "camp_site"}) == SemanticClass.NON_TRAVERSABLE
    assert "tourism" in t.area_keys
    assert t.area_code({"landuse": "residential"}) == SemanticClass.NON_TRAVERSABLE  # kept
    track = t.line_class({"highway": "track"})
    assert track is not None and track.band == "tracks" and track.width_m == 9.0
    assert track.width_for({"tracktype": "grade1"}) == 4.0  # untouched entries kept
    assert t.line_class({"highway": "path"}) is None
    assert t.line_class({"highway": "busway"}).width_m == 4.0  # type: ignore[union-attr]
    assert str(user) in t.sources


@pytest.mark.parametrize(
    "text,key",
    [
        ("[colours]\nred = 1\n", "colours"),
        ('[areas.landuse]\nforest = "lava"\n', "areas.landuse.forest"),
        ("[areas.landuse]\nforest = 9\n", "areas.landuse.forest"),
        ("[areas]\nlanduse = 3\n", "areas.landuse"),
        ("[lines.highway.track]\nwidth_m = -1\n", "lines.highway.track.width_m"),
        ('[lines.highway.track]\ncolour = "red"\n', "lines.highway.track.colour"),
        ('[lines.highway.track]\nband = "rails"\n', "lines.highway.track.band"),
        ('[lines.highway.busway]\nband = "roads"\n', "lines.highway.busway"),
        (
            '[lines.highway.track.tracktype]\ngrade1 = "wide"\n',
            "lines.highway.track.tracktype.grade1",
        ),
        ("[bands]\nrails = 1\n", "bands.rails"),
        ("[areas.landuse\nforest = 3\n", "TOML"),
    ],
)
def test_bad_user_table(tmp_path: Path, text: str, key: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_class_table(p)
    assert "bad.toml" in str(info.value) and key in str(info.value)


def test_missing_user_table(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="absent.toml"):
        load_class_table(tmp_path / "absent.toml")


# ------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def liechtenstein(shared_data: Path):  # type: ignore[no-untyped-def]
    return read_osm(shared_data / "osm" / "liechtenstein.osm.pbf")


def test_liechtenstein_pbf(liechtenstein) -> None:  # type: ignore[no-untyped-def]
    osm = liechtenstein
    n_tracks = osm.count("highway=track")
    assert 1000 <= n_tracks <= 2000  # README: 1,392 tracks
    assert 600 <= osm.count("highway=path") <= 1500  # README: 959 paths
    assert 250 <= osm.count("waterway=stream") <= 500  # README: 374 streams
    assert len(osm.buildings) > 5000
    assert (osm.features["kind"].isin(["landuse=forest", "natural=wood"])).sum() > 100
    graded = osm.highways["tags"].map(lambda t: "tracktype" in t).sum()
    assert 0.5 * n_tracks < graded <= n_tracks  # README: 1,203 with tracktype
    assert (osm.features["osm_type"] == "relation").sum() > 0  # multipolygons assembled
    assert shapely.is_valid(np.asarray(osm.areas.geometry.array)).mean() > 0.99


def test_real_header_bounds(shared_data: Path) -> None:
    x0, y0, x1, y1 = osm_bounds(shared_data / "osm" / "north-bayreuth.osm.gz")
    assert 11.39 <= x0 < x1 <= 11.68 and 49.88 <= y0 < y1 <= 50.10  # README extent


def test_liechtenstein_bbox(shared_data: Path, liechtenstein) -> None:  # type: ignore[no-untyped-def]
    box = (9.50, 47.10, 9.55, 47.15)
    cut = read_osm(shared_data / "osm" / "liechtenstein.osm.pbf", bbox_lonlat=box)
    assert 0 < len(cut) < len(liechtenstein)
    assert shapely.intersects(np.asarray(cut.features.geometry.array), shapely.box(*box)).all()
    full = liechtenstein.features
    expected = shapely.intersects(np.asarray(full.geometry.array), shapely.box(*box)).sum()
    assert len(cut) == expected


# ------------------------------------------------------------ coastlines, ids, coordinates
def test_coastline_ways_are_lines_not_areas(tmp_path: Path) -> None:
    doc = OsmXml()
    doc.way([(-100.0, 500.0), (600.0, 450.0), (1300.0, 500.0)], {"natural": "coastline"})
    island = [(200.0, 100.0), (400.0, 100.0), (400.0, 300.0), (200.0, 300.0)]  # anticlockwise
    doc.way(island, {"natural": "coastline", "place": "islet"}, closed=True)
    doc.way(island, {"natural": "coastline", "landuse": "meadow"}, closed=True)
    osm = read_osm(doc.write(tmp_path / "coast.osm"))
    assert len(osm.coastlines) == 3 and set(osm.coastlines["kind"]) == {"natural=coastline"}
    assert set(osm.coastlines.geometry.geom_type) == {"LineString"}
    # A closed coastline ring is the island's outline, not an area of class "coastline";
    # other area tags on it still make an area (without the coastline tag).
    assert list(osm.areas["kind"]) == ["landuse=meadow"]
    assert "natural" not in osm.areas.iloc[0]["tags"]
    ring = osm.coastlines[osm.coastlines.geometry.is_ring].iloc[0].geometry
    assert shapely.is_ccw(ring)  # the file's direction is kept: land on the left


def test_extent_is_the_header_box(tmp_path: Path) -> None:
    doc = small_scene()
    assert read_osm(doc.write(tmp_path / "s.osm")).extent_lonlat is None
    text = doc.text().replace(
        '<osm version="0.6">',
        '<osm version="0.6">\n<bounds minlat="49.9" minlon="11.0" maxlat="50.1" maxlon="11.3"/>',
    )
    (tmp_path / "b.osm").write_text(text)
    assert read_osm(tmp_path / "b.osm").extent_lonlat == pytest.approx((11.0, 49.9, 11.3, 50.1))


def _nan_doc(value: str = "nan") -> str:
    doc = OsmXml()
    a, b, c = doc.node(0, 0), doc.node(100, 0), doc.node(200, 0)
    doc.way([], {"highway": "track"}, node_ids=[a, b, c])
    doc.way([], {"highway": "path"}, node_ids=[doc.node(0, 50), doc.node(50, 50)])
    text = doc.text()
    return text.replace(
        f'<node id="{b}" version="1" lat="', f'<node id="{b}" version="1" lat="{value}" x="'
    )


@pytest.mark.parametrize("value", ["nan", "inf", "-nan", "50.1x", ""])
def test_unreadable_coordinate_names_file_node_and_way(tmp_path: Path, value: str) -> None:
    p = tmp_path / "broken.osm.gz"
    p.write_bytes(gzip.compress(_nan_doc(value).encode()))
    with pytest.raises(InputFileError) as info:
        read_osm(p)
    msg = str(info.value)
    # node 3 is the bad one; way 5 (the track) uses it and cannot be built.
    assert "broken.osm.gz" in msg and "node 3" in msg and f"lat={value!r}" in msg
    assert "way 5" in msg and "cannot be built" in msg and "way 8" not in msg
    with pytest.raises(InputFileError, match="node 3"):
        osm_bounds(p, use_header=False)


def test_out_of_range_coordinate_names_node_and_way(tmp_path: Path) -> None:
    doc = OsmXml()
    a, b, c = doc.node(0, 0), doc.node(100, 0), doc.node(200, 0)
    doc.way([], {"highway": "track"}, node_ids=[a, b, c])
    text = doc.text()
    start = text.index(f'<node id="{b}"')
    end = text.index(">", start)
    text = text[:start] + f'<node id="{b}" version="1" lat="95.5" lon="11.0"' + text[end:]
    (tmp_path / "range.osm").write_text(text)
    with pytest.raises(InputFileError) as info:
        read_osm(tmp_path / "range.osm")
    msg = str(info.value)
    assert "range.osm" in msg and f"node {b}" in msg and "95.5" in msg and "way 5" in msg


def test_unreadable_header_box(tmp_path: Path) -> None:
    p = tmp_path / "hdr.osm"
    p.write_text(
        '<osm version="0.6"><bounds minlat="nan" minlon="11" maxlat="50" maxlon="12"/></osm>'
    )
    for call in (lambda: osm_bounds(p), lambda: read_osm(p)):
        with pytest.raises(InputFileError, match=r"hdr\.osm.*bounds.*minlat='nan'"):
            call()


def _josm_file(path: Path, order: str) -> Path:
    """A file as JOSM saves it: existing objects with positive ids, new ones negative.

    ``order="josm"`` writes the new objects after the old ones, as JOSM does;
    ``order="osmium"`` writes them first, by absolute id, as ``osmium sort`` does.
    """
    doc = OsmXml()
    text = doc.text()  # header only
    nodes: list[str] = []

    def node(i: int, x: float, y: float) -> None:
        lon, lat = transform_points([X0 + x], [Y0 + y], UTM, "EPSG:4326")
        at = f"lat='{lat[0]:.8f}' lon='{lon[0]:.8f}'"
        nodes.append(f"<node id='{i}' action='modify' visible='true' {at} />")

    for i, (x, y) in enumerate([(0, 0), (300, 0), (300, 300), (0, 300), (600, 0)], start=1):
        node(i, x, y)
    for i, (x, y) in enumerate([(150, -100), (700, 100), (900, 100), (800, 300), (700, 500)]):
        node(-(i + 1), x, y)
    ways = [
        # an existing forest outline into which JOSM inserted the new node -1
        "<way id='10'><nd ref='1'/><nd ref='-1'/><nd ref='2'/><nd ref='3'/><nd ref='4'/>"
        "<nd ref='1'/><tag k='landuse' v='forest'/></way>",
        # an existing track extended with new nodes
        "<way id='11'><nd ref='2'/><nd ref='5'/><nd ref='-2'/><tag k='highway' v='track'/></way>",
        # a new path and a new lake (a multipolygon of a new way)
        "<way id='-7'><nd ref='-2'/><nd ref='-5'/><tag k='highway' v='path'/></way>",
        "<way id='-8'><nd ref='-2'/><nd ref='-3'/><nd ref='-4'/><nd ref='-2'/></way>",
    ]
    rel = (
        "<relation id='-9'><member type='way' ref='-8' role='outer'/>"
        "<tag k='type' v='multipolygon'/><tag k='natural' v='water'/></relation>"
    )
    if order == "osmium":
        nodes = nodes[5:] + nodes[:5]
        ways = ways[2:] + ways[:2]
    body = "\n".join([*nodes, *ways, rel])
    text = text.replace("\n\n</osm>", f"\n{body}\n</osm>")
    path.write_text(text.replace('version="0.6"', "version='0.6' generator='JOSM'"))
    return path


@pytest.mark.parametrize("order", ["josm", "osmium"])
def test_josm_negative_ids_are_read(tmp_path: Path, order: str) -> None:
    osm = read_osm(_josm_file(tmp_path / "edited.osm", order))
    f = osm.features.set_index("kind")
    assert sorted(f.index) == ["highway=path", "highway=track", "landuse=forest", "natural=water"]
    assert f.loc["highway=path", "osm_id"] == -7
    assert (
        f.loc["natural=water", "osm_id"] == -9 and f.loc["natural=water", "osm_type"] == "relation"
    )
    assert f.loc["landuse=forest", "osm_id"] == 10
    assert len(f.loc["highway=track", "geometry"].coords) == 3  # the new node -2 is kept
    forest = f.loc["landuse=forest", "geometry"]
    assert len(shapely.get_coordinates(forest)) == 6  # the inserted node -1 is kept
    lon, lat = transform_points([X0 + 150], [Y0 - 99], UTM, "EPSG:4326")
    assert forest.contains(shapely.Point(lon[0], lat[0]))  # the bulge through node -1
    lake = f.loc["natural=water", "geometry"]
    lon, lat = transform_points([X0 + 800], [Y0 + 200], UTM, "EPSG:4326")
    assert lake.contains(shapely.Point(lon[0], lat[0]))


def test_unsorted_file_is_read(tmp_path: Path) -> None:
    doc = small_scene()
    # Ways written in descending id order, as some converters do.
    doc.ways.reverse()
    osm = read_osm(doc.write(tmp_path / "unsorted.osm"))
    assert sorted(osm.features["kind"]) == sorted(
        read_osm(small_scene().write(tmp_path / "s.osm")).features["kind"]
    )
