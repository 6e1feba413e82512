// The Live page without a session: straight to the one running session, else a choice among them.
import { get } from "../api.js";
import { h } from "../dom.js";
import { SessionStatus } from "../vocabulary.js";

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
      ? h("div", { class: "row" }, ...running.map((s) => h("a", { class: "btn btn-primary", href: `#/live/${s.id}` }, `Session ${s.id}`)))
      : h("p", {}, "No session is running. ", h("a", { href: "#/sessions/new" }, "Start one"), "."),
  );
}
