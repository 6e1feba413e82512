"""Fitting the run-time confidence statistics offline (torch allowed): the representation vectors of
training trials, their probabilistic-PCA model and quantiles, and attaching them (and, optionally,
an ensemble) to a model artifact. The run-time side is estimator.runtime.confidence.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from estimator.runtime.artifact import ModelArtifact
from estimator.runtime.confidence import (
    CONFIDENCE_KINDS,
    DEFAULT_REPRESENTATION,
    EIGENVALUE_FLOOR,
    FULL_QUANTILE,
    MAX_COMPONENTS,
    REPRESENTATIONS,
    SMOOTHING_S,
    ZERO_FACTOR,
    ConfidenceStats,
    representation_dim,
    smooth_distances,
)

REPORTED_QUANTILES: tuple[float, ...] = (0.5, 0.9, 0.95, 0.99)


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

    from estimator.training.tcn import TCNConfig, model_from_weights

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
    from estimator.training.tcn import TCNConfig

    hp = artifact.hyperparameters
    dim = representation_dim(representation, int(hp["n_inputs"]), int(hp["n_channels"]))
    config = TCNConfig.from_dict(hp)
    first = config.receptive_field - 1
    model = None
    if representation == "hidden":
        from estimator.training.tcn import model_from_weights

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

    For studies of other representations (``estimator.studies.confidence_study``); ``representation`` only labels them.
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
    member_epochs: int | None = None,
    member_fraction: float = 1.0,
) -> tuple[ModelArtifact, str]:
    """``artifact`` with confidence statistics fitted on a dataset, and a line saying on which trials.

    A model that lists its training trials uses those of them found in ``data_dir`` (an error if none
    is); an older model uses every trial of ``cohorts`` (all when None): pass its training data.
    ``representation`` "ensemble" also trains the streamed members on those trials (minutes; each on
    ``member_fraction`` of the training participants, ``member_epochs`` epochs, stopped on the model's
    validation participants where ``data_dir`` holds them), or takes them from ``members_from`` (an
    artifact whose members were trained on the same trials with the same recipe); either way they are
    calibrated to this model on its validation participants where ``data_dir`` holds them, else on the
    training trials.
    """
    from estimator.data.loaded_trials import load_trials
    from estimator.training.ensemble_fit import DEFAULT_MEMBER_EPOCHS, calibrate, train_members

    if representation not in CONFIDENCE_KINDS:
        raise ValueError(f"confidence representation must be one of {CONFIDENCE_KINDS}, got {representation!r}")
    if artifact.kind not in ("tcn1out", "tcn2out"):
        raise ValueError(f"unsupported model kind {artifact.kind!r}")
    trials = load_trials(data_dir, cohorts, progress=False)
    validation = set(artifact.provenance.get("validation_participants", []))
    val_trials = [t for t in trials if t.participant_id in validation]
    input_set = artifact.input_set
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
        from estimator.runtime.confidence_ensemble import ENSEMBLE_KEY, ensemble_of

        if members_from is None:
            members = train_members(
                artifact,
                [*trials, *val_trials],
                epochs=member_epochs or DEFAULT_MEMBER_EPOCHS,
                val_participants=sorted({t.participant_id for t in val_trials}),
                participant_fraction=member_fraction,
                progress=progress,
                source=source,
            )
        else:
            given = ensemble_of(members_from.confidence)
            if given is None:
                raise ValueError(f"model {members_from.model_id} carries no ensemble members")
            members = given
            note += f"; members of {members_from.model_id}"
        # People neither the model nor the members learned from show the spread-to-error ratio of a new
        # person; on training strides both fit well and the ratio comes out lenient.
        confidence[ENSEMBLE_KEY] = calibrate(artifact, members, val_trials or trials).to_dict()
        note += f"; calibrated on {'its validation participants' if val_trials else 'its training trials'}"
    return dataclasses.replace(artifact, confidence=confidence), note
