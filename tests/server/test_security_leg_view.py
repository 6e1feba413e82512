"""The 3D leg view under /viser: the session cookie or a single-use ticket, never a token in the URL.

Before: the WebSocket took ``?token=<bearer token>``, a long-lived secret in a URL (history,
Referer, proxy logs)."""

from __future__ import annotations

import viser

from server.auth import COOKIE_NAME
from server.leg_view import LEG_VIEW, THROTTLE_SCRIPT
from tests.helpers.server import Api
from tests.server.websocket_refusal import refused_with

SAME_ORIGIN = {"Origin": "http://testserver"}
VISER_PROTOCOL = [f"viser-v{viser.__version__}"]
CLOSE_UNAUTHORIZED = 4401


def _opens(api: Api, url: str, headers: dict[str, str] | None = None) -> bool:
    """Whether the viser socket at ``url`` is accepted and relays viser's first message."""
    with api.client.websocket_connect(url, subprotocols=VISER_PROTOCOL, headers=headers or {}) as ws:
        message = ws.receive()
        assert message.get("bytes") or message.get("text"), message
        return True


def _refused_code(api: Api, url: str, headers: dict[str, str] | None = None) -> int:
    return refused_with(api.client, url, subprotocols=VISER_PROTOCOL, headers=headers or {})


def test_the_page_takes_the_cookie_and_not_a_token_in_the_url(api: Api) -> None:
    assert LEG_VIEW.available, LEG_VIEW.error
    c, token = api.client, api.tokens["viewer1"]
    assert c.get(f"/viser/?token={token}").status_code == 401
    assert c.get(f"/viser/?access_token={token}").status_code == 401
    c.cookies.set(COOKIE_NAME, token)
    page = c.get("/viser/")
    assert page.status_code == 200 and THROTTLE_SCRIPT in page.content
    c.cookies.clear()
    assert c.get("/viser/", headers=api.auth("viewer1")).status_code == 200  # a script's bearer header


def test_the_socket_refuses_a_token_in_the_url(api: Api) -> None:
    token = api.tokens["viewer1"]
    for query in (f"?token={token}", f"?access_token={token}", "?ticket=made-up"):
        assert _refused_code(api, f"/viser{query}", SAME_ORIGIN) == CLOSE_UNAUTHORIZED, query
    assert _refused_code(api, "/viser", SAME_ORIGIN) == CLOSE_UNAUTHORIZED


def test_the_socket_takes_the_cookie(api: Api) -> None:
    api.client.cookies.set(COOKIE_NAME, api.tokens["viewer1"])
    assert _opens(api, "/viser", SAME_ORIGIN)
    assert _opens(api, "/viser", SAME_ORIGIN), "the cookie is not used up: viser's client reconnects"


def test_a_ticket_opens_the_socket_once(api: Api) -> None:
    ticket = api.client.post("/api/auth/ws-ticket", headers=api.auth("viewer1")).json()["ticket"]
    assert _opens(api, f"/viser?ticket={ticket}", SAME_ORIGIN)
    assert _refused_code(api, f"/viser?ticket={ticket}", SAME_ORIGIN) == CLOSE_UNAUTHORIZED
    stale = api.app.state.ws_tickets
    stale.lifetime_s = 0.0
    assert _refused_code(api, f"/viser?ticket={stale.issue('viewer1', 'viewer')}", SAME_ORIGIN) == CLOSE_UNAUTHORIZED


def test_a_revoked_token_no_longer_opens_the_view(api: Api) -> None:
    c = api.client
    assert c.post("/api/auth/logout", headers=api.auth("viewer1")).status_code == 204
    c.cookies.set(COOKIE_NAME, api.tokens["viewer1"])
    assert c.get("/viser/").status_code == 401
    assert _refused_code(api, "/viser", SAME_ORIGIN) == CLOSE_UNAUTHORIZED
