"""The dashboard's vocabularies: a text for every member of the channel's enums, served before sign-in."""

from __future__ import annotations

from enum import StrEnum

import pytest

from hardware.channel import FaultCode, LoopState, SourceName
from server import vocabulary as words
from server.edge import PUBLIC_API_PATHS
from server.routers.vocabulary import VocabularyOut
from tests.helpers.server import Api


@pytest.mark.parametrize(
    ("enum", "texts"),
    [
        (LoopState, words.LOOP_STATE_LABELS),
        (FaultCode, words.FAULT_HEADLINES),
        (FaultCode, words.FAULT_EXPLANATIONS),
        (SourceName, words.SOURCE_TEXTS),
    ],
)
def test_every_member_has_its_text_and_no_stray_keys(enum: type[StrEnum], texts: dict[StrEnum, object]) -> None:
    assert set(texts) == set(enum)
    assert all(type(key) is enum for key in texts)  # a bare string key would be a second spelling
    assert all(texts.values())


def test_session_statuses_know_which_ones_ended() -> None:
    assert words.SESSION_ENDED == {
        "created": False,
        "running": False,
        "stopped": True,
        "completed": True,
        "interrupted": True,
    }


def test_served_before_sign_in_with_every_member(api: Api) -> None:
    assert "/api/vocabulary" in PUBLIC_API_PATHS
    r = api.client.get("/api/vocabulary")
    assert r.status_code == 200, r.text
    body = VocabularyOut.model_validate(r.json())
    for enum, terms in (
        (LoopState, body.loop_states),
        (FaultCode, body.fault_codes),
        (SourceName, body.sources),
    ):
        assert [(t.name, t.value) for t in terms] == [(m.name, m.value) for m in enum]
    armed = next(t for t in body.loop_states if t.value == LoopState.ARMED)
    assert armed.name == "ARMED" and armed.label == "ARMED · assisting"
    estop = next(t for t in body.fault_codes if t.value == FaultCode.ESTOP)
    assert estop.headline == "E-stop pressed" and "e-stop was pressed" in estop.explanation
    assert {t.value for t in body.session_statuses if t.ended} == {"stopped", "completed", "interrupted"}
    assert body.generic_fault.headline and body.rearm_advice


def test_revalidated_with_its_etag(api: Api) -> None:
    first = api.client.get("/api/vocabulary")
    etag = first.headers["etag"]
    assert first.headers["cache-control"] == "no-cache"
    again = api.client.get("/api/vocabulary", headers={"If-None-Match": etag})
    assert again.status_code == 304 and again.headers["etag"] == etag and not again.content
    other = api.client.get("/api/vocabulary", headers={"If-None-Match": '"something-else"'})
    assert other.status_code == 200 and other.json() == first.json()
