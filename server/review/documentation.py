"""A session's clinical documentation rows: notes, patient ratings, adverse events and the sign-off."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

from sqlalchemy import select
from sqlalchemy.orm import Session as OrmSession

from server.db.models import AdverseEvent, SessionNote, SessionRating, SessionSignOff

DocumentationRow = TypeVar("DocumentationRow", SessionNote, SessionRating, AdverseEvent)


@dataclass(frozen=True)
class Documentation:
    """A session's documentation rows, oldest first."""

    notes: list[SessionNote]
    ratings: list[SessionRating]
    adverse_events: list[AdverseEvent]
    sign_off: SessionSignOff | None


def documentation_rows(db: OrmSession, model: type[DocumentationRow], session_id: int) -> list[DocumentationRow]:
    """Notes, ratings or adverse events (``model``) of a session, oldest first."""
    return list(db.scalars(select(model).where(model.session_id == session_id).order_by(model.at, model.id)))


def sign_off_of(db: OrmSession, session_id: int) -> SessionSignOff | None:
    """The session's sign-off, None before a clinician signed it off."""
    return db.scalar(select(SessionSignOff).where(SessionSignOff.session_id == session_id))


def session_documentation(db: OrmSession, session_id: int) -> Documentation:
    """All documentation rows of a session, oldest first."""
    return Documentation(
        documentation_rows(db, SessionNote, session_id),
        documentation_rows(db, SessionRating, session_id),
        documentation_rows(db, AdverseEvent, session_id),
        sign_off_of(db, session_id),
    )
