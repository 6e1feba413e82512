"""The host's end of the CAN protocol: sends frames with their rolling counters, keeps the MCU status."""

from __future__ import annotations

import can

from hardware.can.codec import (
    ARM_CONFIRM_XOR,
    ArmRequest,
    CanCodec,
    DecodedFrame,
    EStopReason,
    HostState,
    RollingCounter,
    TorqueMode,
)
from hardware.can.listener import LatestValueListener


class HostLink:
    """The host's end of the CAN protocol: frames out (with counters), latest MCU status in."""

    def __init__(
        self,
        bus: can.BusABC,
        codec: CanCodec,
        listener: LatestValueListener,
        notifier: can.Notifier | None = None,
    ) -> None:
        self.bus = bus
        self.codec = codec
        self.listener = listener
        self.notifier = notifier
        self.heartbeat_enabled = True
        self.send_failures = 0
        self._counters = {name: RollingCounter() for name in ("TorqueCommand", "EStop", "ArmMode")}
        self._heartbeat_counter = 0

    def receive(self) -> None:
        """Deliver waiting frames to the listener when no :class:`can.Notifier` does it."""
        if self.notifier is None:
            self.listener.pump(self.bus)

    def bus_error(self) -> str | None:
        """Why the receive side is untrustworthy (notifier died, error frames, bad frames), if so."""
        exc = getattr(self.notifier, "exception", None) if self.notifier is not None else None
        if exc is not None:
            return f"CAN receive thread failed: {exc}"
        if self.listener.error_frames or self.listener.bad_frames:
            return f"CAN receive error: {self.listener.last_error}"
        return None

    def clear_errors(self) -> None:
        self.listener.error_frames = self.listener.bad_frames = 0

    def _send(self, name: str, signals: dict[str, float]) -> None:
        counter_signal = self.codec.counter_signal(name)
        counter = None
        if counter_signal is not None:
            counter = self._counters[name]
            signals[counter_signal] = counter.current
        try:
            self.bus.send(self.codec.encode(name, signals), timeout=0.002)
        except can.CanError:
            self.send_failures += 1
            raise
        if counter is not None:
            counter.advance()

    def send_torque(self, torque_nm: float, assist: bool) -> None:
        mode = TorqueMode.ASSIST if assist else TorqueMode.ZERO
        self._send("TorqueCommand", {"torque_cmd_nm": round(torque_nm, 2), "torque_mode": int(mode)})

    def send_estop(self, reason: EStopReason) -> None:
        self._send("EStop", {"estop_reason": int(reason)})

    def send_arm_sequence(self, key: int) -> None:
        self._send("ArmMode", {"arm_request": int(ArmRequest.ARM_REQUEST), "arm_key": key})
        self._send("ArmMode", {"arm_request": int(ArmRequest.ARM_CONFIRM), "arm_key": key ^ ARM_CONFIRM_XOR})

    def send_disarm(self) -> None:
        self._send("ArmMode", {"arm_request": int(ArmRequest.DISARM), "arm_key": 0})

    def send_heartbeat(self, state: HostState) -> None:
        if not self.heartbeat_enabled:
            return
        self._heartbeat_counter = (self._heartbeat_counter + 1) % 256
        self._send("HostHeartbeat", {"heartbeat_counter": self._heartbeat_counter, "host_state": int(state)})

    def status(self) -> DecodedFrame | None:
        return self.listener.latest("McuStatus")
