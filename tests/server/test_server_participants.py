"""Participants CRUD with the docs/api.md bounds, models listing and trends."""

from __future__ import annotations

import pytest

from tests.helpers.server import Api


def test_participant_crud(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    p = api.participant("PS-007", notes="left hemiparesis")
    assert p["gain_fraction"] == 0.20 and p["paretic_side"] == "left"
    assert c.get("/api/participants", headers=api.auth("viewer1")).json()[0]["code"] == "PS-007"
    assert c.get(f"/api/participants/{p['id']}", headers=op).json()["notes"] == "left hemiparesis"
    r = c.patch(f"/api/participants/{p['id']}", json={"body_mass_kg": 81.5, "gain_fraction": 0.3}, headers=op)
    assert r.status_code == 200 and r.json()["body_mass_kg"] == 81.5 and r.json()["gain_fraction"] == 0.3
    assert c.delete(f"/api/participants/{p['id']}", headers=op).status_code == 204
    assert c.get(f"/api/participants/{p['id']}", headers=op).status_code == 404


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("body_mass_kg", 19.9, "greater than or equal to 20"),
        ("body_mass_kg", 250.1, "less than or equal to 250"),
        ("body_mass_kg", "heavy", "valid number"),
        ("gain_fraction", 0.41, "exceeds the limit 0.4"),
        ("gain_fraction", -0.1, "greater than or equal to 0"),
        ("max_torque_nm", 41.0, "exceeds the device limit 40"),
        ("max_torque_nm", 0.0, "greater than 0"),
        ("height_m", 3.0, "less than or equal to 2.5"),
        ("paretic_side", "both", "'left', 'right' or 'none'"),
        ("code", "Jane Doe", "should match pattern"),
        ("code", "", "should match pattern"),
        ("unexpected", 1, "Extra inputs are not permitted"),
    ],
)
def test_participant_validation_is_422_with_a_message(api: Api, field: str, value: object, message: str) -> None:
    body = {"code": "PS-100", "body_mass_kg": 70.0, field: value}
    r = api.client.post("/api/participants", json=body, headers=api.auth("op1"))
    assert r.status_code == 422, r.text
    assert message in r.text


def test_duplicate_code_is_409(api: Api) -> None:
    a = api.participant("PS-001")
    api.participant("PS-002")
    r = api.client.post("/api/participants", json={"code": "PS-001", "body_mass_kg": 60}, headers=api.auth("op1"))
    assert r.status_code == 409 and "already exists" in r.json()["detail"]
    r = api.client.patch(f"/api/participants/{a['id']}", json={"code": "PS-002"}, headers=api.auth("op1"))
    assert r.status_code == 409


def test_patch_rejects_null_for_required_fields(api: Api) -> None:
    p = api.participant()
    r = api.client.patch(f"/api/participants/{p['id']}", json={"body_mass_kg": None}, headers=api.auth("op1"))
    assert r.status_code == 422 and "cannot be null" in r.json()["detail"]


def test_participant_with_sessions_cannot_be_deleted(api: Api) -> None:
    p = api.participant()
    assert (
        api.client.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1")).status_code == 201
    )
    r = api.client.delete(f"/api/participants/{p['id']}", headers=api.auth("op1"))
    assert r.status_code == 409 and "kept" in r.json()["detail"]


def test_models_lists_registered_artifacts(api: Api) -> None:
    models = api.client.get("/api/models", headers=api.auth("viewer1")).json()
    ids = {m["model_id"]: m for m in models}
    assert "test-model" in ids and ids["test-model"]["kind"] == "tcn2out"
    (api.settings.models_dir / "broken.npz").write_bytes(b"not a zip")
    assert len(api.client.get("/api/models", headers=api.auth("viewer1")).json()) == len(models)


def test_normative_band(api: Api) -> None:
    r = api.client.get("/api/normative", params={"speed_mps": 0.6}, headers=api.auth("viewer1"))
    band = r.json()
    assert r.status_code == 200 and len(band["pct"]) == len(band["mean"]) == len(band["sd"]) > 50
    assert max(band["mean"]) > 0.8  # plantarflexion peak, Nm/kg
    assert api.client.get("/api/normative", params={"speed_mps": -1}, headers=api.auth("viewer1")).status_code == 422


def test_trends_of_a_participant_without_strides(api: Api) -> None:
    p = api.participant()
    api.client.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1"))
    r = api.client.get(f"/api/participants/{p['id']}/trends", headers=api.auth("viewer1"))
    assert r.status_code == 200
    assert r.json()["sessions"][0]["n_strides"] == 0
    assert api.client.get("/api/participants/999/trends", headers=api.auth("viewer1")).status_code == 404
