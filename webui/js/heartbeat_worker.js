// A dedicated worker's clock for the live socket's heartbeat. Timers of the page itself are
// clamped and throttled by the browser (a hidden or occluded tab, a busy frame); a worker's timer
// is not, so each tick reaches the page as a message as soon as its main thread is free.
// Messages in: {periodMs} starts (or restarts) the clock, {periodMs: 0} stops it. Out: "tick".

let timer = null;

self.onmessage = (event) => {
  clearInterval(timer);
  timer = null;
  const periodMs = Number(event.data?.periodMs);
  if (Number.isFinite(periodMs) && periodMs > 0) timer = setInterval(() => self.postMessage("tick"), periodMs);
};
