"""FastAPI dependencies: the database session, the signed-in user and role checks."""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable, Iterator
from typing import Annotated

import anyio
from fastapi import Depends, HTTPException, Path, Request, status
from sqlalchemy.orm import Session as OrmSession
from starlette.datastructures import State
from starlette.requests import HTTPConnection

from server.auth import COOKIE_NAME, Role, token_digest, user_for_token
from server.db.engine import Database
from server.db.models import User
from server.schemas import ROW_ID_MAX
from server.sessions.service import SessionService
from server.settings import Settings
from server.supervisor import Supervisor


# Plain attribute reads are async so FastAPI does not hop to a worker thread for them.
async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_database(request: Request) -> Database:
    return request.app.state.db


async def get_supervisor(request: Request) -> Supervisor:
    return request.app.state.supervisor


async def get_session_service(supervisor: Annotated[Supervisor, Depends(get_supervisor)]) -> SessionService:
    """The session service over the app's supervisor (stateless: a new one per request is free)."""
    return SessionService(supervisor)


def get_db(database: Annotated[Database, Depends(get_database)]) -> Iterator[OrmSession]:
    with database.session() as db:
        yield db


# Every path id (participants, sessions, …): see server.schemas.ROW_ID_MAX.
RowId = Annotated[int, Path(ge=1, le=ROW_ID_MAX, description="database id (1 … 2^31-1)")]


def bearer_token(connection: HTTPConnection) -> str | None:
    """The token of an ``Authorization: Bearer …`` header, if any."""
    scheme, _, value = connection.headers.get("authorization", "").partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else None


def request_token(request: HTTPConnection) -> str | None:
    """The bearer token from ``Authorization: Bearer …`` or, for browsers, the session cookie."""
    return bearer_token(request) or request.cookies.get(COOKIE_NAME) or None


# Tokens that signed a request in recently (SHA-256 -> user, monotonic time), for the e-stop only.
ESTOP_SIGN_IN_TTL_S = 60.0
ESTOP_SIGN_IN_ENTRIES = 256
_recent_sign_ins: OrderedDict[str, tuple[User, float]] = OrderedDict()


def forget_sign_in(token: str) -> None:
    """Drop a token from the e-stop's recent sign-ins (at logout)."""
    _recent_sign_ins.pop(token_digest(token), None)


def _remember_sign_in(token: str, user: User) -> None:
    digest = token_digest(token)
    _recent_sign_ins[digest] = (user, time.monotonic())
    _recent_sign_ins.move_to_end(digest)
    while len(_recent_sign_ins) > ESTOP_SIGN_IN_ENTRIES:
        _recent_sign_ins.popitem(last=False)


def recent_sign_in(token: str) -> User | None:
    """The user of a token that signed a request within ``ESTOP_SIGN_IN_TTL_S`` (no database)."""
    recent = _recent_sign_ins.get(token_digest(token))
    if recent is not None and time.monotonic() - recent[1] < ESTOP_SIGN_IN_TTL_S:
        return recent[0]
    return None


def _lookup_token(database: Database, token: str) -> User | None:
    with database.session() as db:
        return user_for_token(db, token)


# Token lookups made for the edge and the live socket: at most this many worker threads at once, so
# a burst of sockets or forged tokens cannot fill the thread pool and crowd every other thread
# (the loop's heartbeat among them) off the interpreter.
LOOKUPS_AT_ONCE = 4


def lookup_limiter(state: State) -> anyio.CapacityLimiter:
    """The app's limiter of concurrent token lookups (made in its event loop, at first use)."""
    limiter = getattr(state, "lookup_limiter", None)
    if limiter is None:
        limiter = state.lookup_limiter = anyio.CapacityLimiter(LOOKUPS_AT_ONCE)
    return limiter


async def token_is_known(database: Database, token: str, limiter: anyio.CapacityLimiter | None = None) -> bool:
    """Cheap pre-check at the edge: a recent sign-in, else one lookup in a worker thread (at most
    ``limiter``'s count at once, so forged tokens cannot occupy the whole thread pool).

    The route's own dependency still checks the database (expiry, revocation) afterwards."""
    if recent_sign_in(token) is not None:
        return True
    user = await anyio.to_thread.run_sync(_lookup_token, database, token, limiter=limiter)
    if user is not None:
        _remember_sign_in(token, user)
    return user is not None


async def current_user(request: Request, database: Annotated[Database, Depends(get_database)]) -> User:
    """The signed-in user. One indexed lookup on the event loop: cheaper than a thread hop."""
    token = request_token(request)
    user = None
    if token:
        with database.session() as db:
            user = user_for_token(db, token)
    if token is None or user is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "not signed in or session expired",
            headers={"WWW-Authenticate": "Bearer"},
        )
    _remember_sign_in(token, user)
    return user


async def estop_user(request: Request, database: Annotated[Database, Depends(get_database)]) -> User:
    """:func:`current_user` without the database round trip (1-4 ms under load) for a token that
    signed a request within ``ESTOP_SIGN_IN_TTL_S``. Only the e-stop uses it: an e-stop only takes
    torque away, so a token revoked on another server meanwhile can still stop, never actuate."""
    token = request_token(request)
    recent = recent_sign_in(token) if token else None
    if recent is not None:
        return recent
    return await current_user(request, database)


def require_role(minimum: Role) -> Callable[[User], Awaitable[User]]:
    """A dependency that lets through users whose role is at least ``minimum`` (viewer < operator < admin)."""

    async def check(user: Annotated[User, Depends(current_user)]) -> User:
        if not Role(user.role).at_least(minimum):
            raise HTTPException(status.HTTP_403_FORBIDDEN, f"requires the {minimum.value} role")
        return user

    return check


# scope="function": commit when the endpoint returns, before the response is sent, so a client
# that acts on a response (e.g. uses a fresh token) always finds the data.
DbSession = Annotated[OrmSession, Depends(get_db, scope="function")]
CurrentUser = Annotated[User, Depends(current_user)]
EStopUser = Annotated[User, Depends(estop_user)]
Operator = Annotated[User, Depends(require_role(Role.operator))]
Admin = Annotated[User, Depends(require_role(Role.admin))]
SettingsDep = Annotated[Settings, Depends(get_settings)]
SupervisorDep = Annotated[Supervisor, Depends(get_supervisor)]
SessionServiceDep = Annotated[SessionService, Depends(get_session_service)]
DatabaseDep = Annotated[Database, Depends(get_database)]
