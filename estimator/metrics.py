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
