"""A tiny end-to-end `exostride reproduce real`: simulator models, leave one real participant out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from estimator.data.dataset import Participant, write_participants
from estimator.data.trial import write_trial
from estimator.runtime import channels
from estimator.runtime.artifact import load_artifact
from estimator.studies.reproduce_real import parse_variants
from server.cli import main as cli
from tests.helpers.estimator import synthetic_trial

TINY = [
    "--epochs",
    "1",
    "--finetune-epochs",
    "1",
    "--hidden-channels",
    "8",
    "--chunk-len",
    "96",
    "--no-progress",
    "--threads",
    "1",
]


@pytest.fixture(scope="module")
def sim(tiny_sim_cohort: Path) -> Path:
    return tiny_sim_cohort  # tests/estimator/conftest.py: one cohort for this module and test_reproduce_tables.py


def _real(folder: Path, ids: tuple[str, ...] = ("R01", "R02")) -> Path:
    """Overground-like trials: ground truth valid only in stretches (force plates), no exo."""
    people = []
    for k, pid in enumerate(ids):
        people.append(Participant(pid, "post_stroke", 60.0 + 5 * k, 1.7, "left", 1.1))
        for side in ("left", "right"):
            df = synthetic_trial(duration_s=6.0, stride_s=1.05 + 0.05 * k, seed=10 * k + len(side), exo=False)
            valid = np.zeros(len(df))
            valid[120:260] = 1.0
            valid[400:520] = 1.0
            df[channels.GT_VALID] = valid
            write_trial(df, folder / pid / f"walk_{side}.csv")
    write_participants(folder, people)
    return folder


@pytest.mark.slow
def test_reproduce_real_reports_each_participant_beside_baselines(sim: Path, tmp_path: Path) -> None:
    real = _real(tmp_path / "real")
    out = tmp_path / "out"
    args = [
        "reproduce",
        "real",
        "--sim",
        str(sim),
        "--real",
        str(real),
        "--out",
        str(out),
        "--variants",
        "paper,augment_sagittal_lead30",
    ]
    assert cli([*args, *TINY]) == 0
    table = json.loads((out / "real.json").read_text())
    assert list(table["variants"]) == ["paper", "augment_sagittal_lead30"] and table["real"]["participants"] == [
        "R01",
        "R02",
    ]
    for entry in table["variants"].values():
        assert set(entry["folds"]) == {"R01", "R02"}
        for pid, fold in entry["folds"].items():
            assert fold["held_in"] == [p for p in ("R01", "R02") if p != pid]
            for stage in ("sim", "sim_real"):
                by_method = fold[stage]
                assert set(by_method) == {"model", "zero", "phase_template"}
                n = {m: by_method[m]["n_samples"] for m in by_method}
                assert len(set(n.values())) == 1 and 0 < n["model"] <= 2 * 260  # same valid samples for every method
                assert by_method["zero"]["r2"] is not None and by_method["model"]["r2"] is not None
    assert table["variants"]["augment_sagittal_lead30"]["train"]["lead_ms"] == 30.0
    assert set(table["selected"]) == {"R01", "R02"}
    assert (out / "real.md").read_text().count("\n| paper |") == 4
    sim_only = load_artifact(out / "models" / "augment_sagittal_lead30.sim.npz")
    assert sim_only.provenance["recipe"] == "augment_sagittal_lead30" and sim_only.provenance["lead_ms"] == 30.0
    assert sim_only.provenance["ignored_channels"] and "R01" not in sim_only.provenance["participants"]
    assert set(sim_only.metrics["real_held_out"]) == {"R01", "R02"}
    assert sim_only.provenance["command"].startswith("exostride reproduce real")
    tuned = load_artifact(out / "models" / "augment_sagittal_lead30.sim_real.npz")
    assert {"R01", "R02", "U01", "P01"} <= set(tuned.provenance["participants"])
    assert "phase_template" in sim_only.baselines and "phase_template" in tuned.baselines


def test_reproduce_real_names_bad_input(sim: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert cli(["reproduce", "real", "--sim", str(sim), "--out", str(tmp_path / "o"), *TINY]) == 2
    assert "--real" in capsys.readouterr().err
    two = _real(tmp_path / "two")
    assert (
        cli(
            [
                "reproduce",
                "real",
                "--sim",
                str(sim),
                "--real",
                str(two),
                "--out",
                str(tmp_path / "o"),
                "--model-out",
                "m.npz",
                *TINY,
            ]
        )
        == 2
    )
    assert "OUT/models" in capsys.readouterr().err
    one = _real(tmp_path / "one", ids=("R01",))
    assert cli(["reproduce", "real", "--sim", str(sim), "--real", str(one), "--out", str(tmp_path / "o"), *TINY]) == 2
    assert "at least 2 real participants" in capsys.readouterr().err
    clash = _real(tmp_path / "clash", ids=("P01", "R02"))
    assert cli(["reproduce", "real", "--sim", str(sim), "--real", str(clash), "--out", str(tmp_path / "o"), *TINY]) == 2
    assert "appear in both" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown variant.*nope"):
        parse_variants("paper,nope")
    assert parse_variants("all")[0] == "paper"


@pytest.mark.slow
def test_reproduce_real_cv_holds_out_and_stops_on_other_people(sim: Path, tmp_path: Path) -> None:
    real = _real(tmp_path / "real", ids=("R01", "R02", "R03"))
    out = tmp_path / "out"
    base = ["reproduce", "real-cv", "--sim", str(sim), "--real", str(real), "--out", str(out), "--folds", "3"]
    assert cli([*base, "--real-repeat", "2", "--confidence-epochs", "1", "--seed", "3", *TINY]) == 0
    table = json.loads((out / "real_cv.json").read_text())
    assert sorted(p for f in table["folds"] for p in f["held_out"]) == ["R01", "R02", "R03"]
    assert table["settings"]["seeds"] == [3]  # without --seeds, --seed is the one training seed
    for k, fold in enumerate(table["folds"]):
        assert not set(fold["validation"]) & set(fold["held_out"])
        fold_model = load_artifact(out / "models" / f"fold{k}_seed3.npz")
        trained = set(fold_model.provenance["participants"])
        assert not trained & (set(fold["held_out"]) | set(fold["validation"])) and "U01" in trained
        for encoder in ("recorded", "foot_pitch"):
            entry = fold["scores"][encoder]["participants"][fold["held_out"][0]]
            assert entry["model"]["r2"] is not None and "delivered" in entry["model"]["push_off"]
        # The fold's confidence: members stopped on its validation people, scored on its held-out people only.
        ensemble = fold_model.confidence["ensemble"]
        assert ensemble["fit"]["val_participants"] == fold["validation"] and ensemble["fit"]["epochs"] == 1
        assert fold["confidence"]["representation"] == "ensemble" and fold["confidence"]["n_strides"] > 0
    # Push-offs pooled over the folds' held-out people, per encoder configuration and method.
    for encoder in ("recorded", "foot_pitch"):
        rows = [
            r
            for f in table["folds"]
            for e in f["scores"][encoder]["participants"].values()
            for r in e["model"]["push_off_rows"]["delivered"]
        ]
        timing = table["push_off"][encoder]["model"]["delivered"]["pf_timing_error"]
        assert timing["n"] == len(rows) > 0
        assert timing["median_abs"] == pytest.approx(float(np.median([abs(r["pf_timing_error"]) for r in rows])))
    pooled = table["confidence"]
    assert pooled["n_strides"] == sum(f["confidence"]["n_strides"] for f in table["folds"])
    assert len(pooled["strides"]["confidence"]) == pooled["n_strides"] and table["settings"]["confidence_epochs"] == 1
    assert cli([*base, "--confidence-epochs", "-1", *TINY]) == 2
    model = tmp_path / "m.npz"
    assert cli([*base, "--model-out", str(model), "--val-participants", "R02", *TINY]) == 0
    shipped = load_artifact(model)
    assert "R02" not in shipped.provenance["participants"] and "R01" in shipped.provenance["participants"]
    assert shipped.provenance["validation_participants"] == ["R02"] and shipped.confidence
    assert cli([*base, "--model-out", str(model), *TINY]) == 2
