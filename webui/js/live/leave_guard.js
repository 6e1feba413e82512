// Leaving the live view while armed and in control: ask, and disarm (a latched e-stop) before leaving.
import { confirmAction } from "../dialog.js";
import { estopSessions } from "../estop.js";
import { LoopState } from "../vocabulary.js";

/** How long leaving waits for the server to confirm the e-stop; it stays pending (and resent) after. */
const CONFIRM_WAIT_MS = 2000;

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
    const target = { id: state.sessionId, code: state.participant.code };
    const confirmed = await Promise.race([
      estopSessions([target], "operator left the live view"),
      new Promise((resolve) => setTimeout(() => resolve(null), CONFIRM_WAIT_MS)),
    ]);
    if (confirmed) return true;
    showBanner("Could not disarm yet: the server has not confirmed the e-stop (it is being sent again). Stay here; use the hardware e-stop if needed.");
    return false;
  };
}
