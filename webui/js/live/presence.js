// Who watches the live view and who controls the session: the presence line, the control note,
// and the control lease (Take control; asked for once unprompted; given back when leaving).
import { post } from "../api.js";
import { h } from "../dom.js";

/** The presence line (with the Take control button), render()/renderControl(), acquire(auto) and release(). */
export function createPresence(state, { showBanner, onChange }) {
  const presence = h("span", { class: "presence", id: "presence", "aria-live": "polite" });
  const note = h("span", { class: "muted", id: "control-note" });
  const controlButton = h("button", { type: "button", class: "btn", id: "take-control", hidden: true }, "Take control");
  // Take control sits in this line, not among ARM / Stop / Pause, whose slots must never move.
  const line = h("div", { class: "presence-line" }, h("span", {}, note, " · ", h("b", {}, "Watching: "), presence), controlButton);

  function render() {
    const { viewers, controller, me } = state;
    presence.textContent = viewers.length
      ? viewers.map((v) => `${v.username} (${v.role}${v.username === controller ? ", in control" : ""}${v.username === me.username ? ", you" : ""})`).join(" · ")
      : "nobody";
  }

  function renderControl() {
    const { controller } = state;
    let text;
    if (!state.operator) text = "View only: your role (viewer) cannot control. E-STOP stays available.";
    else if (state.ended()) text = `Session ${state.session.status}: nothing to control.`;
    else if (controller === state.me.username) text = "You have control.";
    else if (controller) text = `Controlled by ${controller}: controls disabled.`;
    else text = "Nobody has control.";
    note.textContent = text;
    controlButton.hidden = !state.operator || state.ended() || controller === state.me.username;
  }

  /** Take the control lease; `auto` (unprompted) fails silently. */
  async function acquire(auto) {
    state.autoAcquired = true;
    try {
      const result = await post(`/api/sessions/${state.sessionId}/control`);
      state.controller = result?.controller ?? state.me.username;
    } catch (err) {
      if (!auto) showBanner(`Could not take control: ${err.message}`);
    }
    onChange();
  }

  /** Give the lease back when the page goes (keepalive: the request outlives the view). */
  function release() {
    if (!state.iControl()) return;
    fetch(`/api/sessions/${state.sessionId}/control`, { method: "DELETE", credentials: "same-origin", keepalive: true }).catch(() => {});
  }

  controlButton.addEventListener("click", () => acquire(false));
  return { line, render, renderControl, acquire, release };
}
