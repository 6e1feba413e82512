"""/stop always stops: through the real app and a real loop process (simulated clock), start, arm,
pause, resume and stop while the control lease is taken and released beside it, as a dashboard
does; every stop ends the session promptly, and nothing takes control of it afterwards."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from tests.helpers.server import Api, make_settings, open_api, wait_until

STOP_WITHIN_S = 10.0  # generous for a shared 2-core machine; a healthy stop takes well under 1 s


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    settings = make_settings(tmp_path_factory.mktemp("stop"), realtime=False, loop_heartbeat_timeout_s=2.0)
    yield from open_api(settings)


def _lease_traffic(api: Api, sid: int, stop: threading.Event, codes: list[int]) -> None:
    """Take and release control as fast as the server answers (a dashboard re-taking its lease)."""
    op = api.auth("op1")
    while not stop.is_set():
        codes.append(api.client.post(f"/api/sessions/{sid}/control", headers=op).status_code)
        codes.append(api.client.delete(f"/api/sessions/{sid}/control", headers=op).status_code)


@pytest.mark.slow
def test_stop_ends_every_cycle_with_lease_traffic_beside_it(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    p = api.participant("PS-STOP", gain_fraction=0.1)
    for cycle in range(2):
        sid = c.post(
            "/api/sessions",
            json={"participant_id": p["id"], "source": "simulated", "source_options": {"seed": cycle}},
            headers=op,
        ).json()["id"]
        assert c.post(f"/api/sessions/{sid}/start", headers=op).status_code == 200
        assert c.post(f"/api/sessions/{sid}/rearm", headers=op).json()["state"] == "armed"
        assert c.post(f"/api/sessions/{sid}/pause", headers=op).status_code == 200

        def paused(sid: int = sid) -> bool:
            return c.get(f"/api/sessions/{sid}", headers=op).json()["state"] == "paused"

        wait_until(paused)
        assert c.post(f"/api/sessions/{sid}/resume", headers=op).json()["state"] == "armed"

        stop_lease = threading.Event()
        codes: list[int] = []
        traffic = threading.Thread(target=_lease_traffic, args=(api, sid, stop_lease, codes), daemon=True)
        traffic.start()
        time.sleep(0.2)
        asked = time.monotonic()
        r = c.post(f"/api/sessions/{sid}/stop", headers=op)
        took_s = time.monotonic() - asked
        stop_lease.set()
        traffic.join(10.0)
        assert r.status_code == 200 and r.json()["message"] == "stopped", r.text
        assert took_s < STOP_WITHIN_S, f"stop took {took_s:.1f} s"
        session = c.get(f"/api/sessions/{sid}", headers=op).json()
        assert session["status"] == "stopped" and session["controller"] is None, session
        assert codes and set(codes) <= {200, 409}, codes

        # A finished session has nothing to control: the lease is refused, and the audit trail
        # shows no one taking control after the stop.
        r = c.post(f"/api/sessions/{sid}/control", headers=op)
        assert r.status_code == 409 and r.json()["detail"] == f"session {sid} is stopped: nothing to control", r.text
        events = [e["action"] for e in c.get(f"/api/sessions/{sid}/events", headers=op).json()]
        assert "stop" in events and "control_acquire" not in events[events.index("stop") :], events
