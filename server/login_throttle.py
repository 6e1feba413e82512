"""Login throttle: exponential lockout per client address and per account after repeated failures.

Each key (``ip:…`` or ``user:…``) counts its failures in a row. The first ``free_failures`` cost
nothing; every further one locks the key for ``base_s × 2^k`` seconds (capped at ``max_s``). While
a key is locked the login answers 429 with ``Retry-After`` without hashing anything, so a flood of
guesses costs the server a dictionary lookup each. A success clears the account's and the
address's count. State lives in memory on the event loop (no locks needed), bounded in size.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass

MAX_KEYS = 10_000
# A key's failures are forgotten after this long without a new one.
FORGET_AFTER_S = 3600.0


@dataclass
class _Record:
    failures: int = 0
    locked_until: float = 0.0
    last_failure: float = 0.0


class LoginThrottle:
    """Failure counts and lockouts of login keys (see the module docstring)."""

    def __init__(
        self,
        free_failures: int,
        base_s: float,
        max_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if free_failures < 1 or not (0.0 < base_s <= max_s):
            raise ValueError(f"bad login throttle: free_failures={free_failures}, base_s={base_s}, max_s={max_s}")
        self.free_failures, self.base_s, self.max_s = free_failures, base_s, max_s
        self._clock = clock
        self._records: OrderedDict[str, _Record] = OrderedDict()

    @staticmethod
    def address_key(client_host: str | None) -> str:
        return f"ip:{client_host or 'unknown'}"

    @classmethod
    def keys(cls, client_host: str | None, username: str) -> tuple[str, str]:
        return cls.address_key(client_host), f"user:{username.lower()}"

    def retry_after_s(self, keys: Iterable[str]) -> float:
        """Seconds until every key may try again (0 when none is locked)."""
        now = self._clock()
        wait = 0.0
        for key in keys:
            record = self._records.get(key)
            if record is not None:
                wait = max(wait, record.locked_until - now)
        return wait

    def failed(self, keys: Iterable[str]) -> list[str]:
        """Count a failure on each key; returns the keys that became locked by it."""
        now = self._clock()
        locked = []
        for key in keys:
            record = self._records.pop(key, None) or _Record()
            if now - record.last_failure > FORGET_AFTER_S:
                record.failures = 0
            record.failures += 1
            record.last_failure = now
            excess = record.failures - self.free_failures
            if excess > 0:
                record.locked_until = now + min(self.max_s, self.base_s * 2.0 ** min(excess - 1, 30))
                locked.append(key)
            self._records[key] = record
        while len(self._records) > MAX_KEYS:
            self._records.popitem(last=False)
        return locked

    def succeeded(self, keys: Iterable[str]) -> None:
        for key in keys:
            self._records.pop(key, None)


def too_many_detail(wait_s: float) -> str:
    return f"too many failed logins; try again in {retry_after_header(wait_s)} s"


def retry_after_header(wait_s: float) -> str:
    """``Retry-After`` in whole seconds, at least 1."""
    return str(max(1, math.ceil(wait_s)))
