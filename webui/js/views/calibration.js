// Per-patient calibration: fine-tune a personal model on this participant's sessions with ground
// truth, one session held out, and show base vs personal model on it beside the baselines.
import { get, post } from "../api.js";
import { h, fmt, fmtTime } from "../dom.js";
import { canControl } from "../session_user.js";

const POLL_MS = 1000;
const FINISHED = ["done", "failed", "cancelled"];
// Before/after table rows: [report.table key, label].
const ROWS = [
  ["base_model", "Base model (before)"],
  ["personal_model", "Personal model (after)"],
  ["zero", "Baseline: zero"],
  ["phase_template_base", "Baseline: phase template (base)"],
  ["phase_template_personal", "Baseline: phase template (this patient)"],
];
// Peak-error columns: [measure, label, decimals].
const PEAKS = [
  ["pf_timing_error", "PF timing (% GC)", 1],
  ["df_timing_error", "DF timing (% GC)", 1],
  ["pf_magnitude_error", "PF magnitude (Nm/kg)", 3],
  ["df_magnitude_error", "DF magnitude (Nm/kg)", 3],
];

const setupLink = (participantId, modelId) =>
  `#/sessions/new?participant=${encodeURIComponent(participantId)}&model=${encodeURIComponent(modelId)}`;

/** The before/after table of a finished job's report. */
function resultTable(report) {
  const head = h("tr", {}, h("th", {}, "Held-out session"), h("th", { class: "num" }, "R²"), h("th", { class: "num" }, "RMSE"),
    ...PEAKS.map(([, label]) => h("th", { class: "num" }, `${label} raw / delivered`)));
  const body = ROWS.filter(([key]) => report.table[key]).map(([key, label]) => {
    const row = report.table[key];
    return h("tr", { "data-row": key },
      h("th", { scope: "row" }, label), h("td", { class: "num" }, fmt(row.r2, 3)), h("td", { class: "num" }, fmt(row.rmse, 3)),
      ...PEAKS.map(([m, , d]) => h("td", { class: "num" }, `${fmt(row[`${m}_raw`], d)} / ${fmt(row[`${m}_delivered`], d)}`)));
  });
  return h("div", { class: "calib-table" }, h("table", { id: "calib-result" }, h("thead", {}, head), h("tbody", {}, ...body)));
}

export async function mount(container, params) {
  const id = Number(params.id);
  let participant;
  let sessions;
  let models;
  try {
    [participant, sessions, models] = await Promise.all([
      get(`/api/participants/${id}`), get(`/api/participants/${id}/calibration-sessions`), get(`/api/models?participant_id=${id}`),
    ]);
  } catch (err) {
    container.append(h("p", { class: "banner-error" }, `Could not load calibration data: ${err.message}`));
    return null;
  }
  let timer = null;
  const stopPolling = () => { if (timer) clearTimeout(timer); timer = null; };
  const defaultModel = models.find((m) => m.is_default);
  const personal = models.filter((m) => m.participant_id === id);

  container.append(h("div", { class: "row" }, h("h1", { class: "grow" }, `Personal model · ${participant.code}`),
    h("a", { class: "btn", href: `#/participants/${id}/trends` }, "Trends")));
  container.append(h("p", { class: "calib-text" },
    "Fine-tunes the estimator on this participant's sessions with ground truth (uploaded lab trials or simulated sessions). "
    + "One session is held out: the table compares the base and the personal model on it, data neither trained on."));

  const usable = sessions.filter((s) => s.ground_truth);
  const boxes = usable.map((s) => h("input", { type: "checkbox", id: `calib-s-${s.session_id}`, value: s.session_id, checked: true }));
  const heldOut = h("select", { id: "calib-held-out" });
  const baseSelect = h("select", { id: "calib-base" },
    ...models.filter((m) => m.participant_id === null || m.participant_id === undefined || m.participant_id === id)
      .map((m) => h("option", { value: m.model_id, selected: m.is_default }, `${m.model_id}${m.is_default ? " (default)" : m.participant_id ? " (personal)" : ""}`)));
  const chosen = () => boxes.filter((b) => b.checked).map((b) => Number(b.value)).sort((a, b) => a - b);
  const refreshHeldOut = () => {
    const ids = chosen();
    const keep = ids.includes(Number(heldOut.value)) ? Number(heldOut.value) : ids[ids.length - 1];
    heldOut.replaceChildren(...ids.map((sid) => h("option", { value: sid, selected: sid === keep }, `Session ${sid}`)));
  };
  const error = h("div", { class: "field-error", id: "calib-error", role: "alert" });
  const start = h("button", { type: "submit", class: "btn btn-primary", id: "calib-start", disabled: !canControl() }, "Start calibration");
  const cancel = h("button", { type: "button", class: "btn btn-danger", id: "calib-cancel", hidden: true }, "Cancel");
  const bar = h("progress", { id: "calib-progress", max: 1, value: 0, class: "calib-progress" });
  const status = h("div", { id: "calib-status", class: "calib-text", "aria-live": "polite" });
  const progressCard = h("section", { class: "card", id: "calib-progress-card", hidden: true }, h("h2", {}, "Progress"), bar, status, h("div", { class: "form-actions" }, cancel));
  const result = h("section", { class: "card", id: "calib-result-card", hidden: true });

  const sessionList = usable.length
    ? h("div", { class: "calib-sessions", id: "calib-sessions" }, ...usable.map((s, i) =>
      h("label", { class: "calib-choice", for: boxes[i].id }, boxes[i],
        h("span", {}, `Session ${s.session_id} · ${fmtTime(s.created_at)} · ${s.source} · ground truth ${s.ground_truth}`))))
    : h("p", { class: "banner-error", id: "calib-none" }, "No session of this participant has ground truth yet: upload a lab trial in Review first.");
  const unusable = sessions.filter((s) => !s.ground_truth);
  const form = h("form", { class: "card", id: "calib-form" },
    h("h2", {}, "Sessions to calibrate on"), sessionList,
    unusable.length ? h("p", { class: "calib-text muted" }, `${unusable.length} session(s) without ground truth are not offered.`) : null,
    h("div", { class: "form-grid" },
      h("div", { class: "field" }, h("label", { for: "calib-held-out" }, "Held-out session (test only)"), heldOut),
      h("div", { class: "field" }, h("label", { for: "calib-base" }, "Start from model"), baseSelect)),
    error, h("div", { class: "form-actions" }, start));
  form.addEventListener("change", refreshHeldOut);

  const showModels = () => {
    if (!personal.length) return null;
    return h("section", { class: "card", id: "calib-models" }, h("h2", {}, "Personal models of this participant"),
      h("ul", { class: "calib-list" }, ...personal.map((m) => h("li", {}, h("span", { class: "grow" }, `${m.model_id} · R² on held-out ${fmt(m.metrics?.held_out?.r2, 3)}`),
        h("a", { class: "btn", href: setupLink(id, m.model_id) }, "Use this model")))),
      defaultModel ? h("a", { class: "btn btn-secondary", id: "calib-revert-default", href: setupLink(id, defaultModel.model_id) }, "Revert to default") : null);
  };

  const showResult = (job) => {
    result.hidden = false;
    const report = job.report;
    const before = report.table.base_model.r2;
    const after = report.table.personal_model.r2;
    const better = after !== null && before !== null && after > before;
    result.replaceChildren(
      h("h2", {}, "Before and after on the held-out session"),
      h("p", { class: better ? "calib-verdict calib-better" : "calib-verdict calib-worse", id: "calib-verdict" },
        better ? `The personal model fits better: R² ${fmt(before, 3)} → ${fmt(after, 3)}.`
          : `The personal model does not fit better (R² ${fmt(before, 3)} → ${fmt(after, 3)}); keep the default.`),
      report.beats_personal_template ? null : h("p", { class: "calib-text", id: "calib-template-note" },
        `It does not beat this patient's own phase template (R² ${fmt(report.table.phase_template_personal.r2, 3)}), which knows only the gait phase.`),
      resultTable(report),
      h("p", { class: "calib-text muted" }, `Peak errors are mean |errors| over the held-out strides; "delivered" is after the loop's 7 Hz assist filter. Trained on ${report.held_in.length} session(s), ${report.epochs_run} epoch(s), ${fmt(report.wall_time_s, 0)} s. Model ${job.model_id}.`),
      h("div", { class: "form-actions" },
        h("a", { class: "btn btn-primary", id: "calib-use", href: setupLink(id, job.model_id) }, "Use this model"),
        defaultModel ? h("a", { class: "btn btn-secondary", id: "calib-revert", href: setupLink(id, defaultModel.model_id) }, "Revert to default") : null),
    );
  };

  const poll = async (jobId) => {
    let job;
    try {
      job = await get(`/api/participants/${id}/calibrations/${jobId}`);
    } catch (err) {
      status.textContent = `Could not read the job: ${err.message}`;
      timer = setTimeout(() => poll(jobId), POLL_MS);
      return;
    }
    bar.value = job.progress;
    status.textContent = `${job.status} · ${Math.round(job.progress * 100)} % · ${job.message}`;
    progressCard.dataset.status = job.status;
    if (!FINISHED.includes(job.status)) {
      timer = setTimeout(() => poll(jobId), POLL_MS);
      return;
    }
    cancel.hidden = true;
    start.disabled = false;
    if (job.status === "done") showResult(job);
    else if (job.status === "failed") error.textContent = `Calibration failed: ${job.error || job.message}`;
  };

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    error.textContent = "";
    const ids = chosen();
    if (ids.length < 2) {
      error.textContent = "Choose at least 2 sessions: one is held out to test the personal model.";
      return;
    }
    start.disabled = true;
    result.hidden = true;
    try {
      const job = await post(`/api/participants/${id}/calibrations`, {
        session_ids: ids, held_out_session_id: Number(heldOut.value), base_model_id: baseSelect.value || undefined,
      });
      progressCard.hidden = false;
      cancel.hidden = false;
      cancel.onclick = async () => {
        cancel.disabled = true;
        try { await post(`/api/participants/${id}/calibrations/${job.job_id}/cancel`); } catch (err) { error.textContent = `Could not cancel: ${err.message}`; }
        cancel.disabled = false;
      };
      stopPolling();
      poll(job.job_id);
    } catch (err) {
      error.textContent = `Could not start: ${err.message}`;
      start.disabled = false;
    }
  });

  container.append(form, progressCard, result);
  const listed = showModels();
  if (listed) container.append(listed);
  refreshHeldOut();
  return stopPolling;
}
