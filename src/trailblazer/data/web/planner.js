// The planning page of `trailblazer serve` (see trailblazer/serve/page.py). Leaflet's public
// API only; every change goes through the JSON API (/api, see trailblazer/serve/api.py), which
// answers with the whole state, and the page redraws from it.
(function () {
  'use strict';
  var DATA = window.TB_DATA;
  var TOKEN = new URLSearchParams(location.search).get('token');
  var pending = 0;
  var state = null;
  var drawing = null;  // {points: [latlng], line: L.Polyline, marks: L.LayerGroup}

  function $(id) { return document.getElementById(id); }
  function fmtLen(m) { return m >= 1000 ? (m / 1000).toFixed(2) + ' km' : m.toFixed(0) + ' m'; }
  function fmtTime(s) {
    var h = Math.floor(s / 3600), m = Math.round((s - 3600 * h) / 60);
    if (m === 60) { h += 1; m = 0; }
    return h > 0 ? h + ' h ' + (m < 10 ? '0' : '') + m + ' min' : m + ' min';
  }
  function fmtCost(v) { return Number(v).toPrecision(5); }
  function withToken(url) {
    return TOKEN ? url + (url.indexOf('?') < 0 ? '?' : '&') + 'token=' +
      encodeURIComponent(TOKEN) : url;
  }
  function setPending(d) { pending += d; document.body.dataset.pending = String(pending); }

  function message(text, kind) {
    var el = $('tb-message');
    el.textContent = text || '';
    el.className = text ? (kind || 'error') : '';
  }

  // One request to the API; the state it answers with is drawn. Errors are shown.
  function api(method, path, body) {
    setPending(1);
    var opts = {method: method, headers: {}};
    if (TOKEN) { opts.headers.Authorization = 'Bearer ' + TOKEN; }
    if (body !== undefined) {
      opts.headers['Content-Type'] = 'application/json';
      opts.body = JSON.stringify(body);
    }
    return fetch(path, opts).then(function (r) {
      return r.json().then(function (doc) { return {ok: r.ok, status: r.status, doc: doc}; },
                           function () { return {ok: r.ok, status: r.status, doc: null}; });
    }).then(function (res) {
      if (res.ok) {
        message('');
        draw(res.doc);
      } else {
        var e = res.doc && res.doc.error;
        message((e ? e.message : 'request failed') + ' (HTTP ' + res.status + ')');
        if (state) { draw(state); }  // put dragged markers back
      }
      return res;
    }).catch(function (err) {
      message('the server did not answer (' + err + ')');
      if (state) { draw(state); }
    }).finally(function () { setPending(-1); });
  }

  var map = L.map('map', {zoomSnap: 0.25});
  window.TB_MAP = map;
  var control = L.control.layers(null, null, {collapsed: true}).addTo(map);
  var bounds = null;
  var overlayLayers = [];
  DATA.overlays.forEach(function (o) {
    var b = L.latLngBounds([o.bounds[0], o.bounds[1]], [o.bounds[2], o.bounds[3]]);
    var layer = L.imageOverlay(o.url, b, {opacity: o.opacity, className: 'tb-overlay'});
    control.addOverlay(layer, o.name);
    if (o.visible) { layer.addTo(map); }
    overlayLayers.push(layer);
    bounds = bounds ? bounds.extend(b) : b;
  });
  if (bounds) { map.fitBounds(bounds, {padding: [10, 10]}); } else { map.setView([0, 0], 2); }
  // Legends (HTML made and escaped by the package) of the layers shown.
  var legendItems = [];
  DATA.overlays.forEach(function (o, i) {
    if (!o.legend) { return; }
    var d = document.createElement('div');
    d.className = 'tb-legend-item'; d.innerHTML = o.legend;
    $('tb-legend').appendChild(d);
    legendItems.push({el: d, index: i});
  });
  function syncLegend() {
    legendItems.forEach(function (it) {
      var layer = overlayLayers[it.index];
      it.el.style.display = layer && map.hasLayer(layer) ? '' : 'none';
    });
  }
  map.on('overlayadd overlayremove', syncLegend);
  L.control.scale({imperial: false}).addTo(map);
  if (DATA.attribution) { map.attributionControl.addAttribution(DATA.attribution); }

  var obsLayer = L.layerGroup().addTo(map);
  var routeLayer = L.layerGroup().addTo(map);
  var wpLayer = L.layerGroup().addTo(map);
  control.addOverlay(obsLayer, 'observations');
  control.addOverlay(routeLayer, 'route');
  var OBS_STYLE = {
    impassable: {color: '#b00020', fillColor: '#e53935', fillOpacity: 0.35, weight: 2},
    scale: {color: '#b35c00', fillColor: '#fb8c00', fillOpacity: 0.3, weight: 2},
    clear: {color: '#1b5e20', fillColor: '#43a047', fillOpacity: 0.3, weight: 2}
  };
  function obsLabel(p) {
    return p.action === 'scale' ? 'cost × ' + p.factor :
      (p.action === 'clear' ? 'cleared' : 'impassable');
  }

  function drawRoute(s) {
    routeLayer.clearLayers();
    if (!s.route) { return; }
    var colours = ['#e8710a', '#1f4fd1'];
    s.route.features.forEach(function (f) {
      if (!f.properties || f.properties.kind !== 'leg') { return; }
      var ll = f.geometry.coordinates.map(function (c) { return [c[1], c[0]]; });
      L.polyline(ll, {color: '#ffffff', weight: 7, opacity: 0.9, interactive: false,
                      className: 'tb-route-casing'}).addTo(routeLayer);
      L.polyline(ll, {color: colours[f.properties.index % 2], weight: 4, className: 'tb-leg'})
        .bindTooltip('leg ' + f.properties.index + ': ' + fmtLen(f.properties.length_m) +
                     ', cost ' + fmtCost(f.properties.cost), {sticky: true})
        .addTo(routeLayer);
    });
  }

  function drawWaypoints(s) {
    wpLayer.clearLayers();
    s.waypoints.forEach(function (w, i) {
      var m = L.marker([w[1], w[0]], {
        draggable: true, title: 'waypoint ' + (i + 1), keyboard: false,
        icon: L.divIcon({className: 'tb-wp', iconSize: [22, 22], html: String(i + 1)})
      });
      m.on('dragend', function () {
        var p = m.getLatLng();
        api('PUT', '/api/waypoints/' + i, {lon: p.lng, lat: p.lat});
      });
      m.on('contextmenu', function (e) {
        L.DomEvent.preventDefault(e.originalEvent);
        api('DELETE', '/api/waypoints/' + i);
      });
      m.on('click', function (e) { L.DomEvent.stopPropagation(e); });
      m.addTo(wpLayer);
    });
  }

  function drawLegs(s) {
    var body = document.querySelector('#tb-legs tbody');
    body.innerHTML = '';
    s.legs.forEach(function (leg) {
      var tr = document.createElement('tr');
      tr.className = 'tb-leg-row';
      [String(leg.index), fmtLen(leg.length_m), fmtCost(leg.cost), fmtTime(leg.time_s)]
        .forEach(function (t) {
          var td = document.createElement('td'); td.textContent = t; tr.appendChild(td);
        });
      body.appendChild(tr);
    });
    var total = $('tb-total');
    if (s.total) {
      total.textContent = fmtLen(s.total.length_m) + ', cost ' + fmtCost(s.total.cost) + ', ' +
        fmtTime(s.total.time_s) + ' at ' + DATA.speed + ' m/s on the cheapest ground';
    } else if (s.route_error) {
      total.textContent = 'no route: ' + s.route_error;
    } else {
      total.textContent = s.waypoints.length < 2 ? 'add two or more waypoints' : 'no route';
    }
    total.className = s.route_error ? 'error' : '';
  }

  function drawObservations(s) {
    obsLayer.clearLayers();
    var list = $('tb-observations');
    list.innerHTML = '';
    s.observations.features.forEach(function (f) {
      var p = f.properties;
      // The note is the user's text: an element with textContent, never a string, which
      // Leaflet would insert as HTML (a note of <img onerror=...> ran as a script).
      var tip = document.createElement('span');
      tip.textContent = obsLabel(p) + (p.note ? ': ' + p.note : '');
      L.geoJSON(f, {style: function () { return OBS_STYLE[p.action]; },
                    className: 'tb-observation'})
        .bindTooltip(tip).addTo(obsLayer);
      var li = document.createElement('li');
      li.className = 'tb-obs-item';
      li.dataset.id = p.id;
      var span = document.createElement('span');
      span.textContent = obsLabel(p) + ' ' + (p.created || '').replace('T', ' ').replace('Z', '');
      var del = document.createElement('button');
      del.type = 'button'; del.textContent = '✕'; del.title = 'delete this observation';
      del.className = 'tb-obs-delete';
      del.addEventListener('click', function () { api('DELETE', '/api/observations/' + p.id); });
      li.appendChild(span); li.appendChild(del);
      list.appendChild(li);
    });
  }

  function draw(s) {
    state = s;
    window.TB_STATE = s;
    drawRoute(s); drawWaypoints(s); drawLegs(s); drawObservations(s);
    var undo = $('tb-undo');
    undo.disabled = !s.undo;
    undo.title = s.undo ? 'undo: ' + s.undo : 'nothing to undo';
  }

  // ---- drawing an area
  function startDrawing() {
    if (drawing) { return; }
    drawing = {points: [], line: L.polyline([], {color: '#b00020', dashArray: '4 4'}),
               marks: L.layerGroup()};
    drawing.line.addTo(map); drawing.marks.addTo(map);
    map.doubleClickZoom.disable();
    $('tb-draw').disabled = true; $('tb-cancel').disabled = false;
    L.DomUtil.addClass(map.getContainer(), 'tb-drawing');
    message('click the corners of the area, then Finish area', 'info');
  }
  function stopDrawing() {
    if (!drawing) { return; }
    map.removeLayer(drawing.line); map.removeLayer(drawing.marks);
    drawing = null;
    map.doubleClickZoom.enable();
    $('tb-draw').disabled = false; $('tb-finish').disabled = true; $('tb-cancel').disabled = true;
    L.DomUtil.removeClass(map.getContainer(), 'tb-drawing');
  }
  function finishDrawing() {
    if (!drawing || drawing.points.length < 3) {
      message('an area needs at least three corners'); return;
    }
    var ring = drawing.points.map(function (p) { return [p.lng, p.lat]; });
    ring.push(ring[0]);
    var action = $('tb-action').value;
    var body = {geometry: {type: 'Polygon', coordinates: [ring]}, action: action};
    if (action === 'scale') { body.factor = parseFloat($('tb-factor').value); }
    stopDrawing();
    api('POST', '/api/observations', body);
  }

  map.on('click', function (e) {
    if (drawing) {
      drawing.points.push(e.latlng);
      drawing.line.setLatLngs(drawing.points.concat([drawing.points[0]]));
      L.circleMarker(e.latlng, {radius: 4, color: '#b00020'}).addTo(drawing.marks);
      $('tb-finish').disabled = drawing.points.length < 3;
      return;
    }
    api('POST', '/api/waypoints', {lon: e.latlng.lng, lat: e.latlng.lat});
  });

  $('tb-draw').addEventListener('click', startDrawing);
  $('tb-finish').addEventListener('click', finishDrawing);
  $('tb-cancel').addEventListener('click', function () { stopDrawing(); message(''); });
  $('tb-undo').addEventListener('click', function () { api('POST', '/api/undo'); });
  $('tb-clear').addEventListener('click', function () {
    api('PUT', '/api/waypoints', {waypoints: []});
  });
  function syncFactor() {
    $('tb-factor-label').style.display = $('tb-action').value === 'scale' ? '' : 'none';
  }
  $('tb-action').addEventListener('change', syncFactor);
  syncFactor();
  document.querySelectorAll('#tb-downloads a').forEach(function (a) {
    a.href = withToken('/api/export/' + a.dataset.export);
    a.setAttribute('download', a.dataset.export);
  });
  // Keep map clicks from falling through the panel.
  L.DomEvent.disableClickPropagation($('tb-panel'));

  syncLegend();
  api('GET', '/api/state');
})();
