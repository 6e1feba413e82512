// The live view's key numbers, large enough to read at arm's length: the last stride's PF and DF
// peaks (estimate, delivered if the loop reports it, ground truth), the gain (target and applied,
// in % of body mass), cadence and walking time.
import { h, fmt } from "../dom.js";
import { toPercent } from "../assistance.js";
import { formatDuration } from "./session_clock.js";

const CADENCE_STRIDES = 10; // cadence over the last strides

/** Walking time and steps of one session, kept in sessionStorage so that a reload goes on counting. */
export class WalkTally {
  constructor(sessionId, storage = globalThis.sessionStorage) {
    this.key = `exostride.walk.${sessionId}`;
    this.storage = storage;
    let saved;
    try {
      saved = JSON.parse(storage?.getItem(this.key) || "null");
    } catch {
      saved = null; // unreadable: start again
    }
    this.walkingS = Number(saved?.walkingS) || 0;
    this.strides = Number(saved?.strides) || 0;
    this.lastStartS = Number.isFinite(saved?.lastStartS) ? saved.lastStartS : -Infinity;
  }

  /** Count strides not counted before (by their start time). */
  add(strides) {
    for (const s of strides) {
      if (!(s.start_s > this.lastStartS) || !Number.isFinite(s.duration_s)) continue;
      this.walkingS += s.duration_s;
      this.strides += 1;
      this.lastStartS = s.start_s;
    }
    try {
      this.storage?.setItem(this.key, JSON.stringify({ walkingS: this.walkingS, strides: this.strides, lastStartS: this.lastStartS }));
    } catch {
      /* private mode: the tally lasts as long as the page */
    }
  }
}

/** Steps per minute over the last strides (two steps a stride), or null without strides. */
export function cadenceStepsPerMin(strides) {
  const recent = strides.slice(-CADENCE_STRIDES).map((s) => s.duration_s).filter((d) => Number.isFinite(d) && d > 0);
  if (!recent.length) return null;
  const mean = recent.reduce((a, b) => a + b, 0) / recent.length;
  return 120 / mean;
}

function tile(id, label, ...values) {
  return h("div", { class: "key-tile", id }, h("div", { class: "key-label" }, label), h("div", { class: "key-values" }, ...values));
}

function value(id, caption) {
  return h("span", { class: "key-value" }, h("b", { class: "num", id }, "—"), h("small", {}, caption));
}

/** The card and its update({strides, gain, tally}). */
export function createKeyNumbers() {
  const element = h(
    "section",
    { class: "card key-numbers live-values", id: "key-numbers", "aria-label": "Key numbers" },
    tile("key-pf", "PF peak, last stride · Nm/kg", value("key-pf-est", "estimate"), value("key-pf-delivered", "delivered"), value("key-pf-gt", "ground truth")),
    tile("key-df", "DF peak, last stride · Nm/kg", value("key-df-est", "estimate"), value("key-df-delivered", "delivered"), value("key-df-gt", "ground truth")),
    tile("key-gain", "Gain (% of body mass)", value("key-gain-target", "target"), value("key-gain-applied", "applied")),
    tile("key-walk", "Walking", value("key-cadence", "steps/min"), value("key-walking-time", "walking time")),
  );
  const set = (id, text) => {
    const el = element.querySelector(`#${id}`);
    if (el.textContent !== text) el.textContent = text;
  };
  function update({ strides, gain, tally }) {
    const last = strides[strides.length - 1];
    for (const [key, peak] of [["pf", "pf_peak"], ["df", "df_peak"]]) {
      set(`key-${key}-est`, fmt(last?.estimate?.[peak], 2));
      set(`key-${key}-gt`, fmt(last?.gt?.[peak], 2));
      element.querySelector(`#key-${key}-delivered`).parentElement.hidden = !last?.delivered;
      set(`key-${key}-delivered`, fmt(last?.delivered?.[peak], 2));
    }
    set("key-gain-target", gain ? `${fmt(toPercent(gain.target), 0)} %` : "—");
    set("key-gain-applied", gain ? `${fmt(toPercent(gain.applied), 0)} %` : "—");
    set("key-cadence", fmt(cadenceStepsPerMin(strides), 0));
    set("key-walking-time", tally.strides ? formatDuration(tally.walkingS) : "—");
  }
  return { element, update };
}
