"""Session supervision: one loop process per live session, driven through RT's typed channel.

For each running session:

* a heartbeat thread (:class:`server.heartbeat.LoopHeartbeat`) stamps the server heartbeat the loop
  needs (≥ 10 Hz; past its timeout the loop faults ``server_lost`` and zeroes torque) and runs the
  controller watchdog, so neither depends on the event loop being responsive;
* an asyncio task pumps telemetry out of the loop process (``poll`` runs in a worker thread, so the
  event loop never blocks), records every sample and fans frames out to WebSocket viewers.

A session ends honestly in every case (see docs/api.md, "Session statuses"): an operator's stop
(``stopped``), a replayed trial that ran out (``completed``), a loop process that died or a server
shutdown (``interrupted``). Every end goes through :meth:`Supervisor.stop`: stop the loop, record to
the last sample, close the bout, write the end event, reap the process. Lifecycle database writes
(:mod:`server.sessions.lifecycle`) run on one worker thread, in order, never on the event loop.
The session routes reach it through :class:`server.sessions.service.SessionService`; the typed
commands (``estop``, ``rearm``, ``pause``, ``resume``, ``set_gain``) build the channel's messages here.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import time
from collections.abc import Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TypeVar

from sqlalchemy.orm import Session as OrmSession

from estimator.runtime.delivery import assist_filter_sos
from estimator.runtime.leg_side import instrumented_leg
from hardware.channel import (
    Ack,
    Command,
    EStop,
    LoopConfig,
    LoopState,
    Pause,
    Rearm,
    Resume,
    SetGain,
    SourceName,
    Start,
    Stop,
    Telemetry,
)
from hardware.loop_handle import LoopProcess
from server.db.engine import Database
from server.db.models import Session, User
from server.heartbeat import LoopHeartbeat
from server.live import LiveHub, json_floats
from server.recording import SessionRecorder
from server.review import stride_dict
from server.sessions import lifecycle
from server.sessions.audit import audit
from server.sessions.lifecycle import EndEvent, ParticipantBusy, SessionEnd, SessionError, StartRefused
from server.settings import Settings

log = logging.getLogger(__name__)
# The loop's assist filter (estimator.runtime.delivery), for every session's LoopConfig.
ASSIST_FILTER_SOS: tuple[tuple[float, ...], ...] = tuple(tuple(float(v) for v in row) for row in assist_filter_sos())

T = TypeVar("T")

POLL_TIMEOUT_S = 0.02
CLOSE_SIGNED_OUT = 4401  # a live socket whose sign-in ended (docs/api.md, Live)
COMMAND_TIMEOUT_S = 2.0
ESTOP_TIMEOUT_S = 0.2
ACK_POLL_S = 0.001  # how often the event loop looks for a command's Ack (a non-blocking pipe poll)
END_WRITE_ATTEMPTS = 3  # recording a session's end: tries before giving up (the route then answers 500)
END_WRITE_RETRY_S = 0.5


async def send_command(process: LoopProcess, cmd: Command, timeout_s: float) -> Ack:
    """Write ``cmd`` to the loop's pipe at once, from the event loop (no thread hop, no queue behind
    other commands), then await its Ack without blocking the event loop."""
    cmd_id = process.submit(cmd)
    deadline = time.monotonic() + timeout_s
    while cmd_id:
        ack = process.take_ack(cmd_id)
        if ack is not None:
            return ack
        if not process.alive or time.monotonic() > deadline:
            break
        await asyncio.sleep(ACK_POLL_S)
    return process.no_ack(cmd_id, type(cmd).__name__, timeout_s)


@dataclass
class ReportedState:
    """The loop state the server reports for a live session: the newer of the latest Ack's and the
    latest telemetry's. Acks and telemetry travel apart (docs/loop-channel.md), so a batch sent
    before an Ack can arrive after it; each batch says how many Acks the loop had sent by its last
    tick (``Telemetry.acks_sent``) and each Ack its number (``Ack.seq``), and a batch older than the
    latest Ack received is not believed. So once an e-stop answered 200 the session never reads
    ``armed`` again until a re-arm, and once a re-arm answered ``armed`` it does not read
    ``disarmed`` from a batch of before it."""

    state: LoopState = LoopState.DISARMED
    ack_seq: int = 0  # the latest Ack received: telemetry with fewer Acks sent is older

    def acknowledged(self, ack: Ack) -> None:
        """An Ack from the loop, or one the server made up (``seq`` 0: no answer, the loop's last
        known state) that later telemetry may correct."""
        if ack.seq == 0 or ack.seq >= self.ack_seq:
            self.state = ack.state
            self.ack_seq = max(self.ack_seq, ack.seq)

    def ended(self, state: LoopState) -> None:
        """The session ended in ``state``: no telemetry changes it any more."""
        self.state, self.ack_seq = state, sys.maxsize

    def telemetry(self, batch: Telemetry) -> None:
        if batch.acks_sent >= self.ack_seq:
            self.state = batch.state


@dataclass
class LiveSession:
    """A running session: its loop process, heartbeat thread, recorder and viewers."""

    session_id: int
    participant_id: int
    paretic_side: str  # the participant's ("left", "right", "none"): the 3D view draws that leg
    process: LoopProcess
    heartbeat: LoopHeartbeat
    recorder: SessionRecorder
    hub: LiveHub
    bout_id: int
    writer: ThreadPoolExecutor
    poller: ThreadPoolExecutor
    reported: ReportedState = field(default_factory=ReportedState)
    gain_target: float = 0.0
    gain_applied: float = 0.0
    # Controller watchdog (monotonic times): the controller's last dashboard heartbeat, when the
    # loop last became armed, and whether the watchdog already fired for that arming.
    controller_heartbeat_at: float | None = None
    armed_at: float | None = None
    watchdog_fired: bool = False
    task: asyncio.Task[None] | None = None
    stopping: bool = False
    stop_task: asyncio.Task[str] | None = None
    background: set[asyncio.Task[str | None]] = field(default_factory=set)

    @property
    def state(self) -> LoopState:
        """The loop state as the API reports it (see :class:`ReportedState`)."""
        return self.reported.state


def telemetry_frame(session_id: int, batch: Telemetry) -> dict[str, object]:
    """The WebSocket telemetry frame of one batch (see docs/api.md)."""
    health = batch.health
    return {
        "type": "telemetry",
        "session_id": session_id,
        "seq": int(batch.seq),
        "time_s": json_floats(batch.time_s, 3),
        "estimate_nm_per_kg": json_floats(batch.estimate_nm_per_kg),
        "filtered_nm_per_kg": json_floats(batch.filtered_nm_per_kg),
        "ground_truth_nm_per_kg": json_floats(batch.ground_truth_nm_per_kg),
        "command_nm": json_floats(batch.command_nm, 3),
        "measured_nm": json_floats(batch.measured_nm, 3),
        "p_stance": json_floats(batch.p_stance, 3),
        "stance": json_floats(batch.stance, 0),
        "confidence": json_floats(batch.confidence, 3) if batch.confidence is not None else [None] * len(batch.time_s),
        "gain": {"target": float(batch.gain_target), "applied": round(float(batch.gain_applied), 4)},
        "assist": assist_status(batch),
        "state": batch.state,
        "pausing": bool(batch.pausing),
        "health": {
            "period_jitter_us_p99": float(health.period_jitter_us_p99),
            "compute_us_p99": float(health.compute_us_p99),
            "deadline_misses": int(health.deadline_misses),
            "can_errors": int(health.can_errors),
            "overruns": int(health.overruns),
            "estop_latency_ms_p99": json_floats([health.estop_latency_ms_p99], 3)[0],
            "dropped_batches": int(batch.dropped_batches),
            # which actuator runs and its health (hardware.channel.LoopHealth, docs/actuators.md)
            "actuator": str(health.actuator),
            "actuator_temperature_c": json_floats([health.actuator_temperature_c], 1)[0],
            "actuator_fault": str(health.actuator_fault),
            "actuator_link_ok": bool(health.actuator_link_ok),
        },
        "strides": [
            {
                **stride_dict(s.start_s, s.duration_s, s.gt, s.estimate),
                "delivered": s.delivered.to_dict() if s.delivered else None,
            }
            for s in batch.strides
        ],
        "faults": [
            {"time_s": float(f.time_s), "wall_time_utc": str(f.wall_time_utc), "code": f.code, "message": f.message}
            for f in batch.faults
        ],
        "orientation_deg": {seg: json_floats(rpy, 2) for seg, rpy in (batch.orientation_deg or {}).items()},
    }


def assist_status(batch: Telemetry) -> dict[str, object]:
    """'Lower assistance when unsure' in a frame: whether it is on, the scale, and its changes."""
    return {
        "lower_gain_when_unsure": bool(batch.lower_gain_when_unsure),
        "scale": round(float(batch.assist_scale), 3),
        "lowered": float(batch.assist_scale) < 1.0,
        "changes": [
            {
                "time_s": float(c.time_s),
                "old_scale": float(c.old_scale),
                "new_scale": float(c.new_scale),
                "reason": c.reason,
            }
            for c in batch.scale_changes
        ],
    }


class Supervisor:
    """Owns the loop processes of all live sessions of this server."""

    def __init__(self, settings: Settings, database: Database) -> None:
        self.settings = settings
        self.database = database
        self.live: dict[int, LiveSession] = {}
        self.hubs: dict[int, LiveHub] = {}
        self._locks: dict[int, asyncio.Lock] = {}
        self._starting: dict[int, int] = {}  # participant id -> the session whose start is under way
        self._db_thread: ThreadPoolExecutor | None = None
        # Called with (session_id, Telemetry) for every batch, after recording and fan-out; e.g. the
        # 3D leg view's ``LEG_VIEW.show_telemetry``. Observers must return at once (no I/O).
        self.observers: list[Callable[[int, Telemetry], None]] = []
        # Loop processes that lose this server write their exit record here (hardware.loop_process).
        self.exit_record_dir = settings.data_dir / "loop-exits"

    # ----- bookkeeping -------------------------------------------------------------------------

    def hub(self, session_id: int) -> LiveHub:
        """The viewers of a session; exists before and after the session runs, so dashboards can wait."""
        if session_id not in self.hubs:
            self.hubs[session_id] = LiveHub(session_id)
        return self.hubs[session_id]

    def lock(self, session_id: int) -> asyncio.Lock:
        return self._locks.setdefault(session_id, asyncio.Lock())

    @property
    def db_thread(self) -> ThreadPoolExecutor:
        """One worker thread for lifecycle writes: off the event loop, and in the order submitted."""
        if self._db_thread is None:
            self._db_thread = ThreadPoolExecutor(1, thread_name_prefix="lifecycle-db")
        return self._db_thread

    async def run_db(self, work: Callable[[OrmSession], T]) -> T:
        """Run ``work(db)`` in one unit of work on the lifecycle thread and await its result."""

        def job() -> T:
            with self.database.session() as db:
                return work(db)

        return await asyncio.get_running_loop().run_in_executor(self.db_thread, job)

    def mark_interrupted(self) -> int:
        """At start-up (before any session runs): sessions left running by a dead server become
        ``interrupted``; data is kept."""
        with self.database.session() as db:
            return lifecycle.mark_interrupted(db)

    # ----- lifecycle ---------------------------------------------------------------------------

    async def start(self, session: Session, user: User) -> Ack:
        """Spawn the session's loop, start it (disarmed) and record created → running; one live
        session per participant (:class:`ParticipantBusy`), also when two starts race."""
        if session.id in self.live or session.status != "created":
            raise SessionError(f"session {session.id} is {session.status}; only a created session can start")
        participant_id = session.participant_id
        busy = self._starting.get(participant_id) or next(
            (s.session_id for s in self.live.values() if s.participant_id == participant_id), None
        )
        if busy is not None:
            raise ParticipantBusy(session.participant.code, busy)
        self._starting[participant_id] = session.id
        try:
            return await self._start(session, user)
        finally:
            self._starting.pop(participant_id, None)

    async def _start(self, session: Session, user: User) -> Ack:
        participant = session.participant  # its assistance settings as they are at the start
        config = LoopConfig(
            session_id=session.id,
            body_mass_kg=session.body_mass_kg,
            height_m=participant.height_m,
            gain_fraction=session.gain_fraction,
            max_torque_nm=min(session.max_torque_nm, self.settings.limits.device_max_torque_nm),
            model_path=session.model_path,
            source=SourceName(session.source),
            source_options=dict(session.source_options),
            leg_side=instrumented_leg(participant.paretic_side),  # a right leg's rows are mirrored for the model
            exit_record_dir=str(self.exit_record_dir),
            can_interface=self.settings.can_interface,
            can_channel=self.settings.can_channel,
            realtime=self.settings.realtime,
            server_heartbeat_timeout_s=self.settings.loop_heartbeat_timeout_s,
            max_lateness_s=self.settings.limits.loop_max_lateness_s,
            max_compute_s=self.settings.limits.loop_max_compute_s,
            lower_gain_when_unsure=participant.lower_gain_when_unsure,
            unsure_strides=participant.unsure_strides,
            assistance_profile=participant.assistance_profile,
            swing_df_floor_nm=participant.swing_df_floor_nm,
            # designed here once, so that no loop process imports scipy.signal to start
            assist_filter_sos=ASSIST_FILTER_SOS,
        )
        assistance = {
            "assistance_profile": config.assistance_profile,
            "swing_df_floor_nm": config.swing_df_floor_nm,
            "lower_gain_when_unsure": config.lower_gain_when_unsure,
            "unsure_strides": config.unsure_strides,
            "leg_side": config.leg_side,  # recordings are in the left-leg convention (docs/data-format.md)
            "height_m": config.height_m,  # a size-scaled model's scale (docs/safety.md); None: 1.70 m assumed
        }
        loop = asyncio.get_running_loop()
        try:
            process = await loop.run_in_executor(None, LoopProcess.spawn, config)
        except (ValueError, RuntimeError) as exc:
            raise StartRefused(f"the loop cannot start: {exc}") from exc
        heartbeat = LoopHeartbeat(process, loop, name=f"heartbeat-{session.id}")
        heartbeat.start()
        ack = await send_command(process, Start(), COMMAND_TIMEOUT_S)
        if not ack.ok:
            await loop.run_in_executor(None, process.close)
            heartbeat.stop()
            raise StartRefused(f"the loop refused to start: {ack.message}")

        def record_start(db: OrmSession) -> int:
            return lifecycle.record_start(db, session.id, user.username, ack.state, ack.message, assistance)

        try:
            bout_id = await self.run_db(record_start)
        except BaseException:  # never leave a loop running that no session owns
            await loop.run_in_executor(None, process.close)
            heartbeat.stop()
            raise
        live = LiveSession(
            session_id=session.id,
            participant_id=session.participant_id,
            paretic_side=participant.paretic_side,
            process=process,
            heartbeat=heartbeat,
            recorder=SessionRecorder(self.database, session.id, bout_id),
            hub=self.hub(session.id),
            bout_id=bout_id,
            writer=ThreadPoolExecutor(1, thread_name_prefix=f"rec-{session.id}"),
            poller=ThreadPoolExecutor(1, thread_name_prefix=f"poll-{session.id}"),
            reported=ReportedState(ack.state),
            gain_target=session.gain_fraction,
        )
        self.live[session.id] = live
        heartbeat.watch = lambda now: self._watch_controller(live, now)
        live.task = asyncio.create_task(self._pump(live), name=f"pump-{session.id}")
        return ack

    async def rearm(self, session_id: int) -> Ack:
        """Clear latched faults and arm (acknowledged once the MCU confirms the arm sequence)."""
        return await self.command(session_id, Rearm())

    async def pause(self, session_id: int) -> Ack:
        """Ramp the applied gain to zero, then disarm: state ``paused``, no fault."""
        return await self.command(session_id, Pause())

    async def resume(self, session_id: int) -> Ack:
        """From ``paused``: arm again and ramp back to the gain target."""
        return await self.command(session_id, Resume())

    async def set_gain(self, session_id: int, gain_fraction: float) -> Ack:
        """A new gain target; the loop ramps to it."""
        return await self.command(session_id, SetGain(gain_fraction=gain_fraction))

    async def command(self, session_id: int, cmd: Command) -> Ack:
        """Send a command to a live session's loop and return its acknowledgement."""
        live = self.live.get(session_id)
        if live is None or live.stopping:
            raise SessionError(f"session {session_id} is not running")
        if isinstance(cmd, Rearm | Resume):  # only these arm: the watchdog's clock starts with them
            live.armed_at, live.watchdog_fired = time.monotonic(), False
        ack = await send_command(live.process, cmd, COMMAND_TIMEOUT_S)
        live.reported.acknowledged(ack)
        return ack

    async def estop(self, session_id: int, reason: str) -> Ack:
        """Send an e-stop: it is on the loop's pipe before this first awaits (see :func:`send_command`);
        the loop serves it between ticks. A loop that does not answer within ``ESTOP_TIMEOUT_S``
        is dead or hung; the MCU's command timeout zeroes the actuator."""
        live = self.live.get(session_id)
        if live is None:
            raise SessionError(f"session {session_id} is not running")
        ack = await send_command(live.process, EStop(reason=reason), ESTOP_TIMEOUT_S)
        live.reported.acknowledged(ack)
        return ack

    async def stop(
        self,
        session_id: int,
        reason: str,
        status: str = "stopped",
        event: EndEvent | None = None,
        state: LoopState | None = None,
    ) -> str | None:
        """End a live session (idempotent): stop the loop, record to the last sample, close the bout,
        write ``event`` with the final ``status``, reap the process. A second call, or one racing
        another end (a replay that ran out as the operator pressed stop), waits for the first and
        returns the status the session really ended with; None if the session was not live."""
        live = self.live.get(session_id)
        if live is None:
            return None
        if live.stop_task is None:
            live.stopping = True
            live.stop_task = asyncio.create_task(
                self._stop(live, reason, status, event, state), name=f"stop-{session_id}"
            )
        return await asyncio.shield(live.stop_task)

    async def _stop(
        self, live: LiveSession, reason: str, status: str, event: EndEvent | None, state: LoopState | None
    ) -> str:
        loop = asyncio.get_running_loop()
        stopped = False
        # A loop that died before this stop (and before the pump noticed) still gets its cause recorded.
        died = (
            None
            if live.process.alive or (event is not None and event.action == "loop_exited")
            else live.process.exit_description()
        )
        try:
            if live.process.alive:
                stopped = (await send_command(live.process, Stop(), COMMAND_TIMEOUT_S)).ok
            if live.task is not None:
                await asyncio.gather(live.task, return_exceptions=True)
            await self._drain(live)
        except Exception:  # the loop may already be gone; closing it and recording the end is what matters
            log.exception("session %s: stopping the loop failed", live.session_id)
        try:
            await loop.run_in_executor(None, live.process.close)
        finally:
            live.heartbeat.stop()
        # The loop acknowledged Stop: torque zero, disarmed. Otherwise it died: report a fault.
        final_state = state or (LoopState.STOPPED if stopped else LoopState.FAULTED)
        end = SessionEnd(
            session_id=live.session_id,
            bout_id=live.bout_id,
            status=status,
            state=final_state,
            reason=reason,
            samples=live.recorder.samples_recorded,
            batches_missing=live.recorder.batches_missing,
            died=died,
            event=event,
        )
        try:
            await self._record_end(live, end)
        finally:
            live.reported.ended(final_state)
            live.writer.shutdown(wait=False)
            live.poller.shutdown(wait=False)
            self.live.pop(live.session_id, None)
            # The end first, then the lease: a dashboard that sees "nobody has control" already
            # knows the session ended and does not take control of it again.
            live.hub.publish_control({"type": "status", "status": status, "reason": reason})
            live.hub.set_controller(None)
        return status

    async def _record_end(self, live: LiveSession, end: SessionEnd) -> None:
        """Write the end; retried, since a session left ``running`` after its loop is gone would
        never end (the loop is closed, nothing else ends it)."""
        for attempt in range(1, END_WRITE_ATTEMPTS + 1):
            try:
                await self.run_db(lambda db: lifecycle.record_end(db, end))
                return
            except Exception:
                if attempt == END_WRITE_ATTEMPTS:
                    raise
                log.exception("session %s: recording its end failed (attempt %d); retrying", live.session_id, attempt)
                await asyncio.sleep(END_WRITE_RETRY_S)

    async def shutdown(self) -> None:
        """Server shutting down: stop every loop; their sessions become ``interrupted``."""
        for session_id in list(self.live):
            await self.stop(
                session_id,
                "server_shutdown",
                status="interrupted",
                event=EndEvent("lifecycle", "interrupted", "the server shut down while the session ran"),
            )
        if self._db_thread is not None:
            self._db_thread.shutdown(wait=True)
            self._db_thread = None

    # ----- controller watchdog -----------------------------------------------------------------

    def dashboard_heartbeat(self, session_id: int, username: str) -> None:
        live = self.live.get(session_id)
        if live is not None and live.hub.controller == username:
            live.controller_heartbeat_at = time.monotonic()

    def signed_out(self, token_digest: str) -> int:
        """A token was revoked: its live sockets, on every session, close with 4401 (safe from any
        thread); returns how many."""
        return sum(hub.sign_out(token_digest, CLOSE_SIGNED_OUT) for hub in list(self.hubs.values()))

    def controller_changed(self, session_id: int, username: str | None) -> None:
        """Only the controller's heartbeats count; releasing control does not disarm the watchdog."""
        self.hub(session_id).set_controller(username)

    def _watch_controller(self, live: LiveSession, now: float) -> None:
        """Heartbeat thread, every period: an armed session whose controller's dashboard has been
        silent for the timeout (or that has no controller) is e-stopped with ``dashboard_lost``.

        Runs off the event loop, so a stalled event loop cannot starve it; such a stall also means
        no dashboard heartbeats are being read, so it e-stops then too (the safe side). Only submits
        the e-stop here; the Ack and the audit are handled on the lifecycle thread.

        It watches the ramp down of a Pause (still armed, torque still applied) but not ``paused``:
        there the torque is zero and the MCU disarmed, as when disarmed; Resume restarts its clock."""
        if live.stopping or live.state != LoopState.ARMED or live.watchdog_fired:
            return
        timeout = self.settings.limits.dashboard_heartbeat_timeout_s
        last = max(live.controller_heartbeat_at or -float("inf"), live.armed_at or -float("inf"))
        if now - last <= timeout:
            return
        live.watchdog_fired = True
        cmd_id = live.process.submit(EStop(reason="dashboard_lost"))
        controller = live.hub.controller
        who = f"controller {controller}'s dashboard" if controller else "no operator holds control and no dashboard"
        message = f"dashboard_lost: {who} sent no heartbeat for more than {timeout:g} s while armed"

        def settle() -> None:
            ack = (
                live.process.wait_ack(cmd_id, "EStop", ESTOP_TIMEOUT_S)
                if cmd_id
                else live.process.no_ack(0, "EStop", 0.0)
            )
            live.reported.acknowledged(ack)
            with self.database.session() as db:
                audit(db, live.session_id, "estop", None, LoopState.ARMED, ack.state, message, kind="fault")
            live.hub.publish_control(
                {"type": "ack", "command": "EStop", "ok": ack.ok, "message": "dashboard_lost", "by": "server"}
            )

        self.db_thread.submit(settle)

    # ----- the pump ----------------------------------------------------------------------------

    async def _pump(self, live: LiveSession) -> None:
        loop = asyncio.get_running_loop()
        process = live.process
        ended = False
        failure: str | None = None
        try:
            while True:
                try:
                    batches = await loop.run_in_executor(live.poller, process.poll, POLL_TIMEOUT_S)
                except (EOFError, OSError, BrokenPipeError):
                    batches = []
                for batch in batches:
                    self._deliver(live, batch)
                    ended = ended or batch.source_ended
                if live.recorder.due() or ended:
                    await self._flush(live)
                # Stopping: the loop has acknowledged Stop, so what it sends now is idle state frames.
                if ended or not process.alive or live.stopping:
                    break
        except Exception as exc:  # never leave a session running without its pump
            log.exception("session %s: telemetry pump failed", live.session_id)
            failure = f"the server's telemetry pump failed: {type(exc).__name__}: {exc}"
        if live.stopping:
            return
        if ended:
            end = EndEvent("lifecycle", "completed", "the replayed trial ended; recorded to its last sample")
            self._in_background(live, self.stop(live.session_id, "source_ended", "completed", end))
        else:
            message = failure or f"loop process ended unexpectedly ({process.exit_description()})"
            end = EndEvent("fault", "loop_exited", message)
            self._in_background(
                live, self.stop(live.session_id, "loop_exited", "interrupted", end, state=LoopState.FAULTED)
            )

    @staticmethod
    def _in_background(live: LiveSession, work: Coroutine[object, object, str | None]) -> None:
        task = asyncio.get_running_loop().create_task(work)
        live.background.add(task)  # keep a reference until it is done
        task.add_done_callback(live.background.discard)

    def _deliver(self, live: LiveSession, batch: Telemetry) -> None:
        live.reported.telemetry(batch)
        live.gain_target = float(batch.gain_target)
        live.gain_applied = float(batch.gain_applied)
        live.recorder.add(batch)
        live.hub.publish_telemetry(telemetry_frame(live.session_id, batch))
        for observe in self.observers:
            try:
                observe(live.session_id, batch)
            except Exception as exc:  # a view must never stop recording or the loop's heartbeat
                log.warning("telemetry observer %r failed: %s", observe, exc)

    async def _flush(self, live: LiveSession) -> None:
        payload = live.recorder.take()
        try:
            await asyncio.get_running_loop().run_in_executor(live.writer, live.recorder.write, *payload)
        except Exception:  # a failed chunk is logged; it must not end the session or its recording
            log.exception("session %s: writing a recorded chunk failed", live.session_id)

    async def _drain(self, live: LiveSession) -> None:
        loop = asyncio.get_running_loop()
        # Batches sent before the loop acknowledged Stop may still be in the queue's pipe.
        while live.process.alive:
            batches = await loop.run_in_executor(live.poller, live.process.poll, 0.05)
            for batch in batches:
                self._deliver(live, batch)
            if not batches or any(b.state == LoopState.STOPPED for b in batches):
                break
        else:  # a dead loop's last batches may still sit in the queue
            for batch in await loop.run_in_executor(live.poller, live.process.poll, 0.0):
                self._deliver(live, batch)
        await self._flush(live)
