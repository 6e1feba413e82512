"""The ExoStride MCU as an :class:`~hardware.actuators.base.Actuator`: today's DBC path, unchanged.

:class:`ExoStrideActuator` *is* the :class:`~hardware.can.host_link.HostLink` (same frames, counters,
checksums and timing: docs/can-protocol.md) with the actuator interface's read-back added. The MCU
owns the latch, the 50 ms command timeout and the 200 ms heartbeat timeout in firmware.
"""

from __future__ import annotations

import math

from hardware.actuators.base import ActuatorReadback, readback_from_status
from hardware.can.codec import MCU_FAULT_SIGNALS
from hardware.can.host_link import HostLink

# The firmware's command timeout (hardware.mcu_sim.McuConfig.command_timeout_s, docs/can-protocol.md):
# fixed in firmware, not configurable over CAN.
MCU_COMMAND_TIMEOUT_S: float = 0.05


class ExoStrideActuator(HostLink):
    """The exo's own MCU behind the actuator interface; the load cell measures the ankle torque."""

    name = "exostride"
    fault_signals = MCU_FAULT_SIGNALS

    def clear_status(self) -> None:
        self.listener.clear()

    @property
    def error_count(self) -> int:
        return self.send_failures + self.listener.error_frames + self.listener.bad_frames

    def readback(self, now_s: float) -> ActuatorReadback:
        # The MCU reports no temperature over CAN (docs/can-protocol.md).
        return readback_from_status(self.name, self.status(), None, set(), now_s)

    def configure_watchdog(self, timeout_s: float) -> float | None:
        """The MCU's command timeout is fixed in firmware; refuse any other value."""
        if not math.isclose(timeout_s, MCU_COMMAND_TIMEOUT_S):
            raise ValueError(
                f"the ExoStride MCU's command timeout is fixed at {MCU_COMMAND_TIMEOUT_S * 1e3:.0f} ms in firmware"
            )
        return MCU_COMMAND_TIMEOUT_S
