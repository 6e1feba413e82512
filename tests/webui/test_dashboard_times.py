"""One time zone on every page, and the server's own watchdog timeout in the live view's countdown.

The tablet runs in New York time here (CDP timezone override), so a time formatted in the tablet's
zone cannot pass for the UTC one that the audit sentences and the PDF report use (docs/dashboard.md,
Times). The countdown text is rendered by the live view's own badge module, in the page, against a
health answer that says 7 s, then one that says nothing (the 3 s fallback)."""

from __future__ import annotations

import json
from datetime import datetime

import pytest
from playwright.sync_api import Route

from tests.helpers.browser import OPERATOR, LiveServer, OpenPage, api_client, sign_in_as

pytestmark = pytest.mark.browser

TABLET_ZONE = "America/New_York"

# The shared formatter (webui/js/dom.js), on an instant, a zone-less server time and a missing one.
FORMAT_JS = """async () => {
  const dom = await import('/js/dom.js');
  return [dom.fmtTime('2026-12-23T16:05:16.400Z'), dom.fmtTime('2026-12-23T16:05:16'), dom.fmtClock('2026-12-23T23:59:59+00:00'),
          dom.fmtDate(Date.UTC(2026, 11, 24, 2)), dom.fmtTime(null)];
}"""
# The live badge's loss note, lost 1 s after the last frame, armed: for the operator in control,
# and for a page that is not in control (no operator dashboard left). `timeoutS` is what the page
# took from GET /api/health, waited for until it is `want` (the health poll answers asynchronously).
BADGE_JS = """async (want) => {
  const connection = await import('/js/connection.js');
  const { createStateBadge } = await import('/js/live/state_badge.js');
  for (let i = 0; i < 100 && connection.dashboardTimeoutS() !== want; i++) {
    window.dispatchEvent(new Event('online'));  // the health check runs again at once
    await new Promise((r) => setTimeout(r, 50));
  }
  const state = (operator) => ({ ended: () => false, running: () => true, lossS: () => 1, loopState: 'armed',
    operator, viewers: [], me: { username: 'olivia', role: 'operator' }, socketDownAt: 1, session: {} });
  const texts = [true, false].map((operator) => {
    const badge = createStateBadge();
    badge.render(state(operator), 0);
    return badge.element.textContent;
  });
  return { timeoutS: connection.dashboardTimeoutS(), texts };
}"""


def utc_text(iso: str) -> str:
    return f"{datetime.fromisoformat(iso.replace('Z', '+00:00')):%Y-%m-%d %H:%M:%S} UTC"


def test_times_are_utc_with_the_zone_on_a_tablet_in_another_zone(open_page: OpenPage, live_server: LiveServer) -> None:
    """The review list shows the session's time as "2026-12-23 16:05:16 UTC", the server's instant,
    whatever the tablet's zone; the one formatter reads a zone-less server time as UTC."""
    with api_client(live_server, OPERATOR) as api:
        participant = api.post(
            "/api/participants",
            json={"code": "PS-UTC", "body_mass_kg": 64.0, "height_m": 1.66, "paretic_side": "right"},
        )
        participant.raise_for_status()
        session = api.post("/api/sessions", json={"participant_id": participant.json()["id"], "source": "simulated"})
        session.raise_for_status()
    page, _ = open_page()
    page.context.new_cdp_session(page).send("Emulation.setTimezoneOverride", {"timezoneId": TABLET_ZONE})
    sign_in_as(page, OPERATOR)
    assert page.evaluate("Intl.DateTimeFormat().resolvedOptions().timeZone") == TABLET_ZONE
    assert page.evaluate(FORMAT_JS) == [
        "2026-12-23 16:05:16 UTC",
        "2026-12-23 16:05:16 UTC",
        "23:59:59 UTC",
        "2026-12-24",
        "—",
    ]
    page.goto(f"/#/review?participant={participant.json()['id']}")
    page.wait_for_selector(f"tr[data-session='{session.json()['id']}']")
    started = page.inner_text(f"tr[data-session='{session.json()['id']}'] td:nth-child(3)")
    assert started == utc_text(session.json()["created_at"]), started


def test_live_countdown_uses_the_servers_watchdog_timeout(open_page: OpenPage) -> None:
    """GET /api/health says 7 s: the badge counts down from 7; an answer without it: from 3 s."""
    page, _ = open_page()
    health = {"status": "ok", "live_sessions": 0, "dashboard_heartbeat_timeout_s": 7.0}

    def answer(route: Route) -> None:
        route.fulfill(status=200, content_type="application/json", body=json.dumps(health))

    page.route("**/api/health", answer)
    page.goto("/#/signin")
    said = page.evaluate(BADGE_JS, 7)
    assert said["timeoutS"] == 7
    assert "the server zeroes torque in 6 s" in said["texts"][0], said
    assert "torque zeroed by the server after 7 s without an operator dashboard" in said["texts"][1], said
    del health["dashboard_heartbeat_timeout_s"]  # a server that does not say it
    said = page.evaluate(BADGE_JS, 3)
    assert said["timeoutS"] == 3 and "the server zeroes torque in 2 s" in said["texts"][0], said
