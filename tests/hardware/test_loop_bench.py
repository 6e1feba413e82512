"""`exostride bench loop`: options are validated; a short real run reports the docs/benchmarks.md keys."""

from __future__ import annotations

import json

import pytest

from bench import loop as bench_loop

SPEC_KEYS = {
    "period_jitter_us_p99",
    "compute_us_p99",
    "deadline_misses",
    "estop_latency_ms_p99",
    "samples_lost",
    "viewers",
}


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seconds", "1"], "--seconds"),
        (["--estop-every", "0.1"], "--estop-every"),
        (["--viewers", "-1"], "--viewers must be >= 0"),
    ],
)
def test_bad_options_are_refused(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        bench_loop.main(argv)
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_short_run_reports_the_spec_keys(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_loop.main(["--seconds", "3", "--estop-every", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert SPEC_KEYS <= set(result)
    assert result["viewers"] == 0 and result["estops"] >= 2
    assert result["estops_measured"] == result["estops"]
    # Measured, not judged: the ≤ 20 ms target is for the full benchmark on a quiet machine.
    assert 0.0 < result["estop_latency_ms_p99"] < 1000.0
    assert result["ticks"] > 200
