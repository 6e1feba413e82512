"""The dashboard's forms at tablet size: a refused participant form puts focus on its first invalid
field (and names the fields), Height is optional as on the server, the "Did you mean 20 %?" question
only ever quotes a valid mass; the session setup warns about the participant's running session and,
after the server's 409, offers to open it in Live or to stop it."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from playwright.sync_api import Page, Route

from tests.helpers.browser import OPERATOR, LiveServer, OpenPage, Screenshots, api_client, text_of

pytestmark = pytest.mark.browser

ACTIVE_ID_JS = "() => document.activeElement.id"


def answer_once(page: Page, method: str, query_part: str, respond: Callable[[Route], None]) -> list[str]:
    """Answer the first ``method`` request to /api/sessions whose URL holds ``query_part`` (the
    bare path when empty) with ``respond``; every other request goes on to the server. Returns the
    list of URLs it answered (one at most)."""
    answered: list[str] = []

    def handler(route: Route) -> None:
        url = route.request.url
        bare = url.split("?")[0].endswith("/api/sessions")
        wanted = query_part in url if query_part else "?" not in url
        if answered or route.request.method != method or not bare or not wanted:
            route.fallback()
            return
        answered.append(url)
        respond(route)

    page.route("**/api/sessions*", handler)
    return answered


def test_failed_submit_focuses_the_first_invalid_field(open_page: OpenPage, live_server: LiveServer) -> None:
    page, _ = open_page(OPERATOR)
    page.tap("#new-participant")
    page.wait_for_selector("#participant-form")
    required = page.evaluate("() => [...document.querySelectorAll('[aria-required=true]')].map((el) => el.id)")
    assert {"f-code", "f-body_mass_kg", "f-gain_percent", "f-max_torque_nm"} <= set(required), required
    assert "f-height_m" not in required and "*" not in text_of(page, "label[for='f-height_m']")
    assert text_of(page, "label[for='f-body_mass_kg']").endswith("*")

    page.fill("#f-code", "PS-FOCUS")
    page.fill("#f-height_m", "9")  # out of range
    page.fill("#f-gain_percent", "0.2")  # a fraction: it would ask "Did you mean 20 %?"
    page.tap("#save-participant")  # body mass still empty
    assert page.evaluate(ACTIVE_ID_JS) == "f-body_mass_kg"
    assert not page.is_visible("#confirm"), "no gain question while the mass is invalid"
    assert text_of(page, "#form-error") == "Please correct the highlighted fields."
    # What a screen reader reads with the focused field: its label and its error (aria-describedby).
    described = page.evaluate(
        "() => document.activeElement.getAttribute('aria-describedby').split(' ')"
        ".map((id) => document.getElementById(id).textContent).join(' ')"
    )
    assert "Body mass must be between 20 and 250 kg." in described, described
    assert "Height: empty (not measured) or between 0.5 and 2.5 m." in text_of(page, "#e-height_m")
    page.fill("#f-body_mass_kg", "70")
    page.tap("#save-participant")
    assert page.evaluate(ACTIVE_ID_JS) == "f-height_m"
    assert not page.is_visible("#confirm")

    page.fill("#f-height_m", "")  # not measured: allowed, as the server allows it
    page.tap("#save-participant")
    page.wait_for_selector("#confirm[open]:has-text('Did you mean 20 %?')")
    body = text_of(page, "#confirm-body")
    assert "0.2 means 0.2 % (0.1 Nm per Nm/kg)" in body and "20 % of body mass (14.0 Nm per Nm/kg)" in body, body
    page.tap("#confirm-ok")
    page.wait_for_selector("tr[data-code='PS-FOCUS']")
    with api_client(live_server, OPERATOR) as api:
        created = next(p for p in api.get("/api/participants").json() if p["code"] == "PS-FOCUS")
    assert created["height_m"] is None and created["gain_fraction"] == pytest.approx(0.20)


def test_setup_offers_to_open_or_stop_the_running_session(
    open_page: OpenPage, live_server: LiveServer, screenshots: Screenshots
) -> None:
    with api_client(live_server, OPERATOR) as api:
        r = api.post("/api/participants", json={"code": "PS-RUN", "body_mass_kg": 66.0, "paretic_side": "right"})
        r.raise_for_status()
        pid = r.json()["id"]
        r = api.post("/api/sessions", json={"participant_id": pid, "source": "simulated"})
        r.raise_for_status()
        sid = r.json()["id"]
        api.post(f"/api/sessions/{sid}/start", timeout=30.0).raise_for_status()  # a loop process: seconds
    page, watch = open_page(OPERATOR)
    try:
        # Warned before any submit: the participant already has a running session.
        page.goto(f"/#/sessions/new?participant={pid}")
        page.wait_for_selector("#running-offer")
        assert text_of(page, "#running-offer-title") == f"PS-RUN already has session {sid} running"
        screenshots(page, "setup_running_offer", docs=True)

        # This page's list is stale (the session started after it looked): the server's 409 brings the offer.
        watch.expect_http_error(409, "/api/sessions")
        answered = answer_once(page, "GET", "status=running", lambda route: route.fulfill(json=[]))
        page.tap("#start-session")
        page.wait_for_selector("#confirm[open]")
        page.tap("#confirm-ok")
        page.wait_for_selector("#setup-error:has-text('Not started')")
        assert len(answered) == 1, answered
        assert text_of(page, "#setup-error") == f"Not started: PS-RUN already has session {sid} running."
        assert page.evaluate(ACTIVE_ID_JS) == "running-offer"
        assert "open it or stop it" in text_of(page, "#running-offer")  # the server's own words
        with api_client(live_server, OPERATOR) as api:
            running = api.get(f"/api/sessions?participant_id={pid}&status=running").json()
        assert [s["id"] for s in running] == [sid], running

        # A plain 409 (a server without `running_session_id`): the page finds the running session itself.
        listed = answer_once(page, "GET", "status=running", lambda route: route.fulfill(json=[]))
        posted = answer_once(page, "POST", "", lambda route: route.fulfill(status=409, json={"detail": "busy"}))
        page.tap("#start-session")
        page.wait_for_selector("#confirm[open]")
        page.tap("#confirm-ok")
        page.wait_for_selector("#running-offer:has-text('busy')")
        assert len(listed) == 1 and len(posted) == 1, (listed, posted)
        assert text_of(page, "#running-offer-title") == f"PS-RUN already has session {sid} running"

        page.tap("#running-open")
        page.wait_for_url(f"**/#/live/{sid}")
        page.wait_for_function(
            "(h) => document.activeElement.tagName === 'H1' && document.activeElement.textContent === h",
            arg=f"Session {sid} · PS-RUN",
        )

        page.goto(f"/#/sessions/new?participant={pid}")
        page.wait_for_selector("#running-offer")
        page.tap("#running-stop")
        page.wait_for_selector(f"#confirm[open]:has-text('Stop session {sid}?')")
        page.tap("#confirm-ok")
        page.wait_for_selector(f"#running-stopped:has-text('Session {sid} stopped')")
        assert page.evaluate(ACTIVE_ID_JS) == "start-session"
        with api_client(live_server, OPERATOR) as api:
            assert api.get(f"/api/sessions/{sid}").json()["status"] != "running"
    finally:
        with api_client(live_server, OPERATOR) as api:
            api.post(f"/api/sessions/{sid}/stop")
