"""How a refused WebSocket handshake must look: accepted, then closed with its documented code.

Closing before accepting reaches a browser as a bare HTTP 403 with no close code at all, so a
dashboard could not tell "sign in again" (4401) from "no such session" (4404)."""

from __future__ import annotations

from typing import Any

import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect


def refused_with(client: TestClient, url: str, **connect: Any) -> int:
    """The close code of a handshake that is accepted and then closed at once (fails the test when
    the socket is refused before it is accepted, or stays open)."""
    with client.websocket_connect(url, **connect) as ws, pytest.raises(WebSocketDisconnect) as info:
        ws.receive_text()
    return info.value.code
