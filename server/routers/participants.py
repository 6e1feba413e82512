"""Participants (pseudonymous) and their per-session trends."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from server.db.models import Participant, Session
from server.deps import CurrentUser, DbSession, Operator, RowId, SettingsDep
from server.review import participant_trends, trend_axes
from server.schemas import (
    STANCE_AWARE,
    ParticipantCreate,
    ParticipantOut,
    ParticipantUpdate,
    TrendsOut,
)
from server.sessions.audit import audit
from server.settings import Settings

router = APIRouter(prefix="/api/participants", tags=["participants"])


def check_limits(settings: Settings, gain_fraction: float | None, max_torque_nm: float | None) -> None:
    """The server's caps on top of the schema's bounds (422 with the limit in the message)."""
    limits = settings.limits
    if gain_fraction is not None and gain_fraction > limits.gain_fraction_max:
        raise HTTPException(422, f"gain_fraction {gain_fraction:g} exceeds the limit {limits.gain_fraction_max:g}")
    if max_torque_nm is not None and max_torque_nm > limits.device_max_torque_nm:
        raise HTTPException(
            422, f"max_torque_nm {max_torque_nm:g} exceeds the device limit {limits.device_max_torque_nm:g} Nm"
        )


def check_assistance(profile: str, swing_df_floor_nm: float | None) -> None:
    """A swing dorsiflexion floor only with the stance-aware profile (422 naming both)."""
    if swing_df_floor_nm is not None and profile != STANCE_AWARE:
        raise HTTPException(
            422, f"swing_df_floor_nm needs assistance_profile {STANCE_AWARE!r} (the participant's is {profile!r})"
        )


def get_participant(db: DbSession, participant_id: int) -> Participant:
    participant = db.get(Participant, participant_id)
    if participant is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"participant {participant_id} not found")
    return participant


def _code_taken(db: DbSession, code: str, exclude_id: int | None = None) -> bool:
    query = select(Participant.id).where(Participant.code == code)
    if exclude_id is not None:
        query = query.where(Participant.id != exclude_id)
    return db.scalar(query) is not None


@router.get("", response_model=list[ParticipantOut])
def list_participants(db: DbSession, user: CurrentUser) -> list[Participant]:
    return list(db.scalars(select(Participant).order_by(Participant.code)))


@router.post("", response_model=ParticipantOut, status_code=status.HTTP_201_CREATED)
def create_participant(body: ParticipantCreate, db: DbSession, user: Operator, settings: SettingsDep) -> Participant:
    check_limits(settings, body.gain_fraction, body.max_torque_nm)
    check_assistance(body.assistance_profile, body.swing_df_floor_nm)
    if _code_taken(db, body.code):
        raise HTTPException(status.HTTP_409_CONFLICT, f"participant code {body.code!r} already exists")
    participant = Participant(**body.model_dump())
    db.add(participant)
    try:
        db.flush()
    except IntegrityError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, f"participant code {body.code!r} already exists") from exc
    audit(db, None, "participant_create", user.username, None, body.model_dump(), f"participant {participant.id}")
    return participant


@router.get("/{participant_id}", response_model=ParticipantOut)
def read_participant(db: DbSession, user: CurrentUser, participant_id: RowId) -> Participant:
    return get_participant(db, participant_id)


@router.patch("/{participant_id}", response_model=ParticipantOut)
def update_participant(
    body: ParticipantUpdate, db: DbSession, user: Operator, settings: SettingsDep, participant_id: RowId
) -> Participant:
    participant = get_participant(db, participant_id)
    changes = body.model_dump(exclude_unset=True)
    for required in ("code", "body_mass_kg", "paretic_side", "gain_fraction", "max_torque_nm", "notes",
                     "lower_gain_when_unsure", "unsure_strides", "assistance_profile"):  # fmt: skip
        if required in changes and changes[required] is None:
            raise HTTPException(422, f"{required} cannot be null")
    check_limits(settings, changes.get("gain_fraction"), changes.get("max_torque_nm"))
    check_assistance(
        changes.get("assistance_profile", participant.assistance_profile),
        changes.get("swing_df_floor_nm", participant.swing_df_floor_nm),
    )
    if "code" in changes and _code_taken(db, changes["code"], participant.id):
        raise HTTPException(status.HTTP_409_CONFLICT, f"participant code {changes['code']!r} already exists")
    old = {k: getattr(participant, k) for k in changes}
    for key, value in changes.items():
        setattr(participant, key, value)
    db.flush()
    if changes:
        audit(db, None, "participant_update", user.username, old, changes, f"participant {participant.id}")
    return participant


@router.delete("/{participant_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_participant(db: DbSession, user: Operator, participant_id: RowId) -> None:
    participant = get_participant(db, participant_id)
    if db.scalar(select(Session.id).where(Session.participant_id == participant.id).limit(1)) is not None:
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"participant {participant.id} has recorded sessions; they must be kept"
        )
    audit(db, None, "participant_delete", user.username, participant.code, None, f"participant {participant.id}")
    db.delete(participant)


@router.get("/{participant_id}/trends", response_model=TrendsOut)
def trends(db: DbSession, user: CurrentUser, participant_id: RowId) -> TrendsOut:
    get_participant(db, participant_id)
    points = participant_trends(db, participant_id)
    return TrendsOut(participant_id=participant_id, sessions=points, axes=trend_axes(points))
