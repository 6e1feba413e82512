"""``exostride evaluate``: a model file beside the ``zero`` and ``phase_template`` baselines.

Every method is scored on the same samples: those past the model's receptive field where the
ground truth is valid (``gt_valid``). Sample metrics compare with the model's own target (net or
biological moment, ``lead`` ahead); peak errors compare the raw and the delivered (loop-filtered)
estimate with the moment at the same instant. Results are given per trial, per participant
(pooled samples and strides) and overall (mean ± SD over participants). The phase template is the
one stored in the model at training; a model without one falls back to the normative curve at
each trial's speed, and the report says so.

The overlap guard compares the evaluation trials with the model's training data: by per-trial
file hashes where the model has them, else by its single data fingerprint, which can only match a
whole set (the evaluated trials, a cohort, or every trial of the data folder).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from estimator.data.dataset import Dataset
from estimator.data.loaded_trials import dataset_dirs, load_trials, targets_of
from estimator.data.trial import trial_id_of
from estimator.evaluation.baselines import BASELINES, GaitRecording, PhaseTemplate, baseline_estimates
from estimator.evaluation.metrics import stance_peak_errors, summarize_folds, summarize_peak_rows, torque_metrics
from estimator.evaluation.report import PEAK_ERRORS, error_summary, peak_error_report
from estimator.evaluation.stride_confidence import StrideSummary, stride_separation, summarize_trial
from estimator.runtime import channels
from estimator.runtime.artifact import ModelArtifact, data_fingerprint, file_sha256
from estimator.runtime.delivery import delivered_estimate
from estimator.runtime.streaming import StreamingEstimator

METHODS: tuple[str, ...] = ("model", *BASELINES)
# Speed of the normative fallback for a trial whose speed is unknown.
NORMATIVE_DEFAULT_SPEED_MPS: float = 1.0
SAMPLE_METRICS: tuple[str, ...] = ("r2", "rmse", "mae", "rmse_stance", "rmse_swing", "stance_accuracy")


def json_ready(value: Any) -> Any:
    """Nested data with NaN/inf as None and numpy scalars as Python numbers."""
    if isinstance(value, Mapping):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def model_target(artifact: ModelArtifact) -> tuple[str, int]:
    """(target, lead in samples) the model was trained on; older models: the net moment, no lead."""
    target = str(artifact.provenance.get("target", "net"))
    lead_ms = float(artifact.provenance.get("lead_ms", 0.0) or 0.0)
    return target, round(lead_ms / 1000.0 * channels.SAMPLE_RATE_HZ)


def template_recordings(trials: Sequence[Any], target: str = "net", lead_samples: int = 0) -> list[GaitRecording]:
    """The training targets of ``trials`` (LoadedTrial) as the phase template sees them."""

    out = []
    for t in trials:
        y, stance, valid = targets_of(t.prepared, target, lead_samples)
        out.append(GaitRecording(t.prepared.time_s, y, stance, valid))
    return out


def fit_phase_template(trials: Sequence[Any], target: str = "net", lead_samples: int = 0) -> PhaseTemplate:
    """The phase template of a model's training trials (its own target and lead)."""
    participants = sorted({t.participant_id for t in trials})
    return PhaseTemplate.fit(
        template_recordings(trials, target, lead_samples), f"training data of {', '.join(participants)}"
    )


def baseline_metrics(
    template: PhaseTemplate, trials: Sequence[Any], target: str = "net", lead_samples: int = 0, first_sample: int = 0
) -> dict[str, dict[str, float]]:
    """Both baselines' sample metrics pooled over ``trials``, on the samples a model is scored on:
    from ``first_sample`` (receptive field − 1) on, where the ground truth is valid."""

    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("truth", "stance", "valid", *BASELINES)}
    for t in trials:
        truth, stance, valid = targets_of(t.prepared, target, lead_samples)
        if len(truth) <= first_sample:
            continue
        for name, est in baseline_estimates(template, t.prepared.time_s, stance).items():
            parts[name].append(est[first_sample:])
        parts["truth"].append(truth[first_sample:])
        parts["stance"].append(stance[first_sample:])
        parts["valid"].append(valid[first_sample:])
    if not parts["truth"]:
        raise ValueError(f"no evaluation trial is longer than {first_sample} samples")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return {name: torque_metrics(cat["truth"], cat[name], cat["stance"], valid=cat["valid"]) for name in BASELINES}


def _peak_error_summaries(reports: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, float | None]]]:
    """Raw and delivered peak-error summaries over the strides of several peak reports."""

    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for block in ("estimate", "delivered"):
        signed: dict[str, list[float]] = {name: [] for name, _ in PEAK_ERRORS}
        for report in reports:
            for row in report["strides"]:
                for name, field in PEAK_ERRORS:
                    a, b = row[block][field], row["gt"][field]
                    if a is not None and b is not None:
                        signed[name].append(a - b)
        out["raw" if block == "estimate" else "delivered"] = {name: error_summary(v) for name, v in signed.items()}
    return out


def _score(
    parts: Sequence[Mapping[str, np.ndarray]], reports: Sequence[Mapping[str, Any]], with_stance: bool
) -> dict[str, Any]:
    """Sample metrics pooled over ``parts`` and peak errors over the strides of ``reports``."""
    cat = {k: np.concatenate([p[k] for p in parts]) for k in ("truth", "estimate", "stance", "p_stance", "scored")}
    entry: dict[str, Any] = {"n_samples": int(cat["scored"].sum())}
    if entry["n_samples"]:
        entry.update(
            torque_metrics(
                cat["truth"],
                cat["estimate"],
                cat["stance"],
                cat["p_stance"] if with_stance else None,
                valid=cat["scored"],
            )
        )
    entry["n_strides"] = int(sum(r["n_strides"] for r in reports))
    entry["peaks"] = _peak_error_summaries(reports)
    return entry


def _flat(entry: Mapping[str, Any]) -> dict[str, float]:
    """The scalar measures of one method's entry, for the mean ± SD over participants."""
    out = {
        k: float(entry[k]) for k in SAMPLE_METRICS if k in entry and entry[k] is not None and math.isfinite(entry[k])
    }
    for block, peaks in entry["peaks"].items():
        for name, s in peaks.items():
            if s["mean"] is not None:
                out[f"{name}_{block}"] = float(s["mean"])
    return out


def _folder_trial_sets(data_dir: str | Path) -> dict[str, set[tuple[str, str, str]]]:
    """(participant, trial, file sha256) of every trial in the data folder, and per cohort."""

    sets: dict[str, set[tuple[str, str, str]]] = {"every trial in the data folder": set()}
    for folder in dataset_dirs(data_dir):
        ds = Dataset(folder)
        for p in ds.participants:
            for path in ds.trial_paths(p.participant_id):
                entry = (p.participant_id, trial_id_of(path), file_sha256(path))
                sets["every trial in the data folder"].add(entry)
                sets.setdefault(f"the {p.cohort} trials of the data folder", set()).add(entry)
    return sets


def overlap_check(artifact: ModelArtifact, trials: Sequence[Any], data_dir: str | Path) -> dict[str, Any]:
    """Whether the evaluation trials overlap the model's training data (module docstring)."""
    evaluated = {(t.participant_id, t.trial_id, t.file_sha256) for t in trials}
    trained_participants = set(artifact.provenance.get("participants", []))
    seen = sorted(trained_participants & {t.participant_id for t in trials})
    result: dict[str, Any] = {"participants_in_training": seen}
    if artifact.training_trials:
        by_hash = {e["sha256"]: e for e in artifact.training_trials}
        both = sorted(f"{p}/{tr}" for p, tr, sha in evaluated if sha in by_hash)
        result.update(method="per-trial fingerprints", status="overlap" if both else "none", overlapping_trials=both)
        if both:
            result["message"] = (
                f"{len(both)} of {len(evaluated)} evaluation trials are in the model's training data "
                f"({', '.join(both[:5])}{', …' if len(both) > 5 else ''}): these figures are not held-out"
            )
        elif seen:
            result["message"] = (
                f"participants {', '.join(seen)} were in training (other trials): not participant-held-out"
            )
        return result
    candidates = {"the evaluated trials": evaluated, **_folder_trial_sets(data_dir)}
    matched = [name for name, entries in candidates.items() if data_fingerprint(entries) == artifact.fingerprint]
    result.update(method="global fingerprint (older model without per-trial fingerprints)", matched=matched)
    if matched:
        result["status"] = "overlap"
        result["message"] = f"the model was trained on {matched[0]}: these figures are not held-out"
    else:
        result["status"] = "unknown"
        result["message"] = (
            "older model without per-trial fingerprints: its training data matches none of the evaluated, cohort or "
            "folder trial sets, so partial overlap cannot be ruled out"
            + (f"; participants {', '.join(seen)} share ids with its training participants" if seen else "")
        )
    return result


# What each encoder source means in a report (``preprocess.ENCODER_SOURCES``).
ENCODER_CONFIGURATIONS: dict[str, str] = {
    "recorded": "the exo's configuration: encoder_angle_deg as recorded (an exo's encoder or a gait lab's ankle "
    "angle), the ankle angle from the foot and shank orientations where a trial has none",
    "segments": "the ankle angle from the foot and shank orientations (IMUs) in every trial",
    "foot_pitch": "the former gait-lab proxy: the negated global foot pitch in every trial",
}


def evaluate_model(
    artifact: ModelArtifact,
    data_dir: str | Path,
    cohorts: Sequence[str] | None = None,
    encoder: str = "recorded",
    participants: Collection[str] | None = None,
) -> dict[str, Any]:
    """The model and both baselines per trial, per participant and overall (JSON-ready); ``encoder``
    picks the encoder configuration scored (default: the one the loop runs), ``participants`` (all
    when None) which participants' trials."""

    input_set = artifact.input_set
    target, lead = model_target(artifact)
    stored = artifact.baselines.get("phase_template")
    stored_template = PhaseTemplate.from_dict(stored) if stored else None
    engine = StreamingEstimator(artifact)
    first = engine.receptive_field - 1
    trials = load_trials(data_dir, cohorts, progress=False, encoder=encoder)
    if participants is not None:
        wanted = set(participants)
        if not wanted:
            raise ValueError("no participants named to evaluate")
        missing = sorted(wanted - {t.participant_id for t in trials})
        if missing:
            raise ValueError(f"{data_dir}: no trials of participant(s) {', '.join(missing)}")
        trials = [t for t in trials if t.participant_id in wanted]
    rows: list[dict[str, Any]] = []
    per_participant: dict[str, dict[str, tuple[list[dict[str, np.ndarray]], list[dict[str, Any]]]]] = {}
    fallback_speeds_mps: list[float] = []
    confidence_parts: list[StrideSummary] = []
    push_off: dict[str, dict[str, dict[str, list[dict[str, float]]]]] = {}
    for t in trials:
        engine.reset()
        engine.set_height(t.height_m)
        torque, p_stance, confidence = engine.run_with_confidence(t.inputs(input_set))
        truth, stance, valid = targets_of(t.prepared, target, lead)
        truth_now, _, valid_now = targets_of(t.prepared, target, 0)
        scored = valid & (np.arange(len(truth)) >= first)
        scored_now = valid_now & (np.arange(len(truth)) >= first)
        template = stored_template
        if template is None:
            fallback_speeds_mps.append(t.speed_mps if math.isfinite(t.speed_mps) else NORMATIVE_DEFAULT_SPEED_MPS)
            template = PhaseTemplate.normative(fallback_speeds_mps[-1])
        estimates = {"model": torque, **baseline_estimates(template, t.prepared.time_s, stance)}
        row: dict[str, Any] = {"participant_id": t.participant_id, "trial_id": t.trial_id}
        for method, est in estimates.items():
            part = {"truth": truth, "estimate": est, "stance": stance, "p_stance": p_stance, "scored": scored}
            delivered = delivered_estimate(est)
            report = peak_error_report(t.prepared.time_s, truth_now, est, stance, valid=scored_now, delivered=delivered)
            with_stance = method == "model" and artifact.kind == "tcn2out"
            row[method] = _score([part], [report], with_stance)
            stances = stance_peak_errors(truth_now, {"raw": est, "delivered": delivered}, stance, scored_now)
            row[method]["push_off"] = {k: summarize_peak_rows(v) for k, v in stances.items()}
            mine = push_off.setdefault(t.participant_id, {}).setdefault(method, {"raw": [], "delivered": []})
            for k, v in stances.items():
                mine[k].extend(v)
            parts, reports = per_participant.setdefault(t.participant_id, {}).setdefault(method, ([], []))
            parts.append(part)
            reports.append(report)
        rows.append(row)
        confidence_parts.append(summarize_trial(confidence, torque, truth, stance, scored))
    participants = {
        pid: {m: _score(*by_method[m], m == "model" and artifact.kind == "tcn2out") for m in METHODS}
        for pid, by_method in sorted(per_participant.items())
    }
    for pid, by_method in participants.items():
        for m, entry in by_method.items():
            entry["push_off"] = {k: summarize_peak_rows(v) for k, v in push_off[pid][m].items()}
            entry["push_off_rows"] = push_off[pid][m]
    summary = {}
    for m in METHODS:
        flats = [_flat(p[m]) for p in participants.values() if p[m]["n_samples"]]
        summary[m] = summarize_folds(flats) if flats else {}
    overlap = overlap_check(artifact, trials, data_dir)
    verdict = _verdict(summary)
    warnings = [overlap["message"]] if "message" in overlap else []
    if not verdict["beats_phase_template"]:
        warnings.append(verdict["message"])
    if stored_template is None:
        warnings.append(
            "the model carries no phase template of its training data; phase_template is the normative curve at each trial's speed"
        )
    return json_ready(
        {
            "model_id": artifact.model_id,
            "data": str(data_dir),
            "cohorts": list(cohorts) if cohorts else "all",
            "target": target,
            "lead_ms": lead * 1000.0 / channels.SAMPLE_RATE_HZ,
            "encoder": {"source": encoder, "meaning": ENCODER_CONFIGURATIONS[encoder]},
            "methods": list(METHODS),
            "phase_template": {
                "from": "model's training data" if stored_template else "normative fallback",
                "source": stored_template.source
                if stored_template
                else "normative ankle moment (Schwartz 2008) at each trial's median treadmill speed "
                f"({min(fallback_speeds_mps):.2f}-{max(fallback_speeds_mps):.2f} m/s)",
            },
            "trials": rows,
            "participants": participants,
            "summary": summary,
            "verdict": verdict,
            "overlap": overlap,
            "warnings": warnings,
            "confidence": _confidence_report(engine, confidence_parts),
        }
    )


def _confidence_report(engine: Any, parts: Sequence[StrideSummary]) -> dict[str, Any]:
    """Separation of large and small model errors by the run-time confidence: pooled scored samples
    (the per-sample measures) and whole strides (:func:`estimator.evaluation.stride_confidence.stride_separation`)."""
    if not engine.has_confidence:
        return {
            "available": False,
            "message": "the model carries no confidence statistics (exostride model attach-confidence)",
        }
    return {"representation": engine.confidence_representation, **stride_separation(parts)}


def _verdict(summary: Mapping[str, Mapping[str, Mapping[str, float]]]) -> dict[str, Any]:
    """Whether the model's mean R² over participants beats the phase template's."""
    model_r2 = summary["model"].get("r2", {}).get("mean")
    template_r2 = summary["phase_template"].get("r2", {}).get("mean")
    if model_r2 is None or template_r2 is None:
        return {
            "beats_phase_template": False,
            "delta_r2": None,
            "message": "R² undefined: cannot compare the model with phase_template",
        }
    delta = model_r2 - template_r2
    beats = bool(delta > 0.0)
    message = (
        f"the model beats phase_template: mean R² {model_r2:.3f} vs {template_r2:.3f} (Δ {delta:+.3f})"
        if beats
        else f"the model does NOT beat phase_template: mean R² {model_r2:.3f} vs {template_r2:.3f} (Δ {delta:+.3f}); not worth shipping on this data"
    )
    return {"beats_phase_template": beats, "delta_r2": delta, "message": message}


def _cell(entry: Mapping[str, Any] | None, digits: int = 3) -> str:
    if not entry:
        return "—"
    if "mean" in entry:
        mean, sd = entry["mean"], entry["sd"]
        return "—" if mean is None else f"{mean:.{digits}f}±{sd:.{digits}f}"
    return "—"


def format_evaluation(report: Mapping[str, Any]) -> str:
    """A compact text table: per participant and overall, each method on its own line."""

    def num(value: Any, digits: int = 3) -> str:
        return "—" if value is None else f"{value:.{digits}f}"

    def peak(entry: Mapping[str, Any], name: str, digits: int) -> str:
        raw, deliv = entry["peaks"]["raw"][name]["mean"], entry["peaks"]["delivered"][name]["mean"]
        return f"{num(raw, digits)}/{num(deliv, digits)}"

    head = (
        f"{'':<14}{'method':<16}{'R²':>7}{'RMSE':>7}{'MAE':>7}{'RMSEst':>7}{'RMSEsw':>7}{'st.acc':>7}"
        f"{'|DF| raw/del':>14}{'|PF| raw/del':>14}{'DF t raw/del':>14}{'PF t raw/del':>14}"
    )
    cohorts = report["cohorts"] if isinstance(report["cohorts"], str) else ", ".join(report["cohorts"])
    lines = [
        f"model {report['model_id']} on {report['data']} ({cohorts}); target {report['target']}, lead {report['lead_ms']:.0f} ms",
        f"encoder: {report['encoder']['source']} ({report['encoder']['meaning']})",
        f"phase_template: {report['phase_template']['from']} — {report['phase_template']['source']}",
        "peak errors: mean |error|, raw estimate / delivered (7 Hz loop filter); magnitudes Nm/kg, timings % gait cycle",
        "",
        head,
    ]
    for pid, by_method in report["participants"].items():
        for i, m in enumerate(METHODS):
            e = by_method[m]
            lines.append(
                f"{pid if i == 0 else '':<14}{m:<16}{num(e.get('r2')):>7}{num(e.get('rmse')):>7}{num(e.get('mae')):>7}"
                f"{num(e.get('rmse_stance')):>7}{num(e.get('rmse_swing')):>7}{num(e.get('stance_accuracy')):>7}"
                f"{peak(e, 'df_magnitude_error', 2):>14}{peak(e, 'pf_magnitude_error', 2):>14}"
                f"{peak(e, 'df_timing_error', 1):>14}{peak(e, 'pf_timing_error', 1):>14}"
            )
    lines += ["", "push-off on covered stance phases (model; mean |error| raw/delivered, n stances):"]
    for pid, by_method in report["participants"].items():
        po = by_method["model"].get("push_off")
        if not po:
            continue
        raw, dlv = po["raw"], po["delivered"]
        lines.append(
            f"  {pid:<14}PF magnitude {num(raw['pf_magnitude_error']['mean_abs'], 2)}/"
            f"{num(dlv['pf_magnitude_error']['mean_abs'], 2)} Nm/kg, PF timing "
            f"{num(raw['pf_timing_error']['mean_abs'], 1)}/{num(dlv['pf_timing_error']['mean_abs'], 1)} % GC "
            f"(delivered median {num(dlv['pf_timing_error']['median_abs'], 1)}; n {raw['pf_timing_error']['n']})"
        )
    lines += ["", f"mean ± SD over {len(report['participants'])} participant(s):"]
    for m in METHODS:
        s = report["summary"][m]
        lines.append(
            f"  {m:<16}R² {_cell(s.get('r2'))}  RMSE {_cell(s.get('rmse'))}  MAE {_cell(s.get('mae'))}  "
            f"PF timing raw {_cell(s.get('pf_timing_error_raw'), 1)} delivered {_cell(s.get('pf_timing_error_delivered'), 1)} %GC"
        )
    c = report.get("confidence", {})
    if c.get("available"):
        lines += [
            "",
            (
                f"confidence ({c['representation']}): mean {c['mean_confidence']:.2f}, flagged (< {c['low_confidence_below']}) "
                f"{100 * c['flagged_fraction']:.1f} %; AUROC of 1 − confidence for |error| > p75 ({c['error_p75_nm_per_kg']:.3f} "
                f"Nm/kg) {num(c['auroc_p75'])}, > 0.2 Nm/kg {num(c['auroc_0p2'])}; RMSE flagged {num(c['rmse_flagged'])} "
                f"vs confident {num(c['rmse_confident'])} Nm/kg"
            ),
            (
                f"  per stride ({c['n_strides']} strides, {c['bad_strides']} with RMSE > {c['bad_stride_rmse_nm_per_kg']} "
                f"Nm/kg): AUROC {num(c['stride_auroc'])}, Spearman ρ {num(c['stride_spearman'], 2)}, flagged bad "
                f"{num(c['flagged_bad'], 2)} / usable {num(c['flagged_good'], 2)}; AUROC for |error| / stride range "
                f"> p75 {num(c['auroc_norm_p75'])}"
            ),
        ]
    elif c:
        lines += ["", f"confidence: {c['message']}"]
    lines += ["", ("OK: " if report["verdict"]["beats_phase_template"] else "WARNING: ") + report["verdict"]["message"]]
    return "\n".join(lines)
