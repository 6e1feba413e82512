// The global software e-stop: acts on the first touch (pointerdown) on every page, from the top
// bar and from inside the confirmation dialog (a modal dialog makes the rest of the page inert).
// It complements, and never replaces, the hardware e-stop on the device.
import { get } from "./api.js";
import { dismissDialog } from "./dialog.js";
import { showToast } from "./toast.js";
import { SessionStatus } from "./vocabulary.js";

let liveSessionId = null;
let runningIds = [];
let pollTimer = null;
let lastPointerFire = 0;

/** The live view tells the e-stop which session is on screen, so it is hit first. */
export function setLiveSession(id) {
  liveSessionId = id;
}

async function refreshRunning() {
  try {
    const sessions = await get("/api/sessions");
    runningIds = (sessions || []).filter((s) => s.status === SessionStatus.RUNNING).map((s) => s.id);
  } catch {
    /* the connection indicator reports the failure */
  }
}

/** Latches an e-stop on one session; resolves with its id, rejects with an error naming it. */
export async function estopSession(id, reason) {
  const response = await fetch(`/api/sessions/${id}/estop`, {
    method: "POST",
    credentials: "same-origin",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ reason }),
    keepalive: true,
  });
  if (!response.ok) throw new Error(`session ${id}: HTTP ${response.status}`);
  return id;
}

async function fire(button) {
  button.classList.add("fired");
  setTimeout(() => button.classList.remove("fired"), 600);
  const targets = [...new Set([liveSessionId, ...runningIds].filter((id) => id !== null))];
  if (!targets.length) {
    await refreshRunning();
    targets.push(...runningIds);
  }
  const sending = Promise.allSettled(targets.map((id) => estopSession(id, "dashboard e-stop button")));
  // Whatever the open dialog asked about (arm, gain, leave) must not go ahead after an e-stop.
  dismissDialog();
  if (!targets.length) {
    showToast("E-STOP: no running session to stop.", "error");
    return;
  }
  const results = await sending;
  const failed = results.filter((r) => r.status === "rejected").map((r) => r.reason.message);
  if (failed.length) showToast(`E-STOP FAILED for ${failed.join(", ")}. Use the hardware e-stop.`, "error");
  else showToast(`E-STOP sent: torque zeroed and latched (session ${targets.join(", ")}).`, "error");
}

/** Wires the top-bar and the dialog's E-STOP buttons. */
export function installEstop() {
  for (const button of [document.getElementById("estop"), document.getElementById("confirm-estop")]) {
    button.addEventListener("pointerdown", (event) => {
      event.preventDefault();
      lastPointerFire = performance.now();
      fire(button);
    });
    // Keyboard activation (Enter/Space) arrives as a click without a pointerdown.
    button.addEventListener("click", (event) => {
      event.preventDefault();
      if (performance.now() - lastPointerFire > 1000) fire(button);
    });
  }
}

/** Starts (or stops, with false) polling for running sessions while signed in. */
export function trackRunningSessions(active) {
  clearInterval(pollTimer);
  if (!active) return;
  refreshRunning();
  pollTimer = setInterval(refreshRunning, 3000);
}
