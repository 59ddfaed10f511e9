// varilayer edit: the page of the interactive layer editor (paper Fig. 9).
// The server computes every stack; this script only draws and sends recipes.
"use strict";
(function () {
  const token = new URLSearchParams(location.search).get("token") || "";
  const $ = (id) => document.getElementById(id);
  const S = {
    session: null,
    cur: 1,              // current object index
    recipes: {},         // object index -> recipe
    undo: {}, redo: {},  // object index -> [recipe JSON]
    result: null,        // last /api/stack answer for the current object
    preview: null,       // the edit being dragged
    zoom: null,          // [zLo, zHi] of the plot, null = whole object
    hoverZ: null,
    inflight: false, pending: null, busyCount: 0,
    timings: { drag: [], q: [], other: [], server_drag: [], server_q: [], drag_3d: [], q_3d: [], roundtrip: [], draw: [] },
    before: null,        // recipe JSON before a continuous change (slider)
  };

  // ---------- server ----------
  async function api(path, body) {
    const opts = { headers: { "X-Varilayer-Token": token } };
    if (body !== undefined) {
      opts.method = "POST";
      opts.headers["Content-Type"] = "application/json";
      opts.body = JSON.stringify(body);
    }
    const r = await fetch(path, opts);
    if (!r.ok) {
      let msg = r.status + " " + r.statusText;
      try { msg = (await r.json()).error || msg; } catch (e) { /* not JSON */ }
      throw new Error(msg);
    }
    return r;
  }

  function setBusy(delta) {
    S.busyCount += delta;
    $("state").dataset.busy = S.busyCount > 0 || S.pending ? "1" : "0";
  }

  function status(msg, isError) {
    const s = $("status");
    s.textContent = msg;
    s.className = isError ? "error" : "";
  }

  const clone = (x) => JSON.parse(JSON.stringify(x));
  const recipe = () => S.recipes[S.cur];
  function effectiveRecipe() {
    const r = clone(recipe());
    if (S.preview) r.edits.push(S.preview);
    return r;
  }

  // Asks for the current recipe's stack; while one request is out, later
  // ones collapse into one that goes when it returns.
  function requestStack(kind, t0) {
    if (S.inflight) {
      S.pending = { kind, t0 };
      $("state").dataset.busy = "1";
      return;
    }
    S.inflight = true;
    setBusy(1);
    const body = { object: S.cur, recipe: effectiveRecipe() };
    const sent = performance.now();
    api("/api/stack", body)
      .then((r) => r.json())
      .then((res) => {
        if (res.object === S.cur) {
          S.result = res;
          const td = performance.now();
          drawAll(kind, t0);
          S.timings.roundtrip.push(td - sent);
          S.timings.draw.push(performance.now() - td);
          const dt = performance.now() - t0;
          const list = S.timings[kind] || S.timings.other;
          list.push(dt);
          if (kind === "drag") S.timings.server_drag.push(res.compute_ms);
          if (kind === "q") S.timings.server_q.push(res.compute_ms);
          $("timings").textContent = JSON.stringify(S.timings);
          status("");
        }
      })
      .catch((e) => status(e.message, true))
      .finally(() => {
        S.inflight = false;
        setBusy(-1);
        const st = $("state");
        st.dataset.responses = String(Number(st.dataset.responses) + 1);
        if (S.pending) {
          const p = S.pending;
          S.pending = null;
          requestStack(p.kind, p.t0);
        }
      });
  }

  // ---------- recipe history ----------
  function pushUndo(beforeJson) {
    if (beforeJson === JSON.stringify(recipe())) return;
    (S.undo[S.cur] = S.undo[S.cur] || []).push(beforeJson);
    S.redo[S.cur] = [];
    updateButtons();
  }
  function change(mutate, kind) {
    const before = JSON.stringify(recipe());
    mutate(recipe());
    pushUndo(before);
    syncControls();
    requestStack(kind || "other", performance.now());
  }
  function undoRedo(from, to) {
    const list = (from[S.cur] = from[S.cur] || []);
    if (!list.length) return;
    (to[S.cur] = to[S.cur] || []).push(JSON.stringify(recipe()));
    S.recipes[S.cur] = JSON.parse(list.pop());
    syncControls();
    updateButtons();
    requestStack("other", performance.now());
  }
  function updateButtons() {
    $("undo").disabled = !(S.undo[S.cur] || []).length;
    $("redo").disabled = !(S.redo[S.cur] || []).length;
  }

  // ---------- controls ----------
  const num = (id) => { const v = parseFloat($(id).value); return isFinite(v) ? v : null; };
  function syncControls() {
    const r = recipe();
    const m = r.metric || { metric: "volumetric", quality: Number($("quality").value) };
    $("start-uniform").checked = r.uniform != null;
    $("start-adaptive").checked = r.uniform == null;
    if (r.uniform != null) $("uniform").value = r.uniform;
    $("metric").value = m.metric;
    if (m.metric === "volumetric") $("quality").value = m.quality;
    if (m.metric === "cusp") $("cusp").value = m.c_max;
    if (m.metric === "roughness") $("roughness").value = m.ra_um;
    $("quality-value").textContent = Number($("quality").value).toFixed(2);
    $("quality-row").style.display = m.metric === "volumetric" ? "" : "none";
    $("cusp-row").style.display = m.metric === "cusp" ? "" : "none";
    $("roughness-row").style.display = m.metric === "roughness" ? "" : "none";
    $("min").value = r.params.limits.min;
    $("max").value = r.params.limits.max;
    $("first").value = r.params.first_layer;
    $("zstep").value = r.z_step == null ? "" : r.z_step;
    $("smooth").value = r.smoothing;
    $("keep-bound").checked = !!r.keep_bound;
    $("keep-bound").disabled = r.uniform != null;
    $("match-flats").checked = r.match_flats !== false;
    $("match-flats").disabled = r.uniform != null;
    const b = r.budget && r.budget.layers;
    $("budget").checked = !!b;
    if (b) $("budget-n").value = b;
    $("budget").disabled = r.uniform != null;
    $("recipe-json").textContent = JSON.stringify(r);
    const ol = $("edits");
    ol.textContent = "";
    for (const e of r.edits) {
      const li = document.createElement("li");
      li.textContent = editText(e);
      ol.appendChild(li);
    }
  }
  const f3 = (x) => String(Math.round(x * 1000) / 1000);
  function editText(e) {
    if (e.kind === "quadratic") return `quadratic:z=${f3(e.z)},r=${f3(e.r)},h=${f3(e.h)}`;
    if (e.kind === "linear") return `linear:from=${f3(e.from)},to=${f3(e.to)},h=${f3(e.h)}`;
    return `gaussian:z=${f3(e.z)},sigma=${f3(e.sigma)},h=${f3(e.h)}`;
  }
  function metricFromControls() {
    const m = $("metric").value;
    if (m === "cusp") return { metric: "cusp", c_max: num("cusp") };
    if (m === "roughness") return { metric: "roughness", ra_um: num("roughness") };
    return { metric: "volumetric", quality: Number($("quality").value) };
  }
  function readControls(r) {
    const uniform = $("start-uniform").checked;
    r.uniform = uniform ? num("uniform") : null;
    r.metric = uniform ? null : metricFromControls();
    r.params = { limits: { min: num("min"), max: num("max") }, first_layer: num("first") };
    const z = num("zstep");
    r.z_step = z && z > 0 ? z : null;
    r.smoothing = num("smooth") || 0;
    r.keep_bound = !uniform && $("keep-bound").checked;
    r.match_flats = $("match-flats").checked;
    r.budget = !uniform && $("budget").checked ? { layers: Math.round(num("budget-n") || 0) } : null;
    if (r.budget == null) delete r.budget;
  }
  function wireControls() {
    for (const id of ["start-adaptive", "start-uniform", "uniform", "metric", "cusp", "roughness",
      "min", "max", "first", "zstep", "smooth", "keep-bound", "match-flats", "budget", "budget-n"]) {
      $(id).addEventListener("change", () => change(readControls));
    }
    const q = $("quality");
    q.addEventListener("input", (ev) => {
      if (S.before == null) S.before = JSON.stringify(recipe());
      readControls(recipe());
      $("quality-value").textContent = Number(q.value).toFixed(2);
      $("recipe-json").textContent = JSON.stringify(recipe());
      requestStack("q", ev.timeStamp || performance.now());
    });
    q.addEventListener("change", () => {
      if (S.before != null) pushUndo(S.before);
      S.before = null;
    });
    $("undo").onclick = () => undoRedo(S.undo, S.redo);
    $("redo").onclick = () => undoRedo(S.redo, S.undo);
    $("reset").onclick = () => change((r) => Object.assign(r, clone(objectInfo().recipe), { edits: [] }));
    document.addEventListener("keydown", (e) => {
      if (!(e.ctrlKey || e.metaKey) || e.target.tagName === "INPUT") return;
      if (e.key === "z") { e.preventDefault(); undoRedo(S.undo, S.redo); }
      if (e.key === "y") { e.preventDefault(); undoRedo(S.redo, S.undo); }
    });
    $("object").onchange = () => selectObject(Number($("object").value));
    $("save").onclick = () => save(null);
    $("saveas").onclick = () => save($("saveas-name").value.trim());
    $("done").onclick = () => {
      api("/api/done", {}).then(() => {
        status("stopped: the server has ended; close this tab");
        for (const b of document.querySelectorAll("button")) b.disabled = true;
      }).catch((e) => status(e.message, true));
    };
  }
  function save(name) {
    const recipes = Object.keys(S.recipes).map((k) => ({ object: Number(k), recipe: S.recipes[k] }));
    const body = { recipes };
    if (name !== null) body.name = name;
    setBusy(1);
    api("/api/save", body).then((r) => r.json()).then((res) => {
      status(`saved ${res.saved} (${res.layers.join(", ")} layers)`);
      $("file").textContent = res.saved;
      const st = $("state");
      st.dataset.saves = String(Number(st.dataset.saves) + 1);
      showWarnings(res.warnings);
    }).catch((e) => status("not saved: " + e.message, true)).finally(() => setBusy(-1));
  }
  function showWarnings(list) {
    const ul = $("warnings");
    ul.textContent = "";
    for (const w of list || []) {
      const li = document.createElement("li");
      li.textContent = w;
      ul.appendChild(li);
    }
  }
  const objectInfo = () => S.session.objects.find((o) => o.index === S.cur);

  // ---------- figures ----------
  function showFigures() {
    const rep = S.result.report;
    const e = (x) => x.toFixed(5);
    $("fig-layers").textContent = rep.stack.layers;
    $("fig-uniform-layers").textContent = rep.uniform.layers;
    $("fig-error").textContent = e(rep.stack.mean_error);
    $("fig-uniform-error").textContent = e(rep.uniform.mean_error);
    $("fig-violations").textContent = rep.stack.violations.pairs;
    $("fig-uniform-violations").textContent = rep.uniform.violations.pairs;
    const pct = 100 * rep.relative_difference;
    $("fig-relative").textContent = (pct > 0 ? "+" : "") + pct.toFixed(1) + " % mean error";
    $("fig-ms").textContent = S.result.compute_ms.toFixed(1);
    $("stack-json").textContent = JSON.stringify(S.result.tops);
    $("report-json").textContent = JSON.stringify(rep);
    showWarnings(S.result.warnings);
  }

  // ---------- plot (Fig. 9, right) ----------
  const plot = $("plot");
  const P = { left: 112, right: 16, top: 14, bottom: 34, silLeft: 8, silW: 86 };
  function fitCanvas(c) {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(c.clientWidth * dpr));
    const h = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    return dpr;
  }
  function plotGeom() {
    const info = objectInfo();
    const r = recipe();
    const H = info.height;
    const [zLo, zHi] = S.zoom || [0, H];
    let hMax = r.params.limits.max;
    if (S.result) {
      const t = S.result.tops;
      for (let i = 0; i < t.length; i++) hMax = Math.max(hMax, t[i] - (i ? t[i - 1] : 0));
    }
    hMax *= 1.15;
    const w = plot.clientWidth, h = plot.clientHeight;
    const g = {
      zLo, zHi, hMax, w, h,
      x: (v) => P.left + (v / hMax) * (w - P.left - P.right),
      y: (z) => P.top + (1 - (z - zLo) / (zHi - zLo)) * (h - P.top - P.bottom),
      hAt: (x) => ((x - P.left) / (w - P.left - P.right)) * hMax,
      zAt: (y) => zLo + (1 - (y - P.top) / (h - P.top - P.bottom)) * (zHi - zLo),
    };
    const d = plot.dataset;
    d.left = P.left; d.right = w - P.right; d.top = P.top; d.bottom = h - P.bottom;
    d.zlo = zLo; d.zhi = zHi; d.hmax = hMax;
    return g;
  }
  function niceStep(x) {
    const p = Math.pow(10, Math.floor(Math.log10(x)));
    const m = x / p;
    return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
  }
  function drawEdit(ctx, g, e, colour) {
    let lo, hi, z = null;
    if (e.kind === "linear") { lo = e.from; hi = e.to; }
    else if (e.kind === "quadratic") { lo = e.z - e.r; hi = e.z + e.r; z = e.z; }
    else { lo = e.z - 3 * e.sigma; hi = e.z + 3 * e.sigma; z = e.z; }
    ctx.strokeStyle = colour; ctx.fillStyle = colour;
    if (e.kind === "linear") {
      ctx.globalAlpha = 0.18;
      ctx.fillRect(g.x(0), g.y(hi), g.x(e.h) - g.x(0), g.y(lo) - g.y(hi));
      ctx.globalAlpha = 1;
    }
    ctx.lineWidth = 3;
    ctx.setLineDash(e.kind === "gaussian" ? [6, 3] : []);
    ctx.beginPath(); ctx.moveTo(g.x(e.h), g.y(lo)); ctx.lineTo(g.x(e.h), g.y(hi)); ctx.stroke();
    ctx.setLineDash([]);
    if (z != null) { ctx.beginPath(); ctx.arc(g.x(e.h), g.y(z), 4, 0, 7); ctx.fill(); }
    ctx.lineWidth = 1;
  }
  function drawPlot() {
    const dpr = fitCanvas(plot);
    const ctx = plot.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const g = plotGeom();
    ctx.clearRect(0, 0, g.w, g.h);
    const info = objectInfo();
    const r = recipe();
    ctx.save();
    ctx.beginPath();
    ctx.rect(0, P.top, g.w, g.h - P.top - P.bottom);
    ctx.clip();
    // Silhouette: the object's width per z.
    const sil = info.silhouette;
    const wMax = Math.max(1e-9, ...sil.width);
    ctx.fillStyle = "#c9d3dc";
    ctx.beginPath();
    ctx.moveTo(P.silLeft, g.y(sil.z[0]));
    for (let i = 0; i < sil.z.length; i++) ctx.lineTo(P.silLeft + (sil.width[i] / wMax) * P.silW, g.y(sil.z[i]));
    ctx.lineTo(P.silLeft, g.y(sil.z[sil.z.length - 1]));
    ctx.fill();
    // Limits, dashed.
    ctx.strokeStyle = "#999";
    ctx.setLineDash([5, 4]);
    for (const v of [r.params.limits.min, r.params.limits.max]) {
      ctx.beginPath(); ctx.moveTo(g.x(v), P.top); ctx.lineTo(g.x(v), g.h - P.bottom); ctx.stroke();
    }
    ctx.setLineDash([]);
    if (S.result) {
      // One line per layer, at its middle, as long as it is thick.
      const t = S.result.tops;
      ctx.strokeStyle = "#3a6ea5";
      ctx.beginPath();
      for (let i = 0; i < t.length; i++) {
        const lo = i ? t[i - 1] : 0;
        const zm = (lo + t[i]) / 2;
        if (zm < g.zLo || zm > g.zHi) continue;
        const y = Math.round(g.y(zm)) + 0.5;
        ctx.moveTo(g.x(0), y); ctx.lineTo(g.x(t[i] - lo), y);
      }
      ctx.stroke();
      // The curve through the interpolation points.
      ctx.strokeStyle = "#e07000"; ctx.lineWidth = 1.5;
      ctx.beginPath();
      S.result.samples.forEach(([z, h], i) => (i ? ctx.lineTo(g.x(h), g.y(z)) : ctx.moveTo(g.x(h), g.y(z))));
      ctx.stroke();
      ctx.lineWidth = 1;
      ctx.fillStyle = "#e07000";
      if (S.result.points.length < 2000) {
        for (const [z, h] of S.result.points) {
          if (z >= g.zLo && z <= g.zHi) ctx.fillRect(g.x(h) - 1.5, g.y(z) - 1.5, 3, 3);
        }
      }
    }
    for (const e of r.edits) drawEdit(ctx, g, e, "#2a9d2a");
    if (S.preview) drawEdit(ctx, g, S.preview, "#c0208a");
    if (S.hoverZ != null) {
      ctx.strokeStyle = "#d4a000";
      ctx.beginPath(); ctx.moveTo(0, g.y(S.hoverZ)); ctx.lineTo(g.w, g.y(S.hoverZ)); ctx.stroke();
    }
    ctx.restore();
    // Axes.
    ctx.fillStyle = "#333"; ctx.strokeStyle = "#333";
    ctx.textAlign = "right"; ctx.textBaseline = "middle";
    const zs = niceStep((g.zHi - g.zLo) / 8);
    for (let z = Math.ceil(g.zLo / zs) * zs; z <= g.zHi + 1e-9; z += zs) {
      ctx.fillText(String(+z.toFixed(3)), P.left - 4, g.y(z));
      ctx.beginPath(); ctx.moveTo(P.left - 2, g.y(z)); ctx.lineTo(P.left, g.y(z)); ctx.stroke();
    }
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    const hs = niceStep(g.hMax / 5);
    for (let h = 0; h <= g.hMax + 1e-9; h += hs) ctx.fillText(String(+h.toFixed(3)), g.x(h), g.h - P.bottom + 4);
    ctx.fillText("layer height (mm)", (P.left + g.w - P.right) / 2, g.h - 14);
    ctx.beginPath(); ctx.moveTo(P.left, P.top); ctx.lineTo(P.left, g.h - P.bottom); ctx.lineTo(g.w - P.right, g.h - P.bottom); ctx.stroke();
    if (S.hoverZ != null) {
      ctx.textAlign = "left"; ctx.textBaseline = "bottom"; ctx.fillStyle = "#946f00";
      ctx.fillText("z " + S.hoverZ.toFixed(2) + " mm", P.left + 4, g.y(S.hoverZ) - 2);
    }
  }

  // Drag manipulators: left = quadratic (Gaussian with Shift or the tool),
  // right = linear; sideways sets the height, up/down the range.
  let drag = null;
  function dragEdit(ev) {
    const g = plotGeom();
    const rect = plot.getBoundingClientRect();
    const x = ev.clientX - rect.left, y = ev.clientY - rect.top;
    const lim = recipe().params.limits;
    const h = Math.min(lim.max, Math.max(lim.min, g.hAt(x)));
    const r = Math.max(0.05, drag.r0 * Math.pow(2, (drag.y0 - y) / 80));
    const z = drag.z;
    if (drag.kind === "linear") return { kind: "linear", from: Math.max(0, z - r), to: z + r, h };
    if (drag.kind === "gaussian") return { kind: "gaussian", z, sigma: r / 3, h };
    return { kind: "quadratic", z, r, h };
  }
  plot.addEventListener("contextmenu", (e) => e.preventDefault());
  plot.addEventListener("pointerdown", (ev) => {
    if (ev.button !== 0 && ev.button !== 2) return;
    const g = plotGeom();
    const rect = plot.getBoundingClientRect();
    const y = ev.clientY - rect.top;
    const kind = ev.button === 2 ? "linear"
      : ev.shiftKey || $("tool").value === "gaussian" ? "gaussian" : "quadratic";
    drag = { kind, z: g.zAt(y), y0: y, r0: Math.max(0.5, (g.zHi - g.zLo) * 0.06) };
    plot.setPointerCapture(ev.pointerId);
    S.preview = dragEdit(ev);
    drawPlot();
    requestStack("drag", ev.timeStamp || performance.now());
    ev.preventDefault();
  });
  plot.addEventListener("pointermove", (ev) => {
    const rect = plot.getBoundingClientRect();
    const g = plotGeom();
    S.hoverZ = Math.min(objectInfo().height, Math.max(0, g.zAt(ev.clientY - rect.top)));
    view.markZ = S.hoverZ;
    if (drag) {
      S.preview = dragEdit(ev);
      requestStack("drag", ev.timeStamp || performance.now());
    }
    requestPlot();
    view.requestDraw();
  });
  let plotQueued = false;
  function requestPlot() {
    if (plotQueued) return;
    plotQueued = true;
    requestAnimationFrame(() => { plotQueued = false; drawPlot(); });
  }
  plot.addEventListener("pointerup", (ev) => {
    if (!drag) return;
    const e = dragEdit(ev);
    drag = null;
    S.preview = null;
    change((r) => r.edits.push(e), "drag");
  });
  plot.addEventListener("pointerleave", () => { S.hoverZ = null; view.markZ = null; requestPlot(); view.requestDraw(); });
  plot.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const g = plotGeom();
    const rect = plot.getBoundingClientRect();
    const zm = g.zAt(ev.clientY - rect.top);
    const H = objectInfo().height;
    const k = Math.pow(1.15, ev.deltaY > 0 ? 1 : -1);
    let lo = zm - (zm - g.zLo) * k, hi = zm + (g.zHi - zm) * k;
    if (hi - lo >= H) { S.zoom = null; } else {
      if (lo < 0) { hi -= lo; lo = 0; }
      if (hi > H) { lo -= hi - H; hi = H; }
      S.zoom = [Math.max(0, lo), hi];
    }
    drawPlot();
  }, { passive: false });
  plot.addEventListener("dblclick", () => { S.zoom = null; drawPlot(); });

  // ---------- 3D preview ----------
  const view = {
    canvas: $("view"), gl: null, prog: null, count: 0, markZ: null,
    yaw: -0.7, pitch: 0.45, dist: 100, target: [0, 0, 0], height: 1, tex: null,
    init() {
      const gl = this.canvas.getContext("webgl", { preserveDrawingBuffer: true, antialias: true });
      if (!gl) { this.canvas.replaceWith(Object.assign(document.createElement("div"), { textContent: "no WebGL in this browser: 3D preview off" })); return; }
      this.gl = gl;
      const vs = `attribute vec3 p; attribute vec3 n; uniform mat4 mvp; varying float z; varying vec3 nn;
        void main(){ z = p.z; nn = n; gl_Position = mvp * vec4(p, 1.0); }`;
      const fs = `precision mediump float; varying float z; varying vec3 nn; uniform sampler2D bands;
        uniform float height; uniform float markZ; uniform float markW; uniform vec3 light;
        void main(){ vec3 c = texture2D(bands, vec2(clamp(z / height, 0.0, 1.0), 0.5)).rgb;
          float l = 0.35 + 0.65 * abs(dot(normalize(nn), light));
          vec3 col = c * l;
          if (abs(z - markZ) < markW) col = vec3(1.0, 0.85, 0.1);
          gl_FragColor = vec4(col, 1.0); }`;
      const sh = (type, src) => { const s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s); return s; };
      const prog = gl.createProgram();
      gl.attachShader(prog, sh(gl.VERTEX_SHADER, vs));
      gl.attachShader(prog, sh(gl.FRAGMENT_SHADER, fs));
      gl.linkProgram(prog);
      this.prog = prog;
      this.tex = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, this.tex);
      for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.NEAREST], [gl.TEXTURE_MAG_FILTER, gl.NEAREST],
        [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]]) gl.texParameteri(gl.TEXTURE_2D, k, v);
      let down = null;
      const c = this.canvas;
      c.addEventListener("contextmenu", (e) => e.preventDefault());
      c.addEventListener("pointerdown", (e) => { down = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey }; c.setPointerCapture(e.pointerId); });
      c.addEventListener("pointerup", () => { down = null; });
      c.addEventListener("pointermove", (e) => {
        if (!down) return;
        const dx = e.clientX - down.x, dy = e.clientY - down.y;
        down.x = e.clientX; down.y = e.clientY;
        if (down.pan) {
          const s = this.dist * 0.0015;
          const cy = Math.cos(this.yaw), sy = Math.sin(this.yaw);
          this.target[0] -= (cy * dx) * s; this.target[1] -= (sy * dx) * s;
          this.target[2] += dy * s;
        } else {
          this.yaw -= dx * 0.01;
          this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + dy * 0.01));
        }
        this.requestDraw();
      });
      c.addEventListener("wheel", (e) => { e.preventDefault(); this.dist *= Math.pow(1.1, e.deltaY > 0 ? 1 : -1); this.requestDraw(); }, { passive: false });
    },
    setMesh(f32, height) {
      const gl = this.gl;
      if (!gl) return;
      const n = f32.length / 9;
      const data = new Float32Array(n * 18);
      let lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
      for (let i = 0; i < n; i++) {
        const o = i * 9;
        const ax = f32[o], ay = f32[o + 1], az = f32[o + 2];
        const ux = f32[o + 3] - ax, uy = f32[o + 4] - ay, uz = f32[o + 5] - az;
        const vx = f32[o + 6] - ax, vy = f32[o + 7] - ay, vz = f32[o + 8] - az;
        let nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
        const l = Math.hypot(nx, ny, nz) || 1;
        nx /= l; ny /= l; nz /= l;
        for (let k = 0; k < 3; k++) {
          const d = i * 18 + k * 6;
          data[d] = f32[o + 3 * k]; data[d + 1] = f32[o + 3 * k + 1]; data[d + 2] = f32[o + 3 * k + 2];
          data[d + 3] = nx; data[d + 4] = ny; data[d + 5] = nz;
          lo[0] = Math.min(lo[0], data[d]); lo[1] = Math.min(lo[1], data[d + 1]);
          hi[0] = Math.max(hi[0], data[d]); hi[1] = Math.max(hi[1], data[d + 1]);
        }
      }
      const buf = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      this.count = n * 3;
      this.height = height;
      this.target = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, height / 2];
      this.dist = 1.9 * Math.max(hi[0] - lo[0], hi[1] - lo[1], height);
      // What one 3D frame costs on this machine (software GL is slow).
      const t = performance.now();
      this.draw();
      gl.finish();
      S.timings.gl_frame = performance.now() - t;
      this.slow = S.timings.gl_frame > 16;
    },
    // Layer bands: each texel of z gets its layer's colour by height, every
    // other layer darker so the boundaries show.
    setLayers(tops, limits) {
      const gl = this.gl;
      if (!gl) return;
      const W = 4096, px = new Uint8Array(W * 4);
      let k = 0;
      for (let i = 0; i < W; i++) {
        const z = ((i + 0.5) / W) * this.height;
        while (k < tops.length - 1 && tops[k] < z) k++;
        const h = tops[k] - (k ? tops[k - 1] : 0);
        const t = Math.max(0, Math.min(1, (h - limits.min) / Math.max(1e-9, limits.max - limits.min)));
        const c = heightColour(t), dim = k % 2 ? 0.78 : 1;
        px[i * 4] = c[0] * dim; px[i * 4 + 1] = c[1] * dim; px[i * 4 + 2] = c[2] * dim; px[i * 4 + 3] = 255;
      }
      gl.bindTexture(gl.TEXTURE_2D, this.tex);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, W, 1, 0, gl.RGBA, gl.UNSIGNED_BYTE, px);
    },
    queued: null,
    // With a slow GL (a frame over 16 ms, e.g. software rendering) the 3D
    // view waits for the end of a drag, and hover marks wait for idle, so
    // the plot and the figures keep up with the mouse.
    slow: false,
    requestDraw(kind, t0) {
      if (this.slow && (drag || (!kind && S.inflight))) return;
      if (this.queued) { if (kind) this.queued = { kind, t0 }; return; }
      this.queued = { kind, t0 };
      requestAnimationFrame(() => {
        const q = this.queued;
        this.queued = null;
        this.draw();
        if (q.kind === "drag" || q.kind === "q") {
          S.timings[q.kind + "_3d"].push(performance.now() - q.t0);
          $("timings").textContent = JSON.stringify(S.timings);
        }
      });
    },
    draw() {
      const gl = this.gl;
      if (!gl || !this.count) return;
      const dpr = fitCanvas(this.canvas);
      gl.viewport(0, 0, this.canvas.width, this.canvas.height);
      gl.clearColor(0.13, 0.15, 0.17, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      gl.useProgram(this.prog);
      const eye = [
        this.target[0] + this.dist * Math.cos(this.pitch) * Math.cos(this.yaw - Math.PI / 2),
        this.target[1] + this.dist * Math.cos(this.pitch) * Math.sin(this.yaw - Math.PI / 2),
        this.target[2] + this.dist * Math.sin(this.pitch),
      ];
      const aspect = this.canvas.width / this.canvas.height;
      const mvp = mul(perspective(0.7, aspect, this.dist * 0.02, this.dist * 10), lookAt(eye, this.target, [0, 0, 1]));
      const loc = (n) => gl.getUniformLocation(this.prog, n);
      gl.uniformMatrix4fv(loc("mvp"), false, mvp);
      gl.uniform1f(loc("height"), this.height);
      gl.uniform1f(loc("markZ"), this.markZ == null ? -1e9 : this.markZ);
      gl.uniform1f(loc("markW"), Math.max(0.08, this.height * 0.003));
      const lv = [eye[0] - this.target[0], eye[1] - this.target[1], eye[2] - this.target[2] + this.dist * 0.5];
      const ll = Math.hypot(...lv);
      gl.uniform3f(loc("light"), lv[0] / ll, lv[1] / ll, lv[2] / ll);
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, this.tex);
      gl.uniform1i(loc("bands"), 0);
      const p = gl.getAttribLocation(this.prog, "p"), n = gl.getAttribLocation(this.prog, "n");
      gl.enableVertexAttribArray(p); gl.enableVertexAttribArray(n);
      gl.vertexAttribPointer(p, 3, gl.FLOAT, false, 24, 0);
      gl.vertexAttribPointer(n, 3, gl.FLOAT, false, 24, 12);
      gl.drawArrays(gl.TRIANGLES, 0, this.count);
      void dpr;
    },
  };
  function heightColour(t) {
    // Blue (thin, fine) → green → red (thick, fast).
    const stops = [[40, 90, 220], [40, 180, 90], [230, 200, 40], [220, 60, 40]];
    const s = t * (stops.length - 1), i = Math.min(stops.length - 2, Math.floor(s)), f = s - i;
    return stops[i].map((a, j) => a + (stops[i + 1][j] - a) * f);
  }
  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
  }
  function lookAt(e, c, up) {
    const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    const norm = (a) => { const l = Math.hypot(...a) || 1; return a.map((x) => x / l); };
    const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    const z = norm(sub(e, c)), x = norm(cross(up, z)), y = cross(z, x);
    return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, -dot(x, e), -dot(y, e), -dot(z, e), 1];
  }
  function mul(a, b) {
    const o = new Array(16).fill(0);
    for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) for (let k = 0; k < 4; k++) o[j * 4 + i] += a[k * 4 + i] * b[j * 4 + k];
    return o;
  }

  // The plot and the figures are drawn at once; the 3D view on the next
  // animation frame, so a slow (software) GL never queues up input events.
  function drawAll(kind, t0) {
    if (S.result) {
      showFigures();
      view.setLayers(S.result.tops, recipe().params.limits);
    }
    drawPlot();
    view.requestDraw(kind, t0);
  }

  async function selectObject(index) {
    S.cur = index;
    S.result = null;
    S.zoom = null;
    syncControls();
    updateButtons();
    setBusy(1);
    try {
      const buf = await (await api("/api/mesh?object=" + index)).arrayBuffer();
      view.setMesh(new Float32Array(buf), objectInfo().height);
    } catch (e) { status(e.message, true); }
    setBusy(-1);
    requestStack("other", performance.now());
  }

  async function start() {
    view.init();
    wireControls();
    try {
      S.session = await (await api("/api/session")).json();
    } catch (e) { status("cannot load the session: " + e.message, true); return; }
    const s = S.session;
    $("file").textContent = s.opened + (s.from_mesh ? " → " + s.save_target : "") + " · " + s.slicer + " · " + s.profile;
    const sel = $("object");
    for (const o of s.objects) {
      S.recipes[o.index] = clone(o.recipe);
      if (S.recipes[o.index].edits == null) S.recipes[o.index].edits = [];
      sel.appendChild(Object.assign(document.createElement("option"), { value: o.index, textContent: `${o.index} ${o.name}` }));
    }
    showWarnings(s.notes);
    await selectObject(s.objects[0].index);
    window.addEventListener("resize", () => { drawPlot(); view.requestDraw(); });
  }
  start();
})();
