// The E-STOP's keyboard shortcut: Ctrl+Shift+E pressed twice within WINDOW_MS, on any page and
// inside the confirmation dialog. One press only says how to finish; a held key (auto-repeat)
// never counts, so leaning on a keyboard or one stray chord does not fire it.

export const SHORTCUT_TEXT = "Ctrl+Shift+E twice";
const WINDOW_MS = 1000;

const isChord = (e) => e.code === "KeyE" && e.ctrlKey && e.shiftKey && !e.altKey && !e.metaKey;

/** Calls `fire()` on the second chord within WINDOW_MS, `armed()` on the first. */
export function installEstopShortcut({ fire, armed }) {
  let firstAt = -Infinity;
  let quietUntil = -Infinity;
  window.addEventListener(
    "keydown",
    (event) => {
      if (!isChord(event)) return;
      event.preventDefault(); // the browser's own Ctrl+Shift+E (if any) never runs instead
      if (event.repeat) return;
      const now = performance.now();
      if (now < quietUntil) return; // the chord's own third press right after firing starts nothing new
      if (now - firstAt <= WINDOW_MS) {
        firstAt = -Infinity;
        quietUntil = now + WINDOW_MS;
        fire();
      } else {
        firstAt = now;
        armed();
      }
    },
    { capture: true },
  );
}
