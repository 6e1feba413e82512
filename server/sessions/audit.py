"""The audit trail's writer: one ``events`` row per who did what, with the old and new values."""

from __future__ import annotations

import json

from sqlalchemy.orm import Session as OrmSession

from server.db.models import Event


def audit_text(value: object) -> str | None:
    """A value as stored: strings as they are (a ``StrEnum`` as its word), anything else as JSON,
    None as NULL."""
    return None if value is None else str(value) if isinstance(value, str) else json.dumps(value)


def audit(
    db: OrmSession,
    session_id: int | None,
    action: str,
    username: str | None,
    old: object = None,
    new: object = None,
    message: str = "",
    kind: str = "audit",
) -> Event:
    """Add an audit event (who, when, what, old, new)."""
    event = Event(
        session_id=session_id,
        kind=kind,
        action=action,
        username=username,
        old_value=audit_text(old),
        new_value=audit_text(new),
        message=message,
    )
    db.add(event)
    return event
