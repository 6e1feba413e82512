"""The audit trail in sentences: every audit action and fault event as one line a clinician reads."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import UTC, datetime

from estimator.runtime.body_size import DEFAULT_ADULT_HEIGHT_M
from hardware.channel import FaultCode
from server.db.models import Event
from server.vocabulary import FAULT_EXPLANATIONS, FAULT_HEADLINES, GENERIC_FAULT_EXPLANATION, GENERIC_FAULT_HEADLINE

# An e-stop received this long after its tap (a network drop in between) says when it was tapped.
LATE_ESTOP_S = 1.0
# A loop's e-stop fault record lands with the next recorded chunk (~0.5 s); within this of the
# e-stop's own row it is that e-stop, told once.
SAME_FAULT_S = 3.0
# The recorder's technical suffix of a loop fault's message: " (loop t=12.34 s, 2026-…Z)".
_LOOP_STAMP = re.compile(r"\s*\(loop t=[^)]*\)\s*$")


def _utc(at: datetime) -> datetime:
    return at.replace(tzinfo=UTC) if at.tzinfo is None else at.astimezone(UTC)


def _clock(at: datetime) -> str:
    """Every time of the audit trail: UTC, with the zone said."""
    return f"{_utc(at):%H:%M:%S} UTC"


def late_note(event: Event) -> str:
    """ " (tapped at 12:00:01 UTC, received 4.2 s later)" for an e-stop that arrived late, else ""."""
    if event.tapped_at is None:
        return ""
    late_s = (_utc(event.at) - _utc(event.tapped_at)).total_seconds()
    if late_s <= LATE_ESTOP_S:
        return ""
    return f" (tapped at {_clock(event.tapped_at)}, received {late_s:.1f} s later)"


def loop_fault_detail(message: str) -> str:
    """A loop fault's own message without the recorder's loop-clock stamp."""
    return _LOOP_STAMP.sub("", message or "").strip()


def fault_words(code: str) -> tuple[str, str]:
    """A fault code's headline and explanation in the clinic's words (server/vocabulary.py)."""
    try:
        known = FaultCode(code)
    except ValueError:
        return GENERIC_FAULT_HEADLINE, GENERIC_FAULT_EXPLANATION
    return FAULT_HEADLINES[known], FAULT_EXPLANATIONS[known]


def _estop_code(event: Event) -> FaultCode | None:
    """The loop fault code an ``estop`` row is the cause of: the operator's or the watchdog's."""
    if event.action != "estop":
        return None
    if event.kind == "fault":
        return FaultCode.DASHBOARD_LOST if (event.message or "").startswith("dashboard_lost") else None
    return FaultCode.ESTOP


def _latched_at(event: Event) -> datetime | None:
    """When the loop latched a fault it recorded (the UTC time in its message's stamp); None for a
    row that is not a loop's fault record (the operator's or the watchdog's own rows)."""
    stamp = _LOOP_STAMP.search(event.message or "") if event.kind == "fault" else None
    if stamp is None:
        return None
    _, _, wall = stamp.group(0).rstrip(") ").partition(", ")
    try:
        return _utc(datetime.fromisoformat(wall.replace("Z", "+00:00")))
    except ValueError:
        return _utc(event.at)


def fold_faults(events: Iterable[Event]) -> list[Event]:
    """Each fault once: the loop's ``estop`` and ``dashboard_lost`` fault records restate the
    e-stop row that caused them (the operator's tap, the watchdog's stop), so a record latched
    within ``SAME_FAULT_S`` of such a row is left out; the rows stay stored (``?raw=true``)."""
    rows = list(events)
    causes = [(code, _utc(e.at)) for e in rows if (code := _estop_code(e)) is not None]
    kept: list[Event] = []
    used: set[int] = set()
    for event in rows:
        latched = _latched_at(event) if event.action in (FaultCode.ESTOP, FaultCode.DASHBOARD_LOST) else None
        if latched is not None:
            match = next(
                (
                    i
                    for i, (code, cause_at) in enumerate(causes)
                    if i not in used
                    and code == event.action
                    and abs((latched - cause_at).total_seconds()) <= SAME_FAULT_S
                ),
                None,
            )
            if match is not None:
                used.add(match)
                continue
        kept.append(event)
    return kept


def _percent(value: str | None) -> str:
    """A stored gain fraction (JSON text) as "20 %"."""
    try:
        return f"{float(json.loads(value or 'null')) * 100:.0f} %"
    except (TypeError, ValueError):
        return str(value)


def _json_field(value: str | None, key: str) -> object:
    try:
        data = json.loads(value or "null")
    except ValueError:
        return None
    return data.get(key) if isinstance(data, dict) else None


def _settings_text(value: str | None) -> str:
    """Assistance settings (JSON text) in words: "stance-aware profile with a 2 Nm swing floor,
    lower assistance when unsure after 3 strides"."""
    try:
        data = json.loads(value or "null")
    except ValueError:
        data = None
    if not isinstance(data, dict):
        return "unknown settings"
    profile = str(data.get("assistance_profile") or "proportional").replace("_", "-")
    parts = [f"{profile} profile"]
    if data.get("swing_df_floor_nm") is not None:
        parts[0] += f" with a {float(data['swing_df_floor_nm']):g} Nm swing floor"
    if data.get("lower_gain_when_unsure"):
        parts.append(f"lower assistance when unsure after {data.get('unsure_strides')} strides")
    else:
        parts.append("assistance not lowered when unsure")
    if "height_m" in data:  # recorded since 2026-12-24
        height = data["height_m"]
        parts.append(
            f"height {float(height):g} m"
            if height is not None
            else f"no height recorded ({DEFAULT_ADULT_HEIGHT_M:g} m assumed)"
        )
    return ", ".join(parts)


def _changed_fields(value: str | None) -> str:
    """The names of the fields in a JSON object, in words ("gain fraction and notes")."""
    try:
        data = json.loads(value or "null")
    except ValueError:
        data = None
    names = [str(k).replace("_", " ") for k in data] if isinstance(data, dict) else []
    if not names:
        return "nothing"
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _scale(value: str | None) -> str:
    try:
        return f"{float(json.loads(value or 'null')) * 100:.0f} %"
    except (TypeError, ValueError):
        return str(value)


@dataclass(frozen=True)
class _Words:
    """The parts of an event its sentence is made of."""

    who: str  # the user, or "The server"
    at: str  # "12:04:31 UTC"
    old: str | None  # the stored (JSON) old and new values
    new: str | None
    because: str  # ": <message>", or "" without one
    username: str | None
    message: str
    late: str = ""  # an e-stop's late_note


# One sentence per audit action written anywhere in server/ (tests/server/test_event_sentences.py
# checks that none is missing). Each gets (who, at, w.old, w.new, because, event).
_SENTENCES: dict[str, Callable[[_Words], str]] = {
    "gain": lambda w: f"{w.who} changed the gain from {_percent(w.old)} to {_percent(w.new)} of body mass at {w.at}",
    "gain_rejected": lambda w: (
        f"The loop refused {w.who}'s gain change from {_percent(w.old)} to {_percent(w.new)} of body mass at {w.at}{w.because}"
    ),
    "create": lambda w: (
        f"{w.who} created the session (participant {_json_field(w.new, 'participant')}, model "
        f"{_json_field(w.new, 'model_id')}, source {_json_field(w.new, 'source')}) at {w.at}"
    ),
    "assistance_settings": lambda w: f"Assistance settings at start: {_settings_text(w.new)}",
    "start": lambda w: f"{w.who} started the session at {w.at}",
    "start_refused": lambda w: f"The session did not start when {w.who} pressed Start at {w.at}{w.because}",
    "stop": lambda w: f"{w.who} stopped the session at {w.at}",
    "estop": lambda w: (
        f"{w.who} pressed the e-stop at {w.at}{w.late}{w.because}"
        if w.username
        else f"The server e-stopped the session at {w.at}{w.because}"
    ),
    "rearm": lambda w: f"{w.who} re-armed the assistance at {w.at}",
    "pause": lambda w: f"{w.who} paused the assistance at {w.at}",
    "resume": lambda w: f"{w.who} resumed the assistance at {w.at}",
    "control_acquire": lambda w: f"{w.who} took control of the session at {w.at}",
    "control_release": lambda w: f"{w.who} released control of the session at {w.at}",
    "completed": lambda w: f"The replayed trial ended at {w.at}",
    "interrupted": lambda w: f"The session was interrupted at {w.at}{w.because}",
    "loop_exited": lambda w: f"The control loop stopped unexpectedly at {w.at}{w.because}",
    "telemetry_gap": lambda w: f"Telemetry was lost before {w.at}{w.because}",
    "assist_scale": lambda w: (
        f"The assistance was {'lowered' if _float(w.new) < _float(w.old) else 'raised'} from {_scale(w.old)} to {_scale(w.new)} "
        f"of the gain at {w.at}{w.because}"
    ),
    "ground_truth_upload": lambda w: (
        f"{w.who} uploaded the lab ground truth {w.new} at {w.at}{' (' + w.message + ')' if w.message else ''}"
    ),
    "note_add": lambda w: f"{w.who} added a note at {w.at}",
    "addendum_add": lambda w: f"{w.who} added an addendum at {w.at}",
    "rating_add": lambda w: f"{w.who} recorded a comfort/exertion rating ({_json_field(w.new, 'point')}) at {w.at}",
    "adverse_event_add": lambda w: (
        f"{w.who} reported a {_json_field(w.new, 'severity')} adverse event "
        f"({str(_json_field(w.new, 'category')).replace('_', '-')}) at {w.at}"
    ),
    "sign_off": lambda w: f"{w.who} signed the session off at {w.at}",
    "participant_create": lambda w: f"{w.who} created participant {_json_field(w.new, 'code')} at {w.at}",
    "participant_update": lambda w: (
        f"{w.who} changed {_changed_fields(w.new)} of {w.message or 'a participant'} at {w.at}"
    ),
    "participant_delete": lambda w: f"{w.who} deleted participant {w.old} at {w.at}",
    "calibration_start": lambda w: (
        f"{w.who} started calibration job {_json_field(w.new, 'job')} for participant {_json_field(w.new, 'participant')} at {w.at}"
    ),
    "calibration_cancel": lambda w: f"{w.who} asked to cancel calibration job {_json_field(w.new, 'job')} at {w.at}",
    "calibration_done": lambda w: (
        f"Calibration job {_json_field(w.new, 'job')} made the personal model {_json_field(w.new, 'model_id')} at {w.at}"
    ),
    "calibration_failed": lambda w: f"Calibration job {_json_field(w.new, 'job')} failed at {w.at}{w.because}",
    "calibration_cancelled": lambda w: f"Calibration job {_json_field(w.new, 'job')} was cancelled at {w.at}",
    "login_lockout": lambda w: f"Sign-in was locked at {w.at} after {w.message or 'repeated failed logins'}",
}
EVENT_ACTIONS: frozenset[str] = frozenset(_SENTENCES)


def _float(value: str | None) -> float:
    try:
        return float(json.loads(value or "null"))
    except (TypeError, ValueError):
        return math.nan


def event_text(event: Event) -> str:
    """An audit or fault event as a sentence, e.g. "op1 changed the gain from 15 % to 20 % of body mass at 12:04:31 UTC"."""
    who = event.username or "The server"
    at = _clock(event.at)
    note = event.message
    because = f": {note}" if note else ""
    sentence = _SENTENCES.get(event.action)
    if event.kind == "fault" and _LOOP_STAMP.search(note or ""):
        sentence = None  # a fault record of the loop (server.recording.fault_event), "estop" among them
    if sentence is not None:
        words = _Words(who, at, event.old_value, event.new_value, because, event.username, note or "", late_note(event))
        return sentence(words).rstrip(".") + "."
    if event.kind == "fault":  # the loop's fault codes (hardware.safety), in the clinic's words
        headline, explanation = fault_words(event.action)
        detail = loop_fault_detail(note)
        return f"{headline} at {at}: {explanation.rstrip('.')}" + (f" ({detail})." if detail else ".")
    return f"{who}: {event.action.replace('_', ' ')} at {at}{because}."
