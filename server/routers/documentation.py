"""A session's clinical documentation: notes, patient ratings, adverse events and the sign-off.

Every entry is audited. Once a clinician signs a session off its documentation is read-only: only
notes of kind ``addendum`` can still be added (and an addendum needs a signed-off session).
"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from sqlalchemy.orm import Session as OrmSession

from server.db.models import (
    AdverseEvent,
    Session,
    SessionNote,
    SessionRating,
    SessionSignOff,
)
from server.deps import CurrentUser, DbSession, Operator, RowId
from server.review import documentation_rows, session_documentation, sign_off_of
from server.routers.sessions import get_session
from server.schemas_documentation import (
    AdverseEventCreate,
    AdverseEventOut,
    DocumentationOut,
    NoteCreate,
    NoteOut,
    RatingCreate,
    RatingOut,
    SignOffCreate,
    SignOffOut,
)
from server.sessions.audit import audit

router = APIRouter(prefix="/api/sessions", tags=["documentation"])


def _signed_off(sign_off: SessionSignOff, session_id: int) -> HTTPException:
    return HTTPException(
        status.HTTP_409_CONFLICT,
        f"session {session_id} was signed off by {sign_off.signed_by} at {sign_off.signed_at:%Y-%m-%d %H:%M} UTC; "
        "its documentation is read-only: add a note of kind 'addendum' instead",
    )


def _writable(db: OrmSession, session_id: int) -> Session:
    """The session, 404 if missing, 409 once signed off."""
    session = get_session(db, session_id)
    sign_off = sign_off_of(db, session_id)
    if sign_off is not None:
        raise _signed_off(sign_off, session_id)
    return session


@router.get("/{session_id}/documentation", response_model=DocumentationOut)
def documentation(db: DbSession, user: CurrentUser, session_id: RowId) -> DocumentationOut:
    """Notes, ratings, adverse events and the sign-off of a session in one response."""
    get_session(db, session_id)
    doc = session_documentation(db, session_id)
    return DocumentationOut(
        session_id=session_id,
        notes=[NoteOut.model_validate(n) for n in doc.notes],
        ratings=[RatingOut.model_validate(r) for r in doc.ratings],
        adverse_events=[AdverseEventOut.model_validate(a) for a in doc.adverse_events],
        sign_off=None if doc.sign_off is None else SignOffOut.model_validate(doc.sign_off),
    )


@router.get("/{session_id}/notes", response_model=list[NoteOut])
def list_notes(db: DbSession, user: CurrentUser, session_id: RowId) -> list[SessionNote]:
    get_session(db, session_id)
    return documentation_rows(db, SessionNote, session_id)


@router.post("/{session_id}/notes", response_model=NoteOut, status_code=status.HTTP_201_CREATED)
def add_note(body: NoteCreate, db: DbSession, user: Operator, session_id: RowId) -> SessionNote:
    """A note during or after the session; after sign-off only an addendum."""
    get_session(db, session_id)
    sign_off = sign_off_of(db, session_id)
    if body.kind == "note" and sign_off is not None:
        raise _signed_off(sign_off, session_id)
    if body.kind == "addendum" and sign_off is None:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            f"session {session_id} is not signed off yet: add a note of kind 'note' (addenda follow a sign-off)",
        )
    note = SessionNote(session_id=session_id, author=user.username, **body.model_dump())
    db.add(note)
    audit(db, session_id, f"{body.kind}_add", user.username, None, body.model_dump())
    db.flush()
    return note


@router.get("/{session_id}/ratings", response_model=list[RatingOut])
def list_ratings(db: DbSession, user: CurrentUser, session_id: RowId) -> list[SessionRating]:
    get_session(db, session_id)
    return documentation_rows(db, SessionRating, session_id)


@router.post("/{session_id}/ratings", response_model=RatingOut, status_code=status.HTTP_201_CREATED)
def add_rating(body: RatingCreate, db: DbSession, user: Operator, session_id: RowId) -> SessionRating:
    """The participant's comfort and/or Borg RPE before, during or after the session."""
    _writable(db, session_id)
    rating = SessionRating(session_id=session_id, author=user.username, **body.model_dump())
    db.add(rating)
    audit(db, session_id, "rating_add", user.username, None, body.model_dump())
    db.flush()
    return rating


@router.get("/{session_id}/adverse-events", response_model=list[AdverseEventOut])
def list_adverse_events(db: DbSession, user: CurrentUser, session_id: RowId) -> list[AdverseEvent]:
    get_session(db, session_id)
    return documentation_rows(db, AdverseEvent, session_id)


@router.post("/{session_id}/adverse-events", response_model=AdverseEventOut, status_code=status.HTTP_201_CREATED)
def add_adverse_event(body: AdverseEventCreate, db: DbSession, user: Operator, session_id: RowId) -> AdverseEvent:
    """A fall, near-fall, pain, skin or device event with its severity and what happened."""
    _writable(db, session_id)
    event = AdverseEvent(session_id=session_id, author=user.username, **body.model_dump())
    db.add(event)
    audit(db, session_id, "adverse_event_add", user.username, None, body.model_dump())
    db.flush()
    return event


@router.post("/{session_id}/sign-off", response_model=SignOffOut, status_code=status.HTTP_201_CREATED)
def sign_off(body: SignOffCreate, db: DbSession, user: Operator, session_id: RowId) -> SessionSignOff:
    """The clinician signs the session's documentation off (once; not while the session runs)."""
    session = _writable(db, session_id)
    if session.status == "running":
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"session {session_id} is still running; sign it off after it stops"
        )
    row = SessionSignOff(session_id=session_id, signed_by=user.username, statement=body.statement)
    db.add(row)
    audit(db, session_id, "sign_off", user.username, None, user.username, body.statement)
    db.flush()
    return row
