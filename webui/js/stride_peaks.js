// Per-stride DF/PF peaks of the live stream and their errors, for the raw estimate and for the
// delivered one (the estimate after the loop's 7 Hz assist filter: the torque's shape as commanded).
// Stride dicts are those of the telemetry frame: {start_s, duration_s, gt, estimate, delivered}.

export const PEAK_KEYS = ["df_peak", "df_timing", "pf_peak", "pf_timing"];
// Which estimate a row is about: the stride dict key and its label.
export const PEAK_SOURCES = [
  ["estimate", "Raw estimate"],
  ["delivered", "Delivered (filtered)"],
];

/** Absolute errors of one stride's `source` peaks against the ground truth, or null when either is missing. */
export function strideErrors(stride, source = "estimate") {
  if (!stride || !stride.gt || !stride[source]) return null;
  return Object.fromEntries(PEAK_KEYS.map((k) => [k, Math.abs(stride[source][k] - stride.gt[k])]));
}

/** Mean and SD (sample, n-1) of each error of `source` over the given strides. */
export function rollingErrors(strides, source = "estimate") {
  const rows = strides.map((s) => strideErrors(s, source)).filter(Boolean);
  const out = { n: rows.length };
  for (const k of PEAK_KEYS) {
    const values = rows.map((r) => r[k]).filter(Number.isFinite);
    const mean = values.reduce((a, b) => a + b, 0) / (values.length || 1);
    const variance = values.length > 1 ? values.reduce((a, b) => a + (b - mean) ** 2, 0) / (values.length - 1) : 0;
    out[k] = values.length ? { mean, sd: Math.sqrt(variance) } : null;
  }
  return out;
}

/**
 * The rows of the stride-peak table, raw and delivered side by side: for the last stride its peaks
 * and |errors|, then the rolling |error| over `strides`. Each row is {id, label, cells}, where
 * cells maps a PEAK_KEYS key to a number, {mean, sd}, or null (unknown).
 */
export function peakTableRows(strides) {
  const last = strides[strides.length - 1];
  const pick = (obj) => Object.fromEntries(PEAK_KEYS.map((k) => [k, obj && Number.isFinite(obj[k]) ? obj[k] : null]));
  const rows = [];
  for (const [source, label] of PEAK_SOURCES) rows.push({ id: source, label, cells: pick(last?.[source]) });
  rows.push({ id: "gt", label: "Ground truth", cells: pick(last?.gt) });
  for (const [source, label] of PEAK_SOURCES) {
    rows.push({ id: `error-${source}`, label: `|error| ${label.toLowerCase()}`, cells: pick(strideErrors(last, source)) });
  }
  for (const [source, label] of PEAK_SOURCES) {
    const rolling = rollingErrors(strides, source);
    rows.push({
      id: `rolling-${source}`,
      label: `|error| ${label.toLowerCase()}, mean ± SD (${rolling.n})`,
      cells: Object.fromEntries(PEAK_KEYS.map((k) => [k, rolling[k]])),
      n: rolling.n,
    });
  }
  return rows;
}
