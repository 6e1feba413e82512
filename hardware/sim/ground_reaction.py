"""Vertical ground reaction force of the instrumented leg: the double hump of walking, zero in swing.

Shape over stance (``stance_phase`` 0 → 1): a smooth rise and fall times a plateau of about 0.8 body
weight with a loading peak near 25 % and a push-off peak near 75 % of stance. Both peaks grow with
speed (about 1.0 BW at 0.6 m/s, 1.15 BW at 1.4 m/s); the push-off peak follows the stride's
plantarflexor effort, so a weak push-off flattens it, as in hemiparetic gait.
"""

from __future__ import annotations

import numpy as np


def vertical_grf_n(
    stance_phase: np.ndarray, body_weight_n: float, speed_mps: float, push_off_scale: float = 1.0
) -> np.ndarray:
    """Vertical GRF (N) at ``stance_phase`` in [0, 1]; 0 outside stance."""
    s = np.asarray(stance_phase, dtype=np.float64)
    inside = (s >= 0.0) & (s <= 1.0)
    s = np.clip(s, 0.0, 1.0)
    peak = 0.36 + 0.2 * np.clip(speed_mps - 0.6, -0.3, 1.0)
    envelope = np.sin(np.pi * s) ** 0.45
    shape = (
        0.78 + peak * np.exp(-(((s - 0.24) / 0.11) ** 2)) + peak * push_off_scale * np.exp(-(((s - 0.76) / 0.11) ** 2))
    )
    return np.where(inside, body_weight_n * envelope * shape, 0.0)


def fore_aft_grf_n(
    stance_phase: np.ndarray, body_weight_n: float, speed_mps: float, push_off_scale: float = 1.0
) -> np.ndarray:
    """Anterior-posterior GRF (N, forward positive) at ``stance_phase``: braking then propulsion, 0 in swing.

    Braking peaks near 15 % and propulsion near 85 % of stance, each about 0.09 BW at 0.6 m/s and
    0.2 BW at 1.4 m/s; propulsion follows the stride's push-off.
    """
    s = np.asarray(stance_phase, dtype=np.float64)
    inside = (s >= 0.0) & (s <= 1.0)
    s = np.clip(s, 0.0, 1.0)
    peak = 0.09 + 0.13 * np.clip(speed_mps - 0.6, -0.3, 1.0)
    envelope = np.sin(np.pi * s)
    shape = -peak * np.exp(-(((s - 0.18) / 0.12) ** 2)) + peak * push_off_scale * np.exp(-(((s - 0.80) / 0.10) ** 2))
    return np.where(inside, body_weight_n * envelope * shape / 0.6, 0.0)
