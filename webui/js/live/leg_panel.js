// The live view's optional 3D leg panel: shown at once with a GPU, opt-in where WebGL runs in
// software. The viser page reads window.exostrideLegView (webui/js/leg_view_throttle.js, injected
// by the server): a frame-rate cap, and a pause while the view is scrolled away or the page is hidden.
import { get } from "../api.js";
import { h } from "../dom.js";
import { webglIsSoftware } from "../webgl_probe.js";

/** Frame-rate caps of the 3D view: it shares this page's main thread (same origin), and software
 * WebGL would otherwise take the frames the strip charts need. */
const LEG_VIEW_MAX_FPS = { gpu: 20, software: 8 };

/** The panel, start() (asks the server whether the view runs) and destroy(). */
export function createLegPanel() {
  const leg = h("div", { class: "leg3d", id: "leg3d" }, h("div", { class: "unavailable" }, "Loading 3D view…"));
  const toggle = h("button", { type: "button", class: "btn", id: "leg-toggle", hidden: true, "aria-pressed": "false" }, "Show 3D view");
  const element = h(
    "section",
    { class: "card leg-panel", id: "leg-panel", "aria-labelledby": "leg-title" },
    h("div", { class: "row" }, h("h2", { id: "leg-title", class: "grow", style: "margin:0" }, "3D leg (optional)"), toggle),
    leg,
  );
  const softwareGl = webglIsSoftware();
  const control = { maxFps: softwareGl ? LEG_VIEW_MAX_FPS.software : LEG_VIEW_MAX_FPS.gpu, paused: false, onScreen: true };
  window.exostrideLegView = control;
  const updatePause = () => { control.paused = document.hidden || !control.onScreen; };
  const observer = new IntersectionObserver((entries) => {
    control.onScreen = entries.some((e) => e.isIntersecting);
    updatePause();
  });
  observer.observe(leg);
  document.addEventListener("visibilitychange", updatePause);

  const show = (on) => {
    toggle.textContent = on ? "Hide 3D view" : "Show 3D view";
    toggle.setAttribute("aria-pressed", String(on));
    leg.classList.toggle("is-open", on); // closed, the panel collapses to its one line
    leg.replaceChildren(
      on
        ? h("iframe", { src: "/viser/", title: "3D leg view (view only)", id: "leg-iframe" })
        : h("div", { class: "unavailable", id: "leg-paused" }, softwareGl
          ? "3D view off: this browser draws 3D without a GPU, which would stall the live view. Press Show 3D view to open it anyway."
          : "3D view off."),
    );
  };
  toggle.addEventListener("click", () => show(!leg.querySelector("iframe")));
  const unavailable = (why) => leg.replaceChildren(h("div", { class: "unavailable", id: "leg-unavailable" }, `3D view unavailable: ${why}`));

  async function start() {
    try {
      const status = await get("/api/leg-view");
      if (status.available) {
        toggle.hidden = false;
        show(!softwareGl);
      } else unavailable(status.error || "not running");
    } catch (err) {
      unavailable(err.message);
    }
  }

  function destroy() {
    observer.disconnect();
    document.removeEventListener("visibilitychange", updatePause);
  }
  return { element, start, destroy };
}
