"""Body size in the simulator and the loop (estimator.runtime.body_size): a taller walker's moment per
kg is larger, and the loop refuses a height no person has."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hardware.rig import validate_config
from hardware.sim.participant import sample_profile
from hardware.sim.speed_schedule import constant_speed
from hardware.sim.walker import SimulatedWalker
from tests.helpers.hardware import make_config


def test_a_taller_simulated_walker_develops_more_moment_per_kg() -> None:
    profile = sample_profile("unimpaired", "U01", np.random.default_rng(4))
    peaks = []
    for height_m in (1.5, 1.8):
        walker = SimulatedWalker(
            dataclasses.replace(profile, height_m=height_m), constant_speed(1.2), seed=4, exo_active=False
        )
        peaks.append(walker.run(12.0)["ankle_moment_nm_per_kg"].max())
    assert peaks[1] / peaks[0] == pytest.approx(1.8 / 1.5, rel=0.05)


def test_the_loop_refuses_an_impossible_height() -> None:
    validate_config(make_config(height_m=1.7))
    validate_config(make_config(height_m=None))
    with pytest.raises(ValueError, match="height must be in"):
        validate_config(make_config(height_m=0.1))
