"""The live socket under odd input: binary, oversized and invalid frames, and single-use tickets
instead of tokens in the URL."""

from __future__ import annotations

import pytest
from starlette.websockets import WebSocketDisconnect

from server.routers.live import (
    CLOSE_BAD_MESSAGE,
    CLOSE_UNAUTHORIZED,
    MAX_BAD_MESSAGES,
    MAX_MESSAGE_CHARS,
)
from tests.helpers.server import Api
from tests.server.websocket_refusal import refused_with


def _session(api: Api) -> int:
    p = api.participant()
    return int(api.client.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1")).json()["id"])


def test_binary_oversized_and_invalid_frames_get_an_error_and_the_socket_lives_on(api: Api) -> None:
    """Before: a binary frame raised in receive_text and ended the socket with a server error."""
    sid = _session(api)
    with api.client.websocket_connect(f"/api/sessions/{sid}/live", headers=api.auth("viewer1")) as ws:
        assert ws.receive_json()["type"] == "presence"
        ws.send_bytes(b"\x00\xffbinary")
        assert ws.receive_json() == {"type": "error", "message": "binary frames are not accepted; send JSON text"}
        ws.send_text("x" * (MAX_MESSAGE_CHARS + 1))
        assert "over 4096 characters" in ws.receive_json()["message"]
        for bad in ("{", "[1, 2]", '"heartbeat"', '{"type": 5}', "null"):
            ws.send_text(bad)
            assert ws.receive_json()["message"] == "expected a JSON object with a 'type'", bad
        ws.send_json({"type": "heartbeat"})
        ws.send_json({"type": "dance"})
        assert ws.receive_json()["message"] == "unknown message type 'dance'"


def test_a_client_that_keeps_sending_garbage_is_closed(api: Api) -> None:
    sid = _session(api)
    with api.client.websocket_connect(f"/api/sessions/{sid}/live", headers=api.auth("viewer1")) as ws:
        ws.receive_json()
        for _ in range(MAX_BAD_MESSAGES + 1):
            ws.send_bytes(b"\x01")
        with pytest.raises(WebSocketDisconnect) as info:
            for _ in range(MAX_BAD_MESSAGES + 1):
                assert ws.receive_json()["type"] == "error"
        assert info.value.code == CLOSE_BAD_MESSAGE


def test_a_ticket_opens_one_socket_once_and_tokens_in_the_url_do_not(api: Api) -> None:
    sid = _session(api)
    c = api.client
    r = c.post("/api/auth/ws-ticket", headers=api.auth("viewer1"))
    assert r.status_code == 200 and 0 < r.json()["expires_in_s"] <= 60
    ticket = r.json()["ticket"]
    assert ticket != api.tokens["viewer1"]
    with c.websocket_connect(f"/api/sessions/{sid}/live?ticket={ticket}") as ws:
        assert ws.receive_json()["viewers"] == [{"username": "viewer1", "role": "viewer"}]
    for url in (f"?ticket={ticket}", "?ticket=made-up", f"?token={api.tokens['viewer1']}"):
        assert refused_with(c, f"/api/sessions/{sid}/live{url}") == CLOSE_UNAUTHORIZED, url
    assert c.post("/api/auth/ws-ticket").status_code == 401


def test_a_stale_ticket_is_refused(api: Api) -> None:
    sid = _session(api)
    book = api.app.state.ws_tickets
    book.lifetime_s = 0.0
    ticket = book.issue("viewer1", "viewer")
    assert refused_with(api.client, f"/api/sessions/{sid}/live?ticket={ticket}") == CLOSE_UNAUTHORIZED
