"""Impossible jumps of a PiG segment frame (marker dropouts, axis flips): the samples on the wrong side become gaps.

A body segment in walking turns at under 1000 °/s and moves at under 6 m/s. A PiG frame that
turns faster than ``MAX_RATE_DPS`` or whose axis points jump faster than ``MAX_POINT_SPEED_MPS``
from one sample to the next was rebuilt from a misplaced or swapped marker: a derived gyro there
would read thousands of °/s (``MuscleLength/test.c3d``: 8,920 °/s). The jumps cut the recording
into pieces; the longest piece is right, and from it every other piece alternates wrong/right
(a flip goes in and comes back). The wrong pieces are returned, to be treated as gaps: short ones
are filled, long ones trimmed away (docs/data-format.md, "c3d": "Bad samples").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from estimator import virtual_imu

MAX_RATE_DPS: float = 2000.0
MAX_POINT_SPEED_MPS: float = 15.0
MM_PER_M: float = 1000.0


def impossible_steps(axis_points_mm: Sequence[np.ndarray], rate_hz: float) -> np.ndarray:
    """(n − 1,) bool: the step from sample i to i + 1 is impossible for this segment (O, A, L, P points).

    Steps touching a missing sample are not judged (gaps are handled as gaps).
    """
    origin, ant, lat, prox = (np.asarray(p, dtype=np.float64) for p in axis_points_mm)
    n = origin.shape[0]
    ok = np.all([np.isfinite(p).all(axis=1) for p in (origin, ant, lat, prox)], axis=0)
    bad = np.zeros(max(n - 1, 0), dtype=bool)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return bad
    rotation = virtual_imu.frame_from_axes(ant[idx] - origin[idx], lat[idx] - origin[idx], prox[idx] - origin[idx])
    consecutive = np.diff(idx) == 1
    step_deg = np.rad2deg((rotation[:-1].inv() * rotation[1:]).magnitude())
    jump_mm = np.max([np.linalg.norm(np.diff(p[idx], axis=0), axis=1) for p in (origin, ant, lat, prox)], axis=0)
    impossible = (step_deg * rate_hz > MAX_RATE_DPS) | (jump_mm / MM_PER_M * rate_hz > MAX_POINT_SPEED_MPS)
    bad[idx[:-1][consecutive & impossible]] = True
    return bad


def wrong_samples(steps: np.ndarray, n: int) -> np.ndarray:
    """(n,) bool: the pieces between impossible steps that lie an odd number of jumps from the longest piece."""
    cuts = np.flatnonzero(steps) + 1
    wrong = np.zeros(n, dtype=bool)
    if cuts.size == 0:
        return wrong
    bounds = np.concatenate([[0], cuts, [n]])
    lengths = np.diff(bounds)
    best = int(np.argmax(lengths))
    for k in range(lengths.size):
        if (k - best) % 2:
            wrong[bounds[k] : bounds[k + 1]] = True
    return wrong


def mask_wrong_pieces(axis_points_mm: list[np.ndarray], rate_hz: float) -> tuple[list[np.ndarray], int, int]:
    """The segment's points with the wrong pieces set to NaN, the number of impossible steps and of samples masked."""
    steps = impossible_steps(axis_points_mm, rate_hz)
    if not steps.any():
        return axis_points_mm, 0, 0
    wrong = wrong_samples(steps, axis_points_mm[0].shape[0])
    masked = []
    for points in axis_points_mm:
        copy = np.array(points, dtype=np.float64)
        copy[wrong] = np.nan
        masked.append(copy)
    return masked, int(steps.sum()), int(wrong.sum())
