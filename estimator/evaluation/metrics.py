"""Accuracy measures of the estimator: torque errors, phase accuracy, fold summaries.

Every per-sample measure takes an optional ``valid`` mask (bool, one per sample): where it is False
the ground truth is not valid (``gt_valid`` = 0) and the sample is left out. Without it every
sample counts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

TORQUE_METRICS: tuple[str, ...] = ("mae", "rmse", "r2", "rmse_stance", "rmse_swing")
PHASE_METRICS: tuple[str, ...] = ("stance_accuracy",)


def valid_samples(valid: np.ndarray | None, n: int) -> np.ndarray:
    """The boolean mask of ``n`` samples; all True when ``valid`` is None."""
    if valid is None:
        return np.ones(n, dtype=bool)
    m = np.asarray(valid).ravel()
    if m.size != n:
        raise ValueError(f"valid mask has {m.size} samples, truth has {n}")
    if m.dtype != bool:
        if not np.isin(m, (0, 1)).all():
            raise ValueError("valid mask must hold booleans or 0/1")
        m = m.astype(bool)
    return m


def _pair(truth: np.ndarray, estimate: np.ndarray, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(truth, dtype=np.float64).ravel()
    e = np.asarray(estimate, dtype=np.float64).ravel()
    if t.shape != e.shape:
        raise ValueError(f"truth and estimate differ in length: {t.size} vs {e.size}")
    if t.size == 0:
        raise ValueError("metrics need at least one sample")
    if valid is not None:
        m = valid_samples(valid, t.size)
        if not m.any():
            raise ValueError(f"metrics need at least one valid sample; all {t.size} are marked invalid (gt_valid = 0)")
        t, e = t[m], e[m]
    return t, e


def mae(truth: np.ndarray, estimate: np.ndarray, valid: np.ndarray | None = None) -> float:
    t, e = _pair(truth, estimate, valid)
    return float(np.mean(np.abs(e - t)))


def rmse(truth: np.ndarray, estimate: np.ndarray, valid: np.ndarray | None = None) -> float:
    t, e = _pair(truth, estimate, valid)
    return float(np.sqrt(np.mean((e - t) ** 2)))


def r2(truth: np.ndarray, estimate: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Coefficient of determination 1 - SS_res / SS_tot (NaN when the truth is constant)."""
    t, e = _pair(truth, estimate, valid)
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    if ss_tot == 0.0:
        return float("nan")
    return 1.0 - float(np.sum((e - t) ** 2)) / ss_tot


def _rmse_where(truth: np.ndarray, estimate: np.ndarray, mask: np.ndarray) -> float:
    t, e = _pair(truth, estimate)
    m = np.asarray(mask, dtype=bool).ravel()
    if m.shape != t.shape:
        raise ValueError(f"stance mask has {m.size} samples, truth has {t.size}")
    return rmse(t[m], e[m]) if m.any() else float("nan")


def stance_accuracy(stance_truth: np.ndarray, p_stance: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Fraction of samples whose thresholded stance probability (> 0.5) matches the truth."""
    t, p = _pair(stance_truth, p_stance, valid)
    return float(np.mean((p > 0.5) == (t > 0.5)))


def torque_metrics(
    truth_nm_per_kg: np.ndarray,
    estimate_nm_per_kg: np.ndarray,
    stance: np.ndarray,
    p_stance: np.ndarray | None = None,
    valid: np.ndarray | None = None,
) -> dict[str, float]:
    """All per-sample metrics of one evaluation over the valid samples; stance splits the RMSE into
    stance and swing."""
    truth, estimate = _pair(truth_nm_per_kg, estimate_nm_per_kg)
    series = {"stance": np.asarray(stance, dtype=np.float64).ravel()}
    if p_stance is not None:
        series["p_stance"] = np.asarray(p_stance, dtype=np.float64).ravel()
    for name, values in series.items():
        if values.size != truth.size:
            raise ValueError(f"{name} has {values.size} samples, truth has {truth.size}")
    if valid is not None:
        m = valid_samples(valid, truth.size)
        if not m.any():
            raise ValueError(
                f"metrics need at least one valid sample; all {truth.size} are marked invalid (gt_valid = 0)"
            )
        truth, estimate = truth[m], estimate[m]
        series = {name: values[m] for name, values in series.items()}
    in_stance = series["stance"] > 0.5
    out = {
        "mae": mae(truth, estimate),
        "rmse": rmse(truth, estimate),
        "r2": r2(truth, estimate),
        "rmse_stance": _rmse_where(truth, estimate, in_stance),
        "rmse_swing": _rmse_where(truth, estimate, ~in_stance),
    }
    if "p_stance" in series:
        out["stance_accuracy"] = stance_accuracy(series["stance"], series["p_stance"])
    return out


def summarize_folds(folds: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Mean ± SD (sample SD, ddof=1; 0 for one fold) of every metric present in all folds."""
    if not folds:
        raise ValueError("no folds to summarize")
    keys = [k for k in folds[0] if all(k in f for f in folds)]
    summary: dict[str, dict[str, float]] = {}
    for key in keys:
        values = np.array([float(f[key]) for f in folds])
        sd = float(np.std(values, ddof=1)) if values.size > 1 else 0.0
        summary[key] = {"mean": float(np.mean(values)), "sd": sd, "n": int(values.size)}
    return summary


def format_mean_sd(entry: Mapping[str, float], digits: int = 2) -> str:
    """``0.74 ± 0.13`` style text of a summary entry."""
    return f"{entry['mean']:.{digits}f} ± {entry['sd']:.{digits}f}"


# --- push-off peaks on the stance phases that the ground truth covers -----------------------------

# A stance phase is scored when at least this many of its samples are valid in one run and the
# true plantarflexion peak lies inside that run (not on its first or last PEAK_MARGIN samples).
MIN_STANCE_RUN_SAMPLES: int = 30
PEAK_MARGIN_SAMPLES: int = 3
# Stride length used for % GC where a trial has no two heel strikes (about 1.1 s at 100 Hz).
DEFAULT_STRIDE_SAMPLES: int = 110


def stance_peak_errors(
    truth: np.ndarray,
    estimates: Mapping[str, np.ndarray],
    stance: np.ndarray,
    valid: np.ndarray,
) -> dict[str, list[dict[str, float]]]:
    """Per covered stance phase, PF (and, from a heel strike, DF) peak errors of each estimate.

    Overground, the moment is known only while the foot stands on a plate, so whole valid strides are
    rare; each maximal run of valid stance samples whose true PF peak lies inside it is one push-off.
    Magnitudes are estimate − truth (Nm/kg) at each signal's own peak in the run; timings are the
    peak-time difference in % of the trial's median stride (heel strike to heel strike). DF: the minimum
    over the first 20 % of the stride, where the run starts at a heel strike. ``estimates`` maps a name
    (e.g. raw, delivered) to a signal of the truth's length. Returns one list of rows per name.
    """
    y = np.asarray(truth, dtype=np.float64)
    in_stance = np.asarray(stance) > 0.5
    ok = np.asarray(valid, dtype=bool) & in_stance
    strikes = np.flatnonzero(in_stance[1:] & ~in_stance[:-1]) + 1
    stride = float(np.median(np.diff(strikes))) if strikes.size >= 2 else float(DEFAULT_STRIDE_SAMPLES)
    edges = np.diff(np.concatenate(([0], ok.astype(np.int8), [0])))
    runs = zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True)
    out: dict[str, list[dict[str, float]]] = {name: [] for name in estimates}
    for start, stop in runs:
        if stop - start < MIN_STANCE_RUN_SAMPLES:
            continue
        i_true = start + int(np.argmax(y[start:stop]))
        if not start + PEAK_MARGIN_SAMPLES <= i_true < stop - PEAK_MARGIN_SAMPLES:
            continue
        from_strike = bool(start in set(strikes.tolist()))
        df_stop = min(stop, start + int(np.ceil(0.2 * stride)))
        for name, signal in estimates.items():
            e = np.asarray(signal, dtype=np.float64)
            i_est = start + int(np.argmax(e[start:stop]))
            row = {
                "pf_magnitude_error": float(e[i_est] - y[i_true]),
                "pf_timing_error": float(100.0 * (i_est - i_true) / stride),
                "pf_truth": float(y[i_true]),
            }
            if from_strike:
                j_true = start + int(np.argmin(y[start:df_stop]))
                j_est = start + int(np.argmin(e[start:df_stop]))
                row["df_magnitude_error"] = float(e[j_est] - y[j_true])
                row["df_timing_error"] = float(100.0 * (j_est - j_true) / stride)
            out[name].append(row)
    return out


def summarize_peak_rows(rows: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float | int | None]]:
    """Mean |error|, median |error|, bias (mean signed error) and count of each peak error over ``rows``.

    The median says what a typical stance gets where a few stances are far off (a double-humped true
    moment whose larger hump is the mid-stance one puts the PF peak 20 % GC away from push-off)."""
    out: dict[str, dict[str, float | int | None]] = {}
    for key in ("pf_magnitude_error", "pf_timing_error", "df_magnitude_error", "df_timing_error"):
        v = np.array([r[key] for r in rows if key in r], dtype=np.float64)
        out[key] = {
            "mean_abs": float(np.abs(v).mean()) if v.size else None,
            "median_abs": float(np.median(np.abs(v))) if v.size else None,
            "bias": float(v.mean()) if v.size else None,
            "n": int(v.size),
        }
    return out
