"""Alignment of several sample streams (three IMUs, optionally the encoder) on a shared sample index.

Each stream pushes samples under an integer index (an unwrapped packet counter, or a timestamp
quantized to the 100 Hz grid). A sample is complete when every stream has its index. The aligner
hands out the newest complete sample and counts two kinds of loss separately: ``missing`` indices
that never became complete because some stream skipped them (a sensor gap), and ``skipped``
complete samples superseded before anyone read them (the reader was slower than the sensors).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class SampleAligner:
    def __init__(self, streams: Sequence[str], max_pending: int = 64) -> None:
        if len(set(streams)) != len(streams) or not streams:
            raise ValueError(f"streams must be distinct names, got {list(streams)}")
        self.streams = tuple(streams)
        self.max_pending = max_pending
        self._pending: dict[int, dict[str, tuple[np.ndarray, int | None]]] = {}
        self._last_emitted: int | None = None
        self.missing = 0
        self.skipped = 0

    def push(self, stream: str, index: int, values: np.ndarray, stamp: int | None = None) -> None:
        """Add one stream's sample at ``index``; ``stamp`` (the sensor's own time stamp, e.g. Xsens
        SampleTimeFine ticks) is handed back with it by :meth:`pop_latest`."""
        if stream not in self.streams:
            raise KeyError(f"unknown stream {stream!r}; expected one of {self.streams}")
        if self._last_emitted is not None and index <= self._last_emitted:
            return  # late or duplicate
        self._pending.setdefault(index, {})[stream] = (values, stamp)
        if len(self._pending) > self.max_pending:
            oldest = min(self._pending)
            del self._pending[oldest]
            self.missing += 1

    def pop_latest(self) -> tuple[int, dict[str, np.ndarray], dict[str, int | None]] | None:
        """The newest complete sample, or None; older pending indices are dropped and counted."""
        complete = [i for i, got in self._pending.items() if len(got) == len(self.streams)]
        if not complete:
            return None
        index = max(complete)
        older_complete = sum(1 for i in complete if i < index)
        previous = self._last_emitted if self._last_emitted is not None else index - 1
        gap = max(0, index - previous - 1)
        self.skipped += older_complete
        self.missing += max(0, gap - older_complete)
        got = self._pending[index]
        self._pending = {i: v for i, v in self._pending.items() if i > index}
        self._last_emitted = index
        return index, {s: got[s][0] for s in self.streams}, {s: got[s][1] for s in self.streams}
