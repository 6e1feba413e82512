"""Per-patient calibration in the dashboard, end to end at a tiny scale: sessions with ground truth,
held-out choice, progress, the before/after table, "use this model" and "revert to default"."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.db.engine import Database
from tests.helpers.browser import OPERATOR, LiveServer, OpenPage, Screenshots, api_client, text_of
from tests.server.test_calibration_api import record_session, simulated_walks

pytestmark = pytest.mark.browser


def test_calibration_panel_end_to_end(
    open_page: OpenPage, screenshots: Screenshots, live_server: LiveServer, tmp_path: Path
) -> None:
    with api_client(live_server, OPERATOR) as api:
        r = api.post(
            "/api/participants",
            json={"code": "PS-CALIB", "body_mass_kg": 68.0, "height_m": 1.68, "paretic_side": "left"},
        )
        r.raise_for_status()
        pid = r.json()["id"]
        default_id = next(m["model_id"] for m in api.get("/api/models").json() if m["is_default"])
    database = Database(f"sqlite:///{live_server.data_dir / 'exostride.db'}")
    try:
        sessions = [record_session(database, pid, w) for w in simulated_walks(tmp_path / "walks", 3, bout_s=15.0)]
        no_truth = record_session(
            database, pid, simulated_walks(tmp_path / "walks2", 1, bout_s=10.0)[0], source="hardware"
        )
    finally:
        database.dispose()

    page, _ = open_page(OPERATOR)
    page.goto(f"/#/participants/{pid}/calibration")
    page.wait_for_selector("#calib-sessions")
    for sid in sessions:
        assert page.is_checked(f"#calib-s-{sid}")
    assert page.query_selector(f"#calib-s-{no_truth}") is None  # no ground truth: not offered
    assert page.input_value("#calib-held-out") == str(sessions[-1])  # the last one by default
    page.select_option("#calib-held-out", str(sessions[1]))
    # Touch targets and text size of the panel (buttons, check rows, fields; body text ≥ 16 px).
    sizes = page.evaluate("""() => [...document.querySelectorAll('#calib-form .btn, .calib-choice, #calib-form select')]
        .map((el) => { const r = el.getBoundingClientRect(); return [el.id || el.className, r.height, parseFloat(getComputedStyle(el).fontSize)]; })""")
    assert sizes and all(h >= 44 and f >= 16 for _, h, f in sizes), sizes
    screenshots(page, "calibration-setup")
    page.tap("#calib-start")
    page.wait_for_selector("#calib-progress-card:not([hidden])")
    page.wait_for_selector("#calib-result", timeout=240_000)
    assert (
        float(
            page.get_attribute("#calib-progress", "value")
            or page.evaluate("document.querySelector('#calib-progress').value")
        )
        == 1.0
    )
    for row in ("base_model", "personal_model", "zero", "phase_template_base", "phase_template_personal"):
        assert page.is_visible(f"#calib-result tr[data-row='{row}']")
    text = text_of(page, "#calib-result")
    assert "raw / delivered" in text and "R²" in text
    assert text_of(page, "#calib-verdict").strip()
    screenshots(page, "calibration-result", docs=True, full_page=True)

    with api_client(live_server, OPERATOR) as api:
        listed = api.get(f"/api/models?participant_id={pid}").json()
    personal = listed[0]
    assert personal["participant_id"] == pid
    page.tap("#calib-use")
    page.wait_for_selector("#setup-form")
    page.wait_for_function(f"document.querySelector('#f-model').value === {personal['model_id']!r}")
    assert "(personal)" in text_of(page, "#f-model")
    page.tap("#use-default-model")  # revert: one tap
    assert page.input_value("#f-model") == default_id
