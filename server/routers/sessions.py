"""Sessions: creation, the control lease and the actuation commands (start, stop, e-stop, re-arm,
pause and resume, gain)."""

from __future__ import annotations

import asyncio
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, cast

from fastapi import APIRouter, HTTPException, Query, Request, status
from sqlalchemy import CursorResult, or_, select, update
from sqlalchemy.orm import Session as OrmSession

from server.auth import Role
from server.db.models import Participant, Session, User
from server.deps import (
    ROW_ID_MAX,
    CurrentUser,
    DbSession,
    EStopUser,
    Operator,
    RowId,
    SettingsDep,
    SupervisorDep,
)
from server.model_registry import resolve_model
from server.recording import audit
from server.schemas import (
    ENDED_STATUSES,
    ESTOP_BODY_MAX_BYTES,
    ESTOP_DEFAULT_REASON,
    AckOut,
    GainRequest,
    SessionCreate,
    SessionOut,
    SessionStatus,
    estop_reason,
)
from server.settings import Settings
from server.supervisor import EndEvent, SessionError, Supervisor

router = APIRouter(prefix="/api/sessions", tags=["sessions"])

ESTOP_BODY_WAIT_S = 1.0  # how long the e-stop waits for its (optional) body, after stopping


def replay_path(settings: Settings, path: object) -> Path:
    """A replay trial must be a file under ``DATA_DIR/replays`` (relative paths are taken from there)."""
    if not isinstance(path, str) or not path:
        raise HTTPException(422, "a replay session needs source_options.path: a trial file in DATA_DIR/replays")
    root = (settings.data_dir / "replays").resolve()
    resolved = (root / path).resolve()
    if not resolved.is_relative_to(root) or not resolved.is_file():
        raise HTTPException(422, f"replay file {path!r} not found in {root}")
    return resolved


def session_out(session: Session, supervisor: Supervisor) -> SessionOut:
    live = supervisor.live.get(session.id)
    return SessionOut(
        id=session.id,
        participant_id=session.participant_id,
        model_id=session.model_id,
        source=session.source,
        status=session.status,
        state=live.state if live is not None else session.state,
        gain_fraction=session.gain_fraction,
        created_at=session.created_at,
        started_at=session.started_at,
        stopped_at=session.stopped_at,
        controller=session.controller.username if session.controller is not None else None,
    )


def get_session(db: DbSession, session_id: int) -> Session:
    session = db.get(Session, session_id)
    if session is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"session {session_id} not found")
    return session


def take_control(db: OrmSession, session: Session, user: User, supervisor: Supervisor | None = None) -> None:
    """Acquire the control lease if it is free or already ours; 409 if another operator holds it.

    Without ``supervisor`` (on the lifecycle thread) the caller tells it afterwards, on the event loop."""
    # The status condition makes "not ended" and "take the lease" one atomic step: a lease request
    # that races a stop either lands before the stop is recorded or is refused.
    acquire = (
        update(Session)
        .where(
            Session.id == session.id,
            Session.status.notin_(ENDED_STATUSES),
            or_(Session.controller_id.is_(None), Session.controller_id == user.id),
        )
        .values(controller_id=user.id)
        .execution_options(synchronize_session=False)
    )
    # An UPDATE without RETURNING yields a CursorResult (with its rowcount), which the signature of
    # Session.execute does not say (sqlalchemy/sqlalchemy#9185).
    result = cast("CursorResult[Any]", db.execute(acquire))
    if result.rowcount != 1:
        db.refresh(session)
        if session.status in ENDED_STATUSES:
            raise HTTPException(
                status.HTTP_409_CONFLICT, f"session {session.id} is {session.status}: nothing to control"
            )
        holder = session.controller.username if session.controller else "another operator"
        raise HTTPException(status.HTTP_409_CONFLICT, f"control of session {session.id} is held by {holder}")
    if session.controller_id != user.id:
        audit(db, session.id, "control_acquire", user.username, None, user.username)
    db.commit()
    db.refresh(session)
    if supervisor is not None:
        supervisor.controller_changed(session.id, user.username)


def _ack_out(command: str, ack: Any, user: User, session: SessionOut, supervisor: Supervisor) -> AckOut:
    """The command's response, also broadcast to the session's viewers (on the event loop)."""
    supervisor.hub(session.id).publish_control(
        {"type": "ack", "command": command, "ok": ack.ok, "message": ack.message, "by": user.username}
    )
    return AckOut(command=command, ok=ack.ok, message=ack.message, state=ack.state, by=user.username, session=session)


class _LocalAck:
    """The acknowledgement of a change that needed no loop (the session is not running)."""

    def __init__(self, message: str, state: str) -> None:
        self.ok, self.message, self.state = True, message, state


@router.post("", response_model=SessionOut, status_code=status.HTTP_201_CREATED)
def create_session(
    body: SessionCreate, db: DbSession, user: Operator, settings: SettingsDep, supervisor: SupervisorDep
) -> SessionOut:
    participant = db.get(Participant, body.participant_id)
    if participant is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"participant {body.participant_id} not found")
    if body.source == "hardware" and settings.can_interface == "virtual":
        raise HTTPException(status.HTTP_409_CONFLICT, "no hardware CAN interface configured (EXOSTRIDE_CAN_INTERFACE)")
    options = dict(body.source_options)
    if body.source == "replay":
        options["path"] = str(replay_path(settings, options.get("path")))
    model = resolve_model(db, settings.models_dir, body.model_id, participant.id)
    if model is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"model {body.model_id or '(default)'} not found; see GET /api/models"
        )
    session = Session(
        participant_id=participant.id,
        model_id=model.model_id,
        model_path=model.path,
        source=body.source,
        source_options=options,
        gain_fraction=min(participant.gain_fraction, settings.limits.gain_fraction_max),
        max_torque_nm=min(participant.max_torque_nm, settings.limits.device_max_torque_nm),
        body_mass_kg=participant.body_mass_kg,
        created_by_id=user.id,
    )
    db.add(session)
    db.flush()
    audit(
        db,
        session.id,
        "create",
        user.username,
        None,
        {
            "participant": participant.code,
            "model_id": model.model_id,
            "source": body.source,
            "gain_fraction": session.gain_fraction,
            "max_torque_nm": session.max_torque_nm,
        },
    )
    db.refresh(session)
    return session_out(session, supervisor)


@router.get("", response_model=list[SessionOut])
def list_sessions(
    db: DbSession,
    user: CurrentUser,
    supervisor: SupervisorDep,
    participant_id: int | None = Query(None, ge=1, le=ROW_ID_MAX),
    status_: SessionStatus | None = Query(None, alias="status"),
    limit: int = Query(200, ge=1, le=1000),
    created_from: datetime | None = Query(
        None, description="only sessions created at or after this ISO 8601 date-time (UTC if no zone)"
    ),
    created_to: datetime | None = Query(
        None, description="only sessions created before this ISO 8601 date-time (UTC if no zone)"
    ),
) -> list[SessionOut]:
    query = select(Session).order_by(Session.id.desc()).limit(limit)
    if participant_id is not None:
        query = query.where(Session.participant_id == participant_id)
    start, end = (None if t is None else t if t.tzinfo else t.replace(tzinfo=UTC) for t in (created_from, created_to))
    if start is not None and end is not None and start >= end:
        raise HTTPException(422, f"created_from ({start.isoformat()}) must be before created_to ({end.isoformat()})")
    if start is not None:
        query = query.where(Session.created_at >= start)
    if end is not None:
        query = query.where(Session.created_at < end)
    if status_ is not None:
        query = query.where(Session.status == status_)
    return [session_out(s, supervisor) for s in db.scalars(query)]


@router.get("/{session_id}", response_model=SessionOut)
def read_session(db: DbSession, user: CurrentUser, supervisor: SupervisorDep, session_id: RowId) -> SessionOut:
    return session_out(get_session(db, session_id), supervisor)


@router.post("/{session_id}/control", response_model=SessionOut)
def acquire_control(db: DbSession, user: Operator, supervisor: SupervisorDep, session_id: RowId) -> SessionOut:
    """Take the control lease; 409 once the session has ended (nothing is left to control)."""
    session = get_session(db, session_id)
    live = supervisor.live.get(session_id)
    if live is not None and live.stopping:
        raise HTTPException(status.HTTP_409_CONFLICT, f"session {session_id} is stopping: nothing to control")
    take_control(db, session, user, supervisor)
    return session_out(session, supervisor)


@router.delete("/{session_id}/control", response_model=SessionOut)
def release_control(db: DbSession, user: Operator, supervisor: SupervisorDep, session_id: RowId) -> SessionOut:
    """Release the lease. An armed session stays watched: with no controller sending dashboard
    heartbeats, the watchdog e-stops it after the timeout (docs/safety.md)."""
    session = get_session(db, session_id)
    if session.controller_id is None:
        return session_out(session, supervisor)
    holder = session.controller.username if session.controller is not None else None
    if session.controller_id != user.id and Role(user.role) is not Role.admin:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            f"control is held by {holder or 'another operator'}; only they or an admin may release it",
        )
    audit(db, session.id, "control_release", user.username, holder, None)
    session.controller_id = None
    db.commit()
    db.refresh(session)
    supervisor.controller_changed(session.id, None)
    return session_out(session, supervisor)


async def _take_control(supervisor: Supervisor, session_id: int, user: User) -> Session:
    """The session with its control lease taken by ``user`` (lifecycle thread), told to the hub."""

    def work(db: OrmSession) -> Session:
        session = get_session(db, session_id)
        take_control(db, session, user)
        return session

    session = await supervisor.run_db(work)
    supervisor.controller_changed(session_id, user.username)
    return session


async def _session_out(supervisor: Supervisor, session_id: int, *events: tuple[Any, ...]) -> SessionOut:
    """Write audit ``events`` (``audit`` arguments after the session id) and read the session back,
    in one unit of work on the lifecycle thread."""

    def work(db: OrmSession) -> SessionOut:
        for event in events:
            audit(db, session_id, *event)
        db.flush()
        return session_out(get_session(db, session_id), supervisor)

    return await supervisor.run_db(work)


def _not_running(session_id: int, status_: str) -> HTTPException:
    return HTTPException(status.HTTP_409_CONFLICT, f"session {session_id} is {status_}, not running")


@router.post("/{session_id}/start", response_model=AckOut)
async def start(user: Operator, supervisor: SupervisorDep, session_id: RowId) -> AckOut:
    session = await _take_control(supervisor, session_id, user)
    async with supervisor.lock(session_id):
        try:
            ack = await supervisor.start(session, user)
        except SessionError as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    return _ack_out("Start", ack, user, await _session_out(supervisor, session_id), supervisor)


@router.post("/{session_id}/stop", response_model=AckOut)
async def stop(user: Operator, supervisor: SupervisorDep, session_id: RowId) -> AckOut:
    """Stop a live session, whatever its loop's state (armed, faulted, or a loop that died).

    Idempotent and honest: a session that has already ended answers 200 with its real status
    (``already completed``, ...) and is left as it is; one being ended by something else (a replay
    running out) is waited for, and the answer says how it really ended."""

    def lease(db: OrmSession) -> Session:
        session = get_session(db, session_id)
        if session.status not in ENDED_STATUSES:
            take_control(db, session, user)
        return session

    session = await supervisor.run_db(lease)
    if session_id not in supervisor.live:
        if session.status in ENDED_STATUSES:
            ack = _LocalAck(f"already {session.status}; nothing runs", session.state)
            return _ack_out("Stop", ack, user, await _session_out(supervisor, session_id), supervisor)
        raise _not_running(session_id, session.status)
    supervisor.controller_changed(session_id, user.username)
    # No route lock: concurrent stops (and other ends) share the supervisor's one stop.
    event = EndEvent("audit", "stop", "stopped by the operator", user.username)
    ended = await supervisor.stop(session_id, "operator", "stopped", event)
    out = await _session_out(supervisor, session_id)
    if ended is None:
        message = f"already {out.status}; nothing runs"
    else:
        message = "stopped" if ended == "stopped" else f"the session had already ended: {ended}"
    return _ack_out("Stop", _LocalAck(message, out.state), user, out, supervisor)


async def _read_body(request: Request, max_bytes: int, timeout_s: float) -> tuple[bytes, bool]:
    """Up to ``max_bytes`` of the request body, waiting at most ``timeout_s``; never raises.

    Returns the bytes and whether more were sent (or the body was not complete in time)."""
    chunks: list[bytes] = []
    size = 0
    deadline = time.monotonic() + timeout_s
    stream = request.stream().__aiter__()
    try:
        while size <= max_bytes:
            chunk = await asyncio.wait_for(stream.__anext__(), max(deadline - time.monotonic(), 0.0))
            chunks.append(chunk)
            size += len(chunk)
    except StopAsyncIteration:
        pass
    except Exception:  # slow or vanished client, a body over the edge's cap: keep what came
        return b"".join(chunks)[:max_bytes], True
    data = b"".join(chunks)
    return data[:max_bytes], size > max_bytes


@router.post("/{session_id}/estop", response_model=AckOut)
async def estop(request: Request, user: EStopUser, supervisor: SupervisorDep, session_id: RowId) -> AckOut:
    """Software e-stop: any signed-in user; zero torque latched until an operator re-arms.

    The command goes to the loop before anything else: before the body is read (any body, any
    content type, or none, is accepted; it only gives the reason recorded, see
    :func:`server.schemas.estop_reason`), before any database access, audit or broadcast, so the
    latency from this call to the zero-torque frame is one pipe message (see docs/api.md)."""
    from hardware.channel import EStop

    live = supervisor.live.get(session_id)
    if live is None:
        session = await supervisor.run_db(lambda db: session_out(get_session(db, session_id), supervisor))
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"session {session_id} is {session.status}, not running; no torque to stop"
        )
    old_state = live.state
    ack = await supervisor.estop(session_id, EStop(reason=f"{ESTOP_DEFAULT_REASON} ({user.username})"))
    body, truncated = await _read_body(request, ESTOP_BODY_MAX_BYTES, ESTOP_BODY_WAIT_S)
    reason = estop_reason(body, request.headers.get("content-type", ""), truncated)
    out = await _session_out(supervisor, session_id, ("estop", user.username, old_state, ack.state, reason))
    return _ack_out("EStop", ack, user, out, supervisor)


@router.post("/{session_id}/rearm", response_model=AckOut)
async def rearm(user: Operator, supervisor: SupervisorDep, session_id: RowId) -> AckOut:
    """Re-arm after a fault or e-stop; a refusal is a not-ok ack, not an error."""
    from hardware.channel import Rearm

    return await _loop_command(user, supervisor, session_id, Rearm(), "rearm", refusal_is_conflict=False)


async def _loop_command(
    user: User, supervisor: Supervisor, session_id: int, cmd: Any, action: str, *, refusal_is_conflict: bool = True
) -> AckOut:
    """Take control, send ``cmd`` to the live loop, audit ``action`` with the state change; 409 when
    the session is not running, or when the loop refuses and ``refusal_is_conflict`` (otherwise the
    refusal comes back as a not-ok ack)."""
    session = await _take_control(supervisor, session_id, user)
    live = supervisor.live.get(session_id)
    if live is None or live.stopping:
        raise _not_running(session_id, session.status)
    old_state = live.state
    try:
        ack = await supervisor.command(session_id, cmd)
    except SessionError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    out = await _session_out(supervisor, session_id, (action, user.username, old_state, ack.state, ack.message))
    name = type(cmd).__name__
    if refusal_is_conflict and not ack.ok:
        supervisor.hub(session_id).publish_control(
            {"type": "ack", "command": name, "ok": False, "message": ack.message, "by": user.username}
        )
        raise HTTPException(status.HTTP_409_CONFLICT, f"{name.lower()} refused: {ack.message}")
    return _ack_out(name, ack, user, out, supervisor)


@router.post("/{session_id}/pause", response_model=AckOut)
async def pause(user: Operator, supervisor: SupervisorDep, session_id: RowId) -> AckOut:
    """Pause assistance: the applied gain ramps to zero at the usual rate, then the exo is disarmed
    (state ``paused``, no fault). The gain target is kept for resume."""
    from hardware.channel import Pause

    return await _loop_command(user, supervisor, session_id, Pause(), "pause")


@router.post("/{session_id}/resume", response_model=AckOut)
async def resume(user: Operator, supervisor: SupervisorDep, session_id: RowId) -> AckOut:
    """Resume a paused session: re-arm through the arm sequence and ramp back to the gain target."""
    from hardware.channel import Resume

    return await _loop_command(user, supervisor, session_id, Resume(), "resume")


@router.put("/{session_id}/gain", response_model=AckOut)
async def set_gain(
    body: GainRequest, user: Operator, settings: SettingsDep, supervisor: SupervisorDep, session_id: RowId
) -> AckOut:
    """Change the assistance gain; the loop ramps to it. Audited with old and new value."""
    from hardware.channel import SetGain

    limit = settings.limits.gain_fraction_max
    if body.gain_fraction > limit:
        raise HTTPException(422, f"gain_fraction {body.gain_fraction:g} exceeds the limit {limit:g}")

    def lease(db: OrmSession) -> Session:
        session = get_session(db, session_id)
        if session.status in ENDED_STATUSES:
            raise HTTPException(status.HTTP_409_CONFLICT, f"session {session_id} is {session.status}")
        take_control(db, session, user)
        return session

    session = await supervisor.run_db(lease)
    supervisor.controller_changed(session_id, user.username)
    old = session.gain_fraction
    if session_id in supervisor.live:
        try:
            ack: Any = await supervisor.command(session_id, SetGain(gain_fraction=body.gain_fraction))
        except SessionError as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
        if not ack.ok:
            await _session_out(
                supervisor, session_id, ("gain_rejected", user.username, old, body.gain_fraction, ack.message)
            )
            raise HTTPException(status.HTTP_409_CONFLICT, f"loop rejected the gain: {ack.message}")
    else:
        ack = _LocalAck(f"gain set to {body.gain_fraction:g} for when the session starts", session.state)

    def record(db: OrmSession) -> SessionOut:
        db.execute(update(Session).where(Session.id == session_id).values(gain_fraction=body.gain_fraction))
        audit(db, session_id, "gain", user.username, old, body.gain_fraction, ack.message)
        db.flush()
        return session_out(get_session(db, session_id), supervisor)

    return _ack_out("SetGain", ack, user, await supervisor.run_db(record), supervisor)
