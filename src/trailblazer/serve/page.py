"""The page of ``trailblazer serve``: one HTML document, Leaflet inlined, no network at view time.

The layers are the site's (:func:`trailblazer.viz.html_map.site_overlays`: hillshade,
semantic classes, the model's costmap) as PNG data URIs; the route, the waypoints and the
observations come from the JSON API (:mod:`trailblazer.serve.api`) and are redrawn after every
change. The page's script and style are package files (``trailblazer/data/web/planner.js``,
``planner.css``), inlined here.

What the page does: a click on the map adds a waypoint, a drag moves it, a right-click deletes
it; "Draw area" takes clicks as the corners of a polygon, "Finish" marks it impassable, its
cost × k, or cleared; "Undo" reverts the last change; legs are listed with their length, cost
and time; errors from the API are shown in the panel. ``window.TB_STATE`` holds the last state
and ``document.body.dataset.pending`` the number of requests in flight (browser tests wait on
it).
"""

from __future__ import annotations

import html

from trailblazer.io.geotiff import open_raster, read_raster
from trailblazer.io.html import leaflet_assets
from trailblazer.resources import package_data
from trailblazer.serve.session import PlanningSession
from trailblazer.viz.html_map import (
    LEGEND_MARKER_CSS,
    overlay_data,
    page_head,
    script_json,
    site_overlays,
)

__all__ = ["planner_page"]


def _page_data(session: PlanningSession) -> dict[str, object]:
    """What the script reads (``window.TB_DATA``): overlays, title, speed, attribution."""
    with open_raster(session.site.features) as ds:  # only the bands the layers draw
        present = [b for b in ("height", "semantic") if b in ds.descriptions]
    stack = read_raster(session.site.features, bands=present) if present else None
    overlays = site_overlays(session.model_costmap, stack=stack)
    cfg = session.site.config
    return {
        "title": f"Trailblazer — {cfg.name}",
        "overlays": overlay_data(overlays),
        "speed": session.speed_mps,
        "attribution": "© OpenStreetMap contributors (ODbL)" if cfg.osm is not None else "",
    }


def planner_page(session: PlanningSession) -> str:
    """The HTML text of the planning page of ``session``'s site."""
    assets = leaflet_assets()
    data = _page_data(session)
    app_js = package_data("web", "planner.js").read_text(encoding="utf-8")
    app_js = app_js.replace("</script", "<\\/script")
    app_css = package_data("web", "planner.css").read_text(encoding="utf-8")
    title = html.escape(str(data["title"]))
    return "\n".join(
        [
            *page_head(str(data["title"]), assets, [LEGEND_MARKER_CSS, app_css]),
            '<body data-pending="0">',
            '<div id="map"></div>',
            _PANEL.replace("{title}", title),
            f"<script>window.TB_DATA = {script_json(data)};</script>",
            f"<script>{app_js}</script>",
            "</body>",
            "</html>",
            "",
        ]
    )


_PANEL = """<div id="tb-panel">
<h1>{title}</h1>
<div class="tb-help">Click the map to add a waypoint; drag one to move it; right-click it to
delete it.</div>
<div id="tb-message" role="status"></div>
<h2>Route</h2>
<div id="tb-total">no route yet</div>
<table id="tb-legs"><thead><tr><th>leg</th><th>length</th><th>cost</th><th>time</th></tr>
</thead><tbody></tbody></table>
<div class="tb-buttons">
<button id="tb-undo" type="button" disabled>Undo</button>
<button id="tb-clear" type="button">Clear waypoints</button>
</div>
<h2>Observations</h2>
<div class="tb-buttons">
<select id="tb-action" aria-label="what the area is">
<option value="impassable">impassable</option>
<option value="scale">cost × k</option>
<option value="clear">cleared</option>
</select>
<label id="tb-factor-label">k <input id="tb-factor" type="number" value="3" min="0.01"
step="0.5"></label>
</div>
<div class="tb-buttons">
<button id="tb-draw" type="button">Draw area</button>
<button id="tb-finish" type="button" disabled>Finish area</button>
<button id="tb-cancel" type="button" disabled>Cancel</button>
</div>
<ol id="tb-observations"></ol>
<h2>Layers</h2>
<div id="tb-legend"></div>
<h2>Downloads</h2>
<div id="tb-downloads">
<a data-export="route.gpx" href="#">GPX</a>
<a data-export="route.geojson" href="#">GeoJSON</a>
<a data-export="route.kml" href="#">KML</a>
<a data-export="costmap.tif" href="#">costmap COG</a>
<a data-export="nav2.zip" href="#">Nav2 map</a>
</div>
</div>"""
