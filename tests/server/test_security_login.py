"""The login throttle (per address and per account, growing lockouts, 429 with Retry-After) and
password hashing off the event loop."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import select

from server import auth
from server.db.engine import Database
from server.db.models import Event
from server.login_throttle import LoginThrottle, retry_after_header
from tests.helpers.server import PASSWORD, Api, make_settings, open_api


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_lockout_starts_after_the_free_failures_and_doubles_up_to_the_cap() -> None:
    clock = FakeClock()
    throttle = LoginThrottle(free_failures=3, base_s=1.0, max_s=8.0, clock=clock)
    keys = throttle.keys("10.0.0.5", "Op1")
    assert keys == ("ip:10.0.0.5", "user:op1")
    waits = []
    for _ in range(8):
        throttle.failed(keys)
        waits.append(throttle.retry_after_s(keys))
    assert waits == [0.0, 0.0, 0.0, 1.0, 2.0, 4.0, 8.0, 8.0]
    clock.now += 8.0
    assert throttle.retry_after_s(keys) == 0.0  # the window passed: one more try
    # another address for the same account is still counted on the account
    assert throttle.retry_after_s(throttle.keys("10.0.0.6", "op1")) == 0.0
    throttle.failed(throttle.keys("10.0.0.6", "op1"))
    assert throttle.retry_after_s(throttle.keys("10.0.0.7", "op1")) == 8.0
    throttle.succeeded(throttle.keys("10.0.0.7", "op1"))
    assert throttle.retry_after_s(throttle.keys("10.0.0.7", "op1")) == 0.0
    # failures long ago are forgotten
    other = throttle.keys("10.0.0.9", "op2")
    for _ in range(3):
        throttle.failed(other)
    clock.now += 7200.0
    throttle.failed(other)
    assert throttle.retry_after_s(other) == 0.0
    assert retry_after_header(0.2) == "1" and retry_after_header(2.5) == "3"


def test_bad_throttle_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="free_failures=0"):
        LoginThrottle(0, 1.0, 2.0)
    with pytest.raises(ValueError, match="base_s=3.0, max_s=2.0"):
        LoginThrottle(3, 3.0, 2.0)


@pytest.fixture
def throttled_api(tmp_path: Path) -> Iterator[Api]:
    yield from open_api(
        make_settings(tmp_path, login_free_failures=3, login_backoff_base_s=0.5, login_backoff_max_s=0.5)
    )


def test_a_burst_of_bad_logins_gets_429_then_a_correct_login_after_the_window_works(throttled_api: Api) -> None:
    c = throttled_api.client
    codes = [
        c.post("/api/auth/login", json={"username": "op1", "password": f"guess-{i}"}).status_code for i in range(10)
    ]
    assert codes[:3] == [401, 401, 401] and codes[3] == 401 and set(codes[4:]) == {429}
    refused = c.post("/api/auth/login", json={"username": "op1", "password": PASSWORD})
    assert refused.status_code == 429  # even the right password waits out the lockout
    assert int(refused.headers["retry-after"]) >= 1 and "too many failed logins" in refused.json()["detail"]
    # a locked-out address is answered at the edge, before its body is even parsed
    garbage = c.post("/api/auth/login", content=b"{not json", headers={"Content-Type": "application/json"})
    assert garbage.status_code == 429 and "retry-after" in garbage.headers
    time.sleep(0.6)
    ok = c.post("/api/auth/login", json={"username": "op1", "password": PASSWORD})
    assert ok.status_code == 200 and ok.json()["access_token"]
    # the lockout is in the audit trail
    database = Database(throttled_api.settings.db_url)
    with database.session() as db:
        actions = [e.action for e in db.scalars(select(Event))]
    database.dispose()
    assert "login_lockout" in actions


def test_the_password_is_checked_in_a_worker_thread(api: Api, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[bool] = []
    original = auth.authenticate

    def spy(db, username, password):  # type: ignore[no-untyped-def]
        try:
            asyncio.get_running_loop()
            seen.append(True)
        except RuntimeError:
            seen.append(False)
        return original(db, username, password)

    monkeypatch.setattr(auth, "authenticate", spy)
    assert api.client.post("/api/auth/login", json={"username": "op1", "password": PASSWORD}).status_code == 200
    assert seen == [False]  # no event loop in that thread: scrypt never blocks the server
