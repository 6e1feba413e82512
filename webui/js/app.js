// Entry point: sign-in state, hash routing between pages, and the always-visible chrome
// (connection indicator, e-stop, frame-rate counter).
import { get, post, onUnauthorized } from "./api.js";
import { setConnection, watchServer } from "./connection.js";
import { installEstop, trackRunningSessions, setLiveSession } from "./estop.js";
import { dismissDialog } from "./dialog.js";
import { startFrameCounter } from "./frame_rate.js";
import { currentUser, setCurrentUser } from "./session_user.js";
import * as signin from "./views/signin.js";
import * as participants from "./views/participants.js";
import * as participantForm from "./views/participant_form.js";
import * as sessionSetup from "./views/session_setup.js";
import * as live from "./views/live.js";
import * as review from "./views/review.js";
import * as reviewSession from "./views/review_session.js";
import * as trends from "./views/trends.js";
import * as calibration from "./views/calibration.js";

// Routes: pattern → [view module, nav key]. `:name` captures one path segment.
const ROUTES = [
  ["/signin", signin, null],
  ["/participants", participants, "participants"],
  ["/participants/new", participantForm, "participants"],
  ["/participants/:id", participantForm, "participants"],
  ["/participants/:id/trends", trends, "review"],
  ["/participants/:id/calibration", calibration, "participants"],
  ["/sessions/new", sessionSetup, "setup"],
  ["/live", live, "live"],
  ["/live/:id", live, "live"],
  ["/review", review, "review"],
  ["/review/:id", reviewSession, "review"],
];

let unmount = null;
// A view may guard leaving it (the live view while armed): async () => true to leave.
let beforeLeave = null;
let currentHash = location.hash;
let asking = false;

/** Asks the current view whether it may be left; true when there is nothing to ask. */
async function mayLeave() {
  if (!beforeLeave || !currentUser()) return true;
  asking = true;
  try {
    return await beforeLeave();
  } finally {
    asking = false;
  }
}

function match(path) {
  for (const [pattern, view, nav] of ROUTES) {
    const names = [];
    const regex = new RegExp(
      "^" + pattern.replace(/:(\w+)/g, (_, name) => { names.push(name); return "([^/]+)"; }) + "$",
    );
    const m = regex.exec(path);
    if (m) return { view, nav, params: Object.fromEntries(names.map((n, i) => [n, decodeURIComponent(m[i + 1])])) };
  }
  return null;
}

async function route() {
  if (asking) return; // the leave dialog is open; its answer decides
  if (beforeLeave && location.hash !== currentHash) {
    const target = location.hash;
    history.replaceState(null, "", currentHash || "#/"); // still here while the dialog asks
    if (!(await mayLeave())) return;
    history.replaceState(null, "", target);
  }
  beforeLeave = null;
  currentHash = location.hash;
  const path = (location.hash || "#/").slice(1) || "/";
  const [bare, query] = path.split("?");
  if (!currentUser() && bare !== "/signin") {
    location.replace(`#/signin?next=${encodeURIComponent(path)}`);
    return;
  }
  const found = match(bare) || match("/participants");
  dismissDialog();
  if (unmount) {
    try { unmount(); } catch (err) { console.warn("view cleanup failed", err); }
    unmount = null;
  }
  setLiveSession(null);
  document.querySelectorAll("[data-nav]").forEach((a) => {
    if (a.dataset.nav === found.nav) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  });
  const container = document.getElementById("view");
  container.replaceChildren();
  const params = { ...found.params, query: new URLSearchParams(query || "") };
  // mount returns nothing, a cleanup function, or {unmount, beforeLeave}
  const mounted = (await found.view.mount(container, params)) || null;
  unmount = typeof mounted === "function" ? mounted : mounted?.unmount ?? null;
  beforeLeave = typeof mounted === "function" ? null : mounted?.beforeLeave ?? null;
  if (location.hash === currentHash) focusPageHeading(container);
}

/**
 * After a page change, focus (and so a screen reader's announcement) goes to the page's heading,
 * never <body>; the tab title follows it. A page that focused a field of its own while mounting
 * (sign-in's username) keeps that; a page that could not load focuses its error.
 */
function focusPageHeading(container) {
  const heading = container.querySelector("h1, h2");
  document.title = heading ? `${heading.textContent.trim()} · ExoStride` : "ExoStride dashboard";
  if (container.contains(document.activeElement) && document.activeElement !== container) return;
  const target = heading || container.querySelector(".banner-error") || container;
  if (!target.hasAttribute("tabindex")) target.setAttribute("tabindex", "-1");
  target.focus({ preventScroll: true });
  window.scrollTo(0, 0);
}

const SIGNED_IN_HINT = "exostride.signedIn";

function renderWho() {
  const user = currentUser();
  if (user) localStorage.setItem(SIGNED_IN_HINT, "1");
  else localStorage.removeItem(SIGNED_IN_HINT);
  const who = document.getElementById("who-name");
  if (user) who.replaceChildren(document.createTextNode(user.username), Object.assign(document.createElement("small"), { textContent: user.role }));
  else who.textContent = "Not signed in";
  const logout = document.getElementById("logout");
  logout.hidden = !user;
  if (user) logout.setAttribute("aria-label", `Sign out ${user.username}`);
  else logout.removeAttribute("aria-label");
  document.querySelector(".mainnav").hidden = !user;
  trackRunningSessions(Boolean(user));
}

/** The sign-in page announces a successful login with an "exostride:signedin" event. */
async function signedIn(next) {
  setCurrentUser(await get("/api/auth/me"));
  renderWho();
  location.hash = `#${next && next !== "/signin" ? next : "/participants"}`;
}

async function boot() {
  installEstop();
  startFrameCounter();
  watchServer();
  onUnauthorized(() => {
    setCurrentUser(null);
    renderWho();
    if (!location.hash.startsWith("#/signin")) location.hash = "#/signin";
  });
  document.getElementById("logout").addEventListener("click", async () => {
    if (!(await mayLeave())) return;
    beforeLeave = null;
    try { await post("/api/auth/logout"); } catch { /* signing out locally regardless */ }
    setCurrentUser(null);
    renderWho();
    location.hash = "#/signin";
  });
  // Probe the cookie only when this tablet signed in before: a fresh tablet goes straight to sign-in.
  if (localStorage.getItem(SIGNED_IN_HINT)) {
    try {
      setCurrentUser(await get("/api/auth/me"));
    } catch {
      setCurrentUser(null);
    }
  }
  renderWho();
  window.addEventListener("exostride:signedin", (event) => signedIn(event.detail.next));
  window.addEventListener("hashchange", route);
  await route();
}

setConnection("server", "reconnecting", "Connecting…");
boot();
