// One session clock for the live view: seconds since the session started, used alike by the
// header's timer, the charts' time axis and the stride list, plus the age of the last data.
//
// The stream carries two time bases: samples are stamped with the source's time (`time_s`) and
// strides with the loop's clock (`start_s`). Both advance in real time, so each maps onto the
// session clock by an offset: the sample origin is fixed by the first batch this page receives
// (that batch's time minus the wall time elapsed since the session's `started_at`), and the loop
// offset by each batch that closes a stride (the stride ends in that batch, at most one batch
// before its last sample; the largest such offset is the closest).

/** "12:05" (m:ss) or "1:02:05" (h:mm:ss) for a duration in seconds; "—" when unknown. */
export function formatDuration(seconds) {
  if (!Number.isFinite(seconds)) return "—";
  const total = Math.max(0, Math.floor(seconds));
  const h = Math.floor(total / 3600);
  const m = Math.floor((total % 3600) / 60);
  const s = String(total % 60).padStart(2, "0");
  return h ? `${h}:${String(m).padStart(2, "0")}:${s}` : `${m}:${s}`;
}

/** Data older than these many seconds is shown amber, then red. */
export const DATA_AGE_WARN_S = 1;
export const DATA_AGE_BAD_S = 3;

/** The data-age line: {text, level} with level "ok" | "warn" | "bad". */
export function dataAge(ageS) {
  if (!Number.isFinite(ageS)) return { text: "no data yet", level: "bad" };
  const text = ageS < 10 ? `updated ${ageS.toFixed(1)} s ago` : `updated ${formatDuration(ageS)} ago`;
  return { text, level: ageS > DATA_AGE_BAD_S ? "bad" : ageS > DATA_AGE_WARN_S ? "warn" : "ok" };
}

export class SessionClock {
  /** `startedAt`: the session's ISO start time (null before it starts); `now` in ms, injectable for tests. */
  constructor(startedAt, now = () => Date.now()) {
    const t = startedAt ? Date.parse(startedAt) : NaN;
    this.startedAtMs = Number.isFinite(t) ? t : NaN;
    this.now = now;
    this.sampleOrigin = NaN; // sample time at session time 0
    this.loopOffset = NaN; // loop clock − sample time
  }

  /** Feed one telemetry batch (its `time_s` array and new strides) before mapping its times. */
  observe(timeS, strides) {
    const n = timeS.length;
    const last = n ? timeS[n - 1] : null;
    if (last === null || !Number.isFinite(last)) return;
    if (!Number.isFinite(this.sampleOrigin)) {
      const elapsedS = Number.isFinite(this.startedAtMs) ? Math.max(0, (this.now() - this.startedAtMs) / 1000) : 0;
      this.sampleOrigin = last - elapsedS;
    }
    for (const s of strides || []) {
      const offset = s.start_s + s.duration_s - last;
      if (Number.isFinite(offset) && !(offset <= this.loopOffset)) this.loopOffset = offset;
    }
  }

  /** Session time of a sample time (null stays null: a gap). */
  ofSample(sampleTimeS) {
    return sampleTimeS === null || !Number.isFinite(this.sampleOrigin) ? sampleTimeS : sampleTimeS - this.sampleOrigin;
  }

  /** Session time of a loop-clock time (a stride's start). */
  ofLoop(loopTimeS) {
    return Number.isFinite(this.loopOffset) ? this.ofSample(loopTimeS - this.loopOffset) : NaN;
  }

  /** Seconds since the session started, by the wall clock (a timer that runs without data). */
  elapsedS(endedAt = null) {
    const end = endedAt ? Date.parse(endedAt) : this.now();
    return Number.isFinite(this.startedAtMs) ? Math.max(0, (end - this.startedAtMs) / 1000) : NaN;
  }
}
