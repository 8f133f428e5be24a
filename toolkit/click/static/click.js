/* topotraj click: the page. Leaflet (vendored) draws the drive, the LiDAR mosaic and the clicked route; the
   waypoints live in `wps` (Leaflet LatLngs in display coordinates, see toolkit/click/session.py) and every edit
   goes through commit() so it can be undone. Save posts them to the server, which writes the map. */
(function () {
  "use strict";
  const token = new URLSearchParams(location.search).get("token") || "";
  const api = (p) => p + "?token=" + encodeURIComponent(token);
  const $ = (id) => document.getElementById(id);
  let scene, map, routeLine, markerLayer;
  let wps = [], undoStack = [], redoStack = [], selected = -1, dirty = false, dragStart = null;

  const snapshot = () => wps.map((p) => [p.lat, p.lng]);
  const restore = (s) => { wps = s.map((p) => L.latLng(p[0], p[1])); };

  function commit(change) {
    undoStack.push(snapshot());
    redoStack = [];
    change();
    dirty = true;
    render();
  }
  function undo() { if (undoStack.length) { redoStack.push(snapshot()); restore(undoStack.pop()); selected = -1; dirty = true; render(); } }
  function redo() { if (redoStack.length) { undoStack.push(snapshot()); restore(redoStack.pop()); selected = -1; dirty = true; render(); } }
  function removeAt(i) { if (i >= 0 && i < wps.length) commit(() => { wps.splice(i, 1); selected = -1; }); }

  function lengthM() {
    let s = 0;
    for (let i = 1; i < wps.length; i++) {
      s += scene.mode === "tiles" ? map.distance(wps[i - 1], wps[i]) : Math.hypot(wps[i].lat - wps[i - 1].lat, wps[i].lng - wps[i - 1].lng);
    }
    return s;
  }
  function readout() {
    const l = lengthM();
    $("readout").textContent = wps.length + " points · " + (l >= 1000 ? (l / 1000).toFixed(3) + " km" : l.toFixed(1) + " m");
  }

  function icon(i) {
    return L.divIcon({ className: "wp" + (i === selected ? " sel" : ""), html: String(i + 1), iconSize: [18, 18], iconAnchor: [9, 9] });
  }
  function render() {
    markerLayer.clearLayers();
    wps.forEach((p, i) => {
      const m = L.marker(p, { draggable: true, icon: icon(i), keyboard: false, autoPan: true });
      m.on("dragstart", () => { dragStart = snapshot(); });
      m.on("drag", (e) => { wps[i] = e.target.getLatLng(); routeLine.setLatLngs(wps); readout(); });
      m.on("dragend", (e) => {
        undoStack.push(dragStart); redoStack = []; wps[i] = e.target.getLatLng(); dirty = true; selected = i; render();
      });
      m.on("click", (e) => { L.DomEvent.stopPropagation(e); selected = i === selected ? -1 : i; render(); });
      m.on("contextmenu", (e) => { L.DomEvent.stopPropagation(e); L.DomEvent.preventDefault(e.originalEvent); removeAt(i); });
      m.addTo(markerLayer);
      m.getElement().dataset.index = String(i);
    });
    routeLine.setLatLngs(wps);
    readout();
    $("undo").disabled = !undoStack.length;
    $("redo").disabled = !redoStack.length;
    $("delete").disabled = selected < 0;
  }

  // insert a waypoint between the two consecutive ones whose segment is nearest (in screen pixels) to latlng
  function insertAt(latlng) {
    const p = map.latLngToLayerPoint(latlng);
    let best = 0, bestD = Infinity;
    for (let i = 1; i < wps.length; i++) {
      const d = L.LineUtil.pointToSegmentDistance(p, map.latLngToLayerPoint(wps[i - 1]), map.latLngToLayerPoint(wps[i]));
      if (d < bestD) { bestD = d; best = i; }
    }
    commit(() => { wps.splice(best, 0, latlng); selected = best; });
  }

  function status(text, error) { const s = $("status"); s.textContent = text; s.className = error ? "error" : ""; }

  async function save() {
    status("saving…");
    try {
      const r = await fetch(api("/api/save"), {
        method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ waypoints: snapshot() }),
      });
      const j = await r.json();
      if (!r.ok) { status(j.error || "save failed", true); return; }
      dirty = false;
      status("Saved " + scene.output + ": " + j.points + " points over " + (j.length_m / 1000).toFixed(3) + " km" +
        (j.clicks_csv ? " (+ " + scene.clicks_csv + ")" : ""));
    } catch (e) { status("save failed: " + e, true); }
  }

  function init(s) {
    scene = s;
    const simple = s.mode === "simple";
    map = L.map("map", {
      crs: simple ? L.CRS.Simple : L.CRS.EPSG3857, minZoom: simple ? -6 : 2, maxZoom: simple ? 7 : 22,
      zoomSnap: 0.25, doubleClickZoom: false, boxZoom: false, preferCanvas: true, attributionControl: true,
    });
    map.attributionControl.setPrefix('<a href="https://leafletjs.com">Leaflet</a>');
    const overlays = {};
    if (s.tiles) L.tileLayer(s.tiles.url, { attribution: s.tiles.attribution, maxZoom: 22, maxNativeZoom: 19 }).addTo(map);
    if (s.mosaic) overlays["LiDAR mosaic"] = L.imageOverlay(api(s.mosaic.url), s.mosaic.bounds, { opacity: 0.95 }).addTo(map);
    const track = L.polyline(s.track, { color: "#1e90ff", weight: 3, opacity: 0.85, interactive: false }).addTo(map);
    overlays["drive"] = track;
    overlays["keyframes"] = L.layerGroup(
      s.keyframes.map((p) => L.circleMarker(p, { radius: 2, color: "#ffd000", weight: 1, fillOpacity: 0.9, interactive: false }))
    ).addTo(map);
    routeLine = L.polyline([], { color: "#ff3030", weight: 5, opacity: 0.9, renderer: L.svg({ padding: 0.5 }), bubblingMouseEvents: false }).addTo(map);
    routeLine.on("click", (e) => insertAt(e.latlng));
    markerLayer = L.layerGroup().addTo(map);
    overlays["route"] = markerLayer;
    L.control.layers(null, overlays, { collapsed: false }).addTo(map);
    L.control.scale({ imperial: false }).addTo(map);
    map.fitBounds(track.getBounds(), { padding: [30, 30] });
    map.on("click", (e) => commit(() => { wps.push(e.latlng); selected = -1; }));
    $("title").textContent = "topotraj click — " + s.name + " (" + s.crs + ")";
    restore(s.waypoints);
    render();
    // for scripted checks (the browser test) and the console: the map and the waypoints as [a, b] pairs
    window.topotrajClick = { map: map, waypoints: snapshot };
    document.body.dataset.ready = "1";
  }

  document.addEventListener("keydown", (e) => {
    const k = e.key.toLowerCase();
    if ((e.ctrlKey || e.metaKey) && k === "z" && !e.shiftKey) { e.preventDefault(); undo(); }
    else if ((e.ctrlKey || e.metaKey) && (k === "y" || (k === "z" && e.shiftKey))) { e.preventDefault(); redo(); }
    else if ((e.ctrlKey || e.metaKey) && k === "s") { e.preventDefault(); save(); }
    else if ((k === "delete" || k === "backspace") && selected >= 0) { e.preventDefault(); removeAt(selected); }
    else if (k === "escape") { selected = -1; render(); }
  });
  window.addEventListener("beforeunload", (e) => { if (dirty) { e.preventDefault(); e.returnValue = ""; } });
  $("undo").onclick = undo;
  $("redo").onclick = redo;
  $("delete").onclick = () => removeAt(selected);
  $("clear").onclick = () => { if (wps.length) commit(() => { wps = []; selected = -1; }); };
  $("save").onclick = save;
  fetch(api("/api/scene")).then((r) => {
    if (!r.ok) throw new Error("the server refused the page (" + r.status + "): open the URL topotraj click printed");
    return r.json();
  }).then(init).catch((e) => status(String(e.message || e), true));
})();
