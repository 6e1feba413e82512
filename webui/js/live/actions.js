// The live view's commands, one at a time: the state is `busy` while one is under way (its
// controls disabled), and a refusal or failure is shown in the banner under the header.
import { h } from "../dom.js";

/** The banner and act(label, fn): `onBusy` when a command starts, `onSettled` when it is done. */
export function createActions(state, { onBusy, onSettled }) {
  const banner = h("div", { class: "banner-error", id: "live-error", role: "alert", hidden: true });

  function showBanner(message) {
    banner.textContent = message;
    banner.hidden = !message;
  }

  /** Run `fn` (which resolves to the loop's ack, or nothing) as the command `label`. */
  async function act(label, fn) {
    state.busy = true;
    onBusy();
    try {
      showBanner("");
      const ack = await fn();
      if (ack && ack.ok === false) showBanner(`${label} refused: ${ack.message}`);
    } catch (err) {
      showBanner(`${label} failed: ${err.message}`);
    } finally {
      state.busy = false;
      onSettled();
    }
  }
  return { banner, showBanner, act };
}
