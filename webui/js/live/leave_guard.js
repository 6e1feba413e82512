// Leaving the live view while armed and in control: ask, and disarm (a latched e-stop) before leaving.
import { confirmAction } from "../dialog.js";
import { estopSession } from "../estop.js";
import { LoopState } from "../vocabulary.js";

/** async () => whether the view may be left (app.js asks before routing away). */
export function leaveGuard(state, showBanner) {
  return async function beforeLeave() {
    if (!(state.iControl() && state.loopState === LoopState.ARMED && state.running())) return true;
    const disarm = await confirmAction({
      title: "Leave Live while armed?",
      body: [
        "The exo is assisting. Leaving this page gives up control of the session.",
        "Disarm and leave latches an e-stop (torque zero); the next operator must RE-ARM.",
      ],
      confirmLabel: "Disarm and leave",
      cancelLabel: "Stay",
      danger: true,
    });
    if (!disarm) return false;
    try {
      await estopSession(state.sessionId, "operator left the live view");
      return true;
    } catch (err) {
      showBanner(`Could not disarm (${err.message}): use the E-STOP or the hardware e-stop.`);
      return false;
    }
  };
}
