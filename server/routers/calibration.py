"""Per-patient calibration: start a job on a participant's sessions, follow it, cancel it (operators)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Request
from pydantic import BaseModel, ConfigDict, Field

from server.calibration import (
    CalibrationJob,
    CalibrationRequestError,
    CalibrationService,
)
from server.deps import CurrentUser, DbSession, Operator, RowId
from server.routers.participants import get_participant
from server.schemas import BodyRowId

router = APIRouter(prefix="/api/participants", tags=["calibration"])

JobId = Annotated[str, Path(pattern=r"^[0-9a-f]{16}$", description="calibration job id (16 hex digits)")]


class CalibrationCreate(BaseModel):
    """The sessions (with ground truth) to calibrate on and the one held out to test on."""

    model_config = ConfigDict(extra="forbid")

    session_ids: list[BodyRowId] = Field(min_length=2, max_length=50)
    held_out_session_id: BodyRowId | None = Field(default=None, description="default: the last session")
    base_model_id: str | None = Field(default=None, max_length=128, description="default: the shipped default model")


class CalibrationOut(BaseModel):
    job_id: str
    participant_id: int
    status: str
    progress: float
    message: str
    base_model_id: str
    session_ids: list[int]
    held_out_session_id: int
    model_id: str | None = None
    report: dict[str, Any] | None = None
    error: str | None = None
    cpus: list[int] | None = None


def service(request: Request) -> CalibrationService:
    return request.app.state.calibration


def job_out(job: CalibrationJob) -> CalibrationOut:
    return CalibrationOut(
        job_id=job.job_id,
        participant_id=job.participant_id,
        status=job.status,
        progress=round(job.progress, 4),
        message=job.message,
        base_model_id=job.base_model_id,
        session_ids=job.session_ids,
        held_out_session_id=job.held_out_session_id,
        model_id=job.model_id,
        report=job.report,
        error=job.error,
        cpus=None if job.cpus is None else list(job.cpus),
    )


def _http(exc: CalibrationRequestError) -> HTTPException:
    return HTTPException(exc.status_code, str(exc))


class CalibrationSessionOut(BaseModel):
    """A session as a calibration bout: usable when it has ground truth (``ground_truth`` says which)."""

    session_id: int
    created_at: datetime
    source: str
    status: str
    ground_truth: str | None
    unusable_because: str | None


@router.get("/{participant_id}/calibration-sessions", response_model=list[CalibrationSessionOut])
def calibration_sessions(
    request: Request, db: DbSession, user: CurrentUser, participant_id: RowId
) -> list[CalibrationSessionOut]:
    """The participant's sessions, newest first, with whether each has ground truth to calibrate on."""
    participant = get_participant(db, participant_id)
    return [CalibrationSessionOut(**row) for row in service(request).candidate_sessions(db, participant)]


@router.post("/{participant_id}/calibrations", response_model=CalibrationOut, status_code=202)
def start_calibration(
    body: CalibrationCreate, request: Request, db: DbSession, user: Operator, participant_id: RowId
) -> CalibrationOut:
    """Fine-tune a personal model in the background; 202 with the job to poll (docs/api.md)."""
    participant = get_participant(db, participant_id)
    try:
        job = service(request).start(
            db, participant, body.session_ids, body.held_out_session_id, body.base_model_id, user.username
        )
    except CalibrationRequestError as exc:
        db.rollback()
        raise _http(exc) from exc
    return job_out(job)


@router.get("/{participant_id}/calibrations/{job_id}", response_model=CalibrationOut)
def read_calibration(request: Request, user: CurrentUser, participant_id: RowId, job_id: JobId) -> CalibrationOut:
    """Status, progress 0-1, message, and the before/after report once done."""
    try:
        return job_out(service(request).get(participant_id, job_id))
    except CalibrationRequestError as exc:
        raise _http(exc) from exc


@router.post("/{participant_id}/calibrations/{job_id}/cancel", response_model=CalibrationOut)
def cancel_calibration(request: Request, user: Operator, participant_id: RowId, job_id: JobId) -> CalibrationOut:
    """Ask the job to stop at its next batch; it ends "cancelled" without a personal model."""
    try:
        return job_out(service(request).cancel(participant_id, job_id, user.username))
    except CalibrationRequestError as exc:
        raise _http(exc) from exc
