"""Stride-level separation measures, the feature-level fit, and the rerunnable confidence study (small scale)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bench.streaming import _random_ensemble
from estimator.evaluation.stride_confidence import (
    MIN_STRIDE_SAMPLES,
    stride_measures,
    stride_separation,
    stride_units,
    summarize_trial,
)
from estimator.runtime import channels
from estimator.runtime.artifact import ModelArtifact, load_artifact
from estimator.runtime.confidence import BAD_STRIDE_RMSE_NM_PER_KG
from estimator.runtime.confidence_ensemble import ENSEMBLE_KEY
from estimator.runtime.standardizer import Standardizer
from estimator.studies.confidence_study import CANDIDATES, inject_fault, main, run_study, used_channels
from estimator.training.confidence_fit import fit_confidence, fit_feature_stats, representation_features
from estimator.training.tcn import TCN, TCNConfig, state_to_numpy
from tests.estimator.test_evaluate_baselines import write_dataset
from tests.helpers.estimator import synthetic_trial

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "estimator" / "models" / "default.npz"


def walking(seed: int) -> np.ndarray:
    df = synthetic_trial(duration_s=12.0, stride_s=[1.05 + 0.05 * seed, 1.15], seed=seed)
    return df[list(channels.MODEL_CHANNELS)].to_numpy(dtype=np.float64)


def test_feature_level_fit_equals_the_artifact_fit() -> None:
    """fit_feature_stats on the representation vectors gives what fit_confidence stores."""
    torch.manual_seed(0)
    inputs = [walking(s) for s in range(3)]
    model = TCN(TCNConfig(kind="tcn2out", n_channels=16)).eval()
    art = ModelArtifact(
        "tcn2out",
        model.config.to_dict(),
        channels.MODEL_CHANNELS,
        Standardizer.fit(inputs),
        state_to_numpy(model),
        "0" * 64,
    )
    first = model.config.receptive_field - 1
    for rep in ("hidden", "inputs"):
        a = fit_confidence(art, inputs, rep, "t")
        b = fit_feature_stats(rep, [representation_features(art, x, rep)[first:] for x in inputs], "t")
        assert a.n_samples == b.n_samples and a.quantiles.keys() == b.quantiles.keys()
        np.testing.assert_allclose(b.mean, a.mean, atol=1e-9)
        np.testing.assert_allclose(b.full_at, a.full_at, rtol=1e-6)
        np.testing.assert_allclose(b.zero_at, a.zero_at, rtol=1e-6)
    with pytest.raises(ValueError, match="no representation vectors"):
        fit_feature_stats("inputs", [])


def test_strides_and_their_separation_on_a_known_case() -> None:
    """Three strides of 40 samples; the middle one is bad and has low confidence; the error scales with the moment."""
    stance = np.tile(np.r_[np.ones(24), np.zeros(16)], 3)
    scored = np.ones(stance.size, bool)
    scored[:5] = False
    units = stride_units(stance, scored)
    assert [len(u) for u in units] == [35, 40, 40]  # the first stride loses its 5 unscored samples
    assert stride_units(stance, scored, start_at=40)[0][0] == 40
    assert len(stride_units(stance[:50], scored[:50])) == 1  # the 10-sample partial stride is too short
    assert MIN_STRIDE_SAMPLES > 10
    truth = np.tile(np.r_[np.linspace(0.0, 1.5, 24), np.zeros(16)], 3)
    estimate = truth * 1.05  # a 5 % error: large where the moment is large
    estimate[40:80] += 0.4  # the bad stride
    conf = np.ones(stance.size)
    conf[40:80] = 0.2
    summary = summarize_trial(conf, estimate, truth, stance, scored)
    assert summary.stride_confidence.tolist() == pytest.approx([1.0, 0.2, 1.0])
    assert summary.stride_rmse_nm_per_kg[1] > BAD_STRIDE_RMSE_NM_PER_KG > summary.stride_rmse_nm_per_kg[0]
    sep = stride_separation([summary])
    assert sep["n_strides"] == 3 and sep["bad_strides"] == 1
    assert sep["stride_auroc"] == 1.0 and sep["flagged_bad"] == 1.0 and sep["flagged_good"] == 0.0
    assert sep["auroc_p75"] is not None and sep["auroc_norm_p75"] is not None
    # Strides of several reports pool: the per-stride values they carry give the same measures together.
    strides = sep["strides"]
    assert strides["confidence"] == pytest.approx([1.0, 0.2, 1.0])
    pooled = stride_measures(np.r_[strides["confidence"], 1.0], np.r_[strides["rmse_nm_per_kg"], 0.3])
    assert pooled["n_strides"] == 4 and pooled["bad_strides"] == 2 and pooled["stride_auroc"] == 0.75
    with pytest.raises(ValueError, match="differ in shape"):
        stride_measures(np.ones(2), np.ones(3))


def test_injected_faults_touch_only_what_they_say() -> None:
    x = walking(0)
    rng = np.random.default_rng(0)
    assert np.array_equal(inject_fault(x, "clean", rng)[0], x)
    idx = {c: i for i, c in enumerate(channels.MODEL_CHANNELS)}
    shank = [idx[channels.imu_column("shank", k, a)] for k in ("angle", "gyro") for a in channels.AXES]
    others = [i for i in range(x.shape[1]) if i not in shank]
    rotated, start = inject_fault(x, "rotation", rng)
    assert start == 0 and not np.allclose(rotated[:, shank], x[:, shank])
    assert np.array_equal(rotated[:, others], x[:, others])
    slipped, start = inject_fault(x, "slipped_strap", rng)
    assert start == len(x) // 2 and np.array_equal(slipped[:start], x[:start])
    assert not np.allclose(slipped[start:, shank], x[start:, shank])
    biased, _ = inject_fault(x, "gyro_bias", rng)
    assert np.allclose((biased - x)[:, idx[channels.imu_column("foot", "gyro", "y")]], 15.0)
    with pytest.raises(ValueError, match="condition"):
        inject_fault(x, "melted", rng)


def test_study_runs_end_to_end_and_prints_the_table(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """The default model (its training list cleared) on two tiny synthetic datasets: every candidate is measured."""
    art = load_artifact(DEFAULT_MODEL)
    assert used_channels(art).size == 6  # the sagittal channels the shipped model reads
    model = tmp_path / "m.npz"
    if ENSEMBLE_KEY not in art.confidence:  # members with random weights: the candidate is still measured
        art = dataclasses.replace(art, confidence={**art.confidence, ENSEMBLE_KEY: _random_ensemble(art).to_dict()})
    dataclasses.replace(art, training_trials=[]).save(model)
    train = write_dataset(tmp_path / "train", ["P01", "P02"], seed=0)
    held_out = write_dataset(tmp_path / "held", ["Q01", "Q02"], seed=7)
    study = run_study(load_artifact(model), train, held_out, None, ("clean", "rotation"), progress=False)
    clean = study["results"]["sim_held_out"]["clean"]
    assert set(clean) == set(CANDIDATES) and all(clean[c]["available"] for c in CANDIDATES)
    assert clean["hidden"]["n_strides"] > 5 and 0.0 <= clean["hidden"]["mean_confidence"] <= 1.0
    rotation = study["results"]["sim_held_out"]["rotation"]["hidden"]
    assert rotation["fault_auroc"] is not None and rotation["mean_confidence"] < clean["hidden"]["mean_confidence"]
    assert set(study["stride_auroc_vs_hidden"]["clean"]) == set(CANDIDATES) - {"hidden"}
    out = tmp_path / "study.json"
    args = ["--model", str(model), "--train", str(train), "--held-out", str(held_out), "--json", str(out)]
    assert main([*args, "--conditions", "clean,noise", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| sim_held_out | noise | hidden |" in printed and "bootstrap" in printed
    assert json.loads(out.read_text())["results"]["sim_held_out"]["noise"]["inputs"]["fault_auroc"] is not None
    with pytest.raises(SystemExit):
        main([*args, "--conditions", "rotation"])  # clean is required
