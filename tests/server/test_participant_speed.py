"""The participant's comfortable walking speed: stored, bounded like the data format's, optional."""

from __future__ import annotations

from tests.helpers.server import Api


def test_comfortable_speed_is_stored_bounded_and_optional(api: Api) -> None:
    created = api.participant("PS-SPEED", comfortable_speed_mps=0.65)
    assert created["comfortable_speed_mps"] == 0.65
    assert api.participant("PS-NOSPEED")["comfortable_speed_mps"] is None
    op = api.auth("op1")
    for bad in (5.0, 0.0):
        r = api.client.post(
            "/api/participants", json={"code": "PS-BAD", "body_mass_kg": 70.0, "comfortable_speed_mps": bad}, headers=op
        )
        assert r.status_code == 422 and "comfortable_speed_mps" in r.text, r.text
    r = api.client.patch(f"/api/participants/{created['id']}", json={"comfortable_speed_mps": 1.1}, headers=op)
    assert r.status_code == 200 and r.json()["comfortable_speed_mps"] == 1.1
    r = api.client.patch(f"/api/participants/{created['id']}", json={"comfortable_speed_mps": None}, headers=op)
    assert r.status_code == 200 and r.json()["comfortable_speed_mps"] is None
