"""Sign-in (throttled), sign-out, who am I, and single-use WebSocket tickets."""

from __future__ import annotations

import logging
from datetime import UTC, datetime

from fastapi import APIRouter, HTTPException, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel

from server.auth import (
    COOKIE_NAME,
    SignIn,
    TicketBook,
    new_hash_limiter,
    revoke_token,
    sign_in,
    token_digest,
)
from server.db.engine import Database
from server.deps import (
    CurrentUser,
    DatabaseDep,
    DbSession,
    SettingsDep,
    forget_sign_in,
    request_token,
)
from server.login_throttle import ACCOUNT_PREFIX, LoginThrottle, retry_after_header, too_many_detail
from server.schemas import LoginRequest, TokenResponse, UserOut
from server.sessions.audit import audit

router = APIRouter(prefix="/api/auth", tags=["auth"])
log = logging.getLogger(__name__)


class WsTicketOut(BaseModel):
    ticket: str
    expires_in_s: float


def login_throttle(request: Request) -> LoginThrottle:
    return request.app.state.login_throttle


def ticket_book(request: Request) -> TicketBook:
    return request.app.state.ws_tickets


def _audit_lockout(database: Database, username: str, keys: list[str], client: str) -> None:
    detail = f"repeated failed logins for {username!r} from {client}"
    if any(key.startswith(ACCOUNT_PREFIX) for key in keys):
        detail += "; the account's ceiling across addresses is reached"
    with database.session() as db:
        audit(db, None, "login_lockout", None, None, ", ".join(keys), detail)


def _too_many(wait_s: float) -> HTTPException:
    return HTTPException(
        status.HTTP_429_TOO_MANY_REQUESTS,
        too_many_detail(wait_s),
        headers={"Retry-After": retry_after_header(wait_s)},
    )


@router.post("/login", response_model=TokenResponse, responses={429: {"description": "too many failed logins"}})
async def login(
    body: LoginRequest, request: Request, response: Response, database: DatabaseDep, settings: SettingsDep
) -> TokenResponse:
    """Password sign-in; repeated failures lock out the address and the (account, address) pair with a
    growing delay, and failures from many addresses lock the account (see server/login_throttle.py)."""
    throttle = login_throttle(request)
    client = request.client.host if request.client else None
    keys = throttle.keys(client, body.username)
    if (wait_s := throttle.retry_after_s(keys)) > 0:
        raise _too_many(wait_s)
    state = request.app.state
    if getattr(state, "hash_limiter", None) is None:
        state.hash_limiter = new_hash_limiter()
    async with state.hash_limiter:
        # Others may have failed while this one waited for a hashing slot.
        if (wait_s := throttle.retry_after_s(keys)) > 0:
            raise _too_many(wait_s)
        signed: SignIn | None = await sign_in(database, body.username, body.password, settings.token_lifetime_s)
    if signed is None:
        locked = throttle.failed(keys)
        if locked:
            log.warning("login lockout for %s", ", ".join(locked))
            await run_in_threadpool(_audit_lockout, database, body.username, locked, client or "unknown")
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
    throttle.succeeded(keys)
    response.set_cookie(
        COOKIE_NAME,
        signed.token,
        max_age=int((signed.expires_at - datetime.now(UTC)).total_seconds()),
        httponly=True,
        samesite="strict",
        secure=settings.secure_cookies,
        path="/",
    )
    return TokenResponse(access_token=signed.token, expires_at=signed.expires_at)


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT)
def logout(request: Request, response: Response, user: CurrentUser, db: DbSession, settings: SettingsDep) -> Response:
    token = request_token(request)
    if token:
        revoke_token(db, token)
        forget_sign_in(token)
        request.app.state.supervisor.signed_out(token_digest(token))  # its live sockets close (4401)
    response.status_code = status.HTTP_204_NO_CONTENT
    response.delete_cookie(COOKIE_NAME, path="/", httponly=True, samesite="strict", secure=settings.secure_cookies)
    return response


@router.get("/me", response_model=UserOut)
def me(user: CurrentUser) -> UserOut:
    return UserOut(username=user.username, role=user.role)


@router.post("/ws-ticket", response_model=WsTicketOut)
async def ws_ticket(request: Request, user: CurrentUser) -> WsTicketOut:
    """A single-use ticket for ``WS /api/sessions/{id}/live?ticket=…`` or ``WS /viser?ticket=…``,
    valid for a few seconds."""
    book = ticket_book(request)
    ticket = book.issue(user.username, user.role, request_token(request))
    return WsTicketOut(ticket=ticket, expires_in_s=book.lifetime_s)
