// The live view's gain card, in % of body mass: target, applied and the command scale (set and
// observed), a stepper and a typed entry for the proposed gain, and Apply after a confirmation.
import { put } from "../api.js";
import { h, fmt } from "../dom.js";
import { confirmAction } from "../dialog.js";
import {
  GAIN_PERCENT_MAX, GAIN_PERCENT_STEP, commandScale, confirmGainPercent, gainTargetApplied, toFraction, toPercent,
} from "../assistance.js";
import { createAssistIndicator } from "../assist_status.js";

/** The card, its renderControls() and renderReadout(), and the assist indicator's update(msg). */
export function createGainPanel(state, { act, showBanner, onChange }) {
  const { participant } = state;
  const massKg = participant.body_mass_kg;
  const minus = h("button", { type: "button", class: "btn btn-big", id: "gain-minus", "aria-label": "Decrease proposed gain by 1 %" }, "−");
  const plus = h("button", { type: "button", class: "btn btn-big", id: "gain-plus", "aria-label": "Increase proposed gain by 1 %" }, "+");
  const proposed = h("output", { id: "gain-proposed", class: "num", "aria-live": "polite", "aria-label": "Proposed gain" });
  const apply = h("button", { type: "button", class: "btn btn-primary", id: "gain-apply" }, "Apply…");
  const entry = h("input", {
    id: "gain-entry", class: "gain-entry", type: "number", inputmode: "decimal", min: 0, max: GAIN_PERCENT_MAX, step: "any",
    "aria-label": "Type a proposed gain in % of body mass",
  });
  const readout = (label, id) => h("div", {}, label, h("b", { id, class: "num" }, "—"));
  const target = readout("Target", "gain-target");
  const applied = readout("Applied", "gain-applied");
  const scale = readout("Scale, Nm per Nm/kg", "scale-applied");
  const observed = readout("Observed cmd ÷ est.", "scale-observed");
  const assistIndicator = createAssistIndicator();
  const element = h(
    "section",
    { class: "card", "aria-labelledby": "gain-title" },
    h("h2", { id: "gain-title" }, "Gain (% of body mass)"),
    h("div", { class: "gain-readout live-values" }, target, applied, scale, observed),
    h("div", { class: "gain-stepper" }, minus, proposed, plus, apply),
    h("label", { class: "gain-entry-row", for: "gain-entry" }, "Or type: ", entry, " % of body mass"),
    assistIndicator.element,
  );

  function renderControls() {
    const canAct = state.canAct();
    const { latest, proposedPercent } = state;
    minus.disabled = plus.disabled = entry.disabled = !canAct;
    apply.disabled = !canAct || latest === null || Math.abs(proposedPercent - toPercent(latest.gain.target)) < 0.05;
    const decimals = Number.isInteger(proposedPercent) ? 0 : 1;
    proposed.value = `${fmt(proposedPercent, decimals)} %`;
    proposed.textContent = proposed.value;
    apply.textContent = `Apply ${fmt(proposedPercent, decimals)} %…`;
    if (!state.operator) {
      for (const c of [minus, plus, apply, entry]) {
        c.disabled = true;
        c.setAttribute("aria-disabled", "true");
      }
    }
  }

  /** From the last frame; once the session ended nothing is applied, so applied, scale and observed read "—". */
  function renderReadout() {
    if (!state.latest) return;
    const { target: targetFraction, applied: appliedFraction } = state.latest.gain;
    const ended = state.ended();
    const set = (el, text) => { if (el.lastChild.textContent !== text) el.lastChild.textContent = text; };
    set(target, `${fmt(toPercent(targetFraction), 1)} %`);
    set(applied, ended ? "—" : `${fmt(toPercent(appliedFraction), 1)} %`);
    set(scale, ended ? "—" : fmt(commandScale(appliedFraction, massKg), 1));
    set(observed, !ended && Number.isFinite(state.observedScale) ? fmt(state.observedScale, 1) : "—");
  }

  const step = (delta) => {
    state.proposedPercent = Math.min(GAIN_PERCENT_MAX, Math.max(0, Math.round(state.proposedPercent + delta)));
    onChange();
  };
  // A typed gain is in % of body mass; one that looks like a fraction (0.2) asks first.
  entry.addEventListener("change", async () => {
    const typed = Number.parseFloat(entry.value);
    if (!Number.isFinite(typed)) return;
    const percent = await confirmGainPercent(typed, massKg);
    if (percent === null) return;
    if (percent < 0 || percent > GAIN_PERCENT_MAX) {
      showBanner(`Gain must be between 0 and ${GAIN_PERCENT_MAX} % of body mass (you typed ${typed}).`);
      return;
    }
    showBanner("");
    state.proposedPercent = Math.round(percent * 10) / 10;
    entry.value = "";
    onChange();
  });
  minus.addEventListener("click", () => step(-GAIN_PERCENT_STEP));
  plus.addEventListener("click", () => step(GAIN_PERCENT_STEP));
  apply.addEventListener("click", async () => {
    const { latest } = state;
    const from = toPercent(latest.gain.target);
    const to = state.proposedPercent;
    const ok = await confirmAction({
      title: `Change gain from ${fmt(from, 0)} % to ${fmt(to, 0)} %?`,
      body: [
        `Gain target, in % of body mass (now ${gainTargetApplied(latest.gain.target, latest.gain.applied)}).`,
        `Command scale ${fmt(commandScale(toFraction(from), massKg), 1)} → ${fmt(commandScale(toFraction(to), massKg), 1)} Nm per Nm/kg (cap ${fmt(participant.max_torque_nm, 0)} Nm).`,
        `Steps of ${GAIN_PERCENT_STEP} % between 0 and ${GAIN_PERCENT_MAX} %. The change ramps in over a few seconds.`,
      ],
      confirmLabel: `Set ${fmt(to, Number.isInteger(to) ? 0 : 1)} %`,
    });
    if (ok) await act("Gain change", () => put(`/api/sessions/${state.sessionId}/gain`, { gain_fraction: toFraction(to) }));
  });
  return { element, renderControls, renderReadout, updateAssist: (msg) => assistIndicator.update(msg) };
}
