"""The dashboard through network drops (browser offline emulation, ``context.set_offline``), on one
armed simulated session: ARM, Stop and Pause/Resume keep their slots in every state and viewport,
with the gain card beside the state badge in portrait; the E-STOP says whom it reaches (a second
participant's session runs for the first three tests, and the Live picker names both sessions:
participant, state and controller) and has a keyboard shortcut (Ctrl+Shift+E
twice) that one press or a held key does not fire; an E-STOP tapped while offline stays pending
behind a red banner and is delivered once the link is back, every try, before the server's
dashboard watchdog would have acted, as exactly one e-stop; meanwhile the live view dims what is
not current, counts down to the watchdog and never shows a green health strip; after an outage
longer than the watchdog the fault banner names the lost tablet connection, and the late e-stop is
still the operator's, with its tap time.

The tests of this module run in order on one session (starting a loop process costs seconds).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Browser, BrowserContext, Page, ViewportSize, WebSocket

from tests.helpers.browser import (
    OPERATOR,
    TABLET_PORTRAIT_VIEWPORT,
    TABLET_VIEWPORT,
    VIEWER,
    LiveServer,
    PageWatch,
    Screenshots,
    api_client,
    new_tablet_page,
    sign_in_as,
    text_of,
    write_artifact,
)
from tests.webui.test_dashboard_safety import arm, network_errors

pytestmark = pytest.mark.browser

WATCHDOG_S = 3.0  # Limits.dashboard_heartbeat_timeout_s (docs/safety.md): the server e-stops after it
SHORT_OUTAGE_S = 1.5
LONG_OUTAGE_S = 4.5
TRIES = 3
PHONE: ViewportSize = {"width": 390, "height": 844}
VIEWPORTS: dict[str, ViewportSize] = {
    "landscape": TABLET_VIEWPORT,
    "portrait": TABLET_PORTRAIT_VIEWPORT,
    "phone": PHONE,
}
SLOTS = ("#arm", "#stop-session", "#pause")
# The controls' boxes within the live view (the pending e-stop banner above it moves the whole view).
SLOTS_JS = """(ids) => Object.fromEntries(ids.map((id) => {
  const r = document.querySelector(id).getBoundingClientRect();
  const view = document.querySelector('.live').getBoundingClientRect();
  return [id, [Math.round(r.left - view.left), Math.round(r.top - view.top), Math.round(r.width), Math.round(r.height)]];
}))"""
IN_VIEW_JS = """(ids) => ids.map((id) => {
  const r = document.querySelector(id).getBoundingClientRect();
  return r.top >= 0 && r.bottom <= window.innerHeight && r.left >= 0 && r.right <= window.innerWidth;
})"""
# What the live view shows while the link is down, in one round trip (the outage is timed).
LOSS_JS = """() => ({
  banner: document.querySelector('#estop-pending').textContent,
  health: document.querySelector('#health-status').dataset.level,
  healthText: document.querySelector('#health-status').textContent,
  badge: document.querySelector('#loop-state').textContent,
  staleKeys: document.querySelector('#key-numbers').classList.contains('is-stale'),
  staleGain: document.querySelector('.gain-readout').classList.contains('is-stale'),
  keyOpacity: Number(getComputedStyle(document.querySelector('#key-numbers')).opacity),
})"""


def utc_s(iso: str) -> float:
    return datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp()


@dataclass
class NetworkFlow:
    page: Page
    context: BrowserContext
    watch: PageWatch
    session_id: int
    code: str
    other_id: int  # a second participant's session, running for the first three tests
    api: httpx.Client  # signed in as the operator, beside the browser
    heartbeats: list[float] = field(default_factory=list)  # wall clock of each heartbeat the page sent
    slots: dict[str, dict[str, list[int]]] = field(default_factory=dict)  # viewport → slot → box

    def events(self, session_id: int | None = None) -> list[dict]:
        """Every stored event row (``raw``: the loop's own records of a stop too)."""
        response = self.api.get(f"/api/sessions/{session_id or self.session_id}/events", params={"raw": "true"})
        response.raise_for_status()
        return response.json()

    def state(self, session_id: int | None = None) -> str:
        response = self.api.get(f"/api/sessions/{session_id or self.session_id}")
        response.raise_for_status()
        return response.json()["state"]

    def operator_estops(self) -> list[dict]:
        """The session's e-stops by a person (the watchdog's is a fault row, not an audit one)."""
        return [e for e in self.events() if e["action"] == "estop" and e["kind"] == "audit"]

    def watchdog_stops(self) -> list[dict]:
        return [e for e in self.events() if e["kind"] == "fault" and "dashboard_lost" in (e["message"] or "")]

    def last_heartbeat_before(self, t_wall: float) -> float:
        return max(t for t in self.heartbeats if t <= t_wall)


def ensure_armed(page: Page) -> None:
    if page.get_attribute("#loop-state", "data-state") != "armed":
        arm(page)


def slot_boxes(page: Page) -> dict[str, list[int]]:
    return page.evaluate(SLOTS_JS, list(SLOTS))


def start_session(api: httpx.Client, code: str, mass_kg: float) -> int:
    participant = api.post(
        "/api/participants",
        json={
            "code": code,
            "body_mass_kg": mass_kg,
            "height_m": 1.7,
            "paretic_side": "left",
            "gain_fraction": 0.2,
            "max_torque_nm": 40.0,
        },
    )
    participant.raise_for_status()
    session = api.post("/api/sessions", json={"participant_id": participant.json()["id"], "source": "simulated"})
    session.raise_for_status()
    api.post(f"/api/sessions/{session.json()['id']}/start", timeout=60.0).raise_for_status()  # a loop process starts
    return int(session.json()["id"])


@pytest.fixture(scope="module")
def flow(browser: Browser, live_server: LiveServer) -> Iterator[NetworkFlow]:
    """Two started (disarmed) sessions; the operator tablet on the first one's live view, in control."""
    with api_client(live_server, OPERATOR) as api:
        other_id = start_session(api, "PS-NET2", 60.0)
        session_id = start_session(api, "PS-NET", 70.0)
        context, page, watch = new_tablet_page(browser, live_server.base_url)
        heartbeats: list[float] = []

        def on_socket(ws: WebSocket) -> None:
            if "/live" in ws.url:  # seen wherever the page holds it, its worker included
                ws.on("framesent", lambda p: heartbeats.append(time.time()) if "heartbeat" in str(p) else None)

        page.on("websocket", on_socket)
        sign_in_as(page, OPERATOR)
        page.goto(f"/#/live/{session_id}")
        page.wait_for_selector("#charts:not(.is-stale)", timeout=30_000)
        page.wait_for_selector("#control-note:has-text('You have control')")
        yield NetworkFlow(page, context, watch, session_id, "PS-NET", other_id, api, heartbeats)
        context.set_offline(False)
        for sid in (session_id, other_id):
            api.post(f"/api/sessions/{sid}/stop")
    context.close()
    # Requests failed by the offline emulation are logged by the browser: that is the point here.
    unexpected = [e for e in watch.unexpected_errors() if not network_errors(e) and "INTERNET_DISCONNECTED" not in e]
    assert not unexpected, watch.errors


def test_controls_keep_their_slots_and_the_estop_names_its_reach(flow: NetworkFlow) -> None:
    """ARM | Stop | Pause/Resume at the same place in every state and viewport; in portrait the gain
    stepper is on screen with the state badge; the E-STOP reads "all 2 running" and names both."""
    page = flow.page
    page.wait_for_selector("#arm:not([disabled])", timeout=40_000)
    page.wait_for_selector("#estop-sub:has-text('all 2 running')", timeout=8_000)
    label = page.get_attribute("#estop", "aria-label") or ""
    assert f"PS-NET (session {flow.session_id})" in label and f"PS-NET2 (session {flow.other_id})" in label, label

    def record(state: str, viewports: tuple[str, ...]) -> None:
        for name in viewports:
            page.set_viewport_size(VIEWPORTS[name])
            boxes = slot_boxes(page)
            known = flow.slots.setdefault(name, boxes)
            assert boxes == known, f"{name}, {state}: the controls moved from {known} to {boxes}"
            if name == "portrait" and state == "armed":
                seen = page.evaluate(IN_VIEW_JS, ["#loop-state", "#gain-minus", "#gain-plus", "#gain-apply", "#estop"])
                assert all(seen), f"portrait: badge, gain stepper and E-STOP not all on screen: {seen}"

    # Each viewport in every state, in snake order (a resize costs a relayout and a chart redraw).
    record("disarmed", ("landscape", "portrait", "phone"))
    arm(page)
    record("armed", ("phone", "portrait", "landscape"))
    page.tap("#pause")
    page.wait_for_selector("#pause[data-action='resume']")
    record("pausing", ("landscape", "portrait", "phone"))
    page.set_viewport_size(TABLET_VIEWPORT)
    page.tap("#pause")
    page.wait_for_selector("#confirm[open]")
    page.tap("#confirm-ok")
    page.wait_for_selector("#loop-state[data-state='armed']")


def test_live_picker_names_participant_state_and_controller(
    flow: NetworkFlow, browser: Browser, live_server: LiveServer
) -> None:
    """With two sessions running, the Live page's picker names each one's participant, loop state and
    controller (not just "Session 7"), here for a viewer on a second tablet."""
    flow.api.delete(f"/api/sessions/{flow.other_id}/control").raise_for_status()  # its start took the lease
    context, page, watch = new_tablet_page(browser, live_server.base_url)
    try:
        sign_in_as(page, VIEWER)
        page.goto("/#/live")
        page.wait_for_selector("#live-picker")
        entries = {
            int(e.get_attribute("data-session-id") or 0): [
                line.strip() for line in e.inner_text().splitlines() if line.strip()
            ]
            for e in page.query_selector_all("#live-picker .picker-session")
        }
        assert entries.get(flow.session_id) == [
            f"PS-NET · session {flow.session_id}",
            "ARMED · assisting",
            f"controlled by {OPERATOR[0]}",
        ], entries
        assert entries.get(flow.other_id) == [
            f"PS-NET2 · session {flow.other_id}",
            "DISARMED · zero torque",
            "no one in control",
        ], entries
        assert not watch.unexpected_errors(), watch.errors
    finally:
        context.close()


def test_keyboard_estop_needs_the_chord_twice_and_reaches_every_running_session(flow: NetworkFlow) -> None:
    """Ctrl+Shift+E once, or held, does nothing; twice within a second stops both sessions and the
    toast names both. Tab from the page's start reaches the E-STOP first."""
    page = flow.page
    ensure_armed(page)
    try:
        page.keyboard.press("Control+Shift+E")
        page.wait_for_selector("#toast:has-text('once more')")
        page.wait_for_timeout(1100)  # past the window: the next press is a first one again
        page.keyboard.down("Control")
        page.keyboard.down("Shift")
        page.keyboard.down("E")
        page.keyboard.down("E")  # a held key's auto-repeat
        for key in ("E", "Shift", "Control"):
            page.keyboard.up(key)
        page.wait_for_timeout(1100)
        assert flow.state() == "armed", "one press, or a held key, must not e-stop"
        page.keyboard.press("Control+Shift+E")
        page.keyboard.press("Control+Shift+E")
        # Confirmed at once: a toast; an answer slower than 1 s: the banner, then its confirmation.
        told = page.wait_for_selector(
            "#toast:has-text('E-STOP sent'), #estop-pending[data-state='delivered']", timeout=5_000
        )
        assert told is not None
        said = told.text_content() or ""
        assert f"PS-NET (session {flow.session_id})" in said and f"PS-NET2 (session {flow.other_id})" in said, said
        assert flow.state() == "faulted" and flow.state(flow.other_id) == "faulted"
        # From the page's start (focus on the body, as after a load): one Tab reaches the E-STOP.
        page.evaluate(
            "(() => { const b = document.body; b.tabIndex = -1; b.focus(); b.removeAttribute('tabindex'); })()"
        )
        page.keyboard.press("Tab")
        assert page.evaluate("document.activeElement.id") == "estop", "the E-STOP is the first Tab stop"
    finally:
        flow.api.post(f"/api/sessions/{flow.other_id}/stop")
    page.wait_for_selector("#estop-sub:has-text('PS-NET')", timeout=8_000)


def test_estop_tapped_offline_is_delivered_once_the_link_is_back_every_try(
    flow: NetworkFlow, artifacts_dir: Path
) -> None:
    """1.5 s offline, shorter than the watchdog: the tap is sent again until it gets through, and
    reaches the server before the watchdog would have acted (3 s after the last heartbeat it got),
    as one e-stop."""
    page, context = flow.page, flow.context
    tries = []
    for attempt in range(1, TRIES + 1):
        ensure_armed(page)
        before = len(flow.operator_estops())
        lost_before = len(flow.watchdog_stops())
        offline_at = time.monotonic()
        offline_wall = time.time()
        context.set_offline(True)
        page.tap("#estop")
        page.wait_for_selector("#estop-pending[data-state='pending']", timeout=1_500)
        # The strip follows the network at once (offline event) and at 5 Hz; allow one slow render.
        page.wait_for_function("document.querySelector('#health-status').dataset.level !== 'ok'", timeout=1_000)
        seen = page.evaluate(LOSS_JS)
        boxes = slot_boxes(page)
        page.wait_for_timeout(max(0.0, SHORT_OUTAGE_S - (time.monotonic() - offline_at)) * 1000)
        context.set_offline(False)
        online_s = time.monotonic() - offline_at
        page.wait_for_selector("#estop-pending[data-state='delivered']", timeout=3_000)
        confirmation = text_of(page, "#estop-pending")
        stops = flow.operator_estops()
        assert len(stops) == before + 1, f"try {attempt}: {len(stops) - before} e-stops recorded: {stops[before:]}"
        heard_s = utc_s(stops[-1]["at"]) - flow.last_heartbeat_before(offline_wall)
        tries.append({"offline_s": round(online_s, 2), "estop_recorded_after_last_heartbeat_s": round(heard_s, 2)})
        assert "NOT DELIVERED" in seen["banner"] and "HARDWARE E-STOP" in seen["banner"], seen
        assert seen["health"] != "ok", f"health strip green while offline: {seen['healthText']}"
        assert seen["staleKeys"] and seen["staleGain"] and seen["keyOpacity"] < 0.8, seen
        assert "last seen ARMED" in seen["badge"] and "the server zeroes torque in" in seen["badge"], seen["badge"]
        assert boxes == flow.slots["landscape"], f"the controls moved while offline: {boxes}"
        assert heard_s < WATCHDOG_S, (
            f"try {attempt}: the e-stop reached the server {heard_s:.2f} s after the last heartbeat"
        )
        assert len(flow.watchdog_stops()) == lost_before, f"try {attempt}: the watchdog acted first"
        assert f"{flow.code} (session {flow.session_id}) e-stopped" in confirmation, confirmation
        assert stops[-1]["message"] == "dashboard e-stop button" and stops[-1]["username"] == OPERATOR[0], stops[-1]
        assert flow.state() == "faulted"
        page.wait_for_selector("#fault-banner[data-codes*='estop']")
        assert slot_boxes(page) == flow.slots["landscape"], "the controls moved when faulted"
    write_artifact(artifacts_dir, "webui_estop_offline.json", {"outage_s": SHORT_OUTAGE_S, "tries": tries})


def test_after_a_longer_outage_the_watchdog_is_named_and_the_late_estop_is_the_operators(
    flow: NetworkFlow, screenshots: Screenshots
) -> None:
    page, context = flow.page, flow.context
    ensure_armed(page)
    before = len(flow.operator_estops())
    offline_at = time.monotonic()
    context.set_offline(True)
    page.wait_for_selector("#loop-state[data-state='link-lost']", timeout=2_000)
    page.tap("#estop")
    page.wait_for_selector("#estop-pending[data-state='pending']", timeout=1_500)
    countdown = text_of(page, "#loop-state-note")
    screenshots(page, "live_offline_estop_pending", docs=True)
    page.wait_for_selector(
        "#loop-state-note:has-text('torque zeroed by the server')", timeout=int((WATCHDOG_S + 1.5) * 1000)
    )
    zeroed_after_s = time.monotonic() - offline_at
    page.wait_for_timeout(max(0.0, LONG_OUTAGE_S - (time.monotonic() - offline_at)) * 1000)
    assert "NOT DELIVERED" in text_of(page, "#estop-pending")
    context.set_offline(False)
    page.wait_for_selector("#estop-pending[data-state='delivered']", timeout=3_000)
    page.wait_for_selector("#fault-banner[data-codes^='dashboard_lost']", timeout=5_000)
    headline = text_of(page, "#fault-banner h2")
    what = text_of(page, "#fault-banner .fault-what")
    screenshots(page, "live_fault_dashboard_lost", docs=True)
    stops = flow.operator_estops()
    assert "the server zeroes torque in" in countdown, countdown
    assert zeroed_after_s >= WATCHDOG_S - 0.5, f"the countdown ran out after {zeroed_after_s:.2f} s"
    assert "Tablet connection lost" in headline and "E-stop pressed" not in headline, headline
    assert "Nobody pressed the e-stop" in what and "Before RE-ARM" in what, what
    assert flow.watchdog_stops(), f"the outage outlasted the watchdog, which zeroed the torque: {flow.events()[-4:]}"
    assert len(stops) == before + 1, f"{len(stops) - before} e-stops recorded: {stops[before:]}"
    late = stops[-1]
    assert late["username"] == OPERATOR[0] and late["tapped_at"], late
    assert utc_s(late["at"]) - utc_s(late["tapped_at"]) > WATCHDOG_S - 1.0, (
        f"recorded late, with the tap's time: {late}"
    )
