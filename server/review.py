"""Review of a recorded session: the peak-error report, the CSV export, ground-truth upload and trends."""

from __future__ import annotations

import json
import math
import tempfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from scipy import signal
from sqlalchemy import func, select
from sqlalchemy.orm import Session as OrmSession

from estimator import channels
from server.db.models import (
    AdverseEvent,
    Event,
    GroundTruth,
    Session,
    SessionNote,
    SessionRating,
    SessionSignOff,
    Stride,
    User,
)
from server.recording import (
    SIGNAL_COLUMNS,
    Recording,
    iter_chunks,
    load_recording,
    recorded_samples,
)

NORMATIVE_QUANTITY = "ankle_plantarflexor_moment"
DEFAULT_SPEED_MPS = 0.65  # post-stroke comfortable speed when a session does not say
# Leg (greater trochanter) height as a fraction of body height (Winter, Biomechanics of Human Movement).
LEG_LENGTH_PER_HEIGHT = 0.530
ALIGN_CHANNEL = channels.imu_column("shank", "gyro", "y")  # sagittal in post-stroke frames
MIN_ALIGN_CORRELATION = 0.5
MIN_OVERLAP_S = 5.0


class ReviewError(ValueError):
    """The recording or an uploaded file does not allow the requested review (HTTP 409/422)."""


def _peaks_dict(peaks: Any) -> dict[str, float] | None:
    if peaks is None:
        return None
    return {k: float(getattr(peaks, k)) for k in ("df_peak", "df_timing", "pf_peak", "pf_timing")}


def stride_dict(start_s: float, duration_s: float, gt: Any, estimate: Any) -> dict[str, Any]:
    """A stride as in the peak-error report's ``strides[...]`` (docs/data-format.md)."""
    return {
        "start_s": round(float(start_s), 3),
        "duration_s": round(float(duration_s), 3),
        "gt": _peaks_dict(gt),
        "estimate": _peaks_dict(estimate),
    }


def stride_row_dict(row: Stride) -> dict[str, Any]:
    gt = None
    if row.gt_df_peak is not None:
        gt = {
            "df_peak": row.gt_df_peak,
            "df_timing": row.gt_df_timing,
            "pf_peak": row.gt_pf_peak,
            "pf_timing": row.gt_pf_timing,
        }
    return {
        "start_s": row.start_s,
        "duration_s": row.duration_s,
        "gt": gt,
        "estimate": {
            "df_peak": row.est_df_peak,
            "df_timing": row.est_df_timing,
            "pf_peak": row.est_pf_peak,
            "pf_timing": row.est_pf_timing,
        },
    }


def session_speed_mps(session: Session) -> float:
    speed = session.source_options.get("speed_mps")
    try:
        value = float(speed) if speed is not None else DEFAULT_SPEED_MPS
    except (TypeError, ValueError):
        value = DEFAULT_SPEED_MPS
    return value if math.isfinite(value) and value > 0 else DEFAULT_SPEED_MPS


def normative(speed_mps: float, height_m: float | None = None) -> dict[str, Any]:
    """The normative ankle-moment band (Nm/kg, positive plantarflexion) at a walking speed."""
    from estimator.normative import normative_band

    leg = LEG_LENGTH_PER_HEIGHT * height_m if height_m else None
    pct, mean, sd = (
        normative_band(NORMATIVE_QUANTITY, speed_mps, leg) if leg else normative_band(NORMATIVE_QUANTITY, speed_mps)
    )
    return {"speed_mps": speed_mps, "pct": pct.tolist(), "mean": mean.tolist(), "sd": sd.tolist()}


def _unpack(data: bytes) -> np.ndarray:
    return np.frombuffer(zlib.decompress(data), dtype="<f4").astype(np.float64)


def _pack(values: np.ndarray) -> bytes:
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
    moment = _unpack(upload.moment_nm_per_kg)
    if len(moment) != n_samples:
        return None
    valid = None if upload.gt_valid is None else _unpack(upload.gt_valid)
    return UploadedTruth(moment, _unpack(upload.stance), valid, f"uploaded:{upload.filename}")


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


def session_report(db: OrmSession, session: Session) -> dict[str, Any]:
    """The peak-error report on the recorded data, with the normative band at the session's speed.

    The recorded filtered estimate (what the loop turned into torque) is the ``delivered`` signal;
    samples an uploaded lab file flags ``gt_valid`` = 0 leave the metrics and their strides.
    """
    from estimator.report import peak_error_report

    rec = load_recording(db, session.id)
    if rec.n_samples == 0:
        raise ReviewError(f"session {session.id} has no recorded data yet")
    gt, stance, valid, gt_source = ground_truth_of(db, session.id, rec)
    estimate, delivered = rec["estimate_nm_per_kg"], rec["filtered_nm_per_kg"]
    ok = np.isfinite(gt) & np.isfinite(stance) & np.isfinite(estimate)
    if ok.sum() < 2 * channels.SAMPLE_RATE_HZ:
        raise ReviewError(
            f"session {session.id} has no ground truth for its recording; upload a lab trial with "
            f"POST /api/sessions/{session.id}/ground-truth"
        )
    first, last = np.flatnonzero(ok)[[0, -1]]
    span = slice(first, last + 1)
    report = peak_error_report(
        rec[channels.TIME][span],
        np.nan_to_num(gt[span]),
        np.nan_to_num(estimate[span]),
        np.nan_to_num(stance[span]),
        valid=valid[span],
        delivered=np.nan_to_num(delivered[span]),
    )
    report["session_id"] = session.id
    report["ground_truth"] = gt_source
    report["recorded_samples"] = rec.n_samples
    report["normative"] = normative(session_speed_mps(session), session.participant.height_m)
    report["gait_measures"] = recording_gait_measures(rec, session)
    return report


# ----- gait measures ------------------------------------------------------------------------------

STANCE_FINITE_SHARE = 0.9  # a recording with less finite recorded stance uses the loop's detected stance


def recording_gait_measures(rec: Recording, session: Session) -> dict[str, Any]:
    """The gait measures of a recording (see :mod:`estimator.gait_measures`), JSON-ready.

    Stance is the recorded one (the simulated world's or the replayed file's) when the recording
    has it, else the loop's own detection (``p_stance`` > 0.5), as on hardware; a missing speed is
    the session's ``speed_mps`` when it set one."""
    from estimator.gait_measures import gait_measures

    stance, stance_source = rec["stance"], "recorded"
    if rec.n_samples == 0 or np.isfinite(stance).mean() < STANCE_FINITE_SHARE:
        stance, stance_source = (np.nan_to_num(rec["p_stance"]) > 0.5).astype(np.float64), "detected"
    speed = rec[channels.SPEED].copy()
    if "speed_mps" in session.source_options:
        speed[~np.isfinite(speed)] = session_speed_mps(session)
    out = gait_measures(rec[channels.TIME], stance, speed, rec["state_code"], rec["gain_applied"]).to_dict()
    assisted = (rec["state_code"] == 1) & (rec["gain_applied"] > 0)
    out["gain_applied_fraction_mean"] = float(rec["gain_applied"][assisted].mean()) if assisted.any() else None
    out["stance_source"] = stance_source
    return out


# ----- export ---------------------------------------------------------------------------------

EXPORT_COLUMNS: tuple[str, ...] = (*channels.TRIAL_COLUMNS, channels.ESTIMATE)
# Sources whose recording carries its own ground truth (the simulated world's, the replayed file's).
GROUND_TRUTH_SOURCES: tuple[str, ...] = ("simulated", "replay")
# Export columns taken straight from the recording of the same name, or from the named one.
_RECORDED_AS: dict[str, str] = {
    **{c: c for c in (channels.TIME, channels.SPEED, *channels.IMU_COLUMNS, channels.ENCODER, channels.GRF)},
    channels.ASSIST: "measured_nm",
    channels.ESTIMATE: "estimate_nm_per_kg",
}


@dataclass(frozen=True)
class ExportPlan:
    """What an export writes: the ground truth to use (None: recorded) and which rows."""

    speed_mps: float  # fills a treadmill speed the source did not report (NaN: unknown)
    moment_nm_per_kg: np.ndarray | None  # an upload on the recorded time base, else None
    stance: np.ndarray | None
    rows: slice  # recorded rows to export
    ground_truth: str
    gt_valid: np.ndarray | None = None  # the upload's gt_valid flags, when its file had them

    def __post_init__(self) -> None:
        if (self.moment_nm_per_kg is None) != (self.stance is None):
            raise ValueError("an export plan takes an upload's moment_nm_per_kg and stance together, or neither")

    @property
    def columns(self) -> tuple[str, ...]:
        """The export's columns: ``gt_valid`` is added where the validity is known."""
        return EXPORT_COLUMNS if self.gt_valid is None else (*EXPORT_COLUMNS, channels.GT_VALID)


def export_plan(db: OrmSession, session: Session, include_unknown: bool = False) -> ExportPlan:
    """Decide the export's ground truth; a session without one raises :class:`ReviewError` (409)
    unless ``include_unknown``, which leaves the unknown cells empty (not a valid trial file)."""
    n = recorded_samples(db, session.id)
    if n == 0:
        raise ReviewError(f"session {session.id} has no recorded data yet")
    speed = session_speed_mps(session) if "speed_mps" in session.source_options else math.nan
    upload = latest_upload(db, session.id, n)
    if upload is not None:
        moment, stance = upload.moment_nm_per_kg, upload.stance
        known = np.flatnonzero(np.isfinite(moment) & np.isfinite(stance))
        rows = slice(int(known[0]), int(known[-1]) + 1) if len(known) and not include_unknown else slice(0, n)
        return ExportPlan(speed, moment, stance, rows, upload.source, upload.gt_valid)
    if session.source in GROUND_TRUTH_SOURCES or include_unknown:
        return ExportPlan(
            speed, None, None, slice(0, n), "recorded" if session.source in GROUND_TRUTH_SOURCES else "unknown"
        )
    raise ReviewError(
        f"session {session.id} ({session.source}) has no ground truth, which the trial format requires: "
        f"upload a lab trial with POST /api/sessions/{session.id}/ground-truth, or export with "
        "?include_unknown=true to leave the ground-truth cells empty"
    )


def export_block(block: np.ndarray, first_row: int, plan: ExportPlan) -> np.ndarray:
    """Recorded rows (SIGNAL_COLUMNS, float64) starting at recorded row ``first_row`` as ``plan.columns``.

    Rows without a sensor sample (NaN time) are left out; a missing speed takes the session's, a
    missing measured exo torque (before the MCU's first status) is 0 Nm.
    """
    index = {name: j for j, name in enumerate(SIGNAL_COLUMNS)}
    columns = plan.columns
    out = np.empty((len(block), len(columns)))
    for j, name in enumerate(columns):
        if name in _RECORDED_AS:
            out[:, j] = block[:, index[_RECORDED_AS[name]]]
    col = {name: j for j, name in enumerate(columns)}
    rows = np.arange(first_row, first_row + len(block))
    if plan.moment_nm_per_kg is not None and plan.stance is not None:
        out[:, col[channels.MOMENT]] = plan.moment_nm_per_kg[rows]
        out[:, col[channels.STANCE]] = plan.stance[rows]
    else:
        out[:, col[channels.MOMENT]] = block[:, index["ground_truth_nm_per_kg"]]
        out[:, col[channels.STANCE]] = block[:, index["stance"]]
    if plan.gt_valid is not None:
        out[:, col[channels.GT_VALID]] = plan.gt_valid[rows]
    speed = out[:, col[channels.SPEED]]
    speed[np.isnan(speed)] = plan.speed_mps
    assist = out[:, col[channels.ASSIST]]
    assist[np.isnan(assist)] = 0.0
    keep = np.isfinite(out[:, col[channels.TIME]]) & (rows >= plan.rows.start) & (rows < plan.rows.stop)
    return out[keep]


def iter_export_csv(db: OrmSession, session: Session, plan: ExportPlan) -> Iterator[str]:
    """The recording as a trial file (the trial columns + ``estimate_nm_per_kg``, and ``gt_valid``
    when an upload gave it; DATA's number formatting), one chunk of text per recorded chunk; see
    docs/api.md for the choices made."""
    from estimator.trial import format_rows

    yield ",".join(plan.columns) + "\n"
    first_row = 0
    for block in iter_chunks(db, session.id):
        rows = export_block(block.astype(np.float64), first_row, plan)
        first_row += len(block)
        if len(rows):
            yield format_rows(rows, plan.columns)


# ----- ground truth upload -------------------------------------------------------------------------


@dataclass(frozen=True)
class Alignment:
    lag_samples: int  # lab sample index = recorded index + lag
    correlation: float
    moment_nm_per_kg: np.ndarray  # on the recorded time base, NaN outside the overlap
    stance: np.ndarray
    overlap_samples: int
    gt_valid: np.ndarray | None = None  # the lab file's gt_valid on the recorded time base, if it had one

    @property
    def lag_s(self) -> float:
        """Lab time of recorded sample 0 (both at 100 Hz)."""
        return self.lag_samples * channels.SAMPLE_PERIOD_S


def _zscore(x: np.ndarray) -> np.ndarray:
    x = np.nan_to_num(np.asarray(x, dtype=np.float64))
    sd = x.std()
    return (x - x.mean()) / sd if sd > 0 else x * 0.0


def align_ground_truth(
    recorded_gyro_dps: np.ndarray,
    lab_gyro_dps: np.ndarray,
    lab_moment: np.ndarray,
    lab_stance: np.ndarray,
    lab_gt_valid: np.ndarray | None = None,
) -> Alignment:
    """Align a lab trial to the recording by cross-correlating the shank sagittal gyro (both 100 Hz).

    The lab file's moment, stance and (if given) ``gt_valid`` are carried onto the recorded time base.
    The gyro is an input, valid everywhere, so samples off the force plates still help the alignment.
    """
    a, b = _zscore(recorded_gyro_dps), _zscore(lab_gyro_dps)
    n_rec, n_lab = len(a), len(b)
    xcorr = signal.correlate(b, a, mode="full", method="fft")
    lags = signal.correlation_lags(n_lab, n_rec, mode="full")
    # Normalize by the overlap length so short overlaps at the edges do not win.
    overlap = (np.minimum(n_rec, n_lab - lags) - np.maximum(0, -lags)).astype(np.float64)
    min_overlap = MIN_OVERLAP_S * channels.SAMPLE_RATE_HZ
    score = np.where(overlap >= min_overlap, xcorr / np.maximum(overlap, 1.0), -np.inf)
    best = int(np.argmax(score))
    if not np.isfinite(score[best]):
        raise ReviewError(f"recording and lab file overlap by less than {MIN_OVERLAP_S:g} s; cannot align")
    lag = int(lags[best])
    rec_idx = np.arange(n_rec)
    lab_idx = rec_idx + lag
    inside = (lab_idx >= 0) & (lab_idx < n_lab)

    def on_recording(lab_values: np.ndarray) -> np.ndarray:
        out = np.full(n_rec, np.nan)
        out[inside] = np.asarray(lab_values, dtype=np.float64)[lab_idx[inside]]
        return out

    corr = float(np.corrcoef(a[inside], b[lab_idx[inside]])[0, 1]) if inside.sum() > 2 else 0.0
    valid = None if lab_gt_valid is None else on_recording(lab_gt_valid)
    return Alignment(lag, corr, on_recording(lab_moment), on_recording(lab_stance), int(inside.sum()), valid)


class UploadTooLargeError(ReviewError):
    """An upload, once decompressed, is larger than the server accepts (HTTP 413)."""


GZIP_MAGIC = b"\x1f\x8b"
_INFLATE_STEP_BYTES = 1 << 20


def write_upload(content: bytes, filename: str, max_bytes: int, out: BinaryIO) -> None:
    """Write the upload's bytes to ``out``, gunzipped when they are gzip (by content, whatever the name says).

    Decompression streams in 1 MiB steps straight to ``out`` and stops as soon as the output passes
    ``max_bytes``, so a small "zip bomb" is refused without ever being inflated in full or held in
    memory. A plain file is checked against the same limit.
    """
    if not content.startswith(GZIP_MAGIC):
        if len(content) > max_bytes:
            raise UploadTooLargeError(f"{filename}: {len(content)} bytes, more than the {max_bytes}-byte limit")
        out.write(content)
        return
    written = 0
    data = content
    try:
        while data:  # one pass per gzip member (concatenated members are valid gzip)
            inflater = zlib.decompressobj(wbits=16 + zlib.MAX_WBITS)
            chunk = inflater.decompress(data, _INFLATE_STEP_BYTES)
            while True:
                written += len(chunk)
                if written > max_bytes:
                    raise UploadTooLargeError(
                        f"{filename}: decompresses to more than the {max_bytes}-byte limit for uploads"
                    )
                out.write(chunk)
                if inflater.eof or not (inflater.unconsumed_tail or chunk):
                    break
                chunk = inflater.decompress(inflater.unconsumed_tail, _INFLATE_STEP_BYTES)
            if not inflater.eof:
                raise ReviewError(f"{filename}: the gzip stream is truncated")
            data = inflater.unused_data.lstrip(b"\x00")
    except zlib.error as exc:
        raise ReviewError(f"{filename}: not a valid gzip file ({exc})") from exc


def read_lab_trial(content: bytes, filename: str, max_bytes: int) -> Any:
    """Parse an uploaded trial file strictly with DATA's reader (``TrialFormatError`` names row/column).

    Gzip content is inflated first (at most ``max_bytes``, see :func:`write_upload`); errors name
    ``filename``, not the temporary file the reader saw.
    """
    import csv

    from estimator.trial import TrialFormatError, read_trial

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "upload.csv"
        with open(path, "wb") as fh:
            write_upload(content, filename, max_bytes, fh)
        try:
            return read_trial(path)
        except TrialFormatError as exc:
            raise ReviewError(str(exc).replace(str(path), filename)) from exc
        except (csv.Error, UnicodeDecodeError, EOFError, OSError) as exc:
            # csv.Error: e.g. a header field beyond the csv module's 128 KiB field limit.
            raise ReviewError(f"{filename}: not a readable CSV trial file ({exc})") from exc


def add_ground_truth(
    db: OrmSession, session: Session, filename: str, content: bytes, username: str, max_bytes: int
) -> Alignment:
    """Align an uploaded lab trial (CSV or gzip, at most ``max_bytes`` decompressed) and store it."""
    rec = load_recording(db, session.id)
    if rec.n_samples == 0:
        raise ReviewError(f"session {session.id} has no recorded data to align to")
    lab = read_lab_trial(content, filename, max_bytes)
    lab_valid = lab[channels.GT_VALID].to_numpy() if channels.GT_VALID in lab.columns else None
    alignment = align_ground_truth(
        rec[ALIGN_CHANNEL],
        lab[ALIGN_CHANNEL].to_numpy(),
        lab[channels.MOMENT].to_numpy(),
        lab[channels.STANCE].to_numpy(),
        lab_valid,
    )
    if alignment.correlation < MIN_ALIGN_CORRELATION:
        raise ReviewError(
            f"{filename}: best alignment correlates only {alignment.correlation:.2f} with the recording's "
            f"{ALIGN_CHANNEL} (need ≥ {MIN_ALIGN_CORRELATION}); is it the same trial?"
        )
    db.add(
        GroundTruth(
            session_id=session.id,
            filename=filename[:255],
            lag_s=alignment.lag_s,
            correlation=alignment.correlation,
            uploaded_by=username,
            moment_nm_per_kg=_pack(alignment.moment_nm_per_kg),
            stance=_pack(alignment.stance),
            gt_valid=None if alignment.gt_valid is None else _pack(alignment.gt_valid),
        )
    )
    db.flush()
    return alignment


# ----- documentation, audit sentences and the clinical PDF -------------------------------------------


@dataclass(frozen=True)
class Documentation:
    """A session's documentation rows, oldest first."""

    notes: list[SessionNote]
    ratings: list[SessionRating]
    adverse_events: list[AdverseEvent]
    sign_off: SessionSignOff | None


def documentation_rows(db: OrmSession, model: Any, session_id: int) -> list[Any]:
    """Notes, ratings or adverse events (``model``) of a session, oldest first."""
    return list(db.scalars(select(model).where(model.session_id == session_id).order_by(model.at, model.id)))


def sign_off_of(db: OrmSession, session_id: int) -> SessionSignOff | None:
    return db.scalar(select(SessionSignOff).where(SessionSignOff.session_id == session_id))


def session_documentation(db: OrmSession, session_id: int) -> Documentation:
    return Documentation(
        documentation_rows(db, SessionNote, session_id),
        documentation_rows(db, SessionRating, session_id),
        documentation_rows(db, AdverseEvent, session_id),
        sign_off_of(db, session_id),
    )


def _clock(at: datetime) -> str:
    return f"{at:%H:%M:%S} UTC"


def _percent(value: str | None) -> str:
    """A stored gain fraction (JSON text) as "20 %"."""
    try:
        return f"{float(json.loads(value or 'null')) * 100:.0f} %"
    except (TypeError, ValueError):
        return str(value)


def _json_field(value: str | None, key: str) -> Any:
    try:
        data = json.loads(value or "null")
    except ValueError:
        return None
    return data.get(key) if isinstance(data, dict) else None


def _settings_text(value: str | None) -> str:
    """Assistance settings (JSON text) in words: "stance-aware profile with a 2 Nm swing floor,
    lower assistance when unsure after 3 strides"."""
    try:
        data = json.loads(value or "null")
    except ValueError:
        data = None
    if not isinstance(data, dict):
        return "unknown settings"
    profile = str(data.get("assistance_profile") or "proportional").replace("_", "-")
    parts = [f"{profile} profile"]
    if data.get("swing_df_floor_nm") is not None:
        parts[0] += f" with a {float(data['swing_df_floor_nm']):g} Nm swing floor"
    if data.get("lower_gain_when_unsure"):
        parts.append(f"lower assistance when unsure after {data.get('unsure_strides')} strides")
    else:
        parts.append("assistance not lowered when unsure")
    return ", ".join(parts)


def _changed_fields(value: str | None) -> str:
    """The names of the fields in a JSON object, in words ("gain fraction and notes")."""
    try:
        data = json.loads(value or "null")
    except ValueError:
        data = None
    names = [str(k).replace("_", " ") for k in data] if isinstance(data, dict) else []
    if not names:
        return "nothing"
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _scale(value: str | None) -> str:
    try:
        return f"{float(json.loads(value or 'null')) * 100:.0f} %"
    except (TypeError, ValueError):
        return str(value)


@dataclass(frozen=True)
class _Words:
    """The parts of an event its sentence is made of."""

    who: str  # the user, or "The server"
    at: str  # "12:04:31 UTC"
    old: str | None  # the stored (JSON) old and new values
    new: str | None
    because: str  # ": <message>", or "" without one
    username: str | None
    message: str


# One sentence per audit action written anywhere in server/ (tests/server/test_event_sentences.py
# checks that none is missing). Each gets (who, at, w.old, w.new, because, event).
_SENTENCES: dict[str, Callable[[_Words], str]] = {
    "gain": lambda w: f"{w.who} changed the gain from {_percent(w.old)} to {_percent(w.new)} of body mass at {w.at}",
    "gain_rejected": lambda w: (
        f"The loop refused {w.who}'s gain change from {_percent(w.old)} to {_percent(w.new)} of body mass at {w.at}{w.because}"
    ),
    "create": lambda w: (
        f"{w.who} created the session (participant {_json_field(w.new, 'participant')}, model "
        f"{_json_field(w.new, 'model_id')}, source {_json_field(w.new, 'source')}) at {w.at}"
    ),
    "assistance_settings": lambda w: f"Assistance settings at start: {_settings_text(w.new)}",
    "start": lambda w: f"{w.who} started the session at {w.at}",
    "stop": lambda w: f"{w.who} stopped the session at {w.at}",
    "estop": lambda w: (
        f"{w.who} pressed the e-stop at {w.at}{w.because}"
        if w.username
        else f"The server e-stopped the session at {w.at}{w.because}"
    ),
    "rearm": lambda w: f"{w.who} re-armed the assistance at {w.at}",
    "pause": lambda w: f"{w.who} paused the assistance at {w.at}",
    "resume": lambda w: f"{w.who} resumed the assistance at {w.at}",
    "control_acquire": lambda w: f"{w.who} took control of the session at {w.at}",
    "control_release": lambda w: f"{w.who} released control of the session at {w.at}",
    "completed": lambda w: f"The replayed trial ended at {w.at}",
    "interrupted": lambda w: f"The session was interrupted at {w.at}{w.because}",
    "loop_exited": lambda w: f"The control loop stopped unexpectedly at {w.at}{w.because}",
    "telemetry_gap": lambda w: f"Telemetry was lost before {w.at}{w.because}",
    "assist_scale": lambda w: (
        f"The assistance was {'lowered' if _float(w.new) < _float(w.old) else 'raised'} from {_scale(w.old)} to {_scale(w.new)} "
        f"of the gain at {w.at}{w.because}"
    ),
    "ground_truth_upload": lambda w: (
        f"{w.who} uploaded the lab ground truth {w.new} at {w.at}{' (' + w.message + ')' if w.message else ''}"
    ),
    "note_add": lambda w: f"{w.who} added a note at {w.at}",
    "addendum_add": lambda w: f"{w.who} added an addendum at {w.at}",
    "rating_add": lambda w: f"{w.who} recorded a comfort/exertion rating ({_json_field(w.new, 'point')}) at {w.at}",
    "adverse_event_add": lambda w: (
        f"{w.who} reported a {_json_field(w.new, 'severity')} adverse event "
        f"({str(_json_field(w.new, 'category')).replace('_', '-')}) at {w.at}"
    ),
    "sign_off": lambda w: f"{w.who} signed the session off at {w.at}",
    "participant_create": lambda w: f"{w.who} created participant {_json_field(w.new, 'code')} at {w.at}",
    "participant_update": lambda w: (
        f"{w.who} changed {_changed_fields(w.new)} of {w.message or 'a participant'} at {w.at}"
    ),
    "participant_delete": lambda w: f"{w.who} deleted participant {w.old} at {w.at}",
    "calibration_start": lambda w: (
        f"{w.who} started calibration job {_json_field(w.new, 'job')} for participant {_json_field(w.new, 'participant')} at {w.at}"
    ),
    "calibration_cancel": lambda w: f"{w.who} asked to cancel calibration job {_json_field(w.new, 'job')} at {w.at}",
    "calibration_done": lambda w: (
        f"Calibration job {_json_field(w.new, 'job')} made the personal model {_json_field(w.new, 'model_id')} at {w.at}"
    ),
    "calibration_failed": lambda w: f"Calibration job {_json_field(w.new, 'job')} failed at {w.at}{w.because}",
    "calibration_cancelled": lambda w: f"Calibration job {_json_field(w.new, 'job')} was cancelled at {w.at}",
    "login_lockout": lambda w: f"Sign-in was locked at {w.at} after {w.message or 'repeated failed logins'}",
}
EVENT_ACTIONS: frozenset[str] = frozenset(_SENTENCES)


def _float(value: str | None) -> float:
    try:
        return float(json.loads(value or "null"))
    except (TypeError, ValueError):
        return math.nan


def event_text(event: Event) -> str:
    """An audit or fault event as a sentence, e.g. "op1 changed the gain from 15 % to 20 % of body mass at 12:04:31 UTC"."""
    who = event.username or "The server"
    at = _clock(event.at)
    note = event.message
    because = f": {note}" if note else ""
    sentence = _SENTENCES.get(event.action)
    if sentence is not None:
        words = _Words(who, at, event.old_value, event.new_value, because, event.username, note or "")
        return sentence(words).rstrip(".") + "."
    if event.kind == "fault":  # the loop's fault codes (hardware.safety)
        return f"Fault {event.action} at {at}{because}."
    return f"{who}: {event.action.replace('_', ' ')} at {at}{because}."


def _stamp(at: datetime, session_time_s: float | None) -> str:
    return f"{at:%H:%M}" + ("" if session_time_s is None else f" (t = {session_time_s:.0f} s)")


def clinical_context(db: OrmSession, session: Session, report: dict[str, Any]) -> Any:
    """The printed report's header, gait measures and documentation (an :class:`estimator.report_plots.ClinicalContext`)."""
    from estimator.report_plots import ClinicalContext

    creator = db.get(User, session.created_by_id) if session.created_by_id is not None else None
    doc = session_documentation(db, session.id)
    measures = report.get("gait_measures")
    applied = (measures or {}).get("gain_applied_fraction_mean")
    when = session.started_at or session.created_at
    header = [
        ("Participant", session.participant.code),
        ("Date", f"{when:%Y-%m-%d %H:%M} UTC"),
        ("Clinician", creator.username if creator is not None else "—"),
        ("Body mass", f"{session.body_mass_kg:.1f} kg"),
        (
            "Gain (% body mass)",
            f"target {session.gain_fraction * 100:.0f} %, applied "
            + ("—" if applied is None else f"{applied * 100:.0f} %"),
        ),
        ("Model", session.model_id),
        (
            "Source",
            session.source
            + (f" at {session_speed_mps(session):.2f} m/s" if "speed_mps" in session.source_options else ""),
        ),
        ("Session", f"{session.id} ({session.status})"),
    ]
    faults = db.scalars(
        select(Event).where(Event.session_id == session.id, Event.kind == "fault").order_by(Event.at, Event.id)
    )
    sign_off = doc.sign_off
    return ClinicalContext(
        header=header,
        measures=measures,
        faults=[event_text(f) for f in faults],
        ratings=[
            f"{r.point} {_stamp(r.at, r.session_time_s)}: "
            + ", ".join(
                x
                for x in (
                    None if r.comfort_0_to_10 is None else f"comfort {r.comfort_0_to_10}/10",
                    None if r.borg_rpe_6_to_20 is None else f"Borg RPE {r.borg_rpe_6_to_20} (6-20)",
                )
                if x
            )
            + f" — {r.author}"
            for r in doc.ratings
        ],
        adverse_events=[
            f"{a.severity} {a.category.replace('_', '-')} {_stamp(a.at, a.session_time_s)}: {a.description} — {a.author}"
            for a in doc.adverse_events
        ],
        notes=[
            f"{_stamp(n.at, n.session_time_s)} {n.author}{' (addendum)' if n.kind == 'addendum' else ''}: {n.text}"
            for n in doc.notes
        ],
        sign_off=None
        if sign_off is None
        else f"Signed off by {sign_off.signed_by} at {sign_off.signed_at:%Y-%m-%d %H:%M} UTC"
        + (f": {sign_off.statement}" if sign_off.statement else ""),
    )


# ----- trends -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrendMeasure:
    """A measure plotted across sessions, with the smallest change that matters to a clinician.

    ``mcid`` is a published minimal clinically important difference where one exists
    (``source``), else a working threshold of this product (``source`` says so); the dashboard's
    y-range is at least ±``mcid`` around the data, so noise below it does not look like change."""

    label: str
    unit: str
    mcid: float
    source: str
    lower_bound: float | None = 0.0  # the axis never goes below this (None: unbounded)


TREND_MEASURES: dict[str, TrendMeasure] = {
    "speed_mps": TrendMeasure(
        "Walking speed",
        "m/s",
        0.10,
        "0.10 m/s: substantial meaningful change in gait speed (Perera et al. 2006; stroke: Bohannon & Glenney 2014)",
    ),
    "cadence_steps_per_min": TrendMeasure(
        "Cadence", "steps/min", 6.0, "working threshold (no published MCID): ~5 % of a 120 steps/min cadence"
    ),
    "stride_time_s_mean": TrendMeasure(
        "Stride time", "s", 0.10, "working threshold (no published MCID): ~8 % of a 1.3 s stride"
    ),
    "stride_time_cv_pct": TrendMeasure(
        "Stride-time variability (CV)", "%", 1.0, "working threshold (no published MCID)"
    ),
    "stance_pct_mean": TrendMeasure("Stance", "% of stride", 3.0, "working threshold (no published MCID)"),
    "walking_time_s": TrendMeasure("Walking time", "s", 60.0, "working threshold: one minute of walking"),
    "pf_timing_error_mean": TrendMeasure(
        "Plantarflexion peak timing error",
        "% gait cycle",
        2.0,
        "working threshold: the assistance timing resolution that matters (~2 % gait cycle)",
    ),
    "df_timing_error_mean": TrendMeasure(
        "Dorsiflexion peak timing error", "% gait cycle", 2.0, "working threshold (as PF timing)"
    ),
    "pf_magnitude_error_mean": TrendMeasure(
        "Plantarflexion peak magnitude error", "Nm/kg", 0.10, "working threshold: ~7 % of a 1.4 Nm/kg healthy peak"
    ),
    "est_pf_peak_mean": TrendMeasure(
        "Estimated plantarflexion peak", "Nm/kg", 0.10, "working threshold (as the magnitude error)"
    ),
}


def trend_axes(points: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per measure: label, unit, MCID (and its source) and a suggested y-range of the data ± MCID."""
    out: dict[str, dict[str, Any]] = {}
    for key, m in TREND_MEASURES.items():
        values = [p[key] for p in points if p.get(key) is not None]
        lo = hi = None
        if values:
            lo, hi = min(values) - m.mcid, max(values) + m.mcid
            if m.lower_bound is not None:
                lo = max(lo, m.lower_bound)
        out[key] = {"label": m.label, "unit": m.unit, "mcid": m.mcid, "mcid_source": m.source, "y_min": lo, "y_max": hi}
    return out


_TREND_WALK_FIELDS: tuple[str, ...] = (
    "speed_mps",
    "cadence_steps_per_min",
    "n_steps",
    "walking_time_s",
    "stride_time_s_mean",
    "stride_time_cv_pct",
    "stance_pct_mean",
)
_TREND_TIME_FIELDS: tuple[str, ...] = ("assisted_time_s", "paused_time_s", "faulted_time_s")


def participant_trends(db: OrmSession, participant_id: int) -> list[dict[str, Any]]:
    """Per-session summaries of one participant by date (the session's start, else its creation),
    oldest first: stride peaks and their errors (SQL aggregates, SQLite and PostgreSQL) and the
    gait measures of each recording."""
    stats = (
        select(
            Stride.session_id,
            func.count(Stride.id).label("n"),
            func.avg(Stride.est_pf_peak).label("est_pf"),
            func.avg(Stride.est_df_peak).label("est_df"),
            func.avg(Stride.gt_pf_peak).label("gt_pf"),
            func.avg(Stride.duration_s).label("dur"),
            # Strides without ground truth have NULL errors, which AVG skips.
            func.avg(func.abs(Stride.est_pf_peak - Stride.gt_pf_peak)).label("pf_err"),
            func.avg(func.abs(Stride.est_pf_timing - Stride.gt_pf_timing)).label("pf_t_err"),
            func.avg(func.abs(Stride.est_df_timing - Stride.gt_df_timing)).label("df_t_err"),
        )
        .group_by(Stride.session_id)
        .subquery()
    )
    rows = db.execute(
        select(
            Session,
            stats.c.n,
            stats.c.est_pf,
            stats.c.est_df,
            stats.c.gt_pf,
            stats.c.dur,
            stats.c.pf_err,
            stats.c.pf_t_err,
            stats.c.df_t_err,
        )
        .outerjoin(stats, stats.c.session_id == Session.id)
        .where(Session.participant_id == participant_id)
        .order_by(func.coalesce(Session.started_at, Session.created_at), Session.id)
    )

    def mean(value: Any) -> float | None:
        return None if value is None else float(value)

    out = []
    for session, n, est_pf, est_df, gt_pf, dur, pf_err, pf_t_err, df_t_err in rows:
        rec = load_recording(db, session.id)
        measures = recording_gait_measures(rec, session) if rec.n_samples else None
        walk = measures["walk"] if measures else {}
        out.append(
            {
                "session_id": session.id,
                "at": session.started_at or session.created_at,
                "started_at": session.started_at,
                "status": session.status,
                "gain_fraction": session.gain_fraction,
                "n_strides": int(n or 0),
                "est_pf_peak_mean": mean(est_pf),
                "est_df_peak_mean": mean(est_df),
                "gt_pf_peak_mean": mean(gt_pf),
                "stride_duration_s_mean": mean(dur),
                "pf_magnitude_error_mean": mean(pf_err),
                "pf_timing_error_mean": mean(pf_t_err),
                "df_timing_error_mean": mean(df_t_err),
                **{k: walk.get(k) for k in _TREND_WALK_FIELDS},
                **{k: (measures or {}).get(k) for k in _TREND_TIME_FIELDS},
            }
        )
    return out
