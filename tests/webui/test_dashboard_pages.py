"""Sign-in and the participant form, in Debian's chromium at tablet size."""

from __future__ import annotations

import pytest

from tests.helpers.browser import OPERATOR, VIEWER, LiveServer, OpenPage, Screenshots, api_client, text_of

pytestmark = pytest.mark.browser


def test_sign_in_rejects_a_wrong_password_then_signs_in(open_page: OpenPage, screenshots: Screenshots) -> None:
    page, watch = open_page()
    page.goto("/")
    page.wait_for_selector("#signin-submit")
    assert page.is_visible("#estop"), "the e-stop is on every page, sign-in included"
    screenshots(page, "signin")
    watch.expect_http_error(401, "/api/auth/login")
    page.fill("#username", OPERATOR[0])
    page.fill("#password", "not-the-password")
    page.tap("#signin-submit")
    page.wait_for_selector("#signin-error:has-text('Wrong username or password')")
    page.fill("#password", OPERATOR[2])
    page.tap("#signin-submit")
    page.wait_for_selector("#participants-table")
    assert text_of(page, "#who-name").startswith(OPERATOR[0])
    assert page.get_attribute("#conn", "data-state") == "online"
    screenshots(page, "participants")


def test_participant_form_validates_previews_and_creates(
    open_page: OpenPage, screenshots: Screenshots, live_server: LiveServer
) -> None:
    page, watch = open_page(OPERATOR)
    page.tap("#new-participant")
    page.fill("#f-code", "PS-FORM")
    page.fill("#f-height_m", "1.72")
    page.fill("#f-body_mass_kg", "12")
    # Client-side check, beside the field, while typing.
    assert "between 20 and 250 kg" in text_of(page, "#e-body_mass_kg")
    assert page.get_attribute("#f-body_mass_kg", "aria-invalid") == "true"
    page.fill("#f-body_mass_kg", "70")
    assert page.text_content("#e-body_mass_kg") == ""
    # Live preview: 20 % × 70 kg = 14 Nm per Nm/kg; 1.2 Nm/kg → 16.8 Nm, clamped by a 12 Nm cap.
    assert page.text_content("#preview-scale") == "14.0 Nm per Nm/kg"
    page.fill("#f-max_torque_nm", "12")
    assert page.text_content("#preview-peak") == "12.0 Nm"
    assert "clamped" in text_of(page, "#preview-clamped")
    for _ in range(5):
        page.tap("[aria-label='Increase gain by 1 %']")
    assert page.input_value("#f-gain_percent") == "25"
    page.fill("#f-max_torque_nm", "30")
    assert page.text_content("#preview-peak") == "21.0 Nm"
    page.fill("#f-body_mass_kg", "300")
    page.tap("#save-participant")
    assert "between 20 and 250 kg" in text_of(page, "#e-body_mass_kg")
    screenshots(page, "participant_form", docs=True)
    page.fill("#f-body_mass_kg", "70")
    page.tap("#save-participant")
    page.wait_for_selector("tr[data-code='PS-FORM']")

    # The server's own rejection (duplicate code) also lands beside the field.
    watch.expect_http_error(409, "/api/participants")
    page.tap("#new-participant")
    page.fill("#f-code", "PS-FORM")
    page.fill("#f-body_mass_kg", "64")
    page.fill("#f-height_m", "1.6")
    page.tap("#save-participant")
    page.wait_for_selector("#e-code:not(:empty)")
    assert page.text_content("#form-error") == "A participant with code PS-FORM already exists."

    with api_client(live_server, OPERATOR) as api:
        listed = api.get("/api/participants")
        listed.raise_for_status()
        created = [p for p in listed.json() if p["code"] == "PS-FORM"]
    assert len(created) == 1
    assert created[0]["gain_fraction"] == pytest.approx(0.25)
    assert created[0]["body_mass_kg"] == 70


def test_viewer_cannot_edit_participants(open_page: OpenPage) -> None:
    page, _ = open_page(VIEWER)
    assert page.locator("#new-participant").count() == 0
    page.goto("/#/sessions/new")
    page.wait_for_selector("text=View only")
    assert page.locator("#start-session").count() == 0
