"""A simulated session driven from the dashboard, end to end: setup with confirmation, live charts,
arming, a gain change that the command stream follows, e-stop and re-arm, a viewer who cannot
control, a dropped socket, and the review page with its exports.

The tests of this module run in order on one session (starting a loop process costs seconds);
each asserts its own part of the flow.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page, Response, WebSocket, expect

from tests.helpers.browser import (
    OPERATOR,
    VIEWER,
    LiveServer,
    OpenPage,
    PageWatch,
    Screenshots,
    api_client,
    attribute_of,
    check_watch,
    network_switch,
    new_tablet_page,
    sign_in_as,
    text_of,
    write_artifact,
)

pytestmark = pytest.mark.browser

BODY_MASS_KG = 70.0
TORQUE_CAP_NM = 40.0


@dataclass
class TelemetryTap:
    """Telemetry frames as the page's live WebSocket received them."""

    frames: list[dict] = field(default_factory=list)
    page: Page | None = None
    responses: list[str] = field(default_factory=list)  # "METHOD /api/... status", for failure messages

    def attach(self, page: Page) -> None:
        self.page = page

        def on_response(r: Response) -> None:
            if "/api/" in r.url:
                self.responses.append(f"{r.request.method} {r.url.split('/api/', 1)[1]} {r.status}")

        page.on("response", on_response)

        def on_socket(ws: WebSocket) -> None:
            if "/live" not in ws.url:
                return

            def on_frame(payload: str | bytes) -> None:
                message = json.loads(payload)
                if message.get("type") == "telemetry":
                    message["_received_s"] = time.monotonic()
                    self.frames.append(message)

            ws.on("framereceived", on_frame)

        page.on("websocket", on_socket)

    def since(self, t_s: float) -> list[dict]:
        return [f for f in self.frames if f["_received_s"] >= t_s]

    def wait_for(self, predicate: Callable[[dict], bool], timeout_s: float, what: str) -> dict:
        deadline = time.monotonic() + timeout_s
        seen = len(self.frames)
        while time.monotonic() < deadline:
            for frame in self.frames[seen:]:
                if predicate(frame):
                    return frame
            seen = len(self.frames)
            assert self.page is not None, "attach() the tap to a page first"
            self.page.wait_for_timeout(50)  # lets Playwright deliver the WebSocket events
        last = self.frames[-1] if self.frames else None
        raise AssertionError(
            f"no telemetry frame with {what} within {timeout_s} s; last: {last and {k: last[k] for k in ('state', 'gain')}}"
        )


def command_scale(frames: list[dict], gain_fraction: float) -> float:
    """Median of command ÷ filtered estimate, over assisted samples at ``gain_fraction``, where the
    estimate is large and the cap does not clamp."""
    ratios = [
        cmd / est
        for f in frames
        if f["state"] == "armed" and f["gain"]["applied"] == pytest.approx(gain_fraction, abs=1e-3)
        for cmd, est in zip(f["command_nm"], f["filtered_nm_per_kg"], strict=True)
        if est is not None and cmd is not None and est > 0.3 and abs(cmd) < TORQUE_CAP_NM * 0.95
    ]
    assert len(ratios) >= 10, f"too few assisted samples at gain {gain_fraction} ({len(ratios)})"
    return statistics.median(ratios)


def arm_from_ui(page: Page, tap: TelemetryTap, attempts: int = 3) -> None:
    """Press ARM / RE-ARM, confirm, and wait until the loop reports armed. On a starved machine the
    loop can overrun again right after a re-arm, so the operator may need to press it again."""
    for attempt in range(attempts):
        page.wait_for_selector("#arm:not([disabled])")
        page.tap("#arm")
        page.wait_for_selector("#confirm[open]")
        page.tap("#confirm-ok")
        try:
            tap.wait_for(lambda f: f["state"] == "armed", 5, "state armed")
            return
        except AssertionError as exc:
            if attempt == attempts - 1:
                recent = [x for f in tap.frames[-100:] for x in f["faults"]]
                raise AssertionError(
                    f"{exc}; page says {page.text_content('#live-error')!r}, {page.text_content('#fault-banner')!r}; "
                    f"faults {recent}; requests {[r for r in tap.responses if 'health' not in r][-8:]}"
                ) from None


def assisted_frames(page: Page, tap: TelemetryTap, gain_fraction: float, n_frames: int = 30) -> list[dict]:
    """Collect ``n_frames`` armed frames at the applied gain. On a loaded machine the safety
    supervisor may latch an overrun; the operator then re-arms from the UI, as in the clinic."""
    collected: list[dict] = []
    faults_seen: list[str] = []
    deadline = time.monotonic() + 40
    while len(collected) < n_frames and time.monotonic() < deadline:
        start = len(tap.frames)
        page.wait_for_timeout(200)
        for f in tap.frames[start:]:
            if f["state"] == "armed" and f["gain"]["applied"] == pytest.approx(gain_fraction, abs=1e-3):
                collected.append(f)
            elif f["state"] == "faulted" and page.get_attribute("#loop-state", "data-state") == "faulted":
                codes = [x["code"] for x in f["faults"]]
                assert "estop" not in codes, "unexpected e-stop"
                faults_seen.extend(codes)
                arm_from_ui(page, tap)
                break
    assert len(collected) >= n_frames, (
        f"only {len(collected)} assisted frames at gain {gain_fraction}; faults {faults_seen}"
    )
    return collected


@dataclass
class LiveFlow:
    page: Page
    watch: PageWatch
    tap: TelemetryTap
    session_id: int
    participant_id: int


@pytest.fixture(scope="module")
def flow(browser: Browser, live_server: LiveServer) -> Iterator[LiveFlow]:
    """Operator tablet: create the participant by API, then set up and start the session in the UI."""
    with api_client(live_server, OPERATOR) as api:
        participant = api.post(
            "/api/participants",
            json={
                "code": "PS-LIVE",
                "body_mass_kg": BODY_MASS_KG,
                "height_m": 1.7,
                "paretic_side": "left",
                "gain_fraction": 0.20,
                "max_torque_nm": TORQUE_CAP_NM,
            },
        )
        participant.raise_for_status()
    context, page, watch = new_tablet_page(browser, live_server.base_url)
    tap = TelemetryTap()
    tap.attach(page)
    sign_in_as(page, OPERATOR)
    yield LiveFlow(page, watch, tap, session_id=0, participant_id=participant.json()["id"])
    context.close()
    assert not check_watch(watch), check_watch(watch)


def test_session_setup_confirms_then_starts_disarmed_and_charts_update(
    flow: LiveFlow, screenshots: Screenshots
) -> None:
    page = flow.page
    page.goto(f"/#/sessions/new?participant={flow.participant_id}")
    page.wait_for_selector("#setup-summary:has-text('DISARMED')")
    page.tap("#start-session")
    page.wait_for_selector("#confirm[open]")
    assert "DISARMED" in text_of(page, "#confirm-body")
    screenshots(page, "session_setup_confirm")
    page.tap("#confirm-ok")
    page.wait_for_url("**/#/live/*", timeout=30_000)
    flow.session_id = int(page.url.rsplit("/", 1)[1])
    first = flow.tap.wait_for(lambda f: True, 30, "any data")
    assert first["state"] in ("disarmed", "faulted"), "assistance must start disarmed (or latched off)"
    assert all(c == 0 for c in first["command_nm"]), "no torque before arming"
    page.wait_for_selector("#charts:not(.is-stale)")
    renders = page.evaluate("window.exostrideStats.chartRenders")
    page.wait_for_function(f"window.exostrideStats.chartRenders > {renders + 10}")
    # The strip charts draw what arrived: the last time on the x axis follows the stream.
    assert page.locator("#chart-torque canvas").count() == 1
    assert page.text_content("#phase-label") in ("STANCE", "SWING")
    assert page.get_attribute("#conn", "data-state") == "online"


def test_leg_view_is_embedded_through_the_server(
    flow: LiveFlow, live_server: LiveServer, screenshots: Screenshots
) -> None:
    """The 3D leg comes from viser on loopback, reached via /viser/ on the dashboard's own port."""
    page = flow.page
    # --disable-gpu: WebGL is software-rendered, so the view waits to be opened (it would stall the page).
    page.wait_for_selector("#leg-paused:has-text('without a GPU')")
    page.tap("#leg-toggle")
    page.wait_for_selector("#leg-iframe")
    assert page.get_attribute("#leg-iframe", "src") == "/viser/"
    assert page.get_attribute("#leg-toggle", "aria-pressed") == "true"
    page.frame_locator("#leg-iframe").locator("canvas").first.wait_for(state="attached", timeout=20_000)
    page.wait_for_timeout(1500)  # let the scene arrive for the screenshot
    screenshots(page, "live_with_3d_view")
    page.tap("#leg-toggle")
    page.wait_for_selector("#leg-paused")
    assert page.locator("#leg-iframe").count() == 0
    with api_client(live_server, OPERATOR) as api:
        assert api.get("/api/leg-view").json()["available"] is True
    import httpx

    assert httpx.get(f"{live_server.base_url}/viser/").status_code == 401, "the 3D view needs a signed-in user"


def test_arming_and_gain_change_scale_the_command_stream(
    flow: LiveFlow, screenshots: Screenshots, artifacts_dir: Path
) -> None:
    page, tap = flow.page, flow.tap
    arm_from_ui(page, tap)
    # Arming ramps the gain in from zero; measure once it has arrived.
    scale_before = command_scale(assisted_frames(page, tap, 0.20), 0.20)
    assert scale_before == pytest.approx(0.20 * BODY_MASS_KG, rel=0.1)

    for _ in range(10):
        page.tap("#gain-plus")
    assert page.text_content("#gain-proposed") == "30 %"
    page.tap("#gain-apply")
    page.wait_for_selector("#confirm[open]")
    assert "20 % to 30 %" in text_of(page, "#confirm-title")
    page.tap("#confirm-ok")
    scale_after = command_scale(assisted_frames(page, tap, 0.30), 0.30)
    assert scale_after == pytest.approx(0.30 * BODY_MASS_KG, rel=0.1)
    page.wait_for_selector("#gain-applied:has-text('30.0 %')")
    assert page.text_content("#gain-target") == "30.0 %"
    assert page.text_content("#scale-applied") == "21.0"
    assert float(text_of(page, "#scale-observed")) == pytest.approx(21.0, rel=0.1)

    # Frame rate of the page while the live view renders the stream.
    fps_samples = []
    for _ in range(4):
        page.wait_for_timeout(1000)
        fps_samples.append(page.evaluate("window.exostrideStats.fps"))
    stats = page.evaluate("window.exostrideStats")
    write_artifact(artifacts_dir, "webui_fps.json", {"fps_samples": fps_samples, **stats})
    # Headless chromium draws the 3D view in software (SwiftShader) on the shared build cores,
    # so this floor is far below what a tablet with a GPU reaches; it catches a render loop that stalls.
    assert min(fps_samples) >= 10, f"live view frame rate too low: {fps_samples}"
    assisted_frames(page, tap, 0.30, n_frames=5)  # armed (re-armed after any load-induced overrun)
    screenshots(page, "live_view", docs=True)


def test_estop_zeroes_torque_on_first_touch_latches_and_rearms(
    flow: LiveFlow, screenshots: Screenshots, live_server: LiveServer
) -> None:
    page, tap = flow.page, flow.tap
    t_stop = time.monotonic()
    page.tap("#estop")
    latched = tap.wait_for(lambda f: f["state"] == "faulted", 5, "state faulted after e-stop")
    # Zero command from the first latched frame on, and the measured torque follows to zero.
    tap.wait_for(lambda f: f["_received_s"] > latched["_received_s"] + 1.0, 5, "1 s after the e-stop")
    after = [f for f in tap.since(t_stop) if f["seq"] > latched["seq"]]
    assert after and all(c == 0 for f in after for c in f["command_nm"]), "command must be zero once latched"
    assert max(abs(m) for m in after[-1]["measured_nm"]) < 1.0, "the exo's measured torque must fall to zero"
    page.wait_for_selector("#loop-state[data-state='faulted']")
    page.wait_for_selector("#fault-banner:has-text('estop')")
    assert "How to re-arm" in text_of(page, "#fault-banner")
    assert page.text_content("#arm") == "RE-ARM"
    screenshots(page, "live_estop_latched")
    page.wait_for_timeout(1000)
    assert tap.frames[-1]["state"] == "faulted", "the e-stop stays latched without a re-arm"
    with api_client(live_server, OPERATOR) as api:
        actions = [e["action"] for e in api.get(f"/api/sessions/{flow.session_id}/events").json()]
    assert "estop" in actions

    page.tap("#arm")
    page.wait_for_selector("#confirm[open]")
    assert "Re-arm" in text_of(page, "#confirm-title")
    page.tap("#confirm-ok")
    tap.wait_for(lambda f: f["state"] == "armed", 10, "state armed after re-arm")
    # The e-stop leaves the banner. On a stalling VM a fresh timing fault (overrun, stale sensor, MCU
    # timeout) may latch right after the re-arm; the banner then names it beside the old e-stop.
    page.wait_for_function(
        "(() => { const b = document.querySelector('#fault-banner'); if (b.hidden) return true;"
        " return (b.dataset.codes || '').split(',').some((c) => c && c !== 'estop'); })()"
    )


def test_viewer_sees_everything_but_cannot_control(
    flow: LiveFlow, open_page: OpenPage, live_server: LiveServer, screenshots: Screenshots
) -> None:
    page, _ = open_page(VIEWER)
    page.goto(f"/#/live/{flow.session_id}")
    page.wait_for_selector("#charts:not(.is-stale)")
    assert "View only" in text_of(page, "#control-note")
    for control in ("#arm", "#stop-session", "#gain-plus", "#gain-minus", "#gain-apply"):
        assert page.is_disabled(control), f"{control} must be disabled for a viewer"
    assert page.is_enabled("#estop"), "anyone signed in may e-stop"
    # The operator in control sees who is watching.
    flow.page.wait_for_selector(f"#presence:has-text('{VIEWER[0]} (viewer')")
    assert "in control" in text_of(flow.page, "#presence")
    screenshots(page, "live_viewer")
    with api_client(live_server, VIEWER) as api:
        assert api.put(f"/api/sessions/{flow.session_id}/gain", json={"gain_fraction": 0.1}).status_code == 403
        assert api.post(f"/api/sessions/{flow.session_id}/rearm").status_code == 403


def test_dropped_socket_is_shown_at_once_and_reconnects(
    flow: LiveFlow, browser: Browser, live_server: LiveServer, screenshots: Screenshots
) -> None:
    """A viewer tablet whose network drops (the live socket sits in a worker, so the drop is made
    below the browser): STALE overlay and reconnection."""
    with network_switch(live_server) as network:
        context, page, watch = new_tablet_page(browser, network.base_url)
        sign_in_as(page, VIEWER)
        page.goto(f"/#/live/{flow.session_id}")
        page.wait_for_selector("#charts:not(.is-stale)")
        dropped_at = time.monotonic()
        network.cut()
        page.wait_for_selector("#stale-overlay:has-text('CONNECTION LOST')", timeout=2_000)
        assert time.monotonic() - dropped_at < 2.0, "the drop must be shown at once"
        # the live pill says reconnecting; the server poll may already say offline (worst wins)
        assert page.get_attribute("#conn", "data-state") in ("reconnecting", "offline")
        assert page.is_visible("#stale-overlay") and page.locator("#charts.is-stale").count() == 1
        page.wait_for_function("document.querySelector('#stale-overlay').textContent.includes('reconnecting in')")
        screenshots(page, "live_reconnecting")
        attempts = network.refused_live
        for _ in range(80):  # backoff: the next attempt comes within a few seconds
            if network.refused_live > attempts:
                break
            page.wait_for_timeout(100)
        assert network.refused_live > attempts, "the page must keep retrying"
        assert page.locator("#charts.is-stale").count() == 1, "still no live data while the network is down"
        network.restore()
        page.wait_for_selector("#charts:not(.is-stale)", timeout=15_000)
        assert page.is_hidden("#stale-overlay")
        page.wait_for_selector("#conn[data-state='online']", timeout=10_000)
        context.close()
    # Requests cut mid-flight by the drop fail in the console: those are the point of the test.
    cut = ("ERR_", "status of", "WebSocket connection to")
    assert not [e for e in watch.unexpected_errors() if not any(c in e for c in cut)], watch.errors
    assert not (watch.hosts - {"127.0.0.1", "localhost", "::1"})


def test_stop_then_review_report_and_exports(flow: LiveFlow, live_server: LiveServer, screenshots: Screenshots) -> None:
    page = flow.page
    page.tap("#stop-session")
    page.wait_for_selector("#confirm[open]")
    page.tap("#confirm-ok")
    page.wait_for_selector("#stale-overlay:has-text('stopped')", timeout=20_000)

    page.goto("/#/review")
    page.wait_for_selector(f"tr[data-session='{flow.session_id}']")
    page.select_option("#filter-participant", str(flow.participant_id))
    expect(page.locator("#sessions-table tbody tr")).to_have_count(1)
    page.fill("#filter-from", "2000-01-01")
    page.dispatch_event("#filter-from", "change")
    expect(page.locator("#sessions-table tbody tr")).to_have_count(1)
    page.fill("#filter-to", "2000-01-02")
    page.dispatch_event("#filter-to", "change")
    expect(page.locator("#sessions-table tbody tr")).to_have_count(0)
    page.tap("text=Clear filters")
    screenshots(page, "review_list")

    page.goto(f"/#/review/{flow.session_id}")
    page.wait_for_selector("#peak-summary")
    counts = text_of(page, "#report-counts")
    n_strides = int(counts.split(" strides")[0])
    assert n_strides >= 5
    assert page.locator("#stride-table tbody tr").count() == n_strides
    assert page.locator("#gait-cycle-chart canvas").count() == 1
    assert page.locator("#events-table tr[data-action='estop']").count() >= 1
    assert page.locator("#events-table tr[data-action='gain']").count() >= 1
    assert page.locator("#gain-timeline canvas").count() == 1
    peak_cells = page.locator("#peak-summary tbody td").all_text_contents()
    assert all(c != "—" for c in peak_cells), peak_cells
    screenshots(page, "review_session", docs=True, full_page=True)

    csv = page.request.get(attribute_of(page, "#export-csv", "href"))
    assert csv.ok and csv.headers["content-type"].startswith("text/csv")
    header = csv.text().splitlines()[0].split(",")
    assert header[0] == "time_s" and "ankle_moment_nm_per_kg" in header
    pdf = page.request.get(attribute_of(page, "#export-pdf", "href"))
    assert pdf.ok and pdf.body()[:5] == b"%PDF-"

    page.goto(f"/#/participants/{flow.participant_id}/trends")
    page.wait_for_selector("#trend-table tbody tr")
    headers = page.locator("#trend-table thead th").all_text_contents()
    assert "PF timing err. (% GC)" in headers and "DF timing err. (% GC)" in headers
    assert page.locator("#trend-timing .uplot").count() == 1
    screenshots(page, "participant_trends")
