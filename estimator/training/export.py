"""A fitted torch model as the torch-free model artifact the loop loads: weights, standardizer,
provenance, the phase-template baseline and the run-time confidence statistics.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from estimator.data.loaded_trials import LoadedTrial, channel_names, participants_of
from estimator.evaluation.evaluate import fit_phase_template
from estimator.runtime import channels
from estimator.runtime.artifact import ModelArtifact, data_fingerprint, training_trial_entries
from estimator.training.confidence_fit import fit_confidence
from estimator.training.tcn import state_to_numpy
from estimator.training.trainer import FittedModel


def to_artifact(
    fitted: FittedModel,
    metrics: dict[str, Any],
    provenance: dict[str, Any],
    template_trials: Sequence[LoadedTrial] | None = None,
) -> Any:
    """The torch-free artifact of a fitted model, with per-trial fingerprints of its
    training data and, given ``template_trials`` (the trials it was last trained on), the
    phase-template baseline of their targets and the run-time confidence statistics of their inputs."""

    names = channel_names(fitted.input_set)
    hp = fitted.model.config.to_dict()
    artifact = ModelArtifact(
        kind=fitted.model.config.kind,
        hyperparameters=hp,
        channels=tuple(names),
        standardizer=fitted.standardizer,
        weights=state_to_numpy(fitted.model),
        fingerprint=data_fingerprint(fitted.trained_on),
        metrics=metrics,
        provenance={
            "best_epoch": fitted.result.best_epoch,
            "best_val_mse": fitted.result.best_val_mse,
            "train_windows": fitted.result.n_train_windows,
            "train_wall_time_s": round(fitted.result.wall_time_s, 1),
            "participants": sorted({p for p, _, _ in fitted.trained_on}),
            "target": fitted.target,
            "lead_ms": fitted.lead_samples * 1000.0 / channels.SAMPLE_RATE_HZ,
            "ignored_channels": list(fitted.ignored_channels),
            "augment": fitted.augment,
            "reference_height_m": fitted.reference_height_m,
            **provenance,
        },
        training_trials=training_trial_entries(fitted.trained_on),
        baselines={}
        if template_trials is None
        else {"phase_template": fit_phase_template(template_trials, fitted.target, fitted.lead_samples).to_dict()},
    )
    if template_trials:
        source = f"{len(template_trials)} training trials of {', '.join(participants_of(template_trials))}"
        artifact.confidence = fit_confidence(
            artifact, [t.inputs(fitted.input_set) for t in template_trials], source=source
        ).to_dict()
    return artifact
