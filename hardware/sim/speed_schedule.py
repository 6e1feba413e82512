"""Treadmill speed over time: callables ``t_s -> speed_mps`` that a simulated walker follows."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import numpy as np

SpeedSchedule = Callable[[float], float]

MAX_TREADMILL_SPEED_MPS = 3.0


def _check_speed(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or not 0.1 <= value <= MAX_TREADMILL_SPEED_MPS:
        raise ValueError(
            f"{name} must be a walking speed between 0.1 and {MAX_TREADMILL_SPEED_MPS:g} m/s, got {value!r}"
        )
    return value


def constant_speed(speed_mps: float) -> SpeedSchedule:
    """The belt runs at ``speed_mps`` throughout."""
    v = _check_speed("speed_mps", speed_mps)

    def schedule(t_s: float) -> float:
        return v

    return schedule


def ramp_schedule(v0_mps: float, v1_mps: float, t_switch_s: float, ramp_s: float) -> SpeedSchedule:
    """``v0`` until ``t_switch_s``, then a linear ramp over ``ramp_s`` seconds to ``v1``, held after."""
    v0 = _check_speed("v0_mps", v0_mps)
    v1 = _check_speed("v1_mps", v1_mps)
    if not math.isfinite(t_switch_s) or t_switch_s < 0.0:
        raise ValueError(f"t_switch_s must be >= 0 s, got {t_switch_s!r}")
    if not math.isfinite(ramp_s) or ramp_s < 0.0:
        raise ValueError(f"ramp_s must be >= 0 s, got {ramp_s!r}")

    def schedule(t_s: float) -> float:
        if t_s <= t_switch_s:
            return v0
        if ramp_s == 0.0 or t_s >= t_switch_s + ramp_s:
            return v1
        return v0 + (v1 - v0) * (t_s - t_switch_s) / ramp_s

    return schedule


def piecewise_schedule(times_s: Sequence[float], speeds_mps: Sequence[float]) -> SpeedSchedule:
    """Linear between the knots ``(times_s[i], speeds_mps[i])``, held before the first and after the last."""
    if len(times_s) != len(speeds_mps) or len(times_s) < 1:
        raise ValueError(f"need as many knot times as speeds (at least one), got {len(times_s)} and {len(speeds_mps)}")
    knots_s = [float(t) for t in times_s]
    if not all(math.isfinite(t) for t in knots_s) or any(b < a for a, b in itertools.pairwise(knots_s)):
        raise ValueError(f"knot times must be finite and non-decreasing, got {knots_s!r}")
    speeds = [_check_speed(f"speeds_mps[{i}]", v) for i, v in enumerate(speeds_mps)]

    def schedule(t_s: float) -> float:
        return float(np.interp(t_s, knots_s, speeds))

    return schedule
