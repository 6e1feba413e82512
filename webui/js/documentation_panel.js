// A session's clinical documentation (GET/POST /api/sessions/{id}/documentation, notes, ratings,
// adverse-events, sign-off; docs/api.md "Session documentation"). The live view mounts the compact
// panel (a note and a comfort/exertion rating); the review page the full one (adverse events, the
// entries so far, the clinician's sign-off, then addenda only).
import { get, post } from "./api.js";
import { h, fmtTime } from "./dom.js";
import { confirmAction } from "./dialog.js";

/** Borg's 6–20 scale with its verbal anchors (Borg 1982), as read out to the participant. */
const BORG_ANCHORS = {
  6: "no exertion", 7: "extremely light", 9: "very light", 11: "light", 13: "somewhat hard",
  15: "hard (heavy)", 17: "very hard", 19: "extremely hard", 20: "maximal exertion",
};
const COMFORT_ANCHORS = { 0: "very uncomfortable", 5: "neutral", 10: "fully comfortable" };
const POINTS = [["before", "Before walking"], ["during", "During walking"], ["after", "After walking"]];
const CATEGORIES = [["fall", "Fall"], ["near_fall", "Near-fall"], ["pain", "Pain"], ["skin", "Skin (pressure, abrasion)"], ["device", "Device"], ["other", "Other"]];
const SEVERITIES = [["mild", "Mild"], ["moderate", "Moderate"], ["severe", "Severe"]];
const labelOf = (pairs, key) => (pairs.find(([k]) => k === key) || [key, key])[1];

function scaleSelect(id, lo, hi, anchors) {
  const options = [h("option", { value: "" }, "not rated")];
  for (let v = lo; v <= hi; v += 1) options.push(h("option", { value: v }, anchors[v] ? `${v} · ${anchors[v]}` : String(v)));
  return h("select", { id }, ...options);
}

const choice = (id, pairs, selected) =>
  h("select", { id }, ...pairs.map(([value, label]) => h("option", { value, selected: value === selected }, label)));

const field = (id, label, control) => h("div", { class: "field" }, h("label", { for: id }, label), control);

/** One documented entry as a sentence: who, when, what. */
export function entryText(kind, e) {
  const when = `${fmtTime(e.at)}, ${e.author}`;
  if (kind === "rating") {
    const parts = [];
    if (e.comfort_0_to_10 !== null) parts.push(`comfort ${e.comfort_0_to_10}/10`);
    if (e.borg_rpe_6_to_20 !== null) parts.push(`Borg RPE ${e.borg_rpe_6_to_20} (6–20)`);
    return `${labelOf(POINTS, e.point)}: ${parts.join(", ")} — ${when}`;
  }
  if (kind === "adverse") return `${labelOf(CATEGORIES, e.category)}, ${e.severity}: ${e.description} — ${when}`;
  return `${e.kind === "addendum" ? "Addendum" : "Note"}: ${e.text} — ${when}`;
}

/**
 * The documentation panel of session ``sessionId``. ``full`` adds adverse events, the entries and
 * the sign-off (the review page); ``canWrite`` (operator) shows the forms.
 * Returns {element, refresh}.
 */
export function documentationPanel({ sessionId, canWrite, full = false, sessionEnded = () => true }) {
  const status = h("p", { id: "doc-status", role: "status", "aria-live": "polite" });
  const count = h("p", { class: "muted", id: "doc-count" });
  const error = h("p", { class: "banner-error", id: "doc-error", role: "alert", hidden: true });
  const say = (text) => { status.textContent = text; error.hidden = true; };
  const fail = (err) => { error.textContent = err.message; error.hidden = false; };

  const noteText = h("textarea", { id: "doc-note-text", rows: 2, maxlength: 4000, placeholder: "What you observed, what you changed and why" });
  const noteButton = h("button", { type: "button", class: "btn btn-primary", id: "doc-note-add" }, "Add note");
  const point = choice("doc-rating-point", POINTS, full ? "after" : "during");
  const comfort = scaleSelect("doc-comfort", 0, 10, COMFORT_ANCHORS);
  const rpe = scaleSelect("doc-rpe", 6, 20, BORG_ANCHORS);
  const ratingButton = h("button", { type: "button", class: "btn btn-primary", id: "doc-rating-add" }, "Save rating");
  const noteForm = h("div", { class: "doc-form", id: "doc-note-form" }, field("doc-note-text", "Note", noteText), h("div", { class: "row" }, noteButton));
  const ratingForm = h(
    "div",
    { class: "doc-form", id: "doc-rating-form" },
    h("div", { class: "row" }, field("doc-rating-point", "When", point), field("doc-comfort", "Comfort (0–10)", comfort), field("doc-rpe", "Borg RPE (6–20)", rpe)),
    h("div", { class: "row" }, ratingButton),
  );

  const category = choice("doc-ae-category", CATEGORIES, "near_fall");
  const severity = choice("doc-ae-severity", SEVERITIES, "mild");
  const aeText = h("textarea", { id: "doc-ae-text", rows: 2, maxlength: 4000, placeholder: "What happened, what was done" });
  const aeButton = h("button", { type: "button", class: "btn btn-danger", id: "doc-ae-add" }, "Record adverse event");
  const aeForm = h(
    "div",
    { class: "doc-form", id: "doc-ae-form" },
    h("h3", {}, "Adverse event"),
    h("div", { class: "row" }, field("doc-ae-category", "Kind", category), field("doc-ae-severity", "Severity", severity)),
    field("doc-ae-text", "What happened", aeText),
    h("div", { class: "row" }, aeButton),
  );
  const signText = h("textarea", { id: "doc-signoff-text", rows: 2, maxlength: 2000, placeholder: "Optional statement, e.g. reviewed with the participant" });
  const signButton = h("button", { type: "button", class: "btn btn-primary", id: "doc-signoff" }, "Sign off…");
  const signForm = h("div", { class: "doc-form", id: "doc-signoff-form" }, h("h3", {}, "Clinician sign-off"), field("doc-signoff-text", "Statement", signText), h("div", { class: "row" }, signButton));
  const signedLine = h("p", { id: "doc-signed", hidden: true });
  const entries = h("ul", { id: "doc-entries", class: "doc-entries" });

  const element = h(
    "section",
    { class: "card documentation", id: "documentation", "aria-labelledby": "doc-title" },
    h("h2", { id: "doc-title" }, full ? "Session documentation" : "Note and rating"),
    signedLine,
    canWrite ? [noteForm, ratingForm, full ? aeForm : null, full ? signForm : null] : h("p", { class: "muted" }, "Viewers read the documentation; operators write it."),
    status,
    error,
    count,
    full ? h("h3", {}, "Documented so far") : null,
    full ? entries : null,
  );

  let signed = null;
  function render(doc) {
    signed = doc.sign_off;
    const n = `${doc.notes.length} note${doc.notes.length === 1 ? "" : "s"}, ${doc.ratings.length} rating${doc.ratings.length === 1 ? "" : "s"}, ${doc.adverse_events.length} adverse event${doc.adverse_events.length === 1 ? "" : "s"}`;
    count.textContent = `${n} so far.`;
    signedLine.hidden = !signed;
    if (signed) {
      signedLine.replaceChildren(h("b", {}, `Signed off by ${signed.signed_by} at ${fmtTime(signed.signed_at)}`), signed.statement ? `: “${signed.statement}”` : "", ". Read-only: add an addendum to correct or complete it.");
    }
    [ratingForm, aeForm, signForm].forEach((el) => { el.hidden = Boolean(signed); });
    signForm.hidden = Boolean(signed) || !sessionEnded();
    noteForm.querySelector("label").textContent = signed ? "Addendum" : "Note";
    noteButton.textContent = signed ? "Add addendum" : "Add note";
    const items = [
      ...doc.notes.map((e) => ["note", e]),
      ...doc.ratings.map((e) => ["rating", e]),
      ...doc.adverse_events.map((e) => ["adverse", e]),
    ].sort((a, b) => new Date(a[1].at) - new Date(b[1].at));
    entries.replaceChildren(
      ...(items.length ? items.map(([kind, e]) => h("li", { dataset: { kind } }, entryText(kind, e))) : [h("li", { class: "muted" }, "Nothing documented yet.")]),
    );
  }

  async function refresh() {
    try {
      render(await get(`/api/sessions/${sessionId}/documentation`));
    } catch (err) {
      fail(err);
    }
  }

  async function send(button, path, body, done) {
    button.disabled = true;
    try {
      await post(`/api/sessions/${sessionId}/${path}`, body);
      await refresh();
      done();
    } catch (err) {
      fail(err);
    } finally {
      button.disabled = false;
    }
  }

  noteButton.addEventListener("click", () => {
    const text = noteText.value.trim();
    if (!text) return fail(new Error("Write the note first: it is empty."));
    const kind = signed ? "addendum" : "note";
    return send(noteButton, "notes", { text, kind }, () => { noteText.value = ""; say(`${kind === "addendum" ? "Addendum" : "Note"} saved.`); });
  });
  ratingButton.addEventListener("click", () => {
    const body = { point: point.value };
    if (comfort.value !== "") body.comfort_0_to_10 = Number(comfort.value);
    if (rpe.value !== "") body.borg_rpe_6_to_20 = Number(rpe.value);
    if (body.comfort_0_to_10 === undefined && body.borg_rpe_6_to_20 === undefined) {
      return fail(new Error("Choose a comfort (0–10) or a Borg RPE (6–20) rating, or both."));
    }
    return send(ratingButton, "ratings", body, () => {
      comfort.value = "";
      rpe.value = "";
      say(`Rating saved (${labelOf(POINTS, body.point).toLowerCase()}).`);
    });
  });
  aeButton.addEventListener("click", () => {
    const description = aeText.value.trim();
    if (!description) return fail(new Error("Describe what happened: the adverse event needs a description."));
    return send(aeButton, "adverse-events", { category: category.value, severity: severity.value, description }, () => {
      aeText.value = "";
      say("Adverse event recorded.");
    });
  });
  signButton.addEventListener("click", async () => {
    const ok = await confirmAction({
      title: `Sign off session ${sessionId}?`,
      body: "After the sign-off the notes, ratings and adverse events are read-only; corrections go in addenda.",
      confirmLabel: "Sign off",
    });
    if (!ok) return;
    await send(signButton, "sign-off", { statement: signText.value.trim() }, () => { signText.value = ""; say("Signed off."); });
  });

  refresh();
  return { element, refresh };
}
