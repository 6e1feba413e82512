// Per-patient calibration: fine-tune a personal model on this participant's sessions with ground
// truth, one session held out, and show base vs personal model on it beside the baselines.
import { get, post } from "../api.js";
import { h, fmt, fmtTime } from "../dom.js";
import { canControl } from "../session_user.js";

const POLL_MS = 1000;
const FINISHED = ["done", "failed", "cancelled"];
// A job's status in words (server/calibration.py's statuses); the progress line never repeats it.
const STATUS_WORDS = { queued: "Waiting to start", running: "Training", paused: "Paused", done: "Done", failed: "Failed", cancelled: "Cancelled" };
// Peak timing (% gait cycle): a change of this size counts as meaningful, the working threshold
// the trends page uses (server/review/trends.py, docs/api.md "Trends"). Smaller changes are still
// shown, and said to be under it.
const TIMING_MEANINGFUL_PCT = 2.0;

/** Text for the page: a missing value reads "—" (never "null" or "undefined"). */
const said = (value) => (value === null || value === undefined || value === "" ? "—" : String(value));

/** The progress line: "Training · 42 % · epoch 3/40, batch 2/5"; once finished, one plain sentence. */
export function progressLine(job) {
  const word = STATUS_WORDS[job.status] || said(job.status);
  const raw = String(job.message ?? "");
  const message = raw === job.status ? "" : raw.startsWith(`${job.status}:`) ? raw.slice(job.status.length + 1).trim() : raw;
  if (job.status === "done") return "Done: the personal model is ready (below).";
  if (job.status === "cancelled") return "Cancelled: no personal model was made.";
  if (job.status === "failed") return `Failed: ${said(job.error || message)}`;
  return [word, `${Math.round((job.progress || 0) * 100)} %`, message].filter(Boolean).join(" · ");
}

/**
 * The delivered timing beside the fit: "fits better" must not hide that the torque as delivered
 * (after the loop's 7 Hz filter) peaks further from the true peak than with the base model.
 */
export function timingChange(report) {
  const before = report.table.base_model || {};
  const after = report.table.personal_model || {};
  return [["pf_timing_error", "Push-off (plantarflexion) peak"], ["df_timing_error", "Dorsiflexion peak"]].map(([m, label]) => {
    const b = before[`${m}_delivered`];
    const a = after[`${m}_delivered`];
    const head = `${label} timing of the delivered torque`;
    if (!Number.isFinite(b) || !Number.isFinite(a)) return { measure: m, worse: false, text: `${head}: not measured on the held-out session.` };
    const delta = Math.round((a - b) * 10) / 10;
    const size = Math.abs(delta) >= TIMING_MEANINGFUL_PCT ? "a meaningful change" : `under the ${TIMING_MEANINGFUL_PCT} % counted as a meaningful change`;
    const change = delta === 0 ? "unchanged" : `${delta > 0 ? "worse" : "better"} by ${fmt(Math.abs(delta), 1)} % of the gait cycle (${size})`;
    return { measure: m, worse: delta > 0, text: `${head}: ${change}; mean error ${fmt(b, 1)} → ${fmt(a, 1)} % gait cycle.` };
  });
}

/** The verdict on the held-out session: the fit (R²) and, never hidden by it, the delivered timing. */
export function verdict(report) {
  const before = report.table.base_model?.r2;
  const after = report.table.personal_model?.r2;
  const better = Number.isFinite(after) && Number.isFinite(before) && after > before;
  const timing = timingChange(report);
  const worse = timing.filter((t) => t.worse).map((t) => (t.measure.startsWith("pf") ? "push-off" : "dorsiflexion"));
  const fit = `R² ${fmt(before, 3)} → ${fmt(after, 3)}`;
  if (!better) return { better, timingWorse: worse.length > 0, timing, text: `The personal model does not fit better (${fit}); keep the default.`, advice: "" };
  return {
    better,
    timingWorse: worse.length > 0,
    timing,
    text: worse.length
      ? `The personal model fits the moment curve better (${fit}), but the delivered ${worse.join(" and ")} peak timing got worse (below).`
      : `The personal model fits better: ${fit}, and the delivered peak timing did not get worse.`,
    advice: worse.length
      ? "Assistance follows the delivered torque: a peak further from the true one gives the push at the wrong moment of the stride. Weigh this before using the personal model, and watch the timing in the live view if you do."
      : "",
  };
}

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
  // Ticked = trained on. The held-out session is tested on only: its box is cleared and locked
  // while it is held out, so nothing on the page says the personal model learnt from it.
  const boxes = usable.map((s) => h("input", { type: "checkbox", id: `calib-s-${s.session_id}`, value: s.session_id, checked: true }));
  const heldOutTags = usable.map((s) => h("span", { class: "calib-held-tag", id: `calib-held-tag-${s.session_id}`, hidden: true }, "held out: test only"));
  const heldOut = h("select", { id: "calib-held-out" },
    ...[...usable].sort((a, b) => b.session_id - a.session_id).map((s) => h("option", { value: s.session_id }, `Session ${s.session_id}`)));
  const baseSelect = h("select", { id: "calib-base" },
    ...models.filter((m) => m.participant_id === null || m.participant_id === undefined || m.participant_id === id)
      .map((m) => h("option", { value: m.model_id, selected: m.is_default }, `${m.model_id}${m.is_default ? " (default)" : m.participant_id ? " (personal)" : ""}`)));
  const trainOn = () => boxes.filter((b) => b.checked && !b.disabled).map((b) => Number(b.value)).sort((a, b) => a - b);
  let lastHeldOut = null;
  const refreshHeldOut = () => {
    const held = Number(heldOut.value);
    boxes.forEach((box, i) => {
      const isHeld = Number(box.value) === held;
      if (isHeld) box.checked = false;
      else if (Number(box.value) === lastHeldOut) box.checked = true; // back to training, as before it was held out
      box.disabled = isHeld || !canControl();
      heldOutTags[i].hidden = !isHeld;
    });
    lastHeldOut = held;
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
        h("span", {}, `Session ${s.session_id} · ${fmtTime(s.created_at)} · ${said(s.source)} · ground truth ${said(s.ground_truth)}`), heldOutTags[i])))
    : h("p", { class: "banner-error", id: "calib-none" }, "No session of this participant has ground truth yet: upload a lab trial in Review first.");
  const unusable = sessions.filter((s) => !s.ground_truth);
  const form = h("form", { class: "card", id: "calib-form" },
    h("h2", {}, "Sessions to train on"), sessionList,
    unusable.length ? h("p", { class: "calib-text muted" }, `${unusable.length} session(s) without ground truth are not offered.`) : null,
    h("div", { class: "form-grid" },
      h("div", { class: "field" }, h("label", { for: "calib-held-out" }, "Held-out session (test only)"), heldOut),
      h("div", { class: "field" }, h("label", { for: "calib-base" }, "Start from model"), baseSelect)),
    error, h("div", { class: "form-actions" }, start));
  heldOut.addEventListener("change", refreshHeldOut);

  const showModels = () => {
    if (!personal.length) return null;
    return h("section", { class: "card", id: "calib-models" }, h("h2", {}, "Personal models of this participant"),
      h("ul", { class: "calib-list" }, ...personal.map((m) => h("li", {}, h("span", { class: "grow" }, `${said(m.model_id)} · R² on held-out ${fmt(m.metrics?.held_out?.r2, 3)}`),
        h("a", { class: "btn", href: setupLink(id, m.model_id) }, "Use this model")))),
      defaultModel ? h("a", { class: "btn btn-secondary", id: "calib-revert-default", href: setupLink(id, defaultModel.model_id) }, "Revert to default") : null);
  };

  const showResult = (job) => {
    result.hidden = false;
    const report = job.report;
    const v = verdict(report);
    // h() drops null children; replaceChildren() would print them as the text "null".
    result.replaceChildren(...[
      h("h2", {}, `Before and after on held-out session ${said(job.held_out_session_id)}`),
      h("p", { class: v.better && !v.timingWorse ? "calib-verdict calib-better" : "calib-verdict calib-worse", id: "calib-verdict" }, v.text),
      h("ul", { class: "calib-timing", id: "calib-timing" }, ...v.timing.map((t) => h("li", { class: t.worse ? "calib-worse" : "", dataset: { measure: t.measure, worse: String(t.worse) } }, t.text))),
      v.advice ? h("p", { class: "calib-text", id: "calib-timing-advice" }, v.advice) : null,
      report.beats_personal_template ? null : h("p", { class: "calib-text", id: "calib-template-note" },
        `It does not beat this patient's own phase template (R² ${fmt(report.table.phase_template_personal.r2, 3)}), which knows only the gait phase.`),
      resultTable(report),
      h("p", { class: "calib-text muted" }, `Peak errors are mean |errors| over the held-out strides; "delivered" is after the loop's 7 Hz assist filter. Trained on ${said(report.held_in?.length)} session(s), ${said(report.epochs_run)} epoch(s), ${fmt(report.wall_time_s, 0)} s. Model ${said(job.model_id)}.`),
      h("div", { class: "form-actions" },
        h("a", { class: "btn btn-primary", id: "calib-use", href: setupLink(id, job.model_id) }, "Use this model"),
        defaultModel ? h("a", { class: "btn btn-secondary", id: "calib-revert", href: setupLink(id, defaultModel.model_id) }, "Revert to default") : null),
    ].filter(Boolean));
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
    bar.value = job.progress || 0;
    status.textContent = progressLine(job);
    progressCard.dataset.status = job.status;
    if (!FINISHED.includes(job.status)) {
      timer = setTimeout(() => poll(jobId), POLL_MS);
      return;
    }
    cancel.hidden = true;
    start.disabled = !canControl();
    if (job.status === "done") showResult(job);
    else if (job.status === "failed") error.textContent = `Calibration failed: ${job.error || job.message}`;
  };

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    error.textContent = "";
    const train = trainOn();
    const held = Number(heldOut.value);
    if (!train.length || !held) {
      error.textContent = "Tick at least 1 session to train on besides the held-out one (which only tests the personal model).";
      return;
    }
    const ids = [...train, held].sort((a, b) => a - b);
    start.disabled = true;
    result.hidden = true;
    try {
      const job = await post(`/api/participants/${id}/calibrations`, {
        session_ids: ids, held_out_session_id: held, base_model_id: baseSelect.value || undefined,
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
