// The live WebSocket of one session: heartbeats, reconnection with backoff, and staleness.
// It reports its state at once so that the UI never presents old data as live: a socket that goes
// quiet is "stale" after STALE_AFTER_MS, and at once when the browser reports the network gone (the
// socket itself may stay open through a drop, and deliver again when the link is back). The socket itself
// lives in a dedicated worker (webui/js/live_socket_worker.js), which sends the heartbeat on its own
// clock; without workers it is an ordinary WebSocket heartbeating from the page's timer.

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
    this.timers.push(setInterval(() => this.#heartbeat(), HEARTBEAT_MS));
    this.timers.push(setInterval(() => this.#checkStale(), 200));
    this.onlineListener = () => { if (!this.ws && !this.stopped) this.#connect(); };
    this.offlineListener = () => { if (this.state === "live") this.#setState("stale", { offline: true }); };
    window.addEventListener("online", this.onlineListener);
    window.addEventListener("offline", this.offlineListener);
    this.#connect();
  }

  stop() {
    this.stopped = true;
    this.timers.forEach(clearInterval);
    clearTimeout(this.retryTimer);
    window.removeEventListener("online", this.onlineListener);
    window.removeEventListener("offline", this.offlineListener);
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
    const ws = openSocket(this.url);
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

  /** From the page's timer: the worker's socket hears that the page is alive (it heartbeats on its
   * own clock); a plain WebSocket gets the heartbeat itself. */
  #heartbeat() {
    if (this.ws instanceof WorkerSocket) this.ws.alive();
    else this.send({ type: "heartbeat" });
  }


  #checkStale() {
    if (this.state === "live" && performance.now() - this.lastTelemetryAt > STALE_AFTER_MS) this.#setState("stale", {});
  }
}

let workersFailed = typeof Worker !== "function";

/** A socket for ``url``: in a worker where possible, else a plain WebSocket. */
function openSocket(url) {
  return workersFailed ? new WebSocket(url) : new WorkerSocket(url);
}

/** A WebSocket held by webui/js/live_socket_worker.js, with the members LiveSocket uses
 * (readyState, onopen, onmessage, onclose, send, close). */
class WorkerSocket {
  constructor(url) {
    this.readyState = WebSocket.CONNECTING;
    this.onopen = this.onmessage = this.onclose = null;
    this.worker = new Worker("/js/live_socket_worker.js");
    this.worker.onmessage = ({ data: message }) => {
      if (message.type === "open") {
        this.readyState = WebSocket.OPEN;
        if (this.onopen) this.onopen();
      } else if (message.type === "message") {
        if (this.onmessage) this.onmessage({ data: message.data });
      } else if (message.type === "close") {
        this.#closed(message.code, message.reason);
      }
    };
    this.worker.onerror = (event) => {
      event.preventDefault();
      console.warn("live socket worker failed; using a plain WebSocket from now on", event.message);
      workersFailed = true;
      this.#closed(1006, "live socket worker failed");
    };
    this.worker.postMessage({ type: "open", url, heartbeatMs: HEARTBEAT_MS });
  }

  send(data) {
    if (this.readyState === WebSocket.OPEN) this.worker.postMessage({ type: "send", data });
  }

  alive() {
    this.worker.postMessage({ type: "alive" });
  }

  close(code, reason) {
    if (this.readyState === WebSocket.CLOSED) return;
    this.readyState = WebSocket.CLOSING;
    this.worker.postMessage({ type: "close", code, reason });
    // The worker reports the close; should it not (a socket that never opened), end it anyway.
    setTimeout(() => this.#closed(code, reason), 2000);
  }

  #closed(code, reason) {
    if (this.readyState === WebSocket.CLOSED) return;
    this.readyState = WebSocket.CLOSED;
    this.worker.terminate();
    if (this.onclose) this.onclose({ code, reason });
  }
}
