"""The state a live session reports when Acks and telemetry arrive out of order (docs/loop-channel.md,
*Ordering Acks against telemetry*): a batch made before the latest Ack is not believed."""

from __future__ import annotations

from dataclasses import replace

from hardware.channel import Ack, LoopState, Telemetry
from server.supervisor import ReportedState
from tests.helpers.hardware import make_telemetry

ARMED, DISARMED, FAULTED, STOPPED = LoopState.ARMED, LoopState.DISARMED, LoopState.FAULTED, LoopState.STOPPED


def _batch(state: LoopState, acks_sent: int) -> Telemetry:
    return replace(make_telemetry(), state=state, acks_sent=acks_sent)


def test_a_batch_from_before_a_rearms_ack_does_not_make_the_session_read_disarmed() -> None:
    reported = ReportedState()
    reported.telemetry(_batch(DISARMED, 1))  # after Start (Ack 1)
    reported.acknowledged(Ack("Rearm", True, "armed", ARMED, seq=2))
    reported.telemetry(_batch(DISARMED, 1))  # its ticks were before the MCU confirmed
    assert reported.state == ARMED
    reported.telemetry(_batch(ARMED, 2))
    reported.telemetry(_batch(FAULTED, 2))  # a fault after the re-arm: newer than its Ack
    assert reported.state == FAULTED


def test_after_an_estops_ack_no_older_batch_reads_armed_and_a_newer_one_is_believed() -> None:
    reported = ReportedState()
    reported.acknowledged(Ack("Rearm", True, "armed", ARMED, seq=4))
    reported.acknowledged(Ack("EStop", True, "e-stop latched", FAULTED, seq=5))
    for stale in (3, 4):
        reported.telemetry(_batch(ARMED, stale))
        assert reported.state == FAULTED
    # An older Ack arriving after a newer one (a Rearm answered late) does not win either.
    reported.acknowledged(Ack("Rearm", True, "armed", ARMED, seq=4))
    assert reported.state == FAULTED
    reported.acknowledged(Ack("Rearm", True, "armed", ARMED, seq=6))
    reported.telemetry(_batch(ARMED, 6))
    assert reported.state == ARMED


def test_an_unanswered_command_reports_the_last_state_until_telemetry_says_otherwise() -> None:
    reported = ReportedState()
    reported.acknowledged(Ack("Rearm", True, "armed", ARMED, seq=3))
    reported.acknowledged(Ack("Pause", False, "no acknowledgement within 1.0 s", ARMED))  # made up: seq 0
    assert reported.state == ARMED
    reported.telemetry(_batch(FAULTED, 3))
    assert reported.state == FAULTED


def test_an_ended_session_keeps_its_final_state() -> None:
    reported = ReportedState()
    reported.acknowledged(Ack("Rearm", True, "armed", ARMED, seq=2))
    reported.ended(STOPPED)
    reported.telemetry(_batch(ARMED, 99))
    assert reported.state == STOPPED
