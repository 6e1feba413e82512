"""Live fan-out of a session to WebSocket clients (`WS /api/sessions/{id}/live`).

Publishing may happen from the event loop or from a worker thread (a sync endpoint); queues are
deques and the sender is woken through its own event loop, so both are safe.

Each telemetry batch is encoded to JSON once and the same string is queued to every client. A client
has its own bounded telemetry queue that drops the oldest frame when full, and an unbounded control
queue (acks, presence) that is never dropped and always sent first. A client whose queue stays full
for ``SLOW_CLIENT_S`` or whose socket does not accept a frame within ``SEND_TIMEOUT_S`` is
disconnected, so a slow tablet never delays the others or the loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from starlette.websockets import WebSocket, WebSocketDisconnect

TELEMETRY_QUEUE_FRAMES = 50  # 2 s at 25 Hz
SLOW_CLIENT_S = 5.0
SEND_TIMEOUT_S = 5.0
# A client that reads nothing cannot take the close frame either: give up on it after this.
CLOSE_TIMEOUT_S = 1.0
CLOSE_TOO_SLOW = 4008


def json_floats(values: Iterable[float] | np.ndarray, ndigits: int = 4) -> list[float | None]:
    """Floats rounded for the wire, NaN/inf as JSON null."""
    out: list[float | None] = []
    for v in np.asarray(values, dtype=np.float64).ravel().tolist():
        out.append(round(v, ndigits) if math.isfinite(v) else None)
    return out


def _running_loop() -> asyncio.AbstractEventLoop | None:
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        return None


def encode(frame: dict[str, object]) -> str:
    return json.dumps(frame, separators=(",", ":"), allow_nan=False)


@dataclass(eq=False)
class LiveClient:
    """One connected socket and its two queues."""

    websocket: WebSocket
    username: str
    role: str
    token_digest: str | None = None  # the sign-in this socket belongs to; its sign-out closes it
    telemetry: deque[str] = field(default_factory=lambda: deque(maxlen=TELEMETRY_QUEUE_FRAMES))
    control: deque[str] = field(default_factory=deque)
    wakeup: asyncio.Event = field(default_factory=asyncio.Event)
    dropped: int = 0
    sent: int = 0
    full_since: float | None = None
    closed: bool = False
    close_request: tuple[int, str] | None = None  # asked from any thread: the sender closes with it
    # The event loop that runs this client's sender: pushes from worker threads wake it safely.
    loop: asyncio.AbstractEventLoop | None = field(default_factory=_running_loop)

    def _wake(self) -> None:
        if self.loop is None or _running_loop() is self.loop:
            self.wakeup.set()
        else:
            self.loop.call_soon_threadsafe(self.wakeup.set)

    def push_telemetry(self, text: str) -> None:
        if len(self.telemetry) == self.telemetry.maxlen:
            self.dropped += 1
            if self.full_since is None:
                self.full_since = time.monotonic()
        self.telemetry.append(text)
        self._wake()

    def push_control(self, text: str) -> None:
        self.control.append(text)
        self._wake()

    def close_soon(self, code: int, reason: str) -> None:
        """Ask the sender to close the socket with ``code`` (safe from any thread)."""
        self.close_request = (code, reason)
        self._wake()

    @property
    def too_slow(self) -> bool:
        return self.full_since is not None and time.monotonic() - self.full_since > SLOW_CLIENT_S

    async def run_sender(self) -> None:
        """Send queued frames, control first, until the socket closes or the client falls behind."""
        ws = self.websocket
        try:
            while not self.closed:
                await self.wakeup.wait()
                self.wakeup.clear()
                if self.close_request is not None:
                    self.closed = True
                    code, reason = self.close_request
                    with contextlib.suppress(Exception):
                        await asyncio.wait_for(ws.close(code=code, reason=reason), CLOSE_TIMEOUT_S)
                    return
                while (self.control or self.telemetry) and not self.closed:
                    if self.too_slow:
                        self.closed = True
                        with contextlib.suppress(Exception):
                            await asyncio.wait_for(
                                ws.close(code=CLOSE_TOO_SLOW, reason="client too slow"), CLOSE_TIMEOUT_S
                            )
                        return
                    text = self.control.popleft() if self.control else self.telemetry.popleft()
                    await asyncio.wait_for(ws.send_text(text), SEND_TIMEOUT_S)
                    self.sent += 1
                    if len(self.telemetry) < (self.telemetry.maxlen or 0):
                        self.full_since = None
        except (TimeoutError, WebSocketDisconnect, RuntimeError, OSError):
            self.closed = True
            with contextlib.suppress(Exception):
                await asyncio.wait_for(ws.close(code=CLOSE_TOO_SLOW, reason="send timed out"), CLOSE_TIMEOUT_S)


async def refuse_handshake(websocket: WebSocket, code: int, reason: str) -> None:
    """Refuse a WebSocket handshake with a documented close code (4401, 4404, …): accepted, then
    closed with ``code``. Closing before accepting reaches a browser as a bare HTTP 403 without
    any code, so it could not tell "sign in again" from "no such session"."""
    await websocket.accept()
    await websocket.close(code=code, reason=reason)


class LiveHub:
    """The viewers of one session."""

    def __init__(self, session_id: int) -> None:
        self.session_id = session_id
        self.clients: set[LiveClient] = set()
        self.controller: str | None = None
        self.frames_sent = 0

    def add(self, client: LiveClient) -> None:
        self.clients.add(client)
        self.broadcast_presence()

    def remove(self, client: LiveClient) -> None:
        client.closed = True
        client._wake()
        self.clients.discard(client)
        self.broadcast_presence()

    def publish_telemetry(self, frame: dict[str, object]) -> str:
        """Encode once and queue to every client; returns the encoded frame."""
        text = encode(frame)
        for client in tuple(self.clients):
            client.push_telemetry(text)
        self.frames_sent += 1
        return text

    def publish_control(self, frame: dict[str, object]) -> None:
        text = encode(frame)
        for client in tuple(self.clients):
            client.push_control(text)

    def sign_out(self, token_digest: str, code: int) -> int:
        """Close the sockets of one sign-in (its token was revoked); returns how many."""
        clients = [c for c in tuple(self.clients) if c.token_digest == token_digest and not c.closed]
        for client in clients:
            client.close_soon(code, "signed out")
        return len(clients)

    def presence(self) -> dict[str, object]:
        viewers = sorted({(c.username, c.role) for c in self.clients if not c.closed}, key=lambda v: v[0])
        return {
            "type": "presence",
            "viewers": [{"username": u, "role": r} for u, r in viewers],
            "controller": self.controller,
        }

    def broadcast_presence(self) -> None:
        self.publish_control(self.presence())

    def set_controller(self, username: str | None) -> None:
        if username != self.controller:
            self.controller = username
            self.broadcast_presence()
