// Delivery of tapped e-stops: each target session's e-stop stays pending until the server
// confirms it with a 2xx, and is resent every RESEND_MS meanwhile, with the same `request_id` and
// the tap's time (`tapped_at`), so that an e-stop tapped during a network drop arrives once the
// link is back and the server takes the repeats as one e-stop (docs/api.md, "E-stop"). One request
// per session is in flight at a time, and one that gets no answer within ATTEMPT_TIMEOUT_MS (a
// half-open Wi-Fi link) is given up and sent again. Pending e-stops are kept in the tab's
// sessionStorage, so a reload of the page goes on sending them.

export const RESEND_MS = 250;
const ATTEMPT_TIMEOUT_MS = 2000;
const STORAGE_KEY = "exostride.estop.pending";

/** A random UUID (v4); crypto.randomUUID exists only in secure contexts (a LAN server over http is not). */
export function newRequestId() {
  if (typeof crypto.randomUUID === "function") return crypto.randomUUID();
  const b = crypto.getRandomValues(new Uint8Array(16));
  b[6] = (b[6] & 0x0f) | 0x40;
  b[8] = (b[8] & 0x3f) | 0x80;
  const hex = [...b].map((x) => x.toString(16).padStart(2, "0")).join("");
  return `${hex.slice(0, 8)}-${hex.slice(8, 12)}-${hex.slice(12, 16)}-${hex.slice(16, 20)}-${hex.slice(20)}`;
}

/** One try: resolves to {status, detail} (status 0: no answer), never rejects. */
async function postEstop(entry) {
  const abort = new AbortController();
  const timer = setTimeout(() => abort.abort(), ATTEMPT_TIMEOUT_MS);
  try {
    const response = await fetch(`/api/sessions/${entry.id}/estop`, {
      method: "POST",
      credentials: "same-origin",
      headers: { "Content-Type": "application/json", Accept: "application/json" },
      body: JSON.stringify({ reason: entry.reason, request_id: entry.requestId, tapped_at: entry.tappedAt }),
      keepalive: true, // outlives the page: a tap just before a reload or a tab close still goes out
      signal: abort.signal,
    });
    let detail = "";
    try {
      const body = await response.json();
      detail = typeof body?.detail === "string" ? body.detail : "";
    } catch {
      /* no JSON body */
    }
    return { status: response.status, detail };
  } catch (err) {
    const why = err?.name === "AbortError" ? `no answer within ${ATTEMPT_TIMEOUT_MS / 1000} s` : navigator.onLine ? "server unreachable" : "no network (this tablet is offline)";
    return { status: 0, detail: why };
  } finally {
    clearTimeout(timer);
  }
}

/**
 * What an answer means for a pending e-stop: "stopped" (confirmed), "ended" (409: the session is
 * not running, so there is no torque to stop), "missing" (404), or null: not delivered, send again
 * (no answer, 5xx, and also 401/403, which signing in again can cure).
 */
export function outcomeOf(status) {
  if (status >= 200 && status < 300) return "stopped";
  if (status === 409) return "ended";
  if (status === 404) return "missing";
  return null;
}

/** Words for an attempt that did not deliver. */
function failureText({ status, detail }) {
  if (status === 0) return detail;
  if (status === 401) return "signed out: sign in again";
  return `the server answered HTTP ${status}${detail ? ` (${detail})` : ""}`;
}

export class EstopDelivery {
  /** `onChange()` after every try and answer; `send` and `storage` are injectable for tests. */
  constructor({ onChange, send = postEstop, storage = globalThis.sessionStorage }) {
    this.onChange = onChange;
    this.send = send;
    this.storage = storage;
    this.pending = new Map(); // session id → entry
    this.settled = []; // the latest answers, newest last: {id, code, outcome, tappedAtMs, deliveredAtMs, tries}
    this.timer = null;
    this.#restore();
  }

  /** E-stop every target ({id, code}); resolves with each one's settled entry once all are (never rejects). */
  request(list, reason, tappedAtMs = Date.now()) {
    const waits = list.map((t) => {
      let entry = this.pending.get(t.id);
      if (!entry) {
        entry = {
          id: t.id, code: t.code, reason, requestId: newRequestId(), tappedAtMs,
          tappedAt: new Date(tappedAtMs).toISOString(), tries: 0, error: "", inFlight: false,
        };
        this.pending.set(t.id, entry);
      }
      return new Promise((resolve) => (entry.waiters ||= []).push(resolve));
    });
    this.#save();
    this.#tick();
    return Promise.all(waits);
  }

  /** The pending entries, oldest tap first. */
  pendingList() {
    return [...this.pending.values()].sort((a, b) => a.tappedAtMs - b.tappedAtMs);
  }

  #tick() {
    for (const entry of this.pending.values()) if (!entry.inFlight) this.#attempt(entry);
    clearTimeout(this.timer);
    if (this.pending.size) this.timer = setTimeout(() => this.#tick(), RESEND_MS);
    this.onChange();
  }

  async #attempt(entry) {
    entry.inFlight = true;
    entry.tries += 1;
    const answer = await this.send(entry);
    entry.inFlight = false;
    const outcome = outcomeOf(answer.status);
    if (outcome === null) {
      entry.error = failureText(answer);
      this.onChange();
      return;
    }
    this.pending.delete(entry.id);
    const done = { id: entry.id, code: entry.code, outcome, tappedAtMs: entry.tappedAtMs, deliveredAtMs: Date.now(), tries: entry.tries, detail: answer.detail };
    this.settled.push(done);
    this.settled.splice(0, Math.max(0, this.settled.length - 20));
    this.#save();
    for (const resolve of entry.waiters || []) resolve(done);
    this.onChange();
  }

  #save() {
    const kept = this.pendingList().map(({ id, code, reason, requestId, tappedAtMs, tappedAt }) => ({ id, code, reason, requestId, tappedAtMs, tappedAt }));
    try {
      if (kept.length) this.storage?.setItem(STORAGE_KEY, JSON.stringify(kept));
      else this.storage?.removeItem(STORAGE_KEY);
    } catch {
      /* private mode: pending e-stops last as long as the page */
    }
  }

  /** E-stops still pending when the page was reloaded: sent again at once. */
  #restore() {
    let kept;
    try {
      kept = JSON.parse(this.storage?.getItem(STORAGE_KEY) || "[]");
    } catch {
      kept = []; // unreadable: nothing to resume
    }
    for (const k of Array.isArray(kept) ? kept : []) {
      if (!Number.isInteger(k?.id) || typeof k.requestId !== "string") continue;
      this.pending.set(k.id, { ...k, tries: 0, error: "", inFlight: false, waiters: [] });
    }
    if (this.pending.size) queueMicrotask(() => this.#tick());
  }
}
