"""The card's pictures of a fold study: R² per held-out person and each held-out stride's confidence."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from estimator.evaluation.stride_confidence import stride_measures
from estimator.studies.model_card import plot_push_off_timing, plot_real_cv, plot_stride_confidence


def _result(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    rmse = rng.uniform(0.02, 0.4, 30)
    conf = np.clip(1.0 - rmse + rng.normal(0.0, 0.1, 30), 0.0, 1.0)
    push_offs = [{"pf_timing_error": float(e)} for e in rng.normal(0.0, 2.0, 8)] + [{"pf_timing_error": 20.0}]
    entry = {"model": {"r2": 0.9, "push_off_rows": {"delivered": push_offs}}, "phase_template": {"r2": 0.3}}
    scores = {enc: {"participants": {"R01": entry, "R02": entry}} for enc in ("recorded", "foot_pitch")}
    return {"folds": [{"scores": scores}], "confidence": stride_measures(conf, rmse)}


def test_fold_study_pictures_are_written(tmp_path: Path) -> None:
    results = [_result(0), _result(1)]
    assert results[0]["confidence"]["stride_auroc"] > 0.5  # the synthetic confidence falls with the error
    plot_stride_confidence(results, ["before", "after"], tmp_path / "conf.png")
    plot_real_cv(results[:1], ["recipe"], tmp_path / "r2.png")
    plot_push_off_timing(results, ["lead 30 ms", "lead 0"], tmp_path / "timing.png")
    for name in ("conf.png", "r2.png", "timing.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / name).stat().st_size > 10_000
