// midspan status page: reads /api/series once, then follows /api/events (server-sent events).
// Read-only: it only ever GETs. Fields the box does not send (deflection_m before the
// datum exists, mode damping before the mode identifier gives it) are simply not shown.
"use strict";

const GPS_UNIX_OFFSET_S = 315964800; // 1980-01-06 minus 1970-01-01, s (GPS time has no leap seconds)
const COLUMNS = ["height_m", "deflection_m", "dynamic_m", "long_period_m"];
const $ = (id) => document.getElementById(id);

const state = {
  leap_s: 18, history_s: 300, seq: 0,
  t: [], cols: Object.fromEntries(COLUMNS.map((c) => [c, []])),
  plot: null, plotMode: null, spectrumPlot: null, modes: [], spectrum: null,
};
window.midspan = state; // (the browser tests read the plot's data from here)

// ---------------------------------------------------------------- formatting
const fin = (x) => typeof x === "number" && isFinite(x);
const fmt = (x, scale, digits) => (fin(x) ? (x * scale).toFixed(digits) : "–");
const bytes = (n) => {
  if (!fin(n)) return "–";
  const u = ["B", "kB", "MB", "GB", "TB"];
  let i = 0;
  while (n >= 1000 && i < u.length - 1) { n /= 1000; i++; }
  return `${n.toFixed(i ? 1 : 0)} ${u[i]}`;
};
const duration = (s) => {
  if (!fin(s)) return "–";
  const d = Math.floor(s / 86400), h = Math.floor(s / 3600) % 24, m = Math.floor(s / 60) % 60;
  return d ? `${d} d ${h} h` : h ? `${h} h ${m} min` : m ? `${m} min ${Math.floor(s % 60)} s` : `${Math.floor(s)} s`;
};
const unixS = (t_gps_ns) => t_gps_ns / 1e9 + GPS_UNIX_OFFSET_S - state.leap_s;
const utc = (t_gps_ns) => new Date(unixS(t_gps_ns) * 1e3).toISOString().replace("T", " ").replace("Z", " UTC");
const setText = (id, text) => { const e = $(id); if (e && e.textContent !== text) e.textContent = text; };
const setPill = (id, text, cls) => { const e = $(id); e.textContent = text; e.className = `pill ${cls}`; };
const el = (tag, cls, text) => {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
};

// ---------------------------------------------------------------- the deflection plot
function plotSize(id, h) {
  const w = $(id).clientWidth || 600;
  return { width: w, height: Math.max(180, Math.min(h, Math.round(w * 0.45))) };
}

function hasDeflection() { return state.cols.deflection_m.some(fin); }

function plotData() {
  const x = state.t.map(unixS);
  const dyn = state.cols.dynamic_m.map((v) => (fin(v) ? v * 1e3 : null));
  if (hasDeflection()) {
    return [x, state.cols.deflection_m.map((v) => (fin(v) ? v * 1e3 : null)), dyn];
  }
  // no datum on the box yet: the height's change from the first value plotted
  const ref = state.cols.height_m.find(fin);
  state.heightRef = ref;
  return [x, state.cols.height_m.map((v) => (fin(v) && fin(ref) ? (v - ref) * 1e3 : null)), dyn];
}

function makePlot() {
  const mode = hasDeflection() ? "deflection" : "height";
  if (state.plot && state.plotMode === mode) return;
  if (state.plot) state.plot.destroy();
  state.plotMode = mode;
  const first = mode === "deflection" ? "deflection" : "height change";
  setText("plot-title", mode === "deflection" ? "Deflection from the datum" : "Height and dynamic deflection");
  state.plot = new uPlot({
    ...plotSize("plot", 300),
    cursor: { drag: { x: false, y: false } },
    legend: { live: false },
    scales: { x: { time: true } },
    axes: [{}, { label: "mm", size: 56 }],
    series: [
      { value: (u, v) => (v == null ? "–" : new Date(v * 1e3).toISOString().slice(11, 19)) },
      { label: first, stroke: "#1565c0", width: 1.5, value: (u, v) => (v == null ? "–" : v.toFixed(2) + " mm") },
      { label: "dynamic", stroke: "#e65100", width: 1, value: (u, v) => (v == null ? "–" : v.toFixed(2) + " mm") },
    ],
  }, plotData(), $("plot"));
}

function appendSeries(s) {
  if (!s || !s.t_gps_ns) return;
  state.seq = s.seq;
  for (let i = 0; i < s.t_gps_ns.length; i++) {
    state.t.push(s.t_gps_ns[i]);
    for (const c of COLUMNS) state.cols[c].push(s[c] ? s[c][i] : null);
  }
  // keep what the box keeps: its last history_s
  const last = state.t.length ? state.t[state.t.length - 1] : 0;
  let cut = 0;
  while (cut < state.t.length && last - state.t[cut] > state.history_s * 1e9) cut++;
  if (cut) {
    state.t.splice(0, cut);
    for (const c of COLUMNS) state.cols[c].splice(0, cut);
  }
  makePlot();
  state.plot.setData(plotData());
  setText("plot-note", hasDeflection()
    ? `last ${duration(state.history_s)}, ${state.t.length} points`
    : (fin(state.heightRef)
      ? `no datum set yet: height relative to ${state.heightRef.toFixed(4)} m (first value plotted); `
        + `last ${duration(state.history_s)}, ${state.t.length} points`
      : "waiting for the first fused height"));
}

// ---------------------------------------------------------------- spectrum and modes
function modeLines(u) {
  const ctx = u.ctx;
  ctx.save();
  ctx.strokeStyle = "rgba(198,40,40,.7)";
  ctx.setLineDash([4, 4]);
  ctx.lineWidth = 1;
  ctx.fillStyle = "rgba(198,40,40,.9)";
  ctx.font = `${Math.round(11 * devicePixelRatio)}px system-ui, sans-serif`;
  state.modes.forEach((m, i) => {
    const x = u.valToPos(m.freq_hz, "x", true);
    if (x < u.bbox.left || x > u.bbox.left + u.bbox.width) return;
    ctx.beginPath();
    ctx.moveTo(x, u.bbox.top);
    ctx.lineTo(x, u.bbox.top + u.bbox.height);
    ctx.stroke();
    ctx.fillText(String(i + 1), x + 3 * devicePixelRatio, u.bbox.top + 12 * devicePixelRatio);
  });
  ctx.restore();
}

function showSpectrum(sp) {
  if (!sp || !sp.freq_hz) return;
  state.spectrum = sp;
  // amplitude spectral density in mm/sqrt(Hz): the square root of the PSD (m^2/Hz)
  const f = [], a = [];
  for (let i = 1; i < sp.freq_hz.length; i++) {
    const p = sp.psd_m2_per_hz[i];
    if (fin(p) && p > 0) { f.push(sp.freq_hz[i]); a.push(Math.sqrt(p) * 1e3); }
  }
  const data = [f, a];
  if (!state.spectrumPlot) {
    state.spectrumPlot = new uPlot({
      ...plotSize("spectrum", 260),
      cursor: { drag: { x: false, y: false } },
      // up to past the highest mode (the band above holds only noise), at least 12 Hz
      scales: { x: { time: false, range: (u, lo, hi) => [0, Math.min(hi, Math.max(12,
        1.5 * Math.max(0, ...state.modes.map((m) => m.freq_hz))))] }, y: { distr: 3 } },
      legend: { show: false },
      axes: [{ label: "frequency (Hz)" }, { label: "mm/√Hz", size: 64 }],
      series: [{ value: (u, v) => (v == null ? "–" : v.toFixed(3) + " Hz") },
        { label: "height ASD", stroke: "#1565c0", width: 1, value: (u, v) => (v == null ? "–" : v.toPrecision(3)) }],
      hooks: { draw: [modeLines] },
    }, data, $("spectrum"));
  } else {
    state.spectrumPlot.setData(data);
  }
}

function dampingText(md) {
  if (!fin(md.damping)) return "–";
  if (fin(md.floor) && md.damping < md.floor) return `< ${(md.floor * 100).toFixed(2)} %`;
  return `${(md.damping * 100).toFixed(2)} %`;
}

function showModes(m) {
  const body = $("modes");
  body.replaceChildren();
  if (!m || !m.freq_hz) {
    const tr = el("tr");
    tr.appendChild(Object.assign(el("td", "", "no modes yet (the first search runs once the window has 16 s)"), { colSpan: 5 }));
    body.appendChild(tr);
    return;
  }
  // damping per mode, when the box sends it (a list named "damping..." other than its sigma and
  // floor); below the floor its window resolves (damping_floor) it is shown as that bound
  const dkey = Object.keys(m).find((k) => k.startsWith("damping") && Array.isArray(m[k]) &&
    !k.endsWith("_std") && k !== "damping_floor");
  $("modes").closest("table").classList.toggle("has-damping", !!dkey);
  const floor = Array.isArray(m.damping_floor) ? m.damping_floor : [];
  state.modes = m.freq_hz.map((f, i) => ({ freq_hz: f, amplitude_m: m.amplitude_m[i], snr_db: m.snr_db[i],
    damping: dkey ? m[dkey][i] : null, floor: floor[i] }));
  setText("modes-window", fin(m.window_s) ? `(last ${duration(m.window_s)})` : "");
  state.modes.forEach((md, i) => {
    const tr = el("tr");
    tr.append(el("td", "", String(i + 1)), el("td", "", `${fmt(md.freq_hz, 1, 3)} Hz`),
      el("td", "", `${fmt(md.amplitude_m, 1e3, 2)} mm`), el("td", "", `${fmt(md.snr_db, 1, 0)} dB`),
      el("td", "damping", dampingText(md)));
    body.appendChild(tr);
  });
  if (!state.modes.length) {
    const tr = el("tr");
    tr.appendChild(Object.assign(el("td", "", "no mode above the noise"), { colSpan: 5 }));
    body.appendChild(tr);
  }
  if (state.spectrumPlot && state.spectrum) showSpectrum(state.spectrum); // (rescaled to the modes)
}

// ---------------------------------------------------------------- status
function showStatus(st) {
  state.history_s = st.history_s || state.history_s;
  if (st.health && fin(st.health.leap_s)) state.leap_s = st.health.leap_s;
  setText("box-id", st.box_id || "");
  const badge = $("state");
  badge.textContent = st.state;
  badge.className = `badge ${st.state}`;
  const s = st.snapshot;
  const ep = $("epoch");
  if (s.t_gps_ns) {
    ep.dataset.tGpsNs = s.t_gps_ns_str; // (exact: the number has lost its last digits here)
    setText("epoch", `${utc(s.t_gps_ns)} · software ${s.software_version}`);
  }
  document.body.classList.toggle("has-deflection", "deflection_m" in s);
  setText("v-height_m", fmt(s.height_m, 1, 4));
  // the box sends deflection_m always; NaN (null here) until a datum exists (docs/datum.md)
  if ("deflection_m" in s) setText("v-deflection_m", fin(s.deflection_m) ? fmt(s.deflection_m, 1e3, 2) : "no datum");
  setText("v-dynamic_m", fmt(s.dynamic_m, 1e3, 2));
  setText("v-long_period_m", fmt(s.long_period_m, 1, 4));
  setText("v-rms_m", fmt(s.rms_m, 1e3, 2));
  setText("v-p2p_m", fmt(s.p2p_m, 1e3, 2));
  setText("v-window_s", fin(s.window_s) ? `(${s.window_s.toFixed(0)} s)` : "");
  setText("v-sigma_m", fmt(s.sigma_m, 1e3, 1));
  setText("v-vel_mps", fmt(s.vel_mps, 1e3, 1));
  const fixCls = s.fix_type === "rtk_fixed" ? "ok" : s.fix_type === "none" ? "failed" : "degraded";
  setPill("v-fix_type", s.fix_type.replace("_", " "), fixCls);
  setText("v-num_sats", s.num_sats ? `${s.num_sats} satellites` : "");
  setText("v-gnss_age_ms", fmt(s.gnss_age_ms, 1e-3, 1));
  // 2^32-1: the receiver reports no corrections (none, or older than its timeout)
  setText("v-correction_age_ms", s.correction_age_ms >= 4294967295 ? "none" : `${fmt(s.correction_age_ms, 1e-3, 1)} s`);
  setPill("v-pps_state", s.pps_state, s.pps_state === "locked" ? "ok" : s.pps_state === "unlocked" ? "failed" : "degraded");
  setText("v-timesync_uncertainty_ns", fmt(s.timesync_uncertainty_ns, 1e-3, 1));
  setText("v-sample_count", String(s.sample_count));
  setText("v-gap_count", String(s.gap_count));
  setText("v-uptime_s", duration(s.uptime_s));
  showDevices(st.devices || {});
  showAlarms(s.alarms, st.health ? st.health.alarms : null);
  showRecording(st.recording);
  showArchive(s, (st.devices || {}).archive);
  const modesKey = st.modes ? st.modes.t_gps_ns : null;
  if (modesKey !== state.modesKey) { state.modesKey = modesKey; showModes(st.modes); }
}

function showDevices(devices) {
  const body = $("devices");
  const names = Object.keys(devices).sort();
  body.replaceChildren(...names.map((name) => {
    const d = devices[name];
    const tr = el("tr");
    tr.id = `dev-${name}`;
    tr.dataset.state = d.state;
    const st = el("td");
    st.appendChild(el("span", `pill ${d.state}`, d.state));
    tr.append(el("td", "name", name), st, el("td", "reason", d.reason || ""));
    return tr;
  }));
}

function showAlarms(a, withLimits) {
  const ul = $("alarms");
  if (!a) return;
  const lim = withLimits || {};
  const rows = [
    ["dynamic", a.dynamic.active, `peak ${fmt(a.dynamic.peak_m, 1e3, 1)} mm`
      + (lim.dynamic && fin(lim.dynamic.limit_m) ? ` / limit ${fmt(lim.dynamic.limit_m, 1e3, 0)} mm` : "")],
    ["long-period", a.long_period.active, `${fmt(a.long_period.abs_m, 1e3, 1)} mm`
      + (lim.long_period && fin(lim.long_period.limit_m) ? ` / limit ${fmt(lim.long_period.limit_m, 1e3, 0)} mm` : "")],
    ["frequency shift", a.freq_shift.active, `${fmt(a.freq_shift.shift_pct, 1, 1)} %`
      + (lim.freq_shift && fin(lim.freq_shift.limit_pct) ? ` / limit ${fmt(lim.freq_shift.limit_pct, 1, 0)} %` : "")],
  ];
  ul.replaceChildren(...rows.map(([name, on, metric]) => {
    const li = el("li");
    li.dataset.alarm = name;
    li.dataset.active = String(on);
    const left = el("span");
    left.append(el("span", `pill ${on ? "failed" : "ok"}`, on ? "ALARM" : "clear"), " ", name);
    li.append(left, el("span", "metric", metric));
    return li;
  }));
}

function showRecording(r) {
  if (!r) return;
  setText("rec-dir", r.dir);
  setText("disk-free", bytes(r.free_bytes));
  setText("disk-total", bytes(r.total_bytes));
  const bar = $("disk-bar");
  if (fin(r.free_bytes) && fin(r.total_bytes) && r.total_bytes > 0) {
    const used = 1 - r.free_bytes / r.total_bytes;
    bar.style.width = `${(used * 100).toFixed(1)}%`;
    bar.classList.toggle("low", used > 0.9);
  }
  const items = [];
  if (r.current) items.push([r.current, true]);
  for (const f of r.finished) items.push([f, false]);
  $("files").replaceChildren(...items.map(([f, cur]) => {
    const li = el("li", cur ? "current" : "");
    li.append((cur ? "● " : "") + f.path.split("/").pop() + " ", el("span", "size", bytes(f.bytes)));
    li.title = f.path;
    return li;
  }));
  if (!items.length) $("files").replaceChildren(el("li", "", "no file open"));
}

// the archive's backlog (docs/archive.md): from the snapshot (what Modbus and MQTT carry), with
// the reason of a failing upload from its /health entry
function showArchive(s, dev) {
  const e = $("archive-line");
  if (!e || !s) return;
  if (!s.archive_state) { setText("archive-line", "archive: not configured"); e.className = "archive"; return; }
  const at = (t) => new Date(t * 1e3).toISOString().slice(0, 16).replace("T", " ") + " UTC";
  const n = s.archive_files_waiting;
  const parts = [`archive: ${n} file${n === 1 ? "" : "s"} (${bytes(s.archive_bytes_waiting)}) waiting`];
  if (s.archive_oldest_waiting_utc_s) parts.push(`oldest from ${at(s.archive_oldest_waiting_utc_s)}`);
  parts.push(s.archive_last_success_utc_s ? `last shipped ${at(s.archive_last_success_utc_s)}` : "nothing shipped yet");
  if (s.archive_lost_unshipped) parts.push(`${s.archive_lost_unshipped} deleted unshipped at the disk floor`);
  if (s.archive_state === 2) parts.push(`failing: ${dev && dev.reason ? dev.reason : "see /health"}`);
  setText("archive-line", parts.join(" · "));
  e.className = s.archive_state === 2 || s.archive_lost_unshipped ? "archive degraded" : "archive";
}

// ---------------------------------------------------------------- wiring
function connect() {
  const es = new EventSource("/api/events");
  es.addEventListener("open", () => { $("link").className = "link up"; $("link").textContent = "live"; });
  es.addEventListener("error", () => { $("link").className = "link down"; $("link").textContent = "reconnecting"; });
  es.addEventListener("update", (ev) => {
    const msg = JSON.parse(ev.data);
    showStatus(msg.status);
    // the stream's first update repeats the history fetched at load: keep only what is new
    const s = msg.series;
    if (s && s.seq > state.seq) {
      const n = Math.min(s.t_gps_ns.length, s.seq - state.seq);
      const from = s.t_gps_ns.length - n;
      const part = { seq: s.seq, t_gps_ns: s.t_gps_ns.slice(from) };
      for (const c of COLUMNS) part[c] = s[c] ? s[c].slice(from) : null;
      appendSeries(part);
    }
  });
  es.addEventListener("spectrum", (ev) => showSpectrum(JSON.parse(ev.data)));
}

async function start() {
  try {
    const st = await (await fetch("/api/status")).json();
    showStatus(st);
    appendSeries(await (await fetch("/api/series")).json());
  } catch (e) {
    setText("plot-note", `could not read the box: ${e}`);
  }
  connect();
  window.addEventListener("resize", () => {
    if (state.plot) state.plot.setSize(plotSize("plot", 300));
    if (state.spectrumPlot) state.spectrumPlot.setSize(plotSize("spectrum", 260));
  });
}
start();
