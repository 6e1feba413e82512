"""`exostride bench training` prints one JSON object with the docs/benchmarks.md keys (short run)."""

from __future__ import annotations

import json

import pytest

from bench import training


def test_bench_training_json(capsys: pytest.CaptureFixture) -> None:
    assert training.main(["--json", "--seconds", "0.3"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    result = json.loads(lines[0])
    assert {"sequence_samples_per_s", "windowed_samples_per_s", "speedup"} <= set(result)
    assert result["sequence_samples_per_s"] > result["windowed_samples_per_s"] > 0


def test_bench_training_rejects_bad_options() -> None:
    with pytest.raises(SystemExit):
        training.main(["--seconds", "0"])
