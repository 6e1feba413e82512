"""The actuator interface behind the torque command (docs/actuators.md).

The loop talks to one :class:`Actuator`: it sends an ankle torque set-point in Nm, arms and disarms,
e-stops, and reads back the newest status, normalised to the ExoStride MCU's ``McuStatus`` signal
names (``measured_torque_nm``, ``encoder_angle_deg``, ``encoder_valid``, ``mcu_state`` and one bit
per fault in :attr:`Actuator.fault_signals`) so that the loop's arming and fault checks are the
same for every driver. :class:`ActuatorReadback` is the driver-neutral health the dashboard shows.

:class:`HostGuardedActuator` is the host-side safety for drivers without the ExoStride MCU
(moteus, AK): the host keeps the arm/fault latch, clamps the torque, maps the transmission, checks
every reply (finite, in range, fault code, temperature) and puts a stop frame on the bus on every
latched fault (docs/safety.md, "Actuators without the ExoStride MCU").
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import can

from hardware.can.codec import MCU_FAULT_SIGNALS, DecodedFrame, EStopReason, HostState, McuState

# Faults a host-guarded driver adds to the MCU's bits.
FAULT_OVERTEMP = "fault_overtemp"
FAULT_DRIVER = "fault_driver"
HOST_GUARDED_FAULT_SIGNALS: tuple[str, ...] = (*MCU_FAULT_SIGNALS, FAULT_OVERTEMP, FAULT_DRIVER)


class ActuatorName(StrEnum):
    """Which actuator the loop drives (``--actuator``, ``EXOSTRIDE_ACTUATOR``)."""

    EXOSTRIDE = "exostride"  # the ExoStride MCU, its own DBC protocol (docs/can-protocol.md)
    MOTEUS = "moteus"  # mjbots moteus over CAN-FD, through the moteus package
    AK = "ak"  # T-Motor/CubeMars AK in MIT mode (hardware/can/ak_mit.dbc)


@dataclass(frozen=True)
class Transmission:
    """Actuator output → ankle: ``ankle_deg = sign × actuator_deg / ratio + zero_offset_deg`` and
    ``ankle_nm = sign × actuator_nm × ratio`` (a lossless reduction; efficiency is a residual risk)."""

    ratio: float = 1.0
    zero_offset_deg: float = 0.0
    sign: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ratio) and self.ratio > 0):
            raise ValueError(f"transmission ratio must be positive, got {self.ratio!r}")
        if self.sign not in (1.0, -1.0):
            raise ValueError(f"transmission sign must be +1 or -1, got {self.sign!r}")
        if not math.isfinite(self.zero_offset_deg):
            raise ValueError("transmission zero_offset_deg must be finite")

    def ankle_deg(self, actuator_deg: float) -> float:
        return self.sign * actuator_deg / self.ratio + self.zero_offset_deg

    def actuator_deg(self, ankle_deg: float) -> float:
        return self.sign * (ankle_deg - self.zero_offset_deg) * self.ratio

    def ankle_nm(self, actuator_nm: float) -> float:
        return self.sign * actuator_nm * self.ratio

    def actuator_nm(self, ankle_nm: float) -> float:
        return self.sign * ankle_nm / self.ratio


@dataclass(frozen=True)
class ActuatorReadback:
    """The driver-neutral health of the actuator (NaN: the driver does not report it)."""

    name: str
    angle_deg: float  # at the ankle
    torque_nm: float  # at the ankle: load cell, the driver's torque, or Kt × current
    temperature_c: float
    fault: str  # "" when none; else the latched fault bits, comma-separated
    link_ok: bool  # a valid reply within the status timeout
    reply_age_s: float


class Actuator(Protocol):
    """What the loop needs from an actuator (the ExoStride MCU's :class:`~hardware.can.host_link.HostLink`
    has it; :class:`HostGuardedActuator` gives it to drivers without that MCU)."""

    name: str
    fault_signals: tuple[str, ...]
    send_failures: int

    def receive(self) -> None: ...
    def bus_error(self) -> str | None: ...
    def clear_errors(self) -> None: ...
    def clear_status(self) -> None: ...
    @property
    def error_count(self) -> int: ...
    def send_torque(self, torque_nm: float, assist: bool) -> None: ...
    def send_estop(self, reason: EStopReason) -> None: ...
    def send_arm_sequence(self, key: int) -> None: ...
    def send_disarm(self) -> None: ...
    def send_heartbeat(self, state: HostState) -> None: ...
    def status(self) -> DecodedFrame | None: ...
    def readback(self, now_s: float) -> ActuatorReadback: ...
    def configure_watchdog(self, timeout_s: float) -> float | None: ...


@dataclass(frozen=True)
class DriverReply:
    """One decoded reply at the actuator output (SI units; NaN where the driver has no value)."""

    position_deg: float
    torque_nm: float
    temperature_c: float
    fault_code: int


class ReplyError(ValueError):
    """A reply that decodes but cannot be trusted (non-finite, out of range)."""


# A reply's temperature above this latches fault_overtemp (the moteus firmware derates from 50 °C
# board temperature; AK winding limits are higher: docs/actuators.md).
DEFAULT_MAX_TEMPERATURE_C: float = 70.0
# Host-side torque limit at the ankle, as the ExoStride MCU's (hardware.torque_command.DEVICE_LIMIT_NM
# is the commander's, tighter).
DEFAULT_HOST_LIMIT_NM: float = 45.0


class HostGuardedActuator(ABC):
    """Host-side latch, clamps, transmission and reply checks for a driver without the ExoStride MCU.

    Subclasses only encode frames (:meth:`_frame_torque`, :meth:`_frame_stop`, :meth:`_frame_enable`)
    and decode replies (:meth:`_decode_reply`); everything a safety reviewer checks lives here.
    """

    name: str = ""

    def __init__(
        self,
        bus: can.BusABC,
        clock: Callable[[], float],
        transmission: Transmission,
        limit_nm: float = DEFAULT_HOST_LIMIT_NM,
        max_temperature_c: float = DEFAULT_MAX_TEMPERATURE_C,
    ) -> None:
        if not (math.isfinite(limit_nm) and limit_nm > 0):
            raise ValueError(f"actuator limit_nm must be positive, got {limit_nm!r}")
        self.bus = bus
        self.clock = clock
        self.transmission = transmission
        self.limit_nm = limit_nm
        self.max_temperature_c = max_temperature_c
        self.fault_signals = HOST_GUARDED_FAULT_SIGNALS
        self.state = McuState.DISARMED
        self.faults: set[str] = set()
        self.send_failures = 0
        self.bad_frames = 0
        self.error_frames = 0
        self.last_error: str | None = None
        self.last_reply: DriverReply | None = None
        self._status: DecodedFrame | None = None

    # -- frames (subclasses) ------------------------------------------------------------------------
    @abstractmethod
    def _frame_torque(self, actuator_nm: float) -> can.Message:
        """A pure-torque set-point at the actuator output (no position or velocity gains)."""

    @abstractmethod
    def _frame_stop(self) -> list[can.Message]:
        """Frames that leave the driver at zero torque and unpowered (stop / exit motor mode)."""

    @abstractmethod
    def _frame_enable(self) -> list[can.Message]:
        """Frames that make the driver accept torque set-points."""

    @abstractmethod
    def _decode_reply(self, msg: can.Message) -> DriverReply | None:
        """A reply of this driver (None: not one of ours); raises ReplyError when untrustworthy."""

    @abstractmethod
    def configure_watchdog(self, timeout_s: float) -> float | None:
        """Set the driver's own command timeout; the value set, or None where the driver has none."""

    # -- the loop's interface ------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.002)
        except can.CanError:
            self.send_failures += 1
            raise

    def clamp_ankle_nm(self, torque_nm: float) -> float:
        """The host's torque limit; a non-finite set-point becomes zero (and is refused upstream)."""
        if not math.isfinite(torque_nm):
            return 0.0
        return min(max(torque_nm, -self.limit_nm), self.limit_nm)

    def send_torque(self, torque_nm: float, assist: bool) -> None:
        if not math.isfinite(torque_nm):
            raise can.CanError(f"refused a non-finite torque set-point {torque_nm!r}")
        if assist and self.state == McuState.ARMED:
            self._send(self._frame_torque(self.transmission.actuator_nm(self.clamp_ankle_nm(torque_nm))))
        else:
            self._send(self._frame_idle())

    def _frame_idle(self) -> can.Message:
        """The frame sent each tick while not assisting (zero torque; it also polls the reply)."""
        return self._frame_torque(0.0)

    def _stop(self) -> None:
        for msg in self._frame_stop():
            self._send(msg)

    def send_estop(self, reason: EStopReason) -> None:
        self.faults.add("fault_estop")
        self.state = McuState.ESTOPPED
        self._stop()

    def send_disarm(self) -> None:
        if self.state == McuState.ARMED:
            self.state = McuState.DISARMED
        self._stop()

    def send_arm_sequence(self, key: int) -> None:
        """Arm on the host (the key handshake is the MCU's; here the host owns the latch)."""
        self.faults.clear()
        self.state = McuState.ARMED
        for msg in self._frame_enable():
            self._send(msg)

    def send_heartbeat(self, state: HostState) -> None:
        """No heartbeat frame: every torque frame refreshes the driver (its watchdog, where it has one)."""
        return None

    def receive(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            if msg.is_error_frame:
                self.error_frames += 1
                self.last_error = "CAN error frame"
                continue
            try:
                reply = self._decode_reply(msg)
            except (ReplyError, ValueError) as exc:
                self.bad_frames += 1
                self.last_error = f"{self.name} reply refused: {exc}"
                continue
            if reply is not None:
                self._accept(reply)

    def _accept(self, reply: DriverReply) -> None:
        self.last_reply = reply
        if reply.fault_code:
            self._latch(FAULT_DRIVER)
        if math.isfinite(reply.temperature_c) and reply.temperature_c > self.max_temperature_c:
            self._latch(FAULT_OVERTEMP)
        signals: dict[str, float] = {
            "measured_torque_nm": self.transmission.ankle_nm(reply.torque_nm),
            "encoder_angle_deg": self.transmission.ankle_deg(reply.position_deg),
            "encoder_valid": 1,
            "mcu_state": int(self.state),
        }
        for bit in self.fault_signals:
            signals[bit] = int(bit in self.faults)
        self._status = DecodedFrame("McuStatus", signals, self.clock())

    def _latch(self, bit: str) -> None:
        """A fault the driver reported: zero torque and stop at once, latched until re-arm."""
        new = bit not in self.faults
        self.faults.add(bit)
        if self.state != McuState.ESTOPPED:
            self.state = McuState.FAULTED
        if new:
            try:
                self._stop()
            except can.CanError:
                pass  # the loop's next zero frame retries; its send path records the failure

    def bus_error(self) -> str | None:
        if self.error_frames or self.bad_frames:
            return f"CAN receive error: {self.last_error}"
        return None

    def clear_errors(self) -> None:
        self.error_frames = self.bad_frames = 0

    def clear_status(self) -> None:
        self._status = None

    @property
    def error_count(self) -> int:
        return self.send_failures + self.error_frames + self.bad_frames

    def status(self) -> DecodedFrame | None:
        return self._status

    def readback(self, now_s: float) -> ActuatorReadback:
        return readback_from_status(self.name, self._status, self.last_reply, self.faults, now_s)


# The loop's status timeout (hardware.safety.SafetyLimits.mcu_status_timeout_s), for the link flag.
LINK_TIMEOUT_S: float = 0.025


def readback_from_status(
    name: str, status: DecodedFrame | None, reply: DriverReply | None, faults: set[str], now_s: float
) -> ActuatorReadback:
    """The dashboard's health from the newest normalised status (and the driver's reply, if any)."""
    if status is None:
        return ActuatorReadback(name, math.nan, math.nan, math.nan, ",".join(sorted(faults)), False, math.inf)
    age_s = now_s - status.timestamp_s
    signals = status.signals
    angle = float(signals["encoder_angle_deg"]) if signals.get("encoder_valid") else math.nan
    bits = sorted(faults | {b for b, v in signals.items() if b.startswith("fault_") and v})
    return ActuatorReadback(
        name=name,
        angle_deg=angle,
        torque_nm=float(signals["measured_torque_nm"]),
        temperature_c=reply.temperature_c if reply is not None else math.nan,
        fault=",".join(bits),
        link_ok=age_s <= LINK_TIMEOUT_S,
        reply_age_s=age_s,
    )
