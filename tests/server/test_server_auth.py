"""Accounts, sign-in and the 401/403 wall around every protected route."""

from __future__ import annotations

import re
from datetime import UTC, datetime, timedelta

from sqlalchemy import update

from server.auth import hash_password, verify_password
from server.db.engine import Database
from server.db.models import AuthToken
from tests.helpers.server import PASSWORD, Api
from tests.server.websocket_refusal import refused_with

PUBLIC = {("GET", "/api/health"), ("GET", "/api/vocabulary"), ("POST", "/api/auth/login")}
# Routes a viewer may not call (operator or above).
OPERATOR_ROUTES = {
    ("POST", "/api/participants"),
    ("PATCH", "/api/participants/{participant_id}"),
    ("DELETE", "/api/participants/{participant_id}"),
    ("POST", "/api/sessions"),
    ("POST", "/api/sessions/{session_id}/control"),
    ("DELETE", "/api/sessions/{session_id}/control"),
    ("POST", "/api/sessions/{session_id}/start"),
    ("POST", "/api/sessions/{session_id}/stop"),
    ("POST", "/api/sessions/{session_id}/rearm"),
    ("POST", "/api/sessions/{session_id}/pause"),
    ("POST", "/api/sessions/{session_id}/resume"),
    ("PUT", "/api/sessions/{session_id}/gain"),
    ("POST", "/api/sessions/{session_id}/ground-truth"),
}


def api_routes(api: Api) -> list[tuple[str, str]]:
    paths = api.app.openapi()["paths"]
    return sorted((m.upper(), p) for p, ops in paths.items() for m in ops if p.startswith("/api/"))


def concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "1", path)


def test_password_hash_is_salted_scrypt() -> None:
    a, b = hash_password("s3cret-pass"), hash_password("s3cret-pass")
    assert a != b and a.startswith("scrypt$") and "s3cret" not in a
    assert verify_password("s3cret-pass", a) and not verify_password("wrong-pass", a)
    assert not verify_password("x", "not-a-hash")


def test_login_sets_httponly_strict_cookie_and_me_works(api: Api) -> None:
    r = api.client.post("/api/auth/login", json={"username": "op1", "password": PASSWORD})
    assert r.status_code == 200
    body = r.json()
    assert body["token_type"] == "bearer" and len(body["access_token"]) > 30
    cookie = r.headers["set-cookie"].lower()
    assert "httponly" in cookie and "samesite=strict" in cookie and "max-age=" in cookie
    # The cookie alone authenticates (browser dashboard).
    assert api.client.get("/api/auth/me").json() == {"username": "op1", "role": "operator"}
    api.client.cookies.clear()
    assert api.client.get("/api/auth/me").status_code == 401


def test_wrong_password_and_unknown_user_are_401(api: Api) -> None:
    for body in ({"username": "op1", "password": "nope-nope"}, {"username": "ghost", "password": PASSWORD}):
        r = api.client.post("/api/auth/login", json=body)
        assert r.status_code == 401 and r.json()["detail"] == "wrong username or password"


def test_logout_revokes_the_token(api: Api) -> None:
    token = api.client.post("/api/auth/login", json={"username": "viewer1", "password": PASSWORD}).json()[
        "access_token"
    ]
    api.client.cookies.clear()
    headers = {"Authorization": f"Bearer {token}"}
    assert api.client.get("/api/auth/me", headers=headers).status_code == 200
    # the e-stop's recent sign-ins (no database round trip) know the token before logout, not after
    assert api.client.post("/api/sessions/999/estop", headers=headers).status_code == 404
    assert api.client.post("/api/auth/logout", headers=headers).status_code == 204
    assert api.client.get("/api/auth/me", headers=headers).status_code == 401
    assert api.client.post("/api/sessions/999/estop", headers=headers).status_code == 401


def test_expired_token_is_rejected(api: Api) -> None:
    database = Database(api.settings.db_url)
    with database.session() as db:
        db.execute(update(AuthToken).values(expires_at=datetime.now(UTC) - timedelta(seconds=1)))
    database.dispose()
    r = api.client.get("/api/auth/me", headers=api.auth("admin1"))
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"


def test_every_protected_route_requires_authentication(api: Api) -> None:
    routes = api_routes(api)
    assert len(routes) >= 20
    for method, path in routes:
        if (method, path) in PUBLIC:
            continue
        for headers in ({}, {"Authorization": "Bearer not-a-real-token"}):
            r = api.client.request(method, concrete(path), headers=headers)
            assert r.status_code == 401, (method, path, r.status_code, r.text)
    assert api.client.get("/api/health").status_code == 200


def test_viewer_gets_403_on_operator_routes(api: Api) -> None:
    routes = set(api_routes(api))
    assert OPERATOR_ROUTES <= routes
    for method, path in sorted(OPERATOR_ROUTES):
        r = api.client.request(method, concrete(path), headers=api.auth("viewer1"))
        assert r.status_code == 403, (method, path, r.status_code, r.text)
        assert "operator" in r.json()["detail"]
    # Reading is open to viewers.
    for method, path in routes - OPERATOR_ROUTES - PUBLIC:
        if method == "GET" and "{" not in path:
            assert api.client.get(path, headers=api.auth("viewer1")).status_code == 200, path


def test_websocket_requires_authentication(api: Api) -> None:
    assert refused_with(api.client, "/api/sessions/1/live") == 4401
