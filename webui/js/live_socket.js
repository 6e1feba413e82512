// The live WebSocket of one session: heartbeats, reconnection with backoff, and staleness.
// It reports its state at once so that the UI never presents old data as live.

const HEARTBEAT_MS = 500;
const STALE_AFTER_MS = 1000;
const BACKOFF_MS = [250, 500, 1000, 2000, 4000, 5000];

export class LiveSocket {
  /**
   * @param {number|string} sessionId
   * @param {{onMessage: (msg: object) => void, onState: (state: string, info: object) => void}} handlers
   * States: "connecting", "live", "stale", "reconnecting" (info.retryInMs), "closed" (info.reason).
   */
  constructor(sessionId, handlers) {
    this.url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/sessions/${sessionId}/live`;
    this.handlers = handlers;
    this.ws = null;
    this.attempt = 0;
    this.stopped = false;
    this.lastTelemetryAt = 0;
    this.state = "";
    this.timers = [];
  }

  start() {
    this.#startHeartbeat();
    this.timers.push(setInterval(() => this.#checkStale(), 200));
    this.onlineListener = () => { if (!this.ws && !this.stopped) this.#connect(); };
    window.addEventListener("online", this.onlineListener);
    this.#connect();
  }

  stop() {
    this.stopped = true;
    this.timers.forEach(clearInterval);
    if (this.heartbeatWorker) this.heartbeatWorker.terminate();
    clearTimeout(this.retryTimer);
    window.removeEventListener("online", this.onlineListener);
    if (this.ws) this.ws.close(1000, "view closed");
    this.ws = null;
  }

  send(message) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify(message));
  }

  #setState(state, info = {}) {
    if (state === this.state && state !== "reconnecting") return;
    this.state = state;
    this.handlers.onState(state, info);
  }

  #connect() {
    clearTimeout(this.retryTimer);
    if (!navigator.onLine) {
      // Wait for the "online" event rather than logging failed attempts while offline.
      this.#setState("reconnecting", { retryInMs: null, offline: true });
      return;
    }
    this.#setState(this.attempt ? "reconnecting" : "connecting", { retryInMs: 0 });
    const ws = new WebSocket(this.url);
    this.ws = ws;
    ws.onopen = () => {
      this.attempt = 0;
      this.lastTelemetryAt = performance.now();
      this.#setState("stale", { waiting: true });
      this.#heartbeat();
    };
    ws.onmessage = (event) => {
      let message;
      try { message = JSON.parse(event.data); } catch { return; }
      if (message.type === "telemetry") {
        this.lastTelemetryAt = performance.now();
        this.#setState("live");
      }
      this.handlers.onMessage(message);
    };
    ws.onclose = (event) => {
      if (this.ws !== ws) return;
      this.ws = null;
      if (this.stopped) return;
      if (event.code >= 4000 && event.code < 5000) {
        this.#setState("closed", { reason: event.reason || `closed by the server (${event.code})` });
        return;
      }
      const delay = BACKOFF_MS[Math.min(this.attempt, BACKOFF_MS.length - 1)];
      this.attempt += 1;
      this.#setState("reconnecting", { retryInMs: delay });
      this.retryTimer = setTimeout(() => this.#connect(), delay);
    };
  }

  #heartbeat() {
    this.send({ type: "heartbeat" });
  }

  /** Heartbeats on a worker's clock (webui/js/heartbeat_worker.js), or the page's own without one. */
  #startHeartbeat() {
    const fallback = (err) => {
      console.warn("heartbeat worker unavailable, using the page's timer", err);
      if (this.heartbeatWorker) this.heartbeatWorker.terminate();
      this.heartbeatWorker = null;
      if (!this.stopped) this.timers.push(setInterval(() => this.#heartbeat(), HEARTBEAT_MS));
    };
    try {
      this.heartbeatWorker = new Worker("/js/heartbeat_worker.js");
      this.heartbeatWorker.onmessage = () => this.#heartbeat();
      this.heartbeatWorker.onerror = fallback;
      this.heartbeatWorker.postMessage({ periodMs: HEARTBEAT_MS });
    } catch (err) {
      fallback(err);
    }
  }

  #checkStale() {
    if (this.state === "live" && performance.now() - this.lastTelemetryAt > STALE_AFTER_MS) this.#setState("stale", {});
  }
}
