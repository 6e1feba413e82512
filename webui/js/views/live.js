// Live view of one session, for a tablet at arm's length: key numbers, the health strip in clinical
// words, one session clock and the data's age, strip charts, stride peaks, gain, arming, Pause
// assistance / Resume, faults, presence and the optional 3D leg panel. The state lives in one object
// (live/state.js), fed by the live stream; each piece of the page is a render module in webui/js/live/,
// and this module only lays them out and wires them. Charts are drawn once per animation frame
// (live/frame_loop.js); texts, and whether what is shown is still current, 5 times a second.
// ARM, Stop and Pause/Resume sit in fixed slots of their own group (never reflowed by the badge's
// text), and in portrait the gain card comes right under the key numbers, near the state badge.
import { get } from "../api.js";
import { h } from "../dom.js";
import { setConnection } from "../connection.js";
import { setLiveSession } from "../estop.js";
import { LiveSocket } from "../live_socket.js";
import { canControl, currentUser } from "../session_user.js";
import { documentationPanel } from "../documentation_panel.js";
import { createActions } from "../live/actions.js";
import { createCharts } from "../live/charts.js";
import { createClockBox } from "../live/clock_box.js";
import { createControls } from "../live/controls.js";
import { createEndedBanner } from "../live/ended_banner.js";
import { createFaultBanner } from "../live/fault_banner.js";
import { startFrameLoop } from "../live/frame_loop.js";
import { createGainPanel } from "../live/gain_panel.js";
import { createHealthStrip, healthStatus } from "../live/health_strip.js";
import { createKeyNumbers } from "../live/key_numbers.js";
import { leaveGuard } from "../live/leave_guard.js";
import { createLegPanel } from "../live/leg_panel.js";
import { createPeaksCard } from "../live/peaks_card.js";
import { createPresence } from "../live/presence.js";
import { pickSession } from "../live/session_picker.js";
import { loadLiveState } from "../live/state.js";
import { createStateBadge } from "../live/state_badge.js";
import { createStreamStatus } from "../live/stream_status.js";
import { LoopState } from "../vocabulary.js";

const FAULT_LOOKUP_MS = 2000;

export async function mount(container, params) {
  if (params.id === undefined) {
    await pickSession(container);
    return null;
  }
  const sessionId = Number(params.id);
  setLiveSession(sessionId);
  const me = currentUser();
  let state;
  try {
    state = await loadLiveState(sessionId, me, canControl(me));
  } catch (err) {
    container.append(h("p", { class: "banner-error" }, `Could not load session ${sessionId}: ${err.message}`));
    return null;
  }
  // The E-STOP names whom it reaches; an ended session has no torque to stop.
  setLiveSession(state.ended() ? null : sessionId, state.participant.code);

  // ---- the pieces (the render functions below are hoisted; they run once all pieces exist) ----
  const actions = createActions(state, { onBusy: renderState, onSettled: () => { renderState(); renderConnection(); } });
  const { act, showBanner } = actions;
  const badge = createStateBadge();
  const controls = createControls(state, act);
  const presence = createPresence(state, { showBanner, onChange: renderState });
  const gain = createGainPanel(state, { act, showBanner, onChange: renderState });
  const clockBox = createClockBox();
  const healthStrip = createHealthStrip();
  const faultBanner = createFaultBanner();
  const endedBanner = createEndedBanner();
  const keyNumbers = createKeyNumbers();
  const charts = createCharts(state);
  const peaks = createPeaksCard();
  const legPanel = createLegPanel();
  const streamStatus = createStreamStatus(container, charts.element, charts.overlay);

  container.append(
    h(
      "div",
      { class: "live" },
      h(
        "div",
        { class: "live-head" },
        h("h1", { style: "margin:0" }, `Session ${sessionId} · ${state.participant.code}`),
        badge.element,
        h("div", { class: "live-controls", role: "group", "aria-label": "Assistance controls" }, controls.arm, controls.stop, controls.pause),
        h("div", { class: "status-row" }, clockBox.element, healthStrip.element),
        presence.line,
      ),
      actions.banner,
      faultBanner.element,
      endedBanner.element,
      keyNumbers.element,
      h("div", { class: "main-col" }, charts.element, peaks.element),
      h("div", { class: "side" }, gain.element),
      legPanel.element,
    ),
  );
  gain.element.after(documentationPanel({ sessionId, canWrite: state.operator }).element); // a note and a rating while walking

  // ---- renderers ----
  function renderState() {
    badge.render(state, performance.now());
    controls.render();
    gain.renderControls();
    presence.renderControl();
  }
  let estopReaches = !state.ended();
  function renderConnection() {
    streamStatus.render(state, performance.now());
    endedBanner.render(state);
    if (estopReaches && state.ended()) setLiveSession(null); // stopped here or elsewhere: no torque left to stop
    estopReaches = !state.ended();
  }
  // Faulted with no cause known here (the page opened, or its link came back, after the fault's
  // frame): the session's events name it. Asked at most every FAULT_LOOKUP_MS.
  let faultLookupAt = -Infinity;
  function lookUpFaults() {
    const now = performance.now();
    if (state.loopState !== LoopState.FAULTED || state.latched().length || now - faultLookupAt < FAULT_LOOKUP_MS) return;
    faultLookupAt = now;
    get(`/api/sessions/${sessionId}/events`).then((events) => {
      state.applyFaultEvents(events);
      faultBanner.render(state);
    }).catch(() => {});
  }
  function renderHealth() {
    const now = performance.now();
    const status = healthStatus({
      state: state.loopState, pausing: state.pausing, live: state.current(now), offline: navigator.onLine === false,
      ended: state.ended(), latched: state.latched(), lateRecently: state.lateRecently(now), dataAgeS: state.dataAgeS(now),
    });
    healthStrip.update({ status, health: state.latest ? state.latest.health || {} : null, faults: state.faults, fps: window.exostrideStats?.fps });
  }
  function renderSlow() {
    renderState();
    renderConnection();
    lookUpFaults();
    gain.renderReadout();
    if (state.latest) keyNumbers.update({ strides: state.strides, gain: state.ended() ? null : state.latest.gain, tally: state.tally });
    charts.renderPhase();
    peaks.renderCurrentStride(state);
    renderHealth();
    clockBox.render(state, performance.now());
  }

  const stopFrames = startFrameLoop({ everyFrame: charts.renderIfDirty, slow: renderSlow });
  // Losing or regaining the network shows at once, not at the next animation frame (a busy tablet skips frames).
  window.addEventListener("offline", renderSlow);
  window.addEventListener("online", renderSlow);

  // ---- the stream ----
  function onTelemetry(msg) {
    const { stateChanged, newStrides } = state.applyTelemetry(msg, performance.now());
    gain.updateAssist(msg);
    if (newStrides) peaks.render(state);
    if (stateChanged) {
      renderState();
      faultBanner.render(state);
    }
    charts.markDirty();
  }
  function onStatus(status) {
    state.applyStatus(status);
    renderConnection();
    renderState();
    if (!state.ended()) return;
    get(`/api/sessions/${sessionId}`).then((s) => {
      state.session = s;
      renderConnection();
      renderState();
      clockBox.render(state, performance.now());
    }).catch(() => {});
  }
  const socket = new LiveSocket(sessionId, {
    onMessage: (msg) => {
      if (msg.type === "telemetry") onTelemetry(msg);
      else if (msg.type === "presence") {
        state.applyPresence(msg);
        presence.render();
        renderState();
        if (state.wantsControl()) presence.acquire(true);
      } else if (msg.type === "status") onStatus(msg.status);
      else if (msg.type === "ack" && !msg.ok) showBanner(`${msg.command} refused: ${msg.message}`);
    },
    onState: (connection, info) => {
      const states = window.exostrideStats.liveStates || (window.exostrideStats.liveStates = []);
      states.push(connection);
      states.splice(0, Math.max(0, states.length - 50));
      state.applyConnection(connection, info, performance.now());
      renderConnection();
      renderState();
    },
  });

  legPanel.start();
  renderState();
  faultBanner.render(state);
  presence.render();
  renderHealth();
  peaks.render(state);
  renderConnection();
  clockBox.render(state, performance.now());
  if (!state.ended()) socket.start();

  const unmount = () => {
    stopFrames();
    window.removeEventListener("offline", renderSlow);
    window.removeEventListener("online", renderSlow);
    legPanel.destroy();
    socket.stop();
    charts.destroy();
    setConnection("live", null);
    presence.release();
  };
  return { unmount, beforeLeave: leaveGuard(state, showBanner) };
}
