"""A self-contained HTML map: raster layers as toggleable overlays, the route with its legs.

The page is one file: Leaflet (inlined, see :mod:`trailblazer.io.html`), each
layer a PNG data URI and the route a GeoJSON object. It uses no web tiles and
needs no network when viewed.

Placement: Leaflet draws in Web Mercator (EPSG:3857), and an image overlay is
stretched over a latitude/longitude box. A UTM raster is neither axis-aligned
in longitude/latitude nor in Mercator, so each layer is coloured on its own
grid and then reprojected (nearest neighbour, GDAL) onto a north-up EPSG:3857
grid; that grid's corners, in longitude/latitude, are the overlay's bounds, and
because Mercator's x depends on longitude only and y on latitude only, the
stretched image lands on the right place everywhere, not just at the corners.
(A plain EPSG:4326 image would be off by Mercator's curvature in latitude.)

The page reports on itself in ``<pre id="tb-status">``: a JSON object with the
overlays, route parts, errors caught (script errors, failed resources,
``console.error``/``console.warn``) and URLs fetched; opened with ``#selftest``
it also toggles every overlay through the layer control and records whether
each one left and re-joined the map. Browser tests read it.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trailblazer.errors import InputError
from trailblazer.features.terrain import hillshade
from trailblazer.grid import GridSpec, transform_bounds, transform_points
from trailblazer.io.html import LeafletAssets, leaflet_assets
from trailblazer.io.route_geojson import format_length, parse_route
from trailblazer.raster import Raster
from trailblazer.semantic import SEMANTIC_COLORS, SEMANTIC_LABELS, SemanticClass
from trailblazer.warp import coarser, reproject_raster

__all__ = [
    "ERROR_TRAP_JS",
    "LEGEND_MARKER_CSS",
    "MapOverlay",
    "build_html_map",
    "costmap_overlay",
    "hillshade_overlay",
    "mercator_grid",
    "overlay_data",
    "page_head",
    "rgba_overlay",
    "script_json",
    "semantic_overlay",
    "site_overlays",
]

_MERCATOR = "EPSG:3857"
_WGS84 = "EPSG:4326"


@dataclass(frozen=True)
class MapOverlay:
    """One raster layer of the map.

    Attributes
    ----------
    name : str
        Name in the layer control.
    png : bytes
        RGBA PNG on a north-up Web Mercator grid.
    bounds : (south, west, north, east)
        Degrees (WGS 84) of the image's outer edges.
    opacity : float
        Initial opacity (0–1).
    visible : bool
        Shown when the page opens.
    legend : str, optional
        HTML fragment (made here, escaped) shown in the legend box.
    """

    name: str
    png: bytes
    bounds: tuple[float, float, float, float]
    opacity: float = 0.7
    visible: bool = True
    legend: str | None = None


def mercator_grid(grid: GridSpec, max_pixels: int = 2048) -> GridSpec:
    """A north-up EPSG:3857 grid covering ``grid`` with cells of about the same ground size.

    Parameters
    ----------
    grid : GridSpec
        Source grid (any CRS).
    max_pixels : int
        Cap on the output width and height (cells grow to keep within it).

    Examples
    --------
    >>> g = GridSpec.from_bounds((500000, 5500000, 503000, 5502000), 10, "EPSG:32632")
    >>> m = mercator_grid(g)
    >>> m.crs.to_epsg(), 290 < m.shape[1] < 320
    (3857, True)
    """
    b = transform_bounds(grid.bounds, grid.crs, _MERCATOR)
    cx, cy = (b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0
    _, lat = transform_points([cx], [cy], _MERCATOR, _WGS84)
    dx, dy = grid.cell_sizes_m()
    ground = float(min(np.mean(dx), np.mean(dy)))
    res = ground / max(math.cos(math.radians(float(lat[0]))), 1e-6)
    res = max(res, (b[2] - b[0]) / max_pixels, (b[3] - b[1]) / max_pixels)
    return GridSpec.from_bounds(b, res, _MERCATOR, align=False)


def _png(rgba: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba, dtype=np.uint8), mode="RGBA").save(buf, "PNG")
    return buf.getvalue()


def rgba_overlay(
    rgba: np.ndarray,
    grid: GridSpec,
    name: str,
    *,
    opacity: float = 0.7,
    visible: bool = True,
    legend: str | None = None,
    max_pixels: int = 2048,
) -> MapOverlay:
    """An overlay from an RGBA picture of a grid (reprojected to Web Mercator).

    Parameters
    ----------
    rgba : ndarray of uint8, shape (rows, cols, 4)
        Colours on ``grid``; alpha 0 = transparent.
    grid : GridSpec
    name : str
    opacity, visible, legend
        See :class:`MapOverlay`.
    max_pixels : int
        Cap on the reprojected image's width/height.
    """

    arr = np.asarray(rgba)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 4 or arr.shape[:2] != grid.shape:
        raise InputError(
            f"overlay {name!r}: expected uint8 RGBA of shape {(*grid.shape, 4)}, "
            f"got {arr.dtype} {arr.shape}"
        )
    merc = mercator_grid(grid, max_pixels)
    src = Raster(np.moveaxis(arr, -1, 0), grid, ("r", "g", "b", "a"))
    out = reproject_raster(src, merc, "nearest", dst_nodata=0)  # outside: alpha 0
    minx, miny, maxx, maxy = merc.bounds
    lon, lat = transform_points([minx, maxx], [miny, maxy], _MERCATOR, _WGS84)
    bounds = (float(lat[0]), float(lon[0]), float(lat[1]), float(lon[1]))
    return MapOverlay(
        name, _png(np.moveaxis(out.data, 0, -1)), bounds, float(opacity), bool(visible), legend
    )


def _gradient_legend(title: str, cmap: str, norm: Any, note: str) -> str:
    import matplotlib
    from matplotlib.colors import LogNorm

    cm = matplotlib.colormaps[cmap]
    stops = ", ".join(
        "rgb({},{},{})".format(*(int(round(255 * c)) for c in cm(t)[:3]))
        for t in np.linspace(0, 1, 9)
    )
    lo, hi = float(norm.vmin), float(norm.vmax)
    scale = " (log)" if isinstance(norm, LogNorm) else ""
    return (
        f'<div class="tb-legend-title">{html.escape(title)}{scale}</div>'
        f'<div class="tb-gradient" style="background: linear-gradient(to right, {stops})">'
        f'</div><div class="tb-ticks"><span>{lo:.3g}</span><span>{hi:.3g}</span></div>'
        f'<div class="tb-note">{html.escape(note)}</div>'
    )


def costmap_overlay(
    costmap: Raster,
    *,
    band: str = "cost",
    name: str = "costmap",
    opacity: float = 0.7,
    visible: bool = True,
    max_pixels: int = 2048,
) -> MapOverlay:
    """The costmap coloured as in :func:`trailblazer.viz.route.costmap_rgba`, with a legend."""
    from trailblazer.viz.route import COST_CMAP, IMPASSABLE_RGB, cost_norm, costmap_rgba

    cost = np.asarray(costmap.band(band), dtype=np.float64)
    norm = cost_norm(cost)
    imp = "rgb({},{},{})".format(*IMPASSABLE_RGB)
    legend = (
        _gradient_legend(name, COST_CMAP, norm, "transparent = unknown")
        + f'<div class="tb-swatch"><i style="background:{imp}"></i>impassable</div>'
    )
    return rgba_overlay(
        costmap_rgba(cost, norm),
        costmap.grid,
        name,
        opacity=opacity,
        visible=visible,
        legend=legend,
        max_pixels=max_pixels,
    )


def semantic_overlay(
    semantic: np.ndarray,
    grid: GridSpec,
    *,
    name: str = "semantic",
    opacity: float = 0.7,
    visible: bool = False,
    max_pixels: int = 2048,
) -> MapOverlay:
    """Semantic classes (codes of :class:`trailblazer.semantic.SemanticClass`); 0 transparent."""

    s = np.asarray(semantic, dtype=np.float64)
    codes = np.where(np.isfinite(s), s, 0).astype(np.int64)
    lut = np.zeros((256, 4), dtype=np.uint8)
    for c in SemanticClass:
        if c != SemanticClass.UNKNOWN:
            lut[int(c)] = (*SEMANTIC_COLORS[c], 255)
    rgba = lut[np.clip(codes, 0, 255)]
    present = {int(v) for v in np.unique(codes)}
    items = "".join(
        f'<div class="tb-swatch"><i style="background:rgb{SEMANTIC_COLORS[c]}"></i>'
        f"{html.escape(SEMANTIC_LABELS[c])}</div>"
        for c in SemanticClass
        if int(c) in present and c != SemanticClass.UNKNOWN
    )
    legend = f'<div class="tb-legend-title">{html.escape(name)}</div>{items}'
    return rgba_overlay(
        rgba, grid, name, opacity=opacity, visible=visible, legend=legend, max_pixels=max_pixels
    )


def hillshade_overlay(
    height: np.ndarray,
    grid: GridSpec,
    *,
    name: str = "hillshade",
    opacity: float = 1.0,
    visible: bool = True,
    max_pixels: int = 2048,
) -> MapOverlay:
    """Shaded relief of a height array on ``grid`` (grey; unknown transparent)."""

    hs = hillshade(np.asarray(height, dtype=np.float64), grid)
    grey = np.clip(np.nan_to_num(hs, nan=0.0) * 255.0, 0, 255).astype(np.uint8)
    rgba = np.stack([grey, grey, grey, np.where(np.isfinite(hs), 255, 0).astype(np.uint8)], axis=-1)
    return rgba_overlay(rgba, grid, name, opacity=opacity, visible=visible, max_pixels=max_pixels)


def _image_overlay(image: Raster, name: str, max_pixels: int) -> MapOverlay:
    rgb = np.asarray(image.data[:3], dtype=np.float64)
    if np.nanmax(rgb) > 1.5:
        rgb = rgb / 255.0
    ok = np.all(np.isfinite(rgb), axis=0)
    rgb8 = (np.clip(np.nan_to_num(rgb), 0, 1) * 255).astype(np.uint8)
    rgba = np.concatenate(
        [np.moveaxis(rgb8, 0, -1), np.where(ok, 255, 0).astype(np.uint8)[..., None]], axis=-1
    )
    return rgba_overlay(rgba, image.grid, name, opacity=1.0, visible=True, max_pixels=max_pixels)


def _coarse(layer: Raster, band: str | None, max_pixels: int, resampling: str) -> Raster:
    """``layer`` (one ``band`` of it), on a grid of at most ``(2 max_pixels)²`` cells.

    The overlays end as Web Mercator pictures of at most ``max_pixels`` a side; colouring a
    10^8-cell grid at full size first would hold gigabytes of RGBA and float copies
    (:func:`trailblazer.warp.coarser` samples without copying the grid).
    """
    return coarser(layer, (2 * max_pixels) ** 2, resampling, bands=None if band is None else [band])


def site_overlays(
    costmap: Raster,
    *,
    stack: Raster | None = None,
    image: Raster | None = None,
    band: str = "cost",
    max_pixels: int = 2048,
) -> list[MapOverlay]:
    """The standard layers of a site, bottom to top.

    ``image`` (RGB Raster, any grid) and the hillshade of ``stack``'s ``height``
    band, then ``stack``'s ``semantic`` band (hidden at first), then the costmap.
    """
    out: list[MapOverlay] = []
    if image is not None:
        if image.count < 3:
            raise InputError(f"imagery needs 3 bands (red, green, blue), got {image.band_names}")
        out.append(
            _image_overlay(_coarse(image, None, max_pixels, "bilinear"), "imagery", max_pixels)
        )
    if stack is not None and "height" in stack.band_names:
        height = _coarse(stack, "height", max_pixels, "bilinear")
        h = height.band("height")
        if np.isfinite(h).sum() > 4:
            out.append(
                hillshade_overlay(h, height.grid, visible=image is None, max_pixels=max_pixels)
            )
    if stack is not None and "semantic" in stack.band_names:
        sem = _coarse(stack, "semantic", max_pixels, "nearest")
        out.append(semantic_overlay(sem.band("semantic"), sem.grid, max_pixels=max_pixels))
    costmap = _coarse(costmap, band, max_pixels, "nearest")
    out.append(
        costmap_overlay(costmap, band=band, max_pixels=max_pixels, opacity=0.6 if out else 0.85)
    )
    return out


def script_json(value: Any) -> str:
    """A JSON value safe to place inside a ``<script>`` element."""
    text = json.dumps(value, allow_nan=False, ensure_ascii=False)
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


_PAGE_CSS = """
html, body { height: 100%; margin: 0; font: 13px/1.35 system-ui, sans-serif; }
#map { position: absolute; inset: 0; background: #e8e8e4; }
.tb-title { background: rgba(255,255,255,.9); padding: 6px 10px; border-radius: 4px;
  box-shadow: 0 1px 4px rgba(0,0,0,.3); max-width: 26em; }
.tb-title h1 { font-size: 15px; margin: 0 0 2px; }
.tb-legend { background: rgba(255,255,255,.9); padding: 6px 10px; border-radius: 4px;
  box-shadow: 0 1px 4px rgba(0,0,0,.3); min-width: 12em; }
"""
#: Style of the overlays' legends and the numbered waypoint markers (both pages use it).
LEGEND_MARKER_CSS = """
.tb-legend-title { font-weight: 600; margin-top: 4px; }
.tb-gradient { height: 10px; border: 1px solid #999; margin-top: 2px; }
.tb-ticks { display: flex; justify-content: space-between; font-size: 11px; }
.tb-note { font-size: 11px; color: #555; }
.tb-swatch { font-size: 12px; }
.tb-swatch i { display: inline-block; width: 12px; height: 12px; margin-right: 5px;
  vertical-align: -2px; border: 1px solid #777; }
.tb-wp { background: #1f4fd1; color: #fff; border: 2px solid #fff; border-radius: 50%;
  box-sizing: border-box; line-height: 18px; text-align: center; font-weight: 700;
  font-size: 12px; box-shadow: 0 1px 3px rgba(0,0,0,.5); }
"""
_PAGE_CSS += LEGEND_MARKER_CSS + "#tb-status { display: none; }\n"

# The page's own script. It only uses Leaflet's public API; see the module docstring for the
# status report it writes.
_PAGE_JS = r"""
(function () {
  var DATA = window.TB_DATA;
  var status = {ready: false, overlays: [], shown: [], legs: 0, waypoints: 0, route: false,
                toggles: {}, errors: window.TB_ERRORS, resources: []};
  function fmtLen(m) { return m >= 1000 ? (m / 1000).toFixed(2) + ' km' : m.toFixed(0) + ' m'; }
  function fmtNum(v) { return (v === null || v === undefined) ? '?' : Number(v).toPrecision(5); }
  try {
    var map = L.map('map', {zoomSnap: 0.25, preferCanvas: false});
    window.TB_MAP = map;
    var control = L.control.layers(null, null, {collapsed: false}).addTo(map);
    var all = [];
    DATA.overlays.forEach(function (o) {
      var b = L.latLngBounds([o.bounds[0], o.bounds[1]], [o.bounds[2], o.bounds[3]]);
      var layer = L.imageOverlay(o.url, b, {opacity: o.opacity, className: 'tb-overlay'});
      control.addOverlay(layer, o.name);
      if (o.visible) { layer.addTo(map); status.shown.push(o.name); }
      status.overlays.push(o.name);
      all.push({name: o.name, layer: layer});
    });
    var bounds = null;
    DATA.overlays.forEach(function (o) {
      var b = L.latLngBounds([o.bounds[0], o.bounds[1]], [o.bounds[2], o.bounds[3]]);
      bounds = bounds ? bounds.extend(b) : b;
    });
    if (DATA.route) {
      var feats = DATA.route.features;
      var hasLegs = feats.some(function (f) {
        return f.properties && f.properties.kind === 'leg'; });
      var line = L.geoJSON(DATA.route, {
        filter: function (f) { return f.properties && f.properties.kind === 'route'; },
        style: function () { return {color: '#ffffff', weight: hasLegs ? 7 : 6, opacity: 0.9,
                                     className: 'tb-route-casing'}; }
      });
      var routeLine = L.geoJSON(DATA.route, {
        filter: function (f) { return !hasLegs && f.properties && f.properties.kind === 'route'; },
        style: function () { return {color: '#1f4fd1', weight: 3.5, className: 'tb-route'}; },
        onEachFeature: function (f, l) {
          var p = f.properties;
          l.bindPopup('<b>Route</b><br>length ' + fmtLen(p.length_m) + '<br>cost ' +
                      fmtNum(p.cost));
        }
      });
      var legColours = ['#1f4fd1', '#e8710a'];
      var legs = L.geoJSON(DATA.route, {
        filter: function (f) { return f.properties && f.properties.kind === 'leg'; },
        style: function (f) { return {color: legColours[f.properties.index % 2], weight: 4,
                                      className: 'tb-leg'}; },
        onEachFeature: function (f, l) {
          var p = f.properties;
          l.bindPopup('<b>Leg ' + p.index + '</b> (waypoint ' + p.index + ' → ' + (p.index + 1) +
                      ')<br>length ' + fmtLen(p.length_m) + '<br>cost ' + fmtNum(p.cost));
          l.bindTooltip('leg ' + p.index + ': ' + fmtLen(p.length_m) + ', cost ' + fmtNum(p.cost),
                        {sticky: true});
          status.legs += 1;
        }
      });
      var wps = L.geoJSON(DATA.route, {
        filter: function (f) { return f.properties && f.properties.kind === 'waypoint'; },
        pointToLayer: function (f, latlng) {
          return L.marker(latlng, {icon: L.divIcon({className: 'tb-wp', iconSize: [22, 22],
                                                     html: String(f.properties.index)}),
                                   title: 'waypoint ' + f.properties.index});
        },
        onEachFeature: function (f, l) {
          var c = f.geometry.coordinates;
          l.bindPopup('<b>Waypoint ' + f.properties.index + '</b><br>' + c[1].toFixed(6) +
                      ', ' + c[0].toFixed(6));
          status.waypoints += 1;
        }
      });
      var routeGroup = L.layerGroup([line, routeLine, legs]).addTo(map);
      wps.addTo(map);
      control.addOverlay(routeGroup, 'route');
      control.addOverlay(wps, 'waypoints');
      status.route = line.getLayers().length > 0 || legs.getLayers().length > 0;
      var rb = L.geoJSON(DATA.route).getBounds();
      if (rb.isValid()) { bounds = bounds ? bounds.extend(rb) : rb; }
    }
    if (bounds) { map.fitBounds(bounds, {padding: [10, 10]}); } else { map.setView([0, 0], 2); }
    L.control.scale({imperial: false}).addTo(map);
    var title = L.control({position: 'topleft'});
    title.onAdd = function () {
      var d = L.DomUtil.create('div', 'tb-title'); d.innerHTML = DATA.titleHtml; return d;
    };
    title.addTo(map);
    if (DATA.legendHtml) {
      var legend = L.control({position: 'bottomright'});
      legend.onAdd = function () {
        var d = L.DomUtil.create('div', 'tb-legend'); d.innerHTML = DATA.legendHtml; return d;
      };
      legend.addTo(map);
      var syncLegend = function () {
        document.querySelectorAll('.tb-legend-item').forEach(function (el) {
          var o = all.filter(function (a) { return a.name === el.dataset.layer; })[0];
          el.style.display = (o && map.hasLayer(o.layer)) ? '' : 'none';
        });
      };
      map.on('overlayadd overlayremove', syncLegend);
      syncLegend();
    }
    if (DATA.attribution) { map.attributionControl.addAttribution(DATA.attribution); }
    if (location.hash === '#selftest') {
      var inputs = document.querySelectorAll('.leaflet-control-layers-overlays input');
      all.forEach(function (o, i) {
        var before = map.hasLayer(o.layer);
        inputs[i].click();
        var after = map.hasLayer(o.layer);
        inputs[i].click();
        status.toggles[o.name] = (before !== after) && (map.hasLayer(o.layer) === before);
      });
    }
  } catch (e) {
    window.TB_ERRORS.push('exception: ' + (e && e.stack ? e.stack : e));
  }
  function finish(tries) {
    var imgs = document.querySelectorAll('img.tb-overlay');
    var pending = Array.prototype.some.call(imgs, function (im) { return !im.complete; });
    if (pending && tries > 0) { setTimeout(function () { finish(tries - 1); }, 50); return; }
    status.images = imgs.length;
    status.imagesLoaded = Array.prototype.filter.call(imgs, function (im) {
      return im.complete && im.naturalWidth > 0; }).length;
    status.routePaths = document.querySelectorAll('path.tb-leg, path.tb-route').length;
    status.waypointMarkers = document.querySelectorAll('.tb-wp').length;
    if (window.performance && performance.getEntriesByType) {
      status.resources = performance.getEntriesByType('resource').map(function (r) {
        return r.name; }).filter(function (n) { return n.indexOf('data:') !== 0; });
    }
    status.ready = true;
    document.getElementById('tb-status').textContent = JSON.stringify(status);
  }
  window.addEventListener('load', function () { finish(100); });
})();
"""

ERROR_TRAP_JS = r"""
window.TB_ERRORS = [];
window.addEventListener('error', function (e) {
  var t = e.target;
  if (t && t !== window && (t.src || t.href)) {
    window.TB_ERRORS.push('resource failed: ' + (t.src || t.href).slice(0, 80));
  } else {
    window.TB_ERRORS.push('error: ' + e.message + ' at ' + e.filename + ':' + e.lineno);
  }
}, true);
window.addEventListener('unhandledrejection', function (e) {
  window.TB_ERRORS.push('unhandled rejection: ' + e.reason);
});
['error', 'warn'].forEach(function (level) {
  var orig = console[level];
  console[level] = function () {
    window.TB_ERRORS.push('console.' + level + ': ' +
      Array.prototype.map.call(arguments, String).join(' '));
    return orig.apply(console, arguments);
  };
});
"""


def overlay_data(overlays: Sequence[MapOverlay]) -> list[dict[str, Any]]:
    """The overlays as the pages' scripts read them: name, bounds, opacity, PNG data URI."""
    return [
        {
            "name": o.name,
            "bounds": list(o.bounds),
            "opacity": o.opacity,
            "visible": o.visible,
            "url": "data:image/png;base64," + base64.b64encode(o.png).decode("ascii"),
            "legend": o.legend,
        }
        for o in overlays
    ]


def _summary_html(title: str, route: Mapping[str, Any] | None) -> str:
    out = f"<h1>{html.escape(title)}</h1>"
    if route is not None:
        g = parse_route(route)
        length = format_length(g.length_m)
        cost = "?" if not math.isfinite(g.cost) else f"{g.cost:.5g}"
        out += (
            f"<div>route: {length}, cost {cost}; {len(g.legs)} leg(s), "
            f"{g.waypoint_index.size} waypoint(s)</div>"
            '<div class="tb-note">click a leg for its length and cost</div>'
        )
    return out


def _page_data(
    overlays: Sequence[MapOverlay],
    route: Mapping[str, Any] | None,
    title: str,
    attribution: str | None,
) -> dict[str, Any]:
    """What the page's script reads (``window.TB_DATA``): overlays, route, title and legend.

    Parameters
    ----------
    overlays : sequence of MapOverlay
    route : dict, optional
        Route FeatureCollection (WGS 84), already checked.
    title : str
    attribution : str, optional
        See :func:`build_html_map`.

    Returns
    -------
    dict
        JSON-ready; each overlay's PNG as a data URI, HTML fragments escaped.
    """
    legend = "".join(
        f'<div class="tb-legend-item" data-layer="{html.escape(o.name)}">{o.legend}</div>'
        for o in overlays
        if o.legend
    )
    return {
        "overlays": overlay_data(overlays),
        "route": dict(route) if route is not None else None,
        "titleHtml": _summary_html(title, route),
        "legendHtml": legend,
        "attribution": html.escape(attribution) if attribution else None,
    }


def page_head(title: str, assets: LeafletAssets, styles: Sequence[str]) -> list[str]:
    """The lines of a page up to ``</head>``: the error trap, Leaflet and ``styles`` inlined.

    Parameters
    ----------
    title : str
        Page title (escaped here).
    assets : LeafletAssets
    styles : sequence of str
        CSS texts, each its own ``<style>`` after Leaflet's.
    """
    js = assets.js.replace("</script", "<\\/script")
    return [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title>",
        f"<script>{ERROR_TRAP_JS}</script>",
        f"<!-- Leaflet {assets.version} (BSD 2-Clause, (c) Volodymyr Agafonkin, CloudMade), "
        "inlined -->",
        f"<style>{assets.css}</style>",
        *(f"<style>{css}</style>" for css in styles),
        f"<script>{js}</script>",
        "</head>",
    ]


def _page_html(title: str, assets: LeafletAssets, data_js: str) -> str:
    """The page around its data: Leaflet and the page's style and script inlined.

    Parameters
    ----------
    title : str
        Page title (escaped here).
    assets : LeafletAssets
        Leaflet's CSS and script.
    data_js : str
        The page data as script-safe JSON (:func:`_js`).

    Returns
    -------
    str
        The HTML text.
    """
    return "\n".join(
        [
            *page_head(title, assets, [_PAGE_CSS]),
            "<body>",
            '<div id="map"></div>',
            '<pre id="tb-status">pending</pre>',
            f"<script>window.TB_DATA = {data_js};</script>",
            f"<script>{_PAGE_JS}</script>",
            "</body>",
            "</html>",
            "",
        ]
    )


def build_html_map(
    overlays: Sequence[MapOverlay],
    route: Mapping[str, Any] | None = None,
    *,
    title: str = "Trailblazer",
    attribution: str | None = None,
    assets: LeafletAssets | None = None,
) -> str:
    """The HTML text of a self-contained map page.

    Parameters
    ----------
    overlays : sequence of MapOverlay
        Raster layers, bottom to top (see :func:`site_overlays`).
    route : dict, optional
        Route FeatureCollection (WGS 84): legs get popups with their length and
        cost, waypoints numbered markers.
    title : str
        Page title (shown in a box on the map).
    attribution : str, optional
        Plain text added to the map's attribution (e.g. the data sources).
    assets : LeafletAssets, optional
        Leaflet's files (default: the bundled ones, :func:`trailblazer.io.html.leaflet_assets`).

    Returns
    -------
    str
        The page.

    Raises
    ------
    InputError
        If the route is malformed or there is nothing to show.
    """
    if assets is None:
        assets = leaflet_assets()
    if not overlays and route is None:
        raise InputError("an HTML map needs at least one overlay or a route")
    if route is not None:
        parse_route(route)
    names = [o.name for o in overlays]
    if len(set(names)) != len(names):
        raise InputError(f"overlay names repeat: {names}")
    data = _page_data(overlays, route, title, attribution)
    try:
        data_js = script_json(data)
    except ValueError as exc:
        raise InputError(f"map data cannot be written as JSON ({exc})") from exc
    return _page_html(title, assets, data_js)
