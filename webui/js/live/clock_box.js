// The live view's session timer and the data's age ("updated 0.2 s ago"; amber, then red, when stale).
import { h } from "../dom.js";
import { dataAge, formatDuration } from "./session_clock.js";

/** The box and its render(state, nowMs). */
export function createClockBox() {
  const timer = h("span", { class: "session-clock num", id: "session-clock", role: "timer", "aria-label": "Time since session start" }, "—");
  const age = h("span", { class: "data-age", id: "data-age", "aria-live": "off" }, "no data yet");
  const element = h("span", { class: "clock-box" }, h("span", { class: "clock-label" }, "Session time"), timer, age);

  function render(state, nowMs) {
    const { clock, session } = state;
    timer.textContent = formatDuration(state.ended() ? clock.elapsedS(session.stopped_at) : clock.elapsedS());
    age.hidden = state.ended();
    if (state.ended()) return;
    const shown = dataAge(state.lastDataAt === null ? NaN : (nowMs - state.lastDataAt) / 1000);
    if (age.textContent !== shown.text) age.textContent = shown.text;
    age.dataset.level = shown.level;
  }
  return { element, render };
}
