"""Fault injection: one test per fault of docs/safety.md.

Each test runs the loop armed with torque flowing, injects one fault, and checks on the bus that
the torque command is zero within 30 ms (3 ticks) of the moment the fault becomes detectable, that
no non-zero command follows, that the fault stays latched after the cause goes away, that it is
recorded with a timestamp, and that only Rearm releases it. The measured times go to
test-artifacts/fault_matrix.json.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import cast

import can
import pytest

from hardware import safety
from hardware.actuators.exostride import ExoStrideActuator
from hardware.channel import EStop, FaultCode, Rearm, SetGain
from hardware.mcu_sim import McuConfig
from tests.helpers.hardware import SimRig

LIMIT_S = 0.030
STALL_S = 0.035  # the loop thread descheduled for 35 ms between two ticks
MATRIX: dict[str, dict[str, str | float]] = {}


class FlakyBus(can.BusABC):
    """Wraps the host bus; the next ``failures`` sends raise like a full TX buffer."""

    def __init__(self, bus: can.BusABC, failures: int) -> None:
        super().__init__(channel=bus.channel_info)
        self._bus = bus
        self.failures = failures

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failures > 0:
            self.failures -= 1
            raise can.CanOperationError("Transmit buffer full")
        self._bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._bus.recv(timeout)


def mcu_link(r: SimRig) -> ExoStrideActuator:
    """The loop's actuator: the ExoStride MCU's host link in these tests."""
    return cast(ExoStrideActuator, r.loop.link)


def make_flaky(r: SimRig, failures: int) -> None:
    """Put a :class:`FlakyBus` between the loop and its bus; the rig shuts it down with its own buses."""
    flaky = FlakyBus(mcu_link(r).bus, failures)
    r.rig.buses.append(flaky)
    mcu_link(r).bus = flaky


@dataclass(frozen=True)
class Fault:
    code: FaultCode
    inject: Callable[[SimRig], None]
    clear: Callable[[SimRig], None]
    detection_delay_s: float = 0.0  # how long the fault takes to become detectable by design


def _source(kind: str) -> tuple[Callable[[SimRig], None], Callable[[SimRig], None]]:
    def inject(r: SimRig) -> None:
        r.source.fault = kind

    def clear(r: SimRig) -> None:
        r.source.fault = None

    return inject, clear


def _overrun(r: SimRig) -> None:
    def slow_once() -> None:
        r.clock.advance(0.015)
        r.source.on_read = None

    r.source.on_read = slow_once


def _mcu_heartbeat_loss(r: SimRig) -> None:
    mcu_link(r).heartbeat_enabled = False


def _flaky(r: SimRig) -> None:
    make_flaky(r, failures=1)


def _estop(reason: str) -> Callable[[SimRig], None]:
    def inject(r: SimRig) -> None:
        r.loop.handle(EStop(reason))

    return inject


def _noop(r: SimRig) -> None:
    pass


FAULTS: dict[str, Fault] = {
    "imu_stale": Fault(FaultCode.SENSOR_STALE, *_source("stale"), detection_delay_s=0.0),
    "imu_nan": Fault(FaultCode.SENSOR_NAN, *_source("nan")),
    "imu_out_of_range": Fault(FaultCode.SENSOR_OUT_OF_RANGE, *_source("out_of_range")),
    "sensor_read_error": Fault(FaultCode.SENSOR_ERROR, *_source("error")),
    "estimator_nan": Fault(
        FaultCode.ESTIMATE_NAN,
        lambda r: setattr(r.estimator, "emit", math.nan),
        lambda r: setattr(r.estimator, "emit", None),
    ),
    "estimator_out_of_range": Fault(
        FaultCode.ESTIMATE_OUT_OF_RANGE,
        lambda r: setattr(r.estimator, "emit", 25.0),
        lambda r: setattr(r.estimator, "emit", None),
    ),
    "loop_overrun": Fault(FaultCode.LOOP_OVERRUN, _overrun, _noop),
    "scheduling_stall": Fault(
        FaultCode.LOOP_OVERRUN, lambda r: r.clock.advance(STALL_S), _noop, detection_delay_s=STALL_S
    ),
    "can_send_failure": Fault(FaultCode.CAN_SEND_FAILED, _flaky, _noop),
    "can_bus_error": Fault(
        FaultCode.CAN_BUS_ERROR, lambda r: mcu_link(r).listener.on_error(can.CanOperationError("bus-off")), _noop
    ),
    "mcu_silence": Fault(
        FaultCode.MCU_TIMEOUT, lambda r: setattr(r.mcu, "hung", True), lambda r: setattr(r.mcu, "hung", False)
    ),
    "mcu_fault_bit": Fault(
        FaultCode.MCU_FAULT,
        lambda r: setattr(r.mcu, "load_cell_bias_nm", 60.0),
        lambda r: setattr(r.mcu, "load_cell_bias_nm", 0.0),
    ),
    "host_heartbeat_loss_at_mcu": Fault(
        FaultCode.MCU_FAULT,
        _mcu_heartbeat_loss,
        lambda r: setattr(mcu_link(r), "heartbeat_enabled", True),
        detection_delay_s=McuConfig().heartbeat_timeout_s,
    ),
    "estop": Fault(FaultCode.ESTOP, _estop("operator"), _noop),
    "dashboard_lost": Fault(FaultCode.DASHBOARD_LOST, _estop("dashboard_lost"), _noop),
}


@pytest.fixture(scope="module", autouse=True)
def _write_matrix(artifacts_dir: Path) -> Iterator[None]:
    yield
    path = artifacts_dir / "fault_matrix.json"
    previous = json.loads(path.read_text()) if path.is_file() else {}
    previous.update(MATRIX)
    path.write_text(json.dumps(previous, indent=2, sort_keys=True))


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_zeroes_torque_latches_and_is_recorded(sim_rig: SimRig, name: str) -> None:
    fault = FAULTS[name]
    sim_rig.start_armed(120)
    before = sim_rig.recorder.torque()[-1].signals["torque_cmd_nm"]
    assert before != 0.0, "torque must flow before the fault"
    t_inject = sim_rig.clock.now()
    sim_rig.run(1, before=lambda i: fault.inject(sim_rig))
    sim_rig.run(int(round(fault.detection_delay_s / 0.01)) + 5)

    record = next(r for r in sim_rig.loop.safety.history if r.code == fault.code)
    t_zero = sim_rig.recorder.first_zero_torque_after(t_inject)
    assert t_zero is not None
    since_detectable = t_zero - (t_inject + fault.detection_delay_s)
    assert since_detectable <= LIMIT_S + 1e-9, f"{name}: zero after {since_detectable * 1e3:.0f} ms"
    assert t_zero - record.time_s <= LIMIT_S + 1e-9
    assert not sim_rig.recorder.nonzero_after(t_zero)
    datetime.fromisoformat(record.wall_time_utc)
    MATRIX[name] = {
        "code": fault.code,
        "from_injection_ms": round((t_zero - t_inject) * 1e3, 1),
        "from_detectable_ms": round(since_detectable * 1e3, 1),
        "from_detection_ms": round((t_zero - record.time_s) * 1e3, 1),
    }

    # the cause goes away; the fault stays latched and torque stays zero until Rearm
    fault.clear(sim_rig)
    sim_rig.run(30)
    assert sim_rig.loop.state == "faulted"
    assert fault.code in {r.code for r in sim_rig.loop.safety.active}
    assert not sim_rig.recorder.nonzero_after(t_zero)
    assert sim_rig.loop.handle(Rearm()) is None
    sim_rig.run(100)
    assert sim_rig.loop.state == "armed", sim_rig.loop.safety.active
    assert sim_rig.recorder.nonzero_after(sim_rig.clock.now() - 0.3)


def test_persistent_can_send_failure_mcu_times_out(sim_rig: SimRig) -> None:
    """No frame gets out at all: the MCU's command timeout zeroes the actuator on its own."""
    sim_rig.start_armed(120)
    assert abs(sim_rig.mcu.actual_torque_nm) > 1.0
    make_flaky(sim_rig, failures=10**9)
    sim_rig.run(10)
    assert sim_rig.loop.safety.latched
    assert "fault_cmd_timeout" in sim_rig.mcu.faults
    assert abs(sim_rig.mcu.actual_torque_nm) < 0.2


def test_a_short_stall_is_a_deadline_miss_not_a_fault(sim_rig: SimRig) -> None:
    sim_rig.start_armed(80)
    misses = sim_rig.loop.timing.deadline_misses
    sim_rig.run(1, before=lambda i: sim_rig.clock.advance(0.015))
    sim_rig.run(5)
    assert sim_rig.loop.timing.deadline_misses == misses + 1
    assert not sim_rig.loop.safety.latched and sim_rig.loop.state == "armed"


def test_a_failed_send_uses_no_counter_value(sim_rig: SimRig) -> None:
    """The frame that failed never reached the MCU, so the next one carries its counter value."""
    sim_rig.start_armed(80)
    make_flaky(sim_rig, failures=1)
    sim_rig.run(5)
    counters = [int(f.signals["torque_counter"]) for f in sim_rig.recorder.torque()]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
    assert "fault_bad_counter" not in sim_rig.mcu.faults
    assert sim_rig.mcu.faults == {"fault_estop"}  # latched by the host's EStop frame, nothing else


def test_supervisor_records_each_code_once_per_latch_episode() -> None:
    supervisor = safety.SafetySupervisor()
    assert supervisor.fault(FaultCode.ESTOP, "operator", 1.0)
    assert not supervisor.fault(FaultCode.ESTOP, "again", 1.1)
    assert supervisor.fault(FaultCode.MCU_TIMEOUT, "silent", 1.2)
    assert [r.code for r in supervisor.take_new()] == [FaultCode.ESTOP, FaultCode.MCU_TIMEOUT]
    assert supervisor.take_new() == []
    cleared = supervisor.rearm()
    assert {r.code for r in cleared} == {FaultCode.ESTOP, FaultCode.MCU_TIMEOUT} and not supervisor.latched
    assert supervisor.fault(FaultCode.ESTOP, "second episode", 2.0)
    assert [r.time_s for r in supervisor.history] == [1.0, 1.2, 2.0]
    with pytest.raises(ValueError, match="unknown fault code"):
        supervisor.fault(cast(FaultCode, "gremlins"), "?", 3.0)  # a wrong code on purpose


def test_a_command_beyond_the_dbc_range_is_refused_on_the_wire(sim_rig: SimRig) -> None:
    """If the host's clamps were misconfigured, strict encoding refuses the frame and the loop faults."""
    from hardware.torque_command import TorqueLimits

    sim_rig.loop.commander.limits = TorqueLimits(participant_max_nm=200.0, device_limit_nm=200.0)
    sim_rig.start_armed(60)
    sim_rig.loop.commander.gain.rate_per_s = 100.0
    sim_rig.loop.handle(SetGain(1.0))
    sim_rig.estimator.emit = 0.9  # 1.0 x 70 kg x 0.9 = 63 Nm > 50 Nm DBC maximum
    sim_rig.run(40)
    assert FaultCode.CAN_SEND_FAILED in {r.code for r in sim_rig.loop.safety.history}
    assert max(abs(f.signals["torque_cmd_nm"]) for f in sim_rig.recorder.torque()) <= 50.0
    assert sim_rig.recorder.torque()[-1].signals["torque_cmd_nm"] == 0.0


def test_overrun_thresholds_stay_below_the_mcu_command_timeout() -> None:
    """The host may never leave the set-point unrefreshed as long as the MCU's own timeout."""
    assert safety.MAX_LOOP_STALL_S < McuConfig().command_timeout_s
    safety.SafetyLimits(max_lateness_s=0.045, max_compute_s=0.045)
    with pytest.raises(ValueError, match="max_lateness_s"):
        safety.SafetyLimits(max_lateness_s=0.06)
    with pytest.raises(ValueError, match="max_compute_s"):
        safety.SafetyLimits(max_compute_s=0.05)
    supervisor = safety.SafetySupervisor(safety.SafetyLimits(max_compute_s=0.02))
    assert supervisor.check_timing(0.015, 0.0, 1.0)
    assert not supervisor.check_timing(0.025, 0.0, 1.01) and supervisor.latched


@pytest.mark.parametrize("bad_nm", [math.nan, math.inf, -math.inf])
def test_a_non_finite_set_point_is_a_latched_fault_with_zero_torque(sim_rig: SimRig, bad_nm: float) -> None:
    """A NaN or infinite set-point reaching the CAN encoder is refused with a typed error that the
    loop turns into a latched fault and a 0 Nm frame, never an uncaught exception in the tick."""
    sim_rig.start_armed(120)
    assert sim_rig.recorder.torque()[-1].signals["torque_cmd_nm"] != 0.0
    t_inject = sim_rig.clock.now()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(sim_rig.loop.commander, "command_nm", lambda *_args: bad_nm)
        sim_rig.run(3)
    sim_rig.run(20)
    record = next(r for r in sim_rig.loop.safety.history if r.code == FaultCode.CAN_SEND_FAILED)
    assert "finite" in record.message and record.time_s <= t_inject + 0.01 + 1e-9
    assert sim_rig.loop.state == "faulted"
    t_zero = sim_rig.recorder.first_zero_torque_after(t_inject)
    assert t_zero is not None and t_zero - t_inject <= LIMIT_S + 1e-9
    assert not sim_rig.recorder.nonzero_after(t_zero)
