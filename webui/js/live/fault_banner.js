// The live view's fault banner while the loop is faulted: what stopped the torque, in the
// clinic's words (a lost tablet connection is not "the e-stop was pressed": fault_cause.js), what
// each latched fault means and what to check before RE-ARM (the vocabulary's explanation), whether
// it latched before assistance was ever armed, and how to re-arm. The codes stay in small type,
// and in `data-codes` for the tests.
import { h, fmt, fmtClock } from "../dom.js";
import { LoopState, REARM_ADVICE, faultHeadline, faultText } from "../vocabulary.js";
import { distinctFaults } from "./fault_cause.js";

const SHOWN_FAULTS = 3;

const when = (f) => (f.wall_time_utc ? fmtClock(f.wall_time_utc) : `t = ${fmt(f.time_s, 2)} s`);

/** Whether a fault latched while nothing had been armed: no torque had been applied. */
const beforeArming = (f) => f.beforeArming || f.whileState === LoopState.DISARMED;

/** The banner and its render(state). */
export function createFaultBanner() {
  const element = h("section", { class: "fault-banner", id: "fault-banner", role: "alert", hidden: true });

  function render(state) {
    if (state.loopState !== LoopState.FAULTED) {
      element.hidden = true;
      return;
    }
    const latched = distinctFaults(state.latched()).slice(-SHOWN_FAULTS);
    const first = latched[0];
    const codes = latched.map((f) => f.code);
    element.hidden = false;
    element.dataset.codes = codes.join(",");
    element.replaceChildren(
      h(
        "h2",
        {},
        `⚠ TORQUE STOPPED: ${faultHeadline(first?.code)}`,
        h("small", { class: "fault-codes" }, ` (${codes.length ? codes.join(", ") : "latched"})`),
      ),
      ...(latched.length
        ? latched.map((f) =>
          h(
            "p",
            { class: "fault-what", dataset: { code: f.code } },
            h("b", {}, `${when(f)} · ${faultHeadline(f.code)}: `),
            faultText(f.code),
            beforeArming(f) ? " It latched before assistance was armed: no torque had been applied." : "",
            f.message ? h("small", { class: "fault-raw" }, ` (${f.message})`) : "",
          ))
        : [h("p", { class: "fault-what" }, faultText(""), " The cause is being looked up in the session's events.")]),
      h("p", { id: "fault-howto" }, h("b", {}, "How to re-arm: "), REARM_ADVICE),
    );
  }
  return { element, render };
}
