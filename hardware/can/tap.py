"""A passive listener on the bus that timestamps the torque commands actually seen on the wire.

It measures e-stop latency (from a request to the first zero-torque frame) without trusting the
sender's own bookkeeping. For an actuator other than the ExoStride MCU, ``torque_of`` reads the
set-point out of that driver's frames (:mod:`hardware.actuators.factory`).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import can

from hardware.can.codec import CanCodec, FrameError


@dataclass(frozen=True)
class TappedCommand:
    time_s: float
    torque_nm: float
    mode: int
    counter: int


class BusTap(can.Listener):
    """Records TorqueCommand frames (time on ``clock``) and resolves pending zero-torque waits."""

    def __init__(
        self,
        codec: CanCodec,
        clock: Callable[[], float] = time.monotonic,
        keep: int = 100_000,
        torque_of: Callable[[can.Message], float | None] | None = None,
    ) -> None:
        self._codec = codec
        self._torque_of = torque_of
        self._clock = clock
        self._torque_id = codec.frame_id("TorqueCommand")
        self._lock = threading.Lock()
        self.commands: deque[TappedCommand] = deque(maxlen=keep)
        self._pending: list[float] = []
        self.latencies_s: list[float] = []

    def on_message_received(self, msg: can.Message) -> None:
        if self._torque_of is not None:
            torque = self._torque_of(msg)
            if torque is not None:
                self._record(TappedCommand(self._clock(), torque, int(torque != 0.0), -1))
            return
        if msg.arbitration_id != self._torque_id:
            return
        now = self._clock()
        try:
            signals = self._codec.decode(msg, timestamp_s=now).signals
        except FrameError:
            return
        cmd = TappedCommand(now, signals["torque_cmd_nm"], int(signals["torque_mode"]), int(signals["torque_counter"]))
        self._record(cmd)

    def _record(self, cmd: TappedCommand) -> None:
        now = cmd.time_s
        with self._lock:
            self.commands.append(cmd)
            if cmd.torque_nm == 0.0 and self._pending:
                self.latencies_s.extend(now - t for t in self._pending)
                self._pending.clear()

    def expect_zero(self, requested_s: float) -> None:
        """Start timing: the next zero-torque frame closes a latency sample from ``requested_s``."""
        with self._lock:
            self._pending.append(requested_s)

    def pump(self, bus: can.BusABC) -> None:
        while (msg := bus.recv(timeout=0.0)) is not None:
            self.on_message_received(msg)

    def first_zero_after(self, t_s: float) -> float | None:
        with self._lock:
            for cmd in self.commands:
                if cmd.time_s >= t_s and cmd.torque_nm == 0.0:
                    return cmd.time_s
        return None
