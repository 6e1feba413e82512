"""Issue 19's red-team findings, each closed: forwarded headers trusted only from configured
proxies, every body id checked against its column, a live socket that survives any frame,
sign-out closing the token's live sockets, and CSP/frame-ancestors on every response."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect

from server.app import create_app
from server.edge import CSP_DASHBOARD, CSP_LEG_VIEW
from server.routers.live import CLOSE_BAD_MESSAGE, CLOSE_UNAUTHORIZED
from server.schemas import ROW_ID_MAX
from tests.helpers.server import Api, make_settings, open_api

FREE_FAILURES = 1


def _loopback_client(tmp_path: Path, **settings: Any) -> Iterator[TestClient]:
    """The app with its peer at 127.0.0.1, as behind uvicorn on loopback."""
    app = create_app(make_settings(tmp_path, login_free_failures=FREE_FAILURES, **settings))
    with TestClient(app, client=("127.0.0.1", 50000)) as client:
        yield client


def _guesses(client: TestClient, n: int) -> list[int]:
    """``n`` wrong logins, each with a different forged X-Forwarded-For: their status codes."""
    return [
        client.post(
            "/api/auth/login",
            json={"username": "nobody", "password": "wrong-guess"},
            headers={"X-Forwarded-For": f"203.0.113.{i}"},
        ).status_code
        for i in range(n)
    ]


def test_a_forged_x_forwarded_for_is_not_believed_by_default(tmp_path: Path) -> None:
    """Before: uvicorn trusted X-Forwarded-For from loopback; 12 of 12 spoofed guesses were checked."""
    for client in _loopback_client(tmp_path):
        codes = _guesses(client, FREE_FAILURES + 3)
    assert codes[:FREE_FAILURES] == [401] * FREE_FAILURES and set(codes[FREE_FAILURES + 1 :]) == {429}, codes


def test_a_configured_proxy_forwards_the_client_address(tmp_path: Path) -> None:
    for client in _loopback_client(tmp_path, trusted_proxies=["127.0.0.1"]):
        codes = _guesses(client, FREE_FAILURES + 2)
    assert codes == [401] * (FREE_FAILURES + 2), codes  # each forwarded address counts on its own
    with pytest.raises(ValidationError, match="not an IP address or network"):
        make_settings(tmp_path / "bad", trusted_proxies=["proxy.local"])


def test_uvicorn_does_not_read_forwarded_headers_itself(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import uvicorn

    from server import commands

    seen: dict[str, Any] = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **options: seen.update(options))
    assert commands._serve(make_settings(tmp_path), commands.Listener()) == 0
    assert seen["proxy_headers"] is False


BODY_IDS = [
    ("POST", "/api/sessions", "participant_id", {}),
    ("POST", "/api/participants/1/calibrations", "held_out_session_id", {"session_ids": [1, 2]}),
    ("POST", "/api/participants/1/calibrations", "session_ids", {}),
]


@pytest.mark.parametrize("big", [0, 2**31, 2**63, 10**30])
def test_every_body_id_is_checked_against_its_column(api: Api, big: int) -> None:
    """Before: ``{"participant_id": 2**63}`` reached the database driver and answered 500."""
    for method, path, field, rest in BODY_IDS:
        value: object = [big, 1] if field == "session_ids" else big
        r = api.client.request(method, path, json={**rest, field: value}, headers=api.auth("op1"))
        assert r.status_code == 422, (path, field, r.text)


def _request_schemas(api: Api) -> Iterator[tuple[str, str, dict[str, Any]]]:
    schemas = api.app.openapi()["components"]["schemas"]
    for path, operations in api.app.openapi()["paths"].items():
        for method, operation in operations.items():
            content = operation.get("requestBody", {}).get("content", {}).get("application/json")
            if content and "$ref" in content["schema"]:
                yield method, path, schemas[content["schema"]["$ref"].rsplit("/", 1)[-1]]


def _integer_bounds(prop: dict[str, Any]) -> list[dict[str, Any]]:
    """The integer schemas of a property: itself, its ``anyOf`` branches, its items."""
    found = [prop] if prop.get("type") == "integer" else []
    for branch in prop.get("anyOf", []):
        found += _integer_bounds(branch)
    if "items" in prop:
        found += _integer_bounds(prop["items"])
    return found


def test_every_id_in_a_request_body_has_the_column_range(api: Api) -> None:
    checked = 0
    for method, path, schema in _request_schemas(api):
        for name, prop in schema.get("properties", {}).items():
            if name == "id" or name.endswith(("_id", "_ids")):
                for integer in _integer_bounds(prop):
                    assert (integer.get("minimum"), integer.get("maximum")) == (1, ROW_ID_MAX), (method, path, name)
                    checked += 1
    assert checked >= 3


def _live_session(api: Api) -> int:
    p = api.participant()
    return int(api.client.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1")).json()["id"])


@pytest.mark.parametrize("frame", ["[" * 4000, '{"":' * 1020])  # both under the 4096-character cap
def test_a_deeply_nested_frame_closes_the_socket_cleanly(api: Api, frame: str) -> None:
    """Before: json.loads raised RecursionError and the socket dropped with no close frame."""
    sid = _live_session(api)
    with api.client.websocket_connect(f"/api/sessions/{sid}/live", headers=api.auth("viewer1")) as ws:
        assert ws.receive_json()["type"] == "presence"
        ws.send_text(frame)
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_json()
    assert info.value.code == CLOSE_BAD_MESSAGE and info.value.reason == "message nests too deeply"


def test_signing_out_closes_the_tokens_live_sockets(tmp_path: Path) -> None:
    """Before: a signed-out token's open live sockets went on streaming."""
    for api in open_api(make_settings(tmp_path)):
        sid = _live_session(api)
        c, viewer, other = api.client, api.auth("viewer1"), api.auth("op2")
        ticket = c.post("/api/auth/ws-ticket", headers=viewer).json()["ticket"]
        with (
            c.websocket_connect(f"/api/sessions/{sid}/live", headers=viewer) as by_header,
            c.websocket_connect(f"/api/sessions/{sid}/live?ticket={ticket}") as by_ticket,
            c.websocket_connect(f"/api/sessions/{sid}/live", headers=other) as someone_else,
        ):
            for ws in (by_header, by_ticket, someone_else):
                assert ws.receive_json()["type"] == "presence"
            assert c.post("/api/auth/logout", headers=viewer).status_code == 204
            for ws in (by_header, by_ticket):
                with pytest.raises(WebSocketDisconnect) as info:
                    while True:
                        ws.receive_json()  # presence frames until the close
                assert info.value.code == CLOSE_UNAUTHORIZED
            someone_else.send_json({"type": "dance"})
            while (frame := someone_else.receive_json())["type"] == "presence":
                pass
            assert frame["type"] == "error"  # still open


def test_every_response_forbids_framing_and_inline_scripts(api: Api) -> None:
    """Before: no Content-Security-Policy and no frame-ancestors on any response."""
    c = api.client
    responses = {
        "dashboard": c.get("/"),
        "script": c.get("/js/app.js"),
        "api": c.get("/api/health"),
        "401": c.get("/api/participants"),
        "413": c.post("/api/participants", content=b"x" * (api.settings.max_body_bytes + 1), headers=api.auth("op1")),
        "404": c.get("/no-such-page"),
    }
    for name, r in responses.items():
        assert r.headers["content-security-policy"] == CSP_DASHBOARD, name
        assert r.headers["x-frame-options"] == "SAMEORIGIN" and r.headers["x-content-type-options"] == "nosniff", name
    assert "frame-ancestors 'self'" in CSP_DASHBOARD and "script-src 'self';" in CSP_DASHBOARD
    assert "unsafe-inline" not in CSP_DASHBOARD.split("script-src", 1)[1].split(";", 1)[0]
    assert c.get("/viser/", headers=api.auth("viewer1")).headers["content-security-policy"] == CSP_LEG_VIEW
    assert "frame-ancestors 'self'" in CSP_LEG_VIEW
    page = responses["dashboard"].text
    assert "<script>" not in page and "<script " not in page.replace('<script src="', "").replace(
        '<script type="module" src="', ""
    ), "the dashboard must keep its scripts in files for script-src 'self'"
