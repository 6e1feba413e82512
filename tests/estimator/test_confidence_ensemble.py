"""The ensemble confidence (estimator/runtime/confidence_ensemble.py, estimator/training/ensemble_fit.py): members trained with the model's recipe,
streamed side by side to torch's 1e-5, stored in the artifact, and a confidence that falls with their spread."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from estimator.data.loaded_trials import load_trials
from estimator.runtime.artifact import load_artifact
from estimator.runtime.confidence_ensemble import ENSEMBLE_KEY, EnsembleMonitor, EnsembleSpec, ensemble_of, member_sigma
from estimator.runtime.streaming import StreamingEstimator
from estimator.training.ensemble_fit import (
    _participant_subset,
    calibrate,
    member_estimates,
    recipe_of,
    train_members,
)
from server.cli import main as cli
from tests.estimator.test_evaluate_baselines import TINY, write_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory):
    """A tiny sagittal TCN2OUT, its training trials, a 3-member ensemble of 8-channel members, the data folder."""
    data = write_dataset(tmp_path_factory.mktemp("ens_data"), ["P01", "P02"], seed=0)
    path = tmp_path_factory.mktemp("ens_model") / "m.npz"
    args = ["train", "--data", str(data), "--out", str(path), "--variant", "poststroke_only", *TINY]
    assert cli([*args, "--inputs", "sagittal", "--target", "biological"]) == 0
    artifact = load_artifact(path)
    trials = load_trials(data, progress=False)
    members = train_members(artifact, trials, n_members=3, member_channels=8, epochs=1, source="test")
    spec = calibrate(artifact, members, trials)
    return artifact, trials, spec, data


def test_members_follow_the_model_recipe_and_fit_a_ratio(tiny) -> None:
    artifact, _, spec, _ = tiny
    recipe = recipe_of(artifact)
    assert recipe["inputs"] == "sagittal" and recipe["target"] == "biological"
    assert spec.n_members == 3 and spec.fit is not None and spec.fit["seeds"] == [101, 102, 103]
    assert spec.ratio > 0 and spec.fit["ratio_strides"] > 0
    # Sagittal members are blind to the out-of-plane channels, like the model.
    w0 = np.asarray(spec.members[0]["blocks.0.conv1.weight"])
    assert np.abs(w0[:, [i for i, c in enumerate(artifact.channels) if "_x_" in c]]).max() == 0.0
    back = EnsembleSpec.from_dict(spec.to_dict())
    assert back.ratio == pytest.approx(spec.ratio) and back.n_members == 3


def test_members_on_participant_subsets(tiny) -> None:
    """With a participant fraction each member learns from its own people; validation people always stay."""
    artifact, trials, _, _ = tiny
    people = lambda ts: sorted({t.participant_id for t in ts})  # noqa: E731
    assert _participant_subset(trials, (), 1.0, 0) == list(trials)
    drawn = [people(_participant_subset(trials, (), 0.5, seed)) for seed in range(8)]
    assert all(len(d) == 1 for d in drawn) and {d[0] for d in drawn} == {"P01", "P02"}  # seeds draw different people
    assert people(_participant_subset(trials, ("P02",), 0.1, 3)) == ["P01", "P02"]  # at least one besides validation
    spec = train_members(artifact, trials, n_members=2, member_channels=8, epochs=1, participant_fraction=0.5)
    assert spec.fit is not None and spec.fit["participant_fraction"] == 0.5
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="participant fraction"):
            train_members(artifact, trials, n_members=1, member_channels=8, epochs=1, participant_fraction=bad)


def test_streamed_members_match_torch_and_the_confidence_follows_their_spread(tiny) -> None:
    artifact, trials, spec, _ = tiny
    x = trials[0].inputs("model")[:400]
    torch_members = member_estimates(spec, x)
    monitor = EnsembleMonitor(spec)
    streamed = np.array([monitor.members_step(row).copy() for row in x]).T
    assert np.abs(streamed - torch_members).max() <= 1e-5

    with_ensemble = dataclasses.replace(artifact, confidence={**artifact.confidence, ENSEMBLE_KEY: spec.to_dict()})
    engine = StreamingEstimator(with_ensemble)
    assert engine.has_confidence and engine.confidence_representation == "ensemble"
    torque, _, conf = engine.run_with_confidence(x)
    plain, _ = StreamingEstimator(artifact).run(x)
    np.testing.assert_array_equal(torque, plain)  # the confidence never changes the estimate
    assert np.isnan(conf[:56]).all() and np.isfinite(conf[56:]).all()
    expected = spec.confidence_of(member_sigma(torch_members, torque))
    assert np.abs(conf[56:] - expected[56:]).max() <= 1e-4
    # Plain steps in between: the members restart and stay unknown until warmed up again.
    engine.step(x[0])
    assert math.isnan(engine.step_with_confidence(x[1])[2])


def test_artifact_round_trip_and_bad_specs(tiny, tmp_path: Path) -> None:
    artifact, _, spec, _ = tiny
    path = dataclasses.replace(artifact, confidence={**artifact.confidence, ENSEMBLE_KEY: spec.to_dict()}).save(
        tmp_path / "e.npz"
    )
    loaded = ensemble_of(load_artifact(path).confidence)
    assert loaded is not None and loaded.n_members == 3
    assert ensemble_of(artifact.confidence) is None
    with pytest.raises(ValueError, match="lacks"):
        EnsembleSpec.from_dict({"members": []})
    bad = spec.to_dict()
    bad["members"][1].pop("torque_head.bias")
    with pytest.raises(ValueError, match="other weights"):
        EnsembleSpec.from_dict(bad)
    with pytest.raises(ValueError, match="ratio"):
        EnsembleSpec.from_dict({**spec.to_dict(), "ratio": 0.0})


def test_attach_command_calibrates_given_members_to_a_model(tiny, tmp_path: Path) -> None:
    artifact, trials, spec, data = tiny
    carrier = dataclasses.replace(artifact, confidence={**artifact.confidence, ENSEMBLE_KEY: spec.to_dict()})
    carrier_path = carrier.save(tmp_path / "carrier.npz")
    model_path = artifact.save(tmp_path / "model.npz")
    args = ["model", "attach-confidence", str(model_path), "--data", str(data), "--representation", "ensemble"]
    assert cli([*args, "--members-from", str(carrier_path), "--out", str(tmp_path / "out.npz")]) == 0
    attached = ensemble_of(load_artifact(tmp_path / "out.npz").confidence)
    assert attached is not None and attached.n_members == 3
    assert attached.ratio == pytest.approx(spec.ratio, rel=1e-4)  # same model, same trials: same calibration
    assert cli([*args, "--members-from", str(model_path)]) == 2  # a file without members is refused
    # Trained here: each member on its own half of the training people, for the epochs asked.
    trained = ["--member-epochs", "1", "--member-fraction", "0.5", "--out", str(tmp_path / "own.npz")]
    assert cli([*args, *trained]) == 0
    own = ensemble_of(load_artifact(tmp_path / "own.npz").confidence)
    assert own is not None and own.fit is not None
    assert own.fit["epochs"] == 1 and own.fit["participant_fraction"] == 0.5 and own.ratio > 0
    assert cli([*args, "--member-fraction", "0"]) == 2
