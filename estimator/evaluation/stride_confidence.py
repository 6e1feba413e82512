"""Does a confidence know when the estimate is wrong? Per-sample and per-stride separation measures
(AUROC of 1 - confidence for large errors and bad strides), shared by ``evaluate`` and the
confidence study.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimator.runtime.confidence import BAD_STRIDE_RMSE_NM_PER_KG, LOW_CONFIDENCE

# The fixed large-error threshold of the separation measure, beside the 75th percentile.
LARGE_ERROR_NM_PER_KG: float = 0.2
LARGE_ERROR_PERCENTILE: float = 75.0
MIN_STRIDE_SAMPLES: int = 20


def auroc(scores: np.ndarray, positive: np.ndarray) -> float | None:
    """Area under the ROC curve of ``scores`` for the ``positive`` samples (ties count half); None if one class is empty."""
    s = np.asarray(scores, dtype=np.float64)
    pos = np.asarray(positive, dtype=bool)
    if s.shape != pos.shape:
        raise ValueError(f"scores and labels differ in shape: {s.shape} vs {pos.shape}")
    if pos.all() or not pos.any():
        return None
    from scipy.stats import mannwhitneyu

    u = mannwhitneyu(s[pos], s[~pos], alternative="two-sided").statistic
    return float(u) / (pos.sum() * (~pos).sum())


def stride_units(stance: np.ndarray, scored: np.ndarray, start_at: int = 0) -> list[np.ndarray]:
    """Sample indices of each stride (heel strike to heel strike of ``stance``, the partial ones at the
    ends included) restricted to ``scored`` samples; strides starting before ``start_at`` or with fewer
    than :data:`MIN_STRIDE_SAMPLES` scored samples are left out."""
    strikes = np.flatnonzero((np.asarray(stance)[1:] > 0.5) & ~(np.asarray(stance)[:-1] > 0.5)) + 1
    bounds = [0, *strikes.tolist(), len(stance)]
    units = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        idx = np.arange(a, b)[np.asarray(scored, dtype=bool)[a:b]]
        if a >= start_at and len(idx) >= MIN_STRIDE_SAMPLES:
            units.append(idx)
    return units


@dataclass
class StrideSummary:
    """Per-trial pieces of the separation measures: scored samples and whole strides."""

    confidence: np.ndarray  # per scored sample
    abs_error_nm_per_kg: np.ndarray  # per scored sample
    normalized_error: np.ndarray  # |error| / the truth's range within its stride, NaN outside a stride
    stride_confidence: np.ndarray  # mean confidence of each stride
    stride_rmse_nm_per_kg: np.ndarray


def summarize_trial(
    confidence: np.ndarray,
    estimate_nm_per_kg: np.ndarray,
    truth_nm_per_kg: np.ndarray,
    stance: np.ndarray,
    scored: np.ndarray,
    start_at: int = 0,
) -> StrideSummary:
    """One trial's :class:`StrideSummary` (strides by the ground truth's ``stance``, see :func:`stride_units`)."""
    err = np.abs(np.asarray(estimate_nm_per_kg) - np.asarray(truth_nm_per_kg))
    truth = np.asarray(truth_nm_per_kg)
    c = np.asarray(confidence, dtype=np.float64)
    ok = np.asarray(scored, dtype=bool)
    norm = np.full(len(err), np.nan)
    stride_conf, stride_rmse = [], []
    for idx in stride_units(stance, ok, start_at):
        norm[idx] = err[idx] / max(float(np.ptp(truth[idx])), 1e-6)
        stride_conf.append(float(np.mean(c[idx])))
        stride_rmse.append(float(np.sqrt(np.mean(err[idx] ** 2))))
    return StrideSummary(c[ok], err[ok], norm[ok], np.asarray(stride_conf), np.asarray(stride_rmse))


def stride_separation(parts: Sequence[StrideSummary]) -> dict[str, Any]:
    """:func:`confidence_separation` of pooled trials plus the stride-level measures.

    ``auroc_norm_p75``: AUROC of (1 − confidence) for |error| / stride range above its 75th percentile
    (large errors that are not merely large moments); ``stride_auroc``: AUROC of (1 − mean stride
    confidence) for stride RMSE above :data:`BAD_STRIDE_RMSE_NM_PER_KG`; ``stride_spearman``: Spearman ρ
    of (1 − mean stride confidence) and stride RMSE; ``flagged_bad`` / ``flagged_good``: the fraction of
    bad / usable strides with a mean confidence below :data:`LOW_CONFIDENCE`.
    """

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts]) if parts else np.empty(0)

    conf, norm = cat("confidence"), cat("normalized_error")
    out = confidence_separation(conf, cat("abs_error_nm_per_kg"))
    known = np.isfinite(conf) & np.isfinite(norm)
    out["auroc_norm_p75"] = (
        auroc(1.0 - conf[known], norm[known] > np.percentile(norm[known], LARGE_ERROR_PERCENTILE))
        if known.any()
        else None
    )
    out.update(stride_measures(cat("stride_confidence"), cat("stride_rmse_nm_per_kg")))
    return out


def stride_measures(stride_confidence: np.ndarray, stride_rmse_nm_per_kg: np.ndarray) -> dict[str, Any]:
    """The stride-level measures of :func:`stride_separation` from each stride's mean confidence and RMSE,
    with those per-stride values themselves (``strides``), so that strides of several reports pool."""
    from scipy.stats import spearmanr

    sc, sr = np.asarray(stride_confidence, np.float64), np.asarray(stride_rmse_nm_per_kg, np.float64)
    if sc.shape != sr.shape:
        raise ValueError(f"stride confidences and RMSEs differ in shape: {sc.shape} vs {sr.shape}")
    keep = np.isfinite(sc) & np.isfinite(sr)
    sc, sr = sc[keep], sr[keep]
    bad = sr > BAD_STRIDE_RMSE_NM_PER_KG
    return {
        "n_strides": int(sc.size),
        "bad_strides": int(bad.sum()),
        "bad_stride_rmse_nm_per_kg": BAD_STRIDE_RMSE_NM_PER_KG,
        "stride_auroc": auroc(1.0 - sc, bad) if sc.size else None,
        "stride_spearman": float(spearmanr(1.0 - sc, sr).statistic) if sc.size > 2 and np.ptp(sc) > 0 else None,
        "flagged_bad": float(np.mean(sc[bad] < LOW_CONFIDENCE)) if bad.any() else None,
        "flagged_good": float(np.mean(sc[~bad] < LOW_CONFIDENCE)) if (~bad).any() else None,
        "strides": {"confidence": sc.tolist(), "rmse_nm_per_kg": sr.tolist()},
    }


def confidence_separation(confidence: np.ndarray, abs_error_nm_per_kg: np.ndarray) -> dict[str, Any]:
    """How well low confidence marks large errors, on samples with a known confidence.

    Large error: |error| above the 75th percentile of these samples (``auroc_p75``), or above
    :data:`LARGE_ERROR_NM_PER_KG` (``auroc_0p2``). AUROC of (1 − confidence): 0.5 is chance, 1 perfect.
    The per-sample error grows with the moment, so these reward a confidence that is low in swing;
    :func:`stride_separation` adds the measures that do not.
    """
    c = np.asarray(confidence, dtype=np.float64)
    e = np.asarray(abs_error_nm_per_kg, dtype=np.float64)
    if c.shape != e.shape:
        raise ValueError(f"confidence and error differ in shape: {c.shape} vs {e.shape}")
    known = np.isfinite(c) & np.isfinite(e)
    out: dict[str, Any] = {"n_samples": int(known.sum())}
    if not known.any():
        return {**out, "available": False}
    c, e = c[known], e[known]
    p75 = float(np.percentile(e, LARGE_ERROR_PERCENTILE))
    flagged = c < LOW_CONFIDENCE

    def rmse(mask: np.ndarray) -> float | None:
        return float(np.sqrt(np.mean(e[mask] ** 2))) if mask.any() else None

    return {
        **out,
        "available": True,
        "mean_confidence": float(c.mean()),
        "flagged_fraction": float(flagged.mean()),
        "low_confidence_below": LOW_CONFIDENCE,
        "error_p75_nm_per_kg": p75,
        "auroc_p75": auroc(1.0 - c, e > p75),
        "auroc_0p2": auroc(1.0 - c, e > LARGE_ERROR_NM_PER_KG),
        "large_error_fraction_0p2": float((e > LARGE_ERROR_NM_PER_KG).mean()),
        "rmse_flagged": rmse(flagged),
        "rmse_confident": rmse(~flagged),
    }
