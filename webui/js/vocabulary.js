// The loop's vocabularies and the dashboard's words for them, as the server spells them
// (GET /api/vocabulary, from hardware/channel.py and server/vocabulary.py): loop states, fault codes,
// sources and session statuses. Loaded once, before any view; nothing here spells a state itself.
//
// `LoopState.ARMED === "armed"`; naming a member the server does not send throws, so a rename on the
// server fails loudly instead of comparing against undefined. A code the server sends that has no
// words here (never expected) reads as the raw code with a generic text.

const RETRY_FIRST_MS = 250;
const RETRY_MAX_MS = 2000;

/** The vocabulary JSON; retried while the server is unreachable (the page cannot work without it). */
async function load() {
  for (let delayMs = RETRY_FIRST_MS; ; delayMs = Math.min(2 * delayMs, RETRY_MAX_MS)) {
    try {
      const response = await fetch("/api/vocabulary", { credentials: "same-origin" });
      if (response.ok) return await response.json();
    } catch {
      /* offline or the server restarting: try again */
    }
    await new Promise((resolve) => setTimeout(resolve, delayMs));
  }
}

const vocabulary = await load();

/** A frozen `{NAME: value}` whose unknown names throw. */
function constants(kind, terms) {
  const values = Object.freeze(Object.fromEntries(terms.map((t) => [t.name, t.value])));
  return new Proxy(values, {
    get(target, name) {
      if (typeof name === "string" && !(name in target)) throw new Error(`${kind}.${name} is not in the server's vocabulary`);
      return target[name];
    },
  });
}

const byValue = (terms) => new Map(terms.map((t) => [t.value, t]));
const loopStates = byValue(vocabulary.loop_states);
const faultCodes = byValue(vocabulary.fault_codes);
const sources = byValue(vocabulary.sources);
const sessionStatuses = byValue(vocabulary.session_statuses);

export const LoopState = constants("LoopState", vocabulary.loop_states);
export const FaultCode = constants("FaultCode", vocabulary.fault_codes);
export const SourceName = constants("SourceName", vocabulary.sources);
export const SessionStatus = constants("SessionStatus", vocabulary.session_statuses);

/** The badge of a loop state ("ARMED · assisting"); an unknown one reads as itself in capitals. */
export function stateLabel(state) {
  return loopStates.get(state)?.label ?? String(state || "unknown").toUpperCase();
}

/** The badge while armed and ramping to zero after Pause. */
export const PAUSING_LABEL = vocabulary.pausing_label;

/** A sentence on what happened, for the fault banner. */
export function faultText(code) {
  return faultCodes.get(code)?.explanation ?? vocabulary.generic_fault.explanation;
}

/** What stopped the torque, for the health strip ("Sensor signal lost"). */
export function faultHeadline(code) {
  return faultCodes.get(code)?.headline ?? vocabulary.generic_fault.headline;
}

/** What to check before re-arming, whatever the fault. */
export const REARM_ADVICE = vocabulary.rearm_advice;

/** Every source, in the server's order: {value, label, hint}. */
export const SOURCES = Object.freeze(vocabulary.sources.map(({ value, label, hint }) => Object.freeze({ value, label, hint })));

/** A source's label ("Simulated participant"); an unknown one reads as itself. */
export function sourceLabel(name) {
  return sources.get(name)?.label ?? String(name);
}

/** A source's one-line hint ("" for an unknown one). */
export function sourceHint(name) {
  return sources.get(name)?.hint ?? "";
}

/** Whether a session status is an ended one (stopped, completed, interrupted). */
export function isEndedStatus(status) {
  return sessionStatuses.get(status)?.ended ?? false;
}
