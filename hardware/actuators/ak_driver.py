"""T-Motor/CubeMars AK actuators in MIT mode, frames from hardware/can/ak_mit.dbc through cantools.

The MIT-mode command packs position (16 bit), velocity, kp, kd and feed-forward torque (12 bit
each) into 8 bytes with per-model ranges; the reply carries id, position, velocity and torque (6
bytes; 8 on firmware that adds temperature and an error code). The host sends ``kp = kd = 0``:
a pure torque set-point. Special frames enter and exit motor mode (exit: zero current).

MIT mode has **no command timeout**: the motor holds its last set-point for as long as it has
power. The host compensates (docs/safety.md): it refreshes at 100 Hz, checks every reply's age
and content, and on every latched fault sends a zero-torque frame and exit-motor-mode, repeated by
the loop's zero frame every tick while faulted; what it cannot cover is in the residual risks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import can
import cantools

from hardware.actuators.base import (
    DEFAULT_HOST_LIMIT_NM,
    DriverReply,
    HostGuardedActuator,
    ReplyError,
    Transmission,
)

AK_DBC_PATH = Path(__file__).resolve().parent.parent / "can" / "ak_mit.dbc"
MODE_MAGIC = 0xFFFFFFFFFFFFFF
ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO = 0xFC, 0xFD, 0xFE
MASTER_ID = 0  # the id the AK's replies carry on the wire
MIN_REPLY_BYTES = 6
ANKLE_RANGE_DEG = 180.0


@dataclass(frozen=True)
class AkModel:
    """One AK model's MIT-mode layouts (names of messages in the DBC) and its torque range."""

    name: str
    command: str
    reply: str


AK_MODELS: dict[str, AkModel] = {
    "AK80-9": AkModel("AK80-9", "AK80_9_Command", "AK80_9_Reply"),
    "AK10-9": AkModel("AK10-9", "AK10_9_Command", "AK10_9_Reply"),
}


def load_ak_database() -> cantools.database.can.Database:
    return cast(cantools.database.can.Database, cantools.database.load_file(str(AK_DBC_PATH)))


def decode_signals(message: cantools.database.can.Message, data: bytes, **options: Any) -> dict[str, float]:
    """A frame's signals as numbers (choices not applied)."""
    return cast(dict[str, float], message.decode(data, decode_choices=False, **options))


def signal_range(message: cantools.database.can.Message, signal: str) -> tuple[float, float]:
    sig = message.get_signal_by_name(signal)
    if sig.minimum is None or sig.maximum is None:
        raise ValueError(f"{message.name}.{signal} has no range in ak_mit.dbc")
    return float(sig.minimum), float(sig.maximum)


class AkMitActuator(HostGuardedActuator):
    """One AK actuator (``model``, CAN id ``can_id``) driving the ankle through ``transmission``."""

    name = "ak"

    def __init__(
        self,
        bus: can.BusABC,
        clock: Callable[[], float],
        transmission: Transmission,
        model: str = "AK80-9",
        can_id: int = 1,
        limit_nm: float = DEFAULT_HOST_LIMIT_NM,
        database: cantools.database.can.Database | None = None,
    ) -> None:
        if model not in AK_MODELS:
            raise ValueError(f"unknown AK model {model!r}; known: {', '.join(AK_MODELS)}")
        if not 1 <= can_id <= 0x7F:
            raise ValueError(f"AK CAN id must be within [1, 127], got {can_id}")
        self.db = database or load_ak_database()
        self.model = AK_MODELS[model]
        self.can_id = can_id
        self._command = self.db.get_message_by_name(self.model.command)
        self._reply = self.db.get_message_by_name(self.model.reply)
        self._mode = self.db.get_message_by_name("AK_ModeFrame")
        low, high = signal_range(self._command, "t_ff_nm")
        self.actuator_limit_nm = min(abs(low), abs(high))
        # The host limit never exceeds what the frame can carry, mapped to the ankle.
        limit_nm = min(limit_nm, transmission.ratio * self.actuator_limit_nm)
        super().__init__(bus, clock, transmission, limit_nm)

    def configure_watchdog(self, timeout_s: float) -> float | None:
        """MIT mode has no command timeout to configure: None (the host compensates: docs/safety.md)."""
        return None

    def _frame(self, data: bytes) -> can.Message:
        return can.Message(arbitration_id=self.can_id, data=data, is_extended_id=False)

    def _frame_torque(self, actuator_nm: float) -> can.Message:
        limit = self.actuator_limit_nm
        torque = min(max(actuator_nm, -limit), limit)
        data = self._command.encode({"p_des_rad": 0.0, "v_des_rad_s": 0.0, "kp": 0.0, "kd": 0.0, "t_ff_nm": torque})
        return self._frame(data)

    def _mode_frame(self, code: int) -> can.Message:
        return self._frame(self._mode.encode({"mode_magic": MODE_MAGIC, "mode_code": code}))

    def _frame_stop(self) -> list[can.Message]:
        return [self._frame_torque(0.0), self._mode_frame(EXIT_MOTOR_MODE)]

    def _frame_enable(self) -> list[can.Message]:
        return [self._mode_frame(ENTER_MOTOR_MODE), self._frame_torque(0.0)]

    def _decode_reply(self, msg: can.Message) -> DriverReply | None:
        if msg.arbitration_id != MASTER_ID or msg.is_extended_id or len(msg.data) < MIN_REPLY_BYTES:
            return None
        if msg.data[0] != self.can_id:
            return None
        data = bytes(msg.data)
        raw = decode_signals(self._reply, data, scaling=False, allow_truncated=True)
        if raw["p_rad"] == 0xFFFF or raw["t_nm"] == 0xFFF or raw["v_rad_s"] == 0xFFF:
            raise ReplyError("saturated AK reply fields (all ones): not a measurement")
        signals = decode_signals(self._reply, data, allow_truncated=True)
        position_rad, torque_nm = float(signals["p_rad"]), float(signals["t_nm"])
        if abs(self.transmission.ankle_deg(math.degrees(position_rad))) > ANKLE_RANGE_DEG:
            raise ReplyError(f"position {position_rad:.3f} rad is beyond the ankle's range")
        temperature_c = float(signals["temperature_c"]) if "temperature_c" in signals else math.nan
        error = int(signals.get("error_code", 0))
        return DriverReply(math.degrees(position_rad), torque_nm, temperature_c, error)

    def torque_in_frame(self, msg: can.Message) -> float | None:
        """The torque (actuator output) a host→AK frame commands (0 for exit-motor-mode, and within one 12-bit step of
        zero, which MIT mode cannot encode exactly; None: not a command to this motor)."""
        if msg.arbitration_id != self.can_id or len(msg.data) != 8:
            return None
        data = bytes(msg.data)
        if data[:7] == MODE_MAGIC.to_bytes(7, "big"):
            return 0.0 if data[7] == EXIT_MOTOR_MODE else None
        torque = decode_signals(self._command, data)["t_ff_nm"]
        step = float(self._command.get_signal_by_name("t_ff_nm").scale)
        return 0.0 if abs(torque) <= step else torque
