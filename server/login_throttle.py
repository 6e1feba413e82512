"""Login throttle: lockouts that slow a guesser without letting one lock the account's owner out.

Three kinds of key, each with its own rule:

* ``ip:<address>`` and ``pair:<account>@<address>`` count failures in a row. The first
  ``free_failures`` cost nothing; every further one locks the key for ``base_s × 2^k`` seconds
  (capped at ``max_s``). The pair key keeps an address locked on an account even after that
  address clears its own count by signing in to another account.
* ``user:<account>`` is only a ceiling across addresses: it locks when ``account_addresses``
  distinct addresses have failed on it within ``account_window_s``, until the oldest of those
  failures leaves the window. One address counts once, however often it fails, so a single
  attacker (whatever the lockout settings) can never lock the account for its owner; a distributed
  guesser is held to about ``account_addresses`` guesses per window. An address that signed in to
  the account within :data:`TRUST_S` is not held by the ceiling (still by its own keys), so the
  clinician at the tablet signs in even during a distributed attack.

While a key is locked the login answers 429 with ``Retry-After`` without hashing anything, so a
flood of guesses costs the server a dictionary lookup each. A success clears the address's and the
pair's count and takes that address off the account's ceiling; the other addresses' failures stay
there (the owner signing in must not hand a distributed guesser a fresh window).
State lives in memory on the event loop (no locks needed), bounded in size: the least recently
touched records are forgotten first.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import NamedTuple, TypeVar

MAX_KEYS = 10_000
MAX_ACCOUNTS = 4096
# A lockout key's failures are forgotten after this long without a new one.
FORGET_AFTER_S = 3600.0
# An address that signed in to an account is exempt from that account's ceiling for this long.
TRUST_S = 12 * 3600.0
MAX_TRUSTED_ADDRESSES = 4
ACCOUNT_ADDRESSES = 20
ACCOUNT_WINDOW_S = 900.0

ADDRESS_PREFIX, PAIR_PREFIX, ACCOUNT_PREFIX = "ip:", "pair:", "user:"


class LoginKeys(NamedTuple):
    """The keys of one login attempt: its address, its (account, address) pair and its account."""

    address: str
    pair: str
    account: str


@dataclass
class _Lockout:
    failures: int = 0
    locked_until: float = 0.0
    last_failure: float = 0.0


@dataclass
class _Account:
    # address key -> time of its last failure on this account, oldest first (at most the ceiling).
    failed_from: OrderedDict[str, float] = field(default_factory=OrderedDict)
    # address key -> until when it is exempt from the ceiling, oldest first.
    trusted: OrderedDict[str, float] = field(default_factory=OrderedDict)


_Record = TypeVar("_Record", _Lockout, _Account)


class LoginThrottle:
    """Failure counts, lockouts and account ceilings of logins (see the module docstring)."""

    def __init__(
        self,
        free_failures: int,
        base_s: float,
        max_s: float,
        clock: Callable[[], float] = time.monotonic,
        account_addresses: int = ACCOUNT_ADDRESSES,
        account_window_s: float = ACCOUNT_WINDOW_S,
    ) -> None:
        if free_failures < 1 or not (0.0 < base_s <= max_s):
            raise ValueError(f"bad login throttle: free_failures={free_failures}, base_s={base_s}, max_s={max_s}")
        if account_addresses < 2 or account_window_s <= 0.0:
            raise ValueError(
                f"bad login account ceiling: account_addresses={account_addresses} (at least 2, or one "
                f"address could lock the account), account_window_s={account_window_s}"
            )
        self.free_failures, self.base_s, self.max_s = free_failures, base_s, max_s
        self.account_addresses, self.account_window_s = account_addresses, account_window_s
        self._clock = clock
        self._lockouts: OrderedDict[str, _Lockout] = OrderedDict()
        self._accounts: OrderedDict[str, _Account] = OrderedDict()

    @staticmethod
    def address_key(client_host: str | None) -> str:
        return f"{ADDRESS_PREFIX}{client_host or 'unknown'}"

    @classmethod
    def keys(cls, client_host: str | None, username: str) -> LoginKeys:
        """The keys of a login by ``username`` (case-insensitive) from ``client_host``."""
        account, host = username.lower(), client_host or "unknown"
        return LoginKeys(cls.address_key(host), f"{PAIR_PREFIX}{account}@{host}", f"{ACCOUNT_PREFIX}{account}")

    def retry_after_s(self, keys: Iterable[str]) -> float:
        """Seconds until every key may try again (0 when none is locked).

        An account key is exempt when an address key asked with it is trusted by that account."""
        now = self._clock()
        asked = list(keys)
        addresses = [k for k in asked if k.startswith(ADDRESS_PREFIX)]
        wait = 0.0
        for key in asked:
            if key.startswith(ACCOUNT_PREFIX):
                wait = max(wait, self._account_wait_s(key, addresses, now))
            elif (lockout := self._lockouts.get(key)) is not None:
                wait = max(wait, lockout.locked_until - now)
        return wait

    def failed(self, keys: LoginKeys) -> list[str]:
        """Count a failed login; returns the keys that became locked by it."""
        now = self._clock()
        locked = [key for key in (keys.address, keys.pair) if self._count_failure(key, now)]
        if self._count_account_failure(keys.account, keys.address, now):
            locked.append(keys.account)
        return locked

    def succeeded(self, keys: LoginKeys) -> None:
        """Clear the address's and the pair's count, and trust the address on the account."""
        self._lockouts.pop(keys.address, None)
        self._lockouts.pop(keys.pair, None)
        account = self._accounts.pop(keys.account, None) or _Account()
        self._accounts[keys.account] = account
        _evict(self._accounts, MAX_ACCOUNTS)
        account.failed_from.pop(keys.address, None)
        account.trusted.pop(keys.address, None)
        account.trusted[keys.address] = self._clock() + TRUST_S
        while len(account.trusted) > MAX_TRUSTED_ADDRESSES:
            account.trusted.popitem(last=False)

    def _count_failure(self, key: str, now: float) -> bool:
        lockout = self._lockouts.pop(key, None) or _Lockout()
        if now - lockout.last_failure > FORGET_AFTER_S:
            lockout.failures = 0
        lockout.failures += 1
        lockout.last_failure = now
        excess = lockout.failures - self.free_failures
        if excess > 0:
            lockout.locked_until = now + min(self.max_s, self.base_s * 2.0 ** min(excess - 1, 30))
        self._lockouts[key] = lockout
        _evict(self._lockouts, MAX_KEYS)
        return excess > 0

    def _count_account_failure(self, key: str, address: str, now: float) -> bool:
        """Note ``address`` failing on the account; True when that brings it to the ceiling."""
        account = self._accounts.pop(key, None) or _Account()
        self._accounts[key] = account
        _evict(self._accounts, MAX_ACCOUNTS)
        self._forget_old(account, now)
        was_locked = len(account.failed_from) >= self.account_addresses
        account.failed_from.pop(address, None)
        account.failed_from[address] = now
        while len(account.failed_from) > self.account_addresses:
            account.failed_from.popitem(last=False)
        return not was_locked and len(account.failed_from) >= self.account_addresses

    def _account_wait_s(self, key: str, addresses: list[str], now: float) -> float:
        account = self._accounts.get(key)
        if account is None:
            return 0.0
        if any(account.trusted.get(a, 0.0) > now for a in addresses):
            return 0.0
        self._forget_old(account, now)
        if len(account.failed_from) < self.account_addresses:
            return 0.0
        return next(iter(account.failed_from.values())) + self.account_window_s - now

    def _forget_old(self, account: _Account, now: float) -> None:
        failed_from = account.failed_from
        while failed_from and next(iter(failed_from.values())) <= now - self.account_window_s:
            failed_from.popitem(last=False)
        while account.trusted and next(iter(account.trusted.values())) <= now:
            account.trusted.popitem(last=False)


def _evict(records: OrderedDict[str, _Record], limit: int) -> None:
    """Drop the least recently touched records beyond ``limit``."""
    while len(records) > limit:
        records.popitem(last=False)


def too_many_detail(wait_s: float) -> str:
    return f"too many failed logins; try again in {retry_after_header(wait_s)} s"


def retry_after_header(wait_s: float) -> str:
    """``Retry-After`` in whole seconds, at least 1."""
    return str(max(1, math.ceil(wait_s)))
