// "Lower assistance when unsure" in the live view: the estimate's confidence and, when the loop has
// scaled the gain down because the confidence stayed low, a clear warning with the scale
// (docs/dashboard.md, "The live view"). Fed with each telemetry frame's `assist` and `confidence`.
import { h, fmt } from "./dom.js";

const LOWERED_STYLE = "border:2px solid var(--warn);border-radius:10px;padding:6px 10px;font-weight:700;color:var(--warn)";

/** The last known confidence of a frame's per-tick array (null when all unknown). */
export function lastConfidence(confidence) {
  for (let i = (confidence || []).length - 1; i >= 0; i -= 1) if (confidence[i] !== null) return confidence[i];
  return null;
}

/** What the indicator says for a frame: {text, lowered}, or null to hide it. */
export function assistStatus(assist, confidence) {
  const known = lastConfidence(confidence);
  const conf = known === null ? "unknown" : fmt(known, 2);
  if (assist && assist.lowered) {
    return { text: `Assistance lowered: estimate uncertain (gain × ${fmt(assist.scale, 2)}, confidence ${conf})`, lowered: true };
  }
  if (assist && assist.lower_gain_when_unsure) return { text: `Estimate confidence ${conf} · lowers assistance when unsure`, lowered: false };
  return known === null ? null : { text: `Estimate confidence ${conf}`, lowered: false };
}

/** The indicator element and its per-frame update. */
export function createAssistIndicator() {
  const element = h("div", { id: "assist-status", class: "muted", role: "status", "aria-live": "polite", hidden: true });
  let shown = "";
  function update(msg) {
    const status = assistStatus(msg.assist, msg.confidence);
    element.hidden = status === null;
    if (status === null) return;
    const key = `${status.lowered}|${status.text}`;
    if (key === shown) return;
    shown = key;
    element.textContent = status.text;
    element.className = status.lowered ? "assist-lowered" : "muted";
    element.setAttribute("style", status.lowered ? LOWERED_STYLE : "");
  }
  return { element, update };
}
