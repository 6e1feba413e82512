"""`exostride reproduce real`: does a model trained on the simulator estimate the moment of real walking?

Leave one real participant out. For every training recipe (:data:`REAL_VARIANTS`):

1. *sim*: one model trained on every simulated trial (Unimpaired and Post-stroke, random 90/10
   chunk split), shared by all folds. It has never seen real data.
2. *sim + real*: per fold, that model fine-tuned on the other real participant(s) (all weights,
   the simulator's standardizer kept, ``finetune_epochs``), then tested on the held-out one.

Each model is scored through the streaming engine with :func:`estimator.evaluation.evaluate.evaluate_model`
beside the ``zero`` and ``phase_template`` baselines on the same valid samples (gt_valid = 1, past
the receptive field). The phase template is the mean gait-cycle curve of the fold's training data
(simulated trials and held-in real participants; overground trials add only the strides whose
ground truth is valid from heel strike to heel strike). Peak timing errors are those of the
delivered estimate (the loop's 7 Hz filter), against the moment at the same instant.

Choosing a recipe without looking at the test participant: for each fold the recipe whose *sim*
model scores the best R² on the fold's held-in real participant(s) is the fold's ``selected``
recipe; its held-out result is reported as such.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from estimator.data.augment import AugmentConfig
from estimator.data.loaded_trials import LoadedTrial, load_trials, participants_of
from estimator.studies.reproduce import ReproduceSettings, _data_summary
from estimator.training.export import to_artifact
from estimator.training.trainer import FittedModel, fit

# name → TrainConfig overrides. Each is one simulator training; the order is the table's.
REAL_VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {},
    "augment": {"augment": AugmentConfig()},
    "sagittal": {"inputs": "sagittal"},
    "augment_sagittal": {"augment": AugmentConfig(), "inputs": "sagittal"},
    "augment_sagittal_imu": {"augment": AugmentConfig(), "inputs": "sagittal_imu"},
    "augment_sagittal_lead30": {"augment": AugmentConfig(), "inputs": "sagittal", "lead_ms": 30.0},
    "augment_sagittal_biological": {"augment": AugmentConfig(), "inputs": "sagittal", "target": "biological"},
    "augment_sagittal_biological_lead30": {
        "augment": AugmentConfig(),
        "inputs": "sagittal",
        "target": "biological",
        "lead_ms": 30.0,
    },
}
STAGES: tuple[str, ...] = ("sim", "sim_real")
METHODS: tuple[str, ...] = ("model", "zero", "phase_template")


def parse_variants(spec: str | None) -> list[str]:
    """``None``/``all`` → every variant, else a comma list of :data:`REAL_VARIANTS` names."""
    if spec is None or spec.strip() == "all":
        return list(REAL_VARIANTS)
    names = [n.strip() for n in spec.split(",") if n.strip()]
    unknown = [n for n in names if n not in REAL_VARIANTS]
    if unknown or not names:
        raise ValueError(
            f"unknown variant(s) {', '.join(unknown) or '(none)'}; expected some of {', '.join(REAL_VARIANTS)}"
        )
    return names


def _entry(report: dict[str, Any], participant_id: str) -> dict[str, Any]:
    """The held-out participant's figures: per method R², RMSE, MAE and delivered peak timing errors."""
    by_method = report["participants"][participant_id]
    out: dict[str, Any] = {}
    for method in METHODS:
        e = by_method[method]
        delivered = e["peaks"]["delivered"]
        out[method] = {
            **{
                k: e.get(k)
                for k in ("r2", "rmse", "mae", "rmse_stance", "rmse_swing", "stance_accuracy", "n_samples", "n_strides")
            },
            "pf_timing_error_delivered": delivered["pf_timing_error"]["mean"],
            "df_timing_error_delivered": delivered["df_timing_error"]["mean"],
            "pf_magnitude_error_delivered": delivered["pf_magnitude_error"]["mean"],
            "push_off": e.get("push_off"),
            "push_off_rows": e.get("push_off_rows"),
        }
    return out


def _light_artifact(
    fitted: FittedModel, metrics: dict[str, Any], provenance: dict[str, Any], template_trials: Sequence[LoadedTrial]
) -> Any:
    """An artifact with the phase template of ``template_trials`` but no run-time confidence
    statistics (their fit costs more than the whole evaluation; the shipped models carry them)."""
    from estimator.evaluation.evaluate import fit_phase_template

    artifact = to_artifact(fitted, metrics=metrics, provenance=provenance)
    artifact.baselines = {
        "phase_template": fit_phase_template(template_trials, fitted.target, fitted.lead_samples).to_dict()
    }
    return artifact


def _score(fitted: FittedModel, real_dir: str | Path, template_trials: Sequence[LoadedTrial]) -> dict[str, Any]:
    """Every real participant's figures for one model (streaming engine, both baselines)."""
    from estimator.evaluation.evaluate import evaluate_model

    report = evaluate_model(_light_artifact(fitted, {}, {}, template_trials), real_dir)
    return {pid: _entry(report, pid) for pid in report["participants"]}


def run_real(
    sim_dir: str | Path,
    real_dir: str | Path,
    out_dir: str | Path,
    settings: ReproduceSettings,
    variants: Sequence[str] | None = None,
    finetune_epochs: int = 20,
    kind: str = "tcn2out",
    command: str = "",
) -> dict[str, Any]:
    """Run the real-data evaluation; writes real.json and real.md into ``out_dir``.

    Every recipe's models go to ``out_dir/models``: ``<recipe>.sim.npz`` (simulator only, held out
    from every real participant) and ``<recipe>.sim_real.npz`` (then fine-tuned on every real
    participant), each with its real-data figures as metrics. The ``sim`` models carry the
    run-time confidence statistics of their simulated training inputs, the ``sim_real`` ones do not.
    """
    started = time.perf_counter()
    names = list(variants or REAL_VARIANTS)
    if finetune_epochs < 1:
        raise ValueError(f"fine-tuning epochs must be >= 1, got {finetune_epochs}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim = load_trials(sim_dir, progress=settings.progress)
    real = load_trials(real_dir, progress=settings.progress)
    real_ids = participants_of(real)
    if len(real_ids) < 2:
        raise ValueError(
            f"{real_dir}: leave-one-participant-out needs at least 2 real participants, found {len(real_ids)}"
        )
    if set(real_ids) & set(participants_of(sim)):
        raise ValueError(
            f"participant ids {sorted(set(real_ids) & set(participants_of(sim)))} appear in both the simulated and the real data"
        )
    results: dict[str, Any] = {}
    timings: dict[str, float] = {}
    for name in names:
        cfg = replace(settings.train, progress=settings.progress, **REAL_VARIANTS[name])
        tcn = settings.tcn(kind)
        t0 = time.perf_counter()
        sim_model = fit(tcn, sim, cfg, desc=f"{name}: simulator")
        timings[f"{name}_sim_s"] = time.perf_counter() - t0
        entry: dict[str, Any] = {"train": cfg.to_dict(), "sim_best_epoch": sim_model.result.best_epoch, "folds": {}}
        for test_id in real_ids:
            held_in = [t for t in real if t.participant_id != test_id]
            fold: dict[str, Any] = {"held_in": participants_of(held_in)}
            sim_scores = _score(sim_model, real_dir, [*sim, *held_in])
            fold["sim"] = sim_scores[test_id]
            # The simulator model on the held-in participant(s): the figure recipes are chosen by.
            fold["sim_on_held_in"] = [sim_scores[h]["model"]["r2"] for h in fold["held_in"]]
            t0 = time.perf_counter()
            tuned = fit(
                tcn,
                held_in,
                replace(cfg, epochs=finetune_epochs),
                init=sim_model,
                desc=f"{name}: fine-tune, {test_id} out",
            )
            timings[f"{name}_finetune_{test_id}_s"] = time.perf_counter() - t0
            fold["sim_real"] = _score(tuned, real_dir, [*sim, *held_in])[test_id]
            entry["folds"][test_id] = fold
        t0 = time.perf_counter()
        all_real = fit(
            tcn, real, replace(cfg, epochs=finetune_epochs), init=sim_model, desc=f"{name}: fine-tune, all real"
        )
        timings[f"{name}_finetune_all_s"] = time.perf_counter() - t0
        entry["models"] = {}
        for stage, fitted, protocol in (
            ("sim", sim_model, "every simulated trial (Unimpaired and Post-stroke), random 90/10 chunk split"),
            ("sim_real", all_real, "the sim model, fine-tuned on every real participant (random 90/10 chunk split)"),
        ):
            provenance = {"command": command, "recipe": name, "stage": stage, "protocol": protocol}
            if stage == "sim":  # the candidate default model: with confidence statistics
                metrics = {"real_held_out": {pid: f["sim"] for pid, f in entry["folds"].items()}}
                artifact = to_artifact(fitted, metrics, provenance, template_trials=sim)
            else:
                metrics = {"real_lopo": {pid: f["sim_real"] for pid, f in entry["folds"].items()}}
                artifact = _light_artifact(fitted, metrics, provenance, [*sim, *real])
            path = artifact.save(out / "models" / f"{name}.{stage}.npz")
            entry["models"][stage] = {"path": str(path), "model_id": artifact.model_id}
        results[name] = entry
        _write_json(out / "real.partial.json", {"variants": results})
    selected = {}
    for test_id in real_ids:
        best = max(names, key=lambda n: _mean(results[n]["folds"][test_id]["sim_on_held_in"]))
        selected[test_id] = {"variant": best, **{s: results[best]["folds"][test_id][s] for s in STAGES}}
    timings["total_s"] = time.perf_counter() - started
    table = {
        "table": "real",
        "sim": {"dir": str(sim_dir), **_data_summary(sim)},
        "real": {"dir": str(real_dir), "participants": real_ids, "trials": len(real), **_data_summary(real)},
        "settings": {**settings.describe(), "finetune_epochs": finetune_epochs, "kind": kind},
        "variants": results,
        "selected": selected,
        "wall_time_s": {k: round(v, 1) for k, v in timings.items()},
        "command": command,
    }
    _write_json(out / "real.json", table)
    (out / "real.partial.json").unlink(missing_ok=True)
    (out / "real.md").write_text(real_markdown(table), encoding="utf-8")
    return table


def _mean(values: Sequence[float | None]) -> float:
    finite = [v for v in values if v is not None]
    return sum(finite) / len(finite) if finite else float("-inf")


def _write_json(path: Path, obj: Any) -> None:
    from estimator.evaluation.evaluate import json_ready

    path.write_text(json.dumps(json_ready(obj), indent=2) + "\n", encoding="utf-8")


def _num(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def real_markdown(table: dict[str, Any]) -> str:
    """One row per recipe, stage and held-out participant: R² of the model and of each baseline."""
    lines = [
        (
            "| recipe | trained on | held out | R² model | R² phase_template | R² zero | RMSE model | RMSE phase_template | "
            "PF / DF timing, delivered (% GC): model | phase_template |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    stage_label = {"sim": "simulator", "sim_real": "simulator + other real"}
    for name, entry in table["variants"].items():
        for stage in STAGES:
            for pid, fold in entry["folds"].items():
                e = fold[stage]
                m, pt = e["model"], e["phase_template"]
                lines.append(
                    f"| {name} | {stage_label[stage]} | {pid} | {_num(m['r2'])} | {_num(pt['r2'])} | "
                    f"{_num(e['zero']['r2'])} | {_num(m['rmse'], 3)} | {_num(pt['rmse'], 3)} | "
                    f"{_num(m['pf_timing_error_delivered'], 1)} / {_num(m['df_timing_error_delivered'], 1)} | "
                    f"{_num(pt['pf_timing_error_delivered'], 1)} / {_num(pt['df_timing_error_delivered'], 1)} |"
                )
    lines += ["", "Recipe chosen per fold by the simulator model's R² on the held-in real participant(s):", ""]
    for pid, sel in table["selected"].items():
        lines.append(
            f"- held out {pid}: **{sel['variant']}**; R² {_num(sel['sim_real']['model']['r2'])} (simulator + other real), "
            f"{_num(sel['sim']['model']['r2'])} (simulator only); phase_template {_num(sel['sim_real']['phase_template']['r2'])}."
        )
    s = table["sim"]
    note = (
        f"Simulator: {s['unimpaired']['trials']} unimpaired trials ({s['unimpaired']['duration_min']} min), "
        f"{s['post_stroke']['trials']} post-stroke trials ({s['post_stroke']['duration_min']} min). Real: "
        f"{len(table['real']['participants'])} participants, {table['real']['trials']} trials. Epochs: "
        f"{table['settings']['train']['epochs']} (simulator), {table['settings']['finetune_epochs']} (fine-tuning). "
        f"Wall time: {table['wall_time_s']['total_s']:.0f} s."
    )
    lines += ["", note]
    return "\n".join(lines) + "\n"


# --- Learning from real walking: participant-grouped cross-validation --------------------------

# Encoder configurations every held-out participant is scored in (preprocess.ENCODER_SOURCES).
CV_ENCODERS: tuple[str, ...] = ("recorded", "foot_pitch")
# The estimate as it leaves the model, and as the loop's filter delivers it.
PEAK_KINDS: tuple[str, ...] = ("raw", "delivered")
# A trial whose shank heading spans more than this is a turning trial (reported apart).
TURNING_HEADING_DEG: float = 45.0


def participant_folds(trials: Sequence[LoadedTrial], n_folds: int, masses: dict[str, float]) -> list[list[str]]:
    """Participants dealt into ``n_folds`` folds in order of body mass (so adults and children are spread
    over the folds); every participant is held out exactly once."""
    ids = sorted(participants_of(trials), key=lambda p: (masses[p], p))
    if n_folds < 2 or n_folds > len(ids):
        raise ValueError(f"{len(ids)} real participants cannot form {n_folds} folds (need 2 to {len(ids)})")
    return [ids[k::n_folds] for k in range(n_folds)]


def is_turning(trial: LoadedTrial) -> bool:
    """Whether the walking direction changes within the trial: the shank's heading spans > 45°."""
    import numpy as np

    from estimator.runtime import channels

    yaw = trial.prepared.x_imu27[:, channels.ALL_IMU_CHANNELS.index(channels.imu_column("shank", "angle", "z"))]
    heading = np.unwrap(np.radians(yaw.astype(np.float64)))
    smooth = np.convolve(heading, np.ones(50) / 50.0, mode="valid") if heading.size > 50 else heading
    return bool(np.degrees(smooth.max() - smooth.min()) > TURNING_HEADING_DEG)


def _masses(real_dir: str | Path) -> dict[str, float]:
    from estimator.data.dataset import Dataset
    from estimator.data.loaded_trials import dataset_dirs

    return {p.participant_id: p.body_mass_kg for d in dataset_dirs(real_dir) for p in Dataset(d).participants}


def run_real_cv(
    sim_dir: str | Path,
    real_dir: str | Path,
    out_dir: str | Path,
    settings: ReproduceSettings,
    n_folds: int = 5,
    real_repeat: int = 3,
    seeds: Sequence[int] = (0,),
    exclude: Sequence[str] = (),
    sim_every: int = 1,
    kind: str = "tcn2out",
    command: str = "",
    confidence_epochs: int = 0,
    member_fraction: float = 1.0,
) -> dict[str, Any]:
    """Simulator + real training, validated and scored on real participants it never trained on.

    Per fold and seed: one model trained from scratch on every simulated trial and the held-in real
    participants (each real trial ``real_repeat`` times, augmented afresh each time), with early
    stopping and the checkpoint chosen on the *next* fold's participants (never trained on, never
    tested on in this fold), then scored through the streaming engine on the fold's held-out
    participants in every :data:`CV_ENCODERS` configuration, beside both baselines. ``exclude``
    names real participants left out of training (not of testing); ``sim_every`` = k keeps every k-th
    simulated trial (a cheaper run). ``confidence_epochs`` > 0 also gives each fold model the shipped
    kind of ensemble confidence (members trained that many epochs on the fold's training trials,
    stopped on and calibrated on its validation people; each on ``member_fraction`` of
    the training participants, see :func:`estimator.training.ensemble_fit.train_members`) and scores it on the held-out
    people, per fold and pooled over folds (``confidence``). Writes ``real_cv.json``.
    """
    from estimator.evaluation.evaluate import evaluate_model

    if confidence_epochs < 0:
        raise ValueError(f"confidence epochs must be >= 0, got {confidence_epochs}")
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim = load_trials(sim_dir, progress=settings.progress)[::sim_every]
    real = load_trials(real_dir, progress=settings.progress)
    masses = _masses(real_dir)
    folds = participant_folds(real, n_folds, masses)
    turning = {f"{t.participant_id}/{t.trial_id}": is_turning(t) for t in real}
    tcn = settings.tcn(kind)
    results: dict[str, Any] = {"folds": [], "turning_trials": sorted(k for k, v in turning.items() if v)}
    for k, held_out in enumerate(folds):
        val_ids = folds[(k + 1) % n_folds]
        train_real = [t for t in real if t.participant_id not in held_out and t.participant_id not in exclude]
        for seed in seeds:
            cfg = replace(settings.train, seed=seed, progress=settings.progress, val_participants=tuple(val_ids))
            t0 = time.perf_counter()
            fitted = fit(tcn, [*sim, *train_real * real_repeat], cfg, desc=f"fold {k + 1}/{n_folds}, seed {seed}")
            artifact = _light_artifact(fitted, {}, {"recipe": "cv"}, [*sim, *train_real])
            if confidence_epochs:
                val_real = [t for t in real if t.participant_id in val_ids]
                artifact.confidence = _fold_confidence(
                    artifact,
                    [*sim, *train_real],
                    val_real,
                    val_ids,
                    confidence_epochs,
                    member_fraction,
                    settings.progress,
                )
            artifact.save(out / "models" / f"fold{k}_seed{seed}.npz")
            fold: dict[str, Any] = {
                "fold": k,
                "seed": seed,
                "held_out": held_out,
                "validation": val_ids,
                "best_epoch": fitted.result.best_epoch,
                "history": fitted.result.history,
                "train_s": round(time.perf_counter() - t0, 1),
                "scores": {},
            }
            for encoder in CV_ENCODERS:
                # The confidence is scored in the loop's configuration only; elsewhere its members need not run.
                scored = artifact if encoder == "recorded" else replace(artifact, confidence={})
                report = evaluate_model(scored, real_dir, encoder=encoder, participants=held_out)
                if confidence_epochs and encoder == "recorded":
                    fold["confidence"] = report["confidence"]
                fold["scores"][encoder] = {
                    "participants": {pid: _entry(report, pid) for pid in held_out if pid in report["participants"]},
                    "trials": [
                        {
                            "trial": f"{row['participant_id']}/{row['trial_id']}",
                            "turning": turning[f"{row['participant_id']}/{row['trial_id']}"],
                            **{m: row[m].get("r2") for m in METHODS},
                            "n_samples": row["model"]["n_samples"],
                        }
                        for row in report["trials"]
                        if row["participant_id"] in held_out
                    ],
                }
            results["folds"].append(fold)
            _write_json(out / "real_cv.partial.json", results)
    if confidence_epochs:
        results["confidence"] = pooled_stride_confidence(results["folds"])
    results["push_off"] = pooled_push_off(results["folds"])
    results.update(
        settings={
            **settings.describe(),
            "n_folds": n_folds,
            "real_repeat": real_repeat,
            "seeds": list(seeds),
            "sim_every": sim_every,
            "confidence_epochs": confidence_epochs,
            "member_fraction": member_fraction,
        },
        excluded_from_training=list(exclude),
        wall_time_s=round(time.perf_counter() - started, 1),
        command=command,
    )
    _write_json(out / "real_cv.json", results)
    (out / "real_cv.partial.json").unlink(missing_ok=True)
    return results


def _fold_confidence(
    artifact: Any,
    train_trials: Sequence[LoadedTrial],
    val_trials: Sequence[LoadedTrial],
    val_ids: Sequence[str],
    epochs: int,
    member_fraction: float,
    progress: bool,
) -> dict[str, Any]:
    """The fold model's confidence entry like the shipped one's: training-distance statistics and an
    ensemble (see :func:`run_real_cv`)."""
    from estimator.runtime.confidence_ensemble import ENSEMBLE_KEY
    from estimator.training.confidence_fit import fit_confidence
    from estimator.training.ensemble_fit import calibrate, train_members

    members = train_members(
        artifact,
        [*train_trials, *val_trials],
        epochs=epochs,
        val_participants=val_ids,
        participant_fraction=member_fraction,
        progress=progress,
        source=f"{len(train_trials)} training trials of the fold",
    )
    stats = fit_confidence(artifact, [t.inputs(artifact.input_set) for t in train_trials], source=members.source)
    return {**stats.to_dict(), ENSEMBLE_KEY: calibrate(artifact, members, val_trials).to_dict()}


def pooled_stride_confidence(folds: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The stride-level confidence measures over every fold's held-out strides together."""
    from estimator.evaluation.stride_confidence import stride_measures

    parts = [f["confidence"]["strides"] for f in folds if f.get("confidence", {}).get("strides")]
    conf = [c for part in parts for c in part["confidence"]]
    rmse = [r for part in parts for r in part["rmse_nm_per_kg"]]
    return stride_measures(np.asarray(conf), np.asarray(rmse))


def held_out_push_offs(
    folds: Sequence[Mapping[str, Any]], encoder: str, method: str, kind: str
) -> list[dict[str, float]]:
    """The push-off rows (``kind``: raw or delivered) of ``method`` over every fold's held-out people."""
    return [
        row
        for fold in folds
        for entry in fold["scores"][encoder]["participants"].values()
        for row in (entry[method].get("push_off_rows") or {}).get(kind, [])
    ]


def pooled_push_off(folds: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per encoder configuration and method, the peak errors over every fold's held-out push-offs
    together, raw and delivered (``summarize_peak_rows``: mean and median |error|, bias, count)."""
    from estimator.evaluation.metrics import summarize_peak_rows

    return {
        encoder: {
            method: {kind: summarize_peak_rows(held_out_push_offs(folds, encoder, method, kind)) for kind in PEAK_KINDS}
            for method in METHODS
        }
        for encoder in CV_ENCODERS
    }


def fit_sim_real(
    sim: Sequence[LoadedTrial],
    real: Sequence[LoadedTrial],
    settings: ReproduceSettings,
    val_participants: Sequence[str],
    real_repeat: int = 3,
    kind: str = "tcn2out",
    command: str = "",
) -> Any:
    """The shipped recipe: every simulated trial and the real participants except ``val_participants``
    (each real trial ``real_repeat`` times, augmented afresh), early stopping and checkpoint choice on
    ``val_participants``. Returns the artifact with its phase template and confidence statistics."""
    if not val_participants:
        raise ValueError("the sim + real recipe needs validation participants (real people it does not train on)")
    if real_repeat < 1:
        raise ValueError(f"real_repeat must be >= 1, got {real_repeat}")
    held = set(val_participants)
    train_real = [t for t in real if t.participant_id not in held]
    val_real = [t for t in real if t.participant_id in held]
    cfg = replace(settings.train, val_participants=tuple(val_participants))
    fitted = fit(settings.tcn(kind), [*sim, *train_real * real_repeat, *val_real], cfg, desc="sim + real")
    provenance = {
        "command": command,
        "recipe": "sim_real",
        "stage": "sim_real",
        "protocol": f"every simulated trial and the real participants except {', '.join(val_participants)} (each real "
        f"trial {real_repeat}x, augmented afresh); early stopping on {', '.join(val_participants)}",
        "validation_participants": list(val_participants),
        "real_repeat": real_repeat,
    }
    return to_artifact(
        fitted, {"validation_mse": fitted.result.best_val_mse}, provenance, template_trials=[*sim, *train_real]
    )
