"""`exostride evaluate`: the model beside zero and phase_template, gt_valid masking, the overlap guard."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from estimator.data.dataset import Participant, write_participants
from estimator.data.trial import write_trial
from estimator.runtime import channels
from estimator.runtime.artifact import load_artifact
from server.cli import main as cli
from tests.helpers.estimator import synthetic_trial

TINY = ["--epochs", "1", "--hidden-channels", "8", "--chunk-len", "96", "--no-progress", "--threads", "1"]
METHODS = {"model", "zero", "phase_template"}


def write_dataset(root: Path, ids: list[str], seed: int, junk: bool = False, gt_valid: bool = True) -> Path:
    """Post-stroke participants with two 12 s synthetic trials each (stride times differ per participant).

    ``junk``: samples 300-700 hold a junk moment (off the force plates), flagged ``gt_valid`` = 0
    unless ``gt_valid`` is False."""
    write_participants(root, [Participant(pid, "post_stroke", 70.0, 1.7, "left", 0.7) for pid in ids])
    for i, pid in enumerate(ids):
        (root / pid).mkdir(parents=True, exist_ok=True)
        for j in range(2):
            df = synthetic_trial(duration_s=12.0, stride_s=[1.0 + 0.05 * i, 1.1 + 0.05 * j], seed=seed + 10 * i + j)
            if junk:
                flag = np.ones(len(df))
                flag[300:700] = 0.0
                df[channels.MOMENT] = np.where(flag == 0.0, 4.0, df[channels.MOMENT])
                if gt_valid:
                    df[channels.GT_VALID] = flag
            write_trial(df, root / pid / f"T{j + 1}.csv")
    return root


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A tiny TCN2OUT trained on its own small dataset: (model file, training data)."""
    data = write_dataset(tmp_path_factory.mktemp("train_data"), ["P01", "P02", "P03"], seed=0)
    model = tmp_path_factory.mktemp("model") / "m.npz"
    assert cli(["train", "--data", str(data), "--out", str(model), "--variant", "poststroke_only", *TINY]) == 0
    return model, data


def run_evaluate(model: Path, data: Path, capsys: pytest.CaptureFixture, *extra: str) -> tuple[dict, str]:
    assert cli(["evaluate", str(model), str(data), "--json", *extra]) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def q01(report: dict, method: str, key: str) -> float:
    return report["participants"]["Q01"][method][key]


def test_artifact_carries_template_and_per_trial_fingerprints(trained: tuple[Path, Path]) -> None:
    artifact = load_artifact(trained[0])
    assert len(artifact.training_trials) == 6
    assert {e["participant_id"] for e in artifact.training_trials} == {"P01", "P02", "P03"}
    template = artifact.baselines["phase_template"]
    assert len(template["curve_nm_per_kg"]) == 101 and template["n_strides"] > 20
    # the synthetic PF peak is 1.4 Nm/kg at 50 % of the stride
    assert np.argmax(template["curve_nm_per_kg"]) == pytest.approx(50, abs=3)


def test_evaluate_reports_baselines_and_warns_on_training_data(
    trained: tuple[Path, Path], capsys: pytest.CaptureFixture
) -> None:
    model, data = trained
    report, err = run_evaluate(model, data, capsys)
    assert report["methods"] == ["model", "zero", "phase_template"]
    assert report["phase_template"]["from"] == "model's training data"
    assert len(report["trials"]) == 6 and set(report["participants"]) == {"P01", "P02", "P03"}
    for trial in report["trials"]:
        assert METHODS <= set(trial) and trial["model"]["n_samples"] == trial["zero"]["n_samples"]
    for by_method in report["participants"].values():
        assert set(by_method) == METHODS
        assert by_method["model"]["n_samples"] == by_method["phase_template"]["n_samples"] > 0
        assert "stance_accuracy" in by_method["model"] and "stance_accuracy" not in by_method["zero"]
        for block in ("raw", "delivered"):
            assert set(by_method["phase_template"]["peaks"][block]) == {
                "df_magnitude_error",
                "pf_magnitude_error",
                "df_timing_error",
                "pf_timing_error",
            }
    zero, template = report["summary"]["zero"], report["summary"]["phase_template"]
    # the synthetic moment is phase-locked; alternating stride times cost the template some phase
    assert template["r2"]["mean"] > 0.7 and zero["r2"]["mean"] < 0.0
    # delivered = filtered: later peaks than the raw template
    pt = report["participants"]["P01"]["phase_template"]["peaks"]
    assert pt["delivered"]["pf_timing_error"]["bias"] > pt["raw"]["pf_timing_error"]["bias"]
    # a 1-epoch model cannot beat a phase-locked template, and the report says so
    assert report["verdict"]["beats_phase_template"] is False
    assert "does NOT beat phase_template" in err
    assert report["overlap"]["status"] == "overlap" and len(report["overlap"]["overlapping_trials"]) == 6
    assert "6 of 6 evaluation trials are in the model's training data" in err


def test_text_table_shows_all_methods(trained: tuple[Path, Path], capsys: pytest.CaptureFixture) -> None:
    model, data = trained
    assert cli(["evaluate", str(model), str(data)]) == 0
    out = capsys.readouterr().out
    for method in METHODS:
        assert out.count(f" {method} ") >= 3 or out.count(method) >= 4
    assert "WARNING: the model does NOT beat phase_template" in out
    assert "raw estimate / delivered" in out and "mean ± SD over 3 participant(s)" in out


def test_held_out_data_has_no_overlap_and_gt_valid_masks_samples(
    trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    model, _ = trained
    plain = write_dataset(tmp_path / "plain", ["Q01"], seed=100)
    masked = write_dataset(tmp_path / "masked", ["Q01"], seed=100, junk=True)
    unflagged = write_dataset(tmp_path / "unflagged", ["Q01"], seed=100, junk=True, gt_valid=False)
    report, err = run_evaluate(model, plain, capsys)
    assert report["overlap"]["status"] == "none" and "training data" not in err
    masked_report, _ = run_evaluate(model, masked, capsys)
    unflagged_report, _ = run_evaluate(model, unflagged, capsys)
    n_plain, n_masked = q01(report, "model", "n_samples"), q01(masked_report, "model", "n_samples")
    assert n_plain - n_masked == 2 * 400 and n_masked == q01(masked_report, "phase_template", "n_samples")
    assert q01(unflagged_report, "model", "n_samples") == n_plain
    # the junk truth (4 Nm/kg) is scored only where it is not flagged
    assert q01(masked_report, "phase_template", "r2") > 0.4
    assert q01(unflagged_report, "phase_template", "r2") < 0.0
    assert q01(masked_report, "phase_template", "n_strides") < q01(report, "phase_template", "n_strides")


def test_older_model_uses_global_fingerprint_and_normative_template(
    trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    model, data = trained
    old = replace(load_artifact(model), training_trials=[], baselines={})
    old_path = old.save(tmp_path / "old.npz")
    report, err = run_evaluate(old_path, data, capsys)
    assert report["overlap"]["status"] == "overlap" and report["overlap"]["matched"][0] == "the evaluated trials"
    assert "the model was trained on the evaluated trials" in err
    assert report["phase_template"]["from"] == "normative fallback"
    assert "no phase template of its training data" in err
    held_out = write_dataset(tmp_path / "other", ["Q01"], seed=7)
    report, err = run_evaluate(old_path, held_out, capsys)
    assert report["overlap"]["status"] == "unknown" and "cannot be ruled out" in err


def test_evaluate_errors_are_clear(trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    model, _ = trained
    assert cli(["evaluate", str(model), str(tmp_path / "nope")]) == 2
    assert "data folder not found" in capsys.readouterr().err
    all_invalid = write_dataset(tmp_path / "invalid", ["Q02"], seed=3)
    for path in (all_invalid / "Q02").glob("*.csv"):
        df = pd.read_csv(path)
        df[channels.GT_VALID] = 0.0
        write_trial(df, path)
    report, _ = run_evaluate(model, all_invalid, capsys)
    assert report["participants"]["Q02"]["model"]["n_samples"] == 0
    assert report["summary"]["model"] == {} and report["verdict"]["beats_phase_template"] is False
    assert cli(["evaluate", str(model), str(all_invalid), "--participants", "Q02,Q09"]) == 2
    assert "no trials of participant(s) Q09" in capsys.readouterr().err
    assert cli(["evaluate", str(model), str(all_invalid), "--participants", ","]) == 2
    assert "no participants named" in capsys.readouterr().err


def test_evaluate_scores_only_the_participants_named(
    trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    model, _ = trained
    data = write_dataset(tmp_path / "two", ["Q01", "Q02"], seed=40)
    both, _ = run_evaluate(model, data, capsys)
    one, _ = run_evaluate(model, data, capsys, "--participants", "Q02")
    assert sorted(both["participants"]) == ["Q01", "Q02"] and list(one["participants"]) == ["Q02"]
    assert {row["participant_id"] for row in one["trials"]} == {"Q02"}
    assert one["participants"]["Q02"] == both["participants"]["Q02"]


def test_stance_peak_errors_score_covered_push_offs_only() -> None:
    from estimator.evaluation.metrics import stance_peak_errors, summarize_peak_rows

    n, stride = 440, 110
    pct = (np.arange(n) % stride) / stride
    stance = (pct < 0.6).astype(float)
    truth = np.where(stance > 0, np.sin(np.pi * pct / 0.6) ** 3 * 1.5 - 0.1 * (pct < 0.12), 0.0)
    late = np.roll(truth, 3) * 0.9  # 3 samples late, 10 % low
    valid = np.zeros(n, bool)
    valid[110:176] = True  # stride 2: the whole stance, from its heel strike
    valid[220 + 25 : 220 + 66] = True  # stride 3: from mid-stance on, the PF peak inside
    valid[330:350] = True  # stride 4: too short a run
    rows = stance_peak_errors(truth, {"late": late}, stance, valid)["late"]
    assert len(rows) == 2 and "df_magnitude_error" in rows[0] and "df_magnitude_error" not in rows[1]
    s = summarize_peak_rows(rows)
    assert s["pf_timing_error"]["bias"] == pytest.approx(100 * 3 / stride)
    # A typical push-off and a far-off one: the median says the first, the mean is pulled by the second.
    spread = summarize_peak_rows([{"pf_timing_error": e} for e in (1.0, -2.0, 30.0)])["pf_timing_error"]
    assert spread["median_abs"] == 2.0 and spread["mean_abs"] == pytest.approx(11.0) and spread["n"] == 3
    assert s["pf_magnitude_error"]["bias"] == pytest.approx(-0.15, abs=0.01) and s["df_timing_error"]["n"] == 1
