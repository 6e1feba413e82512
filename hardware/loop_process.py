"""The loop process: ticks at 100 Hz, serves the server's commands between ticks, watches the server.

:class:`hardware.loop_handle.LoopProcess` starts it with multiprocessing "spawn", isolated from the
server's event loop and GIL; :func:`hardware.rig.build_rig` assembles what it runs. The types that
cross the boundary are in :mod:`hardware.channel`; docs/loop-channel.md describes the protocol.

The channel
-----------
* Commands go over a duplex Pipe and each gets an :class:`~hardware.channel.Ack`. The loop thread
  waits for commands *between* ticks (``Connection.poll`` instead of sleeping), so an e-stop reaches
  the bus within a fraction of a millisecond, not at the next tick.
* Telemetry is batched (``telemetry_batch`` ticks per :class:`~hardware.channel.Telemetry`) into a
  bounded queue; when the server does not drain it, a real-time loop drops batches (never blocking)
  and counts them; a simulated-clock loop waits, since its time stands still meanwhile (serving
  commands and stamping its heartbeat, so it is not taken for hung).
* Heartbeats both ways: the server stamps a shared CLOCK_MONOTONIC value (≥ 10 Hz); the loop stamps
  its own each tick.

When the server dies
--------------------
Heartbeat older than ``server_heartbeat_timeout_s``, the command pipe closes, the parent process is
gone, or SIGTERM (which multiprocessing sends to this daemonic child when the server exits without
closing it): the loop faults ``server_lost``, commands zero torque and sends EStop on the bus, then
stops commanding (so a real MCU also hits its command timeout), writes ``loop-exit-<session>.json``
into ``LoopConfig.exit_record_dir`` (if set; :class:`ExitRecord`) and exits.
"""

from __future__ import annotations

import gc
import json
import math
import os
import queue
import signal
import time
from ctypes import c_double
from dataclasses import asdict, dataclass, replace
from multiprocessing.connection import Connection
from multiprocessing.queues import Queue
from pathlib import Path

import numpy as np

from estimator.runtime import channels
from hardware.channel import Ack, FaultCode, FaultRecord, LoopConfig, LoopHealth, LoopState, Shutdown, Telemetry
from hardware.loop import PERIOD_S, ControlLoop, MonotonicClock, SimulatedClock, TickRecord
from hardware.lsl.settings import bridge_from_env
from hardware.realtime_priority import enable_realtime_priority
from hardware.rig import build_rig

SERVER_LOST_DRAIN_S: float = 0.2
STOPPED_TELEMETRY_TICKS: int = 25  # 4 Hz state/health updates while stopped
COMMAND_WAIT_MARGIN_S: float = 0.0015
BACKPRESSURE_POLL_S: float = 0.02
# The source works ahead (ControlLoop.prepare) only in a gap between ticks at least this long.
PREPARE_MIN_GAP_S: float = 0.006
PREPARE_AT_START_MAX_CALLS: int = 100


_SERIES = (
    "time_s", "estimate_nm_per_kg", "filtered_nm_per_kg", "ground_truth_nm_per_kg", "command_nm",
    "measured_nm", "p_stance", "stance", "encoder_deg", "speed_mps", "vertical_grf_n", "confidence",
)  # fmt: skip


def telemetry_batch(
    seq: int, records: list[TickRecord], loop: ControlLoop, health: LoopHealth, dropped: int, acks_sent: int = 0
) -> Telemetry:
    """One Telemetry from the ticks since the last one (empty while stopped: state and health only);
    ``acks_sent``: the Acks the loop had sent by the last of them."""
    series = {name: np.array([getattr(r, name) for r in records], dtype=np.float32) for name in _SERIES}
    features = np.stack([r.features for r in records]) if records else np.empty((0, len(channels.MODEL_CHANNELS)))
    imu27 = np.stack([r.imu27 for r in records]) if records else np.empty((0, len(channels.IMU_COLUMNS)))
    return Telemetry(
        seq=seq,
        **series,
        features=features.astype(np.float32),
        imu27=imu27.astype(np.float32),
        gain_target=loop.gain_target,
        gain_applied=loop.commander.gain.applied,
        state=loop.state,
        strides=[r.stride for r in records if r.stride is not None],
        health=health,
        faults=loop.new_faults(),
        orientation_deg=records[-1].orientation_deg if records else {},
        dropped_batches=dropped,
        source_ended=loop.exhausted,
        assist_scale=loop.assist_scale,
        lower_gain_when_unsure=loop.confidence_gain is not None,
        scale_changes=loop.new_scale_changes(),
        pausing=loop.pausing,
        acks_sent=acks_sent,
    )


@dataclass(frozen=True)
class McuAtExit:
    """The simulated MCU as the loop left it (``state``: its McuState in lower case)."""

    state: str
    faults: list[str]
    torque_nm: float


@dataclass(frozen=True)
class ExitRecord:
    """What a loop that lost its server leaves in ``loop-exit-<session>.json``: why, when it
    faulted (loop clock, s), how long after that the bus tap saw the first zero-torque frame (s;
    None: no tap or no frame), its state and fault history, and the simulated MCU (None: hardware)."""

    session_id: int
    reason: str
    fault_time_s: float
    zero_torque_frame_after_s: float | None
    state: LoopState
    faults: list[FaultRecord]
    mcu: McuAtExit | None

    @staticmethod
    def path(directory: str | Path, session_id: int) -> Path:
        return Path(directory) / f"loop-exit-{session_id}.json"

    def write(self, directory: str | Path) -> Path:
        """Write the record atomically (a reader never sees half of it)."""
        path = self.path(directory, self.session_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(asdict(self), indent=2))
        tmp.replace(path)
        return path

    @classmethod
    def read(cls, directory: str | Path, session_id: int) -> ExitRecord | None:
        """The record the loop of ``session_id`` wrote when it lost its server, if any."""
        path = cls.path(directory, session_id)
        if not path.is_file():
            return None
        data = json.loads(path.read_text())
        mcu = data["mcu"]
        zero_s = data["zero_torque_frame_after_s"]
        return cls(
            session_id=int(data["session_id"]),
            reason=str(data["reason"]),
            fault_time_s=float(data["fault_time_s"]),
            zero_torque_frame_after_s=None if zero_s is None else float(zero_s),
            state=LoopState(data["state"]),
            faults=[
                FaultRecord(float(f["time_s"]), str(f["wall_time_utc"]), FaultCode(f["code"]), str(f["message"]))
                for f in data["faults"]
            ],
            mcu=None
            if mcu is None
            else McuAtExit(str(mcu["state"]), [str(f) for f in mcu["faults"]], float(mcu["torque_nm"])),
        )


class LoopChild:
    """Runs in the loop process: ticks, serves commands between ticks, watches the server.

    ``server_beat``/``loop_beat``: CLOCK_MONOTONIC stamps in shared memory, the server's and this
    loop's; ``telemetry``: the bounded queue the batches go into."""

    def __init__(
        self,
        config: LoopConfig,
        conn: Connection,
        telemetry: Queue[Telemetry],
        server_beat: c_double,
        loop_beat: c_double,
    ) -> None:
        self.config = config
        self.conn = conn
        self.telemetry = telemetry
        self.server_beat = server_beat
        self.loop_beat = loop_beat
        self.parent_pid = os.getppid()
        # multiprocessing terminates daemonic children at the server's exit: leave the safe way
        signal.signal(signal.SIGTERM, self._on_sigterm)
        self.rig = build_rig(config)
        self.loop = self.rig.loop
        # Optional LSL (EXOSTRIDE_LSL; docs/lsl.md): None unless on and pylsl loads; never faults the loop.
        self.lsl = bridge_from_env(config.session_id, config.body_mass_kg)
        if self.lsl is not None:
            self.loop.tick_tap = self.lsl.on_tick
        # All of the source's first work ahead (the walker's first stride) before any tick is timed.
        for _ in range(PREPARE_AT_START_MAX_CALLS):
            if self.loop.prepare():
                break
        gc.freeze()  # everything built so far never needs scanning: keeps collector pauses short
        # Real-time precedence only once the rig is built: loading the model and the simulated world
        # at SCHED_FIFO would starve the server (and its heartbeat thread) on a 2-core machine.
        # A faster-than-real-time (simulated-clock) loop is a batch job: no precedence.
        self.scheduling = enable_realtime_priority() if config.realtime else "normal"
        self.monotonic = MonotonicClock()
        self.pending_ack_id: int | None = None
        self.seq = 0
        self.acks_sent = 0  # Acks sent so far; the last is numbered acks_sent (Ack.seq)
        self.batch_acks_sent = 0  # acks_sent at the batch's last tick
        self.dropped = 0
        self.batch: list[TickRecord] = []
        self.batch_phase: tuple[LoopState, bool] = (LoopState.STOPPED, False)  # (state, pausing) of the batch's ticks
        self.ticks_since_publish = 0
        self.skipped_ticks = 0
        self.health: LoopHealth | None = None
        self.health_at_s = 0.0
        self.running = True
        self.server_lost_reason: str | None = None

    def run(self) -> None:
        self.server_beat.value = self.monotonic.now()
        self.conn.send(("ready", self.scheduling))
        scheduled = self.loop.clock.now()
        while self.running:
            self.loop_beat.value = self.monotonic.now()
            record = self.loop.tick(scheduled)
            if isinstance(self.loop.clock, SimulatedClock):  # built so when not realtime: time moves by ticks
                self.loop.clock.advance(PERIOD_S)
            self._publish(record)
            ack = self.loop.take_ack()
            if ack is not None and self.pending_ack_id is not None:
                self._reply(self.pending_ack_id, ack)
                self.pending_ack_id = None
            self._watch_server()
            if self.server_lost_reason is not None:
                self._server_lost(self.server_lost_reason)
                return
            scheduled += PERIOD_S
            now = self.loop.clock.now()
            if now > scheduled + PERIOD_S:  # fell more than a tick behind: skip the missed ticks
                skip = math.floor((now - scheduled) / PERIOD_S)
                scheduled += skip * PERIOD_S
                self.skipped_ticks += skip
            self._prepare_ahead(scheduled)
            self._serve_until(scheduled)

    def _prepare_ahead(self, deadline_s: float) -> None:
        """Let the source work ahead in this gap between ticks (``ControlLoop.prepare``), so that
        no tick carries that work; not when a command waits (it goes first) or when the gap is
        shorter than ``PREPARE_MIN_GAP_S`` (a late tick: a later gap does it)."""
        if self.config.realtime and deadline_s - self.loop.clock.now() < PREPARE_MIN_GAP_S:
            return
        try:
            if self.conn.poll(0.0):
                return
        except (EOFError, OSError):
            return  # _serve_until finds the closed channel
        self.loop.prepare()

    def _serve_until(self, deadline_s: float) -> None:
        """Handle commands until shortly before the next tick, then sleep and spin to it.

        ``Connection.poll`` rounds its timeout up to whole milliseconds, so it stops waiting
        ``COMMAND_WAIT_MARGIN_S`` early and the clock's fine sleep-and-spin does the rest."""
        clock = self.loop.clock
        while self.running and self.server_lost_reason is None:
            remaining = deadline_s - clock.now() - COMMAND_WAIT_MARGIN_S if self.config.realtime else 0.0
            try:
                ready = self.conn.poll(max(remaining, 0.0))
            except (EOFError, OSError):
                self.server_lost_reason = "command channel closed"
                return
            if ready:
                self._serve_one()
                continue
            if remaining <= 0:
                break
        if self.config.realtime:
            clock.wait_until(deadline_s)

    def _serve_one(self) -> None:
        try:
            cmd_id, command, sent_s = self.conn.recv()
        except (EOFError, OSError):
            self.server_lost_reason = "command channel closed"
            return
        ack = self.loop.handle(command, requested_s=sent_s)
        if ack is None:
            self.pending_ack_id = cmd_id
        else:
            self._reply(cmd_id, ack)
        if isinstance(command, Shutdown):
            self.running = False

    def _reply(self, cmd_id: int, ack: Ack) -> None:
        self.acks_sent += 1
        try:
            self.conn.send((cmd_id, replace(ack, seq=self.acks_sent)))
        except (BrokenPipeError, OSError):
            self.server_lost_reason = "command channel closed"

    def _publish(self, record: TickRecord | None) -> None:
        """Batch ticks; while stopped, publish an empty batch every STOPPED_TELEMETRY_TICKS. A change
        of state (or the start or end of a pause's ramp down) ends the batch before the tick that
        saw it, so that a batch's ``state`` holds for every one of its ticks (zero torque in every
        tick of a ``paused`` or ``faulted`` batch)."""
        self.ticks_since_publish += 1
        phase = (self.loop.state, self.loop.pausing)
        if record is not None and self.batch and phase != self.batch_phase:
            self._send_batch(self.batch_phase)
        if record is not None:
            if not self.batch:
                self.batch_phase = phase
            self.batch.append(record)
            self.batch_acks_sent = self.acks_sent
        full = len(self.batch) >= self.config.telemetry_batch
        idle = record is None and self.ticks_since_publish >= STOPPED_TELEMETRY_TICKS
        if not (full or idle or (record is None and self.batch)):
            return
        self._send_batch()

    def _send_batch(self, phase: tuple[LoopState, bool] | None = None) -> None:
        """Queue the batch (``phase``: the state its ticks had, when the loop's has moved on)."""
        self.ticks_since_publish = 0
        # A batch in an earlier phase holds its ticks' state, so the Acks sent by its last tick count;
        # otherwise its state is the loop's now.
        acks_sent = self.batch_acks_sent if phase is not None else self.acks_sent
        batch = telemetry_batch(self.seq, self.batch, self.loop, self._health(), self.dropped, acks_sent)
        if phase is not None:
            batch.state, batch.pausing = phase
        self.seq += 1
        self.batch = []
        if not self.config.realtime:
            self._put_waiting(batch)
            return
        try:
            self.telemetry.put_nowait(batch)
        except queue.Full:
            self.dropped += 1

    def _put_waiting(self, batch: Telemetry) -> None:
        """Queue a batch of a simulated-clock loop, waiting for the server while the queue is full.

        Simulated time stands still while it waits, so nothing is late and nothing need be lost (a
        real-time loop drops instead). Meanwhile commands are served and the loop's heartbeat is
        stamped (waiting on the server is not hanging); a lost server or a Shutdown ends the wait,
        and the batch is dropped and counted."""
        while True:
            try:
                self.telemetry.put(batch, timeout=BACKPRESSURE_POLL_S)
                return
            except queue.Full:
                pass
            self.loop_beat.value = self.monotonic.now()
            self._watch_server()
            if self.server_lost_reason is None:
                self._serve_waiting_commands()
            if self.server_lost_reason is not None or not self.running:
                self.dropped += 1
                return

    def _serve_waiting_commands(self) -> None:
        try:
            while self.server_lost_reason is None and self.conn.poll(0.0):
                self._serve_one()
        except (EOFError, OSError):
            self.server_lost_reason = "command channel closed"

    def _health(self) -> LoopHealth:
        """Loop statistics, recomputed once per second or after an e-stop (percentiles over 60 s)."""
        now = self.monotonic.now()
        tap = self.rig.tap
        new_estop = tap is not None and self.health is not None and len(tap.latencies_s) != self.health.estops_measured
        if self.health is None or new_estop or now - self.health_at_s >= 1.0 or self.loop.state == LoopState.STOPPED:
            health = self.loop.health()
            health.skipped_ticks = self.skipped_ticks
            if self.rig.tap is not None and self.rig.tap.latencies_s:
                latencies = np.asarray(self.rig.tap.latencies_s)
                health.estop_latency_ms_p99 = float(np.percentile(latencies, 99) * 1e3)
                health.estops_measured = len(latencies)
            self.health, self.health_at_s = health, now
        return self.health

    def _on_sigterm(self, signum: int, frame: object) -> None:
        self.server_lost_reason = "terminated (SIGTERM)"

    def _watch_server(self) -> None:
        if self.server_lost_reason is not None:
            return
        age_s = self.monotonic.now() - self.server_beat.value
        if age_s > self.config.server_heartbeat_timeout_s:
            self.server_lost_reason = f"no server heartbeat for {age_s * 1e3:.0f} ms"
        elif os.getppid() != self.parent_pid:
            self.server_lost_reason = "the server process exited"

    def _server_lost(self, reason: str) -> None:
        """Fault, zero torque and e-stop on the bus, then go silent so the MCU times out too."""
        fault_s = self.loop.clock.now()
        self.loop.estop("server_lost", fault_s)
        mcu = self.rig.mcu
        for _ in range(round(SERVER_LOST_DRAIN_S / PERIOD_S)):  # silence on the bus; the exo runs on
            if mcu is not None:
                mcu.advance(PERIOD_S)
            if self.config.realtime:
                time.sleep(PERIOD_S)
        tap = self.rig.tap
        if tap is not None and self.rig.tap_bus is not None and not self.config.realtime:
            tap.pump(self.rig.tap_bus)
        if self.config.exit_record_dir:
            zero_s = tap.first_zero_after(fault_s) if tap is not None else None
            self._exit_record(reason, fault_s, zero_s).write(self.config.exit_record_dir)

    def _exit_record(self, reason: str, fault_s: float, zero_s: float | None) -> ExitRecord:
        mcu = self.rig.mcu
        return ExitRecord(
            session_id=self.config.session_id,
            reason=reason,
            fault_time_s=fault_s,
            zero_torque_frame_after_s=None if zero_s is None else zero_s - fault_s,
            state=self.loop.state,
            faults=list(self.loop.safety.history),
            mcu=None if mcu is None else McuAtExit(mcu.state.name.lower(), sorted(mcu.faults), mcu.actual_torque_nm),
        )

    def close(self) -> None:
        if self.lsl is not None:
            self.lsl.close()
        self.rig.close()


def child_main(
    config: LoopConfig, conn: Connection, telemetry: Queue[Telemetry], server_beat: c_double, loop_beat: c_double
) -> None:
    try:
        child = LoopChild(config, conn, telemetry, server_beat, loop_beat)
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    try:
        child.run()
    finally:
        child.close()
        telemetry.cancel_join_thread()  # never hang on a server that stopped draining
        telemetry.close()
