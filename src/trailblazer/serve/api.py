"""The JSON API of ``trailblazer serve`` (FastAPI), which the page uses and scripts can use.

Every route is under ``/api`` and documented in the OpenAPI document at ``/openapi.json``
(interactive at ``/docs``). Each change answers with the whole :class:`State`, so a client
redraws from one response.

==========================================  ==================================================
``GET /api/site``                           the site: name, CRS, bounds, cell size, speed
``GET /api/state``                          waypoints, route, legs, observations, undo
``GET /api/route``                          the route FeatureCollection (409: there is none)
``PUT /api/waypoints``                      replace every waypoint
``POST /api/waypoints``                     add one (at ``index``, default the end)
``PUT /api/waypoints/{i}``                  move waypoint ``i`` (from 0)
``DELETE /api/waypoints/{i}``               delete waypoint ``i``
``GET /api/observations``                   the observations FeatureCollection
``POST /api/observations``                  add one: a Polygon and ``impassable``, ``scale``
                                            (with ``factor``) or ``clear``
``DELETE /api/observations/{id}``           delete one
``POST /api/undo``                          undo the last change (409: nothing to undo)
``GET /api/export/{name}``                  ``route.geojson``, ``route.gpx``, ``route.kml``,
                                            ``costmap.tif`` (COG), ``nav2.zip`` (YAML + image)
==========================================  ==================================================

Errors are JSON ``{"error": {"type": ..., "message": ...}}``: 400/422 for bad input (a waypoint
off the map or on impassable ground, a polygon outside the site or whose edges cross, a
malformed body), 404 for an unknown waypoint, observation or route, 405 for a method a route
does not take, 409 for no route or nothing to undo, 401 without the token, 411 for a body sent
chunked (without Content-Length), 413 for a body over :data:`MAX_BODY_BYTES`, 421 for a
``Host`` the token-free loopback server does not answer to (:data:`LOOPBACK_HOSTS`: a page
elsewhere reaching 127.0.0.1 by DNS rebinding), 500 for a failure of the server (logged; the
server goes on).

With a token (``trailblazer serve`` makes one on any address but 127.0.0.1), every request,
the page and ``/openapi.json`` included, must carry it: ``Authorization: Bearer TOKEN`` or
``?token=TOKEN`` (``/docs`` and ``/redoc`` with ``?token=TOKEN`` read the OpenAPI document
with it).
"""

from __future__ import annotations

import io
import logging
import secrets
import tempfile
import zipfile
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlencode

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from trailblazer.errors import InputError, NoPathError, OutputWriteError, TrailblazerError
from trailblazer.export.bundle import write_costmap_cog
from trailblazer.export.nav2 import occupancy_from_costmap, write_nav2_map
from trailblazer.export.route import write_route_geojson, write_route_gpx, write_route_kml
from trailblazer.grid import transform_bounds
from trailblazer.io.observations import ACTIONS, make_observation, observations_document
from trailblazer.serve.page import planner_page
from trailblazer.serve.session import PlanningSession

__all__ = ["EXPORTS", "LOOPBACK_HOSTS", "MAX_BODY_BYTES", "State", "create_app"]

log = logging.getLogger(__name__)

#: Largest request body (bytes): an observation of MAX_VERTICES vertices is about 0.4 MB.
MAX_BODY_BYTES = 2 * 2**20
#: The ``Host`` names the token-free loopback server answers to.
LOOPBACK_HOSTS = ("127.0.0.1", "localhost")

#: Downloads, by name: (media type, what it holds).
EXPORTS: dict[str, tuple[str, str]] = {
    "route.geojson": ("application/geo+json", "the route, its legs and waypoints (WGS 84)"),
    "route.gpx": ("application/gpx+xml", "GPX 1.1: waypoints, the route and the exact track"),
    "route.kml": ("application/vnd.google-earth.kml+xml", "KML 2.2 for Google Earth"),
    "costmap.tif": ("image/tiff", "the costmap with the observations (Cloud-Optimised GeoTIFF)"),
    "nav2.zip": ("application/zip", "Nav2 map_server YAML + image of that costmap"),
}


class Leg(BaseModel):
    """One leg of the route."""

    index: int = Field(description="From 1.")
    length_m: float
    cost: float
    time_s: float = Field(description="Estimated time: cost / cheapest cost / speed.")


class Total(BaseModel):
    """The whole route."""

    length_m: float
    cost: float
    time_s: float


class State(BaseModel):
    """What the page shows: every change answers with it."""

    waypoints: list[list[float]] = Field(description="[lon, lat] each, WGS 84.")
    route: dict[str, Any] | None = Field(description="Route FeatureCollection, or null.")
    legs: list[Leg]
    total: Total | None
    route_error: str | None = Field(description="Why there is no route, when observations cut it.")
    observations: dict[str, Any] = Field(description="Observations FeatureCollection, in order.")
    undo: str | None = Field(description="What an undo would revert, or null.")
    replan_ms: float = Field(description="Milliseconds the last replan took.")


class Site(BaseModel):
    """The site served."""

    name: str
    crs: str
    bounds_lonlat: list[float] = Field(description="[west, south, east, north].")
    cell_size_m: list[float] = Field(description="[dx, dy].")
    shape: list[int] = Field(description="[rows, cols].")
    speed_mps: float
    actions: list[str]


class Waypoint(BaseModel):
    """A waypoint, WGS 84."""

    lon: float = Field(ge=-180, le=180)
    lat: float = Field(ge=-90, le=90)
    index: int | None = Field(default=None, description="Where to insert (from 0); default: end.")


class Position(BaseModel):
    """A new position, WGS 84."""

    lon: float = Field(ge=-180, le=180)
    lat: float = Field(ge=-90, le=90)


class Waypoints(BaseModel):
    """Every waypoint, in order."""

    waypoints: list[tuple[float, float]] = Field(max_length=100)


class PolygonGeometry(BaseModel):
    """A GeoJSON Polygon, WGS 84 longitude/latitude."""

    type: Literal["Polygon"]
    coordinates: list[list[tuple[float, float]]] = Field(min_length=1)


class ObservationIn(BaseModel):
    """An observation: an area and what it says."""

    geometry: PolygonGeometry
    action: Literal["impassable", "scale", "clear"]
    factor: float | None = Field(default=None, description="Cost multiplier, 'scale' only.")
    note: str = Field(default="", max_length=1000)


#: Expected failures of a request: exception → (HTTP status, error type). Starlette picks the
#: most specific class of an exception's MRO (a BandError is an InputError: 422).
_EXPECTED: dict[type[Exception], tuple[int, str]] = {
    InputError: (422, "bad_input"),
    NoPathError: (409, "no_route"),
    IndexError: (404, "not_found"),
    KeyError: (404, "not_found"),
    LookupError: (409, "nothing_to_undo"),
}


def _error(status: int, kind: str, message: str) -> JSONResponse:
    return JSONResponse({"error": {"type": kind, "message": message}}, status_code=status)


def _install_errors(app: FastAPI) -> None:
    """Every failure becomes a JSON error; none stops the server."""

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        parts = []
        for e in exc.errors():
            where = ".".join(str(p) for p in e.get("loc", ()) if p != "body")
            parts.append(f"{where or 'body'}: {e.get('msg')}")
        return _error(422, "invalid_request", "; ".join(parts) or "malformed request")

    def expected(status: int, kind: str) -> Callable[[Request, Exception], Awaitable[JSONResponse]]:
        async def handler(request: Request, exc: Exception) -> JSONResponse:
            # a KeyError's str() quotes its message
            keyerr = isinstance(exc, KeyError) and not isinstance(exc, InputError) and exc.args
            return _error(status, kind, str(exc.args[0]) if keyerr else str(exc))

        return handler

    for exc_type, (status, kind) in _EXPECTED.items():
        app.add_exception_handler(exc_type, expected(status, kind))  # type: ignore[arg-type]

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # unknown routes and methods, bodies that are not JSON: the same error shape
        kind = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "bad_request")
        return _error(exc.status_code, kind, f"{request.method} {request.url.path}: {exc.detail}")

    @app.exception_handler(OutputWriteError)
    @app.exception_handler(TrailblazerError)
    async def _server(request: Request, exc: TrailblazerError) -> JSONResponse:
        log.error("%s %s: %s", request.method, request.url.path, exc)
        return _error(500, "server_error", str(exc))

    @app.exception_handler(Exception)
    async def _bug(request: Request, exc: Exception) -> JSONResponse:
        log.exception("%s %s failed", request.method, request.url.path)
        return _error(500, "internal_error", f"internal error ({type(exc).__name__}: {exc})")


def _install_limits(app: FastAPI, hosts: tuple[str, ...] | None) -> None:
    """Refuse a request body over :data:`MAX_BODY_BYTES` (413) or of no stated length (411:
    chunked) before it is read, and, when
    ``hosts`` is given, a ``Host`` header that names none of them (421: a page elsewhere that
    reaches 127.0.0.1 through DNS rebinding names its own host)."""

    @app.middleware("http")
    async def _check(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        if "transfer-encoding" in request.headers:  # chunked: its size is known only once read
            return _error(
                411, "length_required", "send the request body with a Content-Length header"
            )
        length = request.headers.get("content-length", "0")
        if not length.isdigit() or int(length) > MAX_BODY_BYTES:
            return _error(
                413, "too_large", f"a request body may hold at most {MAX_BODY_BYTES} bytes"
            )
        if hosts is not None:
            host = request.headers.get("host", "").rsplit(":", 1)[0].strip("[]").lower()
            if host not in hosts:
                return _error(
                    421, "wrong_host", f"this server answers to {', '.join(hosts)}, not {host!r}"
                )
        return await call_next(request)


def _install_token(app: FastAPI, token: str) -> None:
    """Refuse (401) every request that does not carry ``token``."""

    @app.middleware("http")
    async def _check(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        given = request.query_params.get("token", "")
        auth = request.headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            given = auth[7:].strip()
        if not secrets.compare_digest(given.encode(), token.encode()):
            return _error(
                401, "unauthorized", "this server needs its token: ?token=... or a bearer header"
            )
        return await call_next(request)


def _export_bytes(session: PlanningSession, name: str) -> bytes:
    """The bytes of one download, written by the package's exporters into a temporary folder."""
    with tempfile.TemporaryDirectory(prefix="trailblazer-serve-") as d:
        folder = Path(d)
        if name == "costmap.tif":
            return write_costmap_cog(session.observed_costmap(), folder / name).read_bytes()
        if name == "nav2.zip":
            occ = occupancy_from_costmap(session.observed_costmap())
            mode: Any = session.site.config.nav2_mode
            paths = write_nav2_map(occ, folder / "costmap_nav2.yaml", mode=mode)
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for p in paths:
                    z.write(p, p.name)
            return buf.getvalue()
        route = session.route_geojson()
        if route is None:
            raise NoPathError(session.route_error or "no route: add at least two waypoints")
        title = f"Trailblazer — {session.site.config.name}"
        if name == "route.geojson":
            return write_route_geojson(route, folder / name).read_bytes()
        if name == "route.gpx":
            return write_route_gpx(route, folder / name, name=title).read_bytes()
        return write_route_kml(route, folder / name, name=title).read_bytes()


def _site_info(session: PlanningSession) -> Site:
    g = session.grid
    w, s, e, n = transform_bounds(g.bounds, g.crs, "EPSG:4326")
    dy, dx = g.cell_size_m
    return Site(
        name=session.site.config.name,
        crs=g.crs.to_string(),
        bounds_lonlat=[w, s, e, n],
        cell_size_m=[dx, dy],
        shape=list(g.shape),
        speed_mps=session.speed_mps,
        actions=list(ACTIONS),
    )


def create_app(
    session: PlanningSession, *, token: str | None = None, hosts: tuple[str, ...] | None = None
) -> FastAPI:
    """The web app over a planning session.

    Parameters
    ----------
    session : PlanningSession
    token : str, optional
        When given, every request must carry it (see the module docstring).
    hosts : tuple of str, optional
        When given, the only ``Host`` names answered (the loopback server's:
        :data:`LOOPBACK_HOSTS`).
    """
    app = FastAPI(
        title="Trailblazer serve",
        description="Plan and replan routes on a site's costmap; mark areas from field reports.",
        version="1",
        docs_url=None if token is not None else "/docs",  # with a token: the pages below
        redoc_url=None if token is not None else "/redoc",
    )
    _install_errors(app)
    _install_limits(app, hosts)
    if token is not None:
        _install_token(app, token)

        # FastAPI's own pages fetch the OpenAPI document without the token (401)
        spec = f"{app.openapi_url}?{urlencode({'token': token})}"

        @app.get("/docs", response_class=HTMLResponse, include_in_schema=False)
        def docs() -> HTMLResponse:
            return get_swagger_ui_html(openapi_url=spec, title=f"{app.title} - docs")

        @app.get("/redoc", response_class=HTMLResponse, include_in_schema=False)
        def redoc() -> HTMLResponse:
            return get_redoc_html(openapi_url=spec, title=f"{app.title} - ReDoc")

    html: dict[str, str] = {}

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def index() -> HTMLResponse:
        if "page" not in html:  # built once, on first request
            html["page"] = planner_page(session)
        return HTMLResponse(html["page"])

    _install_routes(app, session)
    return app


def _install_routes(app: FastAPI, s: PlanningSession) -> None:
    """The ``/api`` routes (see the module docstring)."""

    def state() -> State:
        return State.model_validate(s.state())

    @app.get("/api/site", response_model=Site)
    def site() -> Site:
        return _site_info(s)

    @app.get("/api/state", response_model=State)
    def get_state() -> State:
        return state()

    @app.get("/api/route")
    def get_route() -> JSONResponse:
        route = s.route_geojson()
        if route is None:
            raise NoPathError(s.route_error or "no route: add at least two waypoints")
        return JSONResponse(route, media_type="application/geo+json")

    @app.put("/api/waypoints", response_model=State)
    def put_waypoints(body: Waypoints) -> State:
        s.set_waypoints(body.waypoints)
        return state()

    @app.post("/api/waypoints", response_model=State)
    def post_waypoint(body: Waypoint) -> State:
        s.add_waypoint(body.lon, body.lat, body.index)
        return state()

    @app.put("/api/waypoints/{index}", response_model=State)
    def move_waypoint(index: int, body: Position) -> State:
        s.move_waypoint(index, body.lon, body.lat)
        return state()

    @app.delete("/api/waypoints/{index}", response_model=State)
    def delete_waypoint(index: int) -> State:
        s.delete_waypoint(index)
        return state()

    @app.get("/api/observations")
    def get_observations() -> JSONResponse:
        with s.lock:
            doc = observations_document(s.observations)
        return JSONResponse(doc, media_type="application/geo+json")

    @app.post("/api/observations", response_model=State, status_code=201)
    def post_observation(body: ObservationIn) -> State:
        geometry = body.geometry.model_dump()
        geometry["coordinates"] = [[list(p) for p in ring] for ring in geometry["coordinates"]]
        obs = make_observation(geometry, body.action, factor=body.factor, note=body.note)
        s.add_observation(obs)
        return state()

    @app.delete("/api/observations/{obs_id}", response_model=State)
    def delete_observation(obs_id: str) -> State:
        s.delete_observation(obs_id)
        return state()

    @app.post("/api/undo", response_model=State)
    def undo() -> State:
        s.undo()
        return state()

    @app.get("/api/export/{name}")
    def export(name: str) -> Response:
        if name not in EXPORTS:
            raise KeyError(f"no download {name!r}; there are {', '.join(EXPORTS)}")
        with s.lock:
            data = _export_bytes(s, name)
        media, _ = EXPORTS[name]
        headers = {"Content-Disposition": f'attachment; filename="{name}"'}
        return Response(data, media_type=media, headers=headers)
