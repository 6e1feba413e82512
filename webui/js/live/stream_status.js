// Whether the live view's data is current: the charts' overlay and the stale look of every live
// value while it is not (connecting, stale, offline, reconnecting, closed, ended, or a last frame
// older than the age label's warning), and the top bar's pill. Rendered on every slow frame, so the
// look follows the data's age and not only the socket's events.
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
function overlayText(state, nowMs) {
  const { connection, connectionInfo: info, session } = state;
  if (state.ended()) return `Session ended (${session.status}).`;
  if (navigator.onLine === false || info.offline) return "OFFLINE: this tablet has no network.";
  if (connection === "connecting") return "Connecting to the live stream…";
  if (connection === "reconnecting") return `CONNECTION LOST: reconnecting${info.retryInMs ? ` in ${(info.retryInMs / 1000).toFixed(1)} s` : ""}.`;
  if (connection === "closed") return `Live stream closed: ${info.reason}.`;
  if (!state.running()) return `Session ${session.status}.`;
  if (info.waiting && state.lastDataAt === null) return "Connected, waiting for data…";
  return `STALE: no data for ${state.dataAgeS(nowMs).toFixed(1)} s.`;
}

/** render(state, nowMs): `container` holds the `.live-values`; `charts` and `overlay` from charts.js. */
export function createStreamStatus(container, charts, overlay) {
  let pillShown = "";
  function render(state, nowMs) {
    const stale = !state.current(nowMs);
    charts.classList.toggle("is-stale", stale);
    container.querySelectorAll(".live-values").forEach((el) => el.classList.toggle("is-stale", stale));
    overlay.hidden = !stale;
    const lastTime = state.latest && !state.ended() ? ` Last data at ${formatDuration(state.latest.time_s)} session time.` : "";
    const text = stale ? `${overlayText(state, nowMs)}${lastTime}` : "";
    if (overlay.textContent !== text) overlay.textContent = text;
    if (state.ended()) {
      if (pillShown !== "ended") setConnection("live", null); // nothing live to report: the pill goes back to the server's state
      pillShown = "ended";
      return;
    }
    const [pill, pillText] = navigator.onLine === false ? ["offline", "Live: OFFLINE"] : PILL[state.connection];
    if (pillShown !== pill + pillText) setConnection("live", pill, pillText);
    pillShown = pill + pillText;
  }
  return { render };
}
