"""Issue 2 "What must hold": the simulated participants against the normative data and each other."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.sim.assistance import PhaseBasedAssist
from hardware.sim.cohort import post_stroke_speeds, sample_participants
from hardware.sim.validation import GaitSummary, steady_stride_time_cv, summarize_gait
from hardware.sim.walker import SimulatedWalker, constant_speed

SECONDS = 40.0


@pytest.fixture(scope="module")
def cohort():
    return sample_participants(seed=0)


@pytest.fixture(scope="module")
def unimpaired_at_1_2(cohort) -> list[GaitSummary]:
    return [
        summarize_gait(
            SimulatedWalker(p, constant_speed(1.2), seed=i, exo_active=False).run(SECONDS),
            p.leg_length_m,
            height_m=p.height_m,
        )
        for i, p in enumerate(cohort)
        if p.cohort == "unimpaired"
    ]


@pytest.fixture(scope="module")
def post_stroke_assisted(cohort) -> list[GaitSummary]:
    summaries = []
    for i, p in enumerate(cohort):
        if p.cohort != "post_stroke":
            continue
        speed = post_stroke_speeds(p.comfortable_speed_mps)["comfortable"]
        assist = PhaseBasedAssist(p.body_mass_kg, speed, p.leg_length_m, np.random.default_rng(i))
        frame = SimulatedWalker(p, constant_speed(speed), seed=i, exo_active=True).run(SECONDS, assist=assist)
        summaries.append(summarize_gait(frame, p.leg_length_m, height_m=p.height_m))
    return summaries


def test_the_cohort_has_the_papers_participants(cohort) -> None:
    unimpaired = [p for p in cohort if p.cohort == "unimpaired"]
    stroke = [p for p in cohort if p.cohort == "post_stroke"]
    assert len(unimpaired) == 6 and [p.sex for p in unimpaired].count("male") == 4
    assert len(stroke) == 4 and sorted(p.paretic_side for p in stroke) == ["left", "left", "right", "right"]
    assert len({p.body_mass_kg for p in cohort}) == len(cohort)  # participants differ


def test_unimpaired_mean_moment_lies_in_the_normative_band(unimpaired_at_1_2) -> None:
    for s in unimpaired_at_1_2:
        assert s.band_coverage >= 0.90, s


def test_unimpaired_pf_peak_is_at_44_to_54_percent_of_the_cycle(unimpaired_at_1_2) -> None:
    for s in unimpaired_at_1_2:
        assert 44.0 <= s.pf_timing_pct <= 54.0
        assert 0.9 < s.pf_peak_nm_per_kg < 1.6


def test_unimpaired_stance_fraction_is_0_57_to_0_65(unimpaired_at_1_2) -> None:
    for s in unimpaired_at_1_2:
        assert 0.57 <= s.stance_fraction <= 0.65
        assert 0.9 < s.stride_time_s < 1.3  # about 55 strides per minute at 1.2 m/s


def test_post_stroke_walkers_push_off_less_with_more_variable_strides_at_lower_speeds(
    cohort, unimpaired_at_1_2, post_stroke_assisted
) -> None:
    able_pf = min(s.pf_peak_nm_per_kg for s in unimpaired_at_1_2)
    stroke_pf = max(s.pf_peak_nm_per_kg for s in post_stroke_assisted)  # exo torque included
    assert stroke_pf < able_pf
    able_cv = max(s.stride_time_cv for s in unimpaired_at_1_2)
    stroke_cv = np.median([s.stride_time_cv for s in post_stroke_assisted])
    assert stroke_cv > 1.5 * able_cv
    able_speeds = [p.comfortable_speed_mps for p in cohort if p.cohort == "unimpaired"]
    stroke_speeds = [p.comfortable_speed_mps for p in cohort if p.cohort == "post_stroke"]
    assert max(stroke_speeds) < min(able_speeds)
    assert all(
        0.5 <= v <= 0.8
        for p in cohort
        if p.cohort == "post_stroke"
        for v in post_stroke_speeds(p.comfortable_speed_mps).values()
    )


def test_post_stroke_strides_vary_about_twice_as_much_in_time_and_in_push_off(
    unimpaired_at_1_2, post_stroke_assisted
) -> None:
    """Stride-time CV at one speed: about 2 % unimpaired, 2-2.5 times that after stroke (docs/simulator.md)."""
    able_cv = np.array([s.steady_stride_time_cv for s in unimpaired_at_1_2])
    stroke_cv = np.array([s.steady_stride_time_cv for s in post_stroke_assisted])
    assert np.all((able_cv > 0.012) & (able_cv < 0.03)), able_cv
    assert stroke_cv.mean() > 1.8 * able_cv.mean(), (stroke_cv, able_cv)
    assert np.median(stroke_cv) > able_cv.max()
    # The moment's push-off peak varies more in size and in timing, stride to stride.
    able_pf_cv = np.mean([s.pf_peak_cv for s in unimpaired_at_1_2])
    stroke_pf_cv = np.mean([s.pf_peak_cv for s in post_stroke_assisted])
    assert stroke_pf_cv > 1.8 * able_pf_cv
    able_timing = np.mean([s.pf_timing_sd_pct for s in unimpaired_at_1_2])
    stroke_timing = np.mean([s.pf_timing_sd_pct for s in post_stroke_assisted])
    assert stroke_timing > 2.0 * able_timing


def test_steady_speed_cv_leaves_out_speed_changes_and_strides_during_them() -> None:
    fast = np.array([1.00, 1.02, 0.98, 1.00, 1.02, 0.98])
    slow = 1.4 * fast
    durations = np.concatenate([fast, [1.2], slow])
    speeds: list[float | None] = [1.2] * 6 + [None] + [0.6] * 6
    cv = steady_stride_time_cv(durations, speeds)
    assert cv == pytest.approx(np.std(fast, ddof=1) / fast.mean())
    assert durations.std() / durations.mean() > 5 * cv  # what the speed change does to a whole-trial CV
    assert np.isnan(steady_stride_time_cv(fast[:3], [1.2] * 3))  # no run long enough
