"""A lab's live ankle moment from LSL as the loop's ground truth (docs/lsl.md): resolved and pulled in a
thread of its own, timestamps moved onto this machine's LSL clock with ``time_correction``."""

from __future__ import annotations

import logging
import math
import threading
from collections import deque

import pylsl

MOMENT_TYPE = "Moment"
MAX_AGE_S = 0.1  # a sample older than this at the tick is stale: the ground truth is unknown (NaN)
HISTORY_S = 2.0
RESOLVE_WAIT_S = 0.5
CORRECTION_EVERY_S = 1.0
log = logging.getLogger(__name__)


def _unit(info: pylsl.StreamInfo) -> str:
    channel = info.desc().child("channels").child("channel")
    return channel.child_value("unit").strip() if not channel.empty() else ""


def per_kg_factor(unit: str, body_mass_kg: float) -> float:
    """What turns the stream's values into Nm/kg: 1 for Nm/kg (or no unit given), 1/mass for Nm."""
    normalised = unit.replace(" ", "").lower()
    if normalised in ("", "nm/kg"):
        return 1.0
    if normalised == "nm":
        return 1.0 / body_mass_kg
    raise ValueError(f"the moment stream's unit {unit!r} is neither Nm/kg nor Nm")


class MomentInlet:
    """Latest lab moments (local LSL time, Nm/kg); :meth:`value_at` is what the loop reads, lock-free
    and without waiting. ``name`` picks a stream by name; None: the first of type ``Moment``."""

    def __init__(self, body_mass_kg: float, name: str | None = None, exclude_prefix: str = "exostride-") -> None:
        self.body_mass_kg = body_mass_kg
        self.name = name
        self.exclude_prefix = exclude_prefix
        self.samples: deque[tuple[float, float]] = deque(maxlen=int(HISTORY_S * 1000))
        self.stream_name: str | None = None
        self.correction_s = 0.0
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lsl-moment-inlet", daemon=True)
        self._thread.start()

    def value_at(self, now_s: float) -> float:
        """The newest moment stamped at or before ``now_s`` (LSL clock), NaN where none is fresher than MAX_AGE_S."""
        for stamp, value in reversed(self.samples):
            if stamp <= now_s:
                return value if now_s - stamp <= MAX_AGE_S else math.nan
        return math.nan

    def _resolve(self) -> pylsl.StreamInfo | None:
        prop, value = ("name", self.name) if self.name else ("type", MOMENT_TYPE)
        for info in pylsl.resolve_byprop(prop, value, 0, RESOLVE_WAIT_S):
            if not info.source_id().startswith(self.exclude_prefix):
                return info
        return None

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                info = self._resolve()
                if info is not None:
                    self._pull(info)
        except Exception as exc:  # LSL failing never reaches the loop: the ground truth stays unknown
            self.error = str(exc)
            log.error("LSL moment inlet stopped: %s", exc)

    def _pull(self, info: pylsl.StreamInfo) -> None:
        inlet = pylsl.StreamInlet(info, max_buflen=int(HISTORY_S) + 1, recover=True)
        full = inlet.info(timeout=2.0)
        factor = per_kg_factor(_unit(full), self.body_mass_kg)
        self.stream_name = info.name()
        log.info("LSL moment inlet: %s (%s), x%g to Nm/kg", info.name(), info.source_id(), factor)
        self.correction_s = inlet.time_correction(timeout=2.0)
        corrected_at = pylsl.local_clock()
        while not self._stop.is_set():
            # Wait for one sample, then take what else is there (pull_chunk with a timeout waits for
            # a full buffer, which would age every sample by the whole timeout).
            first, first_stamp = inlet.pull_sample(timeout=0.05)
            if first is None:
                continue
            values, stamps = inlet.pull_chunk(timeout=0.0)
            for sample, stamp in ((first, first_stamp), *zip(values, stamps, strict=True)):
                self.samples.append((stamp + self.correction_s, float(sample[0]) * factor))
            if pylsl.local_clock() - corrected_at > CORRECTION_EVERY_S:
                self.correction_s = inlet.time_correction(timeout=0.5)
                corrected_at = pylsl.local_clock()
        inlet.close_stream()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=0.5)  # a daemon thread: one stuck in liblsl does not hold the exit
