// The pending e-stop banner, under the top bar on every page: red and persistent (not a toast)
// while a tapped e-stop has not been confirmed by the server, saying in plain words that it has NOT
// been delivered and that the hardware e-stop is needed now; then, once every session has answered,
// a confirmation that names them. It appears on the first failed try, or when the server has not
// answered within SHOW_AFTER_MS (a half-open link fails slowly).
import { h } from "./dom.js";
import { RESEND_MS } from "./estop_delivery.js";
import { listOf, sessionName } from "./estop_reach.js";

const SHOW_AFTER_MS = 1000;
const DELIVERED_SHOWN_MS = 15_000;

const seconds = (ms) => `${(Math.max(0, ms) / 1000).toFixed(1)} s`;

function settledText(s) {
  const name = sessionName(s);
  if (s.outcome === "stopped") return `${name} e-stopped ${seconds(s.deliveredAtMs - s.tappedAtMs)} after the tap`;
  if (s.outcome === "ended") return `${name} had already ended (no torque)`;
  return `${name} does not exist on this server`;
}

/** The banner (#estop-pending in index.html): render(delivery) after every change, clearDelivered()
 * on a new tap; state() is "hidden", "pending" or "delivered". */
export function createEstopBanner(element) {
  let state = "hidden";
  const batch = new Set(); // ids shown as pending since the banner appeared
  let hideTimer = null;
  // Keep the banner just under the sticky top bar, whatever its height on this screen.
  const bar = document.querySelector(".topbar");
  if (bar && typeof ResizeObserver === "function") {
    new ResizeObserver(() => document.documentElement.style.setProperty("--topbar-height", `${bar.offsetHeight}px`)).observe(bar);
  }

  function show(kind, ...children) {
    state = kind;
    element.dataset.state = kind;
    element.hidden = false;
    element.replaceChildren(...children);
  }

  function hide() {
    state = "hidden";
    element.hidden = true;
    delete element.dataset.state;
  }

  function render(delivery) {
    const now = Date.now();
    const pending = delivery.pendingList();
    if (state !== "pending" && !pending.some((e) => e.error || now - e.tappedAtMs > SHOW_AFTER_MS)) return;
    if (pending.length) {
      clearTimeout(hideTimer);
      for (const e of pending) batch.add(e.id);
      const first = pending[0];
      const tries = pending.reduce((n, e) => n + e.tries, 0);
      const why = [...new Set(pending.map((e) => e.error).filter(Boolean))].join("; ") || "no answer yet";
      show(
        "pending",
        h("strong", { class: "estop-pending-title" }, "E-STOP NOT DELIVERED. Press the HARDWARE E-STOP now."),
        h(
          "span",
          { id: "estop-pending-detail" },
          `The server has not confirmed the e-stop of ${listOf(pending.map(sessionName))}: ${why}. `
            + `Assistance may still be on. Sending it again every ${RESEND_MS / 1000} s (${seconds(now - first.tappedAtMs)} since the tap, ${tries} ${tries === 1 ? "try" : "tries"}).`,
        ),
      );
      return;
    }
    // Every session of the batch has answered: the newest answer of each.
    const answers = new Map(delivery.settled.filter((s) => batch.has(s.id)).map((s) => [s.id, s]));
    batch.clear();
    const dismiss = h("button", { type: "button", class: "btn btn-quiet", id: "estop-pending-dismiss" }, "Dismiss");
    dismiss.addEventListener("click", hide);
    show(
      "delivered",
      h("strong", { class: "estop-pending-title" }, "E-STOP delivered."),
      h(
        "span",
        { id: "estop-pending-detail" },
        `${listOf([...answers.values()].map(settledText))}.${[...answers.values()].some((s) => s.outcome === "stopped") ? " Torque is zero and latched until RE-ARM." : ""}`,
      ),
      dismiss,
    );
    hideTimer = setTimeout(hide, DELIVERED_SHOWN_MS);
  }

  /** A new tap: an old confirmation on screen would be mistaken for this one's. */
  function clearDelivered() {
    if (state === "delivered") hide();
  }

  return { render, clearDelivered, state: () => state };
}
