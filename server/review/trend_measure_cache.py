"""The gait measures a trend point shows, per session; those of ended sessions are cached in-process.

A participant's trends would otherwise decode every recording on each request (tens of ms per
session). An ended session's recording no longer changes, so its measures are kept, keyed by
everything they are computed from: a new chunk, a new ground-truth upload or another speed option
is a new key, and the old entry ages out of the bounded cache (least recently used first).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session as OrmSession

from server.db.models import GroundTruth, Session, SignalChunk
from server.recording import load_recording
from server.review.session_measures import recording_gait_measures, session_speed_mps
from server.schemas import ENDED_STATUSES

MAX_CACHED_SESSIONS = 1024
TREND_WALK_FIELDS: tuple[str, ...] = (
    "speed_mps",
    "cadence_steps_per_min",
    "n_steps",
    "walking_time_s",
    "stride_time_s_mean",
    "stride_time_cv_pct",
    "stance_pct_mean",
)
TREND_TIME_FIELDS: tuple[str, ...] = ("assisted_time_s", "paused_time_s", "faulted_time_s")

TrendValues = Mapping[str, float | None]


@dataclass(frozen=True)
class MeasuresKey:
    """What one session's trend measures are computed from."""

    database: str  # the engine's URL: one process may serve (or test) several databases
    session_id: int
    created_at: datetime  # tells a session apart from one that reuses its id (a recreated database)
    n_chunks: int
    n_samples: int
    last_chunk_id: int | None
    # The measures read the recorded stance only; an upload still makes a new key, so that measures
    # taken from uploaded truth could never be served stale.
    latest_upload_id: int | None
    speed_mps: float | None  # the session's speed option, which fills speeds the source did not report


class MeasuresCache:
    """A bounded, thread-safe map from :class:`MeasuresKey` to trend values, least recently used out first."""

    def __init__(self, max_entries: int) -> None:
        self.max_entries = max_entries
        self._entries: OrderedDict[MeasuresKey, TrendValues] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, key: MeasuresKey) -> TrendValues | None:
        with self._lock:
            values = self._entries.get(key)
            if values is not None:
                self._entries.move_to_end(key)
            return values

    def put(self, key: MeasuresKey, values: TrendValues) -> None:
        with self._lock:
            self._entries[key] = values
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)


CACHE = MeasuresCache(MAX_CACHED_SESSIONS)


def measures_key(db: OrmSession, session: Session) -> MeasuresKey:
    """The session's key, from one aggregate over its chunks and uploads (no recording is decoded)."""
    latest_upload = select(func.max(GroundTruth.id)).where(GroundTruth.session_id == session.id).scalar_subquery()
    n_chunks, n_samples, last_chunk_id, upload_id = db.execute(
        select(
            func.count(SignalChunk.id),
            func.coalesce(func.sum(SignalChunk.n_samples), 0),
            func.max(SignalChunk.id),
            latest_upload,
        ).where(SignalChunk.session_id == session.id)
    ).one()
    return MeasuresKey(
        database=db.get_bind().engine.url.render_as_string(),
        session_id=session.id,
        created_at=session.created_at,
        n_chunks=int(n_chunks),
        n_samples=int(n_samples),
        last_chunk_id=None if last_chunk_id is None else int(last_chunk_id),
        latest_upload_id=None if upload_id is None else int(upload_id),
        speed_mps=session_speed_mps(session) if "speed_mps" in session.source_options else None,
    )


def _decoded_trend_values(db: OrmSession, session: Session) -> TrendValues:
    rec = load_recording(db, session.id)
    measures: dict[str, Any] = recording_gait_measures(rec, session) if rec.n_samples else {}
    walk: dict[str, Any] = measures.get("walk", {})
    return {**{k: walk.get(k) for k in TREND_WALK_FIELDS}, **{k: measures.get(k) for k in TREND_TIME_FIELDS}}


def session_trend_values(db: OrmSession, session: Session) -> TrendValues:
    """The session's :data:`TREND_WALK_FIELDS` and :data:`TREND_TIME_FIELDS` (None without a recording)."""
    if session.status not in ENDED_STATUSES:
        return _decoded_trend_values(db, session)
    # The key is read before the recording, so an entry never holds fewer chunks than its key says.
    key = measures_key(db, session)
    values = CACHE.get(key)
    if values is None:
        values = _decoded_trend_values(db, session)
        CACHE.put(key, values)
    return values
