"""Accounts and sign-in: scrypt password hashes, opaque bearer tokens stored as SHA-256 digests.

A token is 32 random bytes handed to the client once (JSON body and HttpOnly cookie); the server keeps
only its digest in ``auth_tokens`` with an expiry, so logout and expiry are a row update and a stolen
database grants nothing.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import re
import secrets
import time
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from enum import StrEnum
from typing import TYPE_CHECKING

import anyio
from sqlalchemy import select
from sqlalchemy.orm import Session as OrmSession

from server.db.models import AuthToken, User

if TYPE_CHECKING:
    from server.db.engine import Database

COOKIE_NAME = "exostride_session"

# scrypt cost: 2^14 × 8 × 128 B = 16 MiB per hash, ~50 ms on a Raspberry Pi class core.
_SCRYPT_N, _SCRYPT_R, _SCRYPT_P, _SCRYPT_LEN = 2**14, 8, 1, 32


class Role(StrEnum):
    viewer = "viewer"
    operator = "operator"
    admin = "admin"

    @property
    def rank(self) -> int:
        return ("viewer", "operator", "admin").index(self.value)

    def at_least(self, other: Role) -> bool:
        return self.rank >= other.rank


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def hash_password(password: str) -> str:
    """``scrypt$N$r$p$salt$digest`` with a fresh 16-byte salt."""
    salt = secrets.token_bytes(16)
    digest = hashlib.scrypt(password.encode(), salt=salt, n=_SCRYPT_N, r=_SCRYPT_R, p=_SCRYPT_P, dklen=_SCRYPT_LEN)
    return f"scrypt${_SCRYPT_N}${_SCRYPT_R}${_SCRYPT_P}${_b64(salt)}${_b64(digest)}"


def verify_password(password: str, encoded: str) -> bool:
    try:
        scheme, n, r, p, salt, digest = encoded.split("$")
        if scheme != "scrypt":
            return False
        expected = base64.b64decode(digest)
        actual = hashlib.scrypt(
            password.encode(),
            salt=base64.b64decode(salt),
            n=int(n),
            r=int(r),
            p=int(p),
            dklen=len(expected),
            maxmem=64 * 1024 * 1024,
        )
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(actual, expected)


# Checked against when the username is unknown, so timing does not reveal which accounts exist.
_DUMMY_HASH = hash_password(secrets.token_hex(8))


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def authenticate(db: OrmSession, username: str, password: str) -> User | None:
    user = db.scalar(select(User).where(User.username == username))
    if user is None:
        verify_password(password, _DUMMY_HASH)
        return None
    return user if verify_password(password, user.password_hash) else None


# At most this many scrypt hashes run at once (each a worker thread and 16 MiB), so a flood of
# logins can neither block the event loop nor take every core from the real-time loop process.
HASHES_AT_ONCE = 2


def new_hash_limiter() -> anyio.CapacityLimiter:
    """The limiter of concurrent password hashes (create it inside the app's event loop)."""
    return anyio.CapacityLimiter(HASHES_AT_ONCE)


@dataclass(frozen=True)
class SignIn:
    """A successful sign-in: who, and the token handed to them."""

    username: str
    role: str
    token: str
    expires_at: datetime


def _sign_in_sync(database: Database, username: str, password: str, lifetime_s: float) -> SignIn | None:
    with database.session() as db:
        user = authenticate(db, username, password)
        if user is None:
            return None
        token, expires_at = issue_token(db, user, lifetime_s)
        return SignIn(user.username, user.role, token, expires_at)


async def sign_in(database: Database, username: str, password: str, lifetime_s: float) -> SignIn | None:
    """Check the password and issue a token in a worker thread (scrypt never runs on the event loop).

    Callers hold a :func:`new_hash_limiter` slot around it to bound concurrent hashes."""
    return await anyio.to_thread.run_sync(_sign_in_sync, database, username, password, lifetime_s)


def issue_token(db: OrmSession, user: User, lifetime_s: float) -> tuple[str, datetime]:
    """A new bearer token for ``user``; returns the token and its expiry."""
    token = secrets.token_urlsafe(32)
    expires_at = datetime.now(UTC) + timedelta(seconds=lifetime_s)
    db.add(AuthToken(user_id=user.id, token_sha256=token_digest(token), expires_at=expires_at))
    return token, expires_at


def user_for_token(db: OrmSession, token: str) -> User | None:
    """The user a live (unexpired, not revoked) token belongs to."""
    row = db.scalar(select(AuthToken).where(AuthToken.token_sha256 == token_digest(token)))
    if row is None or row.revoked_at is not None or row.expires_at <= datetime.now(UTC):
        return None
    return row.user


def revoke_token(db: OrmSession, token: str) -> None:
    row = db.scalar(select(AuthToken).where(AuthToken.token_sha256 == token_digest(token)))
    if row is not None and row.revoked_at is None:
        row.revoked_at = datetime.now(UTC)


USERNAME_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"


def create_user(db: OrmSession, username: str, role: Role, password: str) -> User:
    """Add an account; raises ValueError on a taken name or a password shorter than 8 characters."""
    if not re.fullmatch(USERNAME_PATTERN, username):
        raise ValueError(f"invalid username {username!r}: use 1-64 letters, digits, '_', '.', '-'")
    if len(password) < 8:
        raise ValueError("password must be at least 8 characters")
    if db.scalar(select(User).where(User.username == username)) is not None:
        raise ValueError(f"user {username!r} already exists")
    user = User(username=username, role=Role(role).value, password_hash=hash_password(password))
    db.add(user)
    db.flush()
    return user


@dataclass(frozen=True)
class _Ticket:
    username: str
    role: str
    expires_at: float
    token_digest: str | None = None  # the token that asked for it: its sockets end at its sign-out


class TicketBook:
    """Short-lived single-use WebSocket tickets, so no long-lived token ever sits in a URL.

    ``POST /api/auth/ws-ticket`` issues one to a signed-in user; the socket presents it as
    ``?ticket=`` and it is gone at the first use or after ``lifetime_s``. Only digests are kept."""

    MAX_TICKETS = 1024

    def __init__(self, lifetime_s: float = 30.0) -> None:
        self.lifetime_s = lifetime_s
        self._tickets: dict[str, _Ticket] = {}

    def issue(self, username: str, role: str, token: str | None = None) -> str:
        now = time.monotonic()
        self._tickets = {k: t for k, t in self._tickets.items() if t.expires_at > now}
        while len(self._tickets) >= self.MAX_TICKETS:
            self._tickets.pop(next(iter(self._tickets)))
        ticket = secrets.token_urlsafe(24)
        digest = token_digest(token) if token else None
        self._tickets[token_digest(ticket)] = _Ticket(username, role, now + self.lifetime_s, digest)
        return ticket

    def redeem(self, ticket: str) -> tuple[str, str] | None:
        """(username, role) for a live ticket, which is used up; None for an unknown or stale one."""
        found = self.redeem_ticket(ticket)
        return None if found is None else (found.username, found.role)

    def redeem_ticket(self, ticket: str) -> _Ticket | None:
        """The live ticket (used up by this), with the digest of the token it was issued to."""
        found = self._tickets.pop(token_digest(ticket), None)
        if found is None or found.expires_at <= time.monotonic():
            return None
        return found
