// One recorded session: its gait measures, the peak-error report (raw and delivered) with
// gait-cycle curves over the normative band, the per-stride table, the gain timeline, the audit
// trail in sentences, the clinical documentation and sign-off, and CSV / clinical PDF exports.
/* global uPlot */
import { get } from "../api.js";
import { h, fmt, fmtTime } from "../dom.js";
import { toPercent } from "../assistance.js";
import { currentUser, canControl } from "../session_user.js";
import { documentationPanel } from "../documentation_panel.js";
import { SessionStatus } from "../vocabulary.js";

const SVG_NS = "http://www.w3.org/2000/svg";

function svg(tag, attrs = {}, text) {
  const el = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, String(v));
  if (text !== undefined) el.textContent = text;
  return el;
}

const plus = (a, b) => a.map((v, i) => (v === null || b[i] === null ? null : v + b[i]));
const minus = (a, b) => a.map((v, i) => (v === null || b[i] === null ? null : v - b[i]));

/** Gait-cycle mean ± SD of estimate and ground truth over the normative band (uPlot bands). */
function gaitCycleChart(mount, gc, band) {
  const pct = gc.pct;
  const at = (arr) => pct.map((p) => interpolate(band.pct, arr, p));
  const series = [{}];
  const data = [pct];
  const bands = [];
  const add = (values, opts) => {
    data.push(values);
    series.push({ points: { show: false }, ...opts });
    return series.length - 1;
  };
  if (band) {
    const m = at(band.mean);
    const s = at(band.sd);
    const hi = add(plus(m, s), { label: "Normative +1 SD", stroke: "rgba(13,107,47,0.5)", width: 1 });
    const lo = add(minus(m, s), { label: "Normative −1 SD", stroke: "rgba(13,107,47,0.5)", width: 1 });
    add(m, { label: `Normative mean (${fmt(band.speed_mps, 2)} m/s)`, stroke: "#0d6b2f", width: 2, dash: [2, 4] });
    bands.push({ series: [hi, lo], fill: "rgba(13,107,47,0.12)" });
  }
  const gtHi = add(plus(gc.gt_mean, gc.gt_sd), { label: "GT +1 SD", stroke: "rgba(17,20,24,0.35)", width: 1 });
  const gtLo = add(minus(gc.gt_mean, gc.gt_sd), { label: "GT −1 SD", stroke: "rgba(17,20,24,0.35)", width: 1 });
  add(gc.gt_mean, { label: "Ground truth mean", stroke: "#111418", width: 2.5, dash: [8, 5] });
  const esHi = add(plus(gc.est_mean, gc.est_sd), { label: "Est. +1 SD", stroke: "rgba(11,79,168,0.35)", width: 1 });
  const esLo = add(minus(gc.est_mean, gc.est_sd), { label: "Est. −1 SD", stroke: "rgba(11,79,168,0.35)", width: 1 });
  add(gc.est_mean, { label: "Estimate mean", stroke: "#0b4fa8", width: 3 });
  bands.push({ series: [gtHi, gtLo], fill: "rgba(17,20,24,0.10)" }, { series: [esHi, esLo], fill: "rgba(11,79,168,0.14)" });
  return new uPlot(
    {
      width: Math.max(400, mount.clientWidth - 8),
      height: 300,
      cursor: { show: false },
      legend: { show: false },
      scales: { x: { time: false, range: [0, 100] } },
      axes: [
        { label: "gait cycle (%)", size: 40, font: "14px system-ui", labelFont: "700 14px system-ui" },
        { label: "ankle moment (Nm/kg)", size: 60, font: "14px system-ui", labelFont: "700 14px system-ui" },
      ],
      series,
      bands,
    },
    data,
    mount,
  );
}

function interpolate(xs, ys, x) {
  if (x <= xs[0]) return ys[0];
  for (let i = 1; i < xs.length; i += 1) {
    if (x <= xs[i]) {
      const t = (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
      return ys[i - 1] + t * (ys[i] - ys[i - 1]);
    }
  }
  return ys[ys.length - 1];
}

/** Paper-style peak-error figure: mean |error| bars with SD whiskers and the signed bias marked. */
function peakErrorFigure(peaks) {
  const groups = [
    ["Magnitude error (Nm/kg)", [["DF", peaks.df_magnitude_error], ["PF", peaks.pf_magnitude_error]], 2],
    ["Timing error (% gait cycle)", [["DF", peaks.df_timing_error], ["PF", peaks.pf_timing_error]], 1],
  ];
  const W = 250;
  const H = 230;
  const root = svg("svg", { viewBox: `0 0 ${W * 2 + 20} ${H}`, width: "100%", role: "img", class: "peak-bars", "aria-label": "Peak errors: mean absolute error with SD whiskers; diamond marks the signed bias" });
  groups.forEach(([title, bars, digits], g) => {
    const x0 = g * (W + 20);
    const top = 30;
    const bottom = H - 36;
    const vmax = Math.max(1e-6, ...bars.map(([, e]) => (e ? (e.mean || 0) + (e.sd || 0) : 0), ...bars.map(([, e]) => Math.abs(e?.bias || 0)))) * 1.15;
    const y = (v) => bottom - ((v) / vmax) * (bottom - top);
    root.append(svg("text", { x: x0 + W / 2, y: 16, "text-anchor": "middle", "font-weight": 700 }, title));
    root.append(svg("line", { x1: x0 + 30, x2: x0 + W - 10, y1: bottom, y2: bottom, stroke: "#111418" }));
    bars.forEach(([label, e], i) => {
      const cx = x0 + 70 + i * 110;
      if (!e || e.mean === null) {
        root.append(svg("text", { x: cx, y: bottom - 8, "text-anchor": "middle" }, "n/a"));
      } else {
        root.append(svg("rect", { x: cx - 28, y: y(e.mean), width: 56, height: bottom - y(e.mean), fill: label === "DF" ? "#7fa7d9" : "#0b4fa8", stroke: "#111418" }));
        const sdTop = y(e.mean + (e.sd || 0));
        root.append(svg("line", { x1: cx, x2: cx, y1: y(e.mean), y2: sdTop, stroke: "#111418", "stroke-width": 2 }));
        root.append(svg("line", { x1: cx - 10, x2: cx + 10, y1: sdTop, y2: sdTop, stroke: "#111418", "stroke-width": 2 }));
        if (e.bias !== null && e.bias !== undefined) {
          const by = y(Math.abs(e.bias));
          root.append(svg("path", { d: `M ${cx + 40} ${by - 6} l 6 6 l -6 6 l -6 -6 z`, fill: e.bias >= 0 ? "#b34700" : "#ffffff", stroke: "#b34700", "stroke-width": 2 }));
        }
        root.append(svg("text", { x: cx, y: sdTop - 6, "text-anchor": "middle" }, `${fmt(e.mean, digits)} ± ${fmt(e.sd, digits)}`));
      }
      root.append(svg("text", { x: cx, y: bottom + 18, "text-anchor": "middle", "font-weight": 700 }, label));
    });
  });
  return root;
}

/** The four peak errors; with ``delivered`` (the filtered estimate the exo turned into torque) beside the raw ones. */
function peakTable(peaks, delivered) {
  const rows = [
    ["DF magnitude (Nm/kg)", "df_magnitude_error", 3],
    ["PF magnitude (Nm/kg)", "pf_magnitude_error", 3],
    ["DF timing (% gait cycle)", "df_timing_error", 2],
    ["PF timing (% gait cycle)", "pf_timing_error", 2],
  ];
  const stats = (e, d) => [h("td", { class: "num" }, fmt(e?.mean, d)), h("td", { class: "num" }, fmt(e?.sd, d)), h("td", { class: "num" }, fmt(e?.bias, d))];
  const heads = ["mean |error|", "SD", "bias (est − GT)"];
  const head = delivered
    ? [
        h("tr", {}, h("th", {}), h("th", { colspan: 3, scope: "colgroup" }, "Raw estimate"), h("th", { colspan: 3, scope: "colgroup" }, "Delivered (assist filter)")),
        h("tr", {}, h("th", {}, "Peak error"), ...[...heads, ...heads].map((t) => h("th", { class: "num" }, t))),
      ]
    : [h("tr", {}, h("th", {}, "Peak error"), ...heads.map((t) => h("th", { class: "num" }, t)))];
  return h(
    "table",
    { id: "peak-summary" },
    h("thead", {}, ...head),
    h(
      "tbody",
      {},
      ...rows.map(([label, key, d]) =>
        h("tr", { dataset: { peak: key } }, h("th", {}, label), ...stats(peaks[key], d), ...(delivered ? stats(delivered.peaks[key], d) : [])),
      ),
    ),
  );
}

function strideTable(strides) {
  const cell = (v, d) => h("td", { class: "num" }, fmt(v, d));
  const withDelivered = strides.some((s) => s.delivered);
  // Every header names its unit: peaks in Nm/kg, timings in % of the gait cycle.
  const heads = [
    "Stride #", "Start (s)", "Duration (s)",
    "DF peak, GT (Nm/kg)", "DF peak, est. (Nm/kg)", "DF timing, GT (% gait cycle)", "DF timing, est. (% gait cycle)",
    "PF peak, GT (Nm/kg)", "PF peak, est. (Nm/kg)", "PF timing, GT (% gait cycle)", "PF timing, est. (% gait cycle)",
  ];
  if (withDelivered) heads.push("DF peak, delivered (Nm/kg)", "DF timing, delivered (% gait cycle)", "PF peak, delivered (Nm/kg)", "PF timing, delivered (% gait cycle)");
  return h(
    "div",
    { class: "table-scroll" },
    h(
      "table",
      { id: "stride-table" },
      h("thead", {}, h("tr", {}, ...heads.map((t) => h("th", { class: "num" }, t)))),
      h(
        "tbody",
        {},
        ...strides.map((s, i) =>
          h(
            "tr",
            {},
            cell(i + 1, 0), cell(s.start_s, 2), cell(s.duration_s, 2),
            cell(s.gt?.df_peak, 2), cell(s.estimate?.df_peak, 2), cell(s.gt?.df_timing, 1), cell(s.estimate?.df_timing, 1),
            cell(s.gt?.pf_peak, 2), cell(s.estimate?.pf_peak, 2), cell(s.gt?.pf_timing, 1), cell(s.estimate?.pf_timing, 1),
            ...(withDelivered
              ? [cell(s.delivered?.df_peak, 2), cell(s.delivered?.df_timing, 1), cell(s.delivered?.pf_peak, 2), cell(s.delivered?.pf_timing, 1)]
              : []),
          ),
        ),
      ),
    ),
  );
}

/** "N strides analysed, …": every exclusion named, and the delivered metrics beside the raw ones. */
function reportCounts(report) {
  const m = report.metrics || {};
  const parts = [`${report.n_strides} strides analysed, ${report.n_excluded} excluded (implausible duration)`];
  if (report.n_invalid !== undefined) parts.push(`${report.n_invalid} excluded as invalid (ground truth not valid: gt_valid = 0 or none)`);
  let text = `${parts.join(", ")}. MAE ${fmt(m.mae, 3)} · RMSE ${fmt(m.rmse, 3)} Nm/kg · R² ${fmt(m.r2, 3)}`;
  const d = report.delivered?.metrics;
  if (d) text += `; delivered: MAE ${fmt(d.mae, 3)} · RMSE ${fmt(d.rmse, 3)} Nm/kg · R² ${fmt(d.r2, 3)}`;
  return `${text}.`;
}

/** Gain over the session, as a step line from the audit trail (creation, then every gain change). */
function gainTimeline(mount, events) {
  const t0 = events.length ? new Date(events[0].at).getTime() : 0;
  const xs = [];
  const ys = [];
  for (const e of events) {
    let value = null;
    if (e.action === "gain") value = Number(e.new_value);
    else if (e.action === "create") {
      try { value = Number(JSON.parse(e.new_value).gain_fraction); } catch { value = null; }
    }
    if (value !== null && Number.isFinite(value)) {
      xs.push((new Date(e.at).getTime() - t0) / 1000);
      ys.push(toPercent(value));
    }
  }
  if (!xs.length) {
    mount.append(h("p", { class: "muted" }, "No gain changes recorded."));
    return null;
  }
  xs.push(Math.max(xs[xs.length - 1] + 1, (new Date(events[events.length - 1].at).getTime() - t0) / 1000));
  ys.push(ys[ys.length - 1]);
  return new uPlot(
    {
      width: Math.max(400, mount.clientWidth - 8),
      height: 180,
      cursor: { show: false },
      legend: { show: false },
      scales: { x: { time: false }, y: { range: (u, min, max) => [0, Math.max(10, max * 1.2)] } },
      axes: [
        { label: "time since creation (s)", size: 40, font: "14px system-ui", labelFont: "700 14px system-ui" },
        { label: "gain (% mass)", size: 56, font: "14px system-ui", labelFont: "700 14px system-ui" },
      ],
      series: [{}, { label: "Gain target", stroke: "#b34700", width: 3, paths: uPlot.paths.stepped({ align: 1 }), points: { show: true, size: 8 } }],
    },
    [xs, ys],
    mount,
  );
}

const EVENT_KINDS = { audit: "Change", fault: "Fault", lifecycle: "Session" };

/** The audit trail as the server tells it (``text``: one sentence per event, times UTC). */
function eventsTable(events) {
  return h(
    "div",
    { class: "table-scroll" },
    h(
      "table",
      { id: "events-table" },
      h("thead", {}, h("tr", {}, ...["When (local time)", "Kind", "What happened"].map((t) => h("th", {}, t)))),
      h(
        "tbody",
        {},
        ...events.map((e) =>
          h(
            "tr",
            { dataset: { action: e.action, kind: e.kind } },
            h("td", {}, fmtTime(e.at)),
            h("td", {}, EVENT_KINDS[e.kind] || e.kind),
            h("td", { class: "event-text" }, e.text || e.message || e.action),
          ),
        ),
      ),
    ),
  );
}

/** A duration for people: seconds under two minutes, else minutes. */
const duration = (s) => (s === null || s === undefined ? "—" : s < 120 ? `${fmt(s, 0)} s` : `${fmt(s / 60, 1)} min`);

/** The session's gait measures (report ``gait_measures``): the whole walk, then one row per bout. */
function gaitMeasures(gm) {
  const walk = gm.walk || {};
  const tiles = [
    ["Walking speed", `${fmt(walk.speed_mps, 2)} m/s`, "gm-speed"],
    ["Cadence", `${fmt(walk.cadence_steps_per_min, 0)} steps/min`, "gm-cadence"],
    ["Steps", `${fmt(walk.n_steps, 0)} (${fmt(walk.n_strides, 0)} strides)`, "gm-steps"],
    ["Walking time", duration(walk.walking_time_s), "gm-walking-time"],
    ["Stride time", `${fmt(walk.stride_time_s_mean, 2)} s (CV ${fmt(walk.stride_time_cv_pct, 1)} %)`, "gm-stride-time"],
    ["Stance", `${fmt(walk.stance_pct_mean, 1)} % gait cycle`, "gm-stance"],
    ["Time assisted", duration(gm.assisted_time_s), "gm-assisted"],
    ["Time paused or unassisted", duration(gm.paused_time_s), "gm-paused"],
    ["Time faulted", duration(gm.faulted_time_s), "gm-faulted"],
  ];
  const cell = (v) => h("td", { class: "num" }, v);
  const bouts = gm.bouts || [];
  return [
    h("div", { class: "gain-readout gait-tiles" }, ...tiles.map(([label, value, id]) => h("div", {}, label, h("b", { id, class: "num" }, value)))),
    h("p", { class: "muted", id: "gm-summary" },
      `${fmt(gm.recorded_time_s, 0)} s recorded in ${bouts.length} bout${bouts.length === 1 ? "" : "s"} of walking; `
      + `${gm.n_strides_excluded ?? 0} heel-strike intervals too short or too long to be a stride; stance ${gm.stance_source === "detected" ? "detected by the estimator" : "as recorded"}.`),
    bouts.length
      ? h(
          "div",
          { class: "table-scroll" },
          h(
            "table",
            { id: "bouts-table" },
            h("thead", {}, h("tr", {}, ...["Bout #", "Start (s)", "Walking time (s)", "Strides", "Cadence (steps/min)", "Speed (m/s)", "Stride time (s)", "Stride-time CV (%)", "Stance (% gait cycle)"].map((t) => h("th", { class: "num" }, t)))),
            h("tbody", {}, ...bouts.map((b, i) => h("tr", {}, cell(i + 1), cell(fmt(b.start_s, 1)), cell(fmt(b.walking_time_s, 1)), cell(fmt(b.n_strides, 0)), cell(fmt(b.cadence_steps_per_min, 0)), cell(fmt(b.speed_mps, 2)), cell(fmt(b.stride_time_s_mean, 2)), cell(fmt(b.stride_time_cv_pct, 1)), cell(fmt(b.stance_pct_mean, 1))))),
          ),
        )
      : null,
  ];
}

export async function mount(container, params) {
  const id = Number(params.id);
  const plots = [];
  let session;
  let participant;
  let events;
  try {
    session = await get(`/api/sessions/${id}`);
    [participant, events] = await Promise.all([get(`/api/participants/${session.participant_id}`), get(`/api/sessions/${id}/events`)]);
  } catch (err) {
    container.append(h("p", { class: "banner-error" }, `Could not load session ${id}: ${err.message}`));
    return null;
  }
  container.append(
    h(
      "div",
      { class: "row" },
      h("h1", { class: "grow" }, `Session ${id} · ${participant.code}`),
      h("a", { class: "btn", id: "export-csv", href: `/api/sessions/${id}/export.csv`, download: `session-${id}.csv` }, "Export CSV"),
      h("a", { class: "btn", id: "export-pdf", href: `/api/sessions/${id}/report.pdf?paper=a4`, download: `session-${id}-report-a4.pdf` }, "Clinical report (PDF, A4)"),
      h("a", { class: "btn", id: "export-pdf-letter", href: `/api/sessions/${id}/report.pdf?paper=letter`, download: `session-${id}-report-letter.pdf` }, "PDF, Letter"),
      h("a", { class: "btn btn-secondary", href: `#/participants/${participant.id}/trends` }, "Participant trends"),
    ),
    h("p", { class: "muted" }, `${session.status} · source ${session.source} · model ${session.model_id} · started ${fmtTime(session.started_at)} · stopped ${fmtTime(session.stopped_at)}`),
  );
  const grid = h("div", { class: "review-grid" });
  container.append(grid);

  let report = null;
  try {
    report = await get(`/api/sessions/${id}/report`);
  } catch (err) {
    grid.append(h("p", { class: "banner-error wide", id: "report-error" }, `No report: ${err.message}`));
  }
  if (report?.gait_measures) {
    grid.append(h("section", { class: "card wide", id: "gait-measures", "aria-labelledby": "gm-title" }, h("h2", { id: "gm-title" }, "Gait measures"), ...gaitMeasures(report.gait_measures)));
  }
  if (report) {
    const band = report.normative || (await get(`/api/normative?speed_mps=0.65`).catch(() => null));
    const chartMount = h("div", { id: "gait-cycle-chart" });
    grid.append(
      h(
        "section",
        { class: "card wide", "aria-labelledby": "gc-title" },
        h("h2", { id: "gc-title" }, "Ankle moment over the gait cycle (mean ± SD)"),
        h("p", { class: "hint" }, "Solid blue = estimate, dashed black = ground truth, dotted green = normative (Schwartz 2008) at the session speed; shaded = ±1 SD."),
        chartMount,
      ),
      h(
        "section",
        { class: "card wide", "aria-labelledby": "pe-title" },
        h("h2", { id: "pe-title" }, "Peak errors"),
        h("p", { id: "report-counts" }, reportCounts(report)),
        report.delivered
          ? h("p", { class: "hint" }, "Delivered = the estimate after the loop's causal 7 Hz assist filter, the shape of the torque command; the figure shows the raw estimate.")
          : null,
        h(
          "div",
          { class: "review-grid" },
          h("div", {}, peakErrorFigure(report.peaks), h("p", { class: "hint" }, "Bars: mean absolute error; whiskers: +1 SD; diamond: signed bias (filled = estimate above GT).")),
          peakTable(report.peaks, report.delivered),
        ),
      ),
      h("section", { class: "card wide", "aria-labelledby": "st-title" }, h("h2", { id: "st-title" }, `Strides (${report.strides.length})`), strideTable(report.strides)),
    );
    plots.push(gaitCycleChart(chartMount, report.gait_cycle, band));
  }
  const gainMount = h("div", { id: "gain-timeline" });
  grid.append(
    h("section", { class: "card wide", "aria-labelledby": "gt-title" }, h("h2", { id: "gt-title" }, "Gain timeline"), gainMount),
    h("section", { class: "card wide", "aria-labelledby": "ev-title" }, h("h2", { id: "ev-title" }, `Events and audit trail (${events.length})`), eventsTable(events)),
  );
  const documentation = documentationPanel({
    sessionId: id, canWrite: canControl(currentUser()), full: true, sessionEnded: () => session.status !== SessionStatus.RUNNING && session.status !== SessionStatus.CREATED,
  });
  documentation.element.classList.add("wide");
  grid.append(documentation.element);
  const timeline = gainTimeline(gainMount, events);
  if (timeline) plots.push(timeline);
  return () => plots.forEach((p) => p.destroy());
}
