"""The relational schema: accounts, participants, models, sessions and their recordings, audit events."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    TypeDecorator,
    false,
    text,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

# Deterministic constraint names, so Alembic batch migrations on SQLite can refer to them.
NAMING_CONVENTION: dict[str, str] = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC datetimes on every backend (SQLite stores them naive)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {datetime: UTCDateTime, dict[str, Any]: JSON}


class User(Base):
    __tablename__ = "users"

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16))  # admin | operator | viewer
    password_hash: Mapped[str] = mapped_column(String(255))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class AuthToken(Base):
    """A sign-in: only the SHA-256 of the bearer token is stored, so a leaked DB grants no access."""

    __tablename__ = "auth_tokens"

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime]
    revoked_at: Mapped[datetime | None]

    user: Mapped[User] = relationship(lazy="joined")


class Participant(Base):
    __tablename__ = "participants"

    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(64), unique=True)
    body_mass_kg: Mapped[float] = mapped_column(Float)
    height_m: Mapped[float | None] = mapped_column(Float)
    paretic_side: Mapped[str] = mapped_column(String(8))
    gain_fraction: Mapped[float] = mapped_column(Float)
    max_torque_nm: Mapped[float] = mapped_column(Float)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)
    # Assistance settings, read at each session start (hardware.confidence_gain, hardware.assistance_profile).
    lower_gain_when_unsure: Mapped[bool] = mapped_column(default=False, server_default=false())
    unsure_strides: Mapped[int] = mapped_column(Integer, default=3, server_default=text("3"))
    assistance_profile: Mapped[str] = mapped_column(String(16), default="proportional", server_default="proportional")
    swing_df_floor_nm: Mapped[float | None] = mapped_column(Float)
    comfortable_speed_mps: Mapped[float | None] = mapped_column(Float)  # overground, m/s; None: not measured


class ModelRecord(Base):
    """A model artifact known to the server: the shipped default or one registered in data_dir/models."""

    __tablename__ = "models"

    id: Mapped[int] = mapped_column(primary_key=True)
    model_id: Mapped[str] = mapped_column(String(128), unique=True)
    kind: Mapped[str] = mapped_column(String(16))
    path: Mapped[str] = mapped_column(Text)
    fingerprint: Mapped[str] = mapped_column(String(128))
    created_utc: Mapped[str] = mapped_column(String(40))
    metrics: Mapped[dict[str, Any]] = mapped_column(default=dict)
    is_default: Mapped[bool] = mapped_column(default=False)
    registered_at: Mapped[datetime] = mapped_column(default=utcnow)


class Session(Base):
    """One assistance session of a participant; limits are snapshotted at creation."""

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="RESTRICT"), index=True)
    model_id: Mapped[str] = mapped_column(String(128))
    model_path: Mapped[str] = mapped_column(Text)
    source: Mapped[str] = mapped_column(String(16))
    source_options: Mapped[dict[str, Any]] = mapped_column(default=dict)
    status: Mapped[str] = mapped_column(String(16), default="created", index=True)
    state: Mapped[str] = mapped_column(String(16), default="disarmed")
    gain_fraction: Mapped[float] = mapped_column(Float)
    max_torque_nm: Mapped[float] = mapped_column(Float)
    body_mass_kg: Mapped[float] = mapped_column(Float)
    created_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    controller_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    stopped_at: Mapped[datetime | None]

    participant: Mapped[Participant] = relationship(lazy="joined")
    controller: Mapped[User | None] = relationship(foreign_keys=[controller_id], lazy="joined")


class Bout(Base):
    """One continuous run of the loop process within a session, with how it ended."""

    __tablename__ = "bouts"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    started_at: Mapped[datetime] = mapped_column(default=utcnow)
    ended_at: Mapped[datetime | None]
    end_reason: Mapped[str | None] = mapped_column(String(64))
    samples: Mapped[int] = mapped_column(Integer, default=0)


class SignalChunk(Base):
    """About one second of recorded samples: a zlib-compressed float32 (n, columns) block."""

    __tablename__ = "signal_chunks"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    bout_id: Mapped[int] = mapped_column(ForeignKey("bouts.id", ondelete="CASCADE"), index=True)
    first_seq: Mapped[int] = mapped_column(Integer)
    t_start_s: Mapped[float] = mapped_column(Float)
    t_end_s: Mapped[float] = mapped_column(Float)
    n_samples: Mapped[int] = mapped_column(Integer)
    columns: Mapped[str] = mapped_column(Text)  # comma-separated column names of `data`
    data: Mapped[bytes] = mapped_column(LargeBinary)
    committed_at: Mapped[datetime] = mapped_column(default=utcnow)


class Stride(Base):
    """One live-segmented stride with its DF/PF peaks (the peak-error report, docs/data-format.md) for the estimate and, if known, ground truth."""

    __tablename__ = "strides"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    start_s: Mapped[float] = mapped_column(Float)
    duration_s: Mapped[float] = mapped_column(Float)
    est_df_peak: Mapped[float] = mapped_column(Float)
    est_df_timing: Mapped[float] = mapped_column(Float)
    est_pf_peak: Mapped[float] = mapped_column(Float)
    est_pf_timing: Mapped[float] = mapped_column(Float)
    gt_df_peak: Mapped[float | None] = mapped_column(Float)
    gt_df_timing: Mapped[float | None] = mapped_column(Float)
    gt_pf_peak: Mapped[float | None] = mapped_column(Float)
    gt_pf_timing: Mapped[float | None] = mapped_column(Float)


class Event(Base):
    """Audit trail and faults: who did what when, with old and new values."""

    __tablename__ = "events"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    kind: Mapped[str] = mapped_column(String(16))  # audit | fault | lifecycle
    action: Mapped[str] = mapped_column(String(64))
    username: Mapped[str | None] = mapped_column(String(64))
    old_value: Mapped[str | None] = mapped_column(Text)
    new_value: Mapped[str | None] = mapped_column(Text)
    message: Mapped[str] = mapped_column(Text, default="")
    # An e-stop's: the dashboard's id for one tap (its resends carry the same) and the tap's time.
    request_id: Mapped[str | None] = mapped_column(String(64))
    tapped_at: Mapped[datetime | None] = mapped_column()

    __table_args__ = (Index("ix_events_session_request", "session_id", "request_id", unique=True),)


class GroundTruth(Base):
    """A lab ground-truth file uploaded for a past session, aligned onto the recorded time base."""

    __tablename__ = "ground_truths"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    filename: Mapped[str] = mapped_column(String(255))
    lag_s: Mapped[float] = mapped_column(Float)
    correlation: Mapped[float] = mapped_column(Float)
    uploaded_by: Mapped[str | None] = mapped_column(String(64))
    uploaded_at: Mapped[datetime] = mapped_column(default=utcnow)
    # zlib float32 blocks of ground-truth moment and stance, one value per recorded sample.
    moment_nm_per_kg: Mapped[bytes] = mapped_column(LargeBinary)
    stance: Mapped[bytes] = mapped_column(LargeBinary)
    # The lab file's gt_valid flags (1 valid, 0 not) the same way; NULL when its file had no such column.
    gt_valid: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)


# ----- session documentation: notes, ratings, adverse events, sign-off ----------------------------


class SessionNote(Base):
    """A clinician's note on a session; after sign-off only addenda (kind ``addendum``) can be added."""

    __tablename__ = "session_notes"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    session_time_s: Mapped[float | None] = mapped_column(Float)  # the recording's time the note refers to, if any
    author: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(16), default="note")  # note | addendum
    text: Mapped[str] = mapped_column(Text)


class SessionRating(Base):
    """Patient-reported comfort (0-10) and exertion (Borg RPE, 6-20) at a point of the session."""

    __tablename__ = "session_ratings"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    session_time_s: Mapped[float | None] = mapped_column(Float)
    author: Mapped[str] = mapped_column(String(64))
    point: Mapped[str] = mapped_column(String(16))  # before | during | after
    comfort_0_to_10: Mapped[int | None] = mapped_column(Integer)
    borg_rpe_6_to_20: Mapped[int | None] = mapped_column(Integer)


class AdverseEvent(Base):
    """An adverse event during a session: what (fall, near-fall, pain, skin, device), how severe, and what happened."""

    __tablename__ = "adverse_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    session_time_s: Mapped[float | None] = mapped_column(Float)
    author: Mapped[str] = mapped_column(String(64))
    category: Mapped[str] = mapped_column(String(16))
    severity: Mapped[str] = mapped_column(String(16))  # mild | moderate | severe
    description: Mapped[str] = mapped_column(Text)


class SessionSignOff(Base):
    """The clinician's sign-off of a session's documentation (one per session; read-only afterwards)."""

    __tablename__ = "session_sign_offs"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), unique=True)
    signed_by: Mapped[str] = mapped_column(String(64))
    signed_at: Mapped[datetime] = mapped_column(default=utcnow)
    statement: Mapped[str] = mapped_column(Text, default="")
