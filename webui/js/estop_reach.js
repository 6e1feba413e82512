// Whom the E-STOP reaches: the session on screen and every running session (the list is polled by
// estop.js). The button and the messages name them ("PS-07 (session 12)"), so that nobody stops
// another participant's session without being told.

let live = null; // {id, code}: the live view's session while it runs
let running = []; // [{id, code}] from GET /api/sessions

/** "PS-07 (session 12)", or "session 12" where the participant code is not known. */
export function sessionName({ id, code }) {
  return code ? `${code} (session ${id})` : `session ${id}`;
}

/** "A", "A and B", "A, B and C". */
export function listOf(names) {
  return names.length < 2 ? names.join("") : `${names.slice(0, -1).join(", ")} and ${names[names.length - 1]}`;
}

/** The live view's session (null once it is left or has ended). */
export function setLiveTarget(id, code = null) {
  live = id === null || id === undefined ? null : { id: Number(id), code };
}

/** The running sessions, from GET /api/sessions (each with `participant_code` where the server sends it). */
export function setRunningTargets(sessions) {
  running = sessions.map((s) => ({ id: Number(s.id), code: s.participant_code ?? null }));
}

/** The sessions an e-stop now goes to: the one on screen first, then every running one, once each. */
export function targets() {
  const byId = new Map();
  for (const t of [live, ...running]) {
    if (t === null) continue;
    const known = byId.get(t.id);
    byId.set(t.id, { id: t.id, code: t.code ?? known?.code ?? null });
  }
  return [...byId.values()];
}

/** The button's second line and its accessible name for `list` (targets()). */
export function reachText(list, shortcut) {
  const names = list.map(sessionName);
  const sub = !list.length ? "zero torque" : list.length === 1 ? list[0].code || `session ${list[0].id}` : `all ${list.length} running`;
  const whom = !list.length ? "no running session known" : list.length === 1 ? names[0] : `all ${list.length} running sessions: ${listOf(names)}`;
  return { sub, aria: `Emergency stop: zero assistance torque now on ${whom}. Keyboard: ${shortcut}.` };
}
