// D2OC ground-station dashboard: draws the snapshots the server pushes on /ws. No libraries.
"use strict";
(function () {
  const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];
  const gs = { snapshots: 0, last: null, field: null, fieldImg: null, markers: {}, w2Points: 0, kernelPoints: 0, commandsSent: [] };
  window.__gs = gs;
  const $ = (id) => document.getElementById(id);
  // The command token: the server put it in the page (opened with ?token=..., or with the cookie
  // of that first load). Drop it from the address bar so it does not end up in the history.
  const meta = document.querySelector('meta[name="d2oc-token"]');
  const token = meta ? meta.content : "";
  gs.hasToken = token.length > 0;
  if (new URLSearchParams(location.search).has("token")) history.replaceState(null, "", location.pathname);
  if (!gs.hasToken) $("readonly").classList.remove("hidden");
  const canCommand = (s) => s.commands_enabled && gs.hasToken;
  const color = (sysid) => COLORS[(sysid - 1) % COLORS.length];
  const fmt = (v, nd) => (v === null || v === undefined || Number.isNaN(v)) ? "-" : Number(v).toFixed(nd);

  // ------------------------------------------------------------------ field (GT) background
  function loadField() {
    fetch("/api/field").then((r) => r.json()).then((f) => {
      gs.field = f;
      if (!f.known) return;
      const c = document.createElement("canvas");
      c.width = f.nx; c.height = f.ny;
      const ctx = c.getContext("2d");
      const img = ctx.createImageData(f.nx, f.ny);
      for (let r = 0; r < f.ny; r++) {
        for (let col = 0; col < f.nx; col++) {
          const v = f.density[r * f.nx + col];
          const i = ((f.ny - 1 - r) * f.nx + col) * 4;   // row 0 is south: flip for the canvas
          img.data[i] = 255; img.data[i + 1] = Math.round(255 * (1 - 0.85 * v)); img.data[i + 2] = Math.round(255 * (1 - 0.9 * v));
          img.data[i + 3] = 255;
        }
      }
      ctx.putImageData(img, 0, 0);
      gs.fieldImg = c;
    }).catch((e) => console.warn("field not loaded", e));
  }

  // ------------------------------------------------------------------ map
  function drawMap(s) {
    const cv = $("map"), ctx = cv.getContext("2d");
    const [x0, x1, y0, y1] = s.extent_m;
    const pad = 24, W = cv.width - 2 * pad, H = cv.height - 2 * pad;
    const sc = Math.min(W / (x1 - x0), H / (y1 - y0));
    const X = (x) => pad + (x - x0) * sc, Y = (y) => cv.height - pad - (y - y0) * sc;
    ctx.clearRect(0, 0, cv.width, cv.height);
    if (gs.fieldImg && gs.field.extent_m) {
      const e = gs.field.extent_m;
      ctx.imageSmoothingEnabled = true;
      ctx.drawImage(gs.fieldImg, X(e[0]), Y(e[3]), (e[1] - e[0]) * sc, (e[3] - e[2]) * sc);
    }
    ctx.strokeStyle = "#99a"; ctx.lineWidth = 1; ctx.strokeRect(X(x0), Y(y1), (x1 - x0) * sc, (y1 - y0) * sc);
    ctx.fillStyle = "#667"; ctx.font = "10px sans-serif";
    for (let t = x0; t <= x1 + 1e-9; t += 50) { ctx.fillText(String(t), X(t) - 6, cv.height - 8); }
    for (let t = y0; t <= y1 + 1e-9; t += 50) { ctx.fillText(String(t), 2, Y(t) + 3); }
    for (const a of s.agents) {            // samples, sized by weight
      if (!a.samples) continue;
      ctx.fillStyle = color(a.sysid) + "aa";
      const n = a.samples.length;
      for (let k = 0; k < n; k++) {
        const p = a.samples[k], w = a.weights[k] * n;
        ctx.beginPath(); ctx.arc(X(p[0]), Y(p[1]), Math.min(5, 0.8 + 1.4 * Math.sqrt(w)), 0, 2 * Math.PI); ctx.fill();
      }
    }
    const km = s.kernel_map;               // kernel mission: the ground station's fused map, sized by weight
    gs.kernelPoints = 0;
    if (km && km.points) {
      ctx.fillStyle = "#111111d0";
      const n = km.points.length;
      for (let k = 0; k < n; k++) {
        const p = km.points[k], w = km.weights[k] * n;
        ctx.beginPath(); ctx.arc(X(p[0]), Y(p[1]), Math.min(5, 0.8 + 1.4 * Math.sqrt(w)), 0, 2 * Math.PI); ctx.fill();
      }
      gs.kernelPoints = n;
    }
    const pos = {};
    for (const v of s.vehicles) { if (v.pos_m[0] !== null) pos[v.sysid] = v.pos_m; }
    ctx.strokeStyle = "#555"; ctx.setLineDash([4, 3]); ctx.lineWidth = 1.2;
    for (const [a, b] of s.links) {
      if (!pos[a] || !pos[b]) continue;
      ctx.beginPath(); ctx.moveTo(X(pos[a][0]), Y(pos[a][1])); ctx.lineTo(X(pos[b][0]), Y(pos[b][1])); ctx.stroke();
    }
    ctx.setLineDash([]);
    for (const v of s.vehicles) {
      if (v.trail.length > 1) {
        ctx.strokeStyle = color(v.sysid); ctx.lineWidth = 1.2; ctx.beginPath();
        ctx.moveTo(X(v.trail[0][0]), Y(v.trail[0][1]));
        for (const p of v.trail) ctx.lineTo(X(p[0]), Y(p[1]));
        ctx.stroke();
      }
      const p = pos[v.sysid];
      if (!p) continue;
      const px = X(p[0]), py = Y(p[1]);
      gs.markers[v.sysid] = [px, py];
      ctx.strokeStyle = "#333"; ctx.beginPath(); ctx.arc(px, py, s.r_c_m * sc, 0, 2 * Math.PI); ctx.globalAlpha = 0.25; ctx.stroke(); ctx.globalAlpha = 1;
      ctx.fillStyle = v.stale ? "#999" : color(v.sysid); ctx.strokeStyle = "#000";
      ctx.fillRect(px - 6, py - 6, 12, 12); ctx.strokeRect(px - 6, py - 6, 12, 12);
      ctx.fillStyle = "#000"; ctx.font = "bold 11px sans-serif"; ctx.fillText(String(v.sysid), px + 8, py - 6);
    }
  }

  // ------------------------------------------------------------------ charts
  function chart(id, series, opts) {
    const cv = $(id), ctx = cv.getContext("2d");
    const L = 42, R = 8, T = 8, B = 20, W = cv.width - L - R, H = cv.height - T - B;
    ctx.clearRect(0, 0, cv.width, cv.height);
    let tmax = 1, vmax = opts.vmax || 0;
    for (const sr of series) for (const [t, v] of sr.pts) { if (v === null) continue; tmax = Math.max(tmax, t); if (!opts.vmax) vmax = Math.max(vmax, v); }
    if (vmax <= 0) vmax = 1;
    const X = (t) => L + (t / tmax) * W, Y = (v) => T + H - (v / vmax) * H;
    ctx.strokeStyle = "#ccc"; ctx.strokeRect(L, T, W, H);
    ctx.fillStyle = "#666"; ctx.font = "10px sans-serif";
    ctx.fillText(fmt(vmax, vmax < 10 ? 2 : 0), 2, T + 8); ctx.fillText("0", 2, T + H);
    ctx.fillText(fmt(tmax, 0) + (opts.xunit || " s"), L + W - 40, cv.height - 5);
    for (const sr of series) {
      const pts = sr.pts.filter((p) => p[1] !== null);
      if (!pts.length) continue;
      ctx.strokeStyle = sr.color; ctx.lineWidth = sr.width || 1.2; ctx.beginPath();
      pts.forEach(([t, v], i) => (i ? ctx.lineTo(X(t), Y(v)) : ctx.moveTo(X(t), Y(v))));
      ctx.stroke();
      if (pts.length === 1) { ctx.fillStyle = sr.color; ctx.fillRect(X(pts[0][0]) - 2, Y(pts[0][1]) - 2, 4, 4); }
    }
    let ly = T + 10;
    for (const sr of series) { if (!sr.label) continue; ctx.fillStyle = sr.color; ctx.fillText(sr.label, L + 6, ly); ly += 11; }
  }

  function drawCharts(s) {
    const t = s.series.t_s;
    const zip = (vals) => t.map((tt, i) => [tt, vals[i]]);
    const w2 = [{ label: "team map", color: "#000", width: 2, pts: zip(s.series.w2_map) },
                { label: "coverage", color: "#888", pts: zip(s.series.w2_coverage) }];
    for (const [sid, pts] of Object.entries(s.w2_agents)) w2.push({ label: "agent " + sid, color: color(Number(sid)), pts: pts });
    gs.w2Points = s.series.w2_map.filter((v) => v !== null).length;
    chart("chart-w2", w2, {});
    chart("chart-cov", [{ label: "mean mission progress", color: "#2e7d32", width: 2, pts: zip(s.series.coverage_progress) }], { vmax: 1 });
    const loss = s.agents.filter((a) => a.loss_series.length).map((a) => ({ label: "agent " + a.sysid, color: color(a.sysid), pts: a.loss_series }));
    chart("chart-loss", loss, { xunit: " step" });
  }

  // ------------------------------------------------------------------ table
  function cell(tr, cls, text, title) {
    const td = document.createElement("td"); if (cls) td.className = cls; td.textContent = text; if (title) td.title = title; tr.appendChild(td); return td;
  }

  function drawTable(s) {
    const body = document.querySelector("#vehicles tbody");
    const agents = {}; for (const a of s.agents) agents[a.sysid] = a;
    const ids = new Set(s.vehicles.map((v) => v.sysid)); for (const a of s.agents) ids.add(a.sysid);
    const rows = [];
    for (const sysid of [...ids].sort((a, b) => a - b)) {
      const v = s.vehicles.find((x) => x.sysid === sysid), a = agents[sysid];
      const tr = document.createElement("tr"); tr.id = "veh-row-" + sysid; tr.dataset.sysid = sysid;
      if (!v || v.stale) tr.classList.add("stale");
      const sw = cell(tr, "", String(sysid)); sw.style.borderLeft = "6px solid " + color(sysid);
      cell(tr, "hb", v ? fmt(v.hb_age_s, 1) + " s" + (v.stale ? " STALE" : "") : "no MAVLink");
      cell(tr, "mode", v ? v.mode : "-");
      cell(tr, "armed", v ? (v.armed ? "ARMED" : "disarmed") : "-");
      cell(tr, "landed", v ? v.landed : "-");
      cell(tr, "batt", v && v.battery_pct !== null ? fmt(v.battery_pct, 0) + " %" : "-");
      cell(tr, "pos", v ? v.pos_m.map((c) => fmt(c, 1)).join(", ") : "-");
      cell(tr, "vel", v ? v.vel_m_s.slice(0, 2).map((c) => fmt(c, 1)).join(", ") : "-");
      const ag = cell(tr, "agent " + (a && a.alive ? "up" : "down"), a ? (a.alive ? "up " : "DOWN ") + a.state : "-");
      if (a) ag.title = "peers " + a.peers + ", merges " + a.merges + ", dropped " + a.dropped + ", map " + a.map_size;
      cell(tr, "step", a && a.steps_total ? a.step + "/" + a.steps_total : "-");
      const st = v && v.statustext.length ? v.statustext[v.statustext.length - 1] : null;
      const stc = cell(tr, "st" + (st ? " sev" + st.severity : ""), st ? st.name + ": " + st.text : "", v ? v.statustext.map((x) => x.name + ": " + x.text).join("\n") : "");
      stc.dataset.severity = st ? st.severity : "";
      cell(tr, "ack", v ? v.last_ack : "");
      const tdc = document.createElement("td");
      for (const act of ["hold", "rtl", "land"]) {
        const b = document.createElement("button"); b.className = "small cmd" + (act === "land" ? " danger" : "");
        b.textContent = act; b.dataset.action = act; b.dataset.sysid = sysid; b.disabled = !canCommand(s) || !v;
        tdc.appendChild(b);
      }
      tr.appendChild(tdc);
      rows.push(tr);
    }
    body.replaceChildren(...rows);
  }

  function drawAlerts(s) {
    const ul = $("alerts");
    const items = s.alerts.slice().reverse().map((al) => {
      const li = document.createElement("li"); li.className = al.level;
      li.textContent = "t=" + fmt(al.sim_time_s, 1) + " s  " + al.source + ": " + al.text; return li;
    });
    ul.replaceChildren(...items);
  }

  function drawHeader(s) {
    $("simtime").textContent = fmt(s.sim_time_s, 1) + " s";
    $("speedup").textContent = s.speedup_held === null || s.speedup_held === undefined ? "-" : fmt(s.speedup_held, 1) + "\u00d7";
    $("clockmode").textContent = s.lockstep === true ? "lockstep" : s.lockstep === false ? "real time" : "clock ?";
    $("clockmode").className = "pill " + (s.lockstep === true ? "ok" : "");
    $("nveh").textContent = String(s.vehicles.length);
    $("nagents").textContent = s.agents.filter((a) => a.alive).length + "/" + s.agents.length;
    const w = s.series.w2_map.filter((v) => v !== null);
    $("w2team").textContent = w.length ? fmt(w[w.length - 1], 2) + " m" : "-";
    $("coverage").textContent = fmt(100 * s.coverage_progress, 0) + " %";
    const km = s.kernel_map;
    $("maplayer").textContent = km ? "kernel fusion of agents " + km.map_origins.join(", ") + " at t=" + fmt(km.map_t_s, 0) + " s"
      : (s.agents.some((a) => a.samples) ? "agents' samples" : "-");
    for (const b of document.querySelectorAll("header button.cmd")) b.disabled = !canCommand(s);
  }

  function render(s) {
    gs.last = s; gs.snapshots += 1;
    drawHeader(s); drawTable(s); drawMap(s); drawCharts(s); drawAlerts(s);
  }

  // ------------------------------------------------------------------ commands (with confirmation)
  let pending = null;
  function askConfirm(action, sysid) {
    pending = { action: action, sysid: sysid };
    const who = sysid === 0 ? "ALL vehicles" : "vehicle " + sysid;
    $("confirm-text").textContent = "Send " + action.toUpperCase() + " to " + who + "?";
    $("confirm").classList.remove("hidden");
    $("confirm-yes").focus();
  }
  function closeConfirm() { pending = null; $("confirm").classList.add("hidden"); }
  document.addEventListener("click", (ev) => {
    const b = ev.target.closest("button.cmd");
    if (b && !b.disabled) askConfirm(b.dataset.action, Number(b.dataset.sysid));
  });
  $("confirm-no").addEventListener("click", closeConfirm);
  $("confirm-yes").addEventListener("click", () => {
    if (!pending) return;
    const req = pending; closeConfirm();
    fetch("/api/command", { method: "POST", headers: { "Content-Type": "application/json", "X-D2OC-Token": token },
                           body: JSON.stringify(req), credentials: "same-origin" })
      .then((r) => r.json()).then((res) => { gs.commandsSent.push({ req: req, res: res }); if (!res.ok) console.warn("command refused:", res.error); })
      .catch((e) => console.warn("command failed", e));
  });
  document.addEventListener("keydown", (ev) => { if (ev.key === "Escape") closeConfirm(); });

  // ------------------------------------------------------------------ stream
  function connect() {
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
    ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "pill ok"; };
    ws.onmessage = (ev) => { try { render(JSON.parse(ev.data)); } catch (e) { console.error("render failed", e); } };
    ws.onclose = () => { $("conn").textContent = "disconnected"; $("conn").className = "pill bad"; setTimeout(connect, 1000); };
    ws.onerror = () => ws.close();
  }
  loadField();
  connect();
})();
