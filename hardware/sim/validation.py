"""Gait measures of a simulated (or any) trial, to check the simulator against the normative data.

Strides and peaks come from the report's own definitions (``estimator.runtime.gait_cycle``): heel strikes are
rising edges of ``stance``, the PF peak is the moment's maximum within stance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from estimator.data.dataset import Dataset
from estimator.data.normative import load_normative, normative_band
from estimator.data.trial import trial_id_of
from estimator.runtime import channels
from estimator.runtime.body_size import size_factor
from estimator.runtime.gait_cycle import normalize_strides, segment_strides, stride_peaks
from hardware.sim.participant import LEG_LENGTH_FRACTION_OF_HEIGHT

# Unimpaired trials are measured from this long after their midpoint (the ramp's start).
RAMP_MARGIN_S = 12.0


@dataclass(frozen=True)
class GaitSummary:
    """Means over the strides of one trial (or trial segment)."""

    n_strides: int
    stride_time_s: float
    stride_time_cv: float  # over all strides, speed changes included
    stance_fraction: float
    pf_peak_nm_per_kg: float
    pf_timing_pct: float
    band_coverage: float  # fraction of normative gait-cycle points where the mean moment is within ±1 SD
    mean_moment_nm_per_kg: np.ndarray  # on the normative pct grid
    # Stride-to-stride variability at a constant belt speed (NaN without a run of enough such strides):
    steady_stride_time_cv: float = float("nan")
    pf_peak_cv: float = float("nan")  # SD / mean of the strides' PF peaks
    pf_timing_sd_pct: float = float("nan")  # SD of the strides' PF peak timing (% GC)


# A run of strides at one belt speed needs this many strides to enter the steady-speed CV.
MIN_STEADY_RUN_STRIDES = 4


def steady_stride_time_cv(durations_s: np.ndarray, stride_speeds_mps: list[float | None]) -> float:
    """Stride-time CV within runs of consecutive strides at one constant belt speed, pooled over runs.

    A stride whose belt speed changed during it (``None``) ends a run. Each run contributes its
    squared deviations from its own mean relative to that mean (pooled variance, ``n − 1`` weights),
    so that speed changes between runs do not count as stride-to-stride variability, as gait studies
    measure it at one speed. NaN when no run has :data:`MIN_STEADY_RUN_STRIDES` strides.
    """
    runs: list[list[float]] = []
    previous: float | None = None
    for duration, speed in zip(durations_s.tolist(), stride_speeds_mps, strict=True):
        if speed is None:
            previous = None
            continue
        if previous is None or abs(speed - previous) > 1e-6:
            runs.append([])
        runs[-1].append(duration)
        previous = speed
    kept = [np.asarray(r) for r in runs if len(r) >= MIN_STEADY_RUN_STRIDES]
    if not kept:
        return float("nan")
    squares = sum(float(np.sum((r / r.mean() - 1.0) ** 2)) for r in kept)
    return float(np.sqrt(squares / sum(len(r) - 1 for r in kept)))


def summarize_gait(
    frame: pd.DataFrame, leg_length_m: float, speed_mps: float | None = None, height_m: float | None = None
) -> GaitSummary:
    """Stride statistics of ``frame`` and its mean moment against the normative band at ``speed_mps``.

    ``speed_mps`` defaults to the mean treadmill speed of the frame. Given ``height_m`` the band is
    scaled to the walker's size, as the simulator scales the moment (estimator.runtime.body_size).
    """
    time_s = frame[channels.TIME].to_numpy()
    stance = frame[channels.STANCE].to_numpy()
    moment = frame[channels.MOMENT].to_numpy()
    strides, _ = segment_strides(time_s, stance)
    if len(strides) < 2:
        raise ValueError(f"need at least 2 complete strides to summarize gait, found {len(strides)}")
    durations = np.array([s.duration_s for s in strides])
    stance_fraction = np.array([stance[s.start : s.end].mean() for s in strides])
    peaks = [stride_peaks(moment, stance, s.start, s.end) for s in strides]
    # Normalized at 1 % steps, compared at the normative 2 % steps.
    curves = normalize_strides(moment, strides, points=101)[:, :: int(load_normative().pct[1])]
    mean_curve = curves.mean(axis=0)
    speed = float(frame[channels.SPEED].mean()) if speed_mps is None else speed_mps
    _, band_mean, band_sd = normative_band("ankle_plantarflexor_moment", speed, leg_length_m)
    if height_m is not None:
        band_mean, band_sd = band_mean * size_factor(height_m), band_sd * size_factor(height_m)
    inside = np.abs(mean_curve - band_mean) <= band_sd
    belt = frame[channels.SPEED].to_numpy()
    stride_speeds = [float(belt[s.start]) if np.ptp(belt[s.start : s.end + 1]) < 1e-6 else None for s in strides]
    pf_peaks = np.array([p.pf_peak for p in peaks])
    pf_timings = np.array([p.pf_timing for p in peaks])
    return GaitSummary(
        n_strides=len(strides),
        stride_time_s=float(durations.mean()),
        stride_time_cv=float(durations.std() / durations.mean()),
        stance_fraction=float(stance_fraction.mean()),
        pf_peak_nm_per_kg=float(np.mean([p.pf_peak for p in peaks])),
        pf_timing_pct=float(np.mean([p.pf_timing for p in peaks])),
        band_coverage=float(inside.mean()),
        mean_moment_nm_per_kg=mean_curve,
        steady_stride_time_cv=steady_stride_time_cv(durations, stride_speeds),
        pf_peak_cv=float(np.nanstd(pf_peaks) / np.nanmean(pf_peaks)),
        pf_timing_sd_pct=float(np.nanstd(pf_timings)),
    )


def validate_dataset(dataset_dir: str | Path) -> dict[str, pd.DataFrame]:
    """The realism figures of a simulated cohort (``docs/simulator.md``), per cohort and speed.

    Unimpaired trials are measured on their second half (after the ramp, at the target speed);
    post-stroke trials whole, on the recorded moment (exo torque included) and on the biological
    moment (recorded minus ``assist_torque_nm / body_mass_kg``).
    """
    dataset = Dataset(dataset_dir)
    rows: list[dict[str, object]] = []
    for p in dataset.participants:
        leg_length_m = LEG_LENGTH_FRACTION_OF_HEIGHT * p.height_m
        for path in dataset.trial_paths(p.participant_id):
            frame = dataset.read_trial(p.participant_id, trial_id_of(path))
            if p.cohort == "unimpaired":
                frame = frame.iloc[len(frame) // 2 + int(RAMP_MARGIN_S * channels.SAMPLE_RATE_HZ) :]
            summary = summarize_gait(frame, leg_length_m, height_m=p.height_m)
            row: dict[str, object] = {
                "participant_id": p.participant_id,
                "cohort": p.cohort,
                "speed_mps": round(float(frame[channels.SPEED].iloc[-1]), 3),
                "n_strides": summary.n_strides,
                "stride_time_s": summary.stride_time_s,
                "stride_time_cv": summary.stride_time_cv,
                "steady_stride_time_cv": summary.steady_stride_time_cv,
                "pf_peak_cv": summary.pf_peak_cv,
                "pf_timing_sd_pct": summary.pf_timing_sd_pct,
                "stance_fraction": summary.stance_fraction,
                "pf_peak_nm_per_kg": summary.pf_peak_nm_per_kg,
                "pf_timing_pct": summary.pf_timing_pct,
                "band_coverage": summary.band_coverage,
            }
            if p.cohort == "post_stroke":
                biological = frame.copy()
                biological[channels.MOMENT] -= frame[channels.ASSIST] / p.body_mass_kg
                row["biological_pf_peak_nm_per_kg"] = summarize_gait(
                    biological, leg_length_m, height_m=p.height_m
                ).pf_peak_nm_per_kg
            rows.append(row)
    table = pd.DataFrame(rows)
    numeric = [c for c in table.columns if c not in ("participant_id", "cohort")]
    by_speed = table.groupby(["cohort", "speed_mps"])[numeric[1:]].mean().round(3)
    by_cohort = table.groupby("cohort")[numeric].agg(["mean", "min", "max"]).round(3)
    return {"trials": table, "by_speed": by_speed, "by_cohort": by_cohort}


def phase_template_r2(dataset_dir: str | Path, cohort: str = "post_stroke") -> dict[str, float]:
    """R² of the oracle phase template, leave one participant out, per participant of ``cohort``.

    The template is the other participants' mean moment curve over the gait cycle; it is read at each
    sample's true gait phase (from the GRF stance flag's heel strikes, over complete strides). A model
    that only knows the phase can do no better, so a simulator whose moment follows the motion must
    leave this clearly below what a motion-reading model reaches.
    """
    if cohort not in channels.COHORTS:
        raise ValueError(f"cohort must be one of {', '.join(channels.COHORTS)}, got {cohort!r}")
    dataset = Dataset(dataset_dir)
    strides_by_participant: dict[str, list[tuple[np.ndarray, list]]] = {}
    for p in dataset.participants:
        if p.cohort != cohort:
            continue
        trials = []
        for path in dataset.trial_paths(p.participant_id):
            frame = dataset.read_trial(p.participant_id, trial_id_of(path))
            strides, _ = segment_strides(frame[channels.TIME].to_numpy(), frame[channels.STANCE].to_numpy())
            if strides:
                trials.append((frame[channels.MOMENT].to_numpy(), strides))
        strides_by_participant[p.participant_id] = trials
    if len(strides_by_participant) < 2:
        raise ValueError(
            f"need at least 2 {cohort} participants with complete strides, found {len(strides_by_participant)}"
        )
    points = 101
    curves = {
        pid: np.concatenate([normalize_strides(moment, strides, points=points) for moment, strides in trials])
        for pid, trials in strides_by_participant.items()
        if trials
    }
    r2: dict[str, float] = {}
    for pid, trials in strides_by_participant.items():
        others = [c for other, c in curves.items() if other != pid]
        if not trials or not others:
            continue
        template = np.concatenate(others).mean(axis=0)
        truth, predicted = [], []
        for moment, strides in trials:
            for stride in strides:
                n = stride.end - stride.start
                predicted.append(np.interp(np.arange(n) / n * (points - 1), np.arange(points), template))
                truth.append(moment[stride.start : stride.end])
        y, y_hat = np.concatenate(truth), np.concatenate(predicted)
        r2[pid] = float(1.0 - np.sum((y - y_hat) ** 2) / np.sum((y - y.mean()) ** 2))
    return r2


def main(argv: list[str] | None = None) -> int:
    """``python -m hardware.sim.validation DATASET``: print the realism figures of a simulated cohort."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m hardware.sim.validation DATASET_DIR", file=sys.stderr)
        return 2
    figures = validate_dataset(args[0])
    with pd.option_context("display.width", 200, "display.max_columns", 40):
        print(figures["by_speed"].to_string())
        print()
        print(figures["by_cohort"].T.to_string())
    oracle = phase_template_r2(args[0])
    print()
    print("oracle phase template R² (post-stroke, leave one participant out):")
    print(
        ", ".join(f"{pid} {value:.3f}" for pid, value in oracle.items())
        + f"; mean {np.mean(list(oracle.values())):.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
