"""Which run-time confidence tells a clinician that an estimate is not to be trusted: a rerunnable study.

``python -m estimator.studies.confidence_study --model M --train SIM0 --held-out SIM1 --real REAL --out study.json``

Candidates (each a per-sample score, smoothed causally over :data:`~estimator.runtime.confidence.SMOOTHING_S`,
mapped to [0, 1] through the quantiles of the model's own training trials exactly as the shipped
confidence is: 1 up to the training q95, 0 at twice it):

- ``hidden``: Mahalanobis (PPCA) distance of the last hidden layer (the shipped default);
- ``inputs``: the same on the standardized inputs and their 5-sample mean and SD (all 16 channels);
- ``inputs_used``: ``inputs`` restricted to the channels the network reads (non-zero first-layer weights);
- ``hidden+inputs_used``, ``hidden+template_gap``: the lower of the two confidences;
- ``stance_entropy``: uncertainty of the stance head, ``1 − |2p − 1|`` (TCN2OUT only; free at run time);
- ``template_gap``: |estimate − the artifact's phase template| with the phase from the model's own
  stance head (causal heel strikes), i.e. how far the estimate is from a typical stride;
- ``ensemble`` (models with streamed members, :mod:`estimator.runtime.confidence_ensemble`): the members' spread
  σ(t) around the estimate, mapped by the ensemble's own calibration (0.5 where the predicted stride RMSE
  is 0.15 Nm/kg), unsmoothed, as the streaming engine gives it.

Conditions: ``clean`` and injected input faults (``rotation``: shank sensor mounted 30° off about its
long and forward axes; ``gyro_bias``: +15 °/s on every shank and foot gyro axis; ``noise``: white noise
15 °/s on gyros, 3° on angles; ``slipped_strap``: the shank sensor turns 25° about its long axis
half-way through the trial, only strides after the slip count).

Measures (on scored samples: warmed up, ground truth valid):

- ``auroc_p75``: the old per-sample measure, AUROC of (1 − confidence) for |error| above the 75th
  percentile of the condition's samples;
- ``auroc_norm_p75``: the same with |error| divided by the truth's range within its stride, so that a
  large-moment phase does not count as "large error" merely because the moment is large;
- ``stride_auroc``: per stride (heel strike to heel strike by the ground truth's stance, scored samples
  only, at least ``MIN_STRIDE_SAMPLES``), AUROC of (1 − mean confidence) for stride RMSE above
  :data:`BAD_STRIDE_RMSE_NM_PER_KG`; ``stride_spearman``: Spearman ρ of (1 − mean confidence) and stride RMSE;
- ``flagged_bad`` / ``flagged_good``: the fraction of bad / usable strides whose mean confidence is
  below 0.5 (what the "lower assistance when unsure" setting acts on);
- ``auroc_moment_p75`` (diagnostic): AUROC of (1 − confidence) for |moment| above its 75th
  percentile: far below 0.5 means the confidence is lowest where the moment (and so the error) is small;
- ``fault_auroc``: AUROC of (1 − mean stride confidence) for faulted vs clean strides of the same trials;
- ``stride_auroc_vs_hidden`` (simulated held-out only): each candidate's stride AUROC minus the shipped
  ``hidden`` one, with a 90 % interval from resampling participants (:data:`BOOTSTRAP_DRAWS` draws).

Thresholds and the choice are made on the simulated held-out participants; the real files are reported, not tuned on.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import spearmanr
from tqdm.auto import tqdm

from estimator.data.augment import rotate_segment
from estimator.data.loaded_trials import LoadedTrial, load_trials, size_normalized, targets_of
from estimator.evaluation.baselines import PhaseTemplate
from estimator.evaluation.evaluate import json_ready, model_target
from estimator.evaluation.stride_confidence import StrideSummary, auroc, stride_separation, summarize_trial
from estimator.runtime import channels
from estimator.runtime.artifact import ModelArtifact, load_artifact
from estimator.runtime.confidence import (
    BAD_STRIDE_RMSE_NM_PER_KG,
    FULL_QUANTILE,
    ZERO_FACTOR,
    ConfidenceStats,
    smooth_distances,
)
from estimator.runtime.confidence_ensemble import ensemble_of, member_sigma
from estimator.training.confidence_fit import fit_feature_stats, representation_features
from estimator.training.ensemble_fit import member_estimates
from estimator.training.tcn import TCNConfig, model_from_weights

CANDIDATES: tuple[str, ...] = (
    "hidden",
    "inputs",
    "inputs_used",
    "hidden+inputs_used",
    "stance_entropy",
    "template_gap",
    "hidden+template_gap",
    "ensemble",
)
CONDITIONS: tuple[str, ...] = ("clean", "rotation", "gyro_bias", "noise", "slipped_strap")
BOOTSTRAP_DRAWS: int = 500
ROTATION_DEG: float = 30.0
GYRO_BIAS_DPS: float = 15.0
GYRO_NOISE_DPS: float = 15.0
ANGLE_NOISE_DEG: float = 3.0
SLIP_DEG: float = 25.0
# Strides starting this long after the slip count as faulted (the smoothing has caught up).
SLIP_SETTLE_S: float = 1.0


def _cols(segment: str, kind: str) -> list[int]:
    idx = {c: i for i, c in enumerate(channels.MODEL_CHANNELS)}
    return [idx[channels.imu_column(segment, kind, a)] for a in channels.AXES]


def inject_fault(x_raw: np.ndarray, condition: str, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """(faulted raw model inputs, first faulted sample) of one trial under ``condition``."""
    x = np.array(x_raw, dtype=np.float64)
    angle, gyro = _cols("shank", "angle"), _cols("shank", "gyro")
    if condition == "clean":
        return x, len(x)
    if condition == "rotation":
        mounting = Rotation.from_euler("zx", [ROTATION_DEG, ROTATION_DEG], degrees=True)
        x[:, angle], x[:, gyro] = rotate_segment(x[:, angle], x[:, gyro], mounting)
        return x, 0
    if condition == "gyro_bias":
        x[:, gyro + _cols("foot", "gyro")] += GYRO_BIAS_DPS
        return x, 0
    if condition == "noise":
        imu_gyro = _cols("thigh", "gyro") + gyro + _cols("foot", "gyro")
        imu_angle = _cols("thigh", "angle") + angle
        x[:, imu_gyro] += rng.normal(0.0, GYRO_NOISE_DPS, (len(x), len(imu_gyro)))
        x[:, imu_angle] += rng.normal(0.0, ANGLE_NOISE_DEG, (len(x), len(imu_angle)))
        return x, 0
    if condition == "slipped_strap":
        start = len(x) // 2
        mounting = Rotation.from_euler("z", SLIP_DEG, degrees=True)
        x[start:, angle], x[start:, gyro] = rotate_segment(x[start:, angle], x[start:, gyro], mounting)
        return x, start
    raise ValueError(f"condition must be one of {CONDITIONS}, got {condition!r}")


def used_channels(artifact: ModelArtifact) -> np.ndarray:
    """Indices of the inputs the first convolution reads (non-zero weights)."""
    w = np.asarray(artifact.weights["blocks.0.conv1.weight"])
    return np.flatnonzero(np.abs(w).sum(axis=(0, 2)) > 0.0)


@dataclass
class TrialOutputs:
    """One trial's estimate and every candidate's raw (unsmoothed) score, from the first warmed-up sample on."""

    torque: np.ndarray
    scores: dict[str, np.ndarray]


class Scorer:
    """The model's outputs and the candidates' raw scores for one trial's raw inputs."""

    def __init__(self, artifact: ModelArtifact) -> None:
        self.artifact = artifact
        config = TCNConfig.from_dict(artifact.hyperparameters)
        self.model = model_from_weights(config, artifact.weights)
        self.first = config.receptive_field - 1
        w = artifact.weights
        self.head_w = np.asarray(w["torque_head.weight"])[0, :, 0].astype(np.float64)
        self.head_b = float(np.asarray(w["torque_head.bias"])[0])
        self.stance_w: np.ndarray | None = None
        self.stance_b = 0.0
        if artifact.kind == "tcn2out":
            sw, sb = np.asarray(w["stance_head.weight"])[:, :, 0], np.asarray(w["stance_head.bias"])
            self.stance_w, self.stance_b = (sw[1] - sw[0]).astype(np.float64), float(sb[1] - sb[0])
        stored = artifact.baselines.get("phase_template")
        self.template = PhaseTemplate.from_dict(stored) if stored else None
        n = len(artifact.channels)
        used = used_channels(artifact)
        self.inputs_used = np.concatenate([used, used + n, used + 2 * n])
        self.stats: dict[str, ConfidenceStats] = {}
        self.ensemble = ensemble_of(artifact.confidence)

    def outputs(self, x_raw: np.ndarray, time_s: np.ndarray) -> TrialOutputs:
        h = representation_features(self.artifact, x_raw, "hidden", self.model)
        inputs = representation_features(self.artifact, x_raw, "inputs")
        torque = h @ self.head_w + self.head_b
        scores: dict[str, np.ndarray] = {
            "hidden": h[self.first :],
            "inputs": inputs[self.first :],
            "inputs_used": inputs[self.first :, self.inputs_used],
        }
        if self.stance_w is not None:
            p = 1.0 / (1.0 + np.exp(-(h @ self.stance_w + self.stance_b)))
            scores["stance_entropy"] = (1.0 - np.abs(2.0 * p - 1.0))[self.first :]
            if self.template is not None:
                scores["template_gap"] = np.abs(torque - self.template.predict(time_s, p > 0.5))[self.first :]
        if self.ensemble is not None:
            scores["ensemble"] = member_sigma(member_estimates(self.ensemble, x_raw), torque)[self.first :]
        return TrialOutputs(torque, scores)

    def raw_scores(self, out: TrialOutputs) -> dict[str, np.ndarray]:
        """Per-sample raw score of every fitted single candidate (distance, or the score itself)."""
        res: dict[str, np.ndarray] = {}
        for name, value in out.scores.items():
            res[name] = self.stats[name].rms_distances(value) if name in self.stats else value
        return res

    def fit(self, trials: Sequence[LoadedTrial]) -> dict[str, tuple[float, float]]:
        """Fit the distance statistics, then every candidate's (full_at, zero_at) on the training trials."""
        outs = [self.outputs(t.inputs("model"), t.prepared.time_s) for t in trials]
        for name in ("hidden", "inputs", "inputs_used"):
            self.stats[name] = fit_feature_stats(
                name if name != "inputs_used" else "inputs", [o.scores[name] for o in outs]
            )
        if self.artifact.confidence and self.artifact.confidence["representation"] == "hidden":
            self.stats["hidden"] = ConfidenceStats.from_dict(self.artifact.confidence)  # what ships
        smoothed: dict[str, list[np.ndarray]] = {}
        for o in outs:
            for name, r in self.raw_scores(o).items():
                if name != "ensemble":  # calibrated with its members, never smoothed
                    smoothed.setdefault(name, []).append(smooth_distances(r))
        self.mapping = {}
        for name, parts in smoothed.items():
            full = float(np.quantile(np.concatenate(parts), FULL_QUANTILE))
            self.mapping[name] = (full, ZERO_FACTOR * full)
        return self.mapping

    def confidences(self, out: TrialOutputs) -> dict[str, np.ndarray]:
        """Every candidate's confidence per sample of the trial (NaN in the warm-up)."""
        n = len(out.torque)
        res: dict[str, np.ndarray] = {}
        for name, r in self.raw_scores(out).items():
            c = np.full(n, np.nan)
            if name == "ensemble" and self.ensemble is not None:
                c[self.first :] = self.ensemble.confidence_of(r)
            else:
                full, zero = self.mapping[name]
                c[self.first :] = np.clip((zero - smooth_distances(r)) / (zero - full), 0.0, 1.0)
            res[name] = c
        for other in ("inputs_used", "template_gap"):
            if "hidden" in res and other in res:
                res[f"hidden+{other}"] = np.minimum(res["hidden"], res[other])
        return res


@dataclass
class Pool:
    """One dataset × condition: per candidate, each trial's participant and :class:`StrideSummary`."""

    parts: dict[str, list[tuple[str, StrideSummary]]]
    abs_moment: list[np.ndarray]  # per trial, |truth| on the scored samples (diagnostic)


def collect(
    scorer: Scorer,
    trials: Sequence[LoadedTrial],
    conditions: Sequence[str],
    seed: int = 0,
    progress: bool = True,
    desc: str = "",
) -> dict[str, Pool]:
    """Run every condition over every trial; pools per condition."""
    target, lead = model_target(scorer.artifact)
    trials = size_normalized(trials, scorer.artifact.reference_height_m)  # in the network's units, as its outputs
    pools = {c: Pool({}, []) for c in conditions}
    rng = np.random.default_rng(seed)
    jobs = [(t, c) for t in trials for c in conditions]
    for t, condition in tqdm(jobs, desc=desc, unit="trial", disable=not progress, leave=False):
        truth, stance, valid = targets_of(t.prepared, target, lead)
        x, fault_from = inject_fault(t.inputs("model"), condition, rng)
        out = scorer.outputs(x, t.prepared.time_s)
        start_at = 0
        if condition == "slipped_strap":
            start_at = fault_from + round(SLIP_SETTLE_S * channels.SAMPLE_RATE_HZ)
        scored = valid & (np.arange(len(truth)) >= max(scorer.first, start_at))
        pool = pools[condition]
        pool.abs_moment.append(np.abs(truth[scored]))
        for name, c in scorer.confidences(out).items():
            summary = summarize_trial(c, out.torque, truth, stance, scored, start_at)
            pool.parts.setdefault(name, []).append((t.participant_id, summary))
    return pools


def _auroc_or_none(scores: np.ndarray, positive: np.ndarray) -> float | None:
    ok = np.isfinite(scores)
    return auroc(scores[ok], positive[ok]) if ok.any() else None


def measures(pool: Pool, clean: Pool | None, candidate: str) -> dict[str, Any]:
    """The study's measures (module docstring) of one candidate on one pool."""
    if candidate not in pool.parts:
        return {"available": False}
    parts = [s for _, s in pool.parts[candidate]]
    out = stride_separation(parts)
    c = np.concatenate([s.confidence for s in parts])
    m = np.concatenate(pool.abs_moment)
    e = np.concatenate([s.abs_error_nm_per_kg for s in parts])
    out["auroc_moment_p75"] = _auroc_or_none(1.0 - c, m > np.percentile(m, 75.0)) if m.size else None
    out["spearman_error_moment"] = float(spearmanr(e, m).statistic) if e.size > 2 else None
    if clean is not None and clean is not pool and candidate in clean.parts:
        sc = np.concatenate([s.stride_confidence for s in parts])
        cc = np.concatenate([s.stride_confidence for _, s in clean.parts[candidate]])
        both = np.concatenate([1.0 - sc, 1.0 - cc])
        out["fault_auroc"] = _auroc_or_none(both, np.r_[np.ones(sc.size, bool), np.zeros(cc.size, bool)])
    return out


def bootstrap_delta(
    pool: Pool, candidate: str, reference: str = "hidden", n_boot: int = BOOTSTRAP_DRAWS, seed: int = 0
) -> dict[str, float | None]:
    """Stride AUROC of ``candidate`` minus ``reference`` with a 90 % interval, resampling participants."""
    if candidate not in pool.parts or reference not in pool.parts:
        return {"delta": None, "lo": None, "hi": None}
    by_participant: dict[str, list[int]] = {}
    for i, (pid, _) in enumerate(pool.parts[candidate]):
        by_participant.setdefault(pid, []).append(i)
    groups = list(by_participant.values())

    def delta(trial_idx: Sequence[int]) -> float | None:
        values = []
        for name in (candidate, reference):
            parts = [pool.parts[name][i][1] for i in trial_idx]
            sc = np.concatenate([s.stride_confidence for s in parts])
            sr = np.concatenate([s.stride_rmse_nm_per_kg for s in parts])
            values.append(auroc(1.0 - sc, sr > BAD_STRIDE_RMSE_NM_PER_KG) if sc.size else None)
        return None if values[0] is None or values[1] is None else values[0] - values[1]

    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(n_boot):
        pick = rng.integers(0, len(groups), len(groups))
        d = delta([i for g in pick for i in groups[g]])
        if d is not None:
            draws.append(d)
    point = delta([i for g in groups for i in g])
    if not draws:
        return {"delta": point, "lo": None, "hi": None}
    lo, hi = np.quantile(draws, [0.05, 0.95])
    return {"delta": point, "lo": float(lo), "hi": float(hi)}


def run_study(
    artifact: ModelArtifact,
    train_dir: str | Path,
    held_out_dir: str | Path,
    real_dir: str | Path | None,
    conditions: Sequence[str] = CONDITIONS,
    progress: bool = True,
) -> dict[str, Any]:
    """Fit the candidates on the model's training trials found in ``train_dir``; measure on the others."""
    trained = {e["sha256"] for e in artifact.training_trials}
    train = [t for t in load_trials(train_dir, progress=False) if not trained or t.file_sha256 in trained]
    if not train:
        raise ValueError(f"{train_dir}: none of the model's training trials is there")
    scorer = Scorer(artifact)
    mapping = scorer.fit(train)
    datasets: dict[str, list[LoadedTrial]] = {
        "sim_held_out": [t for t in load_trials(held_out_dir, progress=False) if t.file_sha256 not in trained]
    }
    if real_dir is not None:  # held out: none of the model's training trials
        datasets["real"] = [t for t in load_trials(real_dir, progress=False) if t.file_sha256 not in trained]
    results: dict[str, Any] = {}
    deltas: dict[str, Any] = {}
    for name, trials in datasets.items():
        pools = collect(scorer, trials, conditions, progress=progress, desc=name)
        clean = pools.get("clean")
        results[name] = {
            cond: {cand: measures(pool, clean, cand) for cand in CANDIDATES} for cond, pool in pools.items()
        }
        if name == "sim_held_out":
            deltas = {
                cond: {cand: bootstrap_delta(pool, cand) for cand in CANDIDATES if cand != "hidden"}
                for cond, pool in pools.items()
            }
    return json_ready(
        {
            "model_id": artifact.model_id,
            "train": f"{len(train)} training trials of {train_dir}",
            "held_out": str(held_out_dir),
            "real": str(real_dir) if real_dir else None,
            "bad_stride_rmse_nm_per_kg": BAD_STRIDE_RMSE_NM_PER_KG,
            "mapping": {k: {"full_at": v[0], "zero_at": v[1]} for k, v in mapping.items()},
            "results": results,
            "stride_auroc_vs_hidden": deltas,
        }
    )


def _fmt(v: Any) -> str:
    return "—" if v is None else f"{v:.2f}"


def format_study(study: Mapping[str, Any]) -> str:
    """A markdown table: candidate × dataset/condition × measure."""
    rows = [
        "| dataset | condition | candidate | mean conf | AUROC p75 (old) | AUROC norm p75 | AUROC moment | "
        "stride AUROC (bad/n) | stride ρ | flagged bad / good | fault AUROC |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for ds, by_cond in study["results"].items():
        for cond, by_cand in by_cond.items():
            for cand, m in by_cand.items():
                if not m.get("available"):
                    continue
                rows.append(
                    f"| {ds} | {cond} | {cand} | {_fmt(m['mean_confidence'])} | {_fmt(m['auroc_p75'])} | "
                    f"{_fmt(m['auroc_norm_p75'])} | {_fmt(m['auroc_moment_p75'])} | {_fmt(m['stride_auroc'])} "
                    f"({m['bad_strides']}/{m['n_strides']}) | {_fmt(m['stride_spearman'])} | "
                    f"{_fmt(m['flagged_bad'])} / {_fmt(m['flagged_good'])} | {_fmt(m.get('fault_auroc'))} |"
                )
    rows += [
        "",
        "stride AUROC minus hidden's on the simulated held-out participants (90 % participant-bootstrap interval):",
        "",
        "| condition | " + " | ".join(c for c in CANDIDATES if c != "hidden") + " |",
        "|---|" + "---|" * (len(CANDIDATES) - 1),
    ]
    for cond, by_cand in study["stride_auroc_vs_hidden"].items():
        cells = [
            "—" if d["delta"] is None else f"{d['delta']:+.2f} [{_fmt(d['lo'])}, {_fmt(d['hi'])}]"
            for d in by_cand.values()
        ]
        rows.append(f"| {cond} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None, out: Callable[[str], None] = print) -> int:
    p = argparse.ArgumentParser(
        prog="python -m estimator.studies.confidence_study", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--model", default="estimator/models/default.npz", help="model artifact (default: the shipped one)")
    p.add_argument("--train", required=True, help="dataset holding the model's training trials (fits the candidates)")
    p.add_argument("--held-out", required=True, help="simulated dataset of participants the model never saw")
    p.add_argument("--real", help="real dataset (exostride import c3d …), reported only")
    p.add_argument("--conditions", default=",".join(CONDITIONS), help=f"comma list of {', '.join(CONDITIONS)}")
    p.add_argument("--json", help="write the full results here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    conditions = [c for c in args.conditions.split(",") if c]
    unknown = sorted(set(conditions) - set(CONDITIONS))
    if unknown or "clean" not in conditions:
        p.error(f"--conditions must include clean and name only {', '.join(CONDITIONS)} (got {unknown or conditions})")
    study = run_study(
        load_artifact(args.model), args.train, args.held_out, args.real, conditions, progress=not args.no_progress
    )
    if args.json:
        Path(args.json).write_text(json.dumps(study, indent=1) + "\n")
    out(format_study(study))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
