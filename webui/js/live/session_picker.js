// The Live page without a session: straight to the one running session, else a choice among them,
// each named by participant, loop state and controller so that two sessions cannot be confused.
import { get } from "../api.js";
import { h } from "../dom.js";
import { currentUser } from "../session_user.js";
import { SessionStatus, stateLabel } from "../vocabulary.js";

/** Who controls a session, for the picker ("you", "op2", "no one"). */
function controllerText(controller) {
  if (!controller) return "no one in control";
  return controller === currentUser()?.username ? "controlled by you" : `controlled by ${controller}`;
}

/** One running session's entry, on three lines: participant code and session, state, controller. */
function sessionEntry(s) {
  return h(
    "a",
    { class: "btn btn-primary picker-session", href: `#/live/${s.id}`, "data-session-id": String(s.id), "data-state": s.state },
    h("span", {}, h("b", {}, s.participant_code), ` · session ${s.id}`),
    h("span", { class: "picker-state" }, stateLabel(s.state)),
    h("span", { class: "picker-controller" }, controllerText(s.controller)),
  );
}

export async function pickSession(container) {
  const sessions = await get("/api/sessions");
  const running = sessions.filter((s) => s.status === SessionStatus.RUNNING);
  if (running.length === 1) {
    location.replace(`#/live/${running[0].id}`);
    return;
  }
  container.append(
    h("h1", {}, "Live sessions"),
    running.length
      ? h("div", { class: "row", id: "live-picker" }, ...running.map(sessionEntry))
      : h("p", {}, "No session is running. ", h("a", { href: "#/sessions/new" }, "Start one"), "."),
  );
}
