"""The simulated participant (SIM's walker) streaming as a sensor source, closed-loop with the exo.

The exo torque the MCU measures is fed back into the walker as ``assist_torque_nm``: the simulated
participant gives up part of their own moment, the net ankle moment rises by the rest, and the
ankle plantarflexes (encoder, foot IMU), as ``hardware.sim.walker.SimulatedWalker.step`` describes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from estimator.runtime import channels
from estimator.runtime.leg_side import leg_side as checked_leg_side
from hardware.sim.participant import ParticipantProfile, sample_profile
from hardware.sim.speed_schedule import constant_speed
from hardware.sim.walker import SimulatedWalker
from hardware.sources.base import SensorSample, SensorSource


def sample_from_row(row: Mapping[str, float]) -> SensorSample:
    """A :class:`SensorSample` from one trial row (dict of ``channels.TRIAL_COLUMNS``)."""
    return SensorSample(
        time_s=float(row[channels.TIME]),
        imu27=np.fromiter((row[c] for c in channels.IMU_COLUMNS), dtype=np.float64, count=27),
        encoder_deg=float(row.get(channels.ENCODER, math.nan)),
        ground_truth_nm_per_kg=float(row.get(channels.MOMENT, math.nan)),
        stance=float(row.get(channels.STANCE, math.nan)),
        speed_mps=float(row.get(channels.SPEED, math.nan)),
        vertical_grf_n=float(row.get(channels.GRF, math.nan)),
    )


def simulated_profile(options: Mapping[str, str | int | float | bool], leg_side: str = "left") -> ParticipantProfile:
    """The walker ``source_options`` describe (its height and mass among the rest), instrumented on ``leg_side``."""
    unknown = set(options) - {"cohort", "participant_id", "seed", "speed_mps", "exo_active"}
    if unknown:
        raise ValueError(f"unknown simulated source option(s): {', '.join(sorted(unknown))}")
    cohort = str(options.get("cohort", "post_stroke"))
    if cohort not in channels.COHORTS:
        raise ValueError(f"cohort must be one of {channels.COHORTS}, got {cohort!r}")
    side = checked_leg_side(leg_side)
    if cohort == "unimpaired" and side == "right":
        raise ValueError(
            "the simulated unimpaired walker is instrumented on the left leg; a right leg needs cohort 'post_stroke'"
        )
    return sample_profile(
        cohort,
        str(options.get("participant_id", "SIM01")),
        np.random.default_rng(int(options.get("seed", 0))),
        paretic_side=side if cohort == "post_stroke" else None,
    )


class SimulatedSource(SensorSource):
    """Streams :class:`hardware.sim.walker.SimulatedWalker` rows; each read is one 10 ms step.

    A right-leg walker simulates the leg as worn and mirrors its rows into the left-leg convention
    itself (``hardware.sim.walker``), so they are never mirrored again."""

    rows_in_left_leg_convention = True

    def __init__(self, walker: SimulatedWalker, assist_torque_nm: Callable[[], float] = lambda: 0.0) -> None:
        self.walker = walker
        self._assist_torque_nm = assist_torque_nm

    @classmethod
    def from_options(
        cls,
        options: Mapping[str, str | int | float | bool],
        assist_torque_nm: Callable[[], float] = lambda: 0.0,
        leg_side: str = "left",
    ) -> SimulatedSource:
        """Build a walker from ``source_options``, instrumented on the ``leg_side`` leg (the
        participant's, ``LoopConfig.leg_side``).

        Keys: ``cohort`` ("post_stroke"), ``participant_id`` ("SIM01"), ``seed`` (0),
        ``speed_mps`` (the profile's comfortable speed), ``exo_active`` (True).
        """
        profile = simulated_profile(options, leg_side)
        speed = float(options.get("speed_mps", profile.comfortable_speed_mps))
        walker = SimulatedWalker(
            profile,
            constant_speed(speed),
            seed=int(options.get("seed", 0)),
            exo_active=bool(options.get("exo_active", True)),
        )
        return cls(walker, assist_torque_nm)

    def read(self) -> SensorSample:
        return sample_from_row(self.walker.step(float(self._assist_torque_nm())))

    def prepare(self) -> bool:
        """Render a part of the walker's next stride ahead: a whole stride takes 3 ms on an idle
        core and up to 12 ms on a loaded one, too long for a 10 ms tick (docs/benchmarks.md)."""
        return self.walker.render_ahead()
