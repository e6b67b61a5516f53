"""`trailblazer serve`'s JSON API through FastAPI's test client, on the built demo site.

Every bad input the issue names gets a 4xx with a JSON error and leaves the session as it was;
the route after observations is the batch planner's on the observed costmap (same cost), the
observations persist, and ``trailblazer run`` applies them.
"""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
import zipfile

import gpxpy
import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from shapely.geometry import LineString, shape

from trailblazer.errors import InputFileError
from trailblazer.grid import transform_points
from trailblazer.io.observations import make_observation, read_observations
from trailblazer.io.route_geojson import parse_route, read_route_geojson
from trailblazer.planning.observations import apply_observations
from trailblazer.planning.route import plan_route
from trailblazer.serve.api import create_app
from trailblazer.serve.session import PlanningSession

pytestmark = pytest.mark.xdist_group("demo_built")


@pytest.fixture
def session(demo_site):
    return PlanningSession(demo_site)


@pytest.fixture
def client(session):
    return TestClient(create_app(session), raise_server_exceptions=False)


def square(session, x, y, half_m):
    """A square Polygon (GeoJSON, lon/lat) of half-side ``half_m`` around site point (x, y)."""
    xs = np.array([x - half_m, x + half_m, x + half_m, x - half_m, x - half_m])
    ys = np.array([y - half_m, y - half_m, y + half_m, y + half_m, y - half_m])
    lon, lat = transform_points(xs, ys, session.grid.crs, "EPSG:4326")
    return {"type": "Polygon", "coordinates": [np.column_stack([lon, lat]).tolist()]}


def across_route(session, half_m=300.0):
    """A square on the first leg, a third of the way along."""
    xy = session.route.legs[0].xy
    x, y = xy[len(xy) // 3]
    return square(session, x, y, half_m)


def error_of(resp, status):
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"error"} and body["error"]["message"], body
    return body["error"]["message"]


def route_line(state):
    f = next(f for f in state["route"]["features"] if f["properties"]["kind"] == "route")
    return LineString(f["geometry"]["coordinates"])


# ------------------------------------------------------------------------------- reading
def test_state_is_the_sites_route(client, demo_site):
    st = client.get("/api/state").json()
    planned = parse_route(read_route_geojson(demo_site / "route.geojson"))
    assert len(st["waypoints"]) == 3 and len(st["legs"]) == 2
    assert st["total"]["cost"] == pytest.approx(planned.cost, rel=1e-9)
    assert st["total"]["length_m"] == pytest.approx(planned.length_m, rel=1e-9)
    assert st["undo"] is None and st["route_error"] is None
    leg = st["legs"][0]
    assert leg["time_s"] > leg["length_m"] / 2.0  # never faster than the cheapest ground
    site = client.get("/api/site").json()
    assert site["name"] == "north-bayreuth-demo" and site["actions"] == [
        "impassable",
        "scale",
        "clear",
    ]
    route = client.get("/api/route")
    assert route.status_code == 200 and route.json()["type"] == "FeatureCollection"


def test_openapi_documents_the_api(client):
    doc = client.get("/openapi.json").json()
    for path in (
        "/api/state",
        "/api/waypoints",
        "/api/waypoints/{index}",
        "/api/observations",
        "/api/observations/{obs_id}",
        "/api/undo",
        "/api/export/{name}",
        "/api/route",
    ):
        assert path in doc["paths"], path
    assert "ObservationIn" in doc["components"]["schemas"]
    page = client.get("/")
    assert page.status_code == 200 and "tb-panel" in page.text and "TB_DATA" in page.text
    assert "http://" not in page.text.split("<script>window.TB_DATA")[0].split("<style>")[0]


# ------------------------------------------------------------------------------ waypoints
def test_waypoint_edits_replan(client, session):
    wps = client.get("/api/state").json()["waypoints"]
    mid = [(wps[0][0] + wps[1][0]) / 2, (wps[0][1] + wps[1][1]) / 2]
    st = client.post("/api/waypoints", json={"lon": mid[0], "lat": mid[1], "index": 1}).json()
    assert len(st["waypoints"]) == 4 and len(st["legs"]) == 3
    ref = plan_route(session.model_costmap, st["waypoints"], crs="EPSG:4326")
    assert st["total"]["cost"] == pytest.approx(ref.cost, rel=1e-9)
    moved = [mid[0] + 0.003, mid[1]]
    st = client.put("/api/waypoints/1", json={"lon": moved[0], "lat": moved[1]}).json()
    assert st["waypoints"][1] == pytest.approx(moved)
    st = client.delete("/api/waypoints/1").json()
    assert st["waypoints"] == wps and st["undo"] == "delete waypoint 2"
    error_of(client.delete("/api/waypoints/7"), 404)
    error_of(client.put("/api/waypoints/-1", json={"lon": 11.5, "lat": 50.0}), 404)
    error_of(client.post("/api/waypoints", json={"lon": 11.5, "lat": 50.0, "index": 9}), 404)
    st = client.put("/api/waypoints", json={"waypoints": []}).json()
    assert st["route"] is None and st["legs"] == [] and st["total"] is None
    error_of(client.get("/api/route"), 409)


def test_waypoint_off_the_map_or_on_impassable_ground(client, session):
    before = client.get("/api/state").json()
    msg = error_of(client.post("/api/waypoints", json={"lon": 12.5, "lat": 50.0}), 422)
    assert "outside" in msg
    r, c = np.argwhere(~np.isfinite(session.costs))[0]
    lon, lat = session.grid.lonlat(r, c)
    msg = error_of(client.post("/api/waypoints", json={"lon": float(lon), "lat": float(lat)}), 422)
    assert "impassable" in msg and "waypoint 4" in msg
    assert client.get("/api/state").json() == before


def test_unreachable_goal_is_refused(client, session):
    """A closed ring of impassable ground around the last waypoint: the route is cut (reported,
    the observation kept); a new waypoint inside the ring is refused (409), nothing changes."""
    lon3, lat3 = client.get("/api/state").json()["waypoints"][2]
    (x,), (y,) = transform_points([lon3], [lat3], "EPSG:4326", session.grid.crs)
    outer = square(session, x, y, 600.0)["coordinates"][0]
    hole = square(session, x, y, 200.0)["coordinates"][0]
    ring = {"type": "Polygon", "coordinates": [outer, hole[::-1]]}
    st = client.post("/api/observations", json={"geometry": ring, "action": "impassable"})
    assert st.status_code == 201, st.text
    assert st.json()["route"] is None and "waypoint 2 to waypoint 3" in st.json()["route_error"]
    error_of(client.get("/api/route"), 409)
    client.put("/api/waypoints", json={"waypoints": []})
    far = session.grid.lonlat(5, 5)
    client.post("/api/waypoints", json={"lon": float(far[0]), "lat": float(far[1])})
    before = client.get("/api/state").json()
    msg = error_of(client.post("/api/waypoints", json={"lon": lon3, "lat": lat3}), 409)
    assert "no route from waypoint 1 to waypoint 2" in msg
    assert client.get("/api/state").json() == before


# ---------------------------------------------------------------------------- observations
def test_impassable_area_reroutes_like_the_batch_planner(client, session, demo_site):
    before = client.get("/api/state").json()
    poly = across_route(session)
    resp = client.post(
        "/api/observations", json={"geometry": poly, "action": "impassable", "note": "flooded ford"}
    )
    assert resp.status_code == 201
    st = resp.json()
    area = shape(poly)
    assert route_line(before).intersects(area) and not route_line(st).intersects(area)
    assert st["total"]["cost"] > before["total"]["cost"]
    obs = read_observations(demo_site / "observations.geojson")
    assert [o.note for o in obs] == ["flooded ford"]
    ref = plan_route(
        apply_observations(session.model_costmap, obs), st["waypoints"], crs="EPSG:4326"
    )
    assert st["total"]["cost"] == pytest.approx(ref.cost, rel=1e-9)
    # a new session (a restart of serve) restores the observation and the route
    again = PlanningSession(demo_site).state()
    assert again["total"]["cost"] == pytest.approx(st["total"]["cost"], rel=1e-12)
    assert again["observations"] == st["observations"]


def test_run_applies_the_observations(client, session, demo_site):
    """`trailblazer run` after an observation: its route is the server's, its COG has it."""
    from trailblazer.site.pipeline import run_site

    st = client.post(
        "/api/observations", json={"geometry": across_route(session), "action": "impassable"}
    ).json()
    result = run_site(demo_site)
    assert "route" in result.ran and "exports" in result.ran
    planned = parse_route(read_route_geojson(demo_site / "route.geojson"))
    assert planned.cost == pytest.approx(st["total"]["cost"], rel=1e-9)
    with rasterio.open(demo_site / "costmap.tif") as ds:
        exported = ds.read(1)
    np.testing.assert_array_equal(
        exported, session.observed_costmap().band("cost").astype(np.float32)
    )
    assert run_site(demo_site).ran == []  # nothing changed: nothing to do


def test_an_undone_observation_leaves_nothing_to_rerun(client, session, demo_site):
    """Undo leaves an empty observations file; `run` reran the route and every export for it."""
    from trailblazer.site.pipeline import run_site

    run_site(demo_site)  # the copy's exports name their folder: settled once
    client.post(
        "/api/observations", json={"geometry": across_route(session), "action": "impassable"}
    )
    client.post("/api/undo")
    assert read_observations(demo_site / "observations.geojson") == []
    assert run_site(demo_site).ran == []


def test_scale_and_clear(client, session):
    model = session.costs.copy()
    xy = session.route.legs[0].xy
    x, y = xy[len(xy) // 2]
    big, small = square(session, x, y, 500.0), square(session, x, y, 150.0)
    client.post("/api/observations", json={"geometry": big, "action": "scale", "factor": 4})
    inside = np.isfinite(model) & (session.costs != model)
    assert inside.sum() > 50
    np.testing.assert_allclose(session.costs[inside], 4 * model[inside])
    st = client.post("/api/observations", json={"geometry": small, "action": "clear"}).json()
    cleared = inside & (session.costs == model)
    assert 0 < cleared.sum() < inside.sum()
    assert [f["properties"]["action"] for f in st["observations"]["features"]] == ["scale", "clear"]
    assert st["observations"]["features"][0]["properties"]["factor"] == 4.0


def test_undo_reverts_each_change(client, session):
    start = client.get("/api/state").json()
    client.post(
        "/api/observations", json={"geometry": across_route(session), "action": "impassable"}
    )
    wps = start["waypoints"]
    client.delete("/api/waypoints/2")
    st = client.post("/api/undo").json()
    assert st["waypoints"] == wps and len(st["observations"]["features"]) == 1
    st = client.post("/api/undo").json()
    assert st["observations"]["features"] == []
    assert st["total"]["cost"] == pytest.approx(start["total"]["cost"], rel=1e-12)
    np.testing.assert_array_equal(session.costs, PlanningSession(session.site).costs)
    error_of(client.post("/api/undo"), 409)
    # deleting an observation is undoable too
    st = client.post(
        "/api/observations", json={"geometry": across_route(session), "action": "impassable"}
    ).json()
    oid = st["observations"]["features"][0]["properties"]["id"]
    assert client.delete(f"/api/observations/{oid}").json()["observations"]["features"] == []
    assert len(client.post("/api/undo").json()["observations"]["features"]) == 1
    error_of(client.delete("/api/observations/nope"), 404)


@pytest.mark.parametrize(
    ("body", "status", "words"),
    [
        ({"action": "impassable"}, 422, "geometry"),
        (
            {"geometry": {"type": "Point", "coordinates": [11.5, 50.0]}, "action": "impassable"},
            422,
            "geometry",
        ),
        ("bowtie", 422, "Self-intersection"),
        ("outside", 422, "outside the site"),
        ("tiny", 422, "no cell centre"),
        ("ok", 422, "factor"),  # scale without a factor
        ({"geometry": "ok", "action": "flood"}, 422, "action"),
        ({"geometry": "ok", "action": "scale", "factor": -2}, 422, "factor"),
        # beyond 1000 (or under 0.001) a route's costs lose their precision; 1e300 and then
        # 1e-300 made the planner overflow (a 500, the observation saved all the same)
        ({"geometry": "ok", "action": "scale", "factor": 1e300}, 422, "from 0.001 to 1000"),
        ({"geometry": "ok", "action": "scale", "factor": 1e-4}, 422, "from 0.001 to 1000"),
        ({"geometry": "ok", "action": "impassable", "factor": 2}, 422, "factor"),
        (
            {
                "geometry": {"type": "Polygon", "coordinates": [[[11.5, 50.0], [11.5, 50.0]]]},
                "action": "impassable",
            },
            422,
            "area",
        ),
        (
            {
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[200.0, 50.0], [201, 50], [201, 51], [200, 50]]],
                },
                "action": "impassable",
            },
            422,
            "longitude",
        ),
    ],
)
def test_bad_observations(client, session, body, status, words):
    good = across_route(session)
    c = np.array(good["coordinates"][0])
    named = {
        "bowtie": {"type": "Polygon", "coordinates": [[c[0], c[2], c[1], c[3], c[0]]]},
        "outside": {"type": "Polygon", "coordinates": [(c + np.array([1.0, 0.0])).tolist()]},
        "tiny": square(session, *session.route.legs[0].xy[3] + 15.0, 0.5),
        "ok": good,
    }
    if isinstance(body, str):
        body = (
            {"geometry": named[body], "action": "scale"}
            if body == "ok"
            else {"geometry": named[body], "action": "impassable"}
        )
    elif body.get("geometry") == "ok":
        body = {**body, "geometry": good}
    body = json.loads(json.dumps(body, default=lambda a: a.tolist()))
    before = client.get("/api/state").json()
    msg = error_of(client.post("/api/observations", json=body), status)
    assert words.lower() in msg.lower(), msg
    assert client.get("/api/state").json() == before


def test_malformed_bodies(client):
    for method, path, kw in [
        ("post", "/api/observations", {"content": b"{not json"}),
        ("post", "/api/waypoints", {"json": {"lon": "east", "lat": 50}}),
        ("post", "/api/waypoints", {"json": {"lon": 500, "lat": 50}}),
        ("put", "/api/waypoints", {"json": {"waypoints": [[1, 2, 3]]}}),
        ("put", "/api/waypoints/x", {"json": {"lon": 11.5, "lat": 50}}),
    ]:
        resp = getattr(client, method)(path, headers={"content-type": "application/json"}, **kw)
        assert resp.status_code == 422, (path, kw, resp.text)
        assert resp.json()["error"]["message"]


def test_the_server_survives_a_failing_request(client, session, monkeypatch):
    def boom():
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(session, "state", boom)
    msg = error_of(client.get("/api/state"), 500)
    assert "simulated bug" in msg
    monkeypatch.undo()
    assert client.get("/api/state").status_code == 200


def test_observations_file_unwritable_leaves_the_session(client, session, demo_site):
    (demo_site / "observations.geojson").mkdir()  # a folder where the file goes
    before = client.get("/api/state").json()
    resp = client.post(
        "/api/observations", json={"geometry": across_route(session), "action": "impassable"}
    )
    assert resp.status_code >= 400 and resp.json()["error"]["message"]
    assert client.get("/api/state").json() == before


def test_a_failed_replan_saves_nothing(client, session, demo_site, monkeypatch):
    """An observation whose replan fails is neither kept nor saved, and makes no undo entry
    (the field test's 1e-300 factor overflowed the planner: a 500, yet the observation was
    saved and every later edit failed)."""
    before = client.get("/api/state").json()
    path = demo_site / "observations.geojson"
    saved = path.read_bytes() if path.exists() else None

    def overflow() -> None:
        raise OverflowError("cannot convert float infinity to integer")

    monkeypatch.setattr(session, "_plan", overflow)
    resp = client.post(
        "/api/observations", json={"geometry": across_route(session), "action": "impassable"}
    )
    assert resp.status_code == 500
    monkeypatch.undo()
    assert client.get("/api/state").json() == before
    assert (path.read_bytes() if path.exists() else None) == saved


def test_a_failed_undo_can_be_undone_again(client, session, demo_site):
    """Undo took its entry off before restoring: a restore that failed lost the entry."""
    area = across_route(session)
    assert (
        client.post(
            "/api/observations", json={"geometry": area, "action": "impassable"}
        ).status_code
        == 201
    )
    path = demo_site / "observations.geojson"
    path.unlink()
    path.mkdir()  # the file cannot be written
    assert client.post("/api/undo").status_code >= 400
    path.rmdir()
    assert (
        client.get("/api/state").json()["undo"] == f"add observation {session.observations[0].id}"
    )
    assert client.post("/api/undo").status_code == 200
    assert client.get("/api/state").json()["observations"]["features"] == []
    assert read_observations(path) == []


def test_limits_and_the_error_shape(session):
    """Found by a field test: a body of any size was parsed, holes escaped the vertex limit,
    another Host reached the loopback server (DNS rebinding), and 404/405/400 had FastAPI's
    own shape."""
    from trailblazer.serve.api import LOOPBACK_HOSTS, MAX_BODY_BYTES

    local = TestClient(
        create_app(session, hosts=LOOPBACK_HOSTS),
        base_url="http://127.0.0.1:8000",
        raise_server_exceptions=False,
    )
    assert local.get("/api/state").status_code == 200
    assert "localhost" in error_of(local.get("/api/state", headers={"host": "evil.example"}), 421)
    big = b"[" + b"0," * (MAX_BODY_BYTES // 2) + b"0]"
    headers = {"content-type": "application/json"}
    assert "at most" in error_of(local.put("/api/waypoints", content=big, headers=headers), 413)
    chunks = (big[k : k + 65536] for k in range(0, len(big), 65536))  # chunked, no length
    msg = error_of(local.put("/api/waypoints", content=chunks, headers=headers), 411)
    assert "Content-Length" in msg
    shell = across_route(session)["coordinates"][0]
    hole = [[shell[0][0] + 1e-6 * k, shell[0][1]] for k in range(3)] + [shell[0]]
    holes = {"type": "Polygon", "coordinates": [shell, *[hole] * 3000]}
    msg = error_of(
        local.post("/api/observations", json={"geometry": holes, "action": "impassable"}), 422
    )
    assert "vertices in all its rings" in msg
    assert error_of(local.get("/api/nowhere"), 404)
    assert error_of(local.patch("/api/waypoints"), 405)
    bad_utf8 = local.post("/api/observations", content=b'{"note": "\xff"}', headers=headers)
    assert bad_utf8.status_code in (400, 422) and bad_utf8.json()["error"]["message"]


# ------------------------------------------------------------------------------- downloads
def test_downloads(client, session):
    client.post(
        "/api/observations", json={"geometry": across_route(session), "action": "impassable"}
    )
    st = client.get("/api/state").json()
    gpx = gpxpy.parse(client.get("/api/export/route.gpx").text)
    assert len(gpx.waypoints) == 3
    assert [round(w.longitude, 6) for w in gpx.waypoints] == [
        round(w[0], 6) for w in st["waypoints"]
    ]
    assert gpx.routes and gpx.tracks
    geo = client.get("/api/export/route.geojson").json()
    assert parse_route(geo).cost == pytest.approx(st["total"]["cost"])
    ET.fromstring(client.get("/api/export/route.kml").content)
    resp = client.get("/api/export/costmap.tif")
    assert "attachment" in resp.headers["content-disposition"]
    with rasterio.MemoryFile(resp.content) as mf, mf.open() as ds:
        cog = ds.read(1)
    assert np.isinf(cog).sum() > np.isinf(session.model_costmap.band("cost")).sum()
    with zipfile.ZipFile(io.BytesIO(client.get("/api/export/nav2.zip").content)) as z:
        names = sorted(z.namelist())
    assert names[-1] == "costmap_nav2.yaml" and len(names) == 2
    error_of(client.get("/api/export/route.shp"), 404)
    client.put("/api/waypoints", json={"waypoints": []})
    error_of(client.get("/api/export/route.gpx"), 409)


# ------------------------------------------------------------------------------ the token
def test_token_rule(session):
    c = TestClient(create_app(session, token="s3cret"))
    for path in ("/", "/api/state", "/openapi.json", "/api/export/route.gpx"):
        assert c.get(path).status_code == 401, path
        assert c.get(path, params={"token": "wrong"}).status_code == 401
    assert c.get("/api/state", params={"token": "s3cret"}).status_code == 200
    assert c.get("/api/state", headers={"Authorization": "Bearer s3cret"}).status_code == 200
    assert c.post("/api/undo").status_code == 401
    assert c.get("/api/state", headers={"Authorization": "Bearer wrong"}).json()["error"]
    # /docs with the token reads the OpenAPI document with it (it fetched it without: 401)
    for docs, quoted in (
        ("/docs", "'/openapi.json?token=s3cret'"),
        ("/redoc", '"/openapi.json?token=s3cret"'),
    ):
        assert c.get(docs).status_code == 401
        page = c.get(docs, params={"token": "s3cret"})
        assert page.status_code == 200 and quoted in page.text, page.text
    assert c.get("/openapi.json", params={"token": "s3cret"}).json()["info"]["version"] == "1"


def test_damaged_observations_file_stops_the_session(demo_site):
    (demo_site / "observations.geojson").write_text(
        '{"type": "FeatureCollection", "features": [1]}'
    )
    with pytest.raises(InputFileError, match="observations.geojson"):
        PlanningSession(demo_site)


def test_observation_outside_the_site_in_the_file(demo_site):
    ring = [[12.5, 50.0], [12.51, 50.0], [12.51, 50.01], [12.5, 50.0]]
    from trailblazer.io.observations import write_observations

    write_observations(
        [make_observation({"type": "Polygon", "coordinates": [ring]}, "impassable")],
        demo_site / "observations.geojson",
    )
    with pytest.raises(InputFileError, match="outside the site"):
        PlanningSession(demo_site)


def test_the_sites_waypoint_names_reach_serves_exports(demo_site):
    """Names a site's route gives its waypoints (a waypoints_file's name column) are those of
    serve's route while the waypoint stays in place; serve had numbered them all."""
    route_file = PlanningSession(demo_site).site.route
    doc = json.loads(route_file.read_text())
    names = iter(["village", "ridge", "lake"])
    for f in doc["features"]:
        if f["properties"].get("kind") == "waypoint":
            f["properties"]["name"] = next(names)
    route_file.write_text(json.dumps(doc))
    session = PlanningSession(demo_site)
    assert session.waypoint_names() == ["village", "ridge", "lake"]
    points = [
        f["properties"]["name"]
        for f in session.route_geojson()["features"]
        if f["properties"]["kind"] == "waypoint"
    ]
    assert points == ["village", "ridge", "lake"]
    lon, lat = session.waypoints[1]
    session.move_waypoint(1, lon + 0.001, lat)
    assert session.waypoint_names() == ["village", "waypoint 2", "lake"]
