"""The ground truth of a recording: the latest stored lab upload on the recorded time base, else what was recorded."""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session as OrmSession

from server.db.models import GroundTruth
from server.recording import Recording


def unpack_series(data: bytes) -> np.ndarray:
    """A stored upload series (zlib float32) as float64."""
    return np.frombuffer(zlib.decompress(data), dtype="<f4").astype(np.float64)


def pack_series(values: np.ndarray) -> bytes:
    """One value per recorded sample as stored with an upload (zlib float32)."""
    return zlib.compress(np.asarray(values).astype("<f4").tobytes(), 1)


@dataclass(frozen=True)
class UploadedTruth:
    """The latest upload on the recorded time base (NaN outside the lab file's overlap)."""

    moment_nm_per_kg: np.ndarray
    stance: np.ndarray
    gt_valid: np.ndarray | None  # 1/0 per sample where the lab file had a gt_valid column, else None
    source: str


def latest_upload(db: OrmSession, session_id: int, n_samples: int) -> UploadedTruth | None:
    """The newest ground-truth upload of a session, if it matches the recording's length."""
    upload = db.scalar(
        select(GroundTruth).where(GroundTruth.session_id == session_id).order_by(GroundTruth.id.desc()).limit(1)
    )
    if upload is None:
        return None
    moment = unpack_series(upload.moment_nm_per_kg)
    if len(moment) != n_samples:
        return None
    valid = None if upload.gt_valid is None else unpack_series(upload.gt_valid)
    return UploadedTruth(moment, unpack_series(upload.stance), valid, f"uploaded:{upload.filename}")


def ground_truth_of(db: OrmSession, session_id: int, rec: Recording) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Ground-truth moment, stance and validity (bool) on the recorded time base: the latest
    upload, else what was recorded. Samples without a finite ground truth are not valid."""
    upload = latest_upload(db, session_id, rec.n_samples)
    if upload is not None:
        moment, stance, source = upload.moment_nm_per_kg, upload.stance, upload.source
        flags = np.ones(rec.n_samples, dtype=bool) if upload.gt_valid is None else upload.gt_valid == 1.0
    else:
        moment, stance, source = rec["ground_truth_nm_per_kg"], rec["stance"], "recorded"
        flags = np.ones(rec.n_samples, dtype=bool)
    return moment, stance, flags & np.isfinite(moment) & np.isfinite(stance), source
