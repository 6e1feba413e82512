// The connection indicator in the top bar: always visible, worst state wins.

const sources = new Map(); // name → {level, text}
const LEVEL = { online: 0, stale: 1, reconnecting: 2, offline: 3 };

/** Reports one connection's state ("online" | "stale" | "reconnecting" | "offline") and its text. */
export function setConnection(source, state, text) {
  if (state === null) sources.delete(source);
  else sources.set(source, { state, text });
  render();
}

function render() {
  const el = document.getElementById("conn");
  let worst = { state: "offline", text: "Connecting…" };
  let worstLevel = -1;
  for (const entry of sources.values()) {
    if (LEVEL[entry.state] > worstLevel) {
      worst = entry;
      worstLevel = LEVEL[entry.state];
    }
  }
  el.dataset.state = worst.state;
  el.querySelector(".conn-icon").textContent = worst.state === "online" ? "●" : "▲";
  el.querySelector(".conn-text").textContent = worst.text;
}

let healthTimer = null;

/** Used only until the server has said its own timeout (a server from before it did): the
 * default of server/settings.py Limits.dashboard_heartbeat_timeout_s. */
const FALLBACK_DASHBOARD_TIMEOUT_S = 3;
let serverDashboardTimeoutS = null;

/** How long the server waits without an operator dashboard's heartbeat before it zeroes torque:
 * the configured value from GET /api/health, kept while the server is unreachable. */
export function dashboardTimeoutS() {
  return serverDashboardTimeoutS ?? FALLBACK_DASHBOARD_TIMEOUT_S;
}

/** Keeps the health answer's watchdog timeout; one that is absent or not a positive number is none. */
function noteHealth(health) {
  const timeoutS = Number(health?.dashboard_heartbeat_timeout_s);
  serverDashboardTimeoutS = Number.isFinite(timeoutS) && timeoutS > 0 ? timeoutS : null;
}

/** Polls GET /api/health so that the indicator shows a lost server on every page. */
export function watchServer(intervalMs = 3000) {
  const check = async () => {
    try {
      const response = await fetch("/api/health", { cache: "no-store" });
      if (!response.ok) throw new Error(String(response.status));
      noteHealth(await response.json().catch(() => null));
      setConnection("server", "online", "Server online");
    } catch {
      setConnection("server", "offline", "Offline: server unreachable");
    }
  };
  window.addEventListener("offline", () => setConnection("server", "offline", "Offline: no network"));
  window.addEventListener("online", check);
  clearInterval(healthTimer);
  healthTimer = setInterval(check, intervalMs);
  check();
}
