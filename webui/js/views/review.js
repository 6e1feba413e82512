// Review: past sessions, filterable by participant and date.
import { get } from "../api.js";
import { h, fmtTime, fmt } from "../dom.js";
import { toPercent } from "../assistance.js";

export async function mount(container, params) {
  let participants;
  let sessions;
  try {
    [participants, sessions] = await Promise.all([get("/api/participants"), get("/api/sessions?limit=1000")]);
  } catch (err) {
    container.append(h("p", { class: "banner-error" }, `Could not load sessions: ${err.message}`));
    return;
  }
  const codeOf = Object.fromEntries(participants.map((p) => [p.id, p.code]));
  const participantFilter = h(
    "select",
    { id: "filter-participant" },
    h("option", { value: "" }, "All participants"),
    ...participants.map((p) => h("option", { value: p.id }, p.code)),
  );
  const from = h("input", { type: "date", id: "filter-from" });
  const to = h("input", { type: "date", id: "filter-to" });
  if (params.query.get("participant")) participantFilter.value = params.query.get("participant");
  const body = h("tbody");
  const count = h("p", { class: "muted", id: "session-count", "aria-live": "polite" });

  const render = () => {
    const pid = participantFilter.value;
    const fromMs = from.value ? new Date(`${from.value}T00:00:00`).getTime() : -Infinity;
    const toMs = to.value ? new Date(`${to.value}T23:59:59.999`).getTime() : Infinity;
    const shown = sessions.filter((s) => {
      const at = new Date(s.started_at || s.created_at).getTime();
      return (!pid || String(s.participant_id) === pid) && at >= fromMs && at <= toMs;
    });
    count.textContent = `${shown.length} of ${sessions.length} sessions`;
    body.replaceChildren(
      ...shown.map((s) =>
        h(
          "tr",
          { dataset: { session: s.id } },
          h("td", { class: "num" }, s.id),
          h("td", {}, codeOf[s.participant_id] || `#${s.participant_id}`),
          h("td", {}, fmtTime(s.started_at || s.created_at)),
          h("td", {}, s.status),
          h("td", {}, s.source),
          h("td", {}, s.model_id),
          h("td", { class: "num" }, `${fmt(toPercent(s.gain_fraction), 0)} %`),
          h(
            "td",
            { class: "row" },
            h("a", { class: "btn", href: `#/review/${s.id}`, "aria-label": `Open the report of session ${s.id}` }, "Report"),
            s.status === "running" ? h("a", { class: "btn", href: `#/live/${s.id}` }, "Live") : null,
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
      h("div", { class: "field" }, h("label", { for: "filter-from" }, "From date"), from),
      h("div", { class: "field" }, h("label", { for: "filter-to" }, "To date"), to),
      h("button", { type: "button", class: "btn btn-secondary", onclick: () => { participantFilter.value = ""; from.value = ""; to.value = ""; render(); } }, "Clear filters"),
      count,
    ),
    h(
      "table",
      { id: "sessions-table" },
      h("thead", {}, h("tr", {}, ...["Session", "Participant", "Started", "Status", "Source", "Model", "Gain", ""].map((t) => h("th", {}, t)))),
      body,
    ),
  );
  render();
}
