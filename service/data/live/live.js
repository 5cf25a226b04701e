// Lodestar live view: the fleet from /live/ws drawn on a canvas over a map from the store.
// Plain JavaScript, no dependencies. World frame: x right, y up, metres (DESIGN 2).
// What each drawn thing means: docs/live-view.md. Messages: service/routers/live.py.
"use strict";

(() => {
  const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                   "#bcbd22", "#7f7f7f"];
  const STATE_RING = {navigating: "#1a5fb4", reached: "#26a269", waiting: "#c77c00", stuck: "#c01c28",
                      failed: "#c01c28", stale: "#999999", idle: "#999999", planning: "#613583"};
  const TRAIL_STEP = 0.1, TRAIL_POINTS = 300;   // as service/live_view/state.py
  const params = new URLSearchParams(location.search || location.hash.replace(/^#/, "?"));
  const token = params.get("token");
  const auth = token ? {Authorization: "Bearer " + token} : {};

  const canvas = document.getElementById("canvas");
  const ctx = canvas.getContext("2d");
  const picker = document.getElementById("map-picker");
  const tbody = document.querySelector("#robots tbody");
  const conn = document.getElementById("conn");
  const hud = document.getElementById("hud");
  const show = {ranges: document.getElementById("show-ranges"), paths: document.getElementById("show-paths"),
                trails: document.getElementById("show-trails")};

  // ------------------------------------------------------------------ state
  const S = {
    hello: null, frame: null, statics: {}, trails: {}, maps: {}, mapId: null, picked: false,
    image: null, imageFor: null, view: null, frames: 0, times: [], dirty: true, colours: {},
  };
  // What the browser test (tests/integration/test_liveview_browser.py) and a curious user can read.
  window.lodestarLive = {
    get frames() { return S.frames; },
    get rate() { return rate(); },
    get mapId() { return S.mapId; },
    robots() {
      const f = S.frame, out = {};
      if (!f) return out;
      const r = f.robots;
      r.id.forEach((id, k) => { out[id] = {x: r.x[k], y: r.y[k], state: r.st[k], map: r.map[k]}; });
      return out;
    },
    toScreen(x, y) { const p = w2s(x, y); return {x: p[0], y: p[1]}; },   // canvas pixels
    toPage(x, y) {   // page pixels
      const p = w2s(x, y), b = canvas.getBoundingClientRect();
      return {x: p[0] + b.left, y: p[1] + b.top};
    },
  };

  function rate() {   // frames received per second over the last 2 s
    const now = performance.now();
    while (S.times.length && now - S.times[0] > 2000) S.times.shift();
    if (S.times.length < 2) return 0;
    return (S.times.length - 1) / ((S.times[S.times.length - 1] - S.times[0]) / 1000);
  }

  function colour(id) {
    if (!(id in S.colours)) {
      let h = 0;
      for (const c of id) h = (h * 31 + c.charCodeAt(0)) >>> 0;
      S.colours[id] = PALETTE[h % PALETTE.length];
    }
    return S.colours[id];
  }

  // ------------------------------------------------------------------ maps from the store
  async function loadMaps() {
    try {
      const r = await fetch("/maps", {headers: auth});
      if (!r.ok) throw new Error(`GET /maps: ${r.status}`);
      for (const m of (await r.json()).maps) S.maps[m.map_id] = m;
    } catch (e) {
      console.warn("live view: cannot list maps", e);
    }
    refreshPicker();
  }

  function robotMaps() {   // map id -> robots on it (from their paths)
    const count = {};
    const f = S.frame;
    if (f) f.robots.map.forEach((m) => { if (m) count[m] = (count[m] || 0) + 1; });
    return count;
  }

  function refreshPicker() {
    const count = robotMaps();
    const ids = new Set([...Object.keys(S.maps), ...Object.keys(count)]);
    if (!S.picked) {   // the map most robots drive on, else the newest stored one
      let best = S.mapId, n = -1;
      for (const id of ids) {
        const c = count[id] || 0;
        if (c > n || (c === n && S.maps[id] && (!S.maps[best] || S.maps[id].created_at > S.maps[best].created_at))) {
          best = id; n = c;
        }
      }
      if (best && best !== S.mapId) selectMap(best);
    }
    const want = [...ids].sort().map((id) => {
      const m = S.maps[id], c = count[id] || 0;
      const name = m ? (m.name || id) + ` (${(m.width * m.resolution).toFixed(0)} x ${(m.height * m.resolution).toFixed(0)} m)`
                     : id + " (not in the store)";
      return [id, `${name}${c ? ` - ${c} robots` : ""}`];
    });
    const have = [...picker.options].map((o) => [o.value, o.textContent]);
    if (JSON.stringify(want) !== JSON.stringify(have)) {
      picker.replaceChildren(...want.map(([id, text]) => { const o = new Option(text, id); return o; }));
    }
    if (S.mapId) picker.value = S.mapId;
  }

  async function selectMap(id) {
    S.mapId = id;
    S.image = null;
    S.dirty = true;
    const m = S.maps[id];
    if (!m) { fit(); return; }
    try {
      const r = await fetch(`/maps/${encodeURIComponent(id)}/render.png?max_side=2048`, {headers: auth});
      if (!r.ok) throw new Error(`render.png: ${r.status}`);
      const img = await createImageBitmap(await r.blob());
      if (S.mapId === id) { S.image = img; S.imageFor = id; }
    } catch (e) {
      console.warn("live view: cannot load the map picture", e);
    }
    if (!S.view || S.viewFor !== id) { S.viewFor = id; fit(); }
    S.dirty = true;
  }

  picker.addEventListener("change", () => { S.picked = true; S.viewFor = null; selectMap(picker.value); });

  // ------------------------------------------------------------------ view transform, pan, zoom
  function extent() {   // [x0, y0, x1, y1] of the map, else of what is drawn
    const m = S.maps[S.mapId];
    if (m) return [m.origin[0], m.origin[1], m.origin[0] + m.width * m.resolution, m.origin[1] + m.height * m.resolution];
    const xs = [], ys = [];
    const f = S.frame;
    if (f) f.robots.x.forEach((x, k) => { if (x !== null) { xs.push(x); ys.push(f.robots.y[k]); } });
    for (const st of Object.values(S.statics)) for (const p of st.path || []) { xs.push(p[0]); ys.push(p[1]); }
    if (!xs.length) return [0, 0, 10, 10];
    return [Math.min(...xs) - 1, Math.min(...ys) - 1, Math.max(...xs) + 1, Math.max(...ys) + 1];
  }

  function fit() {
    const [x0, y0, x1, y1] = extent();
    const w = canvas.clientWidth || 800, h = canvas.clientHeight || 600;
    const s = 0.95 * Math.min(w / Math.max(x1 - x0, 1e-3), h / Math.max(y1 - y0, 1e-3));
    S.view = {cx: (x0 + x1) / 2, cy: (y0 + y1) / 2, s};
    S.dirty = true;
  }

  function w2s(x, y) {
    const v = S.view, w = canvas.clientWidth, h = canvas.clientHeight;
    return [w / 2 + (x - v.cx) * v.s, h / 2 - (y - v.cy) * v.s];
  }

  function s2w(px, py) {
    const v = S.view, w = canvas.clientWidth, h = canvas.clientHeight;
    return [v.cx + (px - w / 2) / v.s, v.cy - (py - h / 2) / v.s];
  }

  let drag = null;
  canvas.addEventListener("pointerdown", (e) => {
    drag = {x: e.clientX, y: e.clientY, cx: S.view.cx, cy: S.view.cy};
    canvas.setPointerCapture(e.pointerId);
    canvas.classList.add("drag");
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    S.view.cx = drag.cx - (e.clientX - drag.x) / S.view.s;
    S.view.cy = drag.cy + (e.clientY - drag.y) / S.view.s;
    S.dirty = true;
  });
  const endDrag = () => { drag = null; canvas.classList.remove("drag"); };
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("wheel", (e) => {   // zoom about the cursor
    e.preventDefault();
    const rect = canvas.getBoundingClientRect();
    const px = e.clientX - rect.left, py = e.clientY - rect.top;
    const [wx, wy] = s2w(px, py);
    const k = Math.exp(-e.deltaY * 0.0015);
    S.view.s = Math.min(Math.max(S.view.s * k, 0.5), 2000);
    const [nx, ny] = s2w(px, py);
    S.view.cx += wx - nx;
    S.view.cy += wy - ny;
    S.dirty = true;
  }, {passive: false});
  canvas.addEventListener("dblclick", fit);
  document.getElementById("fit").addEventListener("click", fit);
  for (const box of Object.values(show)) box.addEventListener("change", () => { S.dirty = true; });

  // ------------------------------------------------------------------ the socket
  function connect() {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const url = `${proto}://${location.host}/live/ws` + (token ? `?token=${encodeURIComponent(token)}` : "");
    const ws = new WebSocket(url);
    ws.onopen = () => { conn.textContent = "live"; conn.className = "conn ok"; };
    ws.onclose = (e) => {
      conn.textContent = e.code === 1008 ? "refused: " + (e.reason || "token") : "reconnecting";
      conn.className = "conn bad";
      if (e.code !== 1008) setTimeout(connect, 1000);
    };
    ws.onmessage = (e) => onMessage(JSON.parse(e.data));
  }

  function onMessage(m) {
    if (m.type === "frame") {
      S.frame = m;
      S.frames += 1;
      S.times.push(performance.now());
      extendTrails(m.robots);
      S.dirty = true;
    } else if (m.type === "statics") {
      for (const [id, st] of Object.entries(m.robots)) S.statics[id] = st;
      for (const id of m.gone) { delete S.statics[id]; delete S.trails[id]; }
      S.dirty = true;
    } else if (m.type === "trails") {
      S.trails = m.trails;
    } else if (m.type === "hello") {
      S.hello = m;
      legend();
    } else if (m.type === "status") {
      conn.textContent = m.connected ? "live (no data)" : "no Zenoh: " + (m.error || "");
      conn.className = m.connected ? "conn" : "conn bad";
    }
  }

  function extendTrails(r) {
    r.id.forEach((id, k) => {
      const x = r.x[k], y = r.y[k];
      if (x === null) return;
      const t = S.trails[id] || (S.trails[id] = []);
      const last = t[t.length - 1];
      if (!last || Math.hypot(x - last[0], y - last[1]) >= TRAIL_STEP) {
        t.push([x, y]);
        if (t.length > TRAIL_POINTS) t.shift();
      }
    });
  }

  // ------------------------------------------------------------------ drawing
  function resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr);
      canvas.height = Math.round(h * dpr);
      S.dirty = true;
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  }

  function polyline(points, close) {
    ctx.beginPath();
    points.forEach((p, k) => { const [x, y] = w2s(p[0], p[1]); if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    if (close) ctx.closePath();
  }

  function onMap(mapId) { return !mapId || !S.mapId || mapId === S.mapId; }

  function draw() {
    resize();
    const w = canvas.clientWidth, h = canvas.clientHeight;
    ctx.clearRect(0, 0, w, h);
    if (!S.view) fit();
    const m = S.maps[S.mapId];
    if (m && S.image && S.imageFor === S.mapId) {   // the stored map, stretched over its world extent
      const [x0, y1] = w2s(m.origin[0], m.origin[1] + m.height * m.resolution);
      const [x1, y0] = w2s(m.origin[0] + m.width * m.resolution, m.origin[1]);
      ctx.imageSmoothingEnabled = S.view.s * m.resolution < 2;
      ctx.drawImage(S.image, x0, y1, x1 - x0, y0 - y1);
    }
    const f = S.frame;
    if (f) {
      if (show.ranges.checked) drawRanges(f.tracks);
      const r = f.robots;
      r.id.forEach((id, k) => { if (onMap(r.map[k])) drawRobotLines(id, r, k); });
      drawTracks(f.tracks);
      r.id.forEach((id, k) => { if (onMap(r.map[k])) drawRobot(id, r, k); });
    }
    drawScale(w, h);
    S.dirty = false;
  }

  function drawRanges(tracks) {
    ctx.setLineDash([4, 3]);
    for (const t of tracks) {
      const o = t[6], pts = [];
      for (let i = 0; i < o.length; i += 2) pts.push([o[i], o[i + 1]]);
      polyline(pts, true);
      ctx.fillStyle = "rgba(214, 39, 40, 0.07)";
      ctx.fill();
      ctx.strokeStyle = "rgba(214, 39, 40, 0.55)";
      ctx.lineWidth = 1;
      ctx.stroke();
    }
    ctx.setLineDash([]);
  }

  function drawTracks(tracks) {
    for (const [, x, y, vx, vy, rad] of tracks) {
      const [px, py] = w2s(x, y);
      ctx.beginPath();
      ctx.arc(px, py, Math.max(rad * S.view.s, 3), 0, 2 * Math.PI);
      ctx.fillStyle = "#6b6b73";
      ctx.fill();
      arrow(x, y, x + vx, y + vy, "#c01c28");   // where it will be in 1 s
    }
  }

  function arrow(x0, y0, x1, y1, colour) {
    const [a, b] = w2s(x0, y0), [c, d] = w2s(x1, y1);
    const len = Math.hypot(c - a, d - b);
    if (len < 2) return;
    const ux = (c - a) / len, uy = (d - b) / len, hl = Math.min(8, len / 2);
    ctx.strokeStyle = colour;
    ctx.fillStyle = colour;
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(a, b); ctx.lineTo(c, d); ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(c, d);
    ctx.lineTo(c - hl * ux + 0.5 * hl * uy, d - hl * uy - 0.5 * hl * ux);
    ctx.lineTo(c - hl * ux - 0.5 * hl * uy, d - hl * uy + 0.5 * hl * ux);
    ctx.closePath();
    ctx.fill();
  }

  function drawRobotLines(id, r, k) {
    const col = colour(id), st = S.statics[id];
    if (show.trails.checked && S.trails[id] && S.trails[id].length > 1) {
      polyline(S.trails[id]);
      ctx.strokeStyle = col; ctx.globalAlpha = 0.45; ctx.lineWidth = 2; ctx.stroke(); ctx.globalAlpha = 1;
    }
    if (!show.paths.checked || !st) return;
    if (st.path && st.path.length > 1) {   // the pruned global path, its waypoints dotted
      polyline(st.path);
      ctx.strokeStyle = col; ctx.lineWidth = 1.2; ctx.stroke();
      ctx.fillStyle = col;
      for (const p of st.path) { const [x, y] = w2s(p[0], p[1]); ctx.fillRect(x - 2, y - 2, 4, 4); }
    }
    if (st.plan && st.plan.length > 1) {   // the timed plan, dashed
      ctx.setLineDash([2, 4]);
      polyline(st.plan);
      ctx.strokeStyle = col; ctx.lineWidth = 2; ctx.stroke();
      ctx.setLineDash([]);
    }
    if (r.px[k] !== null) {   // where the timed plan has it due now
      const [x, y] = w2s(r.px[k], r.py[k]);
      ctx.beginPath(); ctx.arc(x, y, Math.max(r.r[k] * S.view.s, 3), 0, 2 * Math.PI);
      ctx.setLineDash([3, 3]); ctx.strokeStyle = col; ctx.lineWidth = 1; ctx.stroke(); ctx.setLineDash([]);
    }
    if (r.ax[k] !== null && r.x[k] !== null && r.st[k] !== "reached") {   // the active anchor
      const [x0, y0] = w2s(r.x[k], r.y[k]), [x1, y1] = w2s(r.ax[k], r.ay[k]);
      ctx.setLineDash([1, 3]);
      ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1);
      ctx.strokeStyle = col; ctx.lineWidth = 1; ctx.stroke(); ctx.setLineDash([]);
      ctx.beginPath();
      ctx.moveTo(x1, y1 - 6); ctx.lineTo(x1 + 6, y1); ctx.lineTo(x1, y1 + 6); ctx.lineTo(x1 - 6, y1); ctx.closePath();
      ctx.strokeStyle = col; ctx.lineWidth = 2; ctx.stroke();
    }
  }

  function drawRobot(id, r, k) {
    if (r.x[k] === null) return;
    const col = colour(id);
    const [x, y] = w2s(r.x[k], r.y[k]);
    const rad = Math.max(r.r[k] * S.view.s, 3);
    ctx.beginPath(); ctx.arc(x, y, rad, 0, 2 * Math.PI);   // the footprint
    ctx.fillStyle = col; ctx.globalAlpha = 0.55; ctx.fill(); ctx.globalAlpha = 1;
    ctx.strokeStyle = STATE_RING[r.st[k]] || "#333"; ctx.lineWidth = 2; ctx.stroke();
    const yaw = r.yaw[k];   // the heading: centre to rim
    ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(x + rad * Math.cos(yaw), y - rad * Math.sin(yaw));
    ctx.strokeStyle = "#111"; ctx.lineWidth = 2; ctx.stroke();
    if (S.view.s > 12) {
      ctx.fillStyle = "#111"; ctx.font = "11px system-ui, sans-serif";
      ctx.fillText(id, x + rad + 2, y - rad - 1);
    }
  }

  function drawScale(w, h) {
    const target = 100 / S.view.s;   // metres in about 100 px
    const step = [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500].find((v) => v >= target) || 1000;
    const len = step * S.view.s, x = w - len - 16, y = 26;   // top right: the legend is bottom left
    ctx.fillStyle = "rgba(255,255,255,0.85)"; ctx.fillRect(x - 6, y - 16, len + 12, 22);
    ctx.strokeStyle = "#222"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(x, y - 4); ctx.lineTo(x, y); ctx.lineTo(x + len, y); ctx.lineTo(x + len, y - 4); ctx.stroke();
    ctx.fillStyle = "#222"; ctx.font = "11px system-ui, sans-serif"; ctx.fillText(`${step} m`, x + len / 2 - 10, y - 5);
  }

  function legend() {
    const h = S.hello || {};
    const range = h.elliptic ? `elliptic range (eq. 5-7, k1 ${h.k1} s, b ${h.b} m)` : `range b = ${h.b} m`;
    document.getElementById("legend").innerHTML =
      `<span><i style="background:#1f77b4"></i>pruned path</span><span>&#9671; active anchor</span>` +
      `<span><i style="background:#1f77b4;opacity:.45"></i>trail</span>` +
      `<span><i style="background:#c01c28"></i>obstacle velocity (1 s)</span>` +
      `<span><i style="border-top:1px dashed #d62728;height:0"></i>${range}</span>` +
      `<span>ring: state</span><span>mode ${h.mode || "?"}</span>`;
  }

  // ------------------------------------------------------------------ the table
  function fmt(v, d) { return v === null || v === undefined ? "-" : v.toFixed(d); }

  function table() {
    const f = S.frame;
    if (!f) return;
    const r = f.robots, rows = new Map([...tbody.rows].map((tr) => [tr.dataset.id, tr]));
    r.id.forEach((id, k) => {
      let tr = rows.get(id);
      if (!tr) {
        tr = tbody.insertRow();
        tr.dataset.id = id;
        for (let i = 0; i < 6; i++) tr.insertCell();
        tr.cells[0].innerHTML = `<span class="sw" style="background:${colour(id)}"></span>`;
        tr.cells[0].append(document.createTextNode(id));
        for (const i of [2, 4]) tr.cells[i].className = "num";
        tr.addEventListener("click", () => {   // centre on it
          const fr = S.frame, j = fr.robots.id.indexOf(id);
          if (j >= 0 && fr.robots.x[j] !== null) { S.view.cx = fr.robots.x[j]; S.view.cy = fr.robots.y[j]; S.dirty = true; }
        });
      }
      rows.delete(id);
      const st = r.st[k] || "-";
      const state = st === "waiting" && r.wf[k] ? `waiting for ${r.wf[k]}` : st;
      if (tr.dataset.state !== st) { tr.dataset.state = st; tr.cells[1].className = "st-" + st; }
      tr.cells[1].textContent = state;
      tr.cells[2].textContent = fmt(r.v[k], 2);
      tr.cells[3].textContent = r.w[k] || "-";
      tr.cells[4].textContent = fmt(r.d[k], 2);
      tr.cells[5].textContent = r.map[k] ? r.map[k].slice(0, 6) : "-";
      tr.cells[5].title = r.map[k] || "";
    });
    for (const tr of rows.values()) tr.remove();
  }

  // ------------------------------------------------------------------ the loop
  let lastTable = 0, lastPicker = 0, lastMaps = performance.now();
  function loop(now) {
    if (S.dirty) draw();
    if (now - lastTable > 200) { lastTable = now; table(); hud.textContent = `${rate().toFixed(1)} frames/s, ${S.frame ? S.frame.robots.id.length : 0} robots, ${S.frame ? S.frame.tracks.length : 0} obstacles`; }
    if (now - lastPicker > 1000) { lastPicker = now; refreshPicker(); }
    if (now - lastMaps > 10000) { lastMaps = now; loadMaps(); }
    requestAnimationFrame(loop);
  }

  window.addEventListener("resize", () => { S.dirty = true; });
  loadMaps().then(connect);
  requestAnimationFrame(loop);
})();
