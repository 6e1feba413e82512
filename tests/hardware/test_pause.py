"""Pause assistance / Resume on the simulated clock: the gain ramps to zero at the usual rate, the
MCU is disarmed without a fault, Resume re-arms through the arm sequence and ramps back up; the
e-stop works while paused."""

from __future__ import annotations

import pytest

from hardware.can.codec import McuState
from hardware.channel import EStop, LoopState, Pause, Rearm, Resume, SetGain
from hardware.torque_command import GAIN_RAMP_PER_S
from tests.helpers.hardware import SimRig, immediate_ack

TARGET = 0.3  # make_config's gain fraction
RAMP_TICKS = round(TARGET / GAIN_RAMP_PER_S / 0.01)  # 0.3 at 0.1 /s: 3 s


def _armed_at_target(sim_rig: SimRig) -> None:
    sim_rig.start_armed(RAMP_TICKS + 100)
    assert sim_rig.loop.commander.gain.applied == pytest.approx(TARGET)


def test_pause_ramps_to_zero_then_disarms_without_a_fault(sim_rig: SimRig) -> None:
    _armed_at_target(sim_rig)
    ack = sim_rig.loop.handle(Pause())
    assert ack is not None and ack.ok and ack.state == LoopState.ARMED and sim_rig.loop.pausing
    half = sim_rig.run(RAMP_TICKS // 2)
    assert sim_rig.loop.state == LoopState.ARMED, "the ramp down takes as long as the ramp up"
    assert sim_rig.loop.commander.gain.applied == pytest.approx(TARGET / 2, abs=0.02)
    assert any(r.command_nm != 0.0 for r in half[-10:]), "torque still flows during the ramp down"
    sim_rig.run(RAMP_TICKS // 2 + 5)
    assert sim_rig.loop.state == LoopState.PAUSED and not sim_rig.loop.pausing
    assert not sim_rig.loop.safety.history, "a pause is not a fault"
    assert sim_rig.loop.gain_target == TARGET, "the operator's target is kept"
    assert sim_rig.rig.mcu is not None and sim_rig.rig.mcu.state is McuState.DISARMED
    t_paused = sim_rig.clock.now()
    sim_rig.run(50)
    assert not sim_rig.recorder.nonzero_after(t_paused)


def test_resume_rearms_and_ramps_back_to_the_target(sim_rig: SimRig) -> None:
    _armed_at_target(sim_rig)
    sim_rig.loop.handle(Pause())
    sim_rig.run(RAMP_TICKS + 10)
    assert immediate_ack(sim_rig.loop, SetGain(0.2)).message.endswith("(applies on resume)")
    assert sim_rig.loop.commander.gain.applied == 0.0 and sim_rig.loop.gain_target == 0.2
    assert sim_rig.loop.handle(Resume()) is None, "acknowledged once the MCU confirms the arm sequence"
    sim_rig.run(3)
    ack = sim_rig.loop.take_ack()
    assert ack is not None and (ack.command, ack.ok, ack.state) == ("Resume", True, LoopState.ARMED)
    assert sim_rig.loop.commander.gain.applied < 0.05, "no torque step on resume"
    sim_rig.run(round(0.2 / GAIN_RAMP_PER_S / 0.01) + 10)
    assert sim_rig.loop.commander.gain.applied == pytest.approx(0.2)
    assert sim_rig.recorder.nonzero_after(sim_rig.clock.now() - 0.1)


def test_resume_during_the_ramp_down_ramps_back_up(sim_rig: SimRig) -> None:
    _armed_at_target(sim_rig)
    sim_rig.loop.handle(Pause())
    sim_rig.run(50)
    ack = sim_rig.loop.handle(Resume())
    assert ack is not None and ack.ok and not sim_rig.loop.pausing
    sim_rig.run(100)
    assert sim_rig.loop.state == LoopState.ARMED and sim_rig.loop.commander.gain.applied == pytest.approx(TARGET)


def test_estop_while_paused_faults_and_rearm_restores_the_target(sim_rig: SimRig) -> None:
    _armed_at_target(sim_rig)
    sim_rig.loop.handle(Pause())
    sim_rig.run(RAMP_TICKS + 10)
    assert immediate_ack(sim_rig.loop, EStop("operator")).ok
    sim_rig.run(2)
    assert sim_rig.loop.state == LoopState.FAULTED
    assert sim_rig.mcu.state is McuState.ESTOPPED
    resume = sim_rig.loop.handle(Resume())
    assert resume is not None and not resume.ok and "not paused" in resume.message
    assert sim_rig.loop.handle(Rearm()) is None
    sim_rig.run(RAMP_TICKS + 100)
    assert sim_rig.loop.state == LoopState.ARMED and sim_rig.loop.commander.gain.applied == pytest.approx(TARGET)


def test_pause_and_resume_refused_when_there_is_nothing_to_pause(sim_rig: SimRig) -> None:
    from hardware.channel import Start

    assert immediate_ack(sim_rig.loop, Start()).ok
    pause = sim_rig.loop.handle(Pause())
    assert pause is not None and not pause.ok and pause.message == "nothing to pause: assistance is disarmed"
    resume = sim_rig.loop.handle(Resume())
    assert resume is not None and not resume.ok and resume.message == "not paused: assistance is disarmed"
