"""Training the members of the ensemble confidence (:mod:`estimator.runtime.confidence_ensemble`; torch).

Each member is a small TCN (same kind, blocks and kernel as the model, fewer channels) trained with
:func:`estimator.training.trainer.fit` on the trials given (the model's training trials), with the model's own
recipe as its provenance records it (target, lead, ignored inputs, augmentation) and a seed of its own,
optionally on its own random share of the training participants. The mapping's ``ratio`` is then the
median over the calibration trials' strides of (the model's stride RMSE) / (the stride's mean member
spread σ), on scored samples (warmed up, ground truth valid); the calibration trials are best people
neither the model nor the members learned from.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from estimator.data.augment import AugmentConfig
from estimator.data.loaded_trials import LoadedTrial, size_normalized, targets_of
from estimator.evaluation.stride_confidence import stride_units
from estimator.runtime import channels
from estimator.runtime.artifact import ModelArtifact
from estimator.runtime.confidence_ensemble import (
    DEFAULT_MEMBER_CHANNELS,
    DEFAULT_MEMBERS,
    EnsembleSpec,
    member_sigma,
    stride_ratio,
)
from estimator.training.tcn import TCNConfig, model_from_weights, state_to_numpy
from estimator.training.trainer import INPUT_MASKS, TrainConfig, fit, predict

DEFAULT_MEMBER_EPOCHS: int = 8
# Member seeds start here, so that no member shares the model's seed (0 by default).
FIRST_MEMBER_SEED: int = 101


def recipe_of(artifact: ModelArtifact) -> dict[str, Any]:
    """The model's training recipe from its provenance: target, lead, inputs and augmentation."""
    prov = artifact.provenance
    ignored = set(prov.get("ignored_channels", []))
    inputs = next((name for name, mask in INPUT_MASKS.items() if set(mask) == ignored), None)
    if inputs is None:
        raise ValueError(f"model {artifact.model_id} ignores inputs {sorted(ignored)} that no --inputs setting names")
    augment = None
    if prov.get("augment"):
        fields = {f.name for f in dataclasses.fields(AugmentConfig)}
        d = {k: v for k, v in dict(prov["augment"]).items() if k in fields}
        d["enabled"] = tuple(d.get("enabled", ()))
        augment = AugmentConfig(**d)
    return {
        "target": str(prov.get("target", "net")),
        "lead_ms": float(prov.get("lead_ms", 0.0)),
        "inputs": inputs,
        "augment": augment,
        "reference_height_m": artifact.reference_height_m,
    }


def _torch_estimates(artifact: ModelArtifact, x_raw: np.ndarray, model: Any) -> np.ndarray:
    return predict(model, artifact.standardizer.transform(x_raw).astype(np.float32))[0]


def train_members(
    artifact: ModelArtifact,
    trials: Sequence[LoadedTrial],
    *,
    n_members: int = DEFAULT_MEMBERS,
    member_channels: int = DEFAULT_MEMBER_CHANNELS,
    epochs: int = DEFAULT_MEMBER_EPOCHS,
    first_seed: int = FIRST_MEMBER_SEED,
    val_participants: Sequence[str] = (),
    participant_fraction: float = 1.0,
    progress: bool = False,
    source: str = "",
) -> EnsembleSpec:
    """Train the members on ``trials`` with ``artifact``'s recipe; the mapping is not fitted yet (ratio 1).

    ``participant_fraction`` < 1 trains each member on its own random subset of the training
    participants (that fraction of them, drawn with the member's seed): the members then disagree
    where the estimate depends on which people were learned from, which is the uncertainty of a
    person never seen. The members depend on the model only through its recipe and sizes, so members
    trained once serve every model trained on the same trials with the same recipe (:func:`calibrate`).
    """
    if n_members < 1 or member_channels < 1 or epochs < 1:
        raise ValueError(f"need >= 1 member, channel and epoch, got {n_members}, {member_channels}, {epochs}")
    if not 0.0 < participant_fraction <= 1.0:
        raise ValueError(f"participant fraction must be in (0, 1], got {participant_fraction}")
    if not trials:
        raise ValueError("no trials to train the ensemble members on")
    hp = artifact.hyperparameters
    recipe = recipe_of(artifact)
    # Members need the moment head only.
    config = dataclasses.replace(TCNConfig.from_dict(hp), n_channels=member_channels, kind="tcn1out", dropout=0.0)
    members: list[dict[str, np.ndarray]] = []
    standardizer = None
    bar = tqdm(range(n_members), desc="ensemble members", unit="member", disable=not progress, leave=False)
    for i in bar:
        train = TrainConfig(epochs=epochs, seed=first_seed + i, progress=False, device="cpu", **recipe)
        if val_participants:  # stop and select on these participants, as the model did
            train = dataclasses.replace(train, val_participants=tuple(val_participants))
        mine = _participant_subset(trials, val_participants, participant_fraction, first_seed + i)
        fitted = fit(config, mine, train, input_set=artifact.input_set, desc=f"member {i + 1}")
        members.append(state_to_numpy(fitted.model))
        standardizer = fitted.standardizer
    assert standardizer is not None
    return EnsembleSpec(
        members,
        int(hp["n_blocks"]),
        int(hp["kernel_size"]),
        standardizer.mean,
        standardizer.std,
        1.0,
        source=source,
        fit={
            "members": n_members,
            "member_channels": member_channels,
            "epochs": epochs,
            "seeds": [first_seed + i for i in range(n_members)],
            "val_participants": list(val_participants),
            "participant_fraction": participant_fraction,
            "recipe": {**recipe, "augment": None if recipe["augment"] is None else recipe["augment"].to_dict()},
        },
    )


def _participant_subset(
    trials: Sequence[LoadedTrial], val_participants: Sequence[str], fraction: float, seed: int
) -> list[LoadedTrial]:
    """The validation participants' trials and those of ``fraction`` of the others (at least one), drawn with ``seed``."""
    if fraction >= 1.0:
        return list(trials)
    held = set(val_participants)
    people = sorted({t.participant_id for t in trials} - held)
    n_keep = max(1, round(fraction * len(people)))
    kept = set(np.random.default_rng(seed).choice(people, size=n_keep, replace=False).tolist()) | held
    return [t for t in trials if t.participant_id in kept]


def calibrate(artifact: ModelArtifact, spec: EnsembleSpec, trials: Sequence[LoadedTrial]) -> EnsembleSpec:
    """``spec`` with its ratio fitted to ``artifact`` on ``trials``: best people neither learned from
    (validation participants), else the model's training trials."""
    if spec.n_inputs != int(artifact.hyperparameters["n_inputs"]):
        raise ValueError(
            f"ensemble members read {spec.n_inputs} inputs, the model {artifact.hyperparameters['n_inputs']}"
        )
    ratio, n_strides = _fit_ratio(artifact, spec, trials, artifact.input_set, recipe_of(artifact))
    return dataclasses.replace(
        spec, ratio=ratio, fit={**(spec.fit or {}), "ratio_strides": n_strides, "calibrated_on": artifact.model_id}
    )


def member_estimates(spec: EnsembleSpec, x_raw: np.ndarray) -> np.ndarray:
    """(K, T) causal estimates of every member over a whole trial (torch; the study and the fit)."""
    hp = {"kind": "tcn1out", "n_inputs": spec.n_inputs, "n_blocks": spec.n_blocks, "kernel_size": spec.kernel_size}
    z = ((np.asarray(x_raw, np.float64) - spec.mean) / spec.std).astype(np.float32)
    out = []
    for w in spec.members:
        config = TCNConfig.from_dict({**hp, "n_channels": int(np.asarray(w["blocks.0.conv1.weight"]).shape[0])})
        out.append(predict(model_from_weights(config, w), z)[0])
    return np.asarray(out)


def _fit_ratio(
    artifact: ModelArtifact, spec: EnsembleSpec, trials: Sequence[LoadedTrial], input_set: str, recipe: dict[str, Any]
) -> tuple[float, int]:
    config = TCNConfig.from_dict(artifact.hyperparameters)
    model = model_from_weights(config, artifact.weights)
    first = config.receptive_field - 1
    lead = round(recipe["lead_ms"] * channels.SAMPLE_RATE_HZ / 1000.0)
    rmse, sigma = [], []
    for t in size_normalized(trials, artifact.reference_height_m):  # the members' and the network's units
        x = t.inputs(input_set)
        if len(x) <= first:
            continue
        estimate = _torch_estimates(artifact, x, model)
        s = member_sigma(member_estimates(spec, x), estimate)
        truth, stance, valid = targets_of(t.prepared, recipe["target"], lead)
        scored = valid & (np.arange(len(x)) >= first)
        for idx in stride_units(stance, scored):
            rmse.append(float(np.sqrt(np.mean((estimate[idx] - truth[idx]) ** 2))))
            sigma.append(float(np.mean(s[idx])))
    return stride_ratio(rmse, sigma), len(rmse)
