// Strip charts of the live stream: ring buffers filled by telemetry frames, drawn with uPlot
// once per animation frame (never per message), with the stance phase as a labelled band.
/* global uPlot */

/** Fixed-capacity columns of samples; the oldest are overwritten. */
export class SampleRing {
  constructor(columns, capacity) {
    this.capacity = capacity;
    this.columns = Object.fromEntries(columns.map((c) => [c, new Float64Array(capacity)]));
    this.start = 0;
    this.length = 0;
  }

  /** Appends one batch: `batch[column]` is an array (null = unknown) of equal lengths. */
  push(batch, n) {
    for (let i = 0; i < n; i += 1) {
      const slot = (this.start + this.length) % this.capacity;
      for (const [name, column] of Object.entries(this.columns)) {
        const values = batch[name];
        const v = values ? values[i] : null;
        column[slot] = v === null || v === undefined ? NaN : v;
      }
      if (this.length < this.capacity) this.length += 1;
      else this.start = (this.start + 1) % this.capacity;
    }
  }

  clear() {
    this.start = 0;
    this.length = 0;
  }

  /** One column in time order, NaN turned into null (a gap for uPlot). */
  series(name) {
    const column = this.columns[name];
    const out = new Array(this.length);
    for (let i = 0; i < this.length; i += 1) {
      const v = column[(this.start + i) % this.capacity];
      out[i] = Number.isNaN(v) ? null : v;
    }
    return out;
  }

  last(name) {
    return this.length ? this.columns[name][(this.start + this.length - 1) % this.capacity] : NaN;
  }
}

/** [start_s, end_s] spans where the phase series is in stance (≥ 0.5). */
export function stanceSpans(time, phase) {
  const spans = [];
  let open = null;
  for (let i = 0; i < time.length; i += 1) {
    const inStance = phase[i] !== null && phase[i] >= 0.5;
    if (inStance && open === null) open = time[i];
    if (!inStance && open !== null) {
      spans.push([open, time[i]]);
      open = null;
    }
  }
  if (open !== null && time.length) spans.push([open, time[time.length - 1]]);
  return spans;
}

/** A uPlot plugin that shades stance and writes "STANCE" in the band (colour is not the only cue). */
function stanceBandPlugin(getSpans) {
  return {
    hooks: {
      drawAxes: [
        (u) => {
          const { ctx } = u;
          const { left, top, width, height } = u.bbox;
          ctx.save();
          ctx.beginPath();
          ctx.rect(left, top, width, height);
          ctx.clip();
          ctx.font = `700 ${Math.round(16 * devicePixelRatio)}px system-ui, sans-serif`;
          ctx.textBaseline = "top";
          for (const [a, b] of getSpans()) {
            const x0 = u.valToPos(a, "x", true);
            const x1 = u.valToPos(b, "x", true);
            ctx.fillStyle = "rgba(70, 84, 100, 0.16)";
            ctx.fillRect(x0, top, x1 - x0, height);
            ctx.fillStyle = "rgba(70, 84, 100, 0.55)";
            ctx.fillRect(x0, top, x1 - x0, 3 * devicePixelRatio);
            if (x1 - x0 > 54 * devicePixelRatio) {
              ctx.fillStyle = "#3d4650";
              ctx.fillText("STANCE", x0 + 4 * devicePixelRatio, top + 5 * devicePixelRatio);
            }
          }
          ctx.restore();
        },
      ],
    },
  };
}

/** A range function that never shrinks below [lo, hi], so the axes do not jump. */
const atLeast = (lo, hi) => (u, min, max) => [Math.min(min ?? lo, lo), Math.max(max ?? hi, hi)];

/**
 * One strip chart. `series` is a list of {column, label, stroke, dash}; the x column is time_s.
 * `getSpans` gives the stance spans to shade.
 */
export class StripChart {
  constructor(mount, { title, yLabel, series, range, getSpans, height }) {
    this.series = series;
    this.mount = mount;
    const width = Math.max(300, mount.clientWidth - 4);
    this.plot = new uPlot(
      {
        title,
        width,
        height,
        pxAlign: false,
        cursor: { show: false },
        legend: { show: false },
        scales: { x: { time: false }, y: { range: atLeast(range[0], range[1]) } },
        axes: [
          { label: "session time (s)", stroke: "#111418", grid: { stroke: "#d5dbe1" }, size: 44, font: "16px system-ui", labelFont: "700 16px system-ui" },
          { label: yLabel, stroke: "#111418", grid: { stroke: "#d5dbe1" }, size: 60, font: "16px system-ui", labelFont: "700 16px system-ui" },
        ],
        series: [
          {},
          ...series.map((s) => ({ label: s.label, stroke: s.stroke, width: s.width || 2.5, dash: s.dash, spanGaps: false, points: { show: false } })),
        ],
        plugins: [stanceBandPlugin(getSpans)],
      },
      [[], ...series.map(() => [])],
      mount,
    );
    this.resizeObserver = new ResizeObserver(() => {
      const w = Math.max(300, mount.clientWidth - 4);
      if (Math.abs(w - this.plot.width) > 2) this.plot.setSize({ width: w, height: this.plot.height });
    });
    this.resizeObserver.observe(mount);
  }

  /** Redraws from the ring, showing the last `windowS` seconds; in a session's first `windowS`
   * seconds the window is [0, windowS], so the axis never shows a session time before the start. */
  render(ring, windowS) {
    const time = ring.series("time_s");
    const data = [time, ...this.series.map((s) => ring.series(s.column))];
    this.plot.batch(() => {
      this.plot.setData(data, false);
      const tEnd = time.length ? Math.max(time[time.length - 1], windowS) : windowS;
      this.plot.setScale("x", { min: tEnd - windowS, max: tEnd });
    });
  }

  destroy() {
    this.resizeObserver.disconnect();
    this.plot.destroy();
  }
}
