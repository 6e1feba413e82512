// The live WebSocket, held by a dedicated worker so that its heartbeat does not wait for the page's
// main thread. That thread is shared with the same-origin 3D view, and a busy frame, a multi-second
// load of the 3D view's scripts or a throttled background timer must not look like a lost dashboard
// to the server's watchdog (which zeroes torque after its dashboard timeout, 3 s by default, without a heartbeat).
// A page that has truly hung must still lose the session: the page posts {type: "alive"} from its
// own timer, and the worker stops heartbeating once it has not heard that for MAIN_THREAD_STALL_MS.
//
// In:  {type: "open", url, heartbeatMs}, {type: "send", data}, {type: "close", code, reason},
//      {type: "alive"}.
// Out: {type: "open"}, {type: "message", data}, {type: "close", code, reason}.

const MAIN_THREAD_STALL_MS = 10_000;

let ws = null;
let timer = null;
let aliveAt = performance.now();

function heartbeat() {
  if (!ws || ws.readyState !== WebSocket.OPEN) return;
  if (performance.now() - aliveAt > MAIN_THREAD_STALL_MS) return; // the page hung: let the watchdog act
  ws.send(JSON.stringify({ type: "heartbeat" }));
}

function openSocket(url, heartbeatMs) {
  ws = new WebSocket(url);
  ws.onopen = () => {
    self.postMessage({ type: "open" });
    heartbeat();
    timer = setInterval(heartbeat, heartbeatMs);
  };
  ws.onmessage = (event) => self.postMessage({ type: "message", data: event.data });
  ws.onclose = (event) => {
    clearInterval(timer);
    self.postMessage({ type: "close", code: event.code, reason: event.reason });
  };
}

self.onmessage = ({ data: message }) => {
  if (message.type === "open" && !ws) openSocket(message.url, message.heartbeatMs);
  else if (message.type === "alive") aliveAt = performance.now();
  else if (message.type === "send" && ws && ws.readyState === WebSocket.OPEN) ws.send(message.data);
  else if (message.type === "close" && ws) ws.close(message.code, message.reason);
};
