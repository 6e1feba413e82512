"""Trends across one participant's sessions: per-session summaries by date and how to plot each measure."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, SupportsFloat

from sqlalchemy import func, select
from sqlalchemy.orm import Session as OrmSession

from server.db.models import Session, Stride
from server.review.trend_measure_cache import session_trend_values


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


def trend_axes(points: list[dict[str, Any]]) -> dict[str, dict[str, str | float | None]]:
    """Per measure: label, unit, MCID (and its source) and a suggested y-range of the data ± MCID."""
    out: dict[str, dict[str, str | float | None]] = {}
    for key, m in TREND_MEASURES.items():
        values = [p[key] for p in points if p.get(key) is not None]
        lo = hi = None
        if values:
            lo, hi = min(values) - m.mcid, max(values) + m.mcid
            if m.lower_bound is not None:
                lo = max(lo, m.lower_bound)
        out[key] = {"label": m.label, "unit": m.unit, "mcid": m.mcid, "mcid_source": m.source, "y_min": lo, "y_max": hi}
    return out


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

    def mean(value: SupportsFloat | None) -> float | None:
        return None if value is None else float(value)

    out = []
    for session, n, est_pf, est_df, gt_pf, dur, pf_err, pf_t_err, df_t_err in rows:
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
                **session_trend_values(db, session),
            }
        )
    return out
