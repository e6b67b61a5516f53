"""Site config parsing: strict keys with line numbers, paths relative to the file."""

from __future__ import annotations

import pytest

from trailblazer.errors import ConfigError, InputFileError
from trailblazer.site.config import load_site_config


def write(tmp_path, text: str):
    (tmp_path / "dem.tif").write_bytes(b"")
    p = tmp_path / "site.toml"
    p.write_text(text)
    return p


def test_valid_config_resolves_paths(tmp_path):
    p = write(
        tmp_path,
        """
[site]
name = "x"
resolution = 30

[inputs]
dem = "dem.tif"

[route]
waypoints = [[11.5, 50.0], [11.6, 50.01]]

[outputs]
dir = "results"
nav2_mode = "scale"
""",
    )
    c = load_site_config(p)
    assert c.dem == ((tmp_path / "dem.tif").resolve(),)
    assert c.resolution == 30.0 and c.crs == "auto" and c.model == "default"
    assert c.waypoints == ((11.5, 50.0), (11.6, 50.01))
    assert c.out_dir == (tmp_path / "results").resolve()
    assert c.nav2_mode == "scale"


def test_lidar_crs_file_is_relative_to_the_config(tmp_path, monkeypatch):
    """A .wkt beside the config is found from any working folder (a field test ran a site
    from its parent folder and got "unknown CRS 'data/autzen-srs.wkt'")."""
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "srs.wkt").write_text("EPSG:2994")
    p = write(tmp_path, "[site]\nresolution = 3\n[inputs]\nlidar_crs = 'data/srs.wkt'\n")
    monkeypatch.chdir(tmp_path.parent)
    assert load_site_config(p).lidar_crs == str((tmp_path / "data" / "srs.wkt").resolve())
    q = write(tmp_path, "[site]\nresolution = 3\n[inputs]\nlidar_crs = 'EPSG:2994'\n")
    assert load_site_config(q).lidar_crs == "EPSG:2994"


def test_unknown_key_names_key_and_line(tmp_path):
    p = write(tmp_path, "[site]\nresolution = 30\n\n[inputs]\ndem = 'dem.tif'\ndme = 'x'\n")
    with pytest.raises(ConfigError, match=r"site.toml:6: \[inputs\] dme: unknown key"):
        load_site_config(p)


def test_unknown_section(tmp_path):
    p = write(tmp_path, "[site]\nresolution = 30\n[extras]\na = 1\n")
    with pytest.raises(ConfigError, match=r"site.toml:3: \[extras\]: unknown section"):
        load_site_config(p)


def test_missing_file_names_file_and_line(tmp_path):
    p = write(tmp_path, "[site]\nresolution = 30\n[inputs]\nosm = 'nowhere.osm.gz'\n")
    with pytest.raises(
        ConfigError, match=r"site.toml:4: \[inputs\] osm: file not found: .*nowhere"
    ):
        load_site_config(p)


def test_not_toml_and_missing(tmp_path):
    p = write(tmp_path, "[site\nresolution = \n")
    with pytest.raises(InputFileError, match="TOML"):
        load_site_config(p)
    with pytest.raises(InputFileError, match="nope.toml"):
        load_site_config(tmp_path / "nope.toml")


def test_text_roundtrip(tmp_path):
    from trailblazer.site.config import site_config_text

    raw = {
        "site": {
            "name": 'a "quoted" name',
            "resolution": 30.0,
            "bounds": [1, 2.5, 3, 4],
            "bounds_crs": "EPSG:32632",
        },
        "inputs": {"dem": [str(tmp_path / "dem.tif")]},
        "route": {"waypoints": [[11.5, 50.0], [11.6, 50.1]]},
    }
    (tmp_path / "dem.tif").write_bytes(b"")
    p = tmp_path / "x.toml"
    p.write_text(site_config_text(raw, header="made by a test"))
    c = load_site_config(p)
    assert c.name == 'a "quoted" name' and c.bounds == (1.0, 2.5, 3.0, 4.0)
    assert c.waypoints == ((11.5, 50.0), (11.6, 50.1))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[site]\nresolution = -3\n", "positive"),
        ("[site]\nresolution = 'big'\n", "wrong type"),
        ("[site]\nresolution = 3\n[outputs]\nnav2_mode = 'png'\n", "raw, scale or trinary"),
        ("[site]\nresolution = 3\n[route]\nwaypoints = [[1, 2, 3]]\n", "pairs"),
        ("[site]\nresolution = nan\n", r"site.toml:2: \[site\] resolution: must be a positive"),
        ("[site]\nresolution = inf\n", "positive"),
        (
            "[site]\nresolution = 3\n[route]\ninflation_m = -50\n",
            r"site.toml:4: \[route\] inflation_m: must be a number >= 0 .*got -50",
        ),
        ("[site]\nresolution = 3\n[route]\nsnap_m = -1.5\n", r"\[route\] snap_m: .*got -1.5"),
        ("[site]\nresolution = 3\n[route]\nsnap_m = nan\n", r"\[route\] snap_m: .*got nan"),
        ("[site]\nresolution = 3\n[route]\nwaypoints = [[11.5, nan]]\n", "finite"),
        ("[site]\nresolution = 3\nbounds = [3, 0, 1, 4]\n", "minx < maxx"),
        (
            "[site]\nresolution = 3\n[outputs]\ndir = '../../../x'\n",
            r"site.toml:4: \[outputs\] dir: '../../../x' leads out of the site folder",
        ),
        ("[site]\nresolution = 3\n[outputs]\ndir = 'out/../../x'\n", "leads out of the site"),
        ("[site]\nresolution = 3\n[outputs]\ndir = ''\n", "must name a folder"),
        (
            "[site]\nresolution = 3\n[route]\nwaypoints = [[1, 2], [3, 4]]\n"
            "waypoints_file = 'dem.tif'\n",
            r"site.toml:5: \[route\] waypoints_file: and waypoints both give the route",
        ),
        (
            "[site]\nresolution = 3\n[route]\nwaypoints = [[1, 2]]\n",
            r"\[route\] waypoints: a route needs at least 2 waypoints, got 1",
        ),
        (
            "[site]\nresolution = 3\n[route]\nwaypoints_crs = 'EPSG:999999'\n",
            r"site.toml:4: \[route\] waypoints_crs: unknown CRS .EPSG:999999",
        ),
        ("[site]\nresolution = 3\n[inputs]\nlidar_crs = 'gone.wkt'\n", "file not found"),
        (
            "[site]\nresolution = 3\nbounds = [0, 0, 1, 1]\n",
            r"site.toml:3: \[site\] bounds: with crs = .auto. needs bounds_crs",
        ),
        ("[site]\nresolution = 3\ncrs = 'EPSG:4326'\n", r"\[site\] crs: 'WGS 84' is geographic"),
        ("[site]\nresolution = 3\ncrs = 'EPSG:99999'\n", r"\[site\] crs: unknown CRS"),
        (
            "[site]\nresolution = 3\n[inputs]\nosm = '.'\n",
            r"site.toml:4: \[inputs\] osm: .* is a folder",
        ),
        (
            "[site]\nresolution = 3\n[inputs]\nintensity_max = 0\n",
            r"site.toml:4: \[inputs\] intensity_max: must be the LiDAR intensity",
        ),
        (
            "[site]\nresolution = 3\n[model]\nname = 'simm'\n",
            r"site.toml:4: \[model\] name: 'simm' is neither a model file .*shipped: .*sim",
        ),
    ],
)
def test_values_out_of_range(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_site_config(write(tmp_path, text))


def test_output_folder_inside_or_absolute(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    base = "[site]\nresolution = 3\n[outputs]\n"
    for value, want in [
        ("out/../results", site / "results"),
        (".", site),
        (str(tmp_path / "elsewhere"), tmp_path / "elsewhere"),  # absolute: on purpose
    ]:
        (site / "site.toml").write_text(base + f"dir = '{value}'\n")
        assert load_site_config(site / "site.toml").out_dir == want.resolve()


def test_not_utf8_names_file_line_and_byte(tmp_path):
    p = tmp_path / "site.toml"
    data = b'[site]\nresolution = 3\nname = "Bayreuth Nord \xfc"\n'
    p.write_bytes(data)
    offset = data.index(b"\xfc")
    with pytest.raises(ConfigError, match=rf"site.toml:3: not UTF-8 text: byte {offset} is 0xfc"):
        load_site_config(p)


def test_text_roundtrip_control_characters(tmp_path):
    from trailblazer.site.config import site_config_text

    name = 'tab\there, "quote", back\\slash, two\nlines, bell\x07, del\x7f, ü'
    p = tmp_path / "x.toml"
    p.write_text(site_config_text({"site": {"name": name, "resolution": 3}}, "from\x01 here\nok"))
    assert load_site_config(p).name == name
