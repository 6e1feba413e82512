"""Size-scaled models (estimator.runtime.body_size): the network learns a reference walker's moment,
training and scoring read the participant's height, and the engine scales its estimate back."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from estimator.data.dataset import Participant
from estimator.data.loaded_trials import LoadedTrial, size_normalized
from estimator.data.preprocess import prepare_trial
from estimator.runtime.artifact import load_artifact
from estimator.runtime.body_size import REFERENCE_HEIGHT_M, size_factor
from estimator.runtime.streaming import StreamingEstimator
from estimator.training.export import to_artifact
from estimator.training.tcn import TCNConfig
from estimator.training.trainer import TrainConfig, fit, predict, predict_trials

TALL = Participant("TALL01", "post_stroke", 80.0, 1.8, "left", 0.6)


def _loaded(make_trial, seed: int, person: Participant = TALL) -> LoadedTrial:
    df = make_trial(duration_s=12.0, exo=True, seed=seed)
    return LoadedTrial(prepare_trial(df, person, f"t{seed}"), person.cohort, f"sha{seed}", 0.6, person.height_m)


def test_the_size_factor_is_the_height_ratio_and_refuses_impossible_heights() -> None:
    assert size_factor(1.8) == pytest.approx(1.8 / REFERENCE_HEIGHT_M)
    assert size_factor(1.1, 1.1) == 1.0
    for bad in (float("nan"), 0.2, 3.1):
        with pytest.raises(ValueError, match="height must be in"):
            size_factor(bad)
    with pytest.raises(ValueError, match="reference height"):
        size_factor(1.7, 0.0)
    with pytest.raises(ValueError, match="height must be in"):
        TrainConfig(reference_height_m=4.0)


def test_size_normalized_trials_carry_the_reference_walkers_moment_and_the_same_inputs(make_trial) -> None:
    trial = _loaded(make_trial, seed=0)
    (scaled,) = size_normalized([trial], 1.5)
    k = 1.5 / 1.8
    np.testing.assert_allclose(scaled.prepared.y_nm_per_kg, trial.prepared.y_nm_per_kg * k, rtol=1e-6)
    assert scaled.prepared.y_biological_nm_per_kg is not None and trial.prepared.y_biological_nm_per_kg is not None
    np.testing.assert_allclose(
        scaled.prepared.y_biological_nm_per_kg, trial.prepared.y_biological_nm_per_kg * k, rtol=1e-6
    )
    np.testing.assert_array_equal(scaled.inputs("model"), trial.inputs("model"))
    assert size_normalized([trial], None)[0] is trial
    unknown = dataclasses.replace(trial, height_m=float("nan"))  # a trial built without its participant's height
    with pytest.raises(ValueError, match="height must be in"):
        size_normalized([unknown], 1.5)


def test_a_size_scaled_model_streams_its_network_times_the_height_ratio(make_trial, tmp_path: Path) -> None:
    trials = [_loaded(make_trial, seed=s) for s in range(2)]
    config = TrainConfig(epochs=1, lr=3e-3, chunk_len=96, val_fraction=0.2, progress=False, reference_height_m=1.5)
    fitted = fit(TCNConfig(kind="tcn2out", n_channels=8), trials, config)
    assert fitted.reference_height_m == 1.5
    path = to_artifact(fitted, {}, {}).save(tmp_path / "scaled.npz")
    artifact = load_artifact(path)
    assert artifact.reference_height_m == 1.5
    x = trials[0].inputs("model")
    network, _ = predict(fitted.model, fitted.standardizer.transform(x).astype(np.float32))
    engine = StreamingEstimator(artifact, height_m=1.8)
    torque, _ = engine.run(x)
    np.testing.assert_allclose(torque, network * 1.8 / 1.5, atol=1e-5)
    # Training's own scoring gives the participant's moment too, as the engine does.
    np.testing.assert_allclose(predict_trials(fitted, trials[:1]).per_trial[0].estimate_nm_per_kg, torque, atol=1e-5)
    engine.reset()
    engine.set_height(1.5)
    np.testing.assert_allclose(engine.run(x)[0], network, atol=1e-5)
    with pytest.raises(ValueError, match="scales it by the participant's height"):
        StreamingEstimator(artifact).step(x[0])
    with pytest.raises(ValueError, match="would change meaning"):  # fine-tuning keeps what the outputs mean
        fit(
            TCNConfig(kind="tcn2out", n_channels=8),
            trials,
            dataclasses.replace(config, reference_height_m=None),
            init=fitted,
        )
    plain = to_artifact(dataclasses.replace(fitted, reference_height_m=None), {}, {})
    assert plain.reference_height_m is None
    np.testing.assert_allclose(StreamingEstimator(plain, height_m=1.8).run(x)[0], network, atol=1e-5)
