"""The server's heartbeat to one session's loop process, on a thread of its own.

The loop process faults ``server_lost`` (zero torque, exit) when the server's heartbeat stamp is
older than its timeout (0.5 s). Stamping it from the event loop let anything that stalls the event
loop for half a second (a large body being parsed, a burst of scrypt logins) end a live session.
This thread stamps it at 20 Hz whatever the event loop does, and calls the supervisor's watchdog
(``watch``) each period, so the controller watchdog cannot be starved either.

It still stops when the server is really gone:

* the server process dies: the thread dies with it;
* the session is stopped: :meth:`stop`;
* the event loop has run nothing for ``event_loop_stall_s`` (10 s), or is closed: a server whose
  event loop is wedged can neither record, nor serve an e-stop, nor stop the session, so the thread
  stops stamping and the loop process shuts down the safe way on its own timeout. Shorter stalls
  only pause recording and the API; an armed session is e-stopped by the watchdog after 3 s
  anyway, because a stalled event loop reads no dashboard heartbeats either.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from typing import Protocol

log = logging.getLogger(__name__)

HEARTBEAT_PERIOD_S = 0.05  # 20 Hz, twice the minimum the loop requires
EVENT_LOOP_STALL_S = 10.0


class Beating(Protocol):
    def heartbeat(self) -> None: ...


class LoopHeartbeat:
    """Stamps ``process.heartbeat()`` every ``period_s`` from a daemon thread (see the module doc)."""

    def __init__(
        self,
        process: Beating,
        event_loop: asyncio.AbstractEventLoop,
        name: str,
        period_s: float = HEARTBEAT_PERIOD_S,
        event_loop_stall_s: float = EVENT_LOOP_STALL_S,
    ) -> None:
        if not period_s > 0 or not event_loop_stall_s > period_s:
            raise ValueError(f"need 0 < period_s < event_loop_stall_s, got {period_s} and {event_loop_stall_s}")
        self.process = process
        self.event_loop = event_loop
        self.period_s = period_s
        self.event_loop_stall_s = event_loop_stall_s
        # Called with time.monotonic() after each stamp (the controller watchdog); must not block.
        self.watch: Callable[[float], None] | None = None
        self.event_loop_seen_at = time.monotonic()
        self.gave_up: str | None = None  # why the thread stopped stamping on its own
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop stamping (the session is over); returns at once."""
        self._stopped.set()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def event_loop_lag_s(self, now: float | None = None) -> float:
        """How long ago the event loop last ran the stamp this thread posts to it each period."""
        return (time.monotonic() if now is None else now) - self.event_loop_seen_at

    def _seen(self) -> None:  # runs on the event loop
        self.event_loop_seen_at = time.monotonic()

    def _run(self) -> None:
        while not self._stopped.is_set():
            now = time.monotonic()
            try:
                self.event_loop.call_soon_threadsafe(self._seen)
            except RuntimeError:  # the event loop is closed: the server is gone
                self.gave_up = "the server's event loop is closed"
            if self.gave_up is None and self.event_loop_lag_s(now) > self.event_loop_stall_s:
                self.gave_up = f"the server's event loop ran nothing for {self.event_loop_lag_s(now):.1f} s"
            if self.gave_up is not None:
                log.error(
                    "%s: %s; no more heartbeats, the loop process will fault server_lost",
                    self._thread.name,
                    self.gave_up,
                )
                return
            self.process.heartbeat()
            if self.watch is not None:
                try:
                    self.watch(now)
                except Exception:  # a failing watchdog must never stop the heartbeat
                    log.exception("%s: watchdog failed", self._thread.name)
            self._stopped.wait(self.period_s)
