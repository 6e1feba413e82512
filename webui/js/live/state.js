// The live view's state: one object for what the renderers in webui/js/live/ read (the session,
// the loop's state, the faults, the strides, who watches and who controls, the link), changed
// only by its apply* methods, from the live stream's messages, and by the view's actions.
import { get } from "../api.js";
import { toPercent } from "../assistance.js";
import { SampleRing } from "../strip_chart.js";
import { LoopState, SessionStatus, isEndedStatus } from "../vocabulary.js";
import { faultsFromEvents } from "./fault_cause.js";
import { WalkTally } from "./key_numbers.js";
import { DATA_AGE_WARN_S, SessionClock } from "./session_clock.js";

const RING_SAMPLES = 1200; // 12 s at 100 Hz
const STRIDES_KEPT = 200;
const COLUMNS = [
  "time_s", "estimate_nm_per_kg", "filtered_nm_per_kg", "ground_truth_nm_per_kg",
  "command_nm", "measured_nm", "p_stance", "stance",
];
/** Deadline misses within this many seconds make the strip say the controller was briefly late. */
const LATE_RECENT_S = 10;
/** Frames come 25 times a second: one older than this is late, and the health strip is never green. */
export const FRESH_FRAME_S = 0.5;

export class LiveState {
  /** `sessionId` as routed, `faults`: those recorded before this page connected, of which the first
   * `faultsCleared` were cleared by a later arming; `me` the signed-in user, `operator` whether they may control. */
  constructor({ sessionId, session, participant, faults, faultsCleared = 0, me, operator }) {
    this.sessionId = sessionId;
    this.session = session;
    this.participant = participant;
    this.me = me;
    this.operator = operator;
    this.faults = faults;
    this.faultsCleared = faultsCleared; // faults before this index were cleared by a re-arm
    this.ring = new SampleRing(COLUMNS, RING_SAMPLES);
    this.strides = [];
    this.latest = null; // last telemetry frame (without its arrays)
    this.loopState = session.state || LoopState.DISARMED;
    this.pausing = false; // armed, ramping to zero after Pause
    this.controller = session.controller ?? null;
    this.viewers = [];
    this.autoAcquired = false; // control was asked for once, unprompted
    this.connection = "connecting"; // the live socket's state (live_socket.js)
    this.connectionInfo = {};
    this.socketDownAt = null; // performance.now() when the live socket went down, while it is down
    this.lastDataAt = null; // performance.now() when the last telemetry frame arrived
    this.lateUntil = -Infinity; // performance.now() until which the controller counts as "briefly late"
    this.lastMisses = null;
    this.proposedPercent = toPercent(session.gain_fraction ?? participant.gain_fraction);
    this.observedScale = NaN;
    this.busy = false; // a command is under way
    this.clock = new SessionClock(session.started_at);
    this.tally = new WalkTally(sessionId);
  }

  ended() {
    return isEndedStatus(this.session.status);
  }

  running() {
    return this.session.status === SessionStatus.RUNNING;
  }

  isLive() {
    return this.connection === "live" && navigator.onLine !== false;
  }

  /** Seconds since the last telemetry frame (NaN before the first). */
  dataAgeS(nowMs) {
    return this.lastDataAt === null ? NaN : (nowMs - this.lastDataAt) / 1000;
  }

  /** Whether what is shown is current: live, and the last frame younger than the age label's warning. */
  current(nowMs) {
    return this.isLive() && !this.ended() && this.dataAgeS(nowMs) <= DATA_AGE_WARN_S;
  }

  /** Seconds without data while it should come (since the last frame, else since the link went down); null while current. */
  lossS(nowMs) {
    if (this.current(nowMs)) return null;
    const since = this.lastDataAt ?? this.socketDownAt;
    return since === null ? 0 : (nowMs - since) / 1000;
  }

  iControl() {
    return this.operator && this.controller === this.me.username;
  }

  /** Whether this page may send a command now. */
  canAct() {
    return this.iControl() && this.isLive() && !this.busy;
  }

  /** The faults latched now (newest last). */
  latched() {
    return this.faults.slice(this.faultsCleared);
  }

  /** The ring's phase column: the known stance where the source has it, else the estimated one. */
  phaseColumn() {
    return Number.isFinite(this.ring.last("stance")) ? "stance" : "p_stance";
  }

  /** One telemetry batch; returns whether the state (or its faults) changed and whether strides came. */
  applyTelemetry(msg, nowMs) {
    const n = msg.time_s.length;
    this.lastDataAt = nowMs;
    this.clock.observe(msg.time_s, msg.strides);
    msg.time_s = msg.time_s.map((t) => this.clock.ofSample(t)); // one clock: the charts' axis is session time
    this.ring.push(msg, n);
    this.#observeScale(msg, n);
    const prevState = this.loopState;
    const wasPausing = this.pausing;
    this.loopState = msg.state;
    this.pausing = Boolean(msg.pausing);
    this.latest = { time_s: msg.time_s[n - 1], gain: msg.gain, health: msg.health };
    // Faults before a batch that is not faulted were cleared (by a re-arm). Counted before this
    // batch's own faults: those came from ticks before the state changed, and are what latched.
    if (msg.state !== LoopState.FAULTED) this.faultsCleared = this.faults.length;
    const newFaults = Boolean(msg.faults && msg.faults.length);
    // The state before the batch tells whether a fault latched before assistance was ever armed.
    if (newFaults) this.faults = this.faults.concat(msg.faults.map((f) => ({ ...f, whileState: prevState })));
    const newStrides = Boolean(msg.strides && msg.strides.length);
    if (newStrides) {
      this.strides.push(...msg.strides);
      this.strides.splice(0, Math.max(0, this.strides.length - STRIDES_KEPT));
      this.tally.add(msg.strides);
    }
    return { stateChanged: prevState !== this.loopState || wasPausing !== this.pausing || newFaults, newStrides };
  }

  /** Observed scale: command ÷ filtered estimate where the estimate is large and the cap does not clamp. */
  #observeScale(msg, n) {
    for (let i = 0; i < n; i += 1) {
      const est = msg.filtered_nm_per_kg[i];
      const cmd = msg.command_nm[i];
      if (est !== null && cmd !== null && est > 0.4 && Math.abs(cmd) > 0.5 && Math.abs(cmd) < this.participant.max_torque_nm * 0.98) this.observedScale = cmd / est;
    }
    if (msg.state !== LoopState.ARMED) this.observedScale = NaN;
  }

  /** Who watches and who controls (a presence message). */
  applyPresence(msg) {
    this.viewers = msg.viewers || [];
    this.controller = msg.controller ?? null;
  }

  /** Whether to ask for control unprompted: an operator, nobody in control, not asked before. */
  wantsControl() {
    return this.operator && this.controller === null && !this.autoAcquired && !this.ended();
  }

  /** The session's events, while it is faulted with no latched fault known here (the page opened,
   * or its link came back, after the fault's frame): the faults latched since the last arming. */
  applyFaultEvents(events) {
    if (this.loopState !== LoopState.FAULTED || this.latched().length) return;
    const { faults, cleared } = faultsFromEvents(events);
    this.faults = faults;
    this.faultsCleared = cleared;
  }

  applyStatus(status) {
    this.session = { ...this.session, status };
  }

  /** The live socket's state ("connecting" | "live" | "stale" | "reconnecting" | "closed"). */
  applyConnection(connection, info, nowMs) {
    const socketDown = connection === "reconnecting" || connection === "closed";
    if (!socketDown) this.socketDownAt = null;
    else if (this.socketDownAt === null) this.socketDownAt = nowMs;
    this.connection = connection;
    this.connectionInfo = info;
  }

  /** Whether the loop missed deadlines in the last seconds (new misses since the last look). */
  lateRecently(nowMs) {
    const hl = this.latest ? this.latest.health || {} : null;
    if (hl && this.lastMisses !== null && hl.deadline_misses > this.lastMisses) this.lateUntil = nowMs + LATE_RECENT_S * 1000;
    if (hl) this.lastMisses = hl.deadline_misses;
    return nowMs < this.lateUntil;
  }
}

/** The state of session `sessionId` from the server; throws when the session or its participant cannot be read. */
export async function loadLiveState(sessionId, me, operator) {
  const session = await get(`/api/sessions/${sessionId}`);
  const participant = await get(`/api/participants/${session.participant_id}`);
  let recorded = { faults: [], cleared: 0 };
  try {
    // Faults latched before this page connected come from the session's event log.
    recorded = faultsFromEvents(await get(`/api/sessions/${sessionId}/events`));
  } catch {
    /* the live stream still reports new faults */
  }
  return new LiveState({ sessionId, session, participant, faults: recorded.faults, faultsCleared: recorded.cleared, me, operator });
}
