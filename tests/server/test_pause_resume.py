"""Pause assistance / Resume through the real app and a real loop process (simulated clock): the
pause is audited, ends ``paused`` without a fault, is left alone by the controller watchdog, and
Resume arms again; refusals say why."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from tests.helpers.server import Api, make_settings, open_api, wait_until

DASHBOARD_TIMEOUT_S = 1.0


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    settings = make_settings(
        tmp_path_factory.mktemp("pause"),
        realtime=False,
        loop_heartbeat_timeout_s=1.0,
        limits={"dashboard_heartbeat_timeout_s": DASHBOARD_TIMEOUT_S},
    )
    yield from open_api(settings)


def _state(api: Api, sid: int) -> str:
    return str(api.client.get(f"/api/sessions/{sid}", headers=api.auth("viewer1")).json()["state"])


@pytest.mark.slow
def test_pause_then_resume(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    p = api.participant("PS-PAUSE", gain_fraction=0.1)
    sid = c.post(
        "/api/sessions",
        json={"participant_id": p["id"], "source": "simulated", "source_options": {"seed": 1}},
        headers=op,
    ).json()["id"]
    assert c.post(f"/api/sessions/{sid}/start", headers=op).status_code == 200
    r = c.post(f"/api/sessions/{sid}/pause", headers=op)
    assert r.status_code == 409 and r.json()["detail"] == "pause refused: nothing to pause: assistance is disarmed"
    assert c.post(f"/api/sessions/{sid}/pause", headers=api.auth("viewer1")).status_code == 403
    assert c.post(f"/api/sessions/{sid}/rearm", headers=op).json()["state"] == "armed"

    r = c.post(f"/api/sessions/{sid}/pause", headers=op)
    assert r.status_code == 200 and r.json()["command"] == "Pause" and r.json()["ok"], r.text
    wait_until(lambda: _state(api, sid) == "paused")
    # Paused is zero torque and disarmed: the watchdog leaves it alone even with no controller.
    assert c.delete(f"/api/sessions/{sid}/control", headers=op).status_code == 200
    time.sleep(DASHBOARD_TIMEOUT_S + 1.0)
    assert _state(api, sid) == "paused"

    r = c.post(f"/api/sessions/{sid}/resume", headers=op)
    assert r.status_code == 200 and r.json()["state"] == "armed" and r.json()["session"]["controller"] == "op1", r.text
    r = c.post(f"/api/sessions/{sid}/resume", headers=op)
    assert r.status_code == 409 and r.json()["detail"] == "resume refused: not paused: assistance is armed"
    assert c.post(f"/api/sessions/{sid}/stop", headers=op).status_code == 200

    events = c.get(f"/api/sessions/{sid}/events", headers=op).json()
    pauses = [(e["action"], e["old_value"], e["new_value"]) for e in events if e["action"] in ("pause", "resume")]
    assert ("pause", "armed", "armed") in pauses and ("resume", "paused", "armed") in pauses
    assert not [e for e in events if e["kind"] == "fault"], "a pause is not a fault"
    assert any(e.get("text", "").startswith("op1 paused the assistance at") for e in events)
    assert c.post(f"/api/sessions/{sid}/pause", headers=op).status_code == 409
