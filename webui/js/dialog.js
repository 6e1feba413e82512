// The one confirmation dialog: every actuation-affecting action goes through it.
import { h } from "./dom.js";

/**
 * Shows the modal dialog; resolves with the button pressed: "ok", "cancel", or "" when it was
 * dismissed (Escape, or a view change), so that a question with two answers can tell "neither".
 */
export function chooseAction({ title, body, confirmLabel = "Confirm", cancelLabel = "Cancel", danger = false }) {
  const dialog = document.getElementById("confirm");
  document.getElementById("confirm-title").textContent = title;
  const bodyEl = document.getElementById("confirm-body");
  bodyEl.replaceChildren(...(Array.isArray(body) ? body : [body]).map((b) => (b instanceof Node ? b : h("p", {}, b))));
  const ok = document.getElementById("confirm-ok");
  ok.textContent = confirmLabel;
  ok.className = danger ? "btn btn-danger" : "btn btn-primary";
  document.getElementById("confirm-cancel").textContent = cancelLabel;
  dialog.returnValue = "";
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => resolve(dialog.returnValue), { once: true });
    dialog.showModal();
    document.getElementById("confirm-cancel").focus();
  });
}

/** Shows a modal confirmation; resolves true only when the user presses the confirm button. */
export async function confirmAction(options) {
  return (await chooseAction(options)) === "ok";
}

/** Closes the dialog if a view change happens while it is open. */
export function dismissDialog() {
  const dialog = document.getElementById("confirm");
  if (dialog.open) dialog.close("");
}
