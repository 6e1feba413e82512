// Small DOM helpers: element building without a framework, and escaping.

/** Creates an element: h("button", {class: "btn", onclick}, "Text", child). */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith("on") && typeof value === "function") el.addEventListener(key.slice(2), value);
    else if (key === "class") el.className = value;
    else if (key === "dataset") Object.assign(el.dataset, value);
    else if (value === true) el.setAttribute(key, "");
    else el.setAttribute(key, String(value));
  }
  for (const child of children.flat()) {
    if (child === undefined || child === null || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return el;
}

/** Formats a number with fixed decimals, or an em dash when it is missing. */
export function fmt(value, decimals = 2) {
  return value === null || value === undefined || !Number.isFinite(Number(value))
    ? "—"
    : Number(value).toFixed(decimals);
}

// Every time the dashboard shows is UTC with the zone said, as the server's audit sentences and the
// PDF report write them (docs/dashboard.md, Times): one zone on every page and on paper.
const NO_ZONE = /T\d{2}:\d{2}(:\d{2}(\.\d+)?)?$/; // a date-time without "Z" or an offset

/** "2026-12-23T16:05:16.250Z" of an ISO string (one without a zone is UTC, as the server means it),
 * epoch milliseconds or a Date; null when it is not a time. */
function utcIso(value) {
  if (value === null || value === undefined || value === "") return null;
  const d = new Date(typeof value === "string" && NO_ZONE.test(value) ? `${value}Z` : value);
  return Number.isNaN(d.getTime()) ? null : d.toISOString();
}

/** A date and time in UTC, "2026-12-23 16:05:16 UTC"; an em dash when missing. */
export function fmtTime(value) {
  if (value === null || value === undefined || value === "") return "—";
  const iso = utcIso(value);
  return iso === null ? String(value) : `${iso.slice(0, 10)} ${iso.slice(11, 19)} UTC`;
}

/** A time of day in UTC, "16:05:16 UTC", for events within today's session. */
export function fmtClock(value) {
  const iso = utcIso(value);
  return iso === null ? "—" : `${iso.slice(11, 19)} UTC`;
}

/** A UTC calendar date, "2026-12-23". */
export function fmtDate(value) {
  const iso = utcIso(value);
  return iso === null ? "—" : iso.slice(0, 10);
}
