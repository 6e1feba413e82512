// The live view's state badge: the loop's state in words while data arrives, and never the last
// state seen as the present one once the link is down: then what the server does meanwhile.
import { h, fmt } from "../dom.js";
import { canControl } from "../session_user.js";
import { LoopState, PAUSING_LABEL, stateLabel } from "../vocabulary.js";

/** The server e-stops the session when no operator dashboard's heartbeat has arrived for this long
 * (server/settings.py Limits.dashboard_heartbeat_timeout_s); the server remains authoritative. */
const SERVER_DASHBOARD_TIMEOUT_S = 3;

/** What the server does while this page's link is down, for whoever is looking. */
function linkLostNote(state, downS) {
  const { me } = state;
  // Operators last seen beside this page: the server's watchdog counts their heartbeats too.
  const others = state.viewers.filter((v) => canControl(v) && v.username !== me.username).map((v) => v.username);
  const timeout = `${SERVER_DASHBOARD_TIMEOUT_S} s`;
  if (state.loopState !== LoopState.ARMED) return "present state unknown until the link is back";
  if (!state.operator) {
    return others.length
      ? `assistance goes on while ${others.join(", ")}'s dashboard is connected`
      : `torque zeroed by the server after ${timeout} without an operator dashboard`;
  }
  if (downS < SERVER_DASHBOARD_TIMEOUT_S) {
    return `the server zeroes torque in ${fmt(SERVER_DASHBOARD_TIMEOUT_S - downS, 0)} s unless another operator dashboard is connected`;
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
    if (state.isLive() || !state.running()) {
      const pausing = loopState === LoopState.ARMED && state.pausing;
      element.dataset.state = pausing ? "pausing" : loopState;
      element.textContent = pausing ? PAUSING_LABEL : stateLabel(loopState);
      return;
    }
    element.dataset.state = "link-lost";
    if (state.socketDownAt === null) {
      // Socket open (or opening) but no telemetry: the server still hears this page's heartbeat.
      element.replaceChildren(`NO LIVE DATA · last seen ${last}`);
      return;
    }
    const note = linkLostNote(state, (nowMs - state.socketDownAt) / 1000);
    element.replaceChildren(`LINK LOST · last seen ${last}`, h("small", { id: "loop-state-note" }, ` · ${note}`));
  }
  return { element, render };
}
