"""Pydantic bodies of a session's clinical documentation: notes, ratings, adverse events, sign-off."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from server.schemas import Strict

NOTE_MAX_CHARS = 4000
SESSION_TIME_MAX_S = 24 * 3600.0

NoteKind = Literal["note", "addendum"]
RatingPoint = Literal["before", "during", "after"]
AdverseCategory = Literal["fall", "near_fall", "pain", "skin", "device", "other"]
AdverseSeverity = Literal["mild", "moderate", "severe"]
# Free text: trimmed, not empty, no NUL (PostgreSQL text refuses it); newlines are kept.
FreeText = Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=1, max_length=NOTE_MAX_CHARS, pattern=r"^[^\x00]*$")
]
SessionTime = Annotated[
    float | None,
    Field(
        default=None,
        ge=0.0,
        le=SESSION_TIME_MAX_S,
        allow_inf_nan=False,
        description="the recording's time this entry refers to (s since the session's first sample), if any",
    ),
]


class NoteCreate(Strict):
    text: FreeText
    kind: NoteKind = Field("note", description="'addendum' once the session is signed off, else 'note'")
    session_time_s: SessionTime = None


class NoteOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    at: datetime
    session_time_s: float | None
    author: str
    kind: NoteKind
    text: str


class RatingCreate(Strict):
    """Comfort (0 = very uncomfortable … 10 = fully comfortable) and/or Borg RPE (6 = no exertion … 20 = maximal)."""

    point: RatingPoint
    comfort_0_to_10: int | None = Field(None, ge=0, le=10, description="patient-reported comfort, 0-10")
    borg_rpe_6_to_20: int | None = Field(None, ge=6, le=20, description="rating of perceived exertion (Borg), 6-20")
    session_time_s: SessionTime = None

    @model_validator(mode="after")
    def _one_rating(self) -> RatingCreate:
        if self.comfort_0_to_10 is None and self.borg_rpe_6_to_20 is None:
            raise ValueError("give comfort_0_to_10 (0-10), borg_rpe_6_to_20 (6-20) or both")
        return self


class RatingOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    at: datetime
    session_time_s: float | None
    author: str
    point: RatingPoint
    comfort_0_to_10: int | None
    borg_rpe_6_to_20: int | None


class AdverseEventCreate(Strict):
    category: AdverseCategory
    severity: AdverseSeverity
    description: FreeText
    session_time_s: SessionTime = None


class AdverseEventOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    at: datetime
    session_time_s: float | None
    author: str
    category: AdverseCategory
    severity: AdverseSeverity
    description: str


class SignOffCreate(Strict):
    statement: Annotated[str, StringConstraints(strip_whitespace=True, max_length=2000, pattern=r"^[^\x00]*$")] = ""


class SignOffOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    signed_by: str
    signed_at: datetime
    statement: str


class DocumentationOut(BaseModel):
    """Everything documented on a session, oldest first; ``sign_off`` is null until signed."""

    session_id: int
    notes: list[NoteOut]
    ratings: list[RatingOut]
    adverse_events: list[AdverseEventOut]
    sign_off: SignOffOut | None
