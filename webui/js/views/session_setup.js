// Session setup: participant, model and source, then an explicit confirmation before start.
// Assistance always starts disarmed; arming is a separate action in the live view.
import { get, post } from "../api.js";
import { h, fmt } from "../dom.js";
import { confirmAction } from "../dialog.js";
import { conflictingSession, runningSessionOffer, runningSessions } from "../running_session.js";
import { commandScale, peakCommand, toPercent } from "../assistance.js";
import { canControl } from "../session_user.js";
import { SOURCES, SourceName, sourceHint } from "../vocabulary.js";

const modelId = (m) => m.model_id ?? m.id;

export async function mount(container, params) {
  if (!canControl()) {
    container.append(h("section", { class: "card" }, h("h1", {}, "New session"), h("p", {}, "View only: your role cannot start sessions. Open Live or Review to watch.")));
    return;
  }
  let participants;
  let models;
  const error = h("div", { class: "field-error", id: "setup-error", role: "alert" });
  try {
    [participants, models] = await Promise.all([get("/api/participants"), get("/api/models")]);
  } catch (err) {
    container.append(h("p", { class: "banner-error" }, `Could not load participants or models: ${err.message}`));
    return;
  }
  const participantSelect = h(
    "select",
    { id: "f-participant", name: "participant_id" },
    h("option", { value: "" }, "— choose a participant —"),
    ...participants.map((p) => h("option", { value: p.id }, `${p.code} (${fmt(p.body_mass_kg, 1)} kg, gain ${fmt(toPercent(p.gain_fraction), 1)} %)`)),
  );
  const preselect = params.query.get("participant");
  if (preselect) participantSelect.value = preselect;
  const modelSelect = h(
    "select",
    { id: "f-model", name: "model_id" },
    ...models.map((m) => h("option", { value: modelId(m), selected: m.is_default }, `${modelId(m)}${m.kind ? ` · ${m.kind}` : ""}${m.is_default ? " (default)" : ""}`)),
  );
  // Personal models: listed first for the chosen participant; "Use default" reverts in one tap.
  const requestedModel = params.query.get("model");
  const fillModels = (list, wanted) => {
    modelSelect.replaceChildren(...list.map((m) => h("option", { value: modelId(m) }, `${modelId(m)}${m.kind ? ` · ${m.kind}` : ""}${m.is_default ? " (default)" : ""}${m.participant_id ? " (personal)" : ""}`)));
    const keep = list.find((m) => modelId(m) === wanted) || list.find((m) => m.is_default) || list[0];
    if (keep) modelSelect.value = modelId(keep);
  };
  const useDefault = h("button", { type: "button", class: "btn btn-secondary", id: "use-default-model", onclick: () => {
    const d = models.find((m) => m.is_default);
    if (d) modelSelect.value = modelId(d);
  } }, "Use default model");
  const calibrateLink = h("a", { class: "btn", id: "calibrate-link", hidden: true }, "Calibrate a personal model…");
  const loadModels = async () => {
    const pid = participantSelect.value;
    try {
      models = await get(pid ? `/api/models?participant_id=${pid}` : "/api/models");
    } catch (err) {
      error.textContent = `Could not load the models: ${err.message}`;
      return;
    }
    fillModels(models, modelSelect.value || requestedModel);
  };
  participantSelect.addEventListener("change", () => loadModels());
  if (preselect) loadModels().then(() => { if (requestedModel && models.some((m) => modelId(m) === requestedModel)) modelSelect.value = requestedModel; });
  const replayPath = h("input", { id: "f-replay-path", name: "replay_path", placeholder: "/path/to/trial.csv" });
  const replayField = h("div", { class: "field", hidden: true }, h("label", { for: "f-replay-path" }, "Trial file on the server"), replayPath);
  const sourceGroup = h(
    "div",
    { class: "segmented", role: "radiogroup", "aria-labelledby": "l-source" },
    ...SOURCES.map(({ value, label }) =>
      h("label", {}, h("input", { type: "radio", name: "source", value, id: `f-source-${value}`, checked: value === SourceName.SIMULATED }), h("span", {}, label)),
    ),
  );
  const hintLine = h("div", { class: "hint", id: "source-hint" });
  // One running session per participant: shown as soon as the chosen participant has one.
  const offerSlot = h("div", { id: "running-offer-slot" });
  const showOffer = (p, session, reason) => {
    offerSlot.replaceChildren(runningSessionOffer({
      session, code: session.participant_code || p.code, reason,
      onStopped: (id) => {
        error.textContent = "";
        offerSlot.replaceChildren(h("p", { class: "preview", id: "running-stopped", role: "status" }, `Session ${id} stopped. You can start the new session now.`));
        start.disabled = false;
        start.focus();
      },
    }));
  };
  const clearOffer = () => offerSlot.replaceChildren();
  let checking = 0;
  /** Looks up the chosen participant's running session; resolves with it (shown) or null. */
  const checkRunning = async () => {
    const mine = ++checking;
    const p = participants.find((x) => String(x.id) === participantSelect.value);
    if (!p) { clearOffer(); return null; }
    const [session] = await runningSessions(p.id);
    if (mine !== checking) return null; // another participant was chosen meanwhile
    if (session) showOffer(p, session);
    else clearOffer();
    return session || null;
  };
  participantSelect.addEventListener("change", () => checkRunning());
  if (preselect) checkRunning();
  const summary = h("div", { class: "preview", id: "setup-summary" });
  const source = () => container.querySelector('[name="source"]:checked').value;

  const refresh = () => {
    hintLine.textContent = sourceHint(source());
    replayField.hidden = source() !== SourceName.REPLAY;
    const p = participants.find((x) => String(x.id) === participantSelect.value);
    if (!p) {
      calibrateLink.hidden = true;
      summary.textContent = "Choose a participant to see the assistance settings.";
      return;
    }
    calibrateLink.hidden = false;
    calibrateLink.setAttribute("href", `#/participants/${p.id}/calibration`);
    const peak = peakCommand(p.gain_fraction, p.body_mass_kg, p.max_torque_nm);
    summary.replaceChildren(
      h("div", {}, `Gain ${fmt(toPercent(p.gain_fraction), 1)} % × ${fmt(p.body_mass_kg, 1)} kg = `, h("strong", {}, `${fmt(commandScale(p.gain_fraction, p.body_mass_kg), 1)} Nm per Nm/kg`)),
      h("div", {}, `Typical PF peak command ${fmt(peak.commandNm, 1)} Nm${peak.clamped ? " (clamped by cap)" : ""}; cap ${fmt(p.max_torque_nm, 0)} Nm.`),
      h("div", {}, h("b", {}, "Assistance starts DISARMED."), " Arm it from the live view when the participant is ready."),
    );
  };

  const start = h("button", { type: "submit", class: "btn btn-primary", id: "start-session" }, "Start session…");
  const form = h(
    "form",
    { class: "card", id: "setup-form", "aria-labelledby": "setup-title" },
    h("h1", { id: "setup-title" }, "New session"),
    h(
      "div",
      { class: "form-grid" },
      h("div", { class: "field" }, h("label", { for: "f-participant" }, "Participant"), participantSelect),
      h("div", { class: "field" }, h("label", { for: "f-model" }, "Estimator model"), modelSelect, h("div", { class: "row" }, useDefault, calibrateLink)),
      h("div", { class: "field", style: "grid-column: 1 / -1" }, h("span", { class: "label", id: "l-source" }, "Source"), sourceGroup, hintLine),
      replayField,
      h("div", { style: "grid-column: 1 / -1" }, summary),
    ),
    offerSlot,
    error,
    h("div", { class: "form-actions" }, start),
  );
  form.addEventListener("change", refresh);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    error.textContent = "";
    const p = participants.find((x) => String(x.id) === participantSelect.value);
    if (!p) {
      error.textContent = "Choose a participant first.";
      return;
    }
    if (source() === SourceName.REPLAY && !replayPath.value.trim()) {
      error.textContent = "Give the trial file to replay.";
      replayPath.focus();
      return;
    }
    // Warn before asking: a participant with a running session gets the offer, not a second one.
    if (await checkRunning()) {
      error.textContent = `${p.code} already has a running session: open it or stop it first.`;
      offerSlot.querySelector("#running-offer")?.focus();
      return;
    }
    const ok = await confirmAction({
      title: "Start this session?",
      body: [
        `Participant ${p.code}, ${fmt(p.body_mass_kg, 1)} kg, gain ${fmt(toPercent(p.gain_fraction), 1)} %, cap ${fmt(p.max_torque_nm, 0)} Nm.`,
        `Model ${modelSelect.value}, source: ${source()}.`,
        "Streaming and estimation start now; assistance stays DISARMED (zero torque) until you arm it.",
      ],
      confirmLabel: "Start (disarmed)",
    });
    if (!ok) return;
    start.disabled = true;
    let createdId = null;
    try {
      const body = { participant_id: p.id, model_id: modelSelect.value || undefined, source: source() };
      if (source() === SourceName.REPLAY) body.source_options = { path: replayPath.value.trim() };
      const session = await post("/api/sessions", body);
      createdId = session.id;
      await post(`/api/sessions/${session.id}/start`);
      location.hash = `#/live/${session.id}`;
    } catch (err) {
      start.disabled = false;
      // Started meanwhile (another tablet): the server's 409 names the running session.
      const running = await conflictingSession(err, p.id, createdId);
      if (running) {
        showOffer(p, running, err.message);
        error.textContent = `Not started: ${p.code} already has session ${running.id} running.`;
        offerSlot.querySelector("#running-offer")?.focus();
        return;
      }
      error.textContent = `Could not start: ${err.message}`;
    }
  });
  container.append(form);
  refresh();
}
