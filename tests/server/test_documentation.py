"""Session documentation through the real app: notes, ratings, adverse events, sign-off (read-only
afterwards except addenda), every change audited and told as a sentence; session list filters."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import update

from server.db.models import Session
from tests.helpers.server import Api


def _session(api: Api, code: str = "PS-DOC") -> int:
    p = api.participant(code)
    r = api.client.post("/api/sessions", json={"participant_id": p["id"]}, headers=api.auth("op1"))
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _set_status(api: Api, sid: int, status: str) -> None:
    with api.db.session() as db:
        db.execute(update(Session).where(Session.id == sid).values(status=status))


def test_notes_ratings_and_adverse_events_are_stored_and_audited(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    sid = _session(api)
    r = c.post(
        f"/api/sessions/{sid}/notes",
        json={"text": "  Walked well, strap re-tightened.\nNo pain. ", "session_time_s": 65.5},
        headers=op,
    )
    assert r.status_code == 201, r.text
    assert r.json()["text"] == "Walked well, strap re-tightened.\nNo pain." and r.json()["author"] == "op1"
    assert r.json()["kind"] == "note" and r.json()["session_time_s"] == 65.5
    r = c.post(
        f"/api/sessions/{sid}/ratings",
        json={"point": "before", "comfort_0_to_10": 8, "borg_rpe_6_to_20": 9},
        headers=op,
    )
    assert r.status_code == 201, r.text
    c.post(f"/api/sessions/{sid}/ratings", json={"point": "after", "borg_rpe_6_to_20": 13}, headers=op)
    r = c.post(
        f"/api/sessions/{sid}/adverse-events",
        json={"category": "skin", "severity": "mild", "description": "redness under the shank cuff"},
        headers=op,
    )
    assert r.status_code == 201, r.text

    viewer = api.auth("viewer1")
    assert [n["text"] for n in c.get(f"/api/sessions/{sid}/notes", headers=viewer).json()] == [
        "Walked well, strap re-tightened.\nNo pain."
    ]
    ratings = c.get(f"/api/sessions/{sid}/ratings", headers=viewer).json()
    assert [(x["point"], x["comfort_0_to_10"], x["borg_rpe_6_to_20"]) for x in ratings] == [
        ("before", 8, 9),
        ("after", None, 13),
    ]
    events = c.get(f"/api/sessions/{sid}/adverse-events", headers=viewer).json()
    assert [(e["category"], e["severity"]) for e in events] == [("skin", "mild")]
    doc = c.get(f"/api/sessions/{sid}/documentation", headers=viewer).json()
    assert len(doc["notes"]) == 1 and len(doc["ratings"]) == 2 and doc["sign_off"] is None

    audit = c.get(f"/api/sessions/{sid}/events", headers=viewer).json()
    actions = [e["action"] for e in audit]
    assert actions[-4:] == ["note_add", "rating_add", "rating_add", "adverse_event_add"]
    texts = [e["text"] for e in audit]
    assert texts[-1].startswith("op1 reported a mild adverse event (skin) at ") and texts[-1].endswith(" UTC.")
    assert (
        texts[0].startswith("op1 created the session (participant PS-DOC, model ")
        and "source simulated) at " in texts[0]
    )
    # Viewers read, never write.
    assert c.post(f"/api/sessions/{sid}/notes", json={"text": "x"}, headers=viewer).status_code == 403


def test_gain_change_reads_as_a_sentence(api: Api) -> None:
    sid = _session(api)
    r = api.client.put(f"/api/sessions/{sid}/gain", json={"gain_fraction": 0.15}, headers=api.auth("op1"))
    assert r.status_code == 200, r.text
    event = api.client.get(f"/api/sessions/{sid}/events", headers=api.auth("op1")).json()[-1]
    at = datetime.fromisoformat(event["at"])
    assert event["text"] == f"op1 changed the gain from 20 % to 15 % of body mass at {at:%H:%M:%S} UTC."


def test_sign_off_makes_the_documentation_read_only_except_addenda(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    sid = _session(api)
    r = c.post(f"/api/sessions/{sid}/notes", json={"text": "too early", "kind": "addendum"}, headers=op)
    assert r.status_code == 409 and "not signed off yet" in r.json()["detail"]
    _set_status(api, sid, "running")
    r = c.post(f"/api/sessions/{sid}/sign-off", json={}, headers=op)
    assert r.status_code == 409 and "still running" in r.json()["detail"]
    _set_status(api, sid, "stopped")
    r = c.post(
        f"/api/sessions/{sid}/sign-off", json={"statement": "Reviewed with the participant."}, headers=api.auth("op2")
    )
    assert r.status_code == 201, r.text
    assert r.json()["signed_by"] == "op2" and r.json()["statement"] == "Reviewed with the participant."

    for path, body in (
        ("notes", {"text": "late note"}),
        ("ratings", {"point": "after", "comfort_0_to_10": 5}),
        ("adverse-events", {"category": "pain", "severity": "moderate", "description": "heel"}),
        ("sign-off", {}),
    ):
        r = c.post(f"/api/sessions/{sid}/{path}", json=body, headers=op)
        assert r.status_code == 409, (path, r.text)
        assert "signed off by op2" in r.json()["detail"] and "addendum" in r.json()["detail"]
    r = c.post(
        f"/api/sessions/{sid}/notes", json={"text": "Phoned: no pain the next day.", "kind": "addendum"}, headers=op
    )
    assert r.status_code == 201 and r.json()["kind"] == "addendum"
    doc = c.get(f"/api/sessions/{sid}/documentation", headers=op).json()
    assert doc["sign_off"]["signed_by"] == "op2" and [n["kind"] for n in doc["notes"]] == ["addendum"]
    texts = [e["text"] for e in c.get(f"/api/sessions/{sid}/events", headers=op).json()]
    assert any(t.startswith("op2 signed the session off at ") for t in texts)
    assert texts[-1].startswith("op1 added an addendum at ")


@pytest.mark.parametrize(
    ("path", "body", "message"),
    [
        ("ratings", {"point": "during", "comfort_0_to_10": 11}, "less than or equal to 10"),
        ("ratings", {"point": "during", "borg_rpe_6_to_20": 5}, "greater than or equal to 6"),
        ("ratings", {"point": "during"}, "give comfort_0_to_10 (0-10), borg_rpe_6_to_20 (6-20) or both"),
        ("ratings", {"point": "halfway", "comfort_0_to_10": 3}, "'before', 'during' or 'after'"),
        ("ratings", {"point": "during", "comfort_0_to_10": 2.5}, "valid integer"),
        ("adverse-events", {"category": "burn", "severity": "mild", "description": "x"}, "'fall', 'near_fall'"),
        (
            "adverse-events",
            {"category": "fall", "severity": "fatal", "description": "x"},
            "'mild', 'moderate' or 'severe'",
        ),
        ("adverse-events", {"category": "fall", "severity": "mild", "description": "   "}, "at least 1 character"),
        ("notes", {"text": "a\x00b"}, "should match pattern"),
        ("notes", {"text": "x" * 4001}, "at most 4000 characters"),
        ("notes", {"text": "x", "session_time_s": -1}, "greater than or equal to 0"),
        ("notes", {"text": "x", "author": "someone else"}, "Extra inputs are not permitted"),
        ("notes", {"text": "x", "kind": "diary"}, "'note' or 'addendum'"),
    ],
)
def test_bad_documentation_is_422_with_a_clear_message(
    api: Api, path: str, body: dict[str, object], message: str
) -> None:
    sid = _session(api)
    r = api.client.post(f"/api/sessions/{sid}/{path}", json=body, headers=api.auth("op1"))
    assert r.status_code == 422, r.text
    assert message in " ".join(d["msg"] for d in r.json()["detail"])


def test_documentation_ids_are_bounded_and_sessions_must_exist(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    assert c.get(f"/api/sessions/{2**63}/notes", headers=op).status_code == 422
    assert (
        c.post(f"/api/sessions/{2**31}/ratings", json={"point": "before", "comfort_0_to_10": 1}, headers=op).status_code
        == 422
    )
    r = c.post("/api/sessions/999/notes", json={"text": "x"}, headers=op)
    assert r.status_code == 404 and "session 999 not found" in r.json()["detail"]


def test_session_list_filters_by_participant_and_date(api: Api) -> None:
    c, op = api.client, api.auth("op1")
    first, second = _session(api, "PS-A"), _session(api, "PS-B")
    old = datetime(2026, 3, 1, 9, 30, tzinfo=UTC)
    with api.db.session() as db:
        db.execute(update(Session).where(Session.id == first).values(created_at=old))

    def ids(**q: str | int) -> list[int]:
        return [s["id"] for s in c.get("/api/sessions", params=q, headers=op).json()]

    assert ids(created_from="2026-03-01", created_to="2026-03-02") == [first]
    assert ids(created_to="2026-03-01T09:30:00Z") == []  # the end is exclusive
    assert ids(created_from=(old + timedelta(days=1)).isoformat()) == [second]
    assert ids(created_from="2026-01-01", participant_id=2) == [second]
    r = c.get("/api/sessions", params={"created_from": "2026-03-02", "created_to": "2026-03-01"}, headers=op)
    assert r.status_code == 422 and "must be before created_to" in r.json()["detail"]
    r = c.get("/api/sessions", params={"created_from": "March"}, headers=op)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "created_from"]
