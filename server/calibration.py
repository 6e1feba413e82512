"""Calibration jobs: a personal model fine-tuned in a background process from a participant's sessions.

Each chosen session is one bout: its recording and ground truth (the latest uploaded lab trial, else
what a simulated or replayed session recorded) are written as the trial file its CSV export gives
(:func:`server.review.iter_export_csv`), so the per-trial fingerprint of a bout is the SHA-256 of
that export. The job runs :func:`estimator.studies.calibration.calibrate` in a ``spawn`` child process that
reads only those files, never the database.

CPU use, so the real-time loop keeps its CPU:

* the child runs at the lowest priority (``os.nice(19)``) with one torch thread per CPU it may use;
* on a machine with more than one CPU it is pinned (``os.sched_setaffinity``) away from the loop:
  off the CPUs a live loop process is pinned to when those leave some free, else off the last CPU,
  which is then left to the loop whatever the scheduler does;
* on a one-CPU machine a job is refused while a session is armed, and a running job waits between
  batches ("paused") for as long as any session is armed.

Progress comes back over a queue, read by a monitor thread that also registers the personal model
(``data_dir/models/personal/<participant id>/``) and audits the outcome. Jobs live in memory: a
server restart forgets them, not the personal models already written.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import queue
import shutil
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session as OrmSession

from estimator.data.trial import TrialFormatError, read_trial
from estimator.runtime.body_size import DEFAULT_ADULT_HEIGHT_M
from server.db.engine import Database
from server.db.models import Participant, Session
from server.model_registry import personal_dir, resolve_model, sync_models
from server.review import ReviewError, export_plan, iter_export_csv, session_speed_mps
from server.sessions.audit import audit
from server.settings import Settings

log = logging.getLogger(__name__)

JOB_STATES: tuple[str, ...] = ("queued", "running", "paused", "done", "failed", "cancelled")
FINISHED: tuple[str, ...] = ("done", "failed", "cancelled")
CALIBRATION_DIR = "calibrations"
HOLD_POLL_S = 0.5


class CalibrationRequestError(ValueError):
    """A calibration request that cannot run; ``status_code`` is the HTTP status to answer."""

    def __init__(self, status_code: int, message: str) -> None:
        super().__init__(message)
        self.status_code = status_code


@dataclass(frozen=True)
class Bout:
    """One chosen session written as a trial file for the job."""

    session_id: int
    bout_id: str
    path: Path
    speed_mps: float


@dataclass(frozen=True)
class JobSpec:
    """Everything the child process needs (picklable, no database)."""

    job_id: str
    participant_code: str
    body_mass_kg: float
    height_m: float
    paretic_side: str
    base_model_path: str
    bouts: tuple[Bout, ...]
    held_out: str
    out_dir: str
    cpus: tuple[int, ...] | None
    config: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)


@dataclass
class CalibrationJob:
    """A job as the API reports it."""

    job_id: str
    participant_id: int
    username: str
    base_model_id: str
    session_ids: list[int]
    held_out_session_id: int
    status: str = "queued"
    progress: float = 0.0
    message: str = "starting"
    report: dict[str, Any] | None = None
    model_id: str | None = None
    error: str | None = None
    created_at: float = field(default_factory=time.time)
    cpus: tuple[int, ...] | None = None
    process: Any = None
    cancel_event: Any = None
    hold_event: Any = None
    queue: Any = None


def bout_id_of(session_id: int) -> str:
    return f"session-{session_id}"


def calibration_cpus(available: Sequence[int], loop_cpus: Sequence[Sequence[int]]) -> tuple[int, ...] | None:
    """The CPUs a job may use: none to pin on a one-CPU machine (None), else the ones no live loop is
    pinned to when that leaves one, else all but the last CPU (kept for the loop)."""
    cpus = sorted(set(available))
    if len(cpus) <= 1:
        return None
    taken = {c for loop in loop_cpus if set(loop) != set(cpus) for c in loop}
    free = [c for c in cpus if c not in taken]
    return tuple(free) if free and taken else tuple(cpus[:-1])


def _child_main(spec: JobSpec, progress: Any, cancel_event: Any, hold_event: Any) -> None:
    """The job's process: low priority, pinned, one bout file per session; reports over ``progress``."""
    try:
        os.nice(19)
    except OSError:
        pass
    try:
        if spec.cpus is not None and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, spec.cpus)
        import torch

        torch.set_num_threads(len(spec.cpus) if spec.cpus else 1)
        from estimator.data.dataset import Participant as DatasetParticipant
        from estimator.data.loaded_trials import LoadedTrial
        from estimator.data.preprocess import prepare_trial
        from estimator.data.trial import read_trial
        from estimator.runtime import channels
        from estimator.runtime.artifact import file_sha256, load_artifact
        from estimator.studies.calibration import CalibrationCancelled, CalibrationConfig, calibrate

        # Recordings are in the exo's (post-stroke) sensor frames: no unimpaired rotation applies.
        person = DatasetParticipant(
            participant_id=spec.participant_code,
            cohort="post_stroke",
            body_mass_kg=spec.body_mass_kg,
            height_m=spec.height_m,
            paretic_side=spec.paretic_side if spec.paretic_side != "none" else "left",
            comfortable_speed_mps=spec.bouts[0].speed_mps,
        )
        trials = []
        for bout in spec.bouts:
            df = read_trial(bout.path)
            speed = float(df[channels.SPEED].median())
            trials.append(
                LoadedTrial(
                    prepare_trial(df, person, bout.bout_id),
                    "post_stroke",
                    file_sha256(bout.path),
                    speed,
                    person.height_m,
                )
            )
        progress.put(("progress", 0.0, f"read {len(trials)} bouts"))

        def cancelled() -> bool:
            """Between batches: wait while the server holds the job, then report whether it was cancelled."""
            paused = False
            while hold_event.is_set() and not cancel_event.is_set():
                if not paused:
                    progress.put(("paused", None, "paused: a session is armed on this one-CPU machine"))
                    paused = True
                time.sleep(HOLD_POLL_S)
            return bool(cancel_event.is_set())

        result = calibrate(
            load_artifact(spec.base_model_path),
            trials,
            spec.held_out,
            CalibrationConfig(**spec.config),
            progress=lambda f, m: progress.put(("progress", f, m)),
            cancel=cancelled,
            provenance=spec.provenance,
        )
        path = Path(spec.out_dir) / f"{result.artifact.model_id}.npz"
        result.artifact.save(path)
        progress.put(("done", result.report, str(path)))
    except CalibrationCancelled:
        progress.put(("cancelled", None, "cancelled"))
    except Exception as exc:  # noqa: BLE001 - any failure of the job is reported to the API, never raised into the server
        progress.put(("failed", None, f"{type(exc).__name__}: {exc}"))


class CalibrationService:
    """Starts, tracks and cancels calibration jobs (one process per job)."""

    def __init__(
        self, settings: Settings, database: Database, armed: Callable[[], bool], loop_pids: Callable[[], list[int]]
    ) -> None:
        self.settings = settings
        self.database = database
        self.armed = armed
        self.loop_pids = loop_pids
        self.jobs: dict[str, CalibrationJob] = {}
        self._lock = threading.Lock()
        self._ctx = mp.get_context("spawn")
        self.config: dict[str, Any] = {}  # CalibrationConfig overrides (tests use a tiny job)

    # ----- request side -------------------------------------------------------------------------

    def _bouts(self, db: OrmSession, participant: Participant, session_ids: Sequence[int], folder: Path) -> list[Bout]:
        if len(set(session_ids)) != len(session_ids):
            raise CalibrationRequestError(422, f"session ids must be unique, got {list(session_ids)}")
        if len(session_ids) < 2:
            raise CalibrationRequestError(
                422, "choose at least 2 sessions with ground truth: one is held out to test the personal model"
            )
        bouts = []
        for sid in session_ids:
            session = db.get(Session, sid)
            if session is None:
                raise CalibrationRequestError(404, f"session {sid} not found")
            if session.participant_id != participant.id:
                raise CalibrationRequestError(
                    422, f"session {sid} belongs to another participant, not {participant.code}"
                )
            if session.status == "running":
                raise CalibrationRequestError(409, f"session {sid} is still running; calibrate after it stops")
            try:
                plan = export_plan(db, session)
            except ReviewError as exc:
                raise CalibrationRequestError(422, f"session {sid} has no ground truth to calibrate on: {exc}") from exc
            path = folder / f"{bout_id_of(sid)}.csv"
            with open(path, "w", encoding="utf-8") as fh:
                fh.writelines(iter_export_csv(db, session, plan))
            try:
                read_trial(path)  # the child reads it the same way: refuse now, with the reason
            except TrialFormatError as exc:
                raise CalibrationRequestError(
                    422, f"session {sid} is not a usable trial: {exc}".replace(str(path), f"session {sid}")
                ) from exc
            bouts.append(Bout(sid, bout_id_of(sid), path, session_speed_mps(session)))
        return bouts

    def candidate_sessions(self, db: OrmSession, participant: Participant) -> list[dict[str, Any]]:
        """The participant's sessions, newest first, each with its ground truth (None: cannot be used)."""
        from sqlalchemy import select

        out = []
        for session in db.scalars(
            select(Session).where(Session.participant_id == participant.id).order_by(Session.id.desc())
        ):
            ground_truth, reason = None, None
            if session.status == "running":
                reason = "still running"
            else:
                try:
                    ground_truth = export_plan(db, session).ground_truth
                except ReviewError as exc:
                    reason = str(exc)
            out.append(
                {
                    "session_id": session.id,
                    "created_at": session.created_at,
                    "source": session.source,
                    "status": session.status,
                    "ground_truth": ground_truth,
                    "unusable_because": reason,
                }
            )
        return out

    def _cpus(self) -> tuple[int, ...] | None:
        if not hasattr(os, "sched_getaffinity"):
            return None
        loops = []
        for pid in self.loop_pids():
            try:
                loops.append(sorted(os.sched_getaffinity(pid)))
            except OSError:
                continue
        return calibration_cpus(sorted(os.sched_getaffinity(0)), loops)

    def start(
        self,
        db: OrmSession,
        participant: Participant,
        session_ids: Sequence[int],
        held_out_session_id: int | None,
        base_model_id: str | None,
        username: str,
    ) -> CalibrationJob:
        """Validate the request, write the bouts and start the job's process."""
        if not session_ids:
            raise CalibrationRequestError(422, "choose the sessions to calibrate on")
        held_out = session_ids[-1] if held_out_session_id is None else held_out_session_id
        if held_out not in session_ids:
            raise CalibrationRequestError(
                422, f"held-out session {held_out} is not one of the chosen sessions {list(session_ids)}"
            )
        base = resolve_model(db, self.settings.models_dir, base_model_id, participant.id)
        if base is None:
            raise CalibrationRequestError(
                404, f"model {base_model_id or '(default)'} not found for participant {participant.code}"
            )
        cpus = self._cpus()
        if cpus is None and self.armed():
            raise CalibrationRequestError(
                409, "a session is armed on this one-CPU machine; calibrate when no assistance is armed"
            )
        job_id = uuid.uuid4().hex[:16]
        folder = self.settings.data_dir / CALIBRATION_DIR / job_id
        folder.mkdir(parents=True, exist_ok=True)
        try:
            bouts = self._bouts(db, participant, list(session_ids), folder)
        except Exception:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        out_dir = personal_dir(self.settings.models_dir, participant.id)
        out_dir.mkdir(parents=True, exist_ok=True)
        spec = JobSpec(
            job_id=job_id,
            participant_code=participant.code,
            body_mass_kg=participant.body_mass_kg,
            height_m=participant.height_m or DEFAULT_ADULT_HEIGHT_M,
            paretic_side=participant.paretic_side,
            base_model_path=base.path,
            bouts=tuple(bouts),
            held_out=bout_id_of(held_out),
            out_dir=str(out_dir),
            cpus=cpus,
            config=dict(self.config),
            provenance={
                "participant_db_id": participant.id,
                "session_ids": list(session_ids),
                "calibrated_by": username,
            },
        )
        job = CalibrationJob(job_id, participant.id, username, base.model_id, list(session_ids), held_out, cpus=cpus)
        job.queue, job.cancel_event, job.hold_event = self._ctx.Queue(), self._ctx.Event(), self._ctx.Event()
        job.process = self._ctx.Process(
            target=_child_main,
            args=(spec, job.queue, job.cancel_event, job.hold_event),
            name=f"calibration-{job_id}",
            daemon=True,
        )
        audit(
            db,
            None,
            "calibration_start",
            username,
            None,
            {
                "job": job_id,
                "participant": participant.code,
                "base_model_id": base.model_id,
                "sessions": list(session_ids),
                "held_out_session": held_out,
            },
        )
        job.process.start()
        with self._lock:
            self.jobs[job_id] = job
        threading.Thread(
            target=self._monitor, args=(job, folder), name=f"calibration-monitor-{job_id}", daemon=True
        ).start()
        return job

    def get(self, participant_id: int, job_id: str) -> CalibrationJob:
        job = self.jobs.get(job_id)
        if job is None or job.participant_id != participant_id:
            raise CalibrationRequestError(404, f"calibration job {job_id} not found for participant {participant_id}")
        return job

    def cancel(self, participant_id: int, job_id: str, username: str) -> CalibrationJob:
        job = self.get(participant_id, job_id)
        if job.status in FINISHED:
            raise CalibrationRequestError(409, f"calibration job {job_id} already ended ({job.status})")
        job.cancel_event.set()
        job.message = "cancelling"
        with self.database.session() as db:
            audit(db, None, "calibration_cancel", username, None, {"job": job_id})
        return job

    def shutdown(self) -> None:
        """Cancel every running job and wait briefly for its process (server shutdown)."""
        for job in list(self.jobs.values()):
            if job.status not in FINISHED and job.cancel_event is not None:
                job.cancel_event.set()
        for job in list(self.jobs.values()):
            if job.process is not None and job.process.is_alive():
                job.process.join(5.0)
                if job.process.is_alive():
                    job.process.terminate()

    # ----- monitor side -------------------------------------------------------------------------

    def _monitor(self, job: CalibrationJob, folder: Path) -> None:
        """Relay progress, hold the job while a session is armed on one CPU, and settle the outcome."""
        job.status = "running"
        try:
            while True:
                if job.cpus is None:
                    (job.hold_event.set if self.armed() else job.hold_event.clear)()
                try:
                    kind, value, text = job.queue.get(timeout=HOLD_POLL_S)
                except queue.Empty:
                    if not job.process.is_alive():
                        self._finish(
                            job,
                            "failed",
                            None,
                            f"the calibration process ended unexpectedly (exit code {job.process.exitcode})",
                        )
                        return
                    continue
                if kind == "progress":
                    job.status, job.progress, job.message = "running", max(job.progress, float(value)), str(text)
                elif kind == "paused":
                    job.status, job.message = "paused", str(text)
                else:
                    self._finish(job, kind, value, str(text))
                    return
        finally:
            job.process.join(5.0)
            shutil.rmtree(folder, ignore_errors=True)

    def _finish(self, job: CalibrationJob, status: str, report: dict[str, Any] | None, text: str) -> None:
        with self.database.session() as db:
            if status == "done" and report is not None:
                sync_models(db, self.settings.models_dir)
                job.report, job.model_id, job.progress, job.message = report, report.get("model_id"), 1.0, "done"
                audit(
                    db,
                    None,
                    "calibration_done",
                    job.username,
                    None,
                    {
                        "job": job.job_id,
                        "model_id": job.model_id,
                        "r2_before": report["table"]["base_model"]["r2"],
                        "r2_after": report["table"]["personal_model"]["r2"],
                    },
                )
            else:
                job.message = text
                job.error = text if status == "failed" else None
                audit(db, None, f"calibration_{status}", job.username, None, {"job": job.job_id}, text[:500])
        job.status = status
        log.info("calibration job %s: %s (%s)", job.job_id, status, job.message)
