// One running session per participant: the session setup's warning, and its offer to open the
// running session in Live or stop it (also after the server's 409 {detail, running_session_id};
// docs/dashboard.md "Pages").
import { get, post, errorField } from "./api.js";
import { h, fmtTime } from "./dom.js";
import { confirmAction } from "./dialog.js";
import { SessionStatus } from "./vocabulary.js";

/**
 * The participant's running sessions (newest first), as the server counts them (a session created
 * but never started does not block a new one); [] when the list cannot be read.
 */
export async function runningSessions(participantId) {
  try {
    const q = new URLSearchParams({ participant_id: String(participantId), status: SessionStatus.RUNNING, limit: "20" });
    const sessions = await get(`/api/sessions?${q}`);
    return (sessions || []).filter((s) => Number(s.participant_id) === Number(participantId) && s.status === SessionStatus.RUNNING);
  } catch {
    return []; // the server re-checks on create and answers 409: the offer then comes from that
  }
}

/**
 * The running session a refused start names: the 409's `running_session_id` where the server sends
 * it, else (a plain 409) the participant's running session from the list; null when neither.
 */
export async function conflictingSession(err, participantId, exceptId = null) {
  if (!err || err.status !== 409) return null;
  const id = Number(errorField(err, "running_session_id"));
  const running = (await runningSessions(participantId)).filter((s) => s.id !== exceptId);
  if (Number.isInteger(id) && id > 0) return running.find((s) => s.id === id) || { id, participant_id: participantId, status: SessionStatus.RUNNING };
  return running[0] || null;
}

/**
 * The warning card with its two ways out: open the running session in Live, or stop it (after a
 * confirmation). `onStopped()` runs once it has ended, so the new session can be started.
 */
export function runningSessionOffer({ session, code, onStopped, reason = "" }) {
  const id = session.id;
  const status = h("p", { class: "field-error", id: "running-stop-error", role: "alert" });
  const stop = h("button", { type: "button", class: "btn btn-danger", id: "running-stop" }, `Stop session ${id}…`);
  const card = h(
    "section",
    { class: "card running-offer", id: "running-offer", role: "region", "aria-labelledby": "running-offer-title", tabindex: "-1", dataset: { session: id } },
    h("h2", { id: "running-offer-title" }, `${code} already has session ${id} running`),
    h("p", {}, reason || "One participant, one running session: open the running one, or stop it before starting a new one.",
      " ", h("span", { class: "muted" }, describe(session))),
    h("div", { class: "form-actions" },
      h("a", { class: "btn btn-primary", id: "running-open", href: `#/live/${id}` }, `Open session ${id} in Live`),
      stop),
    status,
  );
  stop.addEventListener("click", async () => {
    status.textContent = "";
    const ok = await confirmAction({
      title: `Stop session ${id}?`,
      body: [
        `Session ${id} of ${code} ends now: assistance goes to zero torque and the recording closes.`,
        "Then the new session can be started.",
      ],
      confirmLabel: `Stop session ${id}`,
      danger: true,
    });
    if (!ok) return;
    stop.disabled = true;
    try {
      await post(`/api/sessions/${id}/stop`);
      onStopped(id);
    } catch (err) {
      status.textContent = `Could not stop session ${id}: ${err.message}`;
      stop.disabled = false;
    }
  });
  return card;
}

function describe(session) {
  const parts = [];
  if (session.started_at || session.created_at) parts.push(`started ${fmtTime(session.started_at || session.created_at)}`);
  if (session.controller) parts.push(`controlled by ${session.controller}`);
  if (session.source) parts.push(`source ${session.source}`);
  return parts.length ? `(${parts.join(", ")})` : "";
}
