// The live view's actuation buttons: ARM / RE-ARM, Stop session and Pause / Resume assistance,
// enabled only for the operator in control while data arrives, hidden once the session ended.
import { h } from "../dom.js";
import { LoopState } from "../vocabulary.js";
import { armOrRearm, pauseOrResume, stopSession } from "./arming.js";

const PAUSE_LABEL = "Pause assistance: ramp the torque to zero";
const RESUME_LABEL = "Resume assistance: arm again and ramp back to the target";

/** The three buttons and their render(); `act` runs a command (actions.js). */
export function createControls(state, act) {
  const arm = h("button", { type: "button", class: "btn btn-arm", id: "arm" }, "ARM");
  const pause = h("button", { type: "button", class: "btn btn-pause", id: "pause", "aria-label": PAUSE_LABEL }, "Pause assistance");
  const stop = h("button", { type: "button", class: "btn btn-danger", id: "stop-session" }, "Stop session");

  function render() {
    const { loopState } = state;
    arm.textContent = loopState === LoopState.FAULTED ? "RE-ARM" : "ARM";
    const canAct = state.canAct();
    const running = state.running();
    arm.disabled = !canAct || !(loopState === LoopState.DISARMED || loopState === LoopState.FAULTED) || !running;
    stop.disabled = !canAct || !running;
    // Pause while armed (also during its ramp down: pressing again does nothing new); Resume while paused.
    const resume = loopState === LoopState.PAUSED || (loopState === LoopState.ARMED && state.pausing);
    pause.textContent = resume ? "Resume assistance" : "Pause assistance";
    pause.setAttribute("aria-label", resume ? RESUME_LABEL : PAUSE_LABEL);
    pause.dataset.action = resume ? "resume" : "pause";
    pause.disabled = !canAct || !running || !(loopState === LoopState.ARMED || loopState === LoopState.PAUSED);
    for (const b of [arm, stop, pause]) {
      b.hidden = state.ended();
      if (!state.operator) {
        b.disabled = true;
        b.setAttribute("aria-disabled", "true");
      }
    }
  }

  arm.addEventListener("click", () => armOrRearm(state, act));
  stop.addEventListener("click", () => stopSession(state, act));
  pause.addEventListener("click", () => pauseOrResume(state, act, pause.dataset.action === "resume"));
  return { arm, pause, stop, render };
}
