"""The HTTP edge: body limits before reading, 401 before parsing, origin checks, ids beyond 64
bits, and tokens kept out of the access log."""

from __future__ import annotations

import asyncio
import logging
import re
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from starlette.websockets import WebSocketDisconnect

from bench.abuse import post_raw
from server.app import create_app
from server.auth import COOKIE_NAME
from server.edge import redact
from tests.helpers.server import Api, make_settings, open_api
from tests.server.test_tls import serve_in_thread

MB = 1_000_000
EVIL = "http://evil.example"


@pytest.fixture
def small_api(tmp_path: Path) -> Iterator[Api]:
    """The app with small body caps (64 KiB, uploads 256 KiB) so the tests move little data."""
    yield from open_api(make_settings(tmp_path, max_body_bytes=64 * 1024, max_upload_bytes=256 * 1024))


def test_10mb_unauthenticated_body_is_refused_before_it_is_read(tmp_path: Path) -> None:
    """Before the edge, a 10 MB JSON body was parsed on the event loop (1.45 s) before the 401."""
    app = create_app(make_settings(tmp_path))
    with serve_in_thread(app) as port:
        for chunked, expected in ((False, 413), (True, 401)):
            start = time.monotonic()
            status = asyncio.run(post_raw(port, "/api/participants", 10 * MB, chunked))
            elapsed_s = time.monotonic() - start
            assert status == expected, (chunked, status)
            assert elapsed_s < 1.0, (chunked, elapsed_s)


def test_signed_in_bodies_are_capped_too(small_api: Api) -> None:
    c, auth = small_api.client, small_api.auth("op1")
    r = c.post(
        "/api/participants",
        content=b"{" + b" " * (100 * 1024) + b"}",
        headers={**auth, "Content-Type": "application/json"},
    )
    assert r.status_code == 413 and "65536 bytes" in r.json()["detail"]

    def streamed() -> Iterator[bytes]:  # no Content-Length: the cap applies while it streams
        for _ in range(8):
            yield b" " * (16 * 1024)

    r = c.post("/api/participants", content=streamed(), headers={**auth, "Content-Type": "application/json"})
    assert r.status_code == 413 and "65536 bytes" in r.json()["detail"]
    r = c.post("/api/participants", content=b"{}", headers={**auth, "Content-Length": "12abc"})
    assert r.status_code == 400 and "Content-Length" in r.json()["detail"]


def test_the_upload_route_has_its_own_larger_cap(small_api: Api) -> None:
    c, auth = small_api.client, small_api.auth("op1")
    medium = {"file": ("t.csv", b"x" * (128 * 1024), "text/csv")}
    r = c.post("/api/sessions/99/ground-truth", files=medium, headers=auth)
    assert r.status_code == 404, r.text  # past the 64 KiB cap, within the upload's: the route answers
    large = {"file": ("t.csv", b"x" * (300 * 1024), "text/csv")}
    r = c.post("/api/sessions/99/ground-truth", files=large, headers=auth)
    assert r.status_code == 413 and "262144 bytes" in r.json()["detail"]


def test_unauthenticated_requests_are_401_before_their_body_is_parsed(api: Api) -> None:
    for headers in ({}, {"Authorization": "Bearer forged"}):
        r = api.client.post(
            "/api/participants", content=b"{not json", headers={**headers, "Content-Type": "application/json"}
        )
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", r.text
    # login and health stay open
    assert (
        api.client.post(
            "/api/auth/login", content=b"{not json", headers={"Content-Type": "application/json"}
        ).status_code
        == 422
    )
    assert api.client.get("/api/health").status_code == 200


def _session(api: Api) -> int:
    p = api.participant()
    r = api.client.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1"))
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_cross_origin_start_and_rearm_are_refused_with_the_cookie(api: Api) -> None:
    """Before: form-encoded POST /start and /rearm with the cookie and a foreign Origin succeeded."""
    sid = _session(api)
    c = api.client
    c.cookies.set(COOKIE_NAME, api.tokens["op1"])
    form = {"Content-Type": "application/x-www-form-urlencoded"}
    for action in ("start", "rearm", "control"):
        for foreign in ({"Origin": EVIL}, {"Referer": f"{EVIL}/page"}, {"Origin": "null"}, {}):
            r = c.post(f"/api/sessions/{sid}/{action}", content=b"a=1", headers={**form, **foreign})
            assert r.status_code == 403, (action, foreign, r.status_code, r.text)
    assert "Origin or Referer" in c.post(f"/api/sessions/{sid}/start").json()["detail"]
    assert c.get(f"/api/sessions/{sid}").json()["status"] == "created"
    # same origin (Origin or Referer) passes the edge
    assert c.post(f"/api/sessions/{sid}/control", headers={"Origin": "http://testserver"}).status_code == 200
    assert (
        c.delete(f"/api/sessions/{sid}/control", headers={"Referer": "http://testserver/live.html"}).status_code == 200
    )
    # an e-stop is never refused for its origin: it only takes torque away
    r = c.post(f"/api/sessions/{sid}/estop", json={"reason": "x"}, headers={"Origin": EVIL})
    assert r.status_code != 403, r.text
    # a script with a bearer header and no Origin is no browser: allowed
    c.cookies.clear()
    assert c.post(f"/api/sessions/{sid}/control", headers=api.auth("op1")).status_code == 200
    assert c.post(f"/api/sessions/{sid}/control", headers={**api.auth("op1"), "Origin": EVIL}).status_code == 403


def test_configured_origins_are_allowed(tmp_path: Path) -> None:
    for api in open_api(make_settings(tmp_path, allowed_origins=["https://tablet.clinic.example:8443"])):
        c = api.client
        c.cookies.set(COOKIE_NAME, api.tokens["op1"])
        body = {"code": "PS-ORIGIN", "body_mass_kg": 70.0}
        assert (
            c.post("/api/participants", json=body, headers={"Origin": "https://tablet.clinic.example:8443"}).status_code
            == 201
        )
        assert (
            c.post("/api/participants", json=body, headers={"Origin": "https://tablet.clinic.example"}).status_code
            == 403
        )


def test_malformed_allowed_origin_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="allowed_origins entry 'tablet.example'"):
        make_settings(tmp_path, allowed_origins=["tablet.example"])


def test_cross_origin_websocket_upgrade_is_refused(api: Api) -> None:
    sid = _session(api)
    c = api.client
    for headers in ({"Origin": EVIL, **api.auth("viewer1")}, {"Origin": EVIL}):
        c.cookies.set(COOKIE_NAME, api.tokens["viewer1"])
        with (
            pytest.raises(WebSocketDisconnect) as info,
            c.websocket_connect(f"/api/sessions/{sid}/live", headers=headers),
        ):
            pass
        assert info.value.code == 1008
    # the cookie without any Origin is refused too; a browser always sends one
    with pytest.raises(WebSocketDisconnect) as info, c.websocket_connect(f"/api/sessions/{sid}/live"):
        pass
    assert info.value.code == 1008
    with c.websocket_connect(f"/api/sessions/{sid}/live", headers={"Origin": "http://testserver"}) as ws:
        assert ws.receive_json()["type"] == "presence"


ID_PARAM = re.compile(r"\{[a-z_]*id\}")


@pytest.mark.parametrize("big", [2**31, 2**63, 2**64, 10**30])
def test_ids_beyond_the_column_range_are_422(api: Api, big: int) -> None:
    """Before: ids >= 2^63 reached the database driver and answered 5xx."""
    paths = api.app.openapi()["paths"]
    checked = 0
    for path, ops in paths.items():
        if not ID_PARAM.search(path):
            continue
        for method in ops:
            r = api.client.request(method.upper(), ID_PARAM.sub(str(big), path), headers=api.auth("admin1"))
            assert r.status_code == 422, (method, path, r.status_code, r.text)
            checked += 1
    assert checked >= 15
    with (
        pytest.raises(WebSocketDisconnect) as info,
        api.client.websocket_connect(f"/api/sessions/{big}/live", headers=api.auth("viewer1")),
    ):
        pass
    assert info.value.code == 1008


def test_redact_hides_tokens_and_tickets_in_query_strings() -> None:
    assert redact("GET /api/x?token=abc.def&y=1") == "GET /api/x?token=[redacted]&y=1"
    assert redact("/live?ticket=T0k3n") == "/live?ticket=[redacted]"
    assert redact("/a?x=1&access_token=zz") == "/a?x=1&access_token=[redacted]"
    assert redact("/a?notatoken=1") == "/a?notatoken=1"


def test_token_in_a_query_string_never_reaches_the_access_log(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import httpx

    secret = "s3cr3t-token-value"
    app = create_app(make_settings(tmp_path))
    caplog.set_level(logging.INFO, logger="uvicorn.access")
    caplog.set_level(logging.INFO, logger="uvicorn.error")
    with serve_in_thread(app) as port:
        assert httpx.get(f"http://127.0.0.1:{port}/api/health?token={secret}").status_code == 200
        assert httpx.get(f"http://127.0.0.1:{port}/api/auth/me?ticket={secret}").status_code == 401
    access = [r for r in caplog.records if r.name == "uvicorn.access"]
    assert len(access) >= 2
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert secret not in text and "token=[redacted]" in text and "ticket=[redacted]" in text
