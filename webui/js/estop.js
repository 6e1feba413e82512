// The global software e-stop: acts on the first touch (pointerdown) on every page, from the top
// bar, from inside the confirmation dialog (a modal dialog makes the rest of the page inert), and
// from the keyboard (Ctrl+Shift+E twice, estop_shortcut.js). It reaches the session on screen and
// every running session, and says so on the button (estop_reach.js). A tap stays pending for each
// session until the server confirms it, resent meanwhile (estop_delivery.js), with a red banner
// while it is not delivered (estop_banner.js).
// It complements, and never replaces, the hardware e-stop on the device.
import { get } from "./api.js";
import { dismissDialog } from "./dialog.js";
import { createEstopBanner } from "./estop_banner.js";
import { EstopDelivery } from "./estop_delivery.js";
import { listOf, reachText, sessionName, setLiveTarget, setRunningTargets, targets } from "./estop_reach.js";
import { SHORTCUT_TEXT, installEstopShortcut } from "./estop_shortcut.js";
import { showToast } from "./toast.js";
import { SessionStatus } from "./vocabulary.js";

const BUTTON_REASON = "dashboard e-stop button";
const RUNNING_POLL_MS = 3000;

let pollTimer = null;
let lastPointerFire = 0;
let banner = null;
let delivery = null;

/** The e-stop buttons' second line and accessible names: whom a tap now reaches. */
function renderReach() {
  const { sub, aria } = reachText(targets(), SHORTCUT_TEXT);
  const subEl = document.getElementById("estop-sub");
  if (subEl && subEl.textContent !== sub) subEl.textContent = sub;
  for (const id of ["estop", "confirm-estop"]) document.getElementById(id)?.setAttribute("aria-label", aria);
}

/** The live view tells the e-stop which session is on screen (null: none, or it has ended). */
export function setLiveSession(id, participantCode = null) {
  setLiveTarget(id, participantCode);
  renderReach();
}

/** Polls the running sessions; resolves to null, or to why they could not be read (the last list is kept). */
async function refreshRunning() {
  try {
    const sessions = await get("/api/sessions");
    setRunningTargets((sessions || []).filter((s) => s.status === SessionStatus.RUNNING));
    renderReach();
    return null;
  } catch (err) {
    return err.status === 401 ? "this tablet is not signed in" : "the server cannot be reached";
  }
}

/**
 * E-stop sessions `ids` with `reason`; resolves with each one's answer once the server has
 * confirmed all ({id, outcome: "stopped" | "ended" | "missing", ...}). Until then they stay
 * pending and the banner shows; `estopSessions` never rejects.
 */
export function estopSessions(list, reason) {
  return delivery.request(list, reason, Date.now());
}

/** The words of a settled e-stop for a toast. */
function toastText(results) {
  const stopped = results.filter((r) => r.outcome === "stopped").map(sessionName);
  const other = results.filter((r) => r.outcome !== "stopped").map((r) => `${sessionName(r)} ${r.outcome === "ended" ? "had already ended" : "does not exist"}`);
  const parts = [];
  if (stopped.length) parts.push(`E-STOP sent: torque zeroed and latched on ${listOf(stopped)}.`);
  if (other.length) parts.push(`${stopped.length ? "" : "E-STOP: "}${listOf(other)} (no torque to stop).`);
  return parts.join(" ");
}

async function fire(button) {
  button.classList.add("fired");
  setTimeout(() => button.classList.remove("fired"), 600);
  banner.clearDelivered();
  let list = targets();
  // Whatever the open dialog asked about (arm, gain, leave) must not go ahead after an e-stop.
  dismissDialog();
  if (!list.length) {
    const failed = await refreshRunning();
    if (failed) {
      showToast(`E-STOP: ${failed}, so the running sessions are not known here. Use the hardware e-stop.`, "error", 10_000);
      return;
    }
    list = targets();
  }
  if (!list.length) {
    showToast("E-STOP: no running session to stop.", "error");
    return;
  }
  const results = await estopSessions(list, BUTTON_REASON);
  if (banner.state() !== "delivered") showToast(toastText(results), "error");
}

/** Wires the top-bar and the dialog's E-STOP buttons, the keyboard shortcut and the banner. */
export function installEstop() {
  banner = createEstopBanner(document.getElementById("estop-pending"));
  delivery = new EstopDelivery({ onChange: () => banner.render(delivery) });
  const topBar = document.getElementById("estop");
  for (const button of [topBar, document.getElementById("confirm-estop")]) {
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
  installEstopShortcut({
    fire: () => fire(topBar),
    armed: () => showToast("Press Ctrl+Shift+E once more within 1 s to E-STOP.", "info", 1500),
  });
  renderReach();
}

/** Starts (or stops, with false: signed out, nothing known any more) polling for running sessions. */
export function trackRunningSessions(active) {
  clearInterval(pollTimer);
  if (!active) {
    setRunningTargets([]);
    renderReach();
    return;
  }
  refreshRunning();
  pollTimer = setInterval(refreshRunning, RUNNING_POLL_MS);
}
