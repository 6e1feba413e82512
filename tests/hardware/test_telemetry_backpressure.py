"""When the server drains telemetry slowly: a simulated-clock loop waits for it (nothing lost, still
answering commands), a real-time loop drops batches and counts them (docs/loop-channel.md)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from hardware import loop_handle
from hardware.channel import EStop, Start, Telemetry
from hardware.loop_handle import LoopProcess
from hardware.loop_process import ExitRecord
from tests.helpers.hardware import make_config

QUEUE_BATCHES = 2


def _read_slowly(loop: LoopProcess, batches: int, pause_s: float = 0.01) -> list[Telemetry]:
    """A queueful (2 batches) every ``pause_s``: far slower than a simulated-clock loop makes them."""
    out: list[Telemetry] = []
    while len(out) < batches:
        loop.heartbeat()
        out += loop.poll(0.5)
        time.sleep(pause_s)
    return out


def _contiguous(batches: list[Telemetry]) -> bool:
    return [t.seq for t in batches] == list(range(batches[0].seq, batches[0].seq + len(batches)))


@pytest.mark.slow
def test_a_simulated_clock_loop_waits_for_a_slow_server_and_still_serves_commands(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(loop_handle, "TELEMETRY_QUEUE_BATCHES", QUEUE_BATCHES)
    # A generous server timeout: this test is about back-pressure, not about losing the server.
    config = make_config(session_id=21, server_heartbeat_timeout_s=5.0, exit_record_dir=str(tmp_path))
    loop = LoopProcess.spawn(config)
    try:
        assert loop.send(Start()).ok
        batches = _read_slowly(loop, 30)
        # Not reading at all for longer than the stall limit: the loop waits, it does not hang.
        loop.stall_s = 0.3
        for _ in range(6):
            loop.heartbeat()
            time.sleep(0.1)
        assert loop.alive, "a loop waiting for the server was taken for hung"
        ack = loop.send(EStop("operator"), timeout_s=2.0)  # served while the queue is full
        assert (ack.ok, ack.state) == (True, "faulted"), ack
        batches += _read_slowly(loop, 30)
        assert batches[0].seq == 0 and _contiguous(batches)
        assert all(t.dropped_batches == 0 for t in batches)
        assert any(f.code == "estop" for t in batches for f in t.faults)
        assert {"disarmed", "faulted"} <= {t.state for t in batches}
        # Shutdown ends the wait (the server stops reading once it has sent it): a clean exit.
        loop.close()
        assert loop._process.exitcode == 0
        assert ExitRecord.read(tmp_path, 21) is None, "the loop took the shutdown for a lost server"
    finally:
        loop.close()


@pytest.mark.slow
def test_a_real_time_loop_drops_batches_for_a_slow_server_and_counts_them(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(loop_handle, "TELEMETRY_QUEUE_BATCHES", QUEUE_BATCHES)
    config = make_config(session_id=22, realtime=True, server_heartbeat_timeout_s=5.0)
    loop = LoopProcess.spawn(config)
    try:
        assert loop.send(Start()).ok
        end = time.monotonic() + 0.4  # 40 ticks, 10 batches, room for 2
        while time.monotonic() < end:
            loop.heartbeat()
            time.sleep(0.02)
        batches: list[Telemetry] = []
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            loop.heartbeat()
            batches += loop.poll(0.05)
        assert loop.alive and batches[-1].dropped_batches > 0
        # Every gap in seq is a batch counted as dropped.
        for before, after in zip(batches, batches[1:], strict=False):
            assert after.seq - before.seq - 1 == after.dropped_batches - before.dropped_batches
        assert not _contiguous(batches)
    finally:
        loop.close()
