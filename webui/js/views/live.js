// Live view of one session, for a tablet at arm's length: key numbers, the health strip in clinical
// words, one session clock and the data's age, strip charts, stride peaks, gain, arming, Pause
// assistance / Resume, faults, presence and the optional 3D leg panel. Telemetry is buffered as it
// arrives and drawn once per animation frame. Render pieces live in webui/js/live/.
import { get, post, put } from "../api.js";
import { h, fmt } from "../dom.js";
import { confirmAction } from "../dialog.js";
import { setConnection } from "../connection.js";
import { estopSession, setLiveSession } from "../estop.js";
import { LiveSocket } from "../live_socket.js";
import { SampleRing, StripChart, stanceSpans } from "../strip_chart.js";
import { peakTableRows } from "../stride_peaks.js";
import { explainFault, REARM_ADVICE } from "../faults.js";
import {
  GAIN_PERCENT_MAX, GAIN_PERCENT_STEP, commandScale, confirmGainPercent, gainTargetApplied, toFraction, toPercent,
} from "../assistance.js";
import { canControl, currentUser } from "../session_user.js";
import { createAssistIndicator } from "../assist_status.js";
import { webglIsSoftware } from "../webgl_probe.js";
import { SessionClock, dataAge, formatDuration } from "../live/session_clock.js";
import { WalkTally, createKeyNumbers } from "../live/key_numbers.js";
import { createHealthStrip, healthStatus } from "../live/health_strip.js";
import { documentationPanel } from "../documentation_panel.js";

const WINDOW_S = 8;
const RING_SAMPLES = 1200; // 12 s at 100 Hz
const ROLLING_STRIDES = 20;
// Columns of the stride-peak table: label, StridePeaks key, decimals.
const PEAK_COLUMNS = [
  ["DF (Nm/kg)", "df_peak", 2],
  ["DF timing (%)", "df_timing", 1],
  ["PF (Nm/kg)", "pf_peak", 2],
  ["PF timing (%)", "pf_timing", 1],
];
const COLUMNS = [
  "time_s", "estimate_nm_per_kg", "filtered_nm_per_kg", "ground_truth_nm_per_kg",
  "command_nm", "measured_nm", "p_stance", "stance",
];
const STATE_TEXT = {
  disarmed: "DISARMED · zero torque",
  armed: "ARMED · assisting",
  pausing: "ARMED · pausing, ramping to zero",
  paused: "PAUSED · zero torque",
  faulted: "FAULTED · zero torque, latched",
  stopped: "STOPPED",
};
const ENDED_STATUSES = ["stopped", "completed", "interrupted"];
/** Deadline misses within this many seconds make the strip say the controller was briefly late. */
const LATE_RECENT_S = 10;
/** The server e-stops the session when no operator dashboard's heartbeat has arrived for this long
 * (server/settings.py Limits.dashboard_heartbeat_timeout_s); the server remains authoritative. */
const SERVER_DASHBOARD_TIMEOUT_S = 3;
/** Frame-rate caps of the 3D view: it shares this page's main thread (same origin), and software
 * WebGL would otherwise take the frames the strip charts need. */
const LEG_VIEW_MAX_FPS = { gpu: 20, software: 8 };

async function pickSession(container) {
  const sessions = await get("/api/sessions");
  const running = sessions.filter((s) => s.status === "running");
  if (running.length === 1) {
    location.replace(`#/live/${running[0].id}`);
    return;
  }
  container.append(
    h("h1", {}, "Live sessions"),
    running.length
      ? h("div", { class: "row" }, ...running.map((s) => h("a", { class: "btn btn-primary", href: `#/live/${s.id}` }, `Session ${s.id}`)))
      : h("p", {}, "No session is running. ", h("a", { href: "#/sessions/new" }, "Start one"), "."),
  );
}

export async function mount(container, params) {
  if (params.id === undefined) {
    await pickSession(container);
    return null;
  }
  const sessionId = Number(params.id);
  setLiveSession(sessionId);
  const me = currentUser();
  const operator = canControl(me);

  let session;
  let participant;
  try {
    session = await get(`/api/sessions/${sessionId}`);
    participant = await get(`/api/participants/${session.participant_id}`);
  } catch (err) {
    container.append(h("p", { class: "banner-error" }, `Could not load session ${sessionId}: ${err.message}`));
    return null;
  }
  const massKg = participant.body_mass_kg;
  let faults = [];
  try {
    // Faults latched before this page connected come from the session's event log.
    const events = await get(`/api/sessions/${sessionId}/events`);
    faults = events.filter((e) => e.kind === "fault").map((e) => ({ code: e.action, message: e.message, wall_time_utc: e.at }));
  } catch {
    /* the live stream still reports new faults */
  }

  // ---- state shared by the renderers ----
  const ring = new SampleRing(COLUMNS, RING_SAMPLES);
  const strides = [];
  let latest = null; // last telemetry frame (without its arrays)
  let loopState = session.state || "disarmed";
  let pausing = false; // armed, ramping to zero after Pause
  let controller = session.controller ?? null;
  let viewers = [];
  let connection = "connecting";
  let connectionInfo = {};
  let faultsCleared = 0; // faults before this index were cleared by a re-arm
  let proposedPercent = toPercent(session.gain_fraction ?? participant.gain_fraction);
  let observedScale = NaN;
  let dirty = true;
  let busy = false;
  let socketDownAt = null; // performance.now() when the live socket went down, while it is down
  let lastDataAt = null; // performance.now() when the last telemetry frame arrived
  let lateUntil = -Infinity; // performance.now() until which the controller counts as "briefly late"
  let lastMisses = null;
  const clock = new SessionClock(session.started_at);
  const tally = new WalkTally(sessionId);
  const ended = () => ENDED_STATUSES.includes(session.status);

  // ---- layout ----
  const stateBadge = h("div", { class: "state-badge", id: "loop-state", role: "status", "aria-live": "polite" });
  const armButton = h("button", { type: "button", class: "btn btn-arm", id: "arm" }, "ARM");
  const pauseButton = h("button", { type: "button", class: "btn btn-pause", id: "pause", "aria-label": "Pause assistance: ramp the torque to zero" }, "Pause assistance");
  const stopButton = h("button", { type: "button", class: "btn btn-danger", id: "stop-session" }, "Stop session");
  const controlButton = h("button", { type: "button", class: "btn", id: "take-control", hidden: true }, "Take control");
  const sessionClock = h("span", { class: "session-clock num", id: "session-clock", role: "timer", "aria-label": "Time since session start" }, "—");
  const dataAgeLabel = h("span", { class: "data-age", id: "data-age", "aria-live": "off" }, "no data yet");
  const controlNote = h("span", { class: "muted", id: "control-note" });
  const presence = h("span", { class: "presence", id: "presence", "aria-live": "polite" });
  const faultBanner = h("section", { class: "fault-banner", id: "fault-banner", role: "alert", hidden: true });
  const endedBanner = h("section", { class: "ended-banner", id: "session-ended", role: "status", hidden: true });
  const staleOverlay = h("div", { class: "stale-overlay", id: "stale-overlay", role: "status" }, "Connecting…");
  const phaseLabel = h("span", { class: "phase-label", id: "phase-label" }, "—");
  const torqueMount = h("div", { id: "chart-torque" });
  const commandMount = h("div", { id: "chart-command" });
  const charts = h(
    "div",
    { class: "charts is-stale", id: "charts" },
    staleOverlay,
    h(
      "div",
      { class: "chart-card" },
      h("div", { class: "chart-title" }, "Ankle torque (Nm/kg)", h("span", { class: "legend-key" }, "solid: estimate · dashed: GT · grey: stance"), h("span", { class: "grow" }), "Phase: ", phaseLabel),
      torqueMount,
    ),
    h(
      "div",
      { class: "chart-card" },
      h("div", { class: "chart-title" }, "Exo torque (Nm)", h("span", { class: "legend-key" }, "solid: commanded · dashed: measured")),
      commandMount,
    ),
  );

  const gainMinus = h("button", { type: "button", class: "btn btn-big", id: "gain-minus", "aria-label": "Decrease proposed gain by 1 %" }, "−");
  const gainPlus = h("button", { type: "button", class: "btn btn-big", id: "gain-plus", "aria-label": "Increase proposed gain by 1 %" }, "+");
  const gainProposed = h("output", { id: "gain-proposed", class: "num", "aria-live": "polite", "aria-label": "Proposed gain" });
  const gainApply = h("button", { type: "button", class: "btn btn-primary", id: "gain-apply" }, "Apply…");
  const gainEntry = h("input", {
    id: "gain-entry", class: "gain-entry", type: "number", inputmode: "decimal", min: 0, max: GAIN_PERCENT_MAX, step: "any",
    "aria-label": "Type a proposed gain in % of body mass",
  });
  const assistIndicator = createAssistIndicator();
  const gainCard = h(
    "section",
    { class: "card", "aria-labelledby": "gain-title" },
    h("h2", { id: "gain-title" }, "Gain (% of body mass)"),
    h(
      "div",
      { class: "gain-readout live-values" },
      h("div", {}, "Target", h("b", { id: "gain-target", class: "num" }, "—")),
      h("div", {}, "Applied", h("b", { id: "gain-applied", class: "num" }, "—")),
      h("div", {}, "Scale, Nm per Nm/kg", h("b", { id: "scale-applied", class: "num" }, "—")),
      h("div", {}, "Observed cmd ÷ est.", h("b", { id: "scale-observed", class: "num" }, "—")),
    ),
    h("div", { class: "gain-stepper" }, gainMinus, gainProposed, gainPlus, gainApply),
    h("label", { class: "gain-entry-row", for: "gain-entry" }, "Or type: ", gainEntry, " % of body mass"),
    assistIndicator.element,
  );

  const peaksBody = h("tbody");
  const peaksCard = h(
    "section",
    { class: "card live-values", "aria-labelledby": "peaks-title" },
    h("div", { class: "row" }, h("h2", { id: "peaks-title", style: "margin:0" }, "Stride peaks"), h("div", { id: "current-stride", class: "muted" }, "Current stride: —")),
    h(
      "table",
      { class: "peaks", id: "peaks-table" },
      h("thead", {}, h("tr", {}, h("th", {}, "Last stride"), ...PEAK_COLUMNS.map(([label]) => h("th", { class: "num" }, label)))),
      peaksBody,
    ),
    h("div", { class: "hint", id: "rolling-n" }, "No completed strides yet."),
  );

  const keyNumbers = createKeyNumbers();
  const healthStrip = createHealthStrip();
  const leg = h("div", { class: "leg3d", id: "leg3d" }, h("div", { class: "unavailable" }, "Loading 3D view…"));
  const legToggle = h("button", { type: "button", class: "btn", id: "leg-toggle", hidden: true, "aria-pressed": "false" }, "Show 3D view");

  const controls = [armButton, pauseButton, stopButton, gainMinus, gainPlus, gainApply, gainEntry];
  container.append(
    h(
      "div",
      { class: "live" },
      h(
        "div",
        { class: "live-head" },
        h("h1", { style: "margin:0" }, `Session ${sessionId} · ${participant.code}`),
        stateBadge,
        h("span", { class: "grow" }),
        controlButton,
        armButton,
        stopButton,
        pauseButton,
        h(
          "div",
          { class: "status-row" },
          h("span", { class: "clock-box" }, h("span", { class: "clock-label" }, "Session time"), sessionClock, dataAgeLabel),
          healthStrip.element,
        ),
        h("div", { class: "presence-line" }, h("span", {}, controlNote, " · ", h("b", {}, "Watching: "), presence)),
      ),
      faultBanner,
      endedBanner,
      keyNumbers.element,
      h("div", { class: "main-col" }, charts, peaksCard),
      h("div", { class: "side" }, gainCard),
      h(
        "section",
        { class: "card leg-panel", id: "leg-panel", "aria-labelledby": "leg-title" },
        h("div", { class: "row" }, h("h2", { id: "leg-title", class: "grow", style: "margin:0" }, "3D leg (optional)"), legToggle),
        leg,
      ),
    ),
  );

  gainCard.after(documentationPanel({ sessionId, canWrite: operator }).element); // a note and a rating while walking

  const phaseColumn = () => (Number.isFinite(ring.last("stance")) ? "stance" : "p_stance");
  const spans = () => stanceSpans(ring.series("time_s"), ring.series(phaseColumn()));
  let cachedSpans = [];
  const torqueChart = new StripChart(torqueMount, {
    yLabel: "Nm/kg",
    height: 195,
    range: [-0.4, 1.6],
    getSpans: () => cachedSpans,
    series: [
      { column: "filtered_nm_per_kg", label: "Estimate (filtered)", stroke: "#0b4fa8", width: 3 },
      { column: "ground_truth_nm_per_kg", label: "Ground truth", stroke: "#111418", dash: [8, 5], width: 2 },
    ],
  });
  const commandChart = new StripChart(commandMount, {
    yLabel: "Nm",
    height: 160,
    range: [-2, Math.max(10, Math.min(participant.max_torque_nm, 30))],
    getSpans: () => cachedSpans,
    series: [
      { column: "command_nm", label: "Commanded", stroke: "#b34700", width: 3 },
      { column: "measured_nm", label: "Measured", stroke: "#3d4650", dash: [8, 5], width: 2 },
    ],
  });

  // ---- renderers (all driven from requestAnimationFrame) ----
  const isLive = () => connection === "live";
  const iControl = () => operator && controller === me.username;

  /** The badge never presents the last state seen as the present one once the link is down. */
  function renderBadge() {
    const last = (loopState || "unknown").toUpperCase();
    if (ended()) {
      stateBadge.dataset.state = "ended";
      stateBadge.textContent = `SESSION ENDED · ${session.status}`;
      return;
    }
    if (connection === "live" || session.status !== "running") {
      const key = loopState === "armed" && pausing ? "pausing" : loopState;
      stateBadge.dataset.state = key;
      stateBadge.textContent = STATE_TEXT[key] || last;
      return;
    }
    stateBadge.dataset.state = "link-lost";
    if (socketDownAt === null) {
      // Socket open (or opening) but no telemetry: the server still hears this page's heartbeat.
      stateBadge.replaceChildren(`NO LIVE DATA · last seen ${last}`);
      return;
    }
    const downS = (performance.now() - socketDownAt) / 1000;
    // Operators last seen beside this page: the server's watchdog counts their heartbeats too.
    const others = viewers.filter((v) => canControl(v) && v.username !== me.username).map((v) => v.username);
    const timeout = `${SERVER_DASHBOARD_TIMEOUT_S} s`;
    let note;
    if (loopState !== "armed") note = "present state unknown until the link is back";
    else if (!operator) {
      note = others.length
        ? `assistance goes on while ${others.join(", ")}'s dashboard is connected`
        : `torque zeroed by the server after ${timeout} without an operator dashboard`;
    } else if (downS < SERVER_DASHBOARD_TIMEOUT_S) {
      note = `the server zeroes torque in ${fmt(SERVER_DASHBOARD_TIMEOUT_S - downS, 0)} s unless another operator dashboard is connected`;
    } else if (others.length) note = `torque zeroed by the server unless ${others.join(", ")}'s dashboard is still connected`;
    else note = `torque zeroed by the server (no operator dashboard heartbeat for ${timeout})`;
    stateBadge.replaceChildren(`LINK LOST · last seen ${last}`, h("small", { id: "loop-state-note" }, ` · ${note}`));
  }

  function renderState() {
    renderBadge();
    armButton.textContent = loopState === "faulted" ? "RE-ARM" : "ARM";
    const canAct = iControl() && isLive() && !busy;
    const running = session.status === "running";
    armButton.disabled = !canAct || !(loopState === "disarmed" || loopState === "faulted") || !running;
    stopButton.disabled = !canAct || !running;
    // Pause while armed (also during its ramp down: pressing again does nothing new); Resume while paused.
    const resume = loopState === "paused" || (loopState === "armed" && pausing);
    pauseButton.textContent = resume ? "Resume assistance" : "Pause assistance";
    pauseButton.setAttribute("aria-label", resume ? "Resume assistance: arm again and ramp back to the target" : "Pause assistance: ramp the torque to zero");
    pauseButton.dataset.action = resume ? "resume" : "pause";
    pauseButton.disabled = !canAct || !running || !(loopState === "armed" || loopState === "paused");
    [armButton, stopButton, pauseButton].forEach((b) => { b.hidden = ended(); });
    gainMinus.disabled = gainPlus.disabled = gainEntry.disabled = !canAct;
    gainApply.disabled = !canAct || latest === null || Math.abs(proposedPercent - toPercent(latest.gain.target)) < 0.05;
    const decimals = Number.isInteger(proposedPercent) ? 0 : 1;
    gainProposed.value = `${fmt(proposedPercent, decimals)} %`;
    gainProposed.textContent = gainProposed.value;
    gainApply.textContent = `Apply ${fmt(proposedPercent, decimals)} %…`;
    if (!operator) {
      controlNote.textContent = "View only: your role (viewer) cannot control. E-STOP stays available.";
      controls.forEach((c) => { c.disabled = true; c.setAttribute("aria-disabled", "true"); });
      controlButton.hidden = true;
    } else if (ended()) {
      controlNote.textContent = `Session ${session.status}: nothing to control.`;
      controlButton.hidden = true;
    } else if (controller === me.username) {
      controlNote.textContent = "You have control.";
      controlButton.hidden = true;
    } else if (controller) {
      controlNote.textContent = `Controlled by ${controller}: controls disabled.`;
      controlButton.hidden = false;
    } else {
      controlNote.textContent = "Nobody has control.";
      controlButton.hidden = false;
    }
  }

  function renderPresence() {
    presence.textContent = viewers.length
      ? viewers.map((v) => `${v.username} (${v.role}${v.username === controller ? ", in control" : ""}${v.username === me.username ? ", you" : ""})`).join(" · ")
      : "nobody";
  }

  function renderFaults() {
    if (loopState !== "faulted") {
      faultBanner.hidden = true;
      return;
    }
    const latched = faults.slice(faultsCleared).slice(-3);
    const when = (f) => (f.wall_time_utc ? new Date(f.wall_time_utc).toLocaleTimeString() : `t = ${fmt(f.time_s, 2)} s`);
    faultBanner.hidden = false;
    faultBanner.replaceChildren(
      h("h2", {}, `⚠ FAULT, torque zero: ${latched.length ? latched.map((f) => f.code).join(", ") : "latched"}`),
      ...(latched.length
        ? latched.map((f) => h("p", { class: "fault-what" }, `${when(f)}: ${explainFault(f.code)}${f.message ? ` (${f.message})` : ""}`))
        : [h("p", { class: "fault-what" }, explainFault(""))]),
      h("p", { id: "fault-howto" }, h("b", {}, "How to re-arm: "), REARM_ADVICE),
    );
  }

  function renderHealth() {
    const hl = latest ? latest.health || {} : null;
    if (hl && lastMisses !== null && hl.deadline_misses > lastMisses) lateUntil = performance.now() + LATE_RECENT_S * 1000;
    if (hl) lastMisses = hl.deadline_misses;
    const status = healthStatus({
      state: loopState, pausing, live: isLive(), ended: ended(),
      latched: faults.slice(faultsCleared), lateRecently: performance.now() < lateUntil,
    });
    healthStrip.update({ status, health: hl, faults, fps: window.exostrideStats?.fps });
  }

  /** The session timer and the data's age ("updated 0.2 s ago"; amber, then red, when stale). */
  function renderClock() {
    sessionClock.textContent = formatDuration(ended() ? clock.elapsedS(session.stopped_at) : clock.elapsedS());
    dataAgeLabel.hidden = ended();
    if (ended()) return;
    const age = dataAge(lastDataAt === null ? NaN : (performance.now() - lastDataAt) / 1000);
    if (dataAgeLabel.textContent !== age.text) dataAgeLabel.textContent = age.text;
    dataAgeLabel.dataset.level = age.level;
  }

  function renderGain() {
    if (!latest) return;
    const { target, applied } = latest.gain;
    document.getElementById("gain-target").textContent = `${fmt(toPercent(target), 1)} %`;
    document.getElementById("gain-applied").textContent = `${fmt(toPercent(applied), 1)} %`;
    document.getElementById("scale-applied").textContent = fmt(commandScale(applied, massKg), 1);
    document.getElementById("scale-observed").textContent = Number.isFinite(observedScale) ? fmt(observedScale, 1) : "—";
    keyNumbers.update({ strides, gain: latest.gain, tally });
  }

  function renderPeaks() {
    const lastStride = strides[strides.length - 1];
    // raw and delivered (7 Hz loop-filtered) estimate side by side; see stride_peaks.js
    const rows = peakTableRows(strides.slice(-ROLLING_STRIDES));
    const rolling = rows.find((r) => r.id === "rolling-estimate");
    const cell = (v, d) => (v == null ? "—" : typeof v === "object" ? `${fmt(v.mean, d)} ± ${fmt(v.sd, d)}` : fmt(v, d));
    peaksBody.replaceChildren(
      ...rows.map((r) => h("tr", { dataset: { row: r.id } }, h("th", {}, r.label), ...PEAK_COLUMNS.map(([, key, d]) => h("td", { class: "num" }, cell(r.cells[key], d))))),
    );
    document.getElementById("rolling-n").textContent = strides.length
      ? `Last stride at ${formatDuration(clock.ofLoop(lastStride.start_s))} session time (t = ${fmt(clock.ofLoop(lastStride.start_s), 1)} s), ${fmt(lastStride.duration_s, 2)} s long; rolling over ${rolling.n} strides with ground truth.`
      : "No completed strides yet.";
  }

  function renderCurrentStride() {
    const time = ring.series("time_s");
    const phase = ring.series(phaseColumn());
    let strike = -1;
    for (let i = phase.length - 1; i > 0; i -= 1) {
      if (phase[i] >= 0.5 && !(phase[i - 1] >= 0.5)) { strike = i; break; }
    }
    const inStance = phase.length && phase[phase.length - 1] >= 0.5;
    phaseLabel.textContent = phase.length ? (inStance ? "STANCE" : "SWING") : "—";
    phaseLabel.dataset.phase = inStance ? "stance" : "swing";
    if (strike < 0) return;
    const est = ring.series("filtered_nm_per_kg").slice(strike).filter((v) => v !== null);
    const gt = ring.series("ground_truth_nm_per_kg").slice(strike).filter((v) => v !== null);
    document.getElementById("current-stride").textContent =
      `Current stride: ${fmt(time[time.length - 1] - time[strike], 2)} s in · PF so far ${est.length ? fmt(Math.max(...est), 2) : "—"} est. / ${gt.length ? fmt(Math.max(...gt), 2) : "—"} GT Nm/kg`;
  }

  function renderConnection() {
    const stale = connection !== "live" || ended();
    charts.classList.toggle("is-stale", stale);
    container.querySelectorAll(".live-values").forEach((el) => el.classList.toggle("is-stale", stale));
    staleOverlay.hidden = !stale;
    const lastTime = latest && !ended() ? ` Last data at ${formatDuration(latest.time_s)} session time.` : "";
    let text;
    if (ended()) text = `Session ended (${session.status}).`;
    else if (connection === "connecting") text = "Connecting to the live stream…";
    else if (connection === "reconnecting") text = connectionInfo.offline ? "OFFLINE: waiting for the network." : `CONNECTION LOST: reconnecting${connectionInfo.retryInMs ? ` in ${(connectionInfo.retryInMs / 1000).toFixed(1)} s` : ""}.`;
    else if (connection === "stale") text = session.status === "running" ? (connectionInfo.waiting ? "Connected, waiting for data…" : "STALE: no data for over 1 s.") : `Session ${session.status}.`;
    else if (connection === "closed") text = `Live stream closed: ${connectionInfo.reason}.`;
    else text = "";
    staleOverlay.textContent = `${text}${stale ? lastTime : ""}`;
    renderEnded();
    if (ended()) {
      setConnection("live", null); // nothing live to report: the pill goes back to the server's state
      return;
    }
    const pill = { live: ["online", "Live"], connecting: ["reconnecting", "Live: connecting"], stale: ["stale", "Live: STALE"], reconnecting: ["reconnecting", "Live LOST: reconnecting"], closed: ["offline", "Live: closed"] }[connection];
    setConnection("live", pill[0], pill[1]);
  }

  /** After Stop (or any end): a clear "Session ended" state with the way to its review. */
  function renderEnded() {
    endedBanner.hidden = !ended();
    if (!ended() || endedBanner.dataset.status === session.status) return;
    endedBanner.dataset.status = session.status;
    const duration = formatDuration(clock.elapsedS(session.stopped_at));
    endedBanner.replaceChildren(
      h("h2", {}, "Session ended"),
      h("p", {}, `Session ${sessionId} ${session.status} after ${duration}. Torque is zero; nothing here controls the exo any more.`),
      h("a", { class: "btn btn-primary", href: `#/review/${sessionId}`, id: "open-review" }, "Open the review"),
    );
  }

  let frameId = 0;
  let lastSlowRender = 0;
  const frame = (now) => {
    frameId = requestAnimationFrame(frame);
    if (dirty) {
      dirty = false;
      cachedSpans = spans();
      torqueChart.render(ring, WINDOW_S);
      commandChart.render(ring, WINDOW_S);
      window.exostrideStats.chartRenders = (window.exostrideStats.chartRenders || 0) + 1;
    }
    if (now - lastSlowRender > 200) {
      lastSlowRender = now;
      renderState();
      renderGain();
      renderCurrentStride();
      renderHealth();
      renderClock();
    }
  };
  frameId = requestAnimationFrame(frame);

  // ---- the stream ----
  function onTelemetry(msg) {
    const n = msg.time_s.length;
    lastDataAt = performance.now();
    clock.observe(msg.time_s, msg.strides);
    msg.time_s = msg.time_s.map((t) => clock.ofSample(t)); // one clock: the charts' axis is session time
    ring.push(msg, n);
    // Observed scale: command ÷ filtered estimate where the estimate is large and the cap does not clamp.
    for (let i = 0; i < n; i += 1) {
      const est = msg.filtered_nm_per_kg[i];
      const cmd = msg.command_nm[i];
      if (est !== null && cmd !== null && est > 0.4 && Math.abs(cmd) > 0.5 && Math.abs(cmd) < participant.max_torque_nm * 0.98) observedScale = cmd / est;
    }
    if (msg.state !== "armed") observedScale = NaN;
    const prevState = loopState;
    loopState = msg.state;
    const wasPausing = pausing;
    pausing = Boolean(msg.pausing);
    latest = { time_s: msg.time_s[n - 1], gain: msg.gain, health: msg.health };
    assistIndicator.update(msg);
    // Faults before a batch that is not faulted were cleared (by a re-arm). Counted before this
    // batch's own faults: those came from ticks before the state changed, and are what latched.
    if (msg.state !== "faulted") faultsCleared = faults.length;
    if (msg.faults && msg.faults.length) faults = faults.concat(msg.faults);
    if (msg.strides && msg.strides.length) {
      strides.push(...msg.strides);
      strides.splice(0, Math.max(0, strides.length - 200));
      tally.add(msg.strides);
      renderPeaks();
    }
    if (prevState !== loopState || wasPausing !== pausing || (msg.faults && msg.faults.length)) {
      renderState();
      renderFaults();
    }
    dirty = true;
  }

  const socket = new LiveSocket(sessionId, {
    onMessage: (msg) => {
      if (msg.type === "telemetry") onTelemetry(msg);
      else if (msg.type === "presence") {
        viewers = msg.viewers || [];
        controller = msg.controller ?? null;
        renderPresence();
        renderState();
        if (operator && controller === null && !autoAcquired && !ended()) acquireControl(true);
      } else if (msg.type === "status") {
        session = { ...session, status: msg.status };
        renderConnection();
        renderState();
        if (ended()) {
          get(`/api/sessions/${sessionId}`).then((s) => { session = s; renderConnection(); renderState(); renderClock(); }).catch(() => {});
        }
      } else if (msg.type === "ack" && !msg.ok) {
        showBanner(`${msg.command} refused: ${msg.message}`);
      }
    },
    onState: (state, info) => {
      const states = window.exostrideStats.liveStates || (window.exostrideStats.liveStates = []);
      states.push(state);
      states.splice(0, Math.max(0, states.length - 50));
      const socketDown = state === "reconnecting" || state === "closed";
      if (!socketDown) socketDownAt = null;
      else if (socketDownAt === null) socketDownAt = performance.now();
      connection = state;
      connectionInfo = info;
      renderConnection();
      renderState();
    },
  });

  const banner = h("div", { class: "banner-error", id: "live-error", role: "alert", hidden: true });
  container.querySelector(".live-head").after(banner);
  function showBanner(message) {
    banner.textContent = message;
    banner.hidden = !message;
  }

  async function act(label, fn) {
    busy = true;
    renderState();
    try {
      showBanner("");
      const ack = await fn();
      if (ack && ack.ok === false) showBanner(`${label} refused: ${ack.message}`);
    } catch (err) {
      showBanner(`${label} failed: ${err.message}`);
    } finally {
      busy = false;
      renderState();
      renderConnection();
    }
  }

  let autoAcquired = false;
  async function acquireControl(auto) {
    autoAcquired = true;
    try {
      const result = await post(`/api/sessions/${sessionId}/control`);
      controller = result?.controller ?? me.username;
    } catch (err) {
      if (!auto) showBanner(`Could not take control: ${err.message}`);
    }
    renderState();
  }
  controlButton.addEventListener("click", () => acquireControl(false));

  armButton.addEventListener("click", async () => {
    const rearm = loopState === "faulted";
    // The gain about to be used is the target: the applied gain is 0 while disarmed and ramps up.
    const targetFraction = latest?.gain.target ?? session.gain_fraction ?? participant.gain_fraction;
    const ok = await confirmAction({
      title: rearm ? "Re-arm assistance?" : "Arm assistance?",
      body: [
        rearm ? "This clears the latched fault and lets the exo apply torque again." : "The exo will start applying assistance torque.",
        h(
          "p",
          { id: "confirm-gain" },
          `Gain target ${fmt(toPercent(targetFraction), 1)} % of body mass × ${fmt(massKg, 1)} kg = ${fmt(commandScale(targetFraction, massKg), 1)} Nm per Nm/kg; `
            + `applied now 0 %, ramping in to the target over a few seconds; cap ${fmt(participant.max_torque_nm, 0)} Nm.`,
        ),
        "Make sure the participant is ready and walking.",
      ],
      confirmLabel: rearm ? "RE-ARM" : "ARM",
    });
    if (ok) await act(rearm ? "Re-arm" : "Arm", () => post(`/api/sessions/${sessionId}/rearm`));
  });

  stopButton.addEventListener("click", async () => {
    const ok = await confirmAction({ title: "Stop the session?", body: ["Assistance goes to zero and recording ends."], confirmLabel: "Stop session", danger: true });
    if (ok) {
      await act("Stop", async () => {
        const ack = await post(`/api/sessions/${sessionId}/stop`);
        session = ack?.session ?? (await get(`/api/sessions/${sessionId}`));
        return ack;
      });
    }
  });

  pauseButton.addEventListener("click", async () => {
    if (pauseButton.dataset.action === "resume") {
      const target = latest?.gain.target ?? session.gain_fraction;
      const ok = await confirmAction({
        title: "Resume assistance?",
        body: [
          h("p", { id: "confirm-gain" }, `The exo is armed again and the gain ramps from 0 back to its target of ${fmt(toPercent(target), 0)} % of body mass over a few seconds.`),
          "Make sure the participant is ready and walking.",
        ],
        confirmLabel: "Resume",
      });
      if (ok) await act("Resume", () => post(`/api/sessions/${sessionId}/resume`));
      return;
    }
    // Pausing only lowers the torque, like the e-stop: no confirmation in the way.
    await act("Pause", () => post(`/api/sessions/${sessionId}/pause`));
  });

  const stepGain = (delta) => {
    proposedPercent = Math.min(GAIN_PERCENT_MAX, Math.max(0, Math.round(proposedPercent + delta)));
    renderState();
  };
  // A typed gain is in % of body mass; one that looks like a fraction (0.2) asks first.
  gainEntry.addEventListener("change", async () => {
    const typed = Number.parseFloat(gainEntry.value);
    if (!Number.isFinite(typed)) return;
    const percent = await confirmGainPercent(typed, massKg);
    if (percent === null) return;
    if (percent < 0 || percent > GAIN_PERCENT_MAX) {
      showBanner(`Gain must be between 0 and ${GAIN_PERCENT_MAX} % of body mass (you typed ${typed}).`);
      return;
    }
    showBanner("");
    proposedPercent = Math.round(percent * 10) / 10;
    gainEntry.value = "";
    renderState();
  });
  gainMinus.addEventListener("click", () => stepGain(-GAIN_PERCENT_STEP));
  gainPlus.addEventListener("click", () => stepGain(GAIN_PERCENT_STEP));
  gainApply.addEventListener("click", async () => {
    const from = toPercent(latest.gain.target);
    const to = proposedPercent;
    const ok = await confirmAction({
      title: `Change gain from ${fmt(from, 0)} % to ${fmt(to, 0)} %?`,
      body: [
        `Gain target, in % of body mass (now ${gainTargetApplied(latest.gain.target, latest.gain.applied)}).`,
        `Command scale ${fmt(commandScale(toFraction(from), massKg), 1)} → ${fmt(commandScale(toFraction(to), massKg), 1)} Nm per Nm/kg (cap ${fmt(participant.max_torque_nm, 0)} Nm).`,
        `Steps of ${GAIN_PERCENT_STEP} % between 0 and ${GAIN_PERCENT_MAX} %. The change ramps in over a few seconds.`,
      ],
      confirmLabel: `Set ${fmt(to, Number.isInteger(to) ? 0 : 1)} %`,
    });
    if (ok) await act("Gain change", () => put(`/api/sessions/${sessionId}/gain`, { gain_fraction: toFraction(to) }));
  });

  // ---- leaving while armed: ask, and disarm (a latched e-stop) before leaving ----
  async function beforeLeave() {
    if (!(iControl() && loopState === "armed" && session.status === "running")) return true;
    const disarm = await confirmAction({
      title: "Leave Live while armed?",
      body: [
        "The exo is assisting. Leaving this page gives up control of the session.",
        "Disarm and leave latches an e-stop (torque zero); the next operator must RE-ARM.",
      ],
      confirmLabel: "Disarm and leave",
      cancelLabel: "Stay",
      danger: true,
    });
    if (!disarm) return false;
    try {
      await estopSession(sessionId, "operator left the live view");
      return true;
    } catch (err) {
      showBanner(`Could not disarm (${err.message}): use the E-STOP or the hardware e-stop.`);
      return false;
    }
  }

  // ---- 3D leg view: shown at once with a GPU; opt-in where WebGL runs in software ----
  // The viser page reads window.exostrideLegView (webui/js/leg_view_throttle.js, injected by the
  // server): a frame-rate cap, and a pause while the view is scrolled away or the page is hidden.
  const legControl = { maxFps: LEG_VIEW_MAX_FPS.gpu, paused: false, onScreen: true };
  window.exostrideLegView = legControl;
  const updateLegPause = () => { legControl.paused = document.hidden || !legControl.onScreen; };
  const legObserver = new IntersectionObserver((entries) => {
    legControl.onScreen = entries.some((e) => e.isIntersecting);
    updateLegPause();
  });
  legObserver.observe(leg);
  document.addEventListener("visibilitychange", updateLegPause);
  const showLeg = (on) => {
    legToggle.textContent = on ? "Hide 3D view" : "Show 3D view";
    legToggle.setAttribute("aria-pressed", String(on));
    leg.classList.toggle("is-open", on); // closed, the panel collapses to its one line
    leg.replaceChildren(
      on
        ? h("iframe", { src: "/viser/", title: "3D leg view (view only)", id: "leg-iframe" })
        : h("div", { class: "unavailable", id: "leg-paused" }, softwareGl
          ? "3D view off: this browser draws 3D without a GPU, which would stall the live view. Press Show 3D view to open it anyway."
          : "3D view off."),
    );
  };
  const softwareGl = webglIsSoftware();
  legControl.maxFps = softwareGl ? LEG_VIEW_MAX_FPS.software : LEG_VIEW_MAX_FPS.gpu;
  legToggle.addEventListener("click", () => showLeg(!leg.querySelector("iframe")));
  (async () => {
    try {
      const status = await get("/api/leg-view");
      if (status.available) {
        legToggle.hidden = false;
        showLeg(!softwareGl);
      } else leg.replaceChildren(h("div", { class: "unavailable", id: "leg-unavailable" }, `3D view unavailable: ${status.error || "not running"}`));
    } catch (err) {
      leg.replaceChildren(h("div", { class: "unavailable", id: "leg-unavailable" }, `3D view unavailable: ${err.message}`));
    }
  })();

  renderState();
  renderFaults();
  renderPresence();
  renderHealth();
  renderPeaks();
  renderConnection();
  renderClock();
  if (!ended()) socket.start();

  const unmount = () => {
    cancelAnimationFrame(frameId);
    legObserver.disconnect();
    document.removeEventListener("visibilitychange", updateLegPause);
    socket.stop();
    torqueChart.destroy();
    commandChart.destroy();
    setConnection("live", null);
    if (iControl()) {
      fetch(`/api/sessions/${sessionId}/control`, { method: "DELETE", credentials: "same-origin", keepalive: true }).catch(() => {});
    }
  };
  return { unmount, beforeLeave };
}
