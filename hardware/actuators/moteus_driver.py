"""mjbots moteus through the ``moteus`` package (optional extra ``actuators``; docs/actuators.md).

Frames are built by :class:`moteus.Controller` (position mode with ``kp_scale = kd_scale = 0``: a
pure feed-forward torque, the controller's ``maximum_torque`` set to the host limit, and the
position-mode watchdog ``watchdog_timeout`` in every frame) and replies parsed by
:func:`moteus.protocol.parse_message`. The frames travel as CAN-FD on python-can, the arbitration id
made as the package's :class:`moteus.Transport` makes it (source << 8 | destination, bit 15 when a
reply is wanted). A stop frame (mode 0: zero current) goes out on every latched fault.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import can

from hardware.actuators.base import (
    DEFAULT_HOST_LIMIT_NM,
    DriverReply,
    HostGuardedActuator,
    ReplyError,
    Transmission,
)

try:
    import moteus
    from moteus.protocol import Register, parse_message
except ImportError as exc:  # pragma: no cover - the extra is not installed
    raise ImportError("the moteus actuator needs the moteus package: pip install 'exostride[actuators]'") from exc

# moteus modes (the moteus reference, register 0x000)
MODE_STOPPED = 0
MODE_FAULT = 1
MODE_POSITION = 10
MODE_POSITION_TIMEOUT = 11
# Position-mode watchdog: a frame every 10 ms, so 50 ms is 5 missed frames (as the ExoStride MCU).
DEFAULT_WATCHDOG_S: float = 0.05
# moteus's rounding of CAN-FD payloads (padding bytes 0x50 are no-ops in its protocol).
_FD_SIZES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_ANKLE_RANGE_DEG = 180.0


def fd_padded(data: bytes) -> bytes:
    size = next(s for s in _FD_SIZES if s >= len(data))
    return data + b"\x50" * (size - len(data))


def arbitration_id(command: Any, can_id: int) -> int:
    """The id :class:`moteus.Transport` puts on a command (docs/actuators.md)."""
    return can_id | (0x8000 if command.reply_required else 0) | (command.source << 8) | (command.can_prefix << 16)


class MoteusActuator(HostGuardedActuator):
    """One moteus controller (CAN id ``can_id``) driving the ankle through ``transmission``."""

    name = "moteus"

    def __init__(
        self,
        bus: can.BusABC,
        clock: Callable[[], float],
        transmission: Transmission,
        can_id: int = 1,
        limit_nm: float = DEFAULT_HOST_LIMIT_NM,
        watchdog_s: float = DEFAULT_WATCHDOG_S,
    ) -> None:
        super().__init__(bus, clock, transmission, limit_nm)
        self.can_id = can_id
        self.controller = moteus.Controller(id=can_id)
        self.watchdog_s = DEFAULT_WATCHDOG_S
        self.configure_watchdog(watchdog_s)

    def configure_watchdog(self, timeout_s: float) -> float | None:
        """The position-mode watchdog (register 0x027, ``watchdog_timeout``), sent in every torque frame."""
        if not (math.isfinite(timeout_s) and 0.01 <= timeout_s <= 0.1):
            raise ValueError(f"moteus watchdog must be within [0.01, 0.1] s, got {timeout_s!r}")
        self.watchdog_s = float(timeout_s)
        return self.watchdog_s

    def _message(self, command: Any) -> can.Message:
        arb = arbitration_id(command, self.can_id)
        return can.Message(
            arbitration_id=arb,
            data=fd_padded(bytes(command.data)),
            is_extended_id=arb > 0x7FF,
            is_fd=True,
            bitrate_switch=True,
        )

    def _frame_torque(self, actuator_nm: float) -> can.Message:
        limit = self.transmission.actuator_nm(self.limit_nm) * self.transmission.sign
        return self._message(
            self.controller.make_position(
                position=math.nan,
                velocity=0.0,
                kp_scale=0.0,
                kd_scale=0.0,
                feedforward_torque=actuator_nm,
                maximum_torque=abs(limit),
                watchdog_timeout=self.watchdog_s,
                query=True,
            )
        )

    def _frame_stop(self) -> list[can.Message]:
        return [self._message(self.controller.make_stop(query=True))]

    def _frame_idle(self) -> can.Message:
        """Not assisting: a stop frame (zero current), which also leaves a cleared fault or timeout mode."""
        return self._frame_stop()[0]

    def _frame_enable(self) -> list[can.Message]:
        # A stop first clears a latched position-timeout mode (the firmware requires it).
        return self._frame_stop()

    def _decode_reply(self, msg: can.Message) -> DriverReply | None:
        source, dest = (msg.arbitration_id >> 8) & 0x7F, msg.arbitration_id & 0x7F
        if source != self.can_id or dest != 0 or msg.arbitration_id & 0x8000 or not msg.data:
            return None
        values = parse_message(msg).values
        try:
            mode = int(values[Register.MODE])
            position_rev = float(values[Register.POSITION])
            torque_nm = float(values[Register.TORQUE])
            temperature_c = float(values.get(Register.TEMPERATURE, math.nan))
            fault = int(values.get(Register.FAULT, 0))
        except (KeyError, TypeError, ValueError) as exc:
            raise ReplyError(f"moteus reply lacks a register: {exc}") from exc
        if not (math.isfinite(position_rev) and math.isfinite(torque_nm)):
            raise ReplyError(f"non-finite position {position_rev!r} or torque {torque_nm!r}")
        position_deg = position_rev * 360.0
        if abs(self.transmission.ankle_deg(position_deg)) > _ANKLE_RANGE_DEG:
            raise ReplyError(f"position {position_rev:.3f} rev is beyond the ankle's range")
        if not fault and mode in (MODE_FAULT, MODE_POSITION_TIMEOUT):
            fault = mode  # the firmware faulted, or its watchdog fired (frames stopped arriving)
        return DriverReply(position_deg, torque_nm, temperature_c, fault)


def torque_in_frame(msg: can.Message) -> float | None:
    """The feed-forward torque (actuator output) a host→moteus frame commands (0 for a stop frame; None: not a command)."""
    if not msg.arbitration_id & 0x8000 or (msg.arbitration_id >> 8) & 0x7F:
        return None
    writes = {
        s.register: s.value
        for s in moteus.multiplex.parse_frame(bytes(msg.data))
        if isinstance(s, moteus.multiplex.RegisterSubframe) and s.type == moteus.multiplex.SubframeType.WRITE
    }
    mode = writes.get(int(Register.MODE))
    if mode == MODE_STOPPED:
        return 0.0
    if mode == MODE_POSITION:
        return float(writes.get(int(Register.COMMAND_FEEDFORWARD_TORQUE), 0.0))
    return None
