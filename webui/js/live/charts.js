// The live view's strip charts: ankle torque (estimate and ground truth) and exo torque
// (commanded and measured) over the last seconds, with the stance phase as a band, the phase label,
// and the overlay that covers them while the data is not live. Drawn once per animation frame.
import { h } from "../dom.js";
import { StripChart, stanceSpans } from "../strip_chart.js";

const WINDOW_S = 8;

/** The charts' element, their overlay, markDirty(), renderIfDirty(), renderPhase() and destroy(). */
export function createCharts(state) {
  const overlay = h("div", { class: "stale-overlay", id: "stale-overlay", role: "status" }, "Connecting…");
  const phaseLabel = h("span", { class: "phase-label", id: "phase-label" }, "—");
  const torqueMount = h("div", { id: "chart-torque" });
  const commandMount = h("div", { id: "chart-command" });
  const element = h(
    "div",
    { class: "charts is-stale", id: "charts" },
    overlay,
    h(
      "div",
      { class: "chart-card" },
      h("div", { class: "chart-title" }, "Ankle torque (Nm/kg)", h("span", { class: "legend-key" }, "solid: estimate · dashed: GT · grey: stance"), h("span", { class: "grow" }), "Phase: ", phaseLabel),
      torqueMount,
    ),
    h(
      "div",
      { class: "chart-card" },
      h("div", { class: "chart-title" }, "Exo torque (Nm)", h("span", { class: "legend-key" }, "solid: commanded · dashed: measured")),
      commandMount,
    ),
  );
  let spans = [];
  const torque = new StripChart(torqueMount, {
    yLabel: "Nm/kg",
    height: 195,
    range: [-0.4, 1.6],
    getSpans: () => spans,
    series: [
      { column: "filtered_nm_per_kg", label: "Estimate (filtered)", stroke: "#0b4fa8", width: 3 },
      { column: "ground_truth_nm_per_kg", label: "Ground truth", stroke: "#111418", dash: [8, 5], width: 2 },
    ],
  });
  const command = new StripChart(commandMount, {
    yLabel: "Nm",
    height: 160,
    range: [-2, Math.max(10, Math.min(state.participant.max_torque_nm, 30))],
    getSpans: () => spans,
    series: [
      { column: "command_nm", label: "Commanded", stroke: "#b34700", width: 3 },
      { column: "measured_nm", label: "Measured", stroke: "#3d4650", dash: [8, 5], width: 2 },
    ],
  });
  let dirty = true;

  /** Redraw the charts if new data came since the last frame. */
  function renderIfDirty() {
    if (!dirty) return;
    dirty = false;
    const { ring } = state;
    spans = stanceSpans(ring.series("time_s"), ring.series(state.phaseColumn()));
    torque.render(ring, WINDOW_S);
    command.render(ring, WINDOW_S);
    window.exostrideStats.chartRenders = (window.exostrideStats.chartRenders || 0) + 1;
  }

  /** STANCE or SWING now, from the newest sample's phase. */
  function renderPhase() {
    const phase = state.ring.series(state.phaseColumn());
    const inStance = phase.length && phase[phase.length - 1] >= 0.5;
    phaseLabel.textContent = phase.length ? (inStance ? "STANCE" : "SWING") : "—";
    phaseLabel.dataset.phase = inStance ? "stance" : "swing";
  }

  function destroy() {
    torque.destroy();
    command.destroy();
  }
  return { element, overlay, markDirty: () => { dirty = true; }, renderIfDirty, renderPhase, destroy };
}
