"""The dashboard's vocabularies come from the server (GET /api/vocabulary): constants equal to the
channel's words, texts for every code, and a code without words shown raw, never breaking the page."""

from __future__ import annotations

import pytest

from hardware.channel import FaultCode, LoopState, SourceName
from server.vocabulary import FAULT_EXPLANATIONS, GENERIC_FAULT_EXPLANATION, SOURCE_TEXTS
from tests.helpers.browser import OPERATOR, LiveServer, OpenPage, api_client, text_of

pytestmark = pytest.mark.browser

CONSTANTS_JS = """async () => {
  const v = await import("/js/vocabulary.js");
  let unknownName = null;
  try { v.LoopState.NO_SUCH_STATE; } catch (err) { unknownName = err.message; }
  return {
    loopStates: { ...v.LoopState }, faultCodes: { ...v.FaultCode }, sources: { ...v.SourceName },
    estop: v.faultText("estop"), unknownFault: v.faultText("flux_capacitor"),
    unknownHeadline: v.faultHeadline("flux_capacitor"), unknownState: v.stateLabel("levitating"),
    armedLabel: v.stateLabel("armed"), replayLabel: v.sourceLabel("replay"), unknownName,
  };
}"""


def test_constants_and_texts_are_the_servers(open_page: OpenPage) -> None:
    page, _ = open_page()
    page.goto("/#/signin")
    page.wait_for_selector("#username")
    got = page.evaluate(CONSTANTS_JS)
    assert got["loopStates"] == {m.name: m.value for m in LoopState}
    assert got["faultCodes"] == {m.name: m.value for m in FaultCode}
    assert got["sources"] == {m.name: m.value for m in SourceName}
    assert got["estop"] == FAULT_EXPLANATIONS[FaultCode.ESTOP]
    assert got["unknownFault"] == GENERIC_FAULT_EXPLANATION
    assert got["unknownHeadline"] == "Safety stop"
    assert got["unknownState"] == "LEVITATING"
    assert got["armedLabel"] == "ARMED · assisting"
    assert got["replayLabel"] == SOURCE_TEXTS[SourceName.REPLAY].label
    assert "NO_SUCH_STATE" in got["unknownName"]


def test_setup_page_offers_the_servers_sources(open_page: OpenPage) -> None:
    page, _ = open_page(OPERATOR)
    page.goto("/#/sessions/new")
    page.wait_for_selector("#setup-form")
    for source in SourceName:
        assert page.text_content(f"label:has(#f-source-{source.value})") == SOURCE_TEXTS[source].label
    assert page.is_checked(f"#f-source-{SourceName.SIMULATED.value}")
    page.tap(f"label:has(#f-source-{SourceName.REPLAY.value})")
    assert page.text_content("#source-hint") == SOURCE_TEXTS[SourceName.REPLAY].hint


def test_a_fault_code_without_words_shows_raw_with_a_generic_text(open_page: OpenPage, live_server: LiveServer) -> None:
    with api_client(live_server, OPERATOR) as api:
        participant = api.post(
            "/api/participants",
            json={
                "code": "PS-VOCAB",
                "body_mass_kg": 70.0,
                "height_m": 1.7,
                "paretic_side": "left",
                "gain_fraction": 0.2,
                "max_torque_nm": 40.0,
            },
        )
        participant.raise_for_status()
        session = api.post("/api/sessions", json={"participant_id": participant.json()["id"]})
        session.raise_for_status()
        sid = session.json()["id"]
    page, _ = open_page(OPERATOR)
    # A stopped session latched by a code this dashboard has no words for (a newer loop's, say).
    stopped = {**session.json(), "status": "stopped", "state": "faulted", "stopped_at": session.json()["created_at"]}
    fault = {"kind": "fault", "action": "flux_capacitor", "message": "1.21 GW", "at": "2026-01-01T10:00:00Z"}
    page.route(f"**/api/sessions/{sid}", lambda route: route.fulfill(json=stopped))
    page.route(f"**/api/sessions/{sid}/events", lambda route: route.fulfill(json=[fault]))
    page.goto(f"/#/live/{sid}")
    page.wait_for_selector("#fault-banner:not([hidden])")
    assert "flux_capacitor" in text_of(page, "#fault-banner h2")
    what = text_of(page, "#fault-banner .fault-what")
    assert GENERIC_FAULT_EXPLANATION in what and "(1.21 GW)" in what
    assert text_of(page, "#loop-state").startswith("SESSION ENDED")
