"""Per-patient calibration: fine-tune a personal model from a base artifact on one participant's bouts.

The base artifact's weights are rebuilt as a torch model (:func:`estimator.training.tcn.model_from_weights`)
and fine-tuned with a small learning rate for a few epochs on the participant's held-in bouts, with
early stopping on a chunk-level validation split of those bouts; one more bout (the user's choice,
the last one by default) is held out and never trained on. The held-out bout is scored before (the
base model) and after (the personal model) beside the ``zero`` and ``phase_template`` baselines, so
the report says whether the model now fits this patient better on data it did not see.

Standardization: the base model's input statistics are kept. The network's weights are tuned to
inputs z-scored with them; refitting them on two minutes of one person would move every input at
once and make the first fine-tuning steps undo that shift instead of adapting to the patient. A
patient whose inputs lie far outside the base statistics shows it in the run-time confidence, which
the personal artifact recomputes on the patient's held-in data.

Torch is imported inside the training path only; scoring and provenance need numpy alone.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from estimator.evaluation.baselines import PhaseTemplate, baseline_estimates
from estimator.evaluation.evaluate import json_ready, model_target
from estimator.evaluation.metrics import torque_metrics
from estimator.runtime.artifact import ModelArtifact
from estimator.runtime.delivery import delivered_estimate

ProgressCallback = Callable[[float, str], None]
CancelFlag = Callable[[], bool]
# Share of the progress bar spent before training (base model scoring) and after it (scoring, artifact).
_PROGRESS_BEFORE, _PROGRESS_AFTER = 0.05, 0.95
# Comparisons on the held-out bout: the headline measures of the before/after table.
HEADLINE_MEASURES: tuple[str, ...] = (
    "r2",
    "rmse",
    "pf_timing_error",
    "df_timing_error",
    "pf_magnitude_error",
    "df_magnitude_error",
)


class CalibrationCancelled(Exception):
    """The cancel flag was set; no personal model was produced."""


@dataclass(frozen=True)
class CalibrationConfig:
    """Fine-tuning settings: a small learning rate, few epochs and early stopping (seeded)."""

    epochs: int = 15
    lr: float = 1e-4
    weight_decay: float = 1e-2
    patience: int = 3
    batch_size: int = 16
    chunk_len: int = 128
    val_fraction: float = 0.2
    seed: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if self.patience < 1:
            raise ValueError(f"patience must be >= 1 epoch, got {self.patience}")
        if self.batch_size < 1:
            raise ValueError(f"batch size must be >= 1, got {self.batch_size}")
        if not (math.isfinite(self.lr) and 0.0 < self.lr <= 1e-2):
            raise ValueError(f"learning rate must be in (0, 0.01] for fine-tuning, got {self.lr}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"validation fraction must be in (0, 1), got {self.val_fraction}")
        if self.weight_decay < 0.0:
            raise ValueError(f"weight decay must be >= 0, got {self.weight_decay}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class CalibrationResult:
    """The personal artifact and the held-out comparison (JSON-ready ``report``)."""

    artifact: ModelArtifact
    report: dict[str, Any]
    history: list[dict[str, float]] = field(default_factory=list)


def fitted_from_artifact(artifact: ModelArtifact) -> Any:
    """The artifact as a :class:`estimator.training.trainer.FittedModel` (torch), ready to fine-tune or score."""
    from estimator.training.tcn import TCNConfig, model_from_weights
    from estimator.training.trainer import FittedModel, TrainResult

    model = model_from_weights(TCNConfig.from_dict(dict(artifact.hyperparameters)), artifact.weights)
    target, lead = model_target(artifact)
    trained_on = [(e["participant_id"], e["trial_id"], e["sha256"]) for e in artifact.training_trials]
    result = TrainResult(model, int(artifact.provenance.get("best_epoch", 0) or 0), math.nan)
    return FittedModel(
        model,
        artifact.standardizer,
        artifact.input_set,
        result,
        trained_on,
        target=target,
        lead_samples=lead,
        ignored_channels=tuple(artifact.provenance.get("ignored_channels", []) or ()),
        augment=artifact.provenance.get("augment"),
        reference_height_m=artifact.reference_height_m,
    )


def split_bouts(trials: Sequence[Any], held_out: str | None) -> tuple[list[Any], Any]:
    """(held-in bouts, held-out bout) of one participant; ``held_out`` None: the last bout."""
    if len(trials) < 2:
        raise ValueError(f"calibration needs at least 2 bouts (one held out), got {len(trials)}")
    participants = sorted({t.participant_id for t in trials})
    if len(participants) != 1:
        raise ValueError(f"calibration is for one participant, got bouts of {', '.join(participants)}")
    ids = [t.trial_id for t in trials]
    if len(set(ids)) != len(ids):
        raise ValueError(f"bout ids must be unique, got {ids}")
    chosen = ids[-1] if held_out is None else held_out
    if chosen not in ids:
        raise ValueError(f"held-out bout {chosen!r} is not one of the bouts {ids}")
    return [t for t in trials if t.trial_id != chosen], next(t for t in trials if t.trial_id == chosen)


def _method_scores(
    estimate: np.ndarray, p_stance: np.ndarray | None, trial: Any, target: str, lead: int, first: int
) -> dict[str, Any]:
    """Sample metrics (on the model's target) and raw/delivered peak errors of one estimate of ``trial``."""
    from estimator.data.loaded_trials import targets_of
    from estimator.evaluation.report import peak_error_report

    truth, stance, valid = targets_of(trial.prepared, target, lead)
    truth_now, _, valid_now = targets_of(trial.prepared, target, 0)
    scored = valid & (np.arange(len(truth)) >= first)
    scored_now = valid_now & (np.arange(len(truth)) >= first)
    if not scored.any():
        raise ValueError(f"held-out bout {trial.trial_id!r} has no valid ground truth past the receptive field")
    out: dict[str, Any] = {"n_samples": int(scored.sum())}
    out.update(torque_metrics(truth, estimate, stance, p_stance, valid=scored))
    report = peak_error_report(
        trial.prepared.time_s, truth_now, estimate, stance, valid=scored_now, delivered=delivered_estimate(estimate)
    )
    out["n_strides"] = report["n_strides"]
    out["peaks"] = {"raw": report["peaks"], "delivered": report["delivered"]["peaks"]}
    return out


def held_out_scores(fitted: Any, trial: Any, template: PhaseTemplate | None) -> dict[str, Any]:
    """A fitted model and the baselines on one held-out bout: ``{"model": …, "zero": …, "phase_template": …}``."""
    from estimator.training.trainer import predict_trials

    pr = predict_trials(fitted, [trial])
    whole = pr.per_trial[0]
    first = whole.start
    torque, stance = whole.estimate_nm_per_kg, whole.stance
    p_stance = None
    if fitted.model.config.has_stance_head:
        p_stance = np.full(len(torque), np.nan)
        p_stance[first:] = pr.p_stance
    scores = {"model": _method_scores(torque, p_stance, trial, fitted.target, fitted.lead_samples, first)}
    if template is not None:
        for name, est in baseline_estimates(template, trial.prepared.time_s, stance).items():
            scores[name] = _method_scores(est, None, trial, fitted.target, fitted.lead_samples, first)
    return scores


def headline(scores: Mapping[str, Any]) -> dict[str, float | None]:
    """The before/after table's numbers of one method: R², RMSE and mean |peak errors| (raw and delivered)."""
    out: dict[str, float | None] = {"r2": scores.get("r2"), "rmse": scores.get("rmse")}
    for block, peaks in scores["peaks"].items():
        for name in HEADLINE_MEASURES[2:]:
            out[f"{name}_{block}"] = peaks[name]["mean"]
    return out


def _fine_tune(
    fitted: Any,
    held_in: Sequence[Any],
    config: CalibrationConfig,
    progress: ProgressCallback,
    cancel: CancelFlag,
) -> tuple[Any, list[dict[str, float]], int, float, float, int]:
    """AdamW on the held-in bouts' chunks with early stopping; checks ``cancel`` between batches.

    Returns (model, history, best epoch, best validation MSE, wall time s, training windows).
    """
    import torch

    from estimator.data.loaded_trials import channel_names, size_normalized
    from estimator.data.windows import make_chunks
    from estimator.training.device import seed_everything
    from estimator.training.losses import BatchSource, EMALossBalancer, mean_task_losses, task_losses
    from estimator.training.trainer import standardize_chunks, to_sequences, zero_input_weights

    names = channel_names(fitted.input_set)
    ignored = [names.index(c) for c in fitted.ignored_channels if c in names]
    raw = make_chunks(
        to_sequences(
            size_normalized(held_in, fitted.reference_height_m),
            None,
            fitted.input_set,
            fitted.target,
            fitted.lead_samples,
        ),
        config.chunk_len,
        fitted.model.receptive_field,
    )
    if len(raw) < 2:
        raise ValueError(f"the held-in bouts give {len(raw)} training chunk(s); record more walking (at least ~10 s)")
    train_raw, val_raw = raw.split(config.val_fraction, np.random.default_rng(config.seed))
    rng = seed_everything(config.seed)
    model = copy.deepcopy(fitted.model).cpu().train()
    device = torch.device("cpu")
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    balancer = EMALossBalancer() if model.config.has_stance_head else None
    train_src = BatchSource(
        standardize_chunks(train_raw, fitted.standardizer, ignored), "sequence", config.batch_size, device
    )
    val_src = BatchSource(
        standardize_chunks(val_raw, fitted.standardizer, ignored), "sequence", config.batch_size, device
    )
    start = time.perf_counter()
    best_val = mean_task_losses(model, val_src)[0]  # epoch 0: the base model itself
    best_state, best_epoch, stale = copy.deepcopy(model.state_dict()), 0, 0
    history: list[dict[str, float]] = [{"epoch": 0, "train_mse": math.nan, "val_mse": best_val}]
    span = _PROGRESS_AFTER - _PROGRESS_BEFORE
    n_batches = len(train_src)
    for epoch in range(1, config.epochs + 1):
        running = 0.0
        for i, batch in enumerate(train_src.batches(rng)):
            if cancel():
                raise CalibrationCancelled("calibration cancelled")
            losses = task_losses(model, batch)
            loss = balancer(losses) if balancer is not None else losses[0]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            running += float(losses[0].detach())
            done = (epoch - 1 + (i + 1) / n_batches) / config.epochs
            progress(_PROGRESS_BEFORE + span * done, f"epoch {epoch}/{config.epochs}, batch {i + 1}/{n_batches}")
        val = mean_task_losses(model, val_src)[0]
        history.append({"epoch": epoch, "train_mse": running / max(n_batches, 1), "val_mse": val})
        if val < best_val:
            best_val, best_epoch, stale = val, epoch, 0
            best_state = copy.deepcopy(model.state_dict())
        else:
            stale += 1
            if stale >= config.patience:
                progress(
                    _PROGRESS_BEFORE + span * epoch / config.epochs,
                    f"early stop after epoch {epoch} (best {best_epoch})",
                )
                break
    model.load_state_dict(best_state)
    zero_input_weights(model, ignored)
    model.eval()
    return model, history, best_epoch, best_val, time.perf_counter() - start, train_src.n_windows


def calibrate(
    base: ModelArtifact,
    trials: Sequence[Any],
    held_out: str | None = None,
    config: CalibrationConfig | None = None,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> CalibrationResult:
    """Fine-tune ``base`` on one participant's bouts (:class:`estimator.data.loaded_trials.LoadedTrial`, one per
    bout, ``trial_id`` = bout id) and compare base and personal model on the held-out bout.

    ``progress(fraction, message)`` is called as work advances; ``cancel()`` is checked between
    batches and raises :class:`CalibrationCancelled`. ``provenance`` adds entries (e.g. session ids)
    to the personal artifact's provenance.
    """
    from estimator.training.export import to_artifact
    from estimator.training.trainer import FittedModel, TrainResult

    config = config or CalibrationConfig()
    report_progress: ProgressCallback = progress or (lambda _f, _m: None)
    is_cancelled: CancelFlag = cancel or (lambda: False)
    held_in, test = split_bouts(trials, held_out)
    participant = test.participant_id
    started = time.perf_counter()
    report_progress(0.0, f"scoring the base model on held-out bout {test.trial_id}")
    base_fitted = fitted_from_artifact(base)
    stored = base.baselines.get("phase_template")
    base_template = PhaseTemplate.from_dict(stored) if stored else None
    if base_template is None:
        speed = test.speed_mps if math.isfinite(test.speed_mps) else 1.0
        base_template = PhaseTemplate.normative(speed)
    before = held_out_scores(base_fitted, test, base_template)
    report_progress(_PROGRESS_BEFORE, f"fine-tuning on {len(held_in)} bout(s) of {participant}")
    model, history, best_epoch, best_val, wall_s, n_windows = _fine_tune(
        base_fitted, held_in, config, report_progress, is_cancelled
    )
    personal = FittedModel(
        model,
        base_fitted.standardizer,
        base_fitted.input_set,
        TrainResult(model, best_epoch, best_val, history, wall_s, n_windows),
        base_fitted.trained_on + [(t.participant_id, t.trial_id, t.file_sha256) for t in held_in],
        target=base_fitted.target,
        lead_samples=base_fitted.lead_samples,
        ignored_channels=base_fitted.ignored_channels,
        augment=base_fitted.augment,
        reference_height_m=base_fitted.reference_height_m,
    )
    if is_cancelled():
        raise CalibrationCancelled("calibration cancelled")
    report_progress(_PROGRESS_AFTER, f"scoring the personal model on held-out bout {test.trial_id}")
    # The personal template: this patient's own mean gait-cycle curve, the honest comparator.
    from estimator.evaluation.evaluate import fit_phase_template

    personal_template = fit_phase_template(held_in, personal.target, personal.lead_samples)
    after = held_out_scores(personal, test, personal_template)
    report = json_ready(
        {
            "participant_id": participant,
            "base_model_id": base.model_id,
            "held_out": test.trial_id,
            "held_in": [t.trial_id for t in held_in],
            "config": config.to_dict(),
            "standardizer": "base model's (kept)",
            "best_epoch": best_epoch,
            "epochs_run": len(history) - 1,
            "before": before,
            "after": after,
            "table": {
                "base_model": headline(before["model"]),
                "personal_model": headline(after["model"]),
                "zero": headline(before["zero"]),
                "phase_template_base": headline(before["phase_template"]),
                "phase_template_personal": headline(after["phase_template"]),
            },
            "phase_template_base_source": base_template.source,
            "phase_template_personal_source": personal_template.source,
            "beats_personal_template": bool(
                (after["model"].get("r2") or -math.inf) > (after["phase_template"].get("r2") or -math.inf)
            ),
            "improved_r2": bool((after["model"].get("r2") or -math.inf) > (before["model"].get("r2") or -math.inf)),
            "wall_time_s": round(time.perf_counter() - started, 2),
        }
    )
    artifact = to_artifact(
        personal,
        {"held_out": report["table"]["personal_model"], "held_out_before": report["table"]["base_model"]},
        {
            "protocol": f"per-patient calibration of {base.model_id} on {len(held_in)} bout(s), bout {test.trial_id} held out",
            "calibration": {
                "base_model_id": base.model_id,
                "participant_id": participant,
                "held_out_bout": test.trial_id,
                "held_out_sha256": test.file_sha256,
                "held_in_bouts": [t.trial_id for t in held_in],
                "config": config.to_dict(),
                "metrics_before": report["table"]["base_model"],
                "metrics_after": report["table"]["personal_model"],
                "history": json_ready(history),
            },
            "participant_id": participant,
            **dict(provenance or {}),
        },
        template_trials=held_in,
    )
    stamp = artifact.created_utc.replace("-", "").replace(":", "")[:15]
    artifact.model_id = f"{artifact.kind}-personal-{participant}-{artifact.fingerprint[:8]}-{stamp}"[:128]
    report["model_id"] = artifact.model_id
    report["wall_time_s"] = round(time.perf_counter() - started, 2)
    report_progress(1.0, "done")
    return CalibrationResult(artifact, report, history)


def format_calibration(report: Mapping[str, Any]) -> str:
    """The before/after table as text: one line per method, R², RMSE and mean |peak errors| raw/delivered."""

    def num(value: Any, digits: int) -> str:
        return "—" if value is None else f"{value:.{digits}f}"

    lines = [
        (
            f"{report['participant_id']}: {report['base_model_id']} → {report.get('model_id', '?')}, "
            f"held-out bout {report['held_out']} ({len(report['held_in'])} bouts trained on), {report['wall_time_s']:.1f} s"
        ),
        f"{'method':<24}{'R²':>7}{'RMSE':>7}{'PF t raw/del':>15}{'DF t raw/del':>15}{'|PF| raw/del':>15}{'|DF| raw/del':>15}",
    ]
    for name, row in report["table"].items():
        cells = [
            f"{num(row[f'{m}_raw'], d)}/{num(row[f'{m}_delivered'], d)}"
            for m, d in (
                ("pf_timing_error", 1),
                ("df_timing_error", 1),
                ("pf_magnitude_error", 3),
                ("df_magnitude_error", 3),
            )
        ]
        lines.append(f"{name:<24}{num(row['r2'], 3):>7}{num(row['rmse'], 3):>7}" + "".join(f"{c:>15}" for c in cells))
    lines.append("timings: mean |error| in % gait cycle; magnitudes in Nm/kg; delivered = after the loop's 7 Hz filter")
    return "\n".join(lines)
