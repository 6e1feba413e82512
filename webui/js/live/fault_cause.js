// What really stopped the torque, for the fault banner and the health strip. The server's
// watchdogs stop a session through an e-stop whose reason names them ("dashboard_lost",
// "server_lost"; server/supervisor.py): the loop latches that as its own code, but the session's
// events also hold the watchdog's audit row (action "estop", message "dashboard_lost: …"), which
// must not read as "the e-stop was pressed". One cause recorded twice within a few seconds is one fault.
import { FaultCode, LoopState } from "../vocabulary.js";

const SAME_FAULT_WITHIN_MS = 5000;
const ARMING_ACTIONS = new Set(["rearm", "resume"]);

/** The fault's cause as a vocabulary code: an e-stop sent by a watchdog is that watchdog's code. */
export function causeCode(fault) {
  if (fault.code !== FaultCode.ESTOP) return fault.code;
  const message = String(fault.message || "");
  for (const code of [FaultCode.DASHBOARD_LOST, FaultCode.SERVER_LOST]) {
    if (message.startsWith(code) || message.startsWith(`e-stop: ${code}`)) return code;
  }
  return fault.code;
}

const atMs = (f) => Date.parse(f.wall_time_utc || "");

/** `faults` with each cause once: a repeat of the previous fault's cause within a few seconds is dropped. */
export function distinctFaults(faults) {
  const out = [];
  for (const f of faults) {
    const fault = { ...f, code: causeCode(f) };
    const prev = out[out.length - 1];
    if (prev && prev.code === fault.code && Math.abs(atMs(fault) - atMs(prev)) <= SAME_FAULT_WITHIN_MS) continue;
    out.push(fault);
  }
  return out;
}

/**
 * The faults in a session's events ({code, message, wall_time_utc, beforeArming}) and how many of
 * them a later arming cleared: those latched now are `faults.slice(cleared)`.
 */
export function faultsFromEvents(events) {
  const faults = [];
  let cleared = 0;
  let armedOnce = false;
  for (const e of events) {
    if (ARMING_ACTIONS.has(e.action) && e.new_value === LoopState.ARMED) {
      armedOnce = true;
      cleared = faults.length;
    } else if (e.kind === "fault") {
      faults.push({ code: e.action, message: e.message, wall_time_utc: e.at, beforeArming: !armedOnce });
    }
  }
  const latched = distinctFaults(faults.slice(cleared));
  return { faults: [...faults.slice(0, cleared), ...latched], cleared };
}
