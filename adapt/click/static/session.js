// headfit click: place the paper's six landmarks on each scan's reflectance image.
// Plain JS, no external assets. Image pixel coordinates: origin at the top-left corner of the
// image, pixel (i, j) covers [i, i+1) x [j, j+1), y down (the project's convention).
"use strict";

(function () {
  const params = new URLSearchParams(location.search);
  const TOKEN = params.get("token") || sessionStorage.getItem("headfit_token") || "";
  sessionStorage.setItem("headfit_token", TOKEN);
  if (params.get("token")) history.replaceState(null, "", location.pathname); // keep it out of the address bar

  const $ = (id) => document.getElementById(id);
  const view = $("view"), canvas = $("canvas"), ctx = canvas.getContext("2d");
  const loupe = $("loupe"), lctx = loupe.getContext("2d");
  const ref = $("ref"), rctx = ref.getContext("2d");

  const S = {
    names: [], desc: {}, conf: {}, scan: null, img: null, points: {}, status: {}, lift: {},
    cur: 0, undo: [], scale: 1, ox: 0, oy: 0, t0: performance.now(), saving: false,
    hover: null, drag: null, pan: null, space: false, reference: null, refimg: null, actions: 0,
  };

  async function api(path, body) {
    const opt = { headers: { "X-Headfit-Token": TOKEN } };
    if (body !== undefined) {
      opt.method = "POST";
      opt.headers["Content-Type"] = "application/json";
      opt.body = JSON.stringify(body);
    }
    const r = await fetch(path, opt);
    const j = await r.json().catch(() => ({ error: r.statusText }));
    if (!r.ok) throw new Error(j.error || r.statusText);
    return j;
  }

  function message(text, ok) {
    const m = $("message");
    m.textContent = text || "";
    m.className = ok ? "ok" : "";
  }

  // ------------------------------------------------------------------ view transform
  function resize() {
    const r = view.getBoundingClientRect(), d = window.devicePixelRatio || 1;
    canvas.width = Math.round(r.width * d);
    canvas.height = Math.round(r.height * d);
    draw();
  }
  function fit() {
    if (!S.scan) return;
    const r = view.getBoundingClientRect();
    S.scale = Math.min(r.width / S.scan.width, r.height / S.scan.height) * 0.96;
    S.ox = (r.width - S.scan.width * S.scale) / 2;
    S.oy = (r.height - S.scan.height * S.scale) / 2;
    draw();
  }
  // client (CSS px relative to the page) <-> image pixel coordinates
  function toImage(cx, cy) {
    const r = view.getBoundingClientRect();
    return [(cx - r.left - S.ox) / S.scale, (cy - r.top - S.oy) / S.scale];
  }
  function toClient(x, y) {
    const r = view.getBoundingClientRect();
    return [r.left + S.ox + x * S.scale, r.top + S.oy + y * S.scale];
  }
  function zoomAt(cx, cy, factor) {
    const [x, y] = toImage(cx, cy);
    S.scale = Math.max(0.05, Math.min(64, S.scale * factor));
    const r = view.getBoundingClientRect();
    S.ox = cx - r.left - x * S.scale;
    S.oy = cy - r.top - y * S.scale;
    draw();
  }

  // ------------------------------------------------------------------ drawing
  const COLORS = { placed: "#4f4", suggested: "#fc3", hole: "#f44", snapped: "#f93", bad: "#f44" };

  function markerColor(n) {
    const l = S.lift[n];
    if (l && !l.ok) return COLORS.hole;
    if (l && l.warning) return COLORS.snapped;
    return COLORS[S.status[n]] || "#fff";
  }

  function draw() {
    const d = window.devicePixelRatio || 1;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#111";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!S.img) return;
    ctx.setTransform(d, 0, 0, d, 0, 0);
    ctx.imageSmoothingEnabled = S.scale < 3;
    ctx.drawImage(S.img, S.ox, S.oy, S.scan.width * S.scale, S.scan.height * S.scale);
    S.names.forEach((n, k) => {
      const p = S.points[n];
      if (!p) return;
      const x = S.ox + p[0] * S.scale, y = S.oy + p[1] * S.scale;
      const c = markerColor(n), cur = k === S.cur;
      ctx.strokeStyle = "rgba(0,0,0,0.8)";
      ctx.lineWidth = 3;
      ring(x, y, cur ? 9 : 7);
      ctx.strokeStyle = c;
      ctx.lineWidth = cur ? 2 : 1.5;
      if (S.status[n] === "suggested") ctx.setLineDash([3, 3]);
      ring(x, y, cur ? 9 : 7);
      ctx.setLineDash([]);
      ctx.beginPath(); // fine crosshair at the exact point
      ctx.moveTo(x - 4, y); ctx.lineTo(x + 4, y); ctx.moveTo(x, y - 4); ctx.lineTo(x, y + 4);
      ctx.lineWidth = 1;
      ctx.stroke();
      ctx.font = "bold 12px system-ui, sans-serif";
      ctx.fillStyle = "rgba(0,0,0,0.7)";
      ctx.fillText(String(k + 1), x + 10, y - 8);
      ctx.fillStyle = c;
      ctx.fillText(String(k + 1), x + 9, y - 9);
    });
    $("zoominfo").textContent = `zoom ${S.scale.toFixed(2)}×  ·  ${S.scan.width}×${S.scan.height} px`;
    drawLoupe();
  }
  function ring(x, y, r) {
    ctx.beginPath();
    ctx.arc(x, y, r, 0, 2 * Math.PI);
    ctx.stroke();
  }

  // 8x loupe around the cursor (or the current landmark when the keyboard moved it)
  function drawLoupe() {
    lctx.fillStyle = "#000";
    lctx.fillRect(0, 0, loupe.width, loupe.height);
    if (!S.img) return;
    const n = S.names[S.cur];
    const c = S.hover || S.points[n];
    if (!c) return;
    const z = 8, w = loupe.width / z, h = loupe.height / z;
    lctx.imageSmoothingEnabled = false;
    lctx.drawImage(S.img, c[0] - w / 2, c[1] - h / 2, w, h, 0, 0, loupe.width, loupe.height);
    const cx = loupe.width / 2, cy = loupe.height / 2;
    lctx.strokeStyle = "rgba(0,255,255,0.9)";
    lctx.lineWidth = 1;
    lctx.beginPath();
    lctx.moveTo(cx, 0); lctx.lineTo(cx, loupe.height); lctx.moveTo(0, cy); lctx.lineTo(loupe.width, cy);
    lctx.stroke();
    S.names.forEach((m) => {
      const p = S.points[m];
      if (!p) return;
      const x = cx + (p[0] - c[0]) * z, y = cy + (p[1] - c[1]) * z;
      lctx.strokeStyle = markerColor(m);
      lctx.beginPath();
      lctx.arc(x, y, 5, 0, 2 * Math.PI);
      lctx.stroke();
    });
    lctx.fillStyle = "#ccc";
    lctx.font = "11px system-ui, sans-serif";
    lctx.fillText(`${c[0].toFixed(2)}, ${c[1].toFixed(2)} px`, 6, loupe.height - 6);
  }

  // schematic face used when no prototype render is available
  const SCHEMATIC = {
    right_eye_outer: [0.30, 0.47], right_eye_inner: [0.43, 0.47], left_eye_inner: [0.57, 0.47],
    left_eye_outer: [0.70, 0.47], upper_lip_top: [0.5, 0.73], hairline: [0.5, 0.17],
  };
  function drawGuide() {
    const W = ref.width, H = ref.height;
    rctx.fillStyle = "#eee";
    rctx.fillRect(0, 0, W, H);
    let pos = {};
    if (S.refimg) {
      const r = S.reference, s = Math.min(W / r.width, H / r.height);
      const dx = (W - r.width * s) / 2, dy = (H - r.height * s) / 2;
      rctx.drawImage(S.refimg, dx, dy, r.width * s, r.height * s);
      for (const n in r.points) pos[n] = [dx + r.points[n][0] * s, dy + r.points[n][1] * s];
    } else {
      rctx.strokeStyle = "#777";
      rctx.lineWidth = 2;
      rctx.fillStyle = "#f3dccb";
      rctx.beginPath(); rctx.ellipse(W / 2, H * 0.5, W * 0.34, H * 0.42, 0, 0, 2 * Math.PI); rctx.fill(); rctx.stroke();
      rctx.fillStyle = "#6b4b3a"; // hair
      rctx.beginPath(); rctx.ellipse(W / 2, H * 0.12, W * 0.3, H * 0.07, 0, Math.PI, 2 * Math.PI); rctx.fill();
      rctx.strokeStyle = "#555";
      for (const cx of [0.365, 0.635]) { rctx.beginPath(); rctx.ellipse(W * cx, H * 0.47, W * 0.07, H * 0.025, 0, 0, 2 * Math.PI); rctx.stroke(); }
      rctx.beginPath(); rctx.moveTo(W * 0.5, H * 0.5); rctx.lineTo(W * 0.46, H * 0.63); rctx.lineTo(W * 0.54, H * 0.63); rctx.stroke();
      rctx.strokeStyle = "#b55";
      rctx.beginPath(); rctx.moveTo(W * 0.4, H * 0.75); rctx.quadraticCurveTo(W * 0.45, H * 0.72, W * 0.5, H * 0.735);
      rctx.quadraticCurveTo(W * 0.55, H * 0.72, W * 0.6, H * 0.75); rctx.stroke();
      for (const n in SCHEMATIC) pos[n] = [SCHEMATIC[n][0] * W, SCHEMATIC[n][1] * H];
    }
    S.names.forEach((n, k) => {
      const p = pos[n];
      if (!p) return;
      const cur = k === S.cur;
      rctx.beginPath();
      rctx.arc(p[0], p[1], cur ? 8 : 4, 0, 2 * Math.PI);
      rctx.fillStyle = cur ? "#e11" : (S.points[n] ? "#2a2" : "#888");
      rctx.fill();
      if (cur) { rctx.strokeStyle = "#fff"; rctx.lineWidth = 2; rctx.stroke(); }
    });
    const n = S.names[S.cur];
    $("curname").textContent = `${S.cur + 1}. ${n || ""}`;
    $("curdesc").textContent = S.desc[n] || "";
  }

  function renderList() {
    const ol = $("list");
    ol.innerHTML = "";
    S.names.forEach((n, k) => {
      const li = document.createElement("li");
      const l = S.lift[n];
      let st = S.status[n] || "missing", cls = S.points[n] ? S.status[n] : "";
      if (l && !l.ok) { st = "on a hole!"; cls = "hole"; }
      else if (l && l.warning) { st = "snapped"; cls = "snapped"; }
      else if (l && l.ok && S.status[n] === "placed") st = "3D ok";
      else if (S.status[n] === "suggested" && S.conf[n] !== undefined) {
        st = `suggested ${S.conf[n].toFixed(2)}`;
        if (S.conf[n] < 0.5) { st = `check! ${S.conf[n].toFixed(2)}`; cls = "snapped"; }
      }
      li.className = (k === S.cur ? "cur " : "") + (cls || "");
      li.title = l ? (l.error || l.warning || (l.point ? `3D ${l.point.join(", ")}` : "")) : "";
      li.innerHTML = `<span class="key">${k + 1}</span><span></span><span class="st"></span>`;
      li.children[1].textContent = n;
      li.children[2].textContent = st;
      li.addEventListener("click", () => { S.cur = k; refresh(); });
      ol.appendChild(li);
    });
  }

  function refresh() {
    draw();
    drawGuide();
    renderList();
  }

  // ------------------------------------------------------------------ editing
  function snapshot() {
    S.undo.push({ points: JSON.parse(JSON.stringify(S.points)), status: { ...S.status }, cur: S.cur });
    if (S.undo.length > 200) S.undo.shift();
  }
  function undo() {
    const u = S.undo.pop();
    if (!u) return message("nothing to undo");
    S.points = u.points; S.status = u.status; S.cur = u.cur;
    scheduleLift();
    refresh();
  }
  function nextMissing(from) {
    for (let k = 1; k <= S.names.length; k++) {
      const j = (from + k) % S.names.length;
      if (!S.points[S.names[j]] || S.status[S.names[j]] === "suggested") return j;
    }
    return from;
  }
  function setPoint(n, x, y) {
    x = Math.max(0, Math.min(S.scan.width, x));
    y = Math.max(0, Math.min(S.scan.height, y));
    S.points[n] = [x, y];
    S.status[n] = "placed";
  }

  let liftTimer = null;
  function scheduleLift() {
    clearTimeout(liftTimer);
    liftTimer = setTimeout(doLift, 120);
  }
  async function doLift() {
    if (!S.scan) return;
    const idx = S.scan.index;
    try {
      const r = await api(`/api/lift/${idx}`, { points: S.points });
      if (!S.scan || S.scan.index !== idx) return;
      S.lift = r.available ? r.points : {};
      if (!r.available) {
        if (!S.liftError) message(`3D check unavailable: ${r.error}`);
        S.liftError = r.error;
        return;
      }
      const bad = Object.entries(S.lift).filter(([, v]) => !v.ok || v.warning);
      if (bad.length) {
        message(bad.map(([k, v]) => `${k}: ${v.error || v.warning}`).join("\n"));
        S.liftMsg = true;
      } else if (S.liftMsg) { // the problem is gone: clear its message
        message("3D check: all on the surface", true);
        S.liftMsg = false;
      }
      refresh();
    } catch (e) { /* lifting is advisory; saving still works */ }
  }

  // ------------------------------------------------------------------ loading / saving
  async function loadScan(i) {
    const sc = await api(`/api/scan/${i}`);
    const img = new Image();
    await new Promise((ok, bad) => { img.onload = ok; img.onerror = bad; img.src = sc.image; });
    S.scan = sc; S.img = img; S.points = {}; S.status = {}; S.lift = {}; S.undo = []; S.cur = 0;
    S.liftError = null;
    const sug = sc.suggestions && sc.suggestions.points || {};
    S.conf = sc.suggestions && sc.suggestions.confidence || {};
    for (const n of S.names) {
      if (sc.saved[n]) { S.points[n] = sc.saved[n].slice(); S.status[n] = "placed"; }
      else if (sug[n]) { S.points[n] = sug[n].slice(); S.status[n] = "suggested"; }
    }
    S.cur = nextMissing(S.names.length - 1);
    if (S.names.every((n) => S.points[n])) S.cur = 0;
    $("progress").textContent = sc.position ? `scan ${sc.position} of ${sc.of}` : `scan ${sc.index + 1}`;
    $("scanname").textContent = sc.name;
    $("scanname").title = sc.folder;
    let msg = sc.warnings.join("\n");
    if (sc.suggestions && sc.suggestions.error) msg += `suggestions: ${sc.suggestions.error}`;
    else if (Object.keys(sug).length && !Object.keys(sc.saved).length) {
      const low = S.names.filter((n) => sug[n] && S.conf[n] < 0.5);
      msg += "suggestions placed: drag to correct, Enter to accept" + (low.length ? `\ncheck first: ${low.join(", ")} (low confidence)` : "");
    }
    message(msg);
    S.t0 = performance.now();
    fit();
    refresh();
    scheduleLift();
  }

  async function save(andNext) {
    if (!S.scan || S.saving) return;
    S.saving = true;
    try {
      const secs = (performance.now() - S.t0) / 1000;
      for (const n of S.names) if (S.points[n]) S.status[n] = "placed"; // saving accepts suggestions
      const r = await api(`/api/save/${S.scan.index}`, { points: S.points, seconds: secs });
      const missing = S.names.filter((n) => !S.points[n]);
      let msg = `saved ${r.saved}` + (missing.length ? `\nstill missing: ${missing.join(", ")}` : "");
      if (r.warnings.length) msg += "\n" + r.warnings.join("\n");
      message(msg, !r.warnings.length && !missing.length);
      refresh();
      if (andNext) {
        if (missing.length) { message(`place ${missing.join(", ")} first (saved so far)`); return; }
        if (r.next === null || r.next === undefined) await showSummary();
        else await loadScan(r.next);
      }
    } catch (e) {
      message(`save failed: ${e.message}`);
    } finally {
      S.saving = false;
    }
  }

  async function showSummary() {
    const s = await api("/api/summary");
    $("app").hidden = true;
    $("summary").hidden = false;
    const tb = document.querySelector("#sumtable tbody");
    tb.innerHTML = "";
    for (const r of s.scans) {
      const tr = document.createElement("tr");
      for (const v of [r.scan, r.done ? "yes" : "no", r.seconds === null ? "" : r.seconds.toFixed(1)]) {
        const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
      }
      tb.appendChild(tr);
    }
    $("sumline").textContent = `${s.done} of ${s.total} scans have the six landmarks; ` +
      (s.mean_seconds === null ? "none clicked in this session" : `mean ${s.mean_seconds.toFixed(1)} s per scan`);
    S.scan = null;
  }

  // ------------------------------------------------------------------ input
  function hit(cx, cy) {
    let best = null, bd = 10;
    S.names.forEach((n) => {
      const p = S.points[n];
      if (!p) return;
      const [x, y] = toClient(p[0], p[1]);
      const d = Math.hypot(x - cx, y - cy);
      if (d < bd) { bd = d; best = n; }
    });
    return best;
  }

  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    if (!S.scan) return;
    canvas.setPointerCapture(e.pointerId);
    if (e.button === 1 || e.button === 2 || S.space) {
      S.pan = { x: e.clientX, y: e.clientY, ox: S.ox, oy: S.oy };
      view.classList.add("panning");
      return;
    }
    if (e.button !== 0) return;
    S.actions++;
    snapshot();
    const onMarker = hit(e.clientX, e.clientY);
    const [x, y] = toImage(e.clientX, e.clientY);
    if (onMarker) {
      // drag an existing marker, keeping the offset between the grab point and the marker
      const p = S.points[onMarker];
      S.cur = S.names.indexOf(onMarker);
      S.drag = { name: onMarker, dx: p[0] - x, dy: p[1] - y, fresh: false };
    } else {
      const n = S.names[S.cur];
      const fresh = !S.points[n] || S.status[n] === "suggested";
      setPoint(n, x, y);
      S.drag = { name: n, dx: 0, dy: 0, fresh };
    }
    refresh();
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!S.scan) return;
    if (S.pan) {
      S.ox = S.pan.ox + e.clientX - S.pan.x;
      S.oy = S.pan.oy + e.clientY - S.pan.y;
      draw();
      return;
    }
    const [x, y] = toImage(e.clientX, e.clientY);
    S.hover = [x, y];
    if (S.drag) {
      setPoint(S.drag.name, x + S.drag.dx, y + S.drag.dy);
      S.hover = S.points[S.drag.name];
      draw();
    } else drawLoupe();
  });
  canvas.addEventListener("pointerup", (e) => {
    // apply the release position too: the browser may coalesce the last moves into it
    if (S.pan) {
      S.ox = S.pan.ox + e.clientX - S.pan.x;
      S.oy = S.pan.oy + e.clientY - S.pan.y;
      S.pan = null;
      view.classList.remove("panning");
      return draw();
    }
    if (S.drag) {
      const [x, y] = toImage(e.clientX, e.clientY);
      setPoint(S.drag.name, x + S.drag.dx, y + S.drag.dy);
      const fresh = S.drag.fresh;
      S.drag = null;
      if (fresh) S.cur = nextMissing(S.cur);
      scheduleLift();
      refresh();
    }
  });
  canvas.addEventListener("pointerleave", () => { S.hover = null; drawLoupe(); });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    zoomAt(e.clientX, e.clientY, Math.exp(-e.deltaY * 0.0015));
  }, { passive: false });

  document.addEventListener("keyup", (e) => { if (e.key === " ") S.space = false; });
  document.addEventListener("keydown", (e) => {
    if (!S.scan || e.target.tagName === "INPUT") return;
    const n = S.names[S.cur];
    if (e.key === " ") { S.space = true; e.preventDefault(); return; }
    if (e.key === "Tab") {
      e.preventDefault();
      S.cur = (S.cur + (e.shiftKey ? S.names.length - 1 : 1)) % S.names.length;
      S.hover = null;
      S.actions++;
      return refresh();
    }
    if (/^[1-9]$/.test(e.key) && +e.key <= S.names.length) {
      S.cur = +e.key - 1; S.hover = null; S.actions++;
      return refresh();
    }
    const arrows = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };
    if (arrows[e.key]) {
      e.preventDefault();
      if (!S.points[n]) return message(`place ${n} first, then nudge it`);
      snapshot();
      const step = e.shiftKey ? 1 : 0.25;
      const p = S.points[n];
      setPoint(n, p[0] + arrows[e.key][0] * step, p[1] + arrows[e.key][1] * step);
      S.hover = null;
      S.actions++;
      scheduleLift();
      return refresh();
    }
    const k = e.key.toLowerCase();
    if (k === "z" && !e.altKey) { e.preventDefault(); S.actions++; return undo(); }
    if (k === "s" && !e.altKey) { e.preventDefault(); S.actions++; return save(false); }
    if (e.key === "Enter") { e.preventDefault(); S.actions++; return save(true); }
    if (e.key === "0") { return fit(); }
    if (e.key === "+" || e.key === "=") { const r = view.getBoundingClientRect(); return zoomAt(r.left + r.width / 2, r.top + r.height / 2, 1.25); }
    if (e.key === "-") { const r = view.getBoundingClientRect(); return zoomAt(r.left + r.width / 2, r.top + r.height / 2, 0.8); }
  });
  $("undo").addEventListener("click", () => { S.actions++; undo(); });
  $("save").addEventListener("click", () => { S.actions++; save(false); });
  $("next").addEventListener("click", () => { S.actions++; save(true); });
  $("quit").addEventListener("click", async () => {
    await api("/api/quit", {});
    $("sumline").textContent += " — session ended; you can close this tab.";
  });
  window.addEventListener("resize", resize);
  setInterval(() => {
    if (S.scan) $("timer").textContent = `${((performance.now() - S.t0) / 1000).toFixed(1)} s`;
  }, 200);

  // ------------------------------------------------------------------ start
  // the prototype's guide picture is rendered by the server in the background: poll for it
  async function loadReference(attempt) {
    try {
      const r = await api("/api/reference");
      if (r.pending) {
        if (attempt < 60) setTimeout(() => loadReference(attempt + 1), 1000);
        return;
      }
      if (!r.image) return; // no prototype: keep the schematic
      const im = new Image();
      await new Promise((ok, bad) => { im.onload = ok; im.onerror = bad; im.src = "/api/reference.png"; });
      S.reference = r;
      S.refimg = im;
      drawGuide();
    } catch (e) { /* keep the schematic */ }
  }

  async function start() {
    try {
      const st = await api("/api/state");
      S.names = st.names; S.desc = st.descriptions;
      if (!st.auto && st.auto_hint) S.autoHint = st.auto_hint;
      loadReference(0);
      resize();
      if (st.next === null || st.next === undefined) return showSummary();
      await loadScan(st.next);
    } catch (e) {
      message(`cannot start: ${e.message}`);
    }
  }

  // hooks for the browser tests and for scripting (read-only views of the state)
  window.headfit = {
    toClient, toImage, fit,
    get points() { return JSON.parse(JSON.stringify(S.points)); },
    get status() { return { ...S.status }; },
    get lift() { return S.lift; },
    get current() { return S.names[S.cur]; },
    get scan() { return S.scan && { index: S.scan.index, name: S.scan.name, position: S.scan.position, of: S.scan.of }; },
    get scale() { return S.scale; },
    get actions() { return S.actions; },
    get ready() { return !!S.img; },
    get guide() { return S.refimg ? "prototype" : "schematic"; },
  };
  start();
})();
