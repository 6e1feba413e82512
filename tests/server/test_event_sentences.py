"""Every audit action the server writes reads as a sentence in the review's audit trail: no raw
JSON, no action name with underscores, one full stop."""

from __future__ import annotations

import json
import re
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import get_args

import pytest
from sqlalchemy.orm import Session as OrmSession

from server.calibration import FINISHED
from server.db.models import Event
from server.review import EVENT_ACTIONS, event_text, fold_faults
from server.schemas_documentation import NoteKind
from server.sessions.audit import audit

SERVER = Path(__file__).resolve().parents[2] / "server"
# `audit(db, <session>, "<action>"` and `EndEvent("<kind>", "<action>"`, literal or f-string.
AUDIT_CALL = re.compile(r"\baudit\(\s*db,\s*[^,]+,\s*(f?)\"([^\"]+)\"")
END_EVENT = re.compile(r"\bEndEvent\(\s*\"[a-z]+\",\s*(f?)\"([^\"]+)\"")
# What the f-strings' placeholders can be, from where the code takes them.
PLACEHOLDERS = {"{body.kind}": list(get_args(NoteKind)), "{status}": [s for s in FINISHED if s != "done"]}


def actions_in_code() -> set[str]:
    found: set[str] = set()
    for path in SERVER.rglob("*.py"):
        text = path.read_text()
        for is_f, action in AUDIT_CALL.findall(text) + END_EVENT.findall(text):
            if not is_f:
                found.add(action)
                continue
            placeholder = re.search(r"\{[^}]+\}", action)
            assert placeholder and placeholder.group() in PLACEHOLDERS, (
                f"{path.name}: unknown f-string action {action!r}"
            )
            found.update(action.replace(placeholder.group(), value) for value in PLACEHOLDERS[placeholder.group()])
    return found


def test_the_scan_finds_the_actions() -> None:
    found = actions_in_code()
    assert {
        "start",
        "stop",
        "assistance_settings",
        "assist_scale",
        "note_add",
        "calibration_failed",
        "loop_exited",
    } <= found


def test_every_action_in_the_code_has_a_sentence() -> None:
    missing = sorted(actions_in_code() - EVENT_ACTIONS)
    assert not missing, f"audit actions without a sentence in server.review: {missing}"


SAMPLE_VALUES = {
    "assistance_settings": (
        None,
        {
            "assistance_profile": "stance_aware",
            "swing_df_floor_nm": 2.0,
            "lower_gain_when_unsure": True,
            "unsure_strides": 3,
        },
    ),
    "gain": (0.15, 0.2),
    "gain_rejected": (0.15, 0.5),
    "ground_truth_upload": (None, "lab.csv"),
    "assist_scale": (1.0, 0.5),
    "participant_update": ({"gain_fraction": 0.1}, {"gain_fraction": 0.2, "notes": "x"}),
    "participant_delete": ("P-1", None),
}


@pytest.mark.parametrize("action", sorted(EVENT_ACTIONS))
def test_each_sentence_reads_as_a_sentence(action: str) -> None:
    old, new = SAMPLE_VALUES.get(
        action,
        (
            None,
            {
                "job": "j1",
                "participant": "P-1",
                "code": "P-1",
                "point": "post",
                "severity": "mild",
                "category": "near_fall",
                "model_id": "m1",
                "source": "simulated",
            },
        ),
    )
    with OrmSession() as db:  # unbound: audit only adds the event to it
        event = audit(db, 1, action, "op1", old, new, "why")  # stored as the server stores it
    event.at = datetime(2026, 1, 2, 12, 4, 31, tzinfo=UTC)
    text = event_text(event)
    assert (
        "{" not in text and "_" not in text and "None" not in text and text.endswith(".") and not text.endswith("..")
    ), text
    assert "12:04:31 UTC" in text or action == "assistance_settings", text


def test_assistance_settings_in_words() -> None:
    event = Event(
        session_id=1,
        kind="audit",
        action="assistance_settings",
        username="olivia",
        at=datetime.now(UTC),
        new_value=json.dumps(SAMPLE_VALUES["assistance_settings"][1]),
        message="at start",
    )
    assert event_text(event) == (
        "Assistance settings at start: stance-aware profile with a 2 Nm swing floor, "
        "lower assistance when unsure after 3 strides."
    )
    event.new_value = json.dumps(
        {
            "assistance_profile": "proportional",
            "swing_df_floor_nm": None,
            "lower_gain_when_unsure": False,
            "unsure_strides": 3,
        }
    )
    assert (
        event_text(event) == "Assistance settings at start: proportional profile, assistance not lowered when unsure."
    )
    scaled = {"assistance_profile": "proportional", "lower_gain_when_unsure": False, "leg_side": "left"}
    event.new_value = json.dumps({**scaled, "height_m": 1.82})
    assert event_text(event).endswith("assistance not lowered when unsure, height 1.82 m.")
    event.new_value = json.dumps({**scaled, "height_m": None})
    assert event_text(event).endswith("no height recorded (1.7 m assumed).")


def test_each_fault_is_told_once() -> None:
    """Before: an e-stop showed as the operator's row and again as the loop's fault record."""
    at = datetime(2026, 12, 1, 10, 0, 0, tzinfo=UTC)

    def event(action: str, kind: str, seconds: float, username: str | None = None, message: str = "") -> Event:
        return Event(action=action, kind=kind, at=at + timedelta(seconds=seconds), username=username, message=message)

    def stamp(seconds: float) -> str:  # the recorder's suffix, with the loop's latch time
        return f" (loop t={seconds + 12:.2f} s, {(at + timedelta(seconds=seconds)).isoformat(timespec='milliseconds')})"

    events = [
        event("estop", "audit", 0.0, "op1", "strap"),
        # The watchdog's own row, a second later: a cause, never folded into the operator's.
        event("estop", "fault", 1.0, None, "dashboard_lost: controller op1's dashboard sent no heartbeat"),
        # The loop's records of both, written with a chunk up to seconds later, latched at once.
        event("estop", "fault", 6.0, message="e-stop: operator (op1)" + stamp(0.01)),
        event("dashboard_lost", "fault", 6.0, message="e-stop: dashboard_lost" + stamp(1.01)),
        event("sensor_stale", "fault", 90.0, message="no new sensor sample for 120 ms" + stamp(90.0)),
        event("estop", "fault", 200.0, message="e-stop: operator (op2)" + stamp(200.0)),  # no row of its own
    ]
    kept = fold_faults(events)
    assert [(e.action, e.kind, e.message[:14]) for e in kept] == [
        ("estop", "audit", "strap"),
        ("estop", "fault", "dashboard_lost"),
        ("sensor_stale", "fault", "no new sensor "),
        ("estop", "fault", "e-stop: operat"),
    ]
    assert event_text(kept[2]).startswith("Sensor signal lost at 10:01:30 UTC: ")
    assert "loop t=" not in " ".join(event_text(e) for e in kept)
