// The live view's drawing rhythm: `everyFrame` on each animation frame (the charts, when new data
// came), `slow` at most every SLOW_RENDER_MS (texts, badge and readouts).
const SLOW_RENDER_MS = 200;

/** Start the loop; returns stop(). */
export function startFrameLoop({ everyFrame, slow }) {
  let frameId = 0;
  let lastSlowRender = 0;
  const frame = (now) => {
    frameId = requestAnimationFrame(frame);
    everyFrame();
    if (now - lastSlowRender > SLOW_RENDER_MS) {
      lastSlowRender = now;
      slow();
    }
  };
  frameId = requestAnimationFrame(frame);
  return () => cancelAnimationFrame(frameId);
}
