"""`exostride bench loop`: options are validated; a short real run reports the docs/benchmarks.md keys."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench import loop as bench_loop
from hardware.channel import LoopHealth, LoopState, Telemetry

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


def test_an_actuator_other_than_the_mcu_has_no_server_bench(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        bench_loop.main(["--viewers", "2", "--actuator", "ak"])
    assert "--actuator exostride" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench_loop.main(["--actuator", "odrive"])


def _batch(state: str, measured: list[float]) -> Telemetry:
    n = len(measured)
    nan = np.full(n, np.nan)
    return Telemetry(
        seq=0, time_s=nan, estimate_nm_per_kg=nan, filtered_nm_per_kg=nan, ground_truth_nm_per_kg=nan,
        command_nm=nan, measured_nm=np.array(measured), p_stance=nan, stance=nan, features=np.full((n, 16), np.nan),
        imu27=np.full((n, 27), np.nan), encoder_deg=nan, speed_mps=nan, vertical_grf_n=nan, gain_target=0.3,
        gain_applied=0.3, state=LoopState(state), strides=[], health=LoopHealth(), faults=[], orientation_deg={},
    )  # fmt: skip


def test_faults_ending_at_zero_judges_the_last_ticks_of_each_faulted_episode() -> None:
    batches = [
        _batch("armed", [20.0] * 4),
        _batch("faulted", [20.0, 12.0, 5.0, 0.9]),
        _batch("faulted", [0.5, 0.2, 0.1, 0.05]),  # settled: this episode counts
        _batch("disarmed", [0.0] * 4),
        _batch("armed", [20.0] * 4),
        _batch("faulted", [20.0, 19.0, 18.0, 18.0]),  # the torque held (AK with the cable cut)
        _batch("faulted", [18.0, 0.1, 0.1, math.nan]),  # a NaN reading is not zero
    ]
    assert bench_loop.faults_ending_at_zero(batches) == (1, 2)


@pytest.mark.slow
def test_a_short_run_against_the_simulated_ak_reports_its_health(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_loop.main(["--seconds", "3", "--estop-every", "1", "--json", "--actuator", "ak"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert SPEC_KEYS <= set(result) and result["actuator"] == "ak"
    assert result["estops_measured"] == result["estops"] >= 2
    assert result["faults_ending_at_zero"] == result["fault_episodes"] >= 2
    assert result["actuator_temperature_c"] is not None
