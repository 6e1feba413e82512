// Review: past sessions, filtered by the server by participant and by the date they were created
// (GET /api/sessions?participant_id=&created_from=&created_to=). The filters live in the URL
// (#/review?participant=3&from=2026-01-01&to=2026-01-31), so going back keeps them.
import { get } from "../api.js";
import { h, fmtTime, fmt } from "../dom.js";
import { toPercent } from "../assistance.js";
import { SessionStatus } from "../vocabulary.js";

const LIST_LIMIT = 1000; // the API's maximum page

/** A calendar date (yyyy-mm-dd) as the instant of its midnight in UTC, the zone of every time the
 * dashboard shows (docs/dashboard.md, Times); ``days`` moves it. */
function utcMidnightIso(date, days = 0) {
  const [y, m, d] = date.split("-").map(Number);
  return new Date(Date.UTC(y, m - 1, d + days)).toISOString();
}

/** The list request for the filters, or an error message when the dates contradict each other. */
export function sessionsQuery({ participantId, from, to }) {
  if (from && to && from > to) return { error: `The "From" date (${from}) is after the "To" date (${to}).` };
  const q = new URLSearchParams({ limit: String(LIST_LIMIT) });
  if (participantId) q.set("participant_id", participantId);
  if (from) q.set("created_from", utcMidnightIso(from));
  if (to) q.set("created_to", utcMidnightIso(to, 1)); // the API's end is exclusive: up to the end of that day
  return { path: `/api/sessions?${q}` };
}

export async function mount(container, params) {
  let participants;
  try {
    participants = await get("/api/participants");
  } catch (err) {
    container.append(h("p", { class: "banner-error" }, `Could not load participants: ${err.message}`));
    return;
  }
  const codeOf = Object.fromEntries(participants.map((p) => [p.id, p.code]));
  const participantFilter = h(
    "select",
    { id: "filter-participant" },
    h("option", { value: "" }, "All participants"),
    ...participants.map((p) => h("option", { value: p.id }, p.code)),
  );
  const from = h("input", { type: "date", id: "filter-from", "aria-describedby": "filter-error" });
  const to = h("input", { type: "date", id: "filter-to", "aria-describedby": "filter-error" });
  participantFilter.value = params.query.get("participant") || "";
  from.value = params.query.get("from") || "";
  to.value = params.query.get("to") || "";
  const body = h("tbody");
  const count = h("p", { class: "muted", id: "session-count", "aria-live": "polite" });
  const filterError = h("p", { class: "field-error", id: "filter-error", role: "alert" });

  let generation = 0;
  const render = async () => {
    const filters = { participantId: participantFilter.value, from: from.value, to: to.value };
    const keep = new URLSearchParams();
    if (filters.participantId) keep.set("participant", filters.participantId);
    if (filters.from) keep.set("from", filters.from);
    if (filters.to) keep.set("to", filters.to);
    history.replaceState(null, "", `#/review${keep.size ? `?${keep}` : ""}`);
    const request = sessionsQuery(filters);
    filterError.textContent = request.error || "";
    if (request.error) return;
    const mine = ++generation;
    let sessions;
    try {
      sessions = await get(request.path);
    } catch (err) {
      if (mine === generation) filterError.textContent = `Could not load sessions: ${err.message}`;
      return;
    }
    if (mine !== generation) return; // a newer filter change answered first
    const any = filters.participantId || filters.from || filters.to;
    count.textContent = `${sessions.length} session${sessions.length === 1 ? "" : "s"}${any ? " match the filters" : ""}`;
    body.replaceChildren(
      ...sessions.map((s) =>
        h(
          "tr",
          { dataset: { session: s.id } },
          h("td", { class: "num" }, s.id),
          h("td", {}, s.participant_code || codeOf[s.participant_id] || `#${s.participant_id}`),
          h("td", {}, fmtTime(s.started_at || s.created_at)),
          h("td", {}, s.status),
          h("td", {}, s.source),
          h("td", {}, s.model_id),
          h("td", { class: "num" }, `${fmt(toPercent(s.gain_fraction), 0)} %`),
          h(
            "td",
            { class: "row" },
            h("a", { class: "btn", href: `#/review/${s.id}`, "aria-label": `Open the report of session ${s.id}` }, "Report"),
            s.status === SessionStatus.RUNNING ? h("a", { class: "btn", href: `#/live/${s.id}` }, "Live") : null,
          ),
        ),
      ),
    );
  };
  [participantFilter, from, to].forEach((el) => el.addEventListener("change", render));

  container.append(
    h("h1", {}, "Review sessions"),
    h(
      "div",
      { class: "filters card" },
      h("div", { class: "field" }, h("label", { for: "filter-participant" }, "Participant"), participantFilter),
      h("div", { class: "field" }, h("label", { for: "filter-from" }, "Created from (date, UTC)"), from),
      h("div", { class: "field" }, h("label", { for: "filter-to" }, "Created to (date, UTC, inclusive)"), to),
      h("button", { type: "button", class: "btn btn-secondary", id: "filter-clear", onclick: () => { participantFilter.value = ""; from.value = ""; to.value = ""; render(); } }, "Clear filters"),
      count,
      filterError,
    ),
    h(
      "table",
      { id: "sessions-table" },
      h("thead", {}, h("tr", {}, ...["Session", "Participant", "Started", "Status", "Source", "Model", "Gain (% body mass)", ""].map((t) => h("th", {}, t)))),
      body,
    ),
  );
  await render();
}
