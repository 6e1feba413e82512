"""Participant assistance settings: defaults, bounds (422 naming the field), audit, and the session start
that passes them to the loop (refused with a clear message when the model cannot serve them)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.helpers.server import Api, make_settings, open_api, register_test_model


def register_tcn1out_model(models_dir: Path, model_id: str = "one-head") -> str:
    """A small untrained TCN1OUT artifact (no stance head) in data_dir/models."""
    import torch

    from estimator.runtime import channels
    from estimator.runtime.artifact import ModelArtifact
    from estimator.runtime.standardizer import Standardizer
    from estimator.training.tcn import TCNConfig, build_model, state_to_numpy

    torch.manual_seed(0)
    config = TCNConfig(kind="tcn1out", n_channels=8)
    ModelArtifact(
        kind=config.kind, hyperparameters=config.to_dict(), channels=channels.MODEL_CHANNELS,
        standardizer=Standardizer(mean=np.zeros(16), std=np.ones(16)), weights=state_to_numpy(build_model(config)),
        fingerprint="1" * 64, model_id=model_id,
    ).save(models_dir / f"{model_id}.npz")  # fmt: skip
    return model_id


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Api]:
    settings = make_settings(tmp_path, realtime=False)
    register_test_model(settings)
    register_tcn1out_model(settings.models_dir)
    yield from open_api(settings)


def test_defaults_are_off_and_proportional(api: Api) -> None:
    p = api.participant("PS-A1")
    assert (p["lower_gain_when_unsure"], p["unsure_strides"], p["assistance_profile"], p["swing_df_floor_nm"]) == (
        False, 3, "proportional", None,
    )  # fmt: skip


def test_settings_are_stored_updated_and_audited(api: Api) -> None:
    p = api.participant("PS-A2", lower_gain_when_unsure=True, unsure_strides=5, assistance_profile="stance_aware",
                        swing_df_floor_nm=2.0)  # fmt: skip
    assert (p["lower_gain_when_unsure"], p["unsure_strides"], p["swing_df_floor_nm"]) == (True, 5, 2.0)
    r = api.client.patch(f"/api/participants/{p['id']}", json={"swing_df_floor_nm": None, "unsure_strides": 2},
                         headers=api.auth("op1"))  # fmt: skip
    assert r.status_code == 200, r.text
    assert (r.json()["swing_df_floor_nm"], r.json()["unsure_strides"]) == (None, 2)
    r = api.client.patch(
        f"/api/participants/{p['id']}", json={"assistance_profile": "proportional"}, headers=api.auth("op1")
    )
    assert r.status_code == 200 and r.json()["assistance_profile"] == "proportional"


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"unsure_strides": 0}, "unsure_strides"),
        ({"unsure_strides": 21}, "unsure_strides"),
        ({"unsure_strides": 2.5}, "unsure_strides"),
        ({"lower_gain_when_unsure": "yes"}, "lower_gain_when_unsure"),
        ({"assistance_profile": "spline"}, "assistance_profile"),
        ({"assistance_profile": "stance_aware", "swing_df_floor_nm": 6.0}, "swing_df_floor_nm"),
        ({"assistance_profile": "stance_aware", "swing_df_floor_nm": 0.0}, "swing_df_floor_nm"),
        ({"swing_df_floor_nm": 1.0}, "swing_df_floor_nm needs assistance_profile 'stance_aware'"),
    ],
)
def test_bad_settings_are_422_naming_the_field(api: Api, fields: dict[str, Any], message: str) -> None:
    body = {"code": "PS-BAD", "body_mass_kg": 70.0, **fields}
    r = api.client.post("/api/participants", json=body, headers=api.auth("op1"))
    assert r.status_code == 422 and message in r.text, r.text


def test_patch_keeps_the_floor_tied_to_the_profile(api: Api) -> None:
    p = api.participant("PS-A3", assistance_profile="stance_aware", swing_df_floor_nm=1.0)
    url, op = f"/api/participants/{p['id']}", api.auth("op1")
    r = api.client.patch(url, json={"assistance_profile": "proportional"}, headers=op)
    assert r.status_code == 422 and "swing_df_floor_nm needs assistance_profile 'stance_aware'" in r.text
    for field in ("assistance_profile", "unsure_strides", "lower_gain_when_unsure"):
        r = api.client.patch(url, json={field: None}, headers=op)
        assert r.status_code == 422 and f"{field} cannot be null" in r.text


def _start(api: Api, participant: dict[str, Any], model_id: str) -> Any:
    body = {
        "participant_id": participant["id"],
        "source": "simulated",
        "model_id": model_id,
        "source_options": {"seed": 1},
    }
    r = api.client.post("/api/sessions", json=body, headers=api.auth("op1"))
    assert r.status_code == 201, r.text
    return api.client.post(f"/api/sessions/{r.json()['id']}/start", headers=api.auth("op1")), r.json()["id"]


@pytest.mark.slow
def test_session_start_passes_the_settings_or_refuses_what_the_model_cannot_serve(api: Api) -> None:
    stance_aware = api.participant("PS-A4", assistance_profile="stance_aware", swing_df_floor_nm=1.5)
    r, _ = _start(api, stance_aware, "one-head")
    assert r.status_code == 503 and "needs a model with a stance head" in r.text and "tcn1out" in r.text, r.text
    unsure = api.participant("PS-A5", lower_gain_when_unsure=True)
    r, _ = _start(api, unsure, "test-model")
    assert r.status_code == 503 and "needs a model with confidence statistics" in r.text, r.text
    r, sid = _start(api, stance_aware, "test-model")
    assert r.status_code == 200, r.text
    events = api.client.get(f"/api/sessions/{sid}/events", headers=api.auth("viewer1")).json()
    [settings] = [e for e in events if e["action"] == "assistance_settings"]
    assert json.loads(settings["new_value"]) == {
        "assistance_profile": "stance_aware", "swing_df_floor_nm": 1.5, "lower_gain_when_unsure": False, "unsure_strides": 3,
        "leg_side": "left", "height_m": 1.7,
    }  # fmt: skip
    assert api.client.post(f"/api/sessions/{sid}/stop", headers=api.auth("op1")).status_code == 200
