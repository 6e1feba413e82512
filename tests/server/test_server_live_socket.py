"""The live socket through the app: presence of several viewers, refusals and client messages."""

from __future__ import annotations

from tests.helpers.server import Api
from tests.server.websocket_refusal import refused_with


def test_presence_lists_every_viewer_and_the_controller(api: Api) -> None:
    c = api.client
    p = api.participant()
    sid = c.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1")).json()["id"]
    with c.websocket_connect(f"/api/sessions/{sid}/live", headers=api.auth("viewer1")) as a:
        assert a.receive_json()["viewers"] == [{"username": "viewer1", "role": "viewer"}]
        with c.websocket_connect(f"/api/sessions/{sid}/live", headers=api.auth("op2")) as b:
            both = [{"username": "op2", "role": "operator"}, {"username": "viewer1", "role": "viewer"}]
            assert a.receive_json()["viewers"] == both
            assert b.receive_json()["viewers"] == both
            c.post(f"/api/sessions/{sid}/control", headers=api.auth("op2"))
            assert a.receive_json()["controller"] == "op2"
            assert b.receive_json()["controller"] == "op2"
            b.send_text("not json")
            assert b.receive_json() == {"type": "error", "message": "expected a JSON object with a 'type'"}
            b.send_json({"type": "dance"})
            assert "unknown message type" in b.receive_json()["message"]
            b.send_json({"type": "heartbeat"})  # accepted silently
        assert a.receive_json()["viewers"] == [{"username": "viewer1", "role": "viewer"}]


def test_unknown_session_is_refused(api: Api) -> None:
    assert refused_with(api.client, "/api/sessions/42/live", headers=api.auth("viewer1")) == 4404


def test_cookie_authenticates_the_socket(api: Api) -> None:
    from server.auth import COOKIE_NAME

    p = api.participant()
    sid = api.client.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1")).json()["id"]
    api.client.cookies.set(COOKIE_NAME, api.tokens["viewer1"])
    # a browser always sends its Origin on the upgrade; the cookie alone without one is refused
    with api.client.websocket_connect(f"/api/sessions/{sid}/live", headers={"Origin": "http://testserver"}) as ws:
        assert ws.receive_json()["type"] == "presence"
