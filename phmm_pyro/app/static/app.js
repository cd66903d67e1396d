// phmm-app's page: plain JavaScript and canvas, nothing loaded from elsewhere.
// Everything the page shows is also in window.phmmApp.state (numbers, for tests and users).
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const state = {
    info: null, mode: "generate", generated: null, queryId: 0, lastError: null,
    obstacles: [], samples: [], estimates: [], remainder: null, described: null,
    strokeId: 0, firstFlag: null, rtts: [], started: null,
    plane: 0, depths: [],  // the view (index into info.planes) and each view's drawing depth
  };
  const COLORS = ["#2563eb", "#16a34a", "#dc2626", "#9333ea", "#ea580c", "#0891b2",
                  "#ca8a04", "#db2777", "#4b5563", "#65a30d"];
  let view = { scale: 1, ox: 0, oy: 0, w: 1, h: 1 };

  // ---- the view: which two of the model's axes the scene shows (3-D: the third is the
  // depth, drawn as colour; a drawn stroke lies in the plane at the chosen depth) ----
  const axes = () => (state.info ? state.info.axes : ["x", "y"]);
  const plane = () => (state.info ? state.info.planes[state.plane] :
    { name: "x-y", axes: ["x", "y"], extent: [-1, -1, 1, 1], depth: null });
  const col = (name) => axes().indexOf(name);  // a sample's coordinate index
  function inPlane(rows) {  // samples [t, ...coords] -> the view's [us, vs]
    const [a, b] = plane().axes.map(col);
    return [rows.map((r) => r[1 + a]), rows.map((r) => r[1 + b])];
  }
  function depthValue() { return Number($("num-depth").value); }
  function pointAt(u, v) {  // the model's coordinates of a point of the drawing plane
    const p = plane(), c = axes().map(() => 0);
    c[col(p.axes[0])] = u; c[col(p.axes[1])] = v;
    if (p.depth) c[col(p.depth)] = depthValue();
    return c;
  }

  // ---- scene geometry: metres <-> canvas CSS pixels (equal aspect, v up) ----
  function layout() {
    const c = $("scene"), ext = plane().extent;
    const w = c.clientWidth || 600;
    const xr = ext[2] - ext[0], yr = ext[3] - ext[1];
    const h = Math.min(Math.max(w * yr / xr, 200), window.innerHeight * 0.72);
    c.style.height = h + "px";
    const dpr = window.devicePixelRatio || 1;
    resize(c, Math.round(w * dpr), Math.round(h * dpr));
    const scale = Math.min(w / xr, h / yr);
    view = { scale, w, h, dpr, ox: (w - scale * xr) / 2 - scale * ext[0],
             oy: (h - scale * yr) / 2 + scale * ext[3] };
    draw();
  }
  function resize(c, w, h) {  // a new backing store only when the size changes
    if (c.width !== w) c.width = w;
    if (c.height !== h) c.height = h;
  }
  const toScreen = (x, y) => [view.ox + view.scale * x, view.oy - view.scale * y];
  const toWorld = (px, py) => [(px - view.ox) / view.scale, (view.oy - py) / view.scale];
  function toClient(x, y) {
    const r = $("scene").getBoundingClientRect(), [px, py] = toScreen(x, y);
    return [r.left + px, r.top + py];
  }

  // ---- drawing ----
  function polyline(g, xs, ys, color, width, dash) {
    if (!xs || xs.length < 1) return;
    g.beginPath(); g.strokeStyle = color; g.lineWidth = width; g.setLineDash(dash || []);
    xs.forEach((x, i) => { const [px, py] = toScreen(x, ys[i]);
      i ? g.lineTo(px, py) : g.moveTo(px, py); });
    g.stroke(); g.setLineDash([]);
  }
  let frame = 0;
  function requestDraw() {  // many samples per frame while drawing: one redraw per frame
    if (!frame) frame = requestAnimationFrame(() => {
      frame = 0; draw(); });
  }
  function draw() {
    const c = $("scene"), g = c.getContext("2d");
    g.setTransform(view.dpr || 1, 0, 0, view.dpr || 1, 0, 0);
    g.clearRect(0, 0, view.w, view.h);
    drawGrid(g);
    g.fillStyle = "#9ca3af";
    const [pa, pb] = plane().axes, depth = plane().depth;
    if (pa === "x" && pb === "y") for (const b of state.obstacles) {  // rectangles in x-y
      const [x0, y1] = toScreen(b[0], b[1]), [x1, y0] = toScreen(b[2], b[3]);
      g.fillRect(x0, y0, x1 - x0, y1 - y0);
    }
    const res = state.generated;
    if (res && state.mode === "generate") {
      for (const d of res.demos) polyline(g, d[pa], d[pb], "rgba(37,99,235,0.18)", 1.5);
      const tr = res.trajectory;
      if (depth && tr[depth]) drawByDepth(g, tr[pa], tr[pb], tr[depth], depth);
      else polyline(g, tr[pa], tr[pb], "#2563eb", 2.5);
      if (animation.on) drawMarker(g);
    }
    if (state.mode === "draw") {
      const [us, vs] = inPlane(state.samples);
      polyline(g, us, vs, "#111827", 2.5);
      const r = state.remainder;
      if (r && r[pa]) polyline(g, r[pa], r[pb], "#16a34a", 2, [6, 4]);
    }
  }
  function drawGrid(g) {
    g.strokeStyle = "#f1f5f9"; g.lineWidth = 1;
    const [wx0, wy1] = toWorld(0, 0), [wx1, wy0] = toWorld(view.w, view.h);
    const step = Math.pow(10, Math.floor(Math.log10(Math.max(wx1 - wx0, 1e-9) / 4)));
    for (let x = Math.ceil(wx0 / step) * step; x <= wx1; x += step) {
      const [px] = toScreen(x, 0); g.beginPath(); g.moveTo(px, 0); g.lineTo(px, view.h); g.stroke(); }
    for (let y = Math.ceil(wy0 / step) * step; y <= wy1; y += step) {
      const [, py] = toScreen(0, y); g.beginPath(); g.moveTo(0, py); g.lineTo(view.w, py); g.stroke(); }
    g.fillStyle = "#9ca3af"; g.font = "11px system-ui";
    const [pa, pb] = plane().axes;
    g.fillText(`grid ${step} m; ${pa} to the right, ${pb} up`, 6, view.h - 6);
  }
  function drawByDepth(g, us, vs, ds, name) {  // 3-D: the depth as colour (blue low, red high)
    // over the view's depth range (the demonstrations'), so a colour means one depth in
    // every query and a path at constant depth has one colour
    const p = plane(), lo = Math.min(p.depth_min, ...ds), hi = Math.max(p.depth_max, ...ds);
    const span = hi - lo || 1;
    for (let i = 1; i < us.length; i++) {
      const u = (ds[i] - lo) / span;
      polyline(g, [us[i - 1], us[i]], [vs[i - 1], vs[i]],
               `rgb(${Math.round(255 * u)},60,${Math.round(255 * (1 - u))})`, 2.5);
    }
    g.fillStyle = "#6b7280"; g.font = "11px system-ui";
    g.fillText(`colour: ${name} from ${lo.toFixed(3)} m (blue) to ${hi.toFixed(3)} m (red)`, 6, 14);
  }
  function drawSpeed() {
    const c = $("speed"), g = c.getContext("2d"), w = c.clientWidth || 600, h = 140;
    const dpr = window.devicePixelRatio || 1;
    resize(c, Math.round(w * dpr), Math.round(h * dpr));
    g.setTransform(dpr, 0, 0, dpr, 0, 0); g.clearRect(0, 0, w, h);
    const res = state.generated, drawn = state.mode === "draw";
    g.fillStyle = "#6b7280"; g.font = "11px system-ui";
    let t, v;
    if (drawn) {
      const s = state.samples;
      t = s.slice(1).map((p) => p[0]);
      v = s.slice(1).map((p, i) => Math.hypot(...p.slice(1).map((c, j) => c - s[i][j + 1])) /
                                   (p[0] - s[i][0]));
    } else if (res) { t = res.trajectory.t; v = res.trajectory.speed || []; }
    if (!t || t.length < 2) { g.fillText("speed over time", 6, 14); return; }
    const tm = t[t.length - 1] || 1, vm = Math.max(...v, 1e-9);
    g.strokeStyle = "#2563eb"; g.lineWidth = 2; g.beginPath();
    t.forEach((tk, i) => { const px = 30 + (w - 40) * tk / tm, py = h - 20 - (h - 35) * v[i] / vm;
      i ? g.lineTo(px, py) : g.moveTo(px, py); });
    g.stroke();
    g.fillText(`${drawn ? "drawn" : "generated"} speed (peak ${vm.toFixed(3)} m/s) over ` +
               `${tm.toFixed(2)} s`, 30, 12);
  }

  // ---- real-time animation of a point along the generated path ----
  const animation = { on: false, start: 0 };
  function drawMarker(g) {
    const tr = state.generated.trajectory, t = tr.t, T = t[t.length - 1] || 1;
    const [us, vs] = plane().axes.map((a) => tr[a]);
    const now = ((performance.now() - animation.start) / 1000) % T;
    let k = 0; while (k < t.length - 2 && t[k + 1] < now) k++;
    const u = Math.min(Math.max((now - t[k]) / ((t[k + 1] - t[k]) || 1), 0), 1);
    const [px, py] = toScreen(us[k] + u * (us[k + 1] - us[k]), vs[k] + u * (vs[k + 1] - vs[k]));
    g.fillStyle = "#dc2626"; g.beginPath(); g.arc(px, py, 6, 0, 2 * Math.PI); g.fill();
  }
  function tick() { if (animation.on) { draw(); requestAnimationFrame(tick); } }

  // ---- readouts ----
  function bars(el, probs, best) {  // built once per set of names, then only updated
    const names = Object.keys(probs);
    if (el.dataset.names !== names.join("|")) {
      el.innerHTML = ""; el.dataset.names = names.join("|");
      names.forEach((name, i) => {
        const d = document.createElement("div"); d.className = "bar"; d.dataset.primitive = name;
        d.dataset.color = COLORS[i % COLORS.length];
        d.innerHTML = `<div>${escapeHtml(name)} <span class="muted"></span></div>` +
          `<div class="track"><div class="fill"></div></div>`;
        el.appendChild(d);
      });
    }
    for (const d of el.children) {
      const p = probs[d.dataset.primitive];
      d.dataset.p = String(p); d.classList.toggle("best", d.dataset.primitive === best);
      d.querySelector(".muted").textContent = p.toFixed(3);
      const fill = d.querySelector(".fill");
      fill.style.width = `${(100 * p).toFixed(2)}%`;
      fill.style.background = d.dataset.primitive === best ? "#16a34a" : d.dataset.color;
    }
  }
  const escapeHtml = (s) => String(s).replace(/[&<>"']/g,
    (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
  function showError(line) {
    state.lastError = line; $("message").textContent = line || "";
    $("message").dataset.error = line ? "true" : "false";
  }

  // ---- environment controls ----
  function buildEnv() {
    const box = $("env"); box.innerHTML = "";
    for (const f of state.info.env) {
      const d = document.createElement("div"); d.className = "feature";
      const lo = ((f.train_min - f.min) / (f.max - f.min) * 100).toFixed(1);
      const hi = ((f.train_max - f.min) / (f.max - f.min) * 100).toFixed(1);
      d.innerHTML = `<label for="num-${f.name}">${escapeHtml(f.name)}
          <span class="muted">(trained ${f.train_min}-${f.train_max})</span>
          <span class="badge" id="badge-${f.name}"></span></label>
        <div class="row"><input type="range" id="slider-${f.name}" min="${f.min}" max="${f.max}"
            step="${(f.max - f.min) / 400}" value="${f.default}"
            style="background:linear-gradient(90deg,#fde68a ${lo}%,#bfdbfe ${lo}%,#bfdbfe ${hi}%,#fde68a ${hi}%)">
          <input type="text" inputmode="decimal" id="num-${f.name}" value="${f.default}"></div>`;
      box.appendChild(d);
      const slider = d.querySelector("input[type=range]"), num = d.querySelector("input[type=text]");
      slider.addEventListener("input", () => { num.value = slider.value; changed(); });
      num.addEventListener("input", () => {
        const v = Number(num.value);
        if (num.value.trim() !== "" && Number.isFinite(v)) slider.value = v;
        changed();
      });
    }
  }
  const envTexts = () => Object.fromEntries(state.info.env.map((f) => [f.name, $("num-" + f.name).value]));
  function badges(res) {
    for (const f of state.info.env) {
      const b = $("badge-" + f.name), v = Number($("num-" + f.name).value);
      const clamped = res && res.clamped && res.clamped[f.name];
      const out = Number.isFinite(v) && (v < f.train_min || v > f.train_max);
      b.className = "badge" + (clamped ? " clamped" : out ? " extrapolating" : "");
      b.textContent = clamped ? `clamped to ${clamped[1].toFixed(3)}` : out ? "extrapolating" : "";
    }
  }

  // ---- generate: one request per change; only the latest answer is shown ----
  let pending = 0, timer = null;
  function changed() {
    badges(null);
    if (state.mode === "generate") $("scene").dataset.pending = "1";
    clearTimeout(timer);
    timer = setTimeout(() => (state.mode === "generate" ? generate() : sceneOnly()), 60);
  }
  async function post(url, body) {
    let r;
    try {
      r = await fetch(url, { method: "POST", headers: { "Content-Type": "application/json" },
                             body: JSON.stringify(body) });
    } catch (e) { return { error: `error: the server did not answer (${e.message})` }; }
    if (url.endsWith(".csv") && r.ok) return { text: await r.text() };
    try { return await r.json(); } catch (e) { return { error: `error: bad answer (HTTP ${r.status})` }; }
  }
  async function generate() {
    const id = ++pending, sentence = $("sentence").value, env = envTexts();
    const t0 = performance.now();
    $("scene").dataset.pending = "1";
    const res = await post("/api/generate", { sentence, env });
    if (id !== pending) return;  // a newer query is on its way
    delete $("scene").dataset.pending;
    state.queryId = id; $("scene").dataset.queryId = String(id);
    if (res.error) {
      showError(res.error); state.generated = null; $("warnings").innerHTML = "";
      $("primitive").textContent = "-"; $("duration").textContent = "-";
      $("gen-bars").innerHTML = ""; $("theta").innerHTML = ""; badges(null);
    } else {
      showError(null);
      res.round_trip_ms = performance.now() - t0;
      state.generated = res; state.obstacles = res.obstacles;
      $("primitive").textContent = `${res.primitive} (p = ${res.probability.toFixed(3)})`;
      $("duration").textContent = `${res.duration.toFixed(2)} s`;
      bars($("gen-bars"), res.probabilities, res.primitive);
      $("theta").innerHTML = Object.entries(res.theta).map(([k, v]) =>
        `<tr><td>${escapeHtml(k)}</td><td>${Number(v).toFixed(3)}</td></tr>`).join("");
      $("warnings").innerHTML = res.warnings.map((w) => `<li>${escapeHtml(w)}</li>`).join("");
      if (res.unknown_words.length)
        $("warnings").innerHTML += `<li>unknown words (ignored): ${escapeHtml(res.unknown_words.join(", "))}</li>`;
      badges(res);
    }
    $("scene").dataset.state = res.error ? "error" : "ok";
    draw(); drawSpeed();
  }
  async function sceneOnly() {
    const res = await post("/api/obstacles", { env: envTexts() });
    if (res.error) showError(res.error); else { showError(null); state.obstacles = res.obstacles; }
    draw();
  }
  async function downloadCsv() {
    const res = await post("/api/generate.csv", { sentence: $("sentence").value, env: envTexts() });
    if (res.error) { showError(res.error); return; }
    save(res.text, "traj.csv");
  }
  function save(text, name) {
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([text], { type: "text/csv" }));
    a.download = name; document.body.appendChild(a); a.click(); a.remove();
  }

  // ---- draw: pointer samples stream over a WebSocket ----
  let ws = null, wsReady = null, sent = new Map(), stroke = null;
  function connect() {
    ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/draw`);
    wsReady = new Promise((ok) => ws.addEventListener("open", ok, { once: true }));
    ws.addEventListener("message", (ev) => onMessage(JSON.parse(ev.data)));
    ws.addEventListener("close", () => { setTimeout(connect, 500); });
  }
  let liveQueued = false;
  function liveFrame() {  // the bars follow the newest estimate, one update per frame
    if (liveQueued) return;
    liveQueued = true;
    requestAnimationFrame(() => {
      liveQueued = false;
      const m = state.estimates[state.estimates.length - 1];
      if (!m) return;
      bars($("live-bars"), m.probabilities, m.best);
      $("best").textContent = m.best; $("phase").textContent = m.phase.toFixed(2);
      if (state.rtts.length) $("rtt").textContent = `${state.rtts[state.rtts.length - 1].toFixed(1)} ms`;
    });
  }
  function onMessage(m) {
    if (m.type === "estimate") {
      const t0 = sent.get(m.seq); sent.delete(m.seq);
      if (t0 !== undefined) state.rtts.push(performance.now() - t0);
      state.estimates.push({ i: m.i, t: m.t, best: m.best, probabilities: m.probabilities,
                             phase: m.phase, disagreement: m.disagreement, server_ms: m.server_ms });
      liveFrame();
      if (m.first_flag !== null && state.firstFlag === null) {
        state.firstFlag = m.first_flag;
        $("flag").dataset.raised = "true"; $("flag").dataset.firstSample = String(m.first_flag);
        $("flag").textContent = `disagreement: the motion is not "${m.named}" (from sample ${m.first_flag}, t = ${m.t.toFixed(2)} s)`;
      }
      $("scene").dataset.estimates = String(state.estimates.length);
    } else if (m.type === "remainder") {
      state.remainder = m; requestDraw();
    } else if (m.type === "described") {
      state.described = m;
      const env = Object.entries(m.env).map(([k, v]) => `${k} = ${v.toFixed(2)}`).join(", ");
      $("described").textContent = `"${m.sentence}" (${m.primitive}${env ? "; " + env : ""})`;
      $("described").dataset.done = "true";
    } else if (m.type === "started") {
      state.started = m;
      if (m.named) $("flag").textContent = `no disagreement with "${m.named}"`;
    } else if (m.type === "error") {
      if (!(m.on === "sample" && stroke && stroke.failed)) showError(m.message);
      if (m.on === "start" && stroke) stroke.failed = true;
      if (m.on === "sample" && m.seq !== undefined) sent.delete(m.seq);
    }
  }
  function send(msg) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(msg)); }
  function resetStroke() {
    state.samples = []; state.estimates = []; state.remainder = null; state.described = null;
    state.firstFlag = null; state.rtts = []; sent = new Map(); showError(null);
    $("flag").dataset.raised = "false"; delete $("flag").dataset.firstSample;
    $("flag").textContent = "no disagreement"; $("described").textContent = "-";
    delete $("described").dataset.done; $("live-bars").innerHTML = "";
    delete $("live-bars").dataset.names;
  }
  function beginStroke() {
    resetStroke();
    stroke = { failed: false, seq: 0, lastT: -Infinity };
    state.strokeId += 1; $("scene").dataset.strokeId = String(state.strokeId);
    send({ type: "start", sentence: $("sentence").value, env: envTexts() });
  }
  function addSample(t, coords) {  // coords: the model's axes (x, y[, z])
    if (!(t > stroke.lastT)) return;  // the recogniser needs strictly increasing time
    stroke.lastT = t; state.samples.push([t, ...coords]);
    const seq = ++stroke.seq; sent.set(seq, performance.now());
    const msg = { type: "sample", seq, t };
    axes().forEach((a, i) => { msg[a] = coords[i]; });
    send(msg);
  }
  function endStroke() {
    send({ type: "end" }); $("replay").disabled = $("download-drawn").disabled = !state.samples.length;
    stroke.done = true;
  }
  let pointer = null;
  function pointerXY(e) {  // the model's coordinates under the pointer, in the drawing plane
    const r = $("scene").getBoundingClientRect();
    return pointAt(...toWorld(e.clientX - r.left, e.clientY - r.top));
  }
  function onDown(e) {
    if (state.mode !== "draw" || replaying) return;
    e.preventDefault();
    const p = plane();
    if (p.depth && !Number.isFinite(depthValue())) {  // checked here: every sample needs it
      showError(`error: the drawing plane's ${p.depth} is not a number ` +
                `(${JSON.stringify($("num-depth").value)})`);
      return;
    }
    try { $("scene").setPointerCapture(e.pointerId); } catch (err) { /* synthetic pointer */ }
    pointer = { id: e.pointerId, t0: e.timeStamp };
    beginStroke();
    addSample(0, pointerXY(e)); draw();
  }
  function onMove(e) {
    if (!pointer || e.pointerId !== pointer.id) return;
    const evs = e.getCoalescedEvents ? e.getCoalescedEvents() : [];
    for (const c of evs.length ? evs : [e]) {
      addSample((c.timeStamp - pointer.t0) / 1000, pointerXY(c));
    }
    requestDraw();
  }
  function onUp(e) {
    if (!pointer || e.pointerId !== pointer.id) return;
    pointer = null; endStroke(); draw(); drawSpeed();
  }
  let replaying = false;
  async function replay(samples) {  // the recorded samples again, with their own timing
    if (!samples.length || replaying) return;
    replaying = true; await wsReady;
    const copy = samples.slice(); beginStroke();
    const start = performance.now();
    for (const [t, ...coords] of copy) {
      const wait = start + 1000 * (t - copy[0][0]) - performance.now();
      if (wait > 0) await new Promise((ok) => setTimeout(ok, wait));
      addSample(t - copy[0][0], coords); requestDraw();
    }
    endStroke(); replaying = false; drawSpeed();
  }
  async function upload(file) {
    const text = await file.text();
    const res = await post("/api/trajectory", { name: file.name, text });
    if (res.error) { showError(res.error); return; }
    showError(null);
    const samples = res.t.map((t, i) => [t, ...axes().map((a) => res[a][i])]);
    replay(samples);
  }
  const csvOf = (rows) => ["t", ...axes()].join(",") + "\n" +
    rows.map((r) => r.join(",")).join("\n") + "\n";

  // ---- mode switch and start-up ----
  function setMode(mode) {
    state.mode = mode;
    $("generate-tools").hidden = $("generate-readout").hidden = mode !== "generate";
    $("draw-tools").hidden = $("draw-readout").hidden = mode !== "draw";
    $("warnings").hidden = mode !== "generate"; showError(null);
    showHint();
    if (mode === "generate") generate(); else { draw(); drawSpeed(); }
  }
  function showHint() {
    const p = plane(), where = p.depth ? ` in the ${p.name} plane at ${p.depth} = ` +
      `${$("num-depth").value} m` : "";
    $("depth-row").hidden = !p.depth || state.mode !== "draw";
    $("hint").textContent = state.mode === "draw" ?
      `Draw a motion on the scene${where} with the mouse, a pen or a finger; it is recognised as you go.` :
      (p.depth ? `The generated path in the ${p.name} view, ${p.depth} as colour, with the ` +
        "nearest demonstrations (faint)." :
        "The generated path (blue) with the nearest demonstrations (faint); grey: obstacles.");
  }
  function buildViews() {  // 3-D models: the view and the drawing plane's depth
    const planes = state.info.planes, sel = $("plane");
    $("view-controls").hidden = planes.length < 2;
    sel.innerHTML = planes.map((p, i) => `<option value="${i}">${escapeHtml(p.name)}` +
      `${p.depth ? ` (${escapeHtml(p.depth)} as depth)` : ""}</option>`).join("");
    state.depths = planes.map((p) => p.depth_default);
    const slider = $("slider-depth"), num = $("num-depth");
    sel.addEventListener("change", () => setPlane(Number(sel.value)));
    slider.addEventListener("input", () => { num.value = slider.value; depthChanged(); });
    num.addEventListener("input", () => {
      const v = Number(num.value);
      if (num.value.trim() !== "" && Number.isFinite(v)) slider.value = v;
      depthChanged();
    });
    setPlane(0, false);
  }
  function depthChanged() {
    const v = depthValue();
    if (Number.isFinite(v)) state.depths[state.plane] = v;
    showHint();
  }
  function setPlane(i, redraw = true) {
    state.plane = i; $("plane").value = String(i);
    const p = plane(), slider = $("slider-depth"), num = $("num-depth");
    $("scene").dataset.plane = p.name;
    if (p.depth) {
      $("depth-name").textContent = p.depth;
      slider.min = p.depth_min; slider.max = p.depth_max;
      slider.step = (p.depth_max - p.depth_min) / 400;
      slider.value = num.value = String(state.depths[i]);
    }
    showHint();
    if (redraw) { layout(); drawSpeed(); }
  }
  async function start() {
    let info;
    try { info = await (await fetch("/api/model")).json(); } catch (e) {
      $("status").textContent = "the server did not answer"; return; }
    state.info = info;
    $("source").textContent = info.source;
    for (const [p, s] of Object.entries(info.examples)) {
      const b = document.createElement("button"); b.type = "button"; b.textContent = s; b.title = p;
      b.addEventListener("click", () => { $("sentence").value = s; changed(); });
      $("examples").appendChild(b);
    }
    if (!$("sentence").value) $("sentence").value = Object.values(info.examples)[0] || "";
    buildEnv(); buildViews(); layout(); connect();
    $("sentence").addEventListener("input", changed);
    for (const r of document.querySelectorAll("input[name=mode]"))
      r.addEventListener("change", () => setMode(r.value));
    $("animate").addEventListener("change", (e) => {
      animation.on = e.target.checked; animation.start = performance.now(); tick(); draw(); });
    $("download").addEventListener("click", downloadCsv);
    $("replay").addEventListener("click", () => replay(state.samples));
    $("download-drawn").addEventListener("click", () => save(csvOf(state.samples), "drawn.csv"));
    $("upload").addEventListener("change", (e) => { if (e.target.files[0]) upload(e.target.files[0]);
      e.target.value = ""; });
    $("clear").addEventListener("click", () => { resetStroke(); draw(); drawSpeed(); });
    const c = $("scene");
    c.addEventListener("pointerdown", onDown);
    // Raw pointer updates come as soon as the device reports them, not aligned to the next
    // frame as pointermove is; where the browser has them, they carry the samples.
    c.addEventListener("onpointerrawupdate" in window ? "pointerrawupdate" : "pointermove", onMove);
    c.addEventListener("pointerup", onUp);
    c.addEventListener("pointercancel", onUp);
    window.addEventListener("resize", layout);
    await generate();  // the stream's socket opens meanwhile; generation does not need it
    $("status").textContent = "ready"; $("status").dataset.state = "ready";
  }
  window.phmmApp = { state, toScreen, toWorld, toClient, generate, replay, setMode, setPlane,
                     wsReady: () => wsReady };
  start();
})();
