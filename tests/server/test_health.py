"""`GET /api/health`: public liveness that also tells the dashboard the watchdog's configured timeout."""

from __future__ import annotations

from pathlib import Path

from tests.helpers.server import make_settings, open_api


def test_health_says_the_configured_dashboard_watchdog_timeout(tmp_path: Path) -> None:
    """The dashboard's countdown to the watchdog reads this value (docs/api.md); a non-default one
    shows it is the configured setting, not a copy of the default."""
    settings = make_settings(tmp_path, limits={"dashboard_heartbeat_timeout_s": 4.5})
    for api in open_api(settings):
        response = api.client.get("/api/health")  # no token: public, like the login page
        assert response.status_code == 200
        assert response.json() == {"status": "ok", "live_sessions": 0, "dashboard_heartbeat_timeout_s": 4.5}
