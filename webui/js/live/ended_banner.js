// After Stop (or any end): a clear "Session ended" state in the live view, with the way to its review.
import { h } from "../dom.js";
import { formatDuration } from "./session_clock.js";

/** The banner and its render(state). */
export function createEndedBanner() {
  const element = h("section", { class: "ended-banner", id: "session-ended", role: "status", hidden: true });

  function render(state) {
    const { session, sessionId } = state;
    element.hidden = !state.ended();
    if (!state.ended() || element.dataset.status === session.status) return;
    element.dataset.status = session.status;
    const duration = formatDuration(state.clock.elapsedS(session.stopped_at));
    element.replaceChildren(
      h("h2", {}, "Session ended"),
      h("p", {}, `Session ${sessionId} ${session.status} after ${duration}. Torque is zero; nothing here controls the exo any more.`),
      h("a", { class: "btn btn-primary", href: `#/review/${sessionId}`, id: "open-review" }, "Open the review"),
    );
  }
  return { element, render };
}
