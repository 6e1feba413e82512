"""The loop process and its channel, spawned for real (few tests: each spawn costs seconds)."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from multiprocessing.process import BaseProcess
from multiprocessing.queues import Queue
from pathlib import Path

import pytest

from hardware.channel import Ack, EStop, LoopConfig, LoopState, Rearm, SetGain, Start, Telemetry
from hardware.loop_handle import LoopProcess
from hardware.loop_process import ExitRecord
from tests.helpers.hardware import make_config


def _drain(loop: LoopProcess, seconds: float, heartbeat: bool = True) -> list[Telemetry]:
    out: list[Telemetry] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if heartbeat:
            loop.heartbeat()
        out += loop.poll(0.05)
    return out


@pytest.mark.slow
def test_commands_telemetry_and_server_loss(tmp_path: Path) -> None:
    # The widest overrun thresholds the limits allow: this test is about the channel, not timing.
    config = make_config(
        session_id=7, realtime=True, source_options={"seed": 3}, exit_record_dir=str(tmp_path),
        max_lateness_s=0.045, max_compute_s=0.045,
    )  # fmt: skip
    loop = LoopProcess.spawn(config)
    try:
        assert loop.alive
        assert loop.send(Rearm()).ok is False  # not started
        ack = loop.send(Start())
        assert (ack.ok, ack.state) == (True, "disarmed")
        bad = loop.send(SetGain(3.0))
        assert not bad.ok and "gain_fraction" in bad.message
        for _ in range(5):  # a VM stall during the re-arm faults the loop again: press it again
            ack = loop.send(Rearm(), timeout_s=3.0)
            if ack.ok or "loop_overrun" not in ack.message:
                break
        assert (ack.ok, ack.state) == (True, "armed"), ack
        telemetry = _drain(loop, 2.0)
        assert telemetry and all(t.features.shape[1] == 16 for t in telemetry)
        assert [t.seq for t in telemetry] == list(range(telemetry[0].seq, telemetry[0].seq + len(telemetry)))
        faults = {f.code: f.message for t in telemetry for f in t.faults}

        def assisted(batches: list) -> bool:
            return any(abs(c) > 0.0 for t in batches for c in t.command_nm)

        # A VM that stalls the process for > 45 ms faults the loop: the operator re-arms, as in the clinic.
        for _ in range(5):
            if assisted(telemetry) or set(faults) != {"loop_overrun"}:
                break
            loop.send(Rearm(), timeout_s=3.0)
            telemetry = _drain(loop, 2.0)
            faults = {f.code: f.message for t in telemetry for f in t.faults}
        assert assisted(telemetry), faults
        assert set(telemetry[-1].orientation_deg) == {"foot", "shank", "thigh"}
        ack = loop.send(EStop("operator"))
        assert (ack.ok, ack.state) == (True, "faulted")
        after = _drain(loop, 0.3)
        # Acks are numbered in the order sent and each batch says how many were sent by its last
        # tick, so the server can tell the batches from before the e-stop's Ack (docs/loop-channel.md).
        assert 0 < bad.seq < ack.seq
        assert [t.state for t in after if t.acks_sent >= ack.seq] and all(
            t.state == "faulted" for t in after if t.acks_sent >= ack.seq
        )
        assert all(t.acks_sent < ack.seq for t in telemetry + after if t.state == "armed")
        assert any(f.code == "estop" for t in after for f in t.faults)
        assert after[-1].command_nm[-1] == 0.0
        assert after[-1].health.estops_measured >= 1
        # The bus tap measured the e-stop (its target is checked by `exostride bench loop`, not here).
        health = after[-1].health
        assert health.estops_measured >= 1 and 0.0 <= health.estop_latency_ms_p99 < 1000.0
        assert loop.send(Rearm()).ok
        # the server goes silent: the loop must fault server_lost, zero torque and exit
        _drain(loop, 0.5)
        t_silent = time.monotonic()
        while loop.alive and time.monotonic() - t_silent < 5.0:
            time.sleep(0.05)
        assert not loop.alive
        ack = loop.send(Start())
        assert not ack.ok and "not running" in ack.message
        record = ExitRecord.read(tmp_path, 7)
        assert record is not None and "heartbeat" in record.reason
        assert record.faults[-1].code == "server_lost"
        assert record.zero_torque_frame_after_s is not None
        assert record.zero_torque_frame_after_s <= 0.030
        assert record.mcu is not None and record.mcu.state == "estopped" and abs(record.mcu.torque_nm) < 0.5
    finally:
        loop.close()


@pytest.mark.slow
def test_loop_death_and_closed_channel(tmp_path: Path) -> None:
    loop = LoopProcess.spawn(make_config(session_id=8, realtime=True, exit_record_dir=str(tmp_path)))
    try:
        assert loop.send(Start()).ok
        loop._conn.close()  # the server's end of the command channel dies
        t0 = time.monotonic()
        while loop.alive and time.monotonic() - t0 < 5.0:
            time.sleep(0.02)
        assert not loop.alive
        record = ExitRecord.read(tmp_path, 8)
        assert record is not None and record.reason == "command channel closed"
        assert loop.exit_description() == "exited with code 0; it lost its server: command channel closed"
        assert record.faults[-1].code == "server_lost"
        assert record.zero_torque_frame_after_s is not None and record.zero_torque_frame_after_s <= 0.030
    finally:
        loop.close()
    terminated = LoopProcess.spawn(make_config(session_id=10, realtime=True, exit_record_dir=str(tmp_path)))
    try:
        assert terminated.send(Start()).ok
        terminated._process.terminate()  # what multiprocessing does to daemonic children at exit
        terminated._process.join(5.0)
        record = ExitRecord.read(tmp_path, 10)
        assert record is not None and "SIGTERM" in record.reason
        assert record.faults[-1].code == "server_lost"
        assert record.zero_torque_frame_after_s is not None and record.zero_torque_frame_after_s <= 0.030
    finally:
        terminated.close()
    victim = LoopProcess.spawn(make_config(session_id=9, realtime=True))
    try:
        assert victim.send(Start()).ok
        victim.stall_s = 0.5
        assert victim.pid is not None
        os.kill(victim.pid, signal.SIGSTOP)  # hung: the process exists but its loop does not tick
        time.sleep(victim.stall_s + 0.2)
        assert not victim.alive
        ack = victim.send(EStop("operator"))
        assert not ack.ok and "hung" in ack.message and victim.exit_description().startswith("hung (no tick for")
        os.kill(victim.pid, signal.SIGKILL)
        victim._process.join(5.0)
        ack = victim.send(EStop("operator"))
        assert not ack.ok and ack.state == "faulted" and "not running" in ack.message
        assert victim.exit_description() == "killed by signal 9, SIGKILL"  # what the server records
    finally:
        victim.close()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"source": "usb"}, "source must be one of"),
        ({"gain_fraction": -0.1}, "gain_fraction"),
        ({"max_torque_nm": 0.0}, "max_torque_nm"),
        ({"body_mass_kg": 5.0}, "body_mass_kg"),
        ({"model_path": "/nonexistent/model.npz"}, "model file not found"),
        ({"source": "replay", "source_options": {}}, "source_options['path']"),
        ({"source": "hardware", "source_options": {}}, "source_options['ports']"),
        ({"telemetry_batch": 0}, "telemetry_batch"),
    ],
)
def test_bad_configuration_is_refused_before_spawning(overrides: dict, message: str) -> None:
    config: LoopConfig = make_config(**overrides)
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        LoopProcess.spawn(config)


class _RunningProcess(BaseProcess):
    """Stands in for the child process: alive, with a pid (never started)."""

    @property
    def pid(self) -> int:
        return 1

    @property
    def exitcode(self) -> int | None:
        return None

    def is_alive(self) -> bool:
        return True


def test_an_estop_is_not_held_up_by_a_pending_ack() -> None:
    """An e-stop goes on the pipe while another command still waits for its Ack, and out-of-order
    Acks reach their own waiters."""
    server_end, loop_end = mp.Pipe(duplex=True)
    telemetry: Queue[Telemetry] = mp.Queue()  # never read: this test is about commands and Acks
    beat = mp.Value("d", time.monotonic(), lock=False)
    handle = LoopProcess(_RunningProcess(), server_end, telemetry, beat, beat, make_config())
    beating = threading.Event()

    def keep_beating() -> None:
        while not beating.is_set():
            beat.value = time.monotonic()
            time.sleep(0.01)

    threading.Thread(target=keep_beating, daemon=True).start()
    rearm_ack: list[Ack] = []
    waiter = threading.Thread(target=lambda: rearm_ack.append(handle.send(Rearm(), timeout_s=2.0)))
    try:
        waiter.start()
        rearm_id, _, _ = loop_end.recv()  # the Rearm is pending: the "loop" does not answer yet
        t0 = time.monotonic()
        estop_id = handle.submit(EStop("operator"))
        assert loop_end.poll(0.05), "the e-stop waited behind the pending Rearm"
        got_id, command, sent_s = loop_end.recv()
        assert (got_id, command) == (estop_id, EStop("operator")) and sent_s >= t0
        assert time.monotonic() - t0 < 0.05
        loop_end.send((estop_id, Ack("EStop", True, "e-stop latched", LoopState.FAULTED)))
        loop_end.send((rearm_id, Ack("Rearm", False, "faulted", LoopState.FAULTED)))
        estop_ack = handle.wait_ack(estop_id, "EStop", timeout_s=1.0)
        waiter.join(2.0)
        assert (estop_ack.command, estop_ack.ok) == ("EStop", True)
        assert [(a.command, a.ok) for a in rearm_ack] == [("Rearm", False)]
        assert handle.take_ack(estop_id) is None
    finally:
        beating.set()
        server_end.close()
        loop_end.close()
        telemetry.close()
