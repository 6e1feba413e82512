// Runs inside the 3D leg view's page (viser), injected first into its <head> by server/leg_view.py.
// The view is same-origin, so it shares the dashboard's main thread: an uncapped WebGL render loop
// (software WebGL above all) would take the frames the live strip charts need. This wraps
// requestAnimationFrame so that the view draws at most `maxFps` frames a second, and not at all
// while `paused`; both are read from the embedding page's window.exostrideLegView on every frame.
// Opened on its own (no embedding page), the view runs uncapped.
(() => {
  const nativeRequest = window.requestAnimationFrame.bind(window);
  const nativeCancel = window.cancelAnimationFrame.bind(window);
  const PAUSED_RECHECK_MS = 250;
  const pending = new Map(); // our id → {native: id, timer: id}
  let nextId = 1;
  let lastFrameAt = -Infinity;
  const stats = { frames: 0, skipped: 0 };
  window.exostrideLegFrames = stats;

  const control = () => {
    try {
      return window.parent !== window ? window.parent.exostrideLegView || null : null;
    } catch {
      return null; // not same-origin: nothing to obey
    }
  };

  window.requestAnimationFrame = (callback) => {
    const id = nextId++;
    const attempt = (now) => {
      if (!pending.has(id)) return;
      const limits = control();
      if (limits && limits.paused) {
        stats.skipped += 1;
        const recheck = () => {
          if (pending.has(id)) pending.set(id, { native: nativeRequest(attempt) });
        };
        pending.set(id, { timer: setTimeout(recheck, PAUSED_RECHECK_MS) });
        return;
      }
      const minIntervalMs = limits && limits.maxFps > 0 ? 1000 / limits.maxFps : 0;
      // Callbacks of one frame share its timestamp: they all run in the frame that is let through.
      if (now !== lastFrameAt && now - lastFrameAt < minIntervalMs - 1) {
        stats.skipped += 1;
        pending.set(id, { native: nativeRequest(attempt) });
        return;
      }
      if (now !== lastFrameAt) stats.frames += 1;
      lastFrameAt = now;
      pending.delete(id);
      callback(now);
    };
    pending.set(id, { native: nativeRequest(attempt) });
    return id;
  };

  // Embedded in the live view, viser's own toasts (tiny, over the scene) say nothing a clinician
  // needs: the dashboard reports the view's state itself.
  if (window.parent !== window) {
    const quiet = document.createElement("style");
    quiet.textContent = ".mantine-Notifications-root { display: none !important; }";
    document.head.append(quiet);
  }

  window.cancelAnimationFrame = (id) => {
    const entry = pending.get(id);
    pending.delete(id);
    if (entry && entry.native !== undefined) nativeCancel(entry.native);
    if (entry && entry.timer !== undefined) clearTimeout(entry.timer);
  };
})();
