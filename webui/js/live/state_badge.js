// The live view's state badge: the loop's state in words while data arrives, and never the last
// state seen as the present one once the link is down: then what the server does meanwhile.
import { dashboardTimeoutS } from "../connection.js";
import { h } from "../dom.js";
import { canControl } from "../session_user.js";
import { LoopState, PAUSING_LABEL, stateLabel } from "../vocabulary.js";

/** What the server does while this page gets no data, `lostS` seconds after the last frame, for
 * whoever is looking. Whatever the link's failure (a closed socket, or a half-open Wi-Fi link that
 * still looks open), the server's watchdog no longer hears this page's heartbeat either, so the
 * countdown runs from the last frame. */
function lossNote(state, lostS) {
  const { me } = state;
  // Operators last seen beside this page: the server's watchdog counts their heartbeats too.
  const others = state.viewers.filter((v) => canControl(v) && v.username !== me.username).map((v) => v.username);
  // The server e-stops the session when no operator dashboard's heartbeat has arrived for this long
  // (its configured Limits.dashboard_heartbeat_timeout_s, from GET /api/health); it stays authoritative.
  const timeoutS = dashboardTimeoutS();
  const timeout = `${timeoutS} s`;
  if (state.loopState !== LoopState.ARMED) return "present state unknown until the link is back";
  if (!state.operator) {
    return others.length
      ? `assistance goes on while ${others.join(", ")}'s dashboard is connected`
      : `torque zeroed by the server after ${timeout} without an operator dashboard`;
  }
  if (lostS < timeoutS) {
    return `the server zeroes torque in ${Math.ceil(timeoutS - lostS)} s unless another operator dashboard is connected`;
  }
  if (others.length) return `torque zeroed by the server unless ${others.join(", ")}'s dashboard is still connected`;
  return `torque zeroed by the server (no operator dashboard heartbeat for ${timeout})`;
}

/** The badge and its render(state, nowMs). */
export function createStateBadge() {
  const element = h("div", { class: "state-badge", id: "loop-state", role: "status", "aria-live": "polite" });

  function render(state, nowMs) {
    const { loopState, session } = state;
    const last = (loopState || "unknown").toUpperCase();
    if (state.ended()) {
      element.dataset.state = "ended";
      element.textContent = `SESSION ENDED · ${session.status}`;
      return;
    }
    const lostS = state.lossS(nowMs);
    if (lostS === null || !state.running()) {
      const pausing = loopState === LoopState.ARMED && state.pausing;
      element.dataset.state = pausing ? "pausing" : loopState;
      element.textContent = pausing ? PAUSING_LABEL : stateLabel(loopState);
      return;
    }
    element.dataset.state = "link-lost";
    // The socket still open (a half-open link, or no frame yet): "no live data"; closed: "link lost".
    const head = state.socketDownAt === null ? `NO LIVE DATA · last seen ${last}` : `LINK LOST · last seen ${last}`;
    element.replaceChildren(head, h("small", { id: "loop-state-note" }, ` · ${lossNote(state, lostS)}`));
  }
  return { element, render };
}
