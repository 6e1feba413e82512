// The live view's stride-peak card: the last stride's DF/PF peaks and their rolling errors (raw
// and delivered estimate, see stride_peaks.js), and the stride under way.
import { h, fmt } from "../dom.js";
import { peakTableRows } from "../stride_peaks.js";
import { formatDuration } from "./session_clock.js";

const ROLLING_STRIDES = 20;
// Columns of the stride-peak table: label, StridePeaks key, decimals.
const PEAK_COLUMNS = [
  ["DF (Nm/kg)", "df_peak", 2],
  ["DF timing (%)", "df_timing", 1],
  ["PF (Nm/kg)", "pf_peak", 2],
  ["PF timing (%)", "pf_timing", 1],
];

const cell = (v, d) => (v == null ? "—" : typeof v === "object" ? `${fmt(v.mean, d)} ± ${fmt(v.sd, d)}` : fmt(v, d));

/** The card, its render(state) on new strides and renderCurrentStride(state) per slow frame. */
export function createPeaksCard() {
  const body = h("tbody");
  const current = h("div", { id: "current-stride", class: "muted" }, "Current stride: —");
  const rolling = h("div", { class: "hint", id: "rolling-n" }, "No completed strides yet.");
  const element = h(
    "section",
    { class: "card live-values", "aria-labelledby": "peaks-title" },
    h("div", { class: "row" }, h("h2", { id: "peaks-title", style: "margin:0" }, "Stride peaks"), current),
    h(
      "table",
      { class: "peaks", id: "peaks-table" },
      h("thead", {}, h("tr", {}, h("th", {}, "Last stride"), ...PEAK_COLUMNS.map(([label]) => h("th", { class: "num" }, label)))),
      body,
    ),
    rolling,
  );

  function render(state) {
    const { strides, clock } = state;
    const lastStride = strides[strides.length - 1];
    const rows = peakTableRows(strides.slice(-ROLLING_STRIDES));
    const rollingEstimate = rows.find((r) => r.id === "rolling-estimate");
    body.replaceChildren(
      ...rows.map((r) => h("tr", { dataset: { row: r.id } }, h("th", {}, r.label), ...PEAK_COLUMNS.map(([, key, d]) => h("td", { class: "num" }, cell(r.cells[key], d))))),
    );
    rolling.textContent = strides.length
      ? `Last stride at ${formatDuration(clock.ofLoop(lastStride.start_s))} session time (t = ${fmt(clock.ofLoop(lastStride.start_s), 1)} s), ${fmt(lastStride.duration_s, 2)} s long; rolling over ${rollingEstimate.n} strides with ground truth.`
      : "No completed strides yet.";
  }

  /** Time into the stride under way and its PF peak so far (from the last heel strike in the ring). */
  function renderCurrentStride(state) {
    const { ring } = state;
    const time = ring.series("time_s");
    const phase = ring.series(state.phaseColumn());
    let strike = -1;
    for (let i = phase.length - 1; i > 0; i -= 1) {
      if (phase[i] >= 0.5 && !(phase[i - 1] >= 0.5)) { strike = i; break; }
    }
    if (strike < 0) return;
    const est = ring.series("filtered_nm_per_kg").slice(strike).filter((v) => v !== null);
    const gt = ring.series("ground_truth_nm_per_kg").slice(strike).filter((v) => v !== null);
    current.textContent =
      `Current stride: ${fmt(time[time.length - 1] - time[strike], 2)} s in · PF so far ${est.length ? fmt(Math.max(...est), 2) : "—"} est. / ${gt.length ? fmt(Math.max(...gt), 2) : "—"} GT Nm/kg`;
  }
  return { element, render, renderCurrentStride };
}
