// The one confirmation dialog: every actuation-affecting action goes through it.
import { h } from "./dom.js";

/** Shows a modal confirmation; resolves true only when the user presses the confirm button. */
export function confirmAction({ title, body, confirmLabel = "Confirm", cancelLabel = "Cancel", danger = false }) {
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
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok"), { once: true });
    dialog.showModal();
    document.getElementById("confirm-cancel").focus();
  });
}

/** Closes the dialog if a view change happens while it is open. */
export function dismissDialog() {
  const dialog = document.getElementById("confirm");
  if (dialog.open) dialog.close("cancel");
}
