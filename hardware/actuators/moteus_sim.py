"""A simulated moteus controller on the virtual python-can bus, speaking the package's register protocol.

Host frames are decoded with :func:`moteus.multiplex.parse_frame` (the package's own parser); the
reply carries mode, position, velocity, torque, temperature and fault as the package's
:class:`moteus.QueryResolution` asks. Position mode here is the pure-torque subset the host uses
(``kp_scale = kd_scale = 0``): the feed-forward torque, limited to ``maximum_torque``. The
position-mode watchdog is the firmware's: no command for ``watchdog_timeout`` → mode 11 (position
timeout) at zero torque, which only a stop frame leaves (with ``servo.timeout_mode 0``: docs/actuators.md).
"""

from __future__ import annotations

import math
import struct

import can
from moteus import multiplex as mp
from moteus.protocol import Register

from hardware.actuators.base import Transmission
from hardware.actuators.moteus_driver import MODE_FAULT, MODE_POSITION, MODE_POSITION_TIMEOUT, MODE_STOPPED
from hardware.actuators.sim_base import SimulatedDriver

_REPLY_F32 = 0x20 | (mp.F32 << 2) | 1
_REPLY_INT8 = 0x20 | (mp.INT8 << 2) | 1


class SimulatedMoteus(SimulatedDriver):
    """moteus firmware as the host sees it on CAN-FD (CAN id ``can_id``, replies to the host id 0)."""

    def __init__(self, bus: can.BusABC, transmission: Transmission, can_id: int = 1, seed: int = 0) -> None:
        super().__init__(bus, transmission, seed)
        self.can_id = can_id
        self.mode = MODE_STOPPED
        self.watchdog_s = math.nan
        self.max_torque_nm = math.inf
        self._last_command_s = 0.0

    def _receive(self, msg: can.Message) -> can.Message | None:
        if (msg.arbitration_id & 0x7F) != self.can_id:
            return None
        writes = {
            s.register: s.value
            for s in mp.parse_frame(bytes(msg.data))
            if isinstance(s, mp.RegisterSubframe) and s.type == mp.SubframeType.WRITE
        }
        mode = writes.get(int(Register.MODE))
        if mode == MODE_STOPPED:
            self.mode, self.target_torque_nm = MODE_STOPPED, 0.0
        elif mode == MODE_POSITION and self.mode not in (MODE_POSITION_TIMEOUT, MODE_FAULT):
            self.mode = MODE_POSITION
            self.max_torque_nm = float(writes.get(int(Register.COMMAND_POSITION_MAX_TORQUE), math.inf))
            self.watchdog_s = float(writes.get(int(Register.COMMAND_TIMEOUT), math.nan))
            torque = float(writes.get(int(Register.COMMAND_FEEDFORWARD_TORQUE), 0.0))
            self.target_torque_nm = min(max(torque, -self.max_torque_nm), self.max_torque_nm)
            self._last_command_s = self.time_s
        if self.fault_code:
            self.mode, self.target_torque_nm = MODE_FAULT, 0.0
        return self._reply() if msg.arbitration_id & 0x8000 else None

    def _firmware_step(self) -> None:
        if self.fault_code and self.mode != MODE_FAULT:
            self.mode, self.target_torque_nm = MODE_FAULT, 0.0
        expired = self.time_s - self._last_command_s > self.watchdog_s  # NaN watchdog: never
        if self.mode == MODE_POSITION and expired:
            self.mode, self.target_torque_nm = MODE_POSITION_TIMEOUT, 0.0

    def _reply(self) -> can.Message:
        nan = self.nan_replies
        position_rev = math.nan if nan else self.position_deg / 360.0
        data = b"".join(
            (
                struct.pack("<BBb", _REPLY_INT8, int(Register.MODE), self.mode),
                struct.pack("<BBf", _REPLY_F32, int(Register.POSITION), position_rev),
                struct.pack("<BBf", _REPLY_F32, int(Register.VELOCITY), 0.0),
                struct.pack("<BBf", _REPLY_F32, int(Register.TORQUE), self.noisy(self.actual_torque_nm)),
                struct.pack("<BBf", _REPLY_F32, int(Register.TEMPERATURE), self.temperature_c),
                struct.pack("<BBb", _REPLY_INT8, int(Register.FAULT), self.fault_code),
            )
        )
        return can.Message(
            arbitration_id=(self.can_id << 8), data=data, is_extended_id=False, is_fd=True, bitrate_switch=True
        )
