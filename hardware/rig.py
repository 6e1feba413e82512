"""Assembling a loop from its :class:`~hardware.channel.LoopConfig`: the sources, the CAN buses, the rig.

* simulated / replay: the python-can ``virtual`` bus of this process, the simulated MCU
  (:class:`hardware.mcu_sim.SimulatedMcu`, stepped 10 × 1 ms by the loop thread after each command,
  so the world advances in lock-step with the loop) and the simulated participant or the trial.
* hardware: the configured python-can interface (socketcan, ...) to the exo's own MCU, and Xsens
  IMUs on serial ports.
* the actuator (``LoopConfig.actuator``, else ``EXOSTRIDE_ACTUATOR``, else the ExoStride MCU): moteus
  or AK MIT mode instead of the MCU, with their simulated devices on the virtual bus in the
  simulated world (:mod:`hardware.actuators`, docs/actuators.md).

Sources come from :data:`SOURCES`, a registry from :class:`~hardware.channel.SourceName` to how to
build one and what options it needs.
A source is built for ``LoopConfig.leg_side`` and, where its rows are the right leg as worn, wrapped
once by :mod:`hardware.sources.leg_side` into the models' left-leg convention (docs/data-format.md).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from estimator.runtime.artifact import default_model_path, load_artifact
from estimator.runtime.body_size import DEFAULT_ADULT_HEIGHT_M, checked_height_m
from estimator.runtime.leg_side import LegSide, leg_side
from estimator.runtime.streaming import StreamingEstimator
from hardware.actuators.base import Actuator, ActuatorName
from hardware.actuators.exostride import ExoStrideActuator
from hardware.actuators.factory import (
    build_host_guarded,
    resolve_actuator,
    resolve_actuator_options,
    validate_actuator_options,
)
from hardware.actuators.sim_base import SimulatedDriver
from hardware.assistance_profile import STANCE_AWARE, StanceAwareProfile, validate_profile
from hardware.can.bus import open_bus
from hardware.can.codec import CanCodec
from hardware.can.listener import LatestValueListener
from hardware.can.tap import BusTap
from hardware.channel import LoopConfig, SourceName
from hardware.confidence_gain import ConfidenceGain, validate_strides
from hardware.loop import ControlLoop, Estimator, MonotonicClock, SimulatedClock
from hardware.mcu_sim import SimulatedMcu
from hardware.safety import SafetyLimits, SafetySupervisor
from hardware.sources.base import SensorSource
from hardware.sources.leg_side import in_left_leg_convention
from hardware.sources.replay import ReplaySource
from hardware.sources.simulated import SimulatedSource
from hardware.sources.xsens import XsensSource
from hardware.torque_command import AssistFilter, GainRamp, TorqueCommander, TorqueLimits, validate_gain_fraction


@dataclass
class LoopRig:
    """A loop and what it owns (buses, notifiers, the simulated MCU or driver, the bus tap)."""

    loop: ControlLoop
    buses: list[can.BusABC]
    notifiers: list[can.Notifier]
    mcu: SimulatedMcu | None  # the simulated ExoStride MCU (None with another actuator)
    tap: BusTap | None
    tap_bus: can.BusABC | None
    channel: str
    actuator: ActuatorName = ActuatorName.EXOSTRIDE
    driver: SimulatedDriver | None = None  # the simulated moteus or AK

    def close(self) -> None:
        for notifier in self.notifiers:
            notifier.stop(timeout=0.5)
        for bus in self.buses:
            bus.shutdown()
        self.loop.source.close()


def _load_estimator(model_path: str, height_m: float | None) -> StreamingEstimator:
    return StreamingEstimator(
        load_artifact(model_path or default_model_path()),
        height_m=DEFAULT_ADULT_HEIGHT_M if height_m is None else height_m,
    )


def check_model_supports(config: LoopConfig, estimator: Estimator) -> None:
    """Refuse settings the model cannot serve: the stance-aware profile needs a stance head (TCN2OUT),
    "lower assistance when unsure" needs confidence statistics (else the confidence is always unknown)."""
    model = estimator.model_id or "the model"
    if config.assistance_profile == STANCE_AWARE and estimator.kind != "tcn2out":
        raise ValueError(
            f"assistance_profile {STANCE_AWARE!r} needs a model with a stance head (tcn2out); "
            f"{model} is {estimator.kind}: choose 'proportional' or a tcn2out model"
        )
    if config.lower_gain_when_unsure and not estimator.has_confidence:
        raise ValueError(
            f"lower_gain_when_unsure needs a model with confidence statistics; {model} has none "
            "(attach them with `exostride attach-confidence`, or turn the setting off)"
        )


@dataclass(frozen=True)
class SourceSpec:
    """How to build one kind of sensor source from its ``source_options``."""

    # (options, the simulated MCU or driver, the leg worn on) -> the source
    build: Callable[[Mapping[str, Any], SimulatedMcu | SimulatedDriver | None, LegSide], SensorSource]
    # Options it cannot do without: name -> what it is, for the error message.
    required_options: Mapping[str, str]
    # Walks against the simulated MCU on a per-process virtual bus (else: the configured interface).
    simulated_world: bool


def _simulated(options: Mapping[str, Any], mcu: SimulatedMcu | SimulatedDriver | None, leg: LegSide) -> SensorSource:
    if mcu is None:
        raise ValueError("the simulated source walks against the simulated MCU, and none was built")
    exo = mcu
    return SimulatedSource.from_options(dict(options), assist_torque_nm=lambda: exo.measured_torque_nm, leg_side=leg)


def _replay(options: Mapping[str, Any], mcu: SimulatedMcu | SimulatedDriver | None, leg: LegSide) -> SensorSource:
    return ReplaySource(
        options["path"],
        loop=bool(options.get("loop", True)),
        cohort=str(options.get("cohort", "post_stroke")),
        as_worn=bool(options.get("as_worn", False)),
    )


def _hardware(options: Mapping[str, Any], mcu: SimulatedMcu | SimulatedDriver | None, leg: LegSide) -> SensorSource:
    return XsensSource.from_options(dict(options))


SOURCES: dict[SourceName, SourceSpec] = {
    SourceName.SIMULATED: SourceSpec(_simulated, {}, simulated_world=True),
    SourceName.REPLAY: SourceSpec(_replay, {"path": "a trial file"}, simulated_world=True),
    SourceName.HARDWARE: SourceSpec(_hardware, {"ports": "{segment: serial device}"}, simulated_world=False),
}


def validate_config(config: LoopConfig) -> None:
    """Refuse a configuration the loop could not run (raises ValueError naming the field)."""
    if config.source not in SOURCES:
        raise ValueError(f"source must be one of {[str(name) for name in SOURCES]}, got {config.source!r}")
    for option, what in SOURCES[config.source].required_options.items():
        if option not in config.source_options:
            raise ValueError(f"{config.source} source needs source_options[{option!r}] ({what})")
    leg_side(config.leg_side)
    validate_gain_fraction(config.gain_fraction)
    TorqueCommander(config.body_mass_kg, TorqueLimits(config.max_torque_nm), GainRamp())
    if config.height_m is not None:
        checked_height_m(config.height_m)
    if config.model_path and not Path(config.model_path).is_file():
        raise ValueError(f"model file not found: {config.model_path}")
    if not 1 <= config.telemetry_batch <= 100:
        raise ValueError(f"telemetry_batch must be within [1, 100], got {config.telemetry_batch}")
    if not config.server_heartbeat_timeout_s > 0:
        raise ValueError("server_heartbeat_timeout_s must be positive")
    safety_limits(config)
    validate_strides(config.unsure_strides)
    validate_profile(config.assistance_profile, config.swing_df_floor_nm)
    validate_actuator_options(resolve_actuator(config.actuator), resolve_actuator_options(config.actuator_options))


def safety_limits(config: LoopConfig) -> SafetyLimits:
    return SafetyLimits(max_lateness_s=config.max_lateness_s, max_compute_s=config.max_compute_s)


def build_rig(
    config: LoopConfig,
    realtime: bool | None = None,
    estimator: Estimator | None = None,
    source: SensorSource | None = None,
    clock: SimulatedClock | MonotonicClock | None = None,
) -> LoopRig:
    """Assemble the loop of ``config``. ``estimator``/``source``/``clock`` override for tests."""
    realtime = config.realtime if realtime is None else realtime
    model: Estimator = estimator if estimator is not None else _load_estimator(config.model_path, config.height_m)
    check_model_supports(config, model)  # before any bus is opened
    clock = clock or (MonotonicClock() if realtime else SimulatedClock())
    actuator = resolve_actuator(config.actuator)
    actuator_options = resolve_actuator_options(config.actuator_options)
    validate_actuator_options(actuator, actuator_options)
    codec = CanCodec()
    simulated_world = SOURCES[config.source].simulated_world
    # virtual buses are per process; a unique name keeps several rigs in one process apart
    channel = f"{config.can_channel}-{os.getpid()}-{id(codec):x}" if simulated_world else config.can_channel
    interface = "virtual" if simulated_world else config.can_interface
    # moteus speaks CAN-FD (docs/actuators.md); python-can's virtual bus carries FD frames as they are
    bus_options: dict[str, Any] = {"fd": True} if actuator == ActuatorName.MOTEUS and not simulated_world else {}
    host_bus = open_bus(interface, channel, **bus_options)
    buses: list[can.BusABC] = [host_bus]
    notifiers: list[can.Notifier] = []
    listener = LatestValueListener(codec, clock=clock.now)
    if realtime and not simulated_world and actuator == ActuatorName.EXOSTRIDE:
        # a real MCU sends asynchronously: a Notifier thread receives and timestamps its frames. The
        # simulated MCU runs in the loop thread, so its frames are received synchronously instead.
        # (moteus and AK reply to each command; the loop drains their replies at the next tick.)
        notifiers.append(can.Notifier(host_bus, [listener], timeout=0.1))
    mcu: SimulatedMcu | None = None
    driver: SimulatedDriver | None = None
    torque_of = None
    device_bus = open_bus("virtual", channel) if simulated_world else None
    if device_bus is not None:
        buses.append(device_bus)
    link: Actuator
    if actuator == ActuatorName.EXOSTRIDE:
        link = ExoStrideActuator(host_bus, codec, listener, notifiers[0] if notifiers else None)
        if device_bus is not None:
            mcu = SimulatedMcu(device_bus, codec, seed=int(config.source_options.get("seed", 0)))
    else:
        built = build_host_guarded(
            actuator,
            actuator_options,
            host_bus,
            clock.now,
            device_bus,
            int(config.source_options.get("seed", 0)),
        )
        link, driver, torque_of = built.actuator, built.device, built.torque_of
    tap: BusTap | None = None
    tap_bus: can.BusABC | None = None
    try:
        tap_bus = open_bus(interface, channel, **bus_options)
    except can.CanInitializationError:
        pass  # an interface that cannot be opened twice: no independent tap
    else:
        tap = BusTap(codec, clock=clock.now, torque_of=torque_of)
        buses.append(tap_bus)
        if realtime:  # an independent observer of the wire
            notifiers.append(can.Notifier(tap_bus, [tap], timeout=0.1))
    profile = StanceAwareProfile(config.swing_df_floor_nm) if config.assistance_profile == STANCE_AWARE else None
    commander = TorqueCommander(
        config.body_mass_kg, TorqueLimits(config.max_torque_nm), GainRamp(config.gain_fraction), profile
    )
    loop = ControlLoop(
        # one place where a right leg's as-worn rows become the models' left-leg convention
        source=in_left_leg_convention(
            source or SOURCES[config.source].build(config.source_options, mcu or driver, config.leg_side),
            config.leg_side,
        ),
        estimator=model,
        commander=commander,
        link=link,
        clock=clock,
        supervisor=SafetySupervisor(safety_limits(config)),
        device=mcu or driver,
        on_estop_sent=tap.expect_zero if tap is not None else None,
        confidence_gain=ConfidenceGain(config.unsure_strides) if config.lower_gain_when_unsure else None,
        assist_filter=AssistFilter(sos=np.asarray(config.assist_filter_sos)) if config.assist_filter_sos else None,
    )
    return LoopRig(loop, buses, notifiers, mcu, tap, tap_bus, channel, actuator, driver)
