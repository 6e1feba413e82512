"""Fixtures of the real-time tests: a loop rig on the simulated clock (tests/helpers/hardware.py)."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

from hardware.can.codec import CanCodec
from hardware.loop import SimulatedClock
from hardware.rig import build_rig
from tests.helpers.hardware import BusRecorder, ScriptedEstimator, SimRig, SyntheticSource, make_config


@pytest.fixture
def sim_rig() -> Iterator[SimRig]:
    source, estimator, clock = SyntheticSource(), ScriptedEstimator(), SimulatedClock()
    rig = build_rig(make_config(), realtime=False, estimator=estimator, source=source, clock=clock)
    recorder = BusRecorder(can.Bus(interface="virtual", channel=rig.channel), CanCodec(), clock)
    yield SimRig(rig, source, estimator, clock, recorder)
    recorder.bus.shutdown()
    rig.close()
