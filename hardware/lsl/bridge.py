"""The loop's LSL hook: each tick pushed to the outlets and, where the source knows no ground truth,
filled from the lab's moment inlet. A failing LSL part logs once and turns itself off; it never
raises into the loop (docs/lsl.md)."""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from hardware.loop import TickRecord

if TYPE_CHECKING:  # pylsl is optional: the modules that need it load only when LSL is on
    from hardware.lsl.moment_inlet import MomentInlet
    from hardware.lsl.outlet import LoopOutlets

log = logging.getLogger(__name__)


class LslBridge:
    """Outlets and/or a moment inlet for one session; :meth:`on_tick` is the loop's hook."""

    def __init__(self, outlets: LoopOutlets | None, inlet: MomentInlet | None) -> None:
        self.outlets = outlets
        self.inlet = inlet
        self.push_s: deque[float] = deque(maxlen=6000)  # the last minute of hook costs

    @classmethod
    def open(cls, session_id: int, body_mass_kg: float, moment_stream: str | None) -> LslBridge:
        """Outlets for the session and an inlet for the lab's moment (raises where pylsl cannot load)."""
        from hardware.lsl.moment_inlet import MomentInlet
        from hardware.lsl.outlet import LoopOutlets

        return cls(LoopOutlets(session_id), MomentInlet(body_mass_kg, moment_stream))

    def on_tick(self, record: TickRecord) -> TickRecord:
        """Stamp the tick with the LSL clock, fill its ground truth from the lab, push it out."""
        import pylsl

        started = time.perf_counter()
        stamp = pylsl.local_clock()
        if self.inlet is not None and math.isnan(record.ground_truth_nm_per_kg):
            try:
                lab = self.inlet.value_at(stamp)
                if not math.isnan(lab):
                    record = dataclasses.replace(record, ground_truth_nm_per_kg=lab)
            except Exception as exc:
                log.error("LSL moment inlet off: %s", exc)
                self.inlet = None
        if self.outlets is not None:
            try:
                self.outlets.push(record, stamp)
            except Exception as exc:
                log.error("LSL outlets off: %s", exc)
                self.outlets = None
        self.push_s.append(time.perf_counter() - started)
        return record

    def cost_us(self) -> tuple[float, float]:
        """(median, max) of the hook's cost per tick, in µs."""
        if not self.push_s:
            return 0.0, 0.0
        values = np.fromiter(self.push_s, float) * 1e6
        return float(np.median(values)), float(values.max())

    def close(self) -> None:
        if self.inlet is not None:
            self.inlet.close()
        if self.outlets is not None:
            self.outlets.close()
