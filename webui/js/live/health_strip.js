// The live view's health strip: one sentence in clinical words ("Assistance running normally",
// "Sensor signal lost — torque stopped"), with the engineering figures (timing percentiles,
// deadline misses, CAN errors, the faults' own messages) behind a "Technical details" disclosure.
import { h, fmt } from "../dom.js";
import { LoopState, faultHeadline } from "../vocabulary.js";
import { distinctFaults } from "./fault_cause.js";
import { FRESH_FRAME_S } from "./state.js";

/**
 * The strip's sentence and level ("ok" | "warn" | "bad") for the live view's state: `state` the
 * loop's, `pausing` (ramping down after Pause), `live` (data arriving and current), `offline` (the
 * tablet has no network), `ended` (the session's over), `latched` the faults latched now (newest
 * last), `lateRecently` (deadline misses in the last seconds), `dataAgeS` the last frame's age.
 * Never "ok" (green) without a frame younger than FRESH_FRAME_S, and never while offline.
 */
export function healthStatus({ state, pausing = false, live, offline = false, ended, latched = [], lateRecently = false, dataAgeS = 0 }) {
  if (ended) return { text: "Session ended — no assistance", level: "ok" };
  if (offline) return { text: "Offline: this tablet has no network — the exo's present state is unknown here", level: "bad" };
  if (!live) return { text: "No live data — the exo's present state is unknown here", level: "bad" };
  if (state === LoopState.FAULTED) {
    const cause = distinctFaults(latched)[0];
    return { text: `${faultHeadline(cause?.code)} — torque stopped`, level: "bad" };
  }
  if (!(dataAgeS <= FRESH_FRAME_S)) return { text: `Live data late (last frame ${dataAgeS.toFixed(1)} s ago) — checking the link`, level: "warn" };
  if (state === LoopState.ARMED && pausing) return { text: "Pausing — assistance ramping down to zero", level: "warn" };
  if (state === LoopState.ARMED) {
    return lateRecently
      ? { text: "Assistance running; the controller was briefly late", level: "warn" }
      : { text: "Assistance running normally", level: "ok" };
  }
  if (state === LoopState.PAUSED) return { text: "Assistance paused — zero torque", level: "warn" };
  if (state === LoopState.DISARMED) return { text: "Assistance off — zero torque until armed", level: "ok" };
  return { text: "Not streaming", level: "warn" };
}

/** The strip element and its update({status, health, faults, fps}). */
export function createHealthStrip() {
  const status = h("div", { class: "health-status", id: "health-status", role: "status", "aria-live": "polite" });
  const metrics = h("div", { class: "health", id: "health", role: "group", "aria-label": "Loop health figures" });
  const faultLines = h("ul", { class: "health-faults", id: "health-faults" });
  const details = h("details", { class: "health-details", id: "health-details" }, h("summary", {}, "Technical details"), metrics, faultLines);
  const element = h("div", { class: "health-strip", id: "health-strip" }, status, details);
  let shownFaults = -1;

  function update({ status: s, health, faults, fps }) {
    if (status.textContent !== s.text) status.textContent = s.text;
    status.dataset.level = s.level;
    if (!details.open) return; // the figures are drawn only while someone looks at them
    const hl = health || {};
    const known = health !== null && health !== undefined;
    const metric = (label, text, bad, id) =>
      h("span", { class: "metric", dataset: { level: bad ? "bad" : "ok" }, id }, `${label} `, h("b", { class: "num" }, text), bad ? " ⚠" : "");
    metrics.replaceChildren(
      metric("Period jitter p99", known ? `${fmt(hl.period_jitter_us_p99, 0)} µs` : "—", hl.period_jitter_us_p99 > 1000, "h-jitter"),
      metric("Compute p99", known ? `${fmt(hl.compute_us_p99, 0)} µs` : "—", hl.compute_us_p99 > 5000, "h-compute"),
      metric("Deadline misses", known ? fmt(hl.deadline_misses, 0) : "—", hl.deadline_misses > 0, "h-misses"),
      metric("CAN errors", known ? fmt(hl.can_errors, 0) : "—", hl.can_errors > 0, "h-can"),
      metric("Overruns", known ? fmt(hl.overruns, 0) : "—", hl.overruns > 0, "h-overruns"),
      metric("E-stop latency p99", known && hl.estop_latency_ms_p99 != null ? `${fmt(hl.estop_latency_ms_p99, 1)} ms` : "—", false, "h-estop"),
      metric("Actuator", known ? `${hl.actuator ?? "—"}${hl.actuator_temperature_c != null ? ` ${fmt(hl.actuator_temperature_c, 0)} °C` : ""}${hl.actuator_fault ? ` ${hl.actuator_fault}` : ""}${hl.actuator_link_ok === false ? " no link" : ""}` : "—", Boolean(hl.actuator_fault) || hl.actuator_link_ok === false, "h-actuator"),
      metric("Faults", String(faults.length), faults.length > 0, "h-faults"),
      metric("Display", `${fmt(fps, 0)} fps`, false, "h-fps"),
    );
    if (shownFaults !== faults.length) {
      shownFaults = faults.length;
      faultLines.replaceChildren(...faults.slice(-5).map((f) => h("li", {}, `${f.code}: ${f.message || ""}`)));
    }
  }
  details.addEventListener("toggle", () => { shownFaults = -1; });
  return { element, update, details };
}
