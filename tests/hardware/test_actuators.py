"""The actuator drivers on their own (docs/actuators.md): frame layouts, transmission, clamps, watchdogs."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import can
import pytest

from hardware.actuators.ak_driver import AK_MODELS, AkMitActuator, load_ak_database
from hardware.actuators.ak_sim import SimulatedAk
from hardware.actuators.base import ActuatorName, Transmission
from hardware.actuators.factory import ACTUATOR_ENV, resolve_actuator
from hardware.actuators.moteus_driver import MODE_POSITION_TIMEOUT, MoteusActuator
from hardware.actuators.moteus_sim import SimulatedMoteus
from hardware.can.codec import McuState
from hardware.loop import SimulatedClock
from hardware.rig import validate_config
from tests.helpers.hardware import make_config

# The documented MIT-mode ranges (position rad, velocity rad/s, torque Nm at the output).
MIT_RANGES = {"AK80-9": (12.5, 50.0, 18.0), "AK10-9": (12.5, 50.0, 65.0)}


def mit_reference_pack(p: float, v: float, kp: float, kd: float, t: float, model: str) -> bytes:
    """The MIT-mode packing as the reference C code writes it (float → uint by truncation)."""
    p_max, v_max, t_max = MIT_RANGES[model]

    def f2u(x: float, low: float, high: float, bits: int) -> int:
        return int((x - low) * ((1 << bits) - 1) / (high - low))

    pi, vi = f2u(p, -p_max, p_max, 16), f2u(v, -v_max, v_max, 12)
    kpi, kdi, ti = f2u(kp, 0, 500, 12), f2u(kd, 0, 5, 12), f2u(t, -t_max, t_max, 12)
    return bytes(
        [
            pi >> 8,
            pi & 0xFF,
            vi >> 4,
            ((vi & 0xF) << 4) | (kpi >> 8),
            kpi & 0xFF,
            kdi >> 4,
            ((kdi & 0xF) << 4) | (ti >> 8),
            ti & 0xFF,
        ]
    )


def unpack_fields(data: bytes) -> tuple[int, int, int, int, int]:
    return (
        (data[0] << 8) | data[1],
        (data[2] << 4) | (data[3] >> 4),
        ((data[3] & 0xF) << 8) | data[4],
        (data[5] << 4) | (data[6] >> 4),
        ((data[6] & 0xF) << 8) | data[7],
    )


@pytest.mark.parametrize("model", list(AK_MODELS))
def test_the_dbc_packs_mit_mode_as_the_reference_does(model: str) -> None:
    db = load_ak_database()
    command = db.get_message_by_name(AK_MODELS[model].command)
    _, _, t_max = MIT_RANGES[model]
    assert command.get_signal_by_name("t_ff_nm").maximum == t_max
    for p, v, kp, kd, t in [
        (0.0, 0.0, 0.0, 0.0, 0.0),
        (3.0, -7.0, 120.0, 2.5, t_max / 2),
        (-12.5, 50.0, 500.0, 5.0, -t_max),
    ]:
        ours = unpack_fields(command.encode({"p_des_rad": p, "v_des_rad_s": v, "kp": kp, "kd": kd, "t_ff_nm": t}))
        ref = unpack_fields(mit_reference_pack(p, v, kp, kd, t, model))
        assert all(abs(a - b) <= 1 for a, b in zip(ours, ref, strict=True)), (ours, ref)  # rounding vs truncation


def test_transmission_maps_both_ways_and_refuses_nonsense() -> None:
    tr = Transmission(ratio=4.0, zero_offset_deg=10.0, sign=-1.0)
    assert tr.ankle_deg(tr.actuator_deg(17.0)) == pytest.approx(17.0)
    assert tr.ankle_nm(5.0) == -20.0 and tr.actuator_nm(-20.0) == 5.0
    with pytest.raises(ValueError, match="ratio"):
        Transmission(ratio=0.0)
    with pytest.raises(ValueError, match="sign"):
        Transmission(sign=0.5)


def _pair(kind: str) -> tuple[can.BusABC, can.BusABC]:
    channel = f"actuator-{kind}-{id(kind)}"
    return can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)


def _run(
    actuator: MoteusActuator | AkMitActuator,
    device: SimulatedMoteus | SimulatedAk,
    clock: SimulatedClock,
    torque_nm: float,
    ticks: int,
    send: bool = True,
) -> None:
    for _ in range(ticks):
        actuator.receive()
        if send:
            actuator.send_torque(torque_nm, assist=True)
        device.advance(0.01)
        clock.advance(0.01)


def test_moteus_sends_its_watchdog_and_the_host_clamp_and_its_watchdog_zeroes_a_silent_host() -> None:
    host, dev = _pair("moteus")
    clock, tr = SimulatedClock(), Transmission(ratio=10.0)
    actuator, device = MoteusActuator(host, clock.now, tr, limit_nm=30.0, watchdog_s=0.05), SimulatedMoteus(dev, tr)
    try:
        actuator.send_arm_sequence(1)
        _run(actuator, device, clock, 80.0, 20)  # beyond the host limit
        assert device.watchdog_s == pytest.approx(0.05)
        assert device.measured_torque_nm == pytest.approx(30.0, abs=0.5)  # clamped to 30 Nm at the ankle
        status = actuator.status()
        assert status is not None and status.signals["measured_torque_nm"] == pytest.approx(30.0, abs=1.0)
        _run(actuator, device, clock, 0.0, 15, send=False)  # the host goes silent: 50 ms + the decay
        assert device.mode == MODE_POSITION_TIMEOUT and abs(device.measured_torque_nm) < 0.5
        with pytest.raises(ValueError, match="watchdog"):
            actuator.configure_watchdog(1.0)
    finally:
        host.shutdown()
        dev.shutdown()


def test_ak_has_no_watchdog_and_holds_a_silent_hosts_torque_until_the_stop_frame() -> None:
    """The residual risk of docs/safety.md, asserted: MIT mode keeps its set-point without frames."""
    host, dev = _pair("ak")
    clock, tr = SimulatedClock(), Transmission(ratio=2.5)
    actuator, device = AkMitActuator(host, clock.now, tr, "AK80-9"), SimulatedAk(dev, tr, "AK80-9")
    try:
        assert actuator.configure_watchdog(0.05) is None
        assert actuator.limit_nm == pytest.approx(45.0)  # 18 Nm × 2.5: what the frame can carry
        actuator.send_arm_sequence(1)
        _run(actuator, device, clock, 20.0, 20)
        _run(actuator, device, clock, 0.0, 50, send=False)
        assert device.measured_torque_nm == pytest.approx(20.0, abs=0.3)
        device.temperature_c = 90.0
        _run(actuator, device, clock, 20.0, 2)  # the reply reports it; the host latches and stops at once
        assert actuator.state == McuState.FAULTED and "fault_overtemp" in actuator.faults
        _run(actuator, device, clock, 20.0, 8)
        assert not device.motor_mode and abs(device.measured_torque_nm) < 0.5
        readback = actuator.readback(clock.now())
        assert readback.temperature_c == 90.0 and "fault_overtemp" in readback.fault and readback.link_ok
    finally:
        host.shutdown()
        dev.shutdown()


def test_the_actuator_comes_from_the_config_then_the_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ACTUATOR_ENV, raising=False)
    assert resolve_actuator("") == ActuatorName.EXOSTRIDE
    monkeypatch.setenv(ACTUATOR_ENV, "ak")
    assert resolve_actuator("") == ActuatorName.AK and resolve_actuator("moteus") == ActuatorName.MOTEUS
    with pytest.raises(ValueError, match="actuator must be one of"):
        resolve_actuator("odrive")
    with pytest.raises(ValueError, match="unknown actuator_options"):
        validate_config(make_config(actuator="ak", actuator_options={"ratoi": 2.0}))
    with pytest.raises(ValueError, match="model"):
        validate_config(make_config(actuator="ak", actuator_options={"model": "AK60-6"}))
    assert math.isfinite(Transmission(ratio=2.5).ratio)


def test_serve_actuator_flag_sets_the_setting_its_loops_read(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from server.commands import settings_from

    monkeypatch.setenv(ACTUATOR_ENV, "")  # recorded, so the flag's write is undone after the test
    monkeypatch.delenv(ACTUATOR_ENV)
    settings_from(argparse.Namespace(data_dir=str(tmp_path), actuator=None))
    assert ACTUATOR_ENV not in os.environ  # the default demo stays on the ExoStride MCU
    settings_from(argparse.Namespace(data_dir=str(tmp_path), actuator="moteus"))
    assert resolve_actuator("") == ActuatorName.MOTEUS
