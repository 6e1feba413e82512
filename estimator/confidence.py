"""Run-time confidence: how far the model's current view of the gait lies from its training data.

Every warmed-up streaming step gives a representation vector ``f``:

- ``hidden`` (default): the TCN's last hidden layer (``n_channels`` values after the final ReLU), which
  summarises the whole 57-sample receptive field as the heads see it;
- ``inputs``: the standardized current input, and the mean and standard deviation of the last
  ``kernel_size`` (5) standardized inputs (the first convolution's ring buffer), ``3 · n_inputs`` values.

Its distance to the training distribution is a Mahalanobis distance under a probabilistic-PCA model of
the training vectors: the leading ``k`` principal directions keep their own variances and every other
direction shares the mean of the remaining ones, so a vector that leaves the training subspace counts
as far. The distance is reported as an RMS z-score, ``sqrt(d² / dim)``, then smoothed causally by an
exponential moving average with time constant :data:`SMOOTHING_S` (0.5 s), started at the first
warmed-up sample. The confidence maps the smoothed distance ``s`` through training quantiles:
1 at or below ``full_at`` (the training data's 95th percentile of ``s``), falling linearly to 0 at
``zero_at`` (:data:`ZERO_FACTOR` × ``full_at``).

Meaning of the value (the loop relies on it):

- a number in [0, 1]: the estimate's confidence; below :data:`LOW_CONFIDENCE` it counts as flagged;
- ``NaN``: unknown, either during the warm-up (the first 56 samples of a trial) or because the model
  artifact carries no confidence statistics (older files). ``StreamingEstimator.has_confidence`` tells
  the two apart: it is False only for a model without statistics.

The statistics are fitted offline (:func:`fit_confidence`, torch allowed); the run-time side
(:class:`ConfidenceMonitor`) is numpy only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import DTypeLike

from estimator import channels

if TYPE_CHECKING:
    from estimator.artifact import ModelArtifact

REPRESENTATIONS: tuple[str, ...] = ("hidden", "inputs")
# What `exostride model attach-confidence --representation` fits: a PPCA representation, or "ensemble"
# (the hidden PPCA statistics plus streamed members whose disagreement is the confidence,
# estimator/confidence_ensemble.py).
CONFIDENCE_KINDS: tuple[str, ...] = (*REPRESENTATIONS, "ensemble")
DEFAULT_REPRESENTATION: str = "hidden"
SMOOTHING_S: float = 0.5
FULL_QUANTILE: float = 0.95
ZERO_FACTOR: float = 2.0
MAX_COMPONENTS: int = 32
LOW_CONFIDENCE: float = 0.5
# Eigenvalues below this fraction of the total variance are floored to it (dead units, constant channels).
EIGENVALUE_FLOOR: float = 1e-4
REPORTED_QUANTILES: tuple[float, ...] = (0.5, 0.9, 0.95, 0.99)
# The fixed large-error threshold of the separation measure, beside the 75th percentile.
LARGE_ERROR_NM_PER_KG: float = 0.2
LARGE_ERROR_PERCENTILE: float = 75.0
# A stride whose RMSE exceeds this is not usable (14 % of the default model's clean simulated held-out
# strides are, estimator/confidence_study.py); fixed on simulated data, before looking at real walking.
BAD_STRIDE_RMSE_NM_PER_KG: float = 0.15
MIN_STRIDE_SAMPLES: int = 20


def smoothing_alpha(smoothing_s: float = SMOOTHING_S, rate_hz: float = channels.SAMPLE_RATE_HZ) -> float:
    """Per-sample weight of the exponential moving average with time constant ``smoothing_s``."""
    if not smoothing_s > 0.0:
        raise ValueError(f"confidence smoothing time must be > 0 s, got {smoothing_s}")
    return 1.0 - math.exp(-1.0 / (smoothing_s * rate_hz))


def representation_dim(representation: str, n_inputs: int, n_channels: int) -> int:
    """Length of the representation vector of a model with these sizes."""
    if representation == "hidden":
        return n_channels
    if representation == "inputs":
        return 3 * n_inputs
    raise ValueError(f"confidence representation must be one of {REPRESENTATIONS}, got {representation!r}")


@dataclass(frozen=True)
class ConfidenceStats:
    """Training statistics of one representation, stored in the artifact (``ModelArtifact.confidence``)."""

    representation: str
    mean: np.ndarray  # (dim,)
    components: np.ndarray  # (k, dim) orthonormal principal directions
    component_weights: np.ndarray  # (k,) 1/λ_i − 1/σ²_rest
    rest_inv_var: float  # 1/σ²_rest, the shared inverse variance of every other direction
    full_at: float  # smoothed RMS distance at/below which confidence is 1
    zero_at: float  # smoothed RMS distance at/above which confidence is 0
    smoothing_s: float = SMOOTHING_S
    quantiles: dict[str, float] = field(default_factory=dict)  # of the training smoothed distance
    n_samples: int = 0
    source: str = ""

    def __post_init__(self) -> None:
        if self.representation not in REPRESENTATIONS:
            raise ValueError(f"confidence representation must be one of {REPRESENTATIONS}, got {self.representation!r}")
        mean = np.asarray(self.mean, dtype=np.float64)
        comps = np.asarray(self.components, dtype=np.float64)
        weights = np.asarray(self.component_weights, dtype=np.float64)
        if mean.ndim != 1 or comps.ndim != 2 or comps.shape[1] != mean.size or weights.shape != (comps.shape[0],):
            raise ValueError(
                f"confidence statistics have inconsistent shapes: mean {mean.shape}, components {comps.shape}, "
                f"weights {weights.shape}"
            )
        for name, a in (("mean", mean), ("components", comps), ("component_weights", weights)):
            if not np.isfinite(a).all():
                raise ValueError(f"confidence statistics: {name} holds NaN or inf")
        if not (math.isfinite(self.rest_inv_var) and self.rest_inv_var > 0.0):
            raise ValueError(f"confidence statistics: rest_inv_var must be finite and > 0, got {self.rest_inv_var}")
        if not (math.isfinite(self.full_at) and math.isfinite(self.zero_at) and 0.0 < self.full_at < self.zero_at):
            raise ValueError(f"confidence statistics need 0 < full_at < zero_at, got {self.full_at} and {self.zero_at}")
        smoothing_alpha(self.smoothing_s)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "components", comps)
        object.__setattr__(self, "component_weights", weights)

    @property
    def dim(self) -> int:
        return int(self.mean.size)

    def squared_distances(self, features: np.ndarray) -> np.ndarray:
        """Mahalanobis d² of (T, dim) representation vectors (offline counterpart of the monitor)."""
        c = np.asarray(features, dtype=np.float64) - self.mean
        z = c @ self.components.T
        return (z * z) @ self.component_weights + (c * c).sum(axis=1) * self.rest_inv_var

    def rms_distances(self, features: np.ndarray) -> np.ndarray:
        return np.sqrt(np.maximum(self.squared_distances(features), 0.0) / self.dim)

    def confidence_of(self, smoothed: np.ndarray | float) -> np.ndarray | float:
        """Map smoothed RMS distance(s) to [0, 1]: 1 up to ``full_at``, linear to 0 at ``zero_at``."""
        return np.clip((self.zero_at - np.asarray(smoothed)) / (self.zero_at - self.full_at), 0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        return {
            "representation": self.representation,
            "mean": [float(v) for v in self.mean],
            "components": [[float(v) for v in row] for row in self.components],
            "component_weights": [float(v) for v in self.component_weights],
            "rest_inv_var": float(self.rest_inv_var),
            "full_at": float(self.full_at),
            "zero_at": float(self.zero_at),
            "smoothing_s": float(self.smoothing_s),
            "quantiles": dict(self.quantiles),
            "n_samples": int(self.n_samples),
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ConfidenceStats:
        keys = ("representation", "mean", "components", "component_weights", "rest_inv_var", "full_at", "zero_at")
        missing = [k for k in keys if k not in d]
        if missing:
            raise ValueError(f"confidence statistics lack {missing}")
        try:
            return cls(
                representation=str(d["representation"]),
                mean=np.asarray(d["mean"], dtype=np.float64),
                components=np.asarray(d["components"], dtype=np.float64).reshape(-1, len(d["mean"])),
                component_weights=np.asarray(d["component_weights"], dtype=np.float64),
                rest_inv_var=float(d["rest_inv_var"]),
                full_at=float(d["full_at"]),
                zero_at=float(d["zero_at"]),
                smoothing_s=float(d.get("smoothing_s", SMOOTHING_S)),
                quantiles={str(k): float(v) for k, v in dict(d.get("quantiles", {})).items()},
                n_samples=int(d.get("n_samples", 0)),
                source=str(d.get("source", "")),
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"confidence statistics are malformed: {exc}") from exc


class ConfidenceMonitor:
    """Causal state of the confidence: the smoothed distance of one stream (numpy, no allocation per step)."""

    def __init__(self, stats: ConfidenceStats, dtype: DTypeLike = np.float32) -> None:
        self.stats = stats
        self._mean: np.ndarray = stats.mean.astype(dtype)
        self._components: np.ndarray = np.ascontiguousarray(stats.components, dtype=dtype)
        self._weights: np.ndarray = stats.component_weights.astype(dtype)
        self._rest = float(stats.rest_inv_var)
        self._inv_dim = 1.0 / stats.dim
        self._alpha = smoothing_alpha(stats.smoothing_s)
        self._full_at, self._zero_at = float(stats.full_at), float(stats.zero_at)
        self._span = self._zero_at - self._full_at
        self._c: np.ndarray = np.zeros(stats.dim, dtype)
        self._z: np.ndarray = np.zeros(len(self._weights), dtype)
        self._zz: np.ndarray = np.zeros(len(self._weights), dtype)
        self.smoothed = math.nan

    def reset(self) -> None:
        self.smoothed = math.nan

    def update(self, features: np.ndarray) -> float:
        """Confidence after one more representation vector."""
        c = np.subtract(features, self._mean, out=self._c)
        z = np.dot(self._components, c, out=self._z)
        d2 = float(np.dot(np.multiply(z, z, out=self._zz), self._weights)) + float(np.dot(c, c)) * self._rest
        d = math.sqrt(d2 * self._inv_dim) if d2 > 0.0 else 0.0
        s = self.smoothed
        s = d if math.isnan(s) else s + self._alpha * (d - s)  # NaN: the first warmed-up sample
        self.smoothed = s
        if s <= self._full_at:
            return 1.0
        return max(0.0, (self._zero_at - s) / self._span)


def smooth_distances(distances: np.ndarray, smoothing_s: float = SMOOTHING_S) -> np.ndarray:
    """The monitor's causal moving average over one trial's distances, started at the first value."""
    from scipy.signal import lfilter

    d = np.asarray(distances, dtype=np.float64)
    if d.size == 0:
        return d
    a = smoothing_alpha(smoothing_s)
    out, _ = lfilter([a], [1.0, -(1.0 - a)], d, zi=[(1.0 - a) * d[0]])
    return out


def _causal_window_stats(z: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and SD of the last ``width`` rows at each t, zero rows before the start (as the ring buffer)."""
    padded = np.concatenate([np.zeros((width - 1, z.shape[1])), z])
    s1 = np.cumsum(np.concatenate([np.zeros((1, z.shape[1])), padded]), axis=0)
    s2 = np.cumsum(np.concatenate([np.zeros((1, z.shape[1])), padded * padded]), axis=0)
    m = (s1[width:] - s1[:-width]) / width
    var = (s2[width:] - s2[:-width]) / width - m * m
    return m, np.sqrt(np.maximum(var, 0.0))


def representation_features(
    artifact: ModelArtifact, x_raw: np.ndarray, representation: str, model: Any = None
) -> np.ndarray:
    """(T, dim) representation vectors of one trial's raw inputs, as the streaming engine forms them.

    ``hidden`` runs the model's causal forward in torch on one thread (fitting time only; ``model``:
    the artifact's torch model, built here when None); ``inputs`` is numpy.
    """
    hp = artifact.hyperparameters
    x = np.asarray(x_raw, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != int(hp["n_inputs"]):
        raise ValueError(f"expected (T, {hp['n_inputs']}) raw inputs, got shape {x.shape}")
    z = artifact.standardizer.transform(x)
    if representation == "inputs":
        m, sd = _causal_window_stats(z, int(hp["kernel_size"]))
        return np.concatenate([z, m, sd], axis=1)
    if representation != "hidden":
        raise ValueError(f"confidence representation must be one of {REPRESENTATIONS}, got {representation!r}")
    import torch

    from estimator.tcn import TCNConfig
    from estimator.training import model_from_weights

    if model is None:
        model = model_from_weights(TCNConfig.from_dict(hp), artifact.weights)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small per-trial forwards: extra threads only contend
    try:
        with torch.inference_mode():
            h = model.features(torch.from_numpy(np.ascontiguousarray(z.T, dtype=np.float32))[None])
    finally:
        torch.set_num_threads(threads)
    return h[0].numpy().T.astype(np.float64)


def fit_confidence(
    artifact: ModelArtifact,
    inputs_raw: Sequence[np.ndarray],
    representation: str = DEFAULT_REPRESENTATION,
    source: str = "",
    *,
    smoothing_s: float = SMOOTHING_S,
    zero_factor: float = ZERO_FACTOR,
    max_components: int = MAX_COMPONENTS,
) -> ConfidenceStats:
    """Statistics of ``artifact``'s representation over the warmed-up samples of training trials.

    Two passes over the trials (covariance, then the smoothed distances whose quantiles set the
    mapping), so memory stays at one trial's vectors whatever the data size.
    """
    from estimator.tcn import TCNConfig

    hp = artifact.hyperparameters
    dim = representation_dim(representation, int(hp["n_inputs"]), int(hp["n_channels"]))
    config = TCNConfig.from_dict(hp)
    first = config.receptive_field - 1
    model = None
    if representation == "hidden":
        from estimator.training import model_from_weights

        model = model_from_weights(config, artifact.weights)
    if zero_factor <= 1.0:
        raise ValueError(f"zero_factor must be > 1, got {zero_factor}")
    if max_components < 1:
        raise ValueError(f"max_components must be >= 1, got {max_components}")
    trials = [x for x in inputs_raw if len(x) > first]
    if not trials:
        raise ValueError(f"no training trial is longer than the {first}-sample warm-up")
    total = np.zeros(dim)
    outer = np.zeros((dim, dim))
    n = 0
    for x in trials:
        f = representation_features(artifact, x, representation, model)[first:]
        total += f.sum(axis=0)
        outer += f.T @ f
        n += len(f)
    draft = _draft_stats(representation, total, outer, n, max_components, smoothing_s)
    smoothed = [
        smooth_distances(
            draft.rms_distances(representation_features(artifact, x, representation, model)[first:]), smoothing_s
        )
        for x in trials
    ]
    return _mapped(draft, smoothed, zero_factor, n, source)


def fit_feature_stats(
    representation: str,
    features: Sequence[np.ndarray],
    source: str = "",
    *,
    smoothing_s: float = SMOOTHING_S,
    zero_factor: float = ZERO_FACTOR,
    max_components: int = MAX_COMPONENTS,
) -> ConfidenceStats:
    """:func:`fit_confidence` on representation vectors already formed: one (T, dim) array per trial, warmed up.

    For studies of other representations (``estimator.confidence_study``); ``representation`` only labels them.
    """
    if zero_factor <= 1.0:
        raise ValueError(f"zero_factor must be > 1, got {zero_factor}")
    parts = [np.asarray(f, dtype=np.float64) for f in features if len(f)]
    if not parts:
        raise ValueError("no representation vectors to fit")
    cat = np.concatenate(parts)
    draft = _draft_stats(representation, cat.sum(axis=0), cat.T @ cat, len(cat), max_components, smoothing_s)
    smoothed = [smooth_distances(draft.rms_distances(f), smoothing_s) for f in parts]
    return _mapped(draft, smoothed, zero_factor, len(cat), source)


def _draft_stats(
    representation: str, total: np.ndarray, outer: np.ndarray, n: int, max_components: int, smoothing_s: float
) -> ConfidenceStats:
    """The PPCA model of ``n`` vectors from their sum and sum of outer products (mapping not yet set)."""
    if max_components < 1:
        raise ValueError(f"max_components must be >= 1, got {max_components}")
    dim = len(total)
    k = min(max_components, dim)
    if n < 2 * k:
        raise ValueError(f"{n} warmed-up training samples are too few for {k} principal directions (need {2 * k})")
    mean = total / n
    cov = outer / n - np.outer(mean, mean)
    eigval, eigvec = np.linalg.eigh(cov)
    eigval, eigvec = eigval[::-1], eigvec[:, ::-1]
    floor = EIGENVALUE_FLOOR * max(float(eigval.sum()), 1e-12)
    eigval = np.maximum(eigval, floor)
    rest_var = float(eigval[k:].mean()) if k < dim else float(eigval[-1])
    weights = 1.0 / eigval[:k] - 1.0 / rest_var
    return ConfidenceStats(representation, mean, eigvec[:, :k].T, weights, 1.0 / rest_var, 1.0, 2.0, smoothing_s)


def _mapped(
    draft: ConfidenceStats, smoothed: Sequence[np.ndarray], zero_factor: float, n: int, source: str
) -> ConfidenceStats:
    """``draft`` with the mapping set from the training trials' smoothed distances."""
    cat = np.concatenate(list(smoothed))
    full_at = float(np.quantile(cat, FULL_QUANTILE))
    return dataclasses.replace(
        draft,
        full_at=full_at,
        zero_at=zero_factor * full_at,
        quantiles={f"q{round(q * 100)}": float(np.quantile(cat, q)) for q in REPORTED_QUANTILES},
        n_samples=n,
        source=source,
    )


def attach_confidence(
    artifact: ModelArtifact,
    data_dir: Any,
    cohorts: Sequence[str] | None = None,
    representation: str = DEFAULT_REPRESENTATION,
    progress: bool = False,
    members_from: ModelArtifact | None = None,
) -> tuple[ModelArtifact, str]:
    """``artifact`` with confidence statistics fitted on a dataset, and a line saying on which trials.

    A model that lists its training trials uses those of them found in ``data_dir`` (an error if none
    is); an older model uses every trial of ``cohorts`` (all when None): pass its training data.
    ``representation`` "ensemble" also trains the streamed members on those trials (minutes), or takes
    them from ``members_from`` (an artifact whose members were trained on the same trials with the same
    recipe) and only calibrates them to this model.
    """
    from estimator.training import load_trials

    if representation not in CONFIDENCE_KINDS:
        raise ValueError(f"confidence representation must be one of {CONFIDENCE_KINDS}, got {representation!r}")
    if artifact.kind not in ("tcn1out", "tcn2out"):
        raise ValueError(f"unsupported model kind {artifact.kind!r}")
    trials = load_trials(data_dir, cohorts, progress=False)
    input_set = "model" if len(artifact.channels) == len(channels.MODEL_CHANNELS) else "imu27"
    if artifact.training_trials:
        trained = {e["sha256"] for e in artifact.training_trials}
        trials = [t for t in trials if t.file_sha256 in trained]
        if not trials:
            raise ValueError(f"{data_dir}: none of the model's {len(trained)} training trials is in this folder")
        note = f"{len(trials)} of the model's training trials found in {data_dir}"
    else:
        which = f" {'/'.join(cohorts)}" if cohorts else ""
        note = f"all {len(trials)}{which} trials of {data_dir} (the model lists no training trials)"
    source = f"{len(trials)} trials of {', '.join(sorted({t.participant_id for t in trials}))}"
    ppca = DEFAULT_REPRESENTATION if representation == "ensemble" else representation
    confidence = fit_confidence(artifact, [t.inputs(input_set) for t in trials], ppca, source).to_dict()
    if representation == "ensemble":
        from estimator.confidence_ensemble import ENSEMBLE_KEY, ensemble_of
        from estimator.confidence_ensemble_fit import calibrate, fit_ensemble

        if members_from is None:
            spec = fit_ensemble(artifact, trials, source=source, progress=progress)
        else:
            given = ensemble_of(members_from.confidence)
            if given is None:
                raise ValueError(f"model {members_from.model_id} carries no ensemble members")
            spec = calibrate(artifact, given, trials)
        confidence[ENSEMBLE_KEY] = spec.to_dict()
        note += "" if members_from is None else f"; members of {members_from.model_id}"
    return dataclasses.replace(artifact, confidence=confidence), note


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
    from scipy.stats import spearmanr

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
    sc, sr = cat("stride_confidence"), cat("stride_rmse_nm_per_kg")
    keep = np.isfinite(sc)
    sc, sr = sc[keep], sr[keep]
    bad = sr > BAD_STRIDE_RMSE_NM_PER_KG
    out.update(
        n_strides=int(sc.size),
        bad_strides=int(bad.sum()),
        bad_stride_rmse_nm_per_kg=BAD_STRIDE_RMSE_NM_PER_KG,
        stride_auroc=auroc(1.0 - sc, bad) if sc.size else None,
        stride_spearman=float(spearmanr(1.0 - sc, sr).statistic) if sc.size > 2 and np.ptp(sc) > 0 else None,
        flagged_bad=float(np.mean(sc[bad] < LOW_CONFIDENCE)) if bad.any() else None,
        flagged_good=float(np.mean(sc[~bad] < LOW_CONFIDENCE)) if (~bad).any() else None,
    )
    return out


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
