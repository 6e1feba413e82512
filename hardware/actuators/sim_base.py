"""What the simulated moteus and AK drivers share: a 1 ms torque loop with first-order dynamics at
the actuator output, the ankle's angle mapped back through the transmission, and the faults the
fault matrix injects (tests/hardware/test_actuator_faults.py): a hung driver (no replies), replies
lost on the way to the host, NaN replies, an over-temperature, a driver fault code, and a lost CAN
link (frames neither way).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import can
import numpy as np

from hardware.actuators.base import Transmission

# The torque reading's noise at the ankle: the ExoStride MCU's load cell's (hardware.mcu_sim.McuConfig).
ANKLE_NOISE_NM: float = 0.15


class SimulatedDriver(ABC):
    """A simulated off-the-shelf driver on its own bus handle; :meth:`advance` runs whole 1 ms steps."""

    step_s: float = 0.001
    time_constant_s: float = 0.015  # as the ExoStride MCU simulation (hardware.mcu_sim.McuConfig)

    def __init__(
        self, bus: can.BusABC, transmission: Transmission, seed: int = 0, ankle_noise_nm: float = ANKLE_NOISE_NM
    ) -> None:
        self.bus = bus
        self.transmission = transmission
        self.time_s = 0.0
        self.actual_torque_nm = 0.0  # at the actuator output
        self.target_torque_nm = 0.0
        self.position_deg = 0.0  # at the actuator output
        self.temperature_c = 32.0
        self.fault_code = 0
        self.hung = False  # firmware stuck: receives nothing, replies nothing, holds its last torque
        self.nan_replies = False
        self.link_lost = False  # the cable is cut: frames are lost both ways
        self.replies_muted = False  # replies lost on the way to the host (commands still arrive)
        self._noise_nm = ankle_noise_nm / transmission.ratio  # at the actuator output
        self._rng = np.random.default_rng(seed)

    # -- the simulated world ---------------------------------------------------------------------------
    def set_encoder_angle_deg(self, angle_deg: float) -> None:
        if math.isfinite(angle_deg):
            self.position_deg = self.transmission.actuator_deg(angle_deg)

    @property
    def measured_torque_nm(self) -> float:
        """The torque at the ankle (for the simulated participant)."""
        return self.transmission.ankle_nm(self.actual_torque_nm)

    @property
    def ankle_torque_nm(self) -> float:
        return self.measured_torque_nm

    def advance(self, dt_s: float) -> None:
        for i in range(max(0, round(dt_s / self.step_s))):
            self.time_s += self.step_s
            if i == 0:
                self._drain()
            self._firmware_step()
            alpha = self.step_s / (self.time_constant_s + self.step_s)
            self.actual_torque_nm += alpha * (self.target_torque_nm - self.actual_torque_nm)
            if abs(self.actual_torque_nm) < 1e-4 and self.target_torque_nm == 0.0:
                self.actual_torque_nm = 0.0

    def _drain(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            if self.hung or self.link_lost:
                continue
            reply = self._receive(msg)
            if reply is not None and not self.replies_muted:
                self.bus.send(reply)

    def noisy(self, torque_nm: float) -> float:
        return torque_nm + (self._rng.normal(0.0, self._noise_nm) if self._noise_nm > 0 else 0.0)

    @abstractmethod
    def _receive(self, msg: can.Message) -> can.Message | None:
        """Handle one host frame; return the reply (None: no reply)."""

    def _firmware_step(self) -> None:
        """Per-millisecond firmware duties (a watchdog, where the driver has one)."""
        return None
