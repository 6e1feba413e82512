"""`WS /api/sessions/{id}/live`: telemetry, presence and acks out; dashboard heartbeats in."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Mapping
from typing import Any

import anyio
from fastapi import APIRouter, WebSocket
from starlette.websockets import WebSocketDisconnect

from server.auth import token_digest, user_for_token
from server.db.models import Session
from server.deps import RowId, lookup_limiter, recent_sign_in, request_token
from server.live import LiveClient, encode, refuse_handshake

router = APIRouter(tags=["live"])

CLOSE_UNAUTHORIZED = 4401
CLOSE_NOT_FOUND = 4404
CLOSE_BAD_MESSAGE = 4400
CLOSE_REASONS = {CLOSE_UNAUTHORIZED: "not signed in", CLOSE_NOT_FOUND: "no such session"}
# Dashboard messages are tiny ({"type":"heartbeat"}); anything longer is refused unparsed.
MAX_MESSAGE_CHARS = 4096
# A client that keeps sending what cannot be understood is closed rather than answered forever.
MAX_BAD_MESSAGES = 20


def _lookup(
    websocket: WebSocket, session_id: int, token: str | None, ticket_user: tuple[str, str] | None
) -> tuple[str, str] | int:
    """(username, role) of the socket's sign-in, else the close code that refuses it."""
    with websocket.app.state.db.session() as db:
        found = ticket_user
        if found is None and token:
            user = user_for_token(db, token)
            found = (user.username, user.role) if user is not None else None
        if found is None:
            return CLOSE_UNAUTHORIZED
        if db.get(Session, session_id) is None:
            return CLOSE_NOT_FOUND
        return found


class TooDeep(ValueError):
    """A frame whose JSON nests deeper than the parser's recursion allows: the socket is closed."""


def _problem(message: Mapping[str, Any]) -> str | None:
    """Why a received frame cannot be used (binary, too long, not JSON, no 'type'); None if it can.

    Raises :class:`TooDeep` for JSON nested too deeply to parse (``[[[[…``): never a dashboard's."""
    text = message.get("text")
    if text is None:
        return "binary frames are not accepted; send JSON text"
    if len(text) > MAX_MESSAGE_CHARS:
        return f"message over {MAX_MESSAGE_CHARS} characters"
    try:
        parsed = json.loads(text)
    except RecursionError as exc:
        raise TooDeep("message nests too deeply") from exc
    except ValueError:
        return "expected a JSON object with a 'type'"
    if not isinstance(parsed, dict) or not isinstance(parsed.get("type"), str):
        return "expected a JSON object with a 'type'"
    if parsed["type"] != "heartbeat":
        return f"unknown message type {parsed['type'][:40]!r}"
    return None


@router.websocket("/api/sessions/{session_id}/live")
async def live(websocket: WebSocket, session_id: RowId) -> None:
    """Signed in by ``?ticket=`` (``POST /api/auth/ws-ticket``), a bearer header or the session
    cookie; a ``?token=`` in the URL is not accepted. See docs/api.md for the frames."""
    ticket = websocket.query_params.get("ticket")
    redeemed = websocket.app.state.ws_tickets.redeem_ticket(ticket) if ticket else None
    ticket_user = None if redeemed is None else (redeemed.username, redeemed.role)
    token = None if ticket else request_token(websocket)
    signed_in_by = redeemed.token_digest if redeemed is not None else token_digest(token) if token else None
    supervisor = websocket.app.state.supervisor
    recent = recent_sign_in(token) if token else None
    found: tuple[str, str] | int
    # A live session and a known viewer (the common case, also a burst of 50 at once): no
    # database, no thread.
    if session_id in supervisor.live and ticket_user is not None:
        found = ticket_user
    elif session_id in supervisor.live and recent is not None:
        found = (recent.username, recent.role)
    else:
        found = await anyio.to_thread.run_sync(
            _lookup, websocket, session_id, token, ticket_user, limiter=lookup_limiter(websocket.app.state)
        )
    if isinstance(found, int):
        await refuse_handshake(websocket, found, CLOSE_REASONS[found])
        return
    username, role = found
    await websocket.accept()
    hub = supervisor.hub(session_id)
    client = LiveClient(websocket, username, role, token_digest=signed_in_by)
    hub.add(client)
    sender = asyncio.create_task(client.run_sender())
    receiver = asyncio.create_task(_receive(websocket, client, supervisor, session_id, username))
    try:
        await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        hub.remove(client)
        for task in (sender, receiver):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task


async def _receive(websocket: WebSocket, client: LiveClient, supervisor: Any, session_id: int, username: str) -> None:
    """Read frames until the socket closes: heartbeats count, anything else gets an error frame."""
    bad = 0
    with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
        while not client.closed:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            try:
                problem = _problem(message)
            except TooDeep as exc:
                await asyncio.wait_for(websocket.close(code=CLOSE_BAD_MESSAGE, reason=str(exc)), 1.0)
                return
            if problem is None:
                supervisor.dashboard_heartbeat(session_id, username)
                continue
            bad += 1
            if bad > MAX_BAD_MESSAGES:
                await asyncio.wait_for(websocket.close(code=CLOSE_BAD_MESSAGE, reason="too many bad messages"), 1.0)
                return
            client.push_control(encode({"type": "error", "message": problem}))
