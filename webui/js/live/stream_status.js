// Whether the live view's data is live: the charts' overlay and the stale look of every live
// value while it is not (connecting, stale, reconnecting, closed, ended), and the top bar's pill.
import { setConnection } from "../connection.js";
import { formatDuration } from "./session_clock.js";

// The live socket's state → the connection pill's [state, text].
const PILL = {
  live: ["online", "Live"],
  connecting: ["reconnecting", "Live: connecting"],
  stale: ["stale", "Live: STALE"],
  reconnecting: ["reconnecting", "Live LOST: reconnecting"],
  closed: ["offline", "Live: closed"],
};

/** The overlay's words for the link's state. */
function overlayText(state) {
  const { connection, connectionInfo: info, session } = state;
  if (state.ended()) return `Session ended (${session.status}).`;
  if (connection === "connecting") return "Connecting to the live stream…";
  if (connection === "reconnecting") return info.offline ? "OFFLINE: waiting for the network." : `CONNECTION LOST: reconnecting${info.retryInMs ? ` in ${(info.retryInMs / 1000).toFixed(1)} s` : ""}.`;
  if (connection === "stale") return state.running() ? (info.waiting ? "Connected, waiting for data…" : "STALE: no data for over 1 s.") : `Session ${session.status}.`;
  if (connection === "closed") return `Live stream closed: ${info.reason}.`;
  return "";
}

/** render(state): `container` holds the `.live-values`; `charts` and `overlay` from charts.js. */
export function createStreamStatus(container, charts, overlay) {
  function render(state) {
    const stale = !state.isLive() || state.ended();
    charts.classList.toggle("is-stale", stale);
    container.querySelectorAll(".live-values").forEach((el) => el.classList.toggle("is-stale", stale));
    overlay.hidden = !stale;
    const lastTime = state.latest && !state.ended() ? ` Last data at ${formatDuration(state.latest.time_s)} session time.` : "";
    overlay.textContent = `${overlayText(state)}${stale ? lastTime : ""}`;
    if (state.ended()) {
      setConnection("live", null); // nothing live to report: the pill goes back to the server's state
      return;
    }
    const [pill, text] = PILL[state.connection];
    setConnection("live", pill, text);
  }
  return { render };
}
