// Trends across one participant's sessions, by date: gait measures, peak errors and gain.
// Each chart's y-range comes from the server's axis hints (the data ± the measure's minimal
// clinically important difference), so day-to-day noise is not autoscaled into drama.
/* global uPlot */
import { get } from "../api.js";
import { h, fmt, fmtDate, fmtTime } from "../dom.js";
import { toPercent } from "../assistance.js";

/** A y-range covering the data and every hint given (``[y_min, y_max]`` from GET …/trends ``axes``). */
function hintedRange(hints) {
  return (_u, dataMin, dataMax) => {
    const lows = [dataMin, ...hints.map((a) => a?.y_min)].filter((v) => v !== null && v !== undefined && Number.isFinite(v));
    const highs = [dataMax, ...hints.map((a) => a?.y_max)].filter((v) => v !== null && v !== undefined && Number.isFinite(v));
    if (!lows.length || !highs.length) return [0, 1];
    const lo = Math.min(...lows);
    const hi = Math.max(...highs);
    return lo === hi ? [lo - 1, hi + 1] : [lo, hi];
  };
}

/** Half the x span (s) around a single session: uPlot's default would pad one point out to years. */
const SINGLE_POINT_HALF_SPAN_S = 86400;

/** The x-range: the sessions' dates, or ± a day around a single one (or several on one instant). */
function dateRange(_u, dataMin, dataMax) {
  return dataMin === dataMax ? [dataMin - SINGLE_POINT_HALF_SPAN_S, dataMax + SINGLE_POINT_HALF_SPAN_S] : [dataMin, dataMax];
}

function trendChart(mount, title, yLabel, xs, series, hints = []) {
  return new uPlot(
    {
      title,
      width: Math.max(400, mount.clientWidth - 8),
      height: 220,
      cursor: { show: false },
      legend: { show: true, live: false },
      tzDate: (ts) => uPlot.tzDate(new Date(ts * 1e3), "Etc/UTC"), // axis dates in UTC, as every time shown
      scales: { x: { time: true, range: dateRange }, y: hints.length ? { range: hintedRange(hints) } : {} },
      axes: [
        { label: "session date (UTC)", size: 50, font: "14px system-ui", labelFont: "700 14px system-ui" },
        { label: yLabel, size: 60, font: "14px system-ui", labelFont: "700 14px system-ui" },
      ],
      series: [
        { value: (_u, v) => (v === null ? "—" : fmtDate(v * 1000)) },
        ...series.map((s) => ({ label: s.label, stroke: s.stroke, dash: s.dash, width: 2.5, points: { show: true, size: 10, fill: s.stroke } })),
      ],
    },
    [xs, ...series.map((s) => s.values)],
    mount,
  );
}

function mcidNote(axis) {
  return axis ? `${axis.label}: axis spans at least ±${axis.mcid} ${axis.unit} around the data (${axis.mcid_source}).` : "";
}

export async function mount(container, params) {
  const id = Number(params.id);
  let participant;
  let trends;
  try {
    [participant, trends] = await Promise.all([get(`/api/participants/${id}`), get(`/api/participants/${id}/trends`)]);
  } catch (err) {
    container.append(h("p", { class: "banner-error" }, `Could not load trends: ${err.message}`));
    return null;
  }
  const points = trends.sessions;
  const axes = trends.axes || {};
  container.append(
    h("div", { class: "row" }, h("h1", { class: "grow" }, `Trends · ${participant.code}`), h("a", { class: "btn", href: `#/review?participant=${id}` }, "Sessions of this participant")),
  );
  if (!points.length) {
    container.append(h("p", {}, "No recorded sessions yet."));
    return null;
  }
  // x: the session's date-time (its start, else its creation) in seconds, as uPlot's time scale wants.
  const xs = points.map((p) => Date.parse(p.at) / 1000);
  const mounts = Object.fromEntries(["speed", "cadence", "timing", "peaks", "stride", "gain"].map((k) => [k, h("div", { id: `trend-${k}` })]));
  const column = (key) => points.map((p) => p[key]);
  container.append(
    h("div", { class: "review-grid" }, ...Object.values(mounts).map((m) => h("section", { class: "card" }, m))),
    h("p", { class: "hint", id: "trend-mcid" }, [axes.speed_mps, axes.stride_time_s_mean, axes.pf_timing_error_mean].map(mcidNote).join(" ")),
    h(
      "table",
      { id: "trend-table" },
      h("thead", {}, h("tr", {}, ...["Session", "Date", "Status", "Gain", "Strides", "Speed (m/s)", "Cadence (steps/min)", "Stride time (s)", "Walking time (s)", "Faulted (s)", "Est. PF peak", "GT PF peak", "Est. DF peak", "PF timing err. (% GC)", "DF timing err. (% GC)", ""].map((t) => h("th", {}, t)))),
      h(
        "tbody",
        {},
        ...points.map((p) =>
          h(
            "tr",
            {},
            h("td", {}, p.session_id), h("td", {}, fmtTime(p.at)), h("td", {}, p.status),
            h("td", { class: "num" }, `${fmt(toPercent(p.gain_fraction), 0)} %`), h("td", { class: "num" }, p.n_strides),
            h("td", { class: "num" }, fmt(p.speed_mps, 2)), h("td", { class: "num" }, fmt(p.cadence_steps_per_min, 1)),
            h("td", { class: "num" }, fmt(p.stride_time_s_mean, 3)), h("td", { class: "num" }, fmt(p.walking_time_s, 0)),
            h("td", { class: "num" }, fmt(p.faulted_time_s, 1)),
            h("td", { class: "num" }, fmt(p.est_pf_peak_mean, 2)), h("td", { class: "num" }, fmt(p.gt_pf_peak_mean, 2)),
            h("td", { class: "num" }, fmt(p.est_df_peak_mean, 2)),
            h("td", { class: "num" }, fmt(p.pf_timing_error_mean, 1)), h("td", { class: "num" }, fmt(p.df_timing_error_mean, 1)),
            h("td", {}, h("a", { class: "btn", href: `#/review/${p.session_id}` }, "Report")),
          ),
        ),
      ),
    ),
  );
  const plots = [
    trendChart(mounts.speed, "Walking speed (m/s)", "m/s", xs, [{ label: "Speed", stroke: "#0b4fa8", values: column("speed_mps") }], [axes.speed_mps]),
    trendChart(mounts.cadence, "Cadence (steps/min)", "steps/min", xs, [{ label: "Cadence", stroke: "#0b4fa8", values: column("cadence_steps_per_min") }], [axes.cadence_steps_per_min]),
    trendChart(mounts.timing, "Peak timing error per session (% gait cycle)", "% GC", xs, [
      { label: "PF timing error", stroke: "#0b4fa8", values: column("pf_timing_error_mean") },
      { label: "DF timing error", stroke: "#7fa7d9", dash: [8, 5], values: column("df_timing_error_mean") },
    ], [axes.pf_timing_error_mean, axes.df_timing_error_mean]),
    trendChart(mounts.peaks, "Peak moments per session (Nm/kg)", "Nm/kg", xs, [
      { label: "Est. PF peak", stroke: "#0b4fa8", values: column("est_pf_peak_mean") },
      { label: "GT PF peak", stroke: "#111418", dash: [8, 5], values: column("gt_pf_peak_mean") },
      { label: "Est. DF peak", stroke: "#7fa7d9", values: column("est_df_peak_mean") },
    ], [axes.est_pf_peak_mean]),
    trendChart(mounts.stride, "Mean stride time (s)", "s", xs, [{ label: "Stride time", stroke: "#0d6b2f", values: column("stride_time_s_mean") }], [axes.stride_time_s_mean]),
    trendChart(mounts.gain, "Gain per session (% body mass)", "%", xs, [{ label: "Gain", stroke: "#b34700", values: points.map((p) => toPercent(p.gain_fraction)) }]),
  ];
  return () => plots.forEach((p) => p.destroy());
}
