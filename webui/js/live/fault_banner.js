// The live view's fault banner while the loop is faulted: the latched faults (newest three) with
// what each means for the clinician, and how to re-arm.
import { h, fmt } from "../dom.js";
import { LoopState, REARM_ADVICE, faultText } from "../vocabulary.js";

const SHOWN_FAULTS = 3;

const when = (f) => (f.wall_time_utc ? new Date(f.wall_time_utc).toLocaleTimeString() : `t = ${fmt(f.time_s, 2)} s`);

/** The banner and its render(state). */
export function createFaultBanner() {
  const element = h("section", { class: "fault-banner", id: "fault-banner", role: "alert", hidden: true });

  function render(state) {
    if (state.loopState !== LoopState.FAULTED) {
      element.hidden = true;
      return;
    }
    const latched = state.latched().slice(-SHOWN_FAULTS);
    element.hidden = false;
    element.replaceChildren(
      h("h2", {}, `⚠ FAULT, torque zero: ${latched.length ? latched.map((f) => f.code).join(", ") : "latched"}`),
      ...(latched.length
        ? latched.map((f) => h("p", { class: "fault-what" }, `${when(f)}: ${faultText(f.code)}${f.message ? ` (${f.message})` : ""}`))
        : [h("p", { class: "fault-what" }, faultText(""))]),
      h("p", { id: "fault-howto" }, h("b", {}, "How to re-arm: "), REARM_ADVICE),
    );
  }
  return { element, render };
}
