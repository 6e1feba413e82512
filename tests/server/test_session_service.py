"""The session service's refusals and its work without a loop, through the real app: every refusal
keeps its HTTP status and message, and a change to a session that does not run needs no loop."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.helpers.server import Api, make_settings, open_api


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    yield from open_api(make_settings(tmp_path_factory.mktemp("service")))


def _created(api: Api, code: str) -> int:
    p = api.participant(code, gain_fraction=0.1)
    r = api.client.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1"))
    assert r.status_code == 201 and r.json()["source"] == "simulated" and r.json()["state"] == "disarmed", r.text
    return int(r.json()["id"])


def _events(api: Api, sid: int) -> list[dict[str, Any]]:
    return api.client.get(f"/api/sessions/{sid}/events", headers=api.auth("viewer1")).json()


@pytest.mark.parametrize(
    ("method", "action"),
    [
        ("post", "start"),
        ("post", "stop"),
        ("post", "rearm"),
        ("post", "pause"),
        ("post", "resume"),
        ("post", "control"),
        ("delete", "control"),
    ],
)
def test_an_unknown_session_is_404(api: Api, method: str, action: str) -> None:
    r = api.client.request(method, f"/api/sessions/999999/{action}", headers=api.auth("op1"))
    assert r.status_code == 404 and r.json()["detail"] == "session 999999 not found", r.text


def test_an_unknown_session_gain_is_404(api: Api) -> None:
    r = api.client.put("/api/sessions/999999/gain", json={"gain_fraction": 0.1}, headers=api.auth("op1"))
    assert r.status_code == 404 and r.json()["detail"] == "session 999999 not found", r.text


def test_commands_to_a_session_that_does_not_run_are_409(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    sid = _created(api, "PS-SVC-1")
    for action in ("stop", "rearm", "pause", "resume"):
        r = c.post(f"/api/sessions/{sid}/{action}", headers=op)
        assert r.status_code == 409 and r.json()["detail"] == f"session {sid} is created, not running", (action, r.text)
    # The e-stop is never refused: the dashboard resends it until a 2xx, so a session with no
    # torque to stop answers 200 and says so; the tap is still recorded as the operator's.
    r = c.post(f"/api/sessions/{sid}/estop", headers=api.auth("viewer1"))
    assert r.status_code == 200 and r.json()["ok"], r.text
    assert r.json()["message"] == f"session {sid} has not started: no torque to stop"
    assert [(e["action"], e["username"]) for e in _events(api, sid) if e["action"] == "estop"] == [("estop", "viewer1")]


def test_the_lease_is_held_by_one_operator_and_released_by_them_or_an_admin(api: Api) -> None:
    c = api.client
    sid = _created(api, "PS-SVC-2")
    taken = c.post(f"/api/sessions/{sid}/control", headers=api.auth("op1"))
    assert taken.status_code == 200 and taken.json()["controller"] == "op1"
    r = c.post(f"/api/sessions/{sid}/control", headers=api.auth("op2"))
    assert r.status_code == 409 and r.json()["detail"] == f"control of session {sid} is held by op1"
    r = c.delete(f"/api/sessions/{sid}/control", headers=api.auth("op2"))
    assert r.status_code == 403
    assert r.json()["detail"] == "control is held by op1; only they or an admin may release it"
    r = c.delete(f"/api/sessions/{sid}/control", headers=api.auth("admin1"))
    assert r.status_code == 200 and r.json()["controller"] is None
    # Releasing a free lease changes nothing and audits nothing.
    assert c.delete(f"/api/sessions/{sid}/control", headers=api.auth("op2")).status_code == 200
    lease = [(e["action"], e["username"], e["old_value"], e["new_value"]) for e in _events(api, sid)]
    lease = [e for e in lease if e[0].startswith("control_")]
    assert lease == [("control_acquire", "op1", None, "op1"), ("control_release", "admin1", "op1", None)]


def test_the_gain_of_a_session_that_has_not_started_is_kept_for_its_start(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    sid = _created(api, "PS-SVC-3")
    r = c.put(f"/api/sessions/{sid}/gain", json={"gain_fraction": 0.15}, headers=op)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["command"] == "SetGain" and body["ok"] is True and body["by"] == "op1"
    assert body["message"] == "gain set to 0.15 for when the session starts" and body["state"] == "disarmed"
    assert body["session"]["gain_fraction"] == 0.15 and body["session"]["controller"] == "op1"
    gain = [e for e in _events(api, sid) if e["action"] == "gain"]
    assert [(e["old_value"], e["new_value"], e["message"]) for e in gain] == [
        ("0.1", "0.15", "gain set to 0.15 for when the session starts")
    ]
    r = c.put(f"/api/sessions/{sid}/gain", json={"gain_fraction": 0.95}, headers=op)
    assert r.status_code == 422 and "exceeds the limit" in r.json()["detail"]


def test_creation_is_audited_with_what_the_session_will_run(api: Api) -> None:
    sid = _created(api, "PS-SVC-4")
    (create,) = [e for e in _events(api, sid) if e["action"] == "create"]
    assert create["username"] == "op1" and '"participant": "PS-SVC-4"' in str(create["new_value"])
    assert '"source": "simulated"' in str(create["new_value"]) and '"gain_fraction": 0.1' in str(create["new_value"])
