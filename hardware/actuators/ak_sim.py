"""A simulated AK actuator in MIT mode on the virtual python-can bus (frames from ak_mit.dbc).

It replies to every frame sent to its CAN id (8 bytes: with temperature and error code), enters and
leaves motor mode on the special frames, and in motor mode follows
``kp (p_des - p) + kd (v_des - v) + t_ff`` (velocity is not modelled: v = 0), limited to the model's
range. Like the real motor it has no command timeout: it holds its last set-point.
"""

from __future__ import annotations

import math

import can

from hardware.actuators.ak_driver import (
    AK_MODELS,
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    MASTER_ID,
    MODE_MAGIC,
    SET_ZERO,
    decode_signals,
    load_ak_database,
    signal_range,
)
from hardware.actuators.base import Transmission
from hardware.actuators.sim_base import SimulatedDriver

# A fixed-point wire cannot carry NaN: the fault matrix's "NaN reply" for AK is a reply whose
# position, velocity and torque fields are all ones (saturated), which the host must refuse.
_SATURATED = bytes([0xFF] * 5)


class SimulatedAk(SimulatedDriver):
    """AK firmware in MIT mode as the host sees it (``model``, CAN id ``can_id``)."""

    def __init__(
        self, bus: can.BusABC, transmission: Transmission, model: str = "AK80-9", can_id: int = 1, seed: int = 0
    ) -> None:
        super().__init__(bus, transmission, seed)
        db = load_ak_database()
        self.can_id = can_id
        self._command = db.get_message_by_name(AK_MODELS[model].command)
        self._reply = db.get_message_by_name(AK_MODELS[model].reply)
        self.limit_nm = signal_range(self._command, "t_ff_nm")[1]
        self.motor_mode = False
        self.zero_rad = 0.0

    def _receive(self, msg: can.Message) -> can.Message | None:
        if msg.arbitration_id != self.can_id or len(msg.data) != 8:
            return None
        data = bytes(msg.data)
        if data[:7] == MODE_MAGIC.to_bytes(7, "big"):
            code = data[7]
            if code == ENTER_MOTOR_MODE:
                self.motor_mode = True
            elif code == EXIT_MOTOR_MODE:
                self.motor_mode, self.target_torque_nm = False, 0.0
            elif code == SET_ZERO:
                self.zero_rad = math.radians(self.position_deg)
        elif self.motor_mode and not self.fault_code:
            s = decode_signals(self._command, data)
            position_rad = math.radians(self.position_deg) - self.zero_rad
            torque = s["kp"] * (s["p_des_rad"] - position_rad) + s["kd"] * s["v_des_rad_s"] + s["t_ff_nm"]
            self.target_torque_nm = min(max(torque, -self.limit_nm), self.limit_nm)
        if self.fault_code:
            self.target_torque_nm = 0.0
        return self._reply_frame()

    def _reply_frame(self) -> can.Message:
        limit = self.limit_nm
        signals = {
            "motor_id": self.can_id,
            "p_rad": min(max(math.radians(self.position_deg) - self.zero_rad, -12.5), 12.5),
            "v_rad_s": 0.0,
            "t_nm": min(max(self.noisy(self.actual_torque_nm), -limit), limit),
            "temperature_c": int(min(max(round(self.temperature_c), -128), 127)),
            "error_code": self.fault_code,
        }
        data = bytearray(self._reply.encode(signals))
        if self.nan_replies:
            data[1:6] = _SATURATED
        return can.Message(arbitration_id=MASTER_ID, data=bytes(data), is_extended_id=False)
