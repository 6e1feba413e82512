"""The loop process and its typed command/telemetry channel to the server.

Where things live
-----------------
* The loop runs in a child process started with multiprocessing "spawn" (:meth:`LoopProcess.spawn`),
  isolated from the server's event loop and GIL.
* simulated / replay: the loop process also hosts the python-can ``virtual`` bus, the simulated MCU
  (:class:`hardware.mcu_sim.SimulatedMcu`, stepped 10 × 1 ms by the loop thread after each command,
  so the world advances in lock-step with the loop) and the simulated participant.
* hardware: the bus is the configured python-can interface (socketcan, ...) and the MCU is the exo's
  own microcontroller.

The channel
-----------
* Commands (:class:`Start`, :class:`Stop`, :class:`SetGain`, :class:`EStop`, :class:`Rearm`,
  :class:`Pause`, :class:`Resume`, :class:`Shutdown`) go over a duplex Pipe and each gets an :class:`Ack`. The loop thread waits for
  commands *between* ticks (``Connection.poll`` instead of sleeping), so an e-stop reaches the bus
  within a fraction of a millisecond, not at the next tick.
* Telemetry is batched (``telemetry_batch`` ticks per :class:`Telemetry`) into a bounded queue; when
  the server does not drain it, batches are dropped (never blocking the loop) and counted.
* Heartbeats both ways: the server stamps a shared CLOCK_MONOTONIC value (``heartbeat()``, ≥ 10 Hz);
  the loop stamps its own each tick.

When a side dies
----------------
* Server dies (heartbeat older than ``server_heartbeat_timeout_s``, the command pipe closes, the
  parent process is gone, or SIGTERM, which multiprocessing sends to this daemonic child when the
  server exits without closing it): the loop faults ``server_lost``, commands zero torque and sends EStop on
  the bus, then stops commanding (so a real MCU also hits its command timeout), writes
  ``loop-exit-<session>.json`` into ``source_options["exit_record_dir"]`` (if given) and exits.
* Loop dies or hangs (no tick for ``LOOP_STALL_S``): :attr:`LoopProcess.alive` turns False;
  :meth:`LoopProcess.send` returns a failed Ack; the MCU stops receiving commands and zeroes torque
  on its own command timeout (50 ms).
"""

from __future__ import annotations

import gc
import json
import logging
import math
import multiprocessing as mp
import os
import queue
import signal
import threading
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import can
import numpy as np

from estimator import channels
from estimator.artifact import default_model_path, load_artifact
from estimator.streaming import StreamingEstimator
from hardware.assistance_profile import (
    STANCE_AWARE,
    StanceAwareProfile,
    validate_profile,
)
from hardware.can.bus import open_bus
from hardware.can.codec import CanCodec
from hardware.can.host_link import HostLink
from hardware.can.listener import LatestValueListener
from hardware.can.tap import BusTap
from hardware.confidence_gain import (
    DEFAULT_STRIDES,
    ConfidenceGain,
    ScaleChange,
    validate_strides,
)
from hardware.loop import (
    ARMED,
    DISARMED,
    FAULTED,
    PAUSED,
    PERIOD_S,
    STOPPED,
    Ack,
    Command,
    ControlLoop,
    Estimator,
    EStop,
    LoopHealth,
    MonotonicClock,
    Pause,
    Rearm,
    Resume,
    SetGain,
    Shutdown,
    SimulatedClock,
    Start,
    Stop,
    TickRecord,
)
from hardware.mcu_sim import SimulatedMcu
from hardware.safety import FaultRecord, SafetyLimits, SafetySupervisor
from hardware.sources.base import SensorSource
from hardware.sources.replay import ReplaySource
from hardware.sources.simulated import SimulatedSource
from hardware.sources.xsens import XsensSource
from hardware.stride_monitor import StrideEvent
from hardware.torque_command import (
    GainRamp,
    TorqueCommander,
    TorqueLimits,
    validate_gain_fraction,
)

__all__ = [
    "ARMED", "DISARMED", "FAULTED", "PAUSED", "STOPPED", "Ack", "EStop", "FaultRecord", "LoopConfig", "LoopHealth",
    "LoopProcess", "Pause", "Rearm", "Resume", "SetGain", "Shutdown", "Start", "Stop", "StrideEvent", "Telemetry", "exit_record",
]  # fmt: skip

log = logging.getLogger(__name__)

SOURCES: tuple[str, ...] = ("simulated", "replay", "hardware")
SPAWN_TIMEOUT_S: float = 60.0
SERVER_LOST_DRAIN_S: float = 0.2
TELEMETRY_QUEUE_BATCHES: int = 256
STOPPED_TELEMETRY_TICKS: int = 25  # 4 Hz state/health updates while stopped
LOOP_STALL_S: float = 2.0  # a loop thread silent this long counts as dead
COMMAND_WAIT_MARGIN_S: float = 0.0015
ACK_POLL_S: float = 0.02


@dataclass(frozen=True)
class LoopConfig:
    """Everything a loop process needs; validated in the server before spawning."""

    session_id: int
    body_mass_kg: float
    gain_fraction: float
    max_torque_nm: float
    model_path: str
    source: str
    source_options: dict = field(default_factory=dict)
    can_interface: str = "virtual"
    can_channel: str = "exostride"
    realtime: bool = True
    server_heartbeat_timeout_s: float = 0.5
    telemetry_batch: int = 4
    # Overrun thresholds of the safety supervisor (see SafetyLimits; bounded below the MCU timeout).
    max_lateness_s: float = SafetyLimits.max_lateness_s
    max_compute_s: float = SafetyLimits.max_compute_s
    # "Lower assistance when unsure" (hardware.confidence_gain): off by default.
    lower_gain_when_unsure: bool = False
    unsure_strides: int = DEFAULT_STRIDES
    # The assistance profile (hardware.assistance_profile): proportional by default.
    assistance_profile: str = "proportional"
    swing_df_floor_nm: float | None = None

    def safety_limits(self) -> SafetyLimits:
        return SafetyLimits(max_lateness_s=self.max_lateness_s, max_compute_s=self.max_compute_s)

    def validate(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        validate_gain_fraction(self.gain_fraction)
        TorqueLimits(self.max_torque_nm)
        TorqueCommander(self.body_mass_kg, TorqueLimits(self.max_torque_nm), GainRamp())
        if self.model_path and not Path(self.model_path).is_file():
            raise ValueError(f"model file not found: {self.model_path}")
        if self.source == "replay" and "path" not in self.source_options:
            raise ValueError("replay source needs source_options['path'] (a trial file)")
        if self.source == "hardware" and "ports" not in self.source_options:
            raise ValueError("hardware source needs source_options['ports'] ({segment: serial device})")
        if not 1 <= self.telemetry_batch <= 100:
            raise ValueError(f"telemetry_batch must be within [1, 100], got {self.telemetry_batch}")
        if not self.server_heartbeat_timeout_s > 0:
            raise ValueError("server_heartbeat_timeout_s must be positive")
        self.safety_limits()
        validate_strides(self.unsure_strides)
        validate_profile(self.assistance_profile, self.swing_df_floor_nm)


@dataclass
class Telemetry:
    """One batch of ticks (4 = 25 Hz by default), with state, health, new strides and new faults.

    Per tick: the loop's signals, the 16 model inputs (``features``, NaN on unusable ticks) and the
    raw sensor row (``imu27`` (n, 27) in ``IMU_COLUMNS`` order, ``encoder_deg``, ``speed_mps``,
    ``vertical_grf_n``; NaN where the source does not know them), so that a recording can be
    exported as a complete trial file (docs/data-format.md).
    """

    seq: int
    time_s: np.ndarray
    estimate_nm_per_kg: np.ndarray
    filtered_nm_per_kg: np.ndarray
    ground_truth_nm_per_kg: np.ndarray
    command_nm: np.ndarray
    measured_nm: np.ndarray
    p_stance: np.ndarray
    stance: np.ndarray
    features: np.ndarray
    imu27: np.ndarray
    encoder_deg: np.ndarray
    speed_mps: np.ndarray
    vertical_grf_n: np.ndarray
    gain_target: float
    gain_applied: float
    state: str
    strides: list[StrideEvent]
    health: LoopHealth
    faults: list[FaultRecord]
    orientation_deg: dict[str, tuple[float, float, float]]
    dropped_batches: int = 0
    # The source ran out (a replayed trial without looping): this batch holds the last samples.
    source_ended: bool = False
    # Per tick: the estimate's confidence in [0, 1], NaN unknown (None: a sender without it).
    confidence: np.ndarray | None = None
    # The confidence scale of the gain at the batch's end, whether the setting is on, and its changes.
    assist_scale: float = 1.0
    lower_gain_when_unsure: bool = False
    scale_changes: list[ScaleChange] = field(default_factory=list)
    # Armed with the gain ramping to zero after a Pause (the state turns "paused" at zero).
    pausing: bool = False


_SERIES = (
    "time_s", "estimate_nm_per_kg", "filtered_nm_per_kg", "ground_truth_nm_per_kg", "command_nm",
    "measured_nm", "p_stance", "stance", "encoder_deg", "speed_mps", "vertical_grf_n", "confidence",
)  # fmt: skip


def telemetry_batch(
    seq: int, records: list[TickRecord], loop: ControlLoop, health: LoopHealth, dropped: int
) -> Telemetry:
    """One Telemetry from the ticks since the last one (empty while stopped: state and health only)."""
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
    )


# -- building a loop from configuration -------------------------------------------------------
@dataclass
class LoopRig:
    """A loop and what it owns (buses, notifiers, the simulated MCU, the bus tap)."""

    loop: ControlLoop
    buses: list[can.BusABC]
    notifiers: list[can.Notifier]
    mcu: SimulatedMcu | None
    tap: BusTap | None
    tap_bus: can.BusABC | None
    channel: str

    def close(self) -> None:
        for notifier in self.notifiers:
            notifier.stop(timeout=0.5)
        for bus in self.buses:
            bus.shutdown()
        self.loop.source.close()


def _load_estimator(model_path: str) -> StreamingEstimator:
    return StreamingEstimator(load_artifact(model_path or default_model_path()))


def check_model_supports(config: LoopConfig, estimator: Estimator) -> None:
    """Refuse settings the model cannot serve: the stance-aware profile needs a stance head (TCN2OUT),
    "lower assistance when unsure" needs confidence statistics (else the confidence is always unknown)."""
    model = getattr(estimator, "model_id", "") or "the model"
    if config.assistance_profile == STANCE_AWARE and getattr(estimator, "kind", None) != "tcn2out":
        raise ValueError(
            f"assistance_profile {STANCE_AWARE!r} needs a model with a stance head (tcn2out); "
            f"{model} is {getattr(estimator, 'kind', 'of unknown kind')}: choose 'proportional' or a tcn2out model"
        )
    if config.lower_gain_when_unsure and not getattr(estimator, "has_confidence", False):
        raise ValueError(
            f"lower_gain_when_unsure needs a model with confidence statistics; {model} has none "
            "(attach them with `exostride attach-confidence`, or turn the setting off)"
        )


def _build_source(config: LoopConfig, mcu: SimulatedMcu | None) -> SensorSource:
    options = {k: v for k, v in config.source_options.items() if k != "exit_record_dir"}
    if config.source == "simulated":
        if mcu is None:
            raise ValueError("the simulated source walks against the simulated MCU, and none was built")
        exo = mcu
        return SimulatedSource.from_options(options, assist_torque_nm=lambda: exo.measured_torque_nm)
    if config.source == "replay":
        return ReplaySource(
            options["path"], loop=bool(options.get("loop", True)), cohort=str(options.get("cohort", "post_stroke"))
        )
    return XsensSource.from_options(options)


def build_rig(
    config: LoopConfig,
    realtime: bool | None = None,
    estimator: Estimator | None = None,
    source: SensorSource | None = None,
    clock: SimulatedClock | MonotonicClock | None = None,
) -> LoopRig:
    """Assemble the loop of ``config``. ``estimator``/``source``/``clock`` override for tests."""
    realtime = config.realtime if realtime is None else realtime
    model: Estimator = estimator if estimator is not None else _load_estimator(config.model_path)
    check_model_supports(config, model)  # before any bus is opened
    clock = clock or (MonotonicClock() if realtime else SimulatedClock())
    codec = CanCodec()
    simulated_world = config.source in ("simulated", "replay")
    # virtual buses are per process; a unique name keeps several rigs in one process apart
    channel = f"{config.can_channel}-{os.getpid()}-{id(codec):x}" if simulated_world else config.can_channel
    interface = "virtual" if simulated_world else config.can_interface
    host_bus = open_bus(interface, channel)
    buses: list[can.BusABC] = [host_bus]
    notifiers: list[can.Notifier] = []
    listener = LatestValueListener(codec, clock=clock.now)
    if realtime and not simulated_world:
        # a real MCU sends asynchronously: a Notifier thread receives and timestamps its frames. The
        # simulated MCU runs in the loop thread, so its frames are received synchronously instead.
        notifiers.append(can.Notifier(host_bus, [listener], timeout=0.1))
    link = HostLink(host_bus, codec, listener, notifiers[0] if notifiers else None)
    mcu = None
    if simulated_world:
        mcu_bus = open_bus("virtual", channel)
        buses.append(mcu_bus)
        mcu = SimulatedMcu(mcu_bus, codec, seed=int(config.source_options.get("seed", 0)))
    tap: BusTap | None = None
    tap_bus: can.BusABC | None = None
    try:
        tap_bus = open_bus(interface, channel)
    except can.CanInitializationError:
        pass  # an interface that cannot be opened twice: no independent tap
    else:
        tap = BusTap(codec, clock=clock.now)
        buses.append(tap_bus)
        if realtime:  # an independent observer of the wire
            notifiers.append(can.Notifier(tap_bus, [tap], timeout=0.1))
    profile = StanceAwareProfile(config.swing_df_floor_nm) if config.assistance_profile == STANCE_AWARE else None
    commander = TorqueCommander(
        config.body_mass_kg, TorqueLimits(config.max_torque_nm), GainRamp(config.gain_fraction), profile
    )
    loop = ControlLoop(
        source=source or _build_source(config, mcu),
        estimator=model,
        commander=commander,
        link=link,
        clock=clock,
        supervisor=SafetySupervisor(config.safety_limits()),
        device=mcu,
        on_estop_sent=tap.expect_zero if tap is not None else None,
        confidence_gain=ConfidenceGain(config.unsure_strides) if config.lower_gain_when_unsure else None,
    )
    return LoopRig(loop, buses, notifiers, mcu, tap, tap_bus, channel)


# -- the child process ------------------------------------------------------------------------------
RT_PRIORITY_ENV = "EXOSTRIDE_RT_PRIORITY"
DEFAULT_RT_PRIORITY = 50
LOOP_NICENESS = -10  # the fallback: outrank the web server and its viewers under the normal scheduler


def _requested_rt_priority() -> int:
    text = os.environ.get(RT_PRIORITY_ENV, "")
    try:
        return int(text) if text.strip() else DEFAULT_RT_PRIORITY
    except ValueError:
        log.warning("%s=%r is not an integer; using %d", RT_PRIORITY_ENV, text, DEFAULT_RT_PRIORITY)
        return DEFAULT_RT_PRIORITY


def enable_realtime_priority() -> str:
    """Give this process's thread (and the threads it starts later) precedence for the CPU.

    SCHED_FIFO at ``EXOSTRIDE_RT_PRIORITY`` (default 50) where permitted (root or CAP_SYS_NICE; Linux
    throttles real-time threads at 95 % of a core, so a runaway loop cannot lock the machine), as a
    control loop on a Raspberry Pi with PREEMPT_RT would run; else nice -10 where permitted; else
    nothing. ``EXOSTRIDE_RT_PRIORITY=0`` turns it off. Returns and logs what it got:
    ``"SCHED_FIFO 50"``, ``"nice -10"`` or ``"normal"``."""
    priority = _requested_rt_priority()
    if priority <= 0:
        got = "normal"
        log.info("loop process %d: real-time priority off (%s=%d)", os.getpid(), RT_PRIORITY_ENV, priority)
        return got
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        got = f"SCHED_FIFO {priority}"
    except (AttributeError, PermissionError, OSError) as fifo_exc:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, LOOP_NICENESS)
            got = f"nice {LOOP_NICENESS}"
        except (AttributeError, PermissionError, OSError) as nice_exc:
            got = "normal"
            log.info(
                "loop process %d: no SCHED_FIFO (%s), no nice %d (%s)", os.getpid(), fifo_exc, LOOP_NICENESS, nice_exc
            )
    log.info("loop process %d scheduling: %s", os.getpid(), got)
    return got


class _LoopChild:
    """Runs in the loop process: ticks, serves commands between ticks, watches the server."""

    def __init__(self, config: LoopConfig, conn: Connection, telemetry: Any, server_beat: Any, loop_beat: Any) -> None:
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
        gc.freeze()  # everything built so far never needs scanning: keeps collector pauses short
        # Real-time precedence only once the rig is built: loading the model and the simulated world
        # at SCHED_FIFO would starve the server (and its heartbeat thread) on a 2-core machine.
        # A faster-than-real-time (simulated-clock) loop is a batch job: no precedence.
        self.scheduling = enable_realtime_priority() if config.realtime else "normal"
        self.monotonic = MonotonicClock()
        self.pending_ack_id: int | None = None
        self.seq = 0
        self.dropped = 0
        self.batch: list[TickRecord] = []
        self.batch_phase: tuple[str, bool] = (STOPPED, False)  # (state, pausing) of the batch's ticks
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
                self._server_lost()
                return
            scheduled += PERIOD_S
            now = self.loop.clock.now()
            if now > scheduled + PERIOD_S:  # fell more than a tick behind: skip the missed ticks
                skip = math.floor((now - scheduled) / PERIOD_S)
                scheduled += skip * PERIOD_S
                self.skipped_ticks += skip
            self._serve_until(scheduled)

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
        try:
            self.conn.send((cmd_id, ack))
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
        full = len(self.batch) >= self.config.telemetry_batch
        idle = record is None and self.ticks_since_publish >= STOPPED_TELEMETRY_TICKS
        if not (full or idle or (record is None and self.batch)):
            return
        self._send_batch()

    def _send_batch(self, phase: tuple[str, bool] | None = None) -> None:
        """Queue the batch (``phase``: the state its ticks had, when the loop's has moved on)."""
        self.ticks_since_publish = 0
        batch = telemetry_batch(self.seq, self.batch, self.loop, self._health(), self.dropped)
        if phase is not None:
            batch.state, batch.pausing = phase
        self.seq += 1
        self.batch = []
        try:
            self.telemetry.put_nowait(batch)
        except queue.Full:
            self.dropped += 1

    def _health(self) -> LoopHealth:
        """Loop statistics, recomputed once per second or after an e-stop (percentiles over 60 s)."""
        now = self.monotonic.now()
        tap = self.rig.tap
        new_estop = tap is not None and self.health is not None and len(tap.latencies_s) != self.health.estops_measured
        if self.health is None or new_estop or now - self.health_at_s >= 1.0 or self.loop.state == STOPPED:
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

    def _server_lost(self) -> None:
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
        self._write_exit_record(fault_s, tap.first_zero_after(fault_s) if tap is not None else None)

    def _write_exit_record(self, fault_s: float, zero_s: float | None) -> None:
        directory = self.config.source_options.get("exit_record_dir")
        if not directory:
            return
        mcu = self.rig.mcu
        record = {
            "session_id": self.config.session_id,
            "reason": self.server_lost_reason,
            "fault_time_s": fault_s,
            "zero_torque_frame_after_s": None if zero_s is None else zero_s - fault_s,
            "state": self.loop.state,
            "faults": [asdict(r) for r in self.loop.safety.history],
            "mcu": None
            if mcu is None
            else {"state": mcu.state.name.lower(), "faults": sorted(mcu.faults), "torque_nm": mcu.actual_torque_nm},
        }
        path = Path(directory) / f"loop-exit-{self.config.session_id}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(record, indent=2))
        tmp.replace(path)

    def close(self) -> None:
        self.rig.close()


def _child_main(config: LoopConfig, conn: Connection, telemetry: Any, server_beat: Any, loop_beat: Any) -> None:
    try:
        child = _LoopChild(config, conn, telemetry, server_beat, loop_beat)
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    try:
        child.run()
    finally:
        child.close()
        telemetry.cancel_join_thread()  # never hang on a server that stopped draining
        telemetry.close()


# -- the server's handle ------------------------------------------------------------------------------
class LoopProcess:
    """The server's handle on one loop process (see the module docstring for failure behaviour)."""

    def __init__(self, process: mp.process.BaseProcess, conn: Connection, telemetry: Any, server_beat: Any,
                 loop_beat: Any, config: LoopConfig) -> None:  # fmt: skip
        self._process = process
        self._conn = conn
        self._telemetry = telemetry
        self._server_beat = server_beat
        self._loop_beat = loop_beat
        self.config = config
        self._send_lock = threading.Lock()  # one writer on the pipe at a time
        self._recv_lock = threading.Lock()  # one reader; Acks for others wait in _acks
        self._acks: dict[int, Ack] = {}
        self._next_id = 0
        self.last_state = STOPPED
        self.stall_s = LOOP_STALL_S
        self.scheduling = "normal"  # what the loop got: "SCHED_FIFO 50", "nice -10" or "normal"

    @classmethod
    def spawn(cls, config: LoopConfig, timeout_s: float = SPAWN_TIMEOUT_S) -> LoopProcess:
        """Start the loop process and wait until it is ready (raises RuntimeError if it fails)."""
        config.validate()
        ctx = mp.get_context("spawn")
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        telemetry = ctx.Queue(maxsize=TELEMETRY_QUEUE_BATCHES)
        server_beat = ctx.Value("d", time.monotonic(), lock=False)
        loop_beat = ctx.Value("d", 0.0, lock=False)
        process = ctx.Process(
            target=_child_main,
            args=(config, child_conn, telemetry, server_beat, loop_beat),
            name=f"exostride-loop-{config.session_id}",
            daemon=True,
        )
        process.start()
        child_conn.close()
        deadline = time.monotonic() + timeout_s
        while not parent_conn.poll(0.05):
            server_beat.value = time.monotonic()
            if not process.is_alive() or time.monotonic() > deadline:
                process.kill()
                raise RuntimeError(f"loop process for session {config.session_id} failed to start")
        kind, detail = parent_conn.recv()
        loop_beat.value = time.monotonic()
        if kind != "ready":
            process.join(2.0)
            raise RuntimeError(f"loop process for session {config.session_id} failed to start: {detail}")
        handle = cls(process, parent_conn, telemetry, server_beat, loop_beat, config)
        handle.scheduling = str(detail)
        log.info("loop process %s (session %s) runs with scheduling %s", process.pid, config.session_id, detail)
        return handle

    @property
    def pid(self) -> int | None:
        return self._process.pid

    @property
    def alive(self) -> bool:
        """The process runs and its loop thread ticked within ``stall_s`` (a hung loop is dead)."""
        return self._process.is_alive() and self.loop_heartbeat_age_s() < self.stall_s

    def heartbeat(self) -> None:
        """Tell the loop the server is alive; call at ≥ 10 Hz."""
        self._server_beat.value = time.monotonic()

    def send(self, command: Command, timeout_s: float = 1.0) -> Ack:
        """Send one command and wait for its Ack; a dead loop gives a failed Ack, never an exception."""
        cmd_id = self.submit(command)
        return self.wait_ack(cmd_id, type(command).__name__, timeout_s)

    def submit(self, command: Command) -> int:
        """Write one command to the pipe at once and return its id (0: the loop is dead or hung).

        Never waits for another command's Ack: an e-stop submitted while a Rearm waits for the MCU
        goes out immediately. Collect the Ack with :meth:`wait_ack` or :meth:`take_ack`."""
        if not self.alive:
            return 0
        with self._send_lock:
            self._next_id += 1
            cmd_id = self._next_id
            try:
                self._conn.send((cmd_id, command, time.monotonic()))
            except (BrokenPipeError, OSError):
                return 0
        return cmd_id

    def take_ack(self, cmd_id: int) -> Ack | None:
        """The Ack of ``cmd_id`` if it has arrived (never blocks; for an event loop to poll)."""
        if cmd_id in self._acks:
            return self._acks.pop(cmd_id)
        self._receive(0.0)
        return self._acks.pop(cmd_id, None)

    def wait_ack(self, cmd_id: int, name: str, timeout_s: float = 1.0) -> Ack:
        """Wait up to ``timeout_s`` for the Ack of a submitted command (failed Ack on a dead loop)."""
        deadline = time.monotonic() + timeout_s
        while cmd_id and (remaining := deadline - time.monotonic()) > 0:
            ack = self._acks.pop(cmd_id, None)
            if ack is not None:
                return ack
            if not self._receive(min(remaining, ACK_POLL_S)) or not (self.alive or cmd_id in self._acks):
                break
        return self._acks.pop(cmd_id, None) or self.no_ack(cmd_id, name, timeout_s)

    def no_ack(self, cmd_id: int, name: str, timeout_s: float) -> Ack:
        """The failed Ack of a command that got no answer: the loop is dead or hung, or it timed out."""
        if cmd_id == 0 or not self.alive:
            return self._dead_ack(name)
        return Ack(name, False, f"no acknowledgement within {timeout_s:.1f} s", self.last_state)

    def _receive(self, timeout_s: float) -> bool:
        """Move the Acks that arrive within ``timeout_s`` into ``_acks``; one reader at a time (others
        just wait a moment). False when the channel is closed."""
        if not self._recv_lock.acquire(timeout=timeout_s):
            return True
        try:
            while self._conn.poll(timeout_s):
                reply_id, ack = self._conn.recv()
                self.last_state = ack.state
                self._acks[reply_id] = ack
                timeout_s = 0.0
        except (EOFError, OSError):
            return False
        finally:
            self._recv_lock.release()
        return True

    def _dead_ack(self, name: str) -> Ack:
        if self._process.is_alive():
            return Ack(name, False, f"loop process is hung (no tick for {self.loop_heartbeat_age_s():.1f} s)", FAULTED)
        return Ack(name, False, f"loop process is not running (exit code {self._process.exitcode})", FAULTED)

    def poll(self, timeout_s: float = 0.0) -> list[Telemetry]:
        """Telemetry batches received so far (waits up to ``timeout_s`` for the first)."""
        out: list[Telemetry] = []
        try:
            out.append(self._telemetry.get(timeout=timeout_s) if timeout_s > 0 else self._telemetry.get_nowait())
            while True:
                out.append(self._telemetry.get_nowait())
        except (queue.Empty, OSError, EOFError, ValueError):
            pass
        if out:
            self.last_state = out[-1].state
        return out

    def loop_heartbeat_age_s(self) -> float:
        return time.monotonic() - self._loop_beat.value

    def exit_description(self) -> str:
        """Why the loop is gone, in words: "killed by signal 9, SIGKILL", "exited with code 1",
        "hung (no tick for 2.3 s)", with the reason from its exit record when it lost its server."""
        if self._process.is_alive():
            return f"hung (no tick for {self.loop_heartbeat_age_s():.1f} s)"
        code = self._process.exitcode
        if code is not None and code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = "unknown signal"
            text = f"killed by signal {-code}, {name}"
        else:
            text = f"exited with code {code}"
        directory = self.config.source_options.get("exit_record_dir")
        record = exit_record(directory, self.config.session_id) if directory else None
        if record is not None and record.get("reason"):
            text += f"; it lost its server: {record['reason']}"
        return text

    def close(self, timeout_s: float = 3.0) -> None:
        """Shut the loop down (zero torque, disarm) and reap the process."""
        if self.alive:
            self.send(Shutdown(), timeout_s=1.0)
            self._process.join(timeout_s)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(1.0)
        self._conn.close()
        self._telemetry.cancel_join_thread()
        self._telemetry.close()


def exit_record(directory: str | Path, session_id: int) -> Mapping[str, Any] | None:
    """The exit record a loop wrote when it lost its server, if any."""
    path = Path(directory) / f"loop-exit-{session_id}.json"
    return json.loads(path.read_text()) if path.is_file() else None
