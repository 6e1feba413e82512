"""A short `exostride bench abuse`: the edge answers the attack and the armed session lives on."""

from __future__ import annotations

import pytest

from bench.abuse import _parse, gzip_bomb, measure_abuse

# A VM that stalls the loop process for > 45 ms faults it `loop_overrun` whatever the server does
# (see tests/hardware/test_runtime_process.py); any other fault is the attack getting through.
VM_TIMING_FAULTS = {"loop_overrun"}


def test_bad_options_are_named(capsys: pytest.CaptureFixture[str]) -> None:
    for argv, message in (
        (["--seconds", "1"], "--seconds"),
        (["--body-mb", "ten"], "--body-mb"),
        (["--ws-clients", "1000"], "--ws-clients"),
        (["--seconds", "5", "--login-seconds", "9"], "--login-seconds"),
    ):
        with pytest.raises(SystemExit):
            _parse(argv)
        assert f"error: {message} " in capsys.readouterr().err, argv


def test_gzip_bomb_expands_to_the_size_asked() -> None:
    import gzip

    bomb = gzip_bomb(2.0)
    assert len(bomb) < 20_000 and abs(len(gzip.decompress(bomb)) - 2_000_000) < 70_000


@pytest.mark.slow
def test_short_abuse_run_leaves_the_armed_session_running() -> None:
    args = _parse([
        "--seconds", "5", "--login-seconds", "4", "--login-workers", "8", "--body-mb", "10",
        "--ws-clients", "10", "--gzip-mb", "20", "--estop-every", "2",
    ])  # fmt: skip
    result = measure_abuse(args)
    assert set(result["fault_codes"]) <= VM_TIMING_FAULTS, result
    assert result["final_status"] == "running", result
    assert result["samples_lost"] == 0 or result["fault_codes"], result
    # the edge answered: 401 and 429 to the logins, 413/401 to every body
    assert result["login_429s"] > 0 and result["login_401s"] > 0, result
    assert result["login_other"] == 0, result
    assert result["body_rejections"] == result["bodies_sent"] > 0, result
    assert set(result["body_statuses"]) <= {401, 413}, result
    assert result["ws_clients"] == 10, result
    assert isinstance(result["gzip_status"], int) and result["gzip_status"] < 500, result
    assert result["estops_measured"] >= 1
